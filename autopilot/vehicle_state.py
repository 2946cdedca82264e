"""The plain data the autopilot's modules share, and what they emit.

:class:`VehicleState` is the vehicle's status as the modules see it (armed,
mode, the last step's time, thrust and control outputs): the commander, the
navigator, the flight control and the telemetry read and write it, as PX4's
modules share ``vehicle_status`` and ``actuator_outputs``.

Nothing in the core sends: every module writes what it has to say into one
:class:`Outbox` (messages for the ground stations, for the simulator, and
lines for the program's log), and the program drains it after each input.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.modes import Mode

from .telemetry import statustext

NAN = float("nan")


@dataclass
class VehicleState:
    armed: bool = False
    mode: Mode = Mode.HOLD
    #: HEARTBEAT.base_mode flags of the mode flown (autopilot/modes/base.py), set on entry
    mode_flags: int = 0
    #: simulation time of the last control step (s, and as HIL_SENSOR.time_usec)
    sim_time: float = 0.0
    time_usec: int = 0
    #: wall time of the last sensor batch (None: none yet)
    last_tick_wall: float | None = None
    #: the sensor stream fell silent (FS_SENS_TOUT)
    sensors_lost: bool = False
    #: thrust sent to the simulator, and demanded by the controller before saturation
    T_applied: np.ndarray = field(default_factory=lambda: np.zeros(5))
    T_demand: np.ndarray = field(default_factory=lambda: np.zeros(5))
    #: the kinematic law's commanded velocity, the reference pose and its rate
    v_c: np.ndarray = field(default_factory=lambda: np.zeros(4))
    p_ref: np.ndarray | None = None
    v_ref_world: np.ndarray | None = None
    #: the path time of the reference the controller tracked at the last step
    #: (behind the reference clock by a reference governor's lag)
    t_path: float = NAN
    #: the mission's pose at the reference clock's time (p_ref is on the path's)
    p_mission: np.ndarray | None = None
    #: the reference clock's time minus t_path, s
    path_lag: float = NAN
    #: compute times of the last step, us
    controller_us: float = NAN
    estimator_us: float = NAN
    autopilot_us: float = NAN


@dataclass
class Output:
    """What one input to the core produced, in order."""

    gcs: list = field(default_factory=list)
    sim: list = field(default_factory=list)
    log: list[str] = field(default_factory=list)

    @property
    def statustexts(self) -> list[str]:
        return [decode_text(m.text) for m in self.gcs if m.get_type() == "STATUSTEXT"]


class Outbox:
    def __init__(self):
        self._out = Output()
        self.sent_gcs = 0

    def to_gcs(self, msg) -> None:
        self.sent_gcs += 1
        self._out.gcs.append(msg)

    def to_sim(self, msg) -> None:
        self._out.sim.append(msg)

    def note(self, line: str) -> None:
        """A line for the program's log only."""
        self._out.log.append(line)

    def status(self, severity: int, text: str) -> None:
        """STATUSTEXT to the ground stations (50 characters), and the whole line to the log."""
        self.to_gcs(statustext(severity, text))
        self.note(text)

    def drain(self) -> Output:
        out, self._out = self._out, Output()
        return out
