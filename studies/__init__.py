"""Studies: the paper's experiments and those beyond it, in one process.

The one place that composes the simulator library and the autopilot's core
without sockets (``closed_loop``), with ``uuv-study`` (``study``) on top.
"""
