"""The ``[estimator]`` table as MAVLink parameters: PX4's EKF2_* names with
this project's ``EKF_`` prefix (the disturbance observer's EKF_DIST* are
its own group).  ``current_states`` (it sets the state's size) and
``converged_sensors`` (names) are no numbers and stay out of the table.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uuv_core.config import Section
from uuv_core.params import Param, ParamGroup

from ..disturbance_observer import PARAMS as DISTURBANCE_PARAMS

PREDICTIONS = ("kinematic", "dynamic")
SENSOR_NAMES = ("position", "depth", "heading", "velocity", "yaw_rate")
_AXES = ("U", "V", "W", "R")
_STATES = ("X", "Y", "Z", "PSI", "U", "V", "W", "R")


def _vector(key: str, name: str, labels: tuple[str, ...], defaults, units: tuple[str, ...], what: str
            ) -> tuple[Param, ...]:
    return tuple(Param(f"{key}[{i}]", f"{name}_{label}", float(d), 0.0, SPAN * float(d), unit,
                       f"{what} ({label.lower()})", min_open=True)
                 for i, (label, d, unit) in enumerate(zip(labels, defaults, units)))


#: the units of the body-acceleration spectral densities (u, v, w; r) and of the states
_PSD_UNITS = ("m^2/s^3", "m^2/s^3", "m^2/s^3", "rad^2/s^3")
_STATE_UNITS = ("m", "m", "m", "rad", "m/s", "m/s", "m/s", "rad/s")


def _std(key: str, name: str, default: float, unit: str, what: str) -> Param:
    return Param(key, name, default, 0.0, SPAN * default, unit, what, min_open=True)


#: a noise, spread or threshold may be set between 0 (excluded) and this many times its default
#: (a spec without a maximum would be served with its default as the maximum: only ever lowered)
SPAN = 1000.0


#: [estimator]: the EKF (the disturbance observer's keys are its own group)
PARAMS = ParamGroup("estimator", (
    Param("prediction", "EKF_PRED", "kinematic", unit="", choices=PREDICTIONS,
          description="Prediction: constant body velocity (kinematic) or eq. (2) with the applied thrust (dynamic)"),
    *_vector("acceleration_psd", "EKF_ACC_PSD", _AXES, (1.0, 0.3, 0.1, 5.0), _PSD_UNITS,
             "White body-acceleration spectral density, kinematic prediction"),
    *_vector("model_error_psd", "EKF_MOD_PSD", _AXES, (0.1, 0.03, 0.01, 0.5), _PSD_UNITS,
             "Spectral density of the model's acceleration error, dynamic prediction"),
    _std("std_position", "EKF_POS_NOISE", 0.0577, "m", "Acoustic x, y fix noise (standard deviation)"),
    _std("std_depth", "EKF_DPT_NOISE", 0.0577, "m", "Depth noise"),
    _std("std_heading", "EKF_HDG_NOISE", 0.0577, "rad", "Compass heading noise"),
    _std("std_velocity", "EKF_DVL_NOISE", 0.01, "m/s", "DVL velocity noise, each component"),
    _std("std_yaw_rate", "EKF_GYR_NOISE", 0.002, "rad/s", "Gyro yaw rate noise"),
    Param("gate_probability", "EKF_GATE_P", 0.999, 0.0, 1.0, "", "Innovation gate: reject when d^2 > "
          "chi2.ppf(EKF_GATE_P, dim z)", min_open=True, max_open=True),
    Param("reset_after_rejections", "EKF_RESET_N", 10, 0, 10000, "", "Consecutive rejections of a sensor "
          "after which its components are reset to it (0: never)", integer=True),
    _std("converged_position_std", "EKF_CONV_POS", 0.2, "m", "Converged: largest x, y, z std below this"),
    _std("converged_heading_std", "EKF_CONV_HDG", 0.05, "rad", "Converged: heading std below this"),
    *_vector("initial_std", "EKF_P0", _STATES, (10.0, 10.0, 10.0, 3.1416, 1.0, 1.0, 1.0, 0.5), _STATE_UNITS,
             "Initial standard deviation"),
    _std("current_psd", "EKF_CUR_PSD", 1e-5, "m^2/s^3", "Spectral density of the current's random walk"),
    _std("current_initial_std", "EKF_CUR_P0", 0.3, "m/s", "Initial standard deviation of the current"),
))


@dataclass(frozen=True)
class EstimatorSettings:
    """The ``[estimator]`` table (:data:`PARAMS`; see configs/estimator_example.toml)."""

    prediction: str  #: "kinematic" or "dynamic"
    acceleration_psd: np.ndarray  #: (4,) white body-acceleration PSD, kinematic mode (m^2/s^3, rad^2/s^3)
    model_error_psd: np.ndarray  #: (4,) PSD of the model's acceleration error, dynamic mode
    std_position: float  #: R of the acoustic x, y fix (m, standard deviation)
    std_depth: float  #: R of the depth (m)
    std_heading: float  #: R of the compass heading (rad)
    std_velocity: float  #: R of each DVL component (m/s)
    std_yaw_rate: float  #: R of the gyro yaw rate (rad/s)
    gate_probability: float  #: chi-square gate, e.g. 0.999
    reset_after_rejections: int  #: consecutive gated measurements that trigger a reset (0: never)
    converged_position_std: float  #: m, largest of the x, y, z standard deviations
    converged_heading_std: float  #: rad
    initial_std: np.ndarray  #: (8,) standard deviations of the initial covariance
    #: sensors that must have given an accepted update before ``converged``
    converged_sensors: tuple[str, ...] = ("position", "heading", "velocity")
    #: estimate the water current [V_n, V_e] as two more states (dynamic prediction only)
    current_states: bool = False
    current_psd: float = 1e-5  #: spectral density of the current's random walk, (m/s)^2/s
    current_initial_std: float = 0.3  #: standard deviation of the initial current estimate (zero), m/s
    #: the generalised-force disturbance observer (:mod:`autopilot.disturbance_observer`)
    disturbance: bool = False
    disturbance_time: float = 2.0  #: s, its time constant T_d
    disturbance_limit: float = 0.5  #: share of each axis' tau_m

    @classmethod
    def from_config(cls, section: Section) -> "EstimatorSettings":
        """From the ``[estimator]`` table (a file's root holding it is accepted)."""
        if not section.has("prediction") and section.has("estimator"):
            section = section.section("estimator")
        values = PARAMS.read(section)
        current_states = section.boolean("current_states", default=False)
        if current_states and values["prediction"] != "dynamic":
            raise section.error("current_states", "needs prediction = \"dynamic\": the current acts on the "
                                "vehicle only through the model's hydrodynamic forces, so a kinematic "
                                "prediction cannot observe it")
        converged = (section.strings("converged_sensors", choices=SENSOR_NAMES)
                     if section.has("converged_sensors") else cls.converged_sensors)
        dist = DISTURBANCE_PARAMS.read(section)
        vectors = {key: np.array(values.pop(key)) for key in ("acceleration_psd", "model_error_psd", "initial_std")}
        return cls(**values, **vectors, converged_sensors=tuple(converged), current_states=current_states,
                   disturbance=bool(dist["disturbance"]), disturbance_time=dist["disturbance_time"],
                   disturbance_limit=dist["disturbance_limit"])
