"""Build the simulated vehicle and its sensors from configs/sim.toml."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uuv_core.config import Section
from uuv_core.falcon import FalconParameters

from .sensors import SensorSuite
from .vehicle import PhysicsSettings, SimulatedFalcon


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

    @classmethod
    def load(cls, name: str | Path = "sim.toml") -> "SimConfig":
        section = Section.load(name)
        base = section.path.parent if section.path else None
        vehicle = section.section("vehicle")
        params = FalconParameters.from_config(Section.load(vehicle.string("file"), base))
        initial = section.section("initial")
        sensors = section.section("sensors")
        return cls(
            section=section,
            params=params,
            physics=PhysicsSettings.from_config(section.section("physics")),
            initial_pose=initial.vector("pose", 4),
            initial_velocity=initial.vector("velocity", 4),
            sensors=Section.load(sensors.string("file"), base),
            noise=sensors.boolean("noise"),
            seed=sensors.integer("seed", ge=0),
        )

    def build_vehicle(self, initial_pose: np.ndarray | None = None) -> SimulatedFalcon:
        pose = self.initial_pose if initial_pose is None else initial_pose
        return SimulatedFalcon(self.params, pose, self.initial_velocity, self.physics.dt)

    def build_sensors(self, noise: bool | None = None, seed: int | None = None) -> SensorSuite:
        rng = np.random.default_rng(self.seed if seed is None else seed)
        return SensorSuite.from_config(self.sensors, rng, self.noise if noise is None else noise)
