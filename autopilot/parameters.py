"""The vehicle side of the MAVLink parameter protocol (socket-free).

https://mavlink.io/en/services/parameter.html, as ground stations drive it:

* PARAM_REQUEST_LIST: every parameter is sent as PARAM_VALUE with its
  ``param_index`` and the total ``param_count``.  The spec asks the vehicle
  to pause between messages so the stream does not take the whole link;
  :meth:`ParameterServer.handle` only *queues* the stream and
  :meth:`ParameterServer.tick` sends up to ``burst`` of them per call (call it
  from the main loop, e.g. 5 per 20 ms tick = 250 parameters/s).  A new
  request restarts the stream from index 0 (as PX4 does).  GCSs re-request
  what they missed by index (QGroundControl does), which PARAM_REQUEST_READ
  answers at once.
* PARAM_REQUEST_READ: by index when ``param_index >= 0``, by name when it is
  -1 (negative).  An unknown name or index gets no PARAM_VALUE -- the spec
  has no way to say "no such parameter" other than a STATUSTEXT -- and the
  ``reject(name, reason)`` hook is called so the caller can send one.
* PARAM_SET: the value is checked (type, finite, integral for INT32, within
  [min, max], then the ``validator(name, value)`` hook, which the caller uses
  to check that the whole configuration still validates).  On success the
  value is stored, ``on_set(name, value)`` is called (if the value changed)
  and PARAM_VALUE carries the new value; on failure PARAM_VALUE carries the
  old, unchanged value ("the drone must acknowledge the PARAM_SET by
  broadcasting a PARAM_VALUE even if the write operation fails") and
  ``reject(name, reason)`` is called.  An unknown name has no current value to
  answer with: nothing is sent and ``reject`` is called.
* Messages addressed to another system or component are ignored
  (target 0 = broadcast is accepted, e.g. QGroundControl's MAV_COMP_ID_ALL).

Encoding: byte-wise (:mod:`uuv_core.mavlink.param_encoding`, PX4's, as the
autopilot's AUTOPILOT_VERSION advertises): an INT32 parameter 2 travels as
the float whose bits are the int32 2, with param_type MAV_PARAM_TYPE_INT32,
and an INT32 PARAM_SET is read the same way.  A PARAM_SET whose param_type
is REAL32 is accepted for an INT32 parameter when its value is integral
(pymavlink's ``param_set_send`` defaults to REAL32); any other type mismatch
is refused.  A received float32 is read back as the
shortest decimal that rounds to it (0.12f -> 0.12), so the configuration
gets the number the user typed, and range checks at the bounds are exact.

The parameter table of the autopilot is :func:`autopilot_parameters`, built
from a loaded ``configs/autopilot.toml`` dict: each parameter names the
dotted key it maps to ("sliding_mode.K1", "fuzzy.v_m[2]") or None for the
the failsafe and mission settings.  :meth:`ParameterServer.config`
gives the configuration dict with the current values applied.
"""
from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from uuv_core.config import KeyPathError, lookup_key, replace_key, split_key
from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.param_encoding import decode, encode

from .configuration import CONTROLLERS, GCS_ACTIONS

__all__ = [
    "ParameterDefinition", "ParameterServer", "autopilot_parameters", "apply_parameters",
    "validate_autopilot_config", "REAL32", "INT32", "CONTROLLER_CHOICES", "GCS_ACTIONS",
]

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
_INT32_MIN, _INT32_MAX = -(2 ** 31), 2 ** 31 - 1
#: CTL_TYPE values, in this order
CONTROLLER_CHOICES = CONTROLLERS

_NAME = re.compile(r"^[\x21-\x7e]{1,16}$")  # printable ASCII, no spaces, 1..16 chars


@dataclass(frozen=True)
class ParameterDefinition:
    """One parameter: its MAVLink identity, limits and where it lives.

    ``min``/``max`` are inclusive hard limits checked on PARAM_SET (the
    configuration's own validation runs after them through the server's
    ``validator``).  ``key`` is the dotted path into the autopilot config dict
    ("sliding_mode.K1", "fuzzy.v_m[0]" for a list element) or None for a
    runtime-only parameter.  ``choices``: for an INT32 enum whose config value
    is a string, the strings for 0, 1, 2...
    """

    name: str
    type: int
    default: float
    min: float
    max: float
    description: str
    key: str | None = None
    units: str = ""
    choices: tuple[str, ...] | None = None
    #: the vehicle's own fact, not a setting: PARAM_SET is refused
    read_only: bool = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"parameter name {self.name!r} must be 1-16 printable ASCII characters")
        if self.type not in (REAL32, INT32):
            raise ValueError(f"{self.name}: type must be MAV_PARAM_TYPE_REAL32 or _INT32, got {self.type!r}")
        for label in ("default", "min", "max"):
            value = getattr(self, label)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{self.name}: {label} must be a finite number, got {value!r}")
            if self.type == INT32 and (value != int(value) or not _INT32_MIN <= value <= _INT32_MAX):
                raise ValueError(f"{self.name}: {label} must be an int32 for an INT32 parameter, got {value!r}")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")
        if self.choices is not None:
            if self.type != INT32 or self.min != 0 or self.max != len(self.choices) - 1:
                raise ValueError(f"{self.name}: an enum needs type INT32 and range 0..{len(self.choices) - 1}")
        if self.key is not None:
            split_key(self.key)

    @property
    def is_integer(self) -> bool:
        return self.type == INT32

    def coerce(self, value: float) -> float | int:
        """The stored form of an accepted value: int for INT32, float for REAL32."""
        return int(value) if self.is_integer else float(value)

    def config_value(self, value: float | int) -> Any:
        """The value as the config file holds it (the enum string for choices)."""
        if self.choices is not None:
            return self.choices[int(value)]
        return self.coerce(value)


def apply_parameters(config: Mapping[str, Any], definitions: Iterable[ParameterDefinition],
                     values: Mapping[str, float | int]) -> dict[str, Any]:
    """A deep copy of ``config`` with each mapped parameter's value written to its key."""
    out = copy.deepcopy(dict(config))
    for d in definitions:
        if d.key is not None and d.name in values:
            out = replace_key(out, split_key(d.key), d.config_value(values[d.name]))
    return out


def validate_autopilot_config(config: Mapping[str, Any], path: str | Path | None = None) -> str | None:
    """None if ``config`` (an autopilot.toml dict) builds an AutopilotConfig, else the error.

    ``path`` is the file the dict came from (relative files such as the
    model's are resolved next to it; default: ``configs/``).
    """
    from uuv_core.config import ConfigError, Section

    from .configuration import AutopilotConfig

    section = Section(dict(config), Path(path).name if path else "autopilot.toml", "",
                      Path(path) if path else None)
    try:
        AutopilotConfig.from_section(section)
    except (ConfigError, ValueError) as exc:
        return str(exc)
    return None


def _wire_float(value: float) -> float:
    """A float32 from the wire as the shortest decimal that rounds to it."""
    f32 = np.float32(value)
    if not np.isfinite(f32):
        return float(f32)
    return float(str(f32))


class ParameterServer:
    """The parameter protocol for one component (see the module docstring).

    Parameters
    ----------
    definitions : sequence of ParameterDefinition
        The parameter table; its order is the ``param_index`` order, and it
        does not change while the server runs (the spec requires an
        invariant table).
    send : callable(MAVLink_message)
        Emits one message (the caller's link sends it).
    on_set : callable(name, value) or None
        Called after a PARAM_SET (or :meth:`set`) stored a *changed* value;
        may raise ValueError to refuse it (the old value is restored).
    validator : callable(name, value) -> str | None
        Extra check before storing; returns the reason to refuse, or None.
        :meth:`config_with` gives the whole configuration with the candidate
        applied, for validating it.
    reject : callable(name, reason) or None
        Called for every refused PARAM_SET and unknown read (turn it into a
        STATUSTEXT).
    system_id, component_id : int
        Our ids: messages targeted elsewhere are ignored.
    base_config : dict or None
        The loaded autopilot.toml dict that mapped parameters write into
        (:meth:`config`).
    burst : int
        PARAM_VALUEs sent per :meth:`tick` while streaming the list.
    """

    def __init__(self, definitions: Sequence[ParameterDefinition], send: Callable[[Any], None],
                 on_set: Callable[[str, float | int], None] | None = None, *,
                 validator: Callable[[str, float | int], str | None] | None = None,
                 reject: Callable[[str, str], None] | None = None,
                 system_id: int = 1, component_id: int = 1,
                 base_config: Mapping[str, Any] | None = None, burst: int = 5):
        defs = list(definitions)
        if len(defs) > 65535:
            raise ValueError("at most 65535 parameters fit param_count")
        names = [d.name for d in defs]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"duplicate parameter names: {sorted(dup)}")
        if burst < 1:
            raise ValueError("burst must be >= 1")
        self.definitions: tuple[ParameterDefinition, ...] = tuple(defs)
        self._index = {d.name: i for i, d in enumerate(defs)}
        self._values: dict[str, float | int] = {d.name: d.coerce(d.default) for d in defs}
        self._send = send
        self.on_set = on_set
        self.validator = validator
        self.reject = reject
        self.system_id = system_id
        self.component_id = component_id
        self.base_config = copy.deepcopy(dict(base_config)) if base_config is not None else None
        self.burst = burst
        self._stream_next: int | None = None  # next index of the PARAM_REQUEST_LIST stream

    # -- construction for the autopilot ------------------------------------
    @classmethod
    def for_autopilot(cls, config: Mapping[str, Any], send: Callable[[Any], None],
                      on_set: Callable[[str, float | int], None] | None = None, *,
                      reject: Callable[[str, str], None] | None = None,
                      config_path: str | Path | None = None, **kwargs) -> "ParameterServer":
        """The autopilot's table (:func:`autopilot_parameters`) with a validator
        that refuses any value for which the whole configuration no longer
        validates (:func:`validate_autopilot_config`)."""
        server: ParameterServer

        def validator(name: str, value: float | int) -> str | None:
            return validate_autopilot_config(server.config_with(name, value), config_path)

        server = cls(autopilot_parameters(config), send, on_set, validator=validator, reject=reject,
                     base_config=config, **kwargs)
        return server

    # -- values -------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.definitions)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float | int:
        return self._values[name]

    def get(self, name: str, default: Any = None) -> Any:
        return self._values.get(name, default)

    def values(self) -> dict[str, float | int]:
        """Every parameter's current value (int for INT32)."""
        return dict(self._values)

    def definition(self, name: str) -> ParameterDefinition:
        return self.definitions[self._index[name]]

    def config(self) -> dict[str, Any]:
        """The base configuration with every mapped parameter's current value."""
        if self.base_config is None:
            raise ValueError("this ParameterServer has no base_config")
        return apply_parameters(self.base_config, self.definitions, self._values)

    def config_with(self, name: str, value: float | int) -> dict[str, Any]:
        """:meth:`config` with ``name`` set to ``value`` (for validators)."""
        if self.base_config is None:
            raise ValueError("this ParameterServer has no base_config")
        values = dict(self._values)
        values[name] = self.definition(name).coerce(value)
        return apply_parameters(self.base_config, self.definitions, values)

    def check(self, name: str, value: float) -> str | None:
        """Why ``value`` cannot be stored in ``name`` (None if it can)."""
        if name not in self._index:
            return f"unknown parameter {name!r}"
        d = self.definition(name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            return f"{name}: value must be a number, got {value!r}"
        value = float(value)
        if not math.isfinite(value):
            return f"{name}: value must be finite, got {value}"
        if d.read_only:
            return f"{name}: read-only" if value != self._values[name] else None
        if d.is_integer and value != math.floor(value):
            return f"{name}: must be an integer, got {value!r}"
        if not d.min <= value <= d.max:
            return f"{name}: {value:g} is outside [{d.min:g}, {d.max:g}]"
        if self.validator is not None:
            reason = self.validator(name, d.coerce(value))
            if reason:
                return f"{name}: {reason}"
        return None

    def set(self, name: str, value: float) -> str | None:
        """Set a parameter locally (same checks as PARAM_SET) and broadcast the
        PARAM_VALUE (the spec: PARAM_VALUE whenever a parameter changes).
        Returns None on success, else the reason (nothing is sent then)."""
        reason = self._store(name, value)
        if reason is None:
            self._send_value(self._index[name])
        return reason

    def _store(self, name: str, value: float) -> str | None:
        reason = self.check(name, value)
        if reason is not None:
            return reason
        d = self.definition(name)
        new = d.coerce(value)
        old = self._values[name]
        if new == old:
            return None
        self._values[name] = new
        if self.on_set is not None:
            try:
                self.on_set(name, new)
            except ValueError as exc:
                self._values[name] = old
                return f"{name}: {exc}"
        return None

    # -- protocol -------------------------------------------------------------
    def _addressed_to_us(self, msg) -> bool:
        return (msg.target_system in (0, self.system_id)
                and msg.target_component in (0, self.component_id))

    def handle(self, msg) -> bool:
        """Process one received message; True if it was a parameter message for us."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if not self._addressed_to_us(msg):
            return False
        if kind == "PARAM_REQUEST_LIST":
            self._stream_next = 0 if self.definitions else None
        elif kind == "PARAM_REQUEST_READ":
            self._handle_read(msg)
        else:
            self._handle_set(msg)
        return True

    def _handle_read(self, msg) -> None:
        index = int(msg.param_index)
        if index >= 0:
            if index >= len(self.definitions):
                self._reject(f"#{index}", f"no parameter with index {index} (count {len(self.definitions)})")
                return
            self._send_value(index)
            return
        name = decode_text(msg.param_id)
        if name not in self._index:
            self._reject(name, f"unknown parameter {name!r}")
            return
        self._send_value(self._index[name])

    def _handle_set(self, msg) -> None:
        name = decode_text(msg.param_id)
        if name not in self._index:
            self._reject(name, f"unknown parameter {name!r}")  # no current value to answer with
            return
        d = self.definition(name)
        ptype = int(msg.param_type)
        value = decode(msg.param_value, INT32) if ptype == INT32 else _wire_float(msg.param_value)
        if ptype == d.type or (d.is_integer and ptype == REAL32):
            reason = self._store(name, value)
        else:
            reason = f"{name}: param_type {ptype} does not match the parameter's type {d.type}"
        if reason is not None:
            self._reject(name, reason)
        self._send_value(self._index[name])  # the new value, or the old one if refused

    def _reject(self, name: str, reason: str) -> None:
        if self.reject is not None:
            self.reject(name, reason)

    def _send_value(self, index: int) -> None:
        d = self.definitions[index]
        self._send(mavlink.MAVLink_param_value_message(
            d.name.encode("ascii"), encode(self._values[d.name], d.type), d.type, len(self.definitions), index))

    # -- pacing the list stream ------------------------------------------------
    def pending(self) -> int:
        """PARAM_VALUEs of the list stream not sent yet."""
        return 0 if self._stream_next is None else len(self.definitions) - self._stream_next

    def tick(self, limit: int | None = None) -> int:
        """Send up to ``limit`` (default ``burst``) PARAM_VALUEs of the list
        stream; returns how many were sent."""
        if self._stream_next is None:
            return 0
        n = self.burst if limit is None else max(0, int(limit))
        sent = 0
        while sent < n and self._stream_next is not None:
            index = self._stream_next
            self._stream_next = index + 1 if index + 1 < len(self.definitions) else None
            self._send_value(index)
            sent += 1
        return sent


# ---------------------------------------------------------------------------
# The autopilot's parameter table, from the modules' specs
# ---------------------------------------------------------------------------
def _groups():
    """Every module's parameter specs, in param_index order."""
    from . import (constrained_allocation, disturbance_observer, estimator, fuzzy_velocity, kinematic_control, mpc,
                   reference_governor, robust_cascade, robust_sliding_mode, sliding_mode)
    from .configuration import CONTROL_PARAMS, FAILSAFE_PARAMS, MANUAL_PARAMS, MISSION_PARAMS, OFFBOARD_PARAMS

    return (CONTROL_PARAMS, kinematic_control.PARAMS, fuzzy_velocity.PARAMS, sliding_mode.PARAMS, mpc.PARAMS,
            FAILSAFE_PARAMS, MISSION_PARAMS, robust_cascade.PARAMS, constrained_allocation.PARAMS,
            robust_sliding_mode.PARAMS, reference_governor.PARAMS, disturbance_observer.PARAMS, MANUAL_PARAMS,
            OFFBOARD_PARAMS, estimator.PARAMS)


def autopilot_parameters(config: Mapping[str, Any]) -> list[ParameterDefinition]:
    """The autopilot's parameter table from a loaded configs/autopilot.toml dict.

    One parameter per spec with a MAVLink name in the modules' parameter
    groups (:mod:`uuv_core.params`): the controller choice CTL_TYPE, every
    gain of [kinematic], [fuzzy] and [sliding_mode], the main [mpc] ones, the
    failsafe and mission settings.  Ranges are the specs'; defaults are the
    config's values (the range is widened to include a configured value
    outside it, so that any valid configuration loads).  A config key that
    is missing or not a number (e.g. a per-thruster ``r_thrust`` list) has no
    parameter.
    """
    defs: list[ParameterDefinition] = []
    for group in _groups():
        for spec in group.tunable():
            key = f"{group.section}.{spec.key}"
            try:
                raw = lookup_key(config, split_key(key))
            except KeyPathError:
                continue
            if spec.choices is not None:
                if raw not in spec.choices:
                    continue
                default: float = spec.choices.index(raw)
                lo, hi = 0, len(spec.choices) - 1
            elif isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
                continue
            elif spec.integer and raw != int(raw):
                continue
            else:
                default = int(raw) if spec.integer else float(raw)
                lo = min(spec.min, default) if spec.min is not None else default
                hi = max(spec.max, default) if spec.max is not None else default
            kind = INT32 if (spec.integer or spec.choices is not None) else REAL32
            if kind == INT32:
                lo, hi = int(lo), int(hi)
            defs.append(ParameterDefinition(spec.name, kind, default, lo, hi, spec.description, key, spec.unit,
                                            spec.choices))
    return defs + list(IDENTITY)


#: Read-only facts QGroundControl's PX4 plugin reads when it checks that the
#: vehicle is set up: the airframe class, the pilot input, the inertial and
#: magnetic sensors' device ids (those of PX4's simulated sensors).
IDENTITY = tuple(ParameterDefinition(name, INT32, value, value, value, description, read_only=True)
                 for name, value, description in (
    ("SYS_AUTOSTART", 60000, "Airframe: an underwater vehicle (PX4's 60000 series)"),
    ("COM_RC_IN_MODE", 1, "Pilot input: MANUAL_CONTROL from the ground station (joystick), no RC"),
    ("CAL_GYRO0_ID", 1310988, "Gyro device id (simulated)"),
    ("CAL_ACC0_ID", 1310988, "Accelerometer device id (simulated)"),
    ("CAL_MAG0_ID", 197388, "Magnetometer device id (simulated)"),
))
