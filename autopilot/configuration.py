"""Build the autopilot's pipeline from configs/autopilot.toml.

One place turns the validated configuration into the estimated model, the
estimator and whichever trajectory controller is selected, so the in-process
study and the MAVLink program run the very same objects.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from uuv_core.config import Section
from uuv_core.falcon import Falcon, FalconParameters
from uuv_core.mavlink.mission import MISSION_STARTS
from uuv_core.params import Param, ParamGroup, read_group

from .cascade import CascadeController
from .estimator import EstimatorSettings, FalconEKF
from .fuzzy_velocity import ClippedError, FuzzyVelocity, RawError
from .kinematic_control import KinematicController
from .constrained_allocation import PrioritisedAllocator
from .mpc import ModelPredictiveController, MPCSettings
from .robust_cascade import RobustCascadeController, read_robust
from .reference_governor import GovernorSettings, ReferenceGovernor
from .robust_sliding_mode import RobustSlidingModeController, RobustSlidingModeSettings
from .sliding_mode import SlidingModeController, SlidingModeSettings
from .thrust_allocation import ThrustAllocator
from .trajectory_controller import TrajectoryController

#: FS_GCS_ACT values, in order: what to do when the ground station's heartbeat is lost
GCS_ACTIONS = ("continue", "hold", "surface")
#: GF_ACTION values in PX4's numbering (geofence_params.c: 0 None, 1 Warning,
#: 2 Hold mode, 3 Return mode -- surfacing here), so that QGroundControl's
#: bundled PX4 metadata labels them right
FENCE_ACTIONS = ("none", "report", "hold", "surface")

#: [failsafe]
FAILSAFE_PARAMS = ParamGroup("failsafe", (
    Param("sensor_timeout", "FS_SENS_TOUT", 0.5, 0.05, 10.0, "s",
          "Sensor failsafe: the sensor stream silent for longer than this -> zero thrust, CRITICAL"),
    Param("gcs_timeout", "FS_GCS_TOUT", 5.0, 1.0, 600.0, "s",
          "Ground-station failsafe: no GCS HEARTBEAT for longer than this triggers FS_GCS_ACT"),
    Param("gcs_action", "FS_GCS_ACT", "hold", description="Action on ground-station loss: 0 continue the mission, "
          "1 hold position, 2 surface", choices=GCS_ACTIONS),
    Param("resume_limit", "FS_RESUME_T", 5.0, 0.0, 600.0, "s",
          "Out of the loop (simulator freewheel, sensor loss) at most this long: the mission resumes; longer: hold"),
    # the geofence (docs/missions.md) and the tether's supply (docs/ground_stations.md)
    Param("fence_enable", "GF_ENABLE", 1, 0, 1, "", "Geofence: 1 the uploaded fence and GF_MAX_DEPTH are "
          "checked every control step, 0 not checked (uploads still checked)", integer=True),
    Param("fence_action", "GF_ACTION", "hold", description="Geofence breach action: 0 none (FENCE_STATUS only), "
          "1 report (STATUSTEXT), 2 hold position, 3 surface", choices=FENCE_ACTIONS),
    Param("fence_max_depth", "GF_MAX_DEPTH", 0.0, 0.0, 10000.0, "m",
          "Geofence: deepest allowed estimated depth (PX4's GF_MAX_VER_DIST for a submarine); 0 = off"),
    Param("supply_voltage", "BAT_V_TETHER", 48.0, 0.0, 65.0, "V",
          "Tether supply voltage, reported in SYS_STATUS, BATTERY_STATUS and POWER_STATUS (remaining unknown)"),
))
#: [mission]
MISSION_PARAMS = ParamGroup("mission", (
    Param("default_speed", "MIS_SPEED", 1.0, 0.01, 3.0, "m/s",
          "Default horizontal (ground) speed of a mission without MAV_CMD_DO_CHANGE_SPEED"),
    Param("default_vertical_speed", "MIS_VSPEED", 0.5, 0.01, 1.0, "m/s",
          "Default speed on purely vertical mission legs and when surfacing"),
    Param("max_items", None, 10000, 2, 65535, "", "Mission items the vehicle stores", integer=True),
    Param("acceptance_radius", "MIS_ACC_RAD", 1.0, 0.05, 50.0, "m",
          "Acceptance radius of a waypoint without its own (NAV_WAYPOINT param2 = 0): reached within it"),
    Param("start", "MIS_START", "vehicle", description="Where a mission starts: 0 from the vehicle (a leg to the "
          "first waypoint, PX4's way), 1 on the clock (the reference on the first waypoint at t = 0, the paper's)",
          choices=MISSION_STARTS),
))
#: NAV_RCL_ACT values, in order: what to do when the pilot's MANUAL_CONTROL
#: stops in Manual.  1 and 2 are PX4's own numbers (1 Hold mode, 2 Return
#: mode, which is surfacing here); 0 is PX4's former "Disabled": no mode
#: change, the sticks read as neutral (zero thrust in Manual).
MANUAL_ACTIONS = ("neutral", "hold", "surface")

#: [manual]: the pilot input's failsafe, under PX4's names (commander_params.yaml:
#: COM_RC_LOSS_T "Manual control loss timeout", NAV_RCL_ACT "Set manual control
#: loss failsafe mode"; PX4's defaults are 0.5 s and Return)
MANUAL_PARAMS = ParamGroup("manual", (
    Param("input_timeout", "COM_RC_LOSS_T", 1.0, 0.0, 60.0, "s",
          "Manual control loss: no MANUAL_CONTROL for longer than this (wall clock) in Manual triggers NAV_RCL_ACT",
          min_open=True),
    Param("input_action", "NAV_RCL_ACT", "neutral", description="Action on manual control loss in the modes that "
          "take sticks: 0 neutral sticks (back with the next input), 1 hold position, 2 surface",
          choices=MANUAL_ACTIONS),
    # the pilot-assisted modes' stick-to-rate limits (PX4: MPC_VEL_MANUAL, MPC_Z_VEL_MAX_UP, MPC_MAN_Y_MAX,
    # MPC_ACC_HOR, MPC_HOLD_DZ)
    Param("speed", "MAN_VEL_XY", 0.5, 0.05, 2.0, "m/s",
          "Altitude and Position: horizontal speed at full x or y stick (body frame)"),
    Param("vertical_speed", "MAN_VEL_Z", 0.3, 0.05, 1.0, "m/s",
          "Altitude and Position: vertical speed at full z stick"),
    Param("yaw_rate", "MAN_YAW_MAX", 30.0, 1.0, 180.0, "deg/s",
          "Stabilized, Altitude and Position: yaw rate at full r stick"),
    Param("acceleration", "MAN_ACC", 0.3, 0.05, 2.0, "m/s^2",
          "Altitude and Position: the reference's largest acceleration (no step the thrusters cannot fly)"),
    Param("deadzone", "MAN_DZ", 0.05, 0.0, 0.5, "",
          "Stick deadzone of the pilot-assisted modes, as a share of full stick"),
))
#: COM_OBL_RC_ACT values, in PX4's order: the mode taken when offboard
#: setpoints stop (return and land both surface here)
OFFBOARD_ACTIONS = ("position", "altitude", "manual", "return", "land", "hold")

#: [offboard]: the setpoint stream's failsafe, under PX4's names
OFFBOARD_PARAMS = ParamGroup("offboard", (
    Param("loss_timeout", "COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s",
          "Offboard loss: no setpoint for longer than this (wall clock) in Offboard triggers COM_OBL_RC_ACT",
          min_open=True),
    Param("loss_action", "COM_OBL_RC_ACT", "position", description="Mode on offboard loss: 0 Position, "
          "1 Altitude, 2 Manual, 3 Return (surface), 4 Land (surface), 5 Hold", choices=OFFBOARD_ACTIONS),
))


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
    acceptance_radius: float
    mission_start: str
    manual_timeout: float
    manual_action: str
    #: the pilot-assisted modes' limits: m/s, m/s, rad/s, m/s^2, share of full stick
    manual_speed: float
    manual_vertical_speed: float
    manual_yaw_rate: float
    manual_acceleration: float
    manual_deadzone: float
    offboard_timeout: float
    offboard_action: str
    rates: dict
    param_stream_per_tick: int
    fence_enable: bool = True
    fence_action: str = "hold"
    fence_max_depth: float = 0.0
    supply_voltage: float = 48.0

    @classmethod
    def from_config(cls, section: Section) -> "RuntimeSettings":
        fs = read_group(section, FAILSAFE_PARAMS)
        mission = read_group(section, MISSION_PARAMS)
        manual = read_group(section, MANUAL_PARAMS)
        offboard = read_group(section, OFFBOARD_PARAMS)
        tel = section.section("telemetry")
        rates = {name: tel.number(name, ge=0.0) for name in tel.keys() if name != "param_stream_per_tick"}
        return cls(
            sensor_timeout=fs["sensor_timeout"],
            gcs_timeout=fs["gcs_timeout"],
            gcs_action=fs["gcs_action"],
            resume_limit=fs["resume_limit"],
            default_speed=mission["default_speed"],
            default_vertical_speed=mission["default_vertical_speed"],
            max_mission_items=mission["max_items"],
            acceptance_radius=mission["acceptance_radius"],
            mission_start=mission["start"],
            manual_timeout=manual["input_timeout"],
            manual_action=manual["input_action"],
            manual_speed=manual["speed"],
            manual_vertical_speed=manual["vertical_speed"],
            manual_yaw_rate=math.radians(manual["yaw_rate"]),
            manual_acceleration=manual["acceleration"],
            manual_deadzone=manual["deadzone"],
            offboard_timeout=offboard["loss_timeout"],
            offboard_action=offboard["loss_action"],
            rates=rates,
            param_stream_per_tick=tel.integer("param_stream_per_tick", ge=1),
            fence_enable=bool(fs["fence_enable"]),
            fence_action=fs["fence_action"],
            fence_max_depth=fs["fence_max_depth"],
            supply_voltage=fs["supply_voltage"],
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
    robust: dict  #: the [robust] table (fbstt_robust's switches and gains; defaults when the file has none)
    robust_sliding_mode: RobustSlidingModeSettings
    governor: GovernorSettings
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
        control = read_group(section, CONTROL_PARAMS)
        sliding_mode = SlidingModeSettings.from_config(section.section("sliding_mode"))
        robust_section = section.section("robust") if section.has("robust") else Section({}, section.source, "robust")
        robust = read_robust(robust_section)
        # validate every controller's section now, whichever is selected
        cfg = cls(
            section=section,
            true_params=true_params,
            params=params,
            controller=control["controller"],
            dt=control["dt"],
            estimator=EstimatorSettings.from_config(section.section("estimator")),
            mpc=MPCSettings.from_config(section.section("mpc")),
            sliding_mode=sliding_mode,
            robust=robust,
            robust_sliding_mode=RobustSlidingModeSettings.from_config(robust_section),
            governor=GovernorSettings.from_config(robust_section),
            runtime=RuntimeSettings.from_config(section) if section.has("failsafe") else None,
        )
        cfg._kinematic(RawError())
        FuzzyVelocity.from_config(section.section("fuzzy"))
        if robust["current_model"] and not cfg.estimator.current_states:
            raise robust_section.error("current_model", "needs the estimator's current states "
                                       "(estimator.current_states = true, prediction = \"dynamic\")")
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
        return _BUILDERS[name](self, self.model() if model is None else model)

    def _cascade(self, name: str, shaping, model: Falcon) -> CascadeController:
        return CascadeController(name, self._kinematic(shaping), SlidingModeController(model, self.sliding_mode, self.dt),
                                 ThrustAllocator(model.thrusters))

    def _robust_cascade(self, model: Falcon) -> RobustCascadeController:
        """fbstt_robust: fbstt's kinematic law with the [robust] measures switched as configured."""
        rb = self.robust
        dynamic = (RobustSlidingModeController(model, self.robust_sliding_mode, self.dt) if rb["smc"]
                   else SlidingModeController(model, self.sliding_mode, self.dt))
        prioritised = (PrioritisedAllocator(model.thrusters, rb["weights"], rb["regularisation"])
                       if rb["qp_allocation"] else None)
        shaping = FuzzyVelocity.from_config(self.section.section("fuzzy"))
        if not rb["fuzzy"]:
            shaping = ClippedError(shaping.v_m)
        governor = ReferenceGovernor(self.governor) if rb["governor"] else None
        return RobustCascadeController("fbstt_robust", self._kinematic(shaping), dynamic,
                                       ThrustAllocator(model.thrusters), prioritised, governor)

    def build_estimator(self, model: Falcon | None = None) -> FalconEKF:
        return FalconEKF(self.estimator, self.model() if model is None else model)


#: The trajectory controllers by name, in CTL_TYPE order (0, 1, 2, ...): the
#: one list the programs, the parameter table and the studies use.
_BUILDERS = {
    # the paper's FBSTT: fuzzy-shaped kinematic law (eq. 11-14) + sliding mode (eq. 17-24)
    "fbstt": lambda cfg, model: cfg._cascade("fbstt", FuzzyVelocity.from_config(cfg.section.section("fuzzy")), model),
    # BSTT: the same cascade on the raw error
    "bstt": lambda cfg, model: cfg._cascade("bstt", RawError(), model),
    # the constraint-aware MPC baseline (OSQP)
    "mpc": lambda cfg, model: ModelPredictiveController(model, cfg.mpc, cfg.dt),
    # fbstt with [robust]'s measures: prioritised allocation, sliding-mode terms that act
    "fbstt_robust": lambda cfg, model: cfg._robust_cascade(model),
}
CONTROLLERS = tuple(_BUILDERS)

#: [control]
CONTROL_PARAMS = ParamGroup("control", (
    Param("controller", "CTL_TYPE", "fbstt", description="Trajectory controller: 0 FBSTT (fuzzy backstepping + "
          "SMC, the paper's), 1 BSTT (backstepping + the same SMC), 2 MPC baseline, 3 FBSTT robust ([robust])", choices=CONTROLLERS),
    Param("dt", None, 0.02, 0.0, 0.5, "s", "Control period", min_open=True),
))
