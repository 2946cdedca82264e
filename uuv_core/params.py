"""Parameter specs: each module declares its tunable values once, beside it.

A :class:`Param` is one value of a module's config table: its key there,
its MAVLink parameter name (or None for a value the ground station does not
tune), its default, its range, unit and description -- what PX4's module
parameter YAML holds.  A module's :class:`ParamGroup` reads and validates its
table from these specs (a key the file leaves out takes the default), and
the autopilot's MAVLink parameter table is built from the same specs, so the
config file, the validation and the ground station's view cannot disagree.

A key ``"v_m[2]"`` names one element of a list value ``v_m``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .config import ConfigError, Section, split_key


@dataclass(frozen=True)
class Param:
    key: str
    name: str | None
    default: float | int | str
    min: float | None = None
    max: float | None = None
    unit: str = ""
    description: str = ""
    integer: bool = False
    #: the allowed strings of a choice; the MAVLink parameter is their index
    choices: tuple[str, ...] | None = None
    #: the bound itself is excluded (a value must be > min, < max)
    min_open: bool = False
    max_open: bool = False

    def __post_init__(self):
        if len(split_key(self.key)) != 1:
            raise ValueError(f"{self.key!r}: a spec's key is one key of its table (or one element, 'name[i]')")

    @property
    def base_key(self) -> str:
        """The table's key (``v_m`` for ``v_m[2]``)."""
        return split_key(self.key)[0][0]

    @property
    def index(self) -> int | None:
        """The list element the key names (2 for ``v_m[2]``), or None."""
        return split_key(self.key)[0][1]

    def check(self, value: Any) -> str | None:
        """Why ``value`` is not allowed (None if it is)."""
        if self.choices is not None:
            return None if value in self.choices else f"must be one of {', '.join(self.choices)}, got {value!r}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be {'an integer' if self.integer else 'a number'}, got {value!r}"
        if self.integer and not isinstance(value, int):
            return f"must be an integer, got {value!r}"
        if not math.isfinite(value):
            return f"must be finite, got {value}"
        if self.min is not None and (value <= self.min if self.min_open else value < self.min):
            return f"must be {'>' if self.min_open else '>='} {self.min:g}, got {value}"
        if self.max is not None and (value >= self.max if self.max_open else value > self.max):
            return f"must be {'<' if self.max_open else '<='} {self.max:g}, got {value}"
        return None


@dataclass(frozen=True)
class ParamGroup:
    """The specs of one config table (``section``: its name in the file)."""

    section: str
    params: tuple[Param, ...]

    def __post_init__(self):
        for p in self.params:
            problem = p.check(p.default)
            if problem:
                raise ValueError(f"{self.section}.{p.key}: default {problem}")

    def read(self, table: Section) -> dict[str, Any]:
        """The table's values by key (list elements gathered into their list),
        each checked against its spec; a missing key takes its default."""
        values: dict[str, Any] = {}
        lists: dict[str, list[Param]] = {}
        for p in self.params:
            if p.index is not None:
                lists.setdefault(p.base_key, []).append(p)
                continue
            raw = table.to_dict().get(p.key, p.default)
            problem = p.check(raw)
            if problem:
                raise table.error(p.key, problem)
            values[p.key] = float(raw) if not (p.integer or p.choices) else raw
        for key, elements in lists.items():
            elements = sorted(elements, key=lambda q: q.index)
            raw = table.to_dict().get(key, [q.default for q in elements])
            if not isinstance(raw, list) or len(raw) != len(elements):
                raise table.error(key, f"must be a list of {len(elements)} numbers, got {raw!r}")
            for q, item in zip(elements, raw):
                problem = q.check(item)
                if problem:
                    raise table.error(q.key, problem)
            values[key] = [float(x) for x in raw]
        return values

    def tunable(self) -> tuple[Param, ...]:
        """The specs that are MAVLink parameters."""
        return tuple(p for p in self.params if p.name is not None)


def read_group(config: Section, group: ParamGroup) -> dict[str, Any]:
    """``group`` read from its table of ``config`` (the whole file)."""
    if not config.has(group.section):
        raise ConfigError(f"{config.source}: {group.section}: missing")
    return group.read(config.section(group.section))
