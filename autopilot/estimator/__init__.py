"""The autopilot's state estimator: an extended Kalman filter (docs/paper.md).

It never sees the truth: it fuses the measurements the autopilot receives,
each at its own rate (:mod:`.aid_sources`: one class per sensor), is
predicted once per control step on the one model kernel (:mod:`.process`),
in filterpy's terms (:mod:`.core`); :class:`FalconEKF` (:mod:`.ekf`) runs
them; :mod:`.settings` is the ``[estimator]`` table as EKF_* parameters.
"""
from .aid_sources import SensorCounters
from .ekf import FalconEKF
from .process import ProcessNoise, transition
from .settings import PARAMS, PREDICTIONS, EstimatorSettings

__all__ = ["PARAMS", "PREDICTIONS", "EstimatorSettings", "FalconEKF", "ProcessNoise", "SensorCounters",
           "transition"]
