"""Build the simulated vehicle and its sensors from configs/sim.toml."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from uuv_core.config import Section
from uuv_core.falcon import FalconParameters
from uuv_core.geodesy import Origin

from .current import CurrentSettings
from .sensors import SensorSuite
from .vehicle import IDEAL_THRUSTERS, PhysicsSettings, SimulatedFalcon, ThrusterResponse


@dataclass(frozen=True)
class HilSettings:
    """The ``[hil]`` table: the simulator's end of docs/hil_protocol.md."""

    host: str
    port: int
    dt: float  #: step (control and lockstep) period, s; a multiple of the physics dt
    resend_timeout: float  #: wall s without a reply before a step is resent
    autopilot_timeout: float  #: wall s without a reply before freewheeling
    system_id: int
    component_id: int
    origin: str  #: the file with the local frame's [origin] table
    spin_wait: float = 0.0  #: s of polling before sleeping in select (lockstep latency)

    @classmethod
    def from_config(cls, section: Section, physics_dt: float) -> "HilSettings":
        host = section.string("host")
        if not host.strip():
            raise section.error("host", "must not be empty")
        dt = section.number("dt", gt=0.0, le=1.0)
        ratio = dt / physics_dt
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
            raise section.error("dt", f"must be a whole multiple of physics.dt = {physics_dt}, got {dt}")
        if abs(dt * 1e6 - round(dt * 1e6)) > 1e-6:
            raise section.error("dt", f"must be a whole number of microseconds (time_usec), got {dt}")
        resend = section.number("resend_timeout", gt=0.0, le=10.0)
        silence = section.number("autopilot_timeout", gt=0.0, le=60.0)
        if not resend < silence:
            raise section.error("resend_timeout",
                                f"must be < autopilot_timeout = {silence}, got {resend}")
        return cls(
            host=host,
            port=section.integer("port", ge=1, le=65535),
            dt=dt,
            resend_timeout=resend,
            autopilot_timeout=silence,
            system_id=section.integer("system_id", ge=1, le=255),
            component_id=section.integer("component_id", ge=1, le=255),
            origin=section.string("origin"),
            spin_wait=section.number("spin_wait", ge=0.0, le=0.02),
        )


@dataclass(frozen=True)
class TrueVehicleSettings:
    """The ``[true_vehicle]`` table: how the simulated vehicle differs from the
    parameter file (the model the autopilot is given).  All 1 and 0: it is
    the file's vehicle."""

    rigid_body: float = 1.0  #: scale of M_RB (mass and I_z)
    added_mass: float = 1.0  #: scale of M_A
    linear_damping: float = 1.0  #: scale of D_l
    quadratic_damping: float = 1.0  #: scale of D_q
    net_buoyancy: float = 1.0  #: scale of B - W
    thrusters: ThrusterResponse = field(default_factory=lambda: IDEAL_THRUSTERS)

    @classmethod
    def from_config(cls, section: Section) -> "TrueVehicleSettings":
        return cls(
            rigid_body=section.number("rigid_body_scale", gt=0.0),
            added_mass=section.number("added_mass_scale", ge=0.0),
            linear_damping=section.number("linear_damping_scale", ge=0.0),
            quadratic_damping=section.number("quadratic_damping_scale", ge=0.0),
            net_buoyancy=section.number("net_buoyancy_scale"),
            thrusters=ThrusterResponse(section.vector("thruster_efficiency", 5, ge=0.0, le=2.0),
                                       section.number("thruster_time_constant", ge=0.0, le=10.0)),
        )

    def apply(self, params: FalconParameters) -> FalconParameters:
        """The true parameters from the file's."""
        return params.scaled(rigid_body=self.rigid_body, added_mass=self.added_mass,
                             linear_damping=self.linear_damping, quadratic_damping=self.quadratic_damping,
                             buoyancy=self.net_buoyancy)


@dataclass
class SimConfig:
    section: Section
    params: FalconParameters
    physics: PhysicsSettings
    initial_pose: np.ndarray
    initial_velocity: np.ndarray
    sensors: Section
    noise: bool
    seed: int
    #: the [hil] table (None when the file has none: in-process use only)
    hil: HilSettings | None = None
    #: the [current] table (None when the file has none: still water)
    current: CurrentSettings | None = None
    #: the [true_vehicle] table (default when the file has none: the parameter file's vehicle)
    true_vehicle: TrueVehicleSettings = field(default_factory=TrueVehicleSettings)

    @classmethod
    def load(cls, name: str | Path = "sim.toml", overrides: Sequence[str] = ()) -> "SimConfig":
        """Load and validate ``name``; ``overrides``: ``SECTION.KEY=VALUE``
        strings applied to the file first (:meth:`Section.with_overrides`)."""
        section = Section.load(name).with_overrides(overrides)
        base = section.path.parent if section.path else None
        vehicle = section.section("vehicle")
        true_vehicle = (TrueVehicleSettings.from_config(section.section("true_vehicle"))
                        if section.has("true_vehicle") else TrueVehicleSettings())
        params = true_vehicle.apply(FalconParameters.from_config(Section.load(vehicle.string("file"), base)))
        initial = section.section("initial")
        sensors = section.section("sensors")
        physics = PhysicsSettings.from_config(section.section("physics"))
        hil = HilSettings.from_config(section.section("hil"), physics.dt) if section.has("hil") else None
        return cls(
            section=section,
            params=params,
            physics=physics,
            initial_pose=initial.vector("pose", 4),
            initial_velocity=initial.vector("velocity", 4),
            sensors=Section.load(sensors.string("file"), base),
            noise=sensors.boolean("noise"),
            seed=sensors.integer("seed", ge=0),
            hil=hil,
            current=CurrentSettings.from_config(section.section("current")) if section.has("current") else None,
            true_vehicle=true_vehicle,
        )

    def load_origin(self) -> Origin:
        """The local frame's origin named by ``[hil] origin`` (looked up next
        to this config file, then in configs/)."""
        if self.hil is None:
            raise self.section.error("hil", "missing (needed for the HIL link)")
        base = self.section.path.parent if self.section.path else None
        return Origin.from_config(Section.load(self.hil.origin, base).section("origin"))

    def build_vehicle(self, initial_pose: np.ndarray | None = None) -> SimulatedFalcon:
        pose = self.initial_pose if initial_pose is None else initial_pose
        current = None if self.current is None else self.current.build()
        return SimulatedFalcon(self.params, pose, self.initial_velocity, self.physics.dt, current=current,
                               thrusters=self.true_vehicle.thrusters)

    def build_sensors(self, noise: bool | None = None, seed: int | None = None) -> SensorSuite:
        rng = np.random.default_rng(self.seed if seed is None else seed)
        return SensorSuite.from_config(self.sensors, rng, self.noise if noise is None else noise)
