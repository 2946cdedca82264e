"""Shared library of the Falcon UUV emulator.

What the simulator and the autopilot need alike lives here once, so that the
two programs never import each other (docs/architecture.md):

- :mod:`uuv_core.config`   -- TOML loading with validation and clear errors;
- :mod:`uuv_core.thrusters` -- thruster geometry and the allocation matrix B;
- :mod:`uuv_core.falcon`   -- the Falcon's 4-DOF kinematics and dynamics
  (paper eq. 1-8), used with *true* parameters by the simulator and with
  *estimated* parameters by the autopilot.
"""
