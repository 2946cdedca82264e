"""Ground-station tools: missions, flight commands, MCAP logging, and the
paper's study and report (tables and figures) from runs and logs."""
