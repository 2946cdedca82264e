"""Build the autopilot's pipeline from configs/autopilot.toml.

One place turns the validated configuration into the estimated model, the
estimator and whichever trajectory controller is selected, so the in-process
study and the MAVLink program run the very same objects.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uuv_core.config import Section
from uuv_core.falcon import Falcon, FalconParameters

from .cascade import CascadeController
from .estimator import EstimatorSettings, FalconEKF
from .fuzzy_velocity import FuzzyVelocity, RawError
from .kinematic_control import KinematicController
from .mpc import ModelPredictiveController, MPCSettings
from .sliding_mode import SlidingModeController, SlidingModeSettings
from .thrust_allocation import ThrustAllocator
from .trajectory_controller import TrajectoryController

CONTROLLERS = ("fbstt", "bstt", "mpc")
GCS_ACTIONS = ("continue", "hold", "surface")


@dataclass(frozen=True)
class RuntimeSettings:
    """[failsafe], [mission], [manual] and [telemetry]: what the MAVLink
    program needs beyond the control pipeline."""

    sensor_timeout: float
    gcs_timeout: float
    gcs_action: str
    resume_limit: float
    default_speed: float
    default_vertical_speed: float
    max_mission_items: int
    manual_timeout: float
    rates: dict
    param_stream_per_tick: int

    @classmethod
    def from_config(cls, section: Section) -> "RuntimeSettings":
        fs = section.section("failsafe")
        mission = section.section("mission")
        manual = section.section("manual")
        tel = section.section("telemetry")
        rates = {name: tel.number(name, ge=0.0) for name in tel.keys() if name != "param_stream_per_tick"}
        return cls(
            sensor_timeout=fs.number("sensor_timeout", gt=0.0),
            gcs_timeout=fs.number("gcs_timeout", gt=0.0),
            gcs_action=fs.string("gcs_action", choices=GCS_ACTIONS),
            resume_limit=fs.number("resume_limit", ge=0.0),
            default_speed=mission.number("default_speed", gt=0.0),
            default_vertical_speed=mission.number("default_vertical_speed", gt=0.0),
            max_mission_items=mission.integer("max_items", ge=2),
            manual_timeout=manual.number("input_timeout", gt=0.0),
            rates=rates,
            param_stream_per_tick=tel.integer("param_stream_per_tick", ge=1),
        )


@dataclass
class AutopilotConfig:
    section: Section
    true_params: FalconParameters  #: the parameter file as read
    params: FalconParameters  #: the autopilot's estimate (with model errors applied)
    controller: str
    dt: float
    estimator: EstimatorSettings
    mpc: MPCSettings
    sliding_mode: SlidingModeSettings
    runtime: RuntimeSettings | None  #: None when the file has no MAVLink-program sections (a study-only config)

    @classmethod
    def load(cls, name: str | Path = "autopilot.toml") -> "AutopilotConfig":
        return cls.from_section(Section.load(name))

    @classmethod
    def from_section(cls, section: Section) -> "AutopilotConfig":
        base = section.path.parent if section.path else None
        model = section.section("model")
        true_params = FalconParameters.from_config(Section.load(model.string("file"), base))
        params = true_params.scaled(
            inertia=model.number("inertia_scale", gt=0.0),
            damping=model.number("damping_scale", ge=0.0),
            buoyancy=model.number("buoyancy_scale"),
        )
        control = section.section("control")
        # validate every controller's section now, whichever is selected
        cfg = cls(
            section=section,
            true_params=true_params,
            params=params,
            controller=control.string("controller", choices=CONTROLLERS),
            dt=control.number("dt", gt=0.0, le=0.5),
            estimator=EstimatorSettings.from_config(section.section("estimator")),
            mpc=MPCSettings.from_config(section.section("mpc")),
            sliding_mode=SlidingModeSettings.from_config(section.section("sliding_mode")),
            runtime=RuntimeSettings.from_config(section) if section.has("failsafe") else None,
        )
        cfg._kinematic(RawError())
        FuzzyVelocity.from_config(section.section("fuzzy"))
        return cfg

    def model(self) -> Falcon:
        """The autopilot's (estimated) model of the vehicle."""
        return Falcon(self.params)

    def _kinematic(self, shaping) -> KinematicController:
        return KinematicController.from_config(self.section.section("kinematic"), shaping)

    def build_controller(self, name: str | None = None, model: Falcon | None = None) -> TrajectoryController:
        """The selected (or named) controller, fresh, on the estimated model."""
        name = self.controller if name is None else name
        if name not in CONTROLLERS:
            raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
        model = self.model() if model is None else model
        if name == "mpc":
            return ModelPredictiveController(model, self.mpc, self.dt)
        shaping = FuzzyVelocity.from_config(self.section.section("fuzzy")) if name == "fbstt" else RawError()
        return CascadeController(
            name,
            self._kinematic(shaping),
            SlidingModeController(model, self.sliding_mode, self.dt),
            ThrustAllocator(model.thrusters),
        )

    def build_estimator(self, model: Falcon | None = None) -> FalconEKF:
        return FalconEKF(self.estimator, self.model() if model is None else model)
