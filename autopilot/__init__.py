"""The Falcon autopilot: estimator -> guidance -> kinematic controller ->
dynamic controller -> thrust allocation, as plain side-effect-free modules
(PX4's module pipeline), joined by plain data.  The MAVLink program wires
them to sockets; the in-process study wires them directly.
"""
