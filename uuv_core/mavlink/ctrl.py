"""The controller's internals on the wire: one DEBUG_FLOAT_ARRAY per control step.

The autopilot sends, with every control step, a DEBUG_FLOAT_ARRAY named
:data:`CTRL_NAME` (array id :data:`CTRL_ARRAY_ID`) whose 58 floats are laid
out as :data:`CTRL_LAYOUT`; unused slots are NaN.  Ground stations read it
by these names (the flight report's Tables I-III come from it).
"""
from __future__ import annotations

#: name -> slice of DEBUG_FLOAT_ARRAY.data[58]
CTRL_LAYOUT = {
    "T_demand": slice(0, 5),  # demanded normalised thrust, before saturation (Tables II/III)
    "T_applied": slice(5, 10),  # what was sent to the thrusters
    "v_c": slice(10, 14),  # commanded body velocity (Table I)
    "error": slice(14, 18),  # p_d - p_estimate (heading wrapped)
    "p_ref": slice(18, 22),  # the reference pose
    "mission_time": slice(22, 23),  # s since mission start (NaN outside a mission)
    "controller_us": slice(23, 24),  # controller compute time of the step, us
    "position_std": slice(24, 27),  # EKF 1-sigma of x, y, z
    "estimator_us": slice(27, 28),  # EKF predict + update time of the step, us
    "autopilot_us": slice(28, 29),  # sensor batch processed -> HIL_ACTUATOR_CONTROLS built, us
    "path_lag": slice(29, 30),  # mission time - the path time the controller tracked (a governor's lag), s
    "p_mission": slice(30, 34),  # the mission's pose at mission time: what the vehicle is scored against
    "disturbance": slice(34, 38),  # the estimated generalised-force disturbance [X, Y, Z, N], N and N m
}
CTRL_NAME = "CTRL"
CTRL_ARRAY_ID = 1
CTRL_LENGTH = 58

__all__ = ["CTRL_LAYOUT", "CTRL_NAME", "CTRL_ARRAY_ID", "CTRL_LENGTH"]
