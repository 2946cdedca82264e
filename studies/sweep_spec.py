"""A sweep specification (TOML) and the runs it plans.

A spec names the controllers, the scenario and mission length, and the
config keys to vary, each as a dotted key of one program's config file
prefixed by the program: ``autopilot.kinematic.k`` is ``[kinematic] k`` of
configs/autopilot.toml, ``sim.current.speed`` is ``[current] speed`` of
configs/sim.toml.  A run's values reach the configs as ``SECTION.KEY=VALUE``
overrides (:meth:`uuv_core.config.Section.with_overrides`), so they are
validated exactly as the files are; every planned run's configs are built
once when the spec is loaded, so a bad value is an error before anything
flies.

Top-level keys::

    name = "robustness"          # the report's title and the --results marker
    seed = 2024                  # every run's noise seed and every draw derive from it
    duration = 100.0             # s of mission (default 100, the paper's)
    scenario = "noise"           # "noise" (the paper's sensor noise, default) or "constrained"
    controllers = ["fbstt", "bstt", "mpc"]
    seeds = 1                    # noise seeds per case (a count, derived), or a list of seeds
    autopilot = "autopilot.toml" # the base configs the overrides apply to
    sim = "sim.toml"
    mission = "study.toml"       # the file whose [mission] table is the helix
    keep_trajectories = false    # keep each run's path (every 0.5 s) for the tracking figure

Tables (each optional):

- ``[overrides]``: ``key = value`` applied to every run (not a column);
- ``[[case]]``: named cases, ``label = "..."`` plus ``key = value`` pairs;
- ``[grid]``: ``key = [values]``, the Cartesian product (times the cases);
- ``[draws]``: Monte-Carlo draws, ``count = N`` (or ``{fbstt = 100, mpc = 20}``)
  per controller and case, plus ``[draws."KEY"]`` tables: ``distribution =
  "uniform"`` (``low``, ``high``), ``"normal"`` (``mean``, ``std``, optional
  ``low``/``high`` clip) or ``"choice"`` (``values``).  A list-valued key
  (``sim.true_vehicle.thruster_efficiency``) takes one of ``broadcast = N``
  (one draw written into all N elements) or ``elements = N`` (N independent
  draws from the distribution, one per element; the table's entry is the
  list);
- ``[report]``: ``heatmap = [KEY_X, KEY_Y]`` (default the first two swept
  keys), ``bins = 4`` (for axes of more distinct values than that).

Derived keys, set like any other key (overrides, cases, grid, draws) but
written into a config key rather than being one: the vehicle's start
relative to the helix's first point (x_0, y_0) (``[mission] start`` of the
mission file), ``sim.initial.offset`` = d (m, >= 0) and
``sim.initial.offset_bearing`` = theta (deg from north, clockwise, from the
helix's first point to the vehicle), give

    sim.initial.pose = [x_0 + d cos theta, y_0 + d sin theta, z, psi]

with z, psi of the base ``[initial] pose``; the one not set keeps the base
pose's value (configs/sim.toml against configs/study.toml: d = 10 m,
theta = 270 deg, the paper's start 10 m west of the helix).  Neither can be
set with ``sim.initial.pose`` itself.

Reproducibility: run seeds and drawn values come from
:class:`numpy.random.SeedSequence` keyed by the spec seed, the draw index,
the replicate index and the key's name -- never by worker or completion
order -- so the same spec gives the same runs on any number of workers.  The
seeds do not depend on the controller or the case (common random numbers:
every controller and case meets the same noise), and draw ``i`` is the same
for every controller (the MPC's 20 draws are the FBSTT's first 20).  A key
with ``elements = N`` takes N successive numbers from its stream, so its
first element is the number ``broadcast = N`` would write.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.configuration import CONTROLLERS, AutopilotConfig
from sim_vehicle.configuration import SimConfig
from uuv_core.config import ConfigError, KeyPathError, Section, lookup_key, resolve_config_path

from .closed_loop import SCENARIOS

PROGRAMS = ("autopilot", "sim")
DISTRIBUTIONS = ("uniform", "normal", "choice")
#: the derived keys (module docstring): the start's distance, m, and bearing, deg, from the helix's first point
OFFSET, OFFSET_BEARING = "sim.initial.offset", "sim.initial.offset_bearing"
DERIVED = (OFFSET, OFFSET_BEARING)
#: the config key the derived keys are written into
POSE = "sim.initial.pose"
_TOP_KEYS = {"name", "seed", "duration", "scenario", "controllers", "seeds", "autopilot", "sim", "mission",
             "keep_trajectories", "overrides", "case", "grid", "draws", "report"}
#: SeedSequence spawn-key streams: drawn values, run seeds
_DRAW_STREAM, _SEED_STREAM = 0, 1


class SpecError(ConfigError):
    """The sweep spec is invalid; the message names the file and the key."""


@dataclass(frozen=True)
class Draw:
    """One Monte-Carlo distribution over one key."""

    key: str
    distribution: str
    params: dict[str, Any]
    broadcast: int = 0  #: 0: the value as drawn; N: a list of N copies of one draw
    elements: int = 0  #: 0: one draw; N: a list of N independent draws

    def sample(self, rng: np.random.Generator) -> Any:
        """The key's value in the table: one draw, or with ``elements`` = N the
        list of N successive draws from ``rng``."""
        if self.elements:
            return [self._sample_one(rng) for _ in range(self.elements)]
        return self._sample_one(rng)

    def _sample_one(self, rng: np.random.Generator) -> Any:
        p = self.params
        if self.distribution == "uniform":
            value: Any = float(rng.uniform(p["low"], p["high"]))
        elif self.distribution == "normal":
            value = float(np.clip(rng.normal(p["mean"], p["std"]), p.get("low", -math.inf), p.get("high", math.inf)))
        else:
            value = p["values"][int(rng.integers(len(p["values"])))]
        return value

    def at(self, value: Any) -> Any:
        """The table's value with every element at ``value`` (an end of the range)."""
        return [value] * self.elements if self.elements else value

    def as_override(self, value: Any) -> Any:
        """The config value of the table's ``value``: N copies with ``broadcast``, else itself."""
        return [value] * self.broadcast if self.broadcast else value


@dataclass(frozen=True)
class Run:
    """One mission of a sweep: everything that decides its result."""

    index: int  #: position in the plan (the table's order)
    controller: str
    seed: int
    case: str  #: the [[case]] label ("" without cases)
    draw: int  #: draw index (0 without draws)
    values: dict[str, Any]  #: swept key -> value (the table's columns)
    overrides: dict[str, Any]  #: every override of the run (swept + fixed + the current's seed)
    scenario: str
    duration: float
    keep_trajectory: bool
    base: dict[str, Any]  #: base config names and contents (part of the run's identity)

    @property
    def run_id(self) -> str:
        """A hash of the run's full input: a run with this id has the same result."""
        identity = {"controller": self.controller, "seed": self.seed, "scenario": self.scenario,
                    "duration": self.duration, "overrides": self.overrides,
                    "keep_trajectory": self.keep_trajectory, "base": self.base}
        text = json.dumps(identity, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:20]

    def program_overrides(self, program: str) -> list[str]:
        """``SECTION.KEY=VALUE`` strings for one program's config."""
        prefix = program + "."
        return [f"{key[len(prefix):]}={toml_value(value)}" for key, value in sorted(self.overrides.items())
                if key.startswith(prefix)]

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "controller": self.controller, "seed": self.seed, "case": self.case,
                "draw": self.draw, "values": self.values, "overrides": self.overrides, "scenario": self.scenario,
                "duration": self.duration, "keep_trajectory": self.keep_trajectory, "base": self.base}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Run":
        return cls(**data)


@dataclass
class SweepSpec:
    name: str
    source: str
    seed: int
    duration: float
    scenario: str
    controllers: list[str]
    seeds: list[int] | int
    autopilot: str
    sim: str
    mission: str
    keep_trajectories: bool
    fixed: dict[str, Any]
    cases: list[tuple[str, dict[str, Any]]]
    grid: dict[str, list[Any]]
    draws: list[Draw]
    draw_count: dict[str, int]
    heatmap: list[str]
    bins: int
    base_values: dict[str, Any] = field(default_factory=dict)
    #: the helix's first point (x_0, y_0), the base [initial] pose and the derived keys'
    #: base values (set when a derived key is used)
    path_start: tuple[float, float] = (0.0, 0.0)
    base_pose: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    derived_base: dict[str, float] = field(default_factory=dict)

    @property
    def swept_keys(self) -> list[str]:
        keys: list[str] = []
        for _, values in self.cases:
            keys += [k for k in values if k not in keys]
        return keys + list(self.grid) + [d.key for d in self.draws]

    @property
    def has_cases(self) -> bool:
        return bool(self.cases)

    def plan(self) -> list[Run]:
        """Every run, in table order: controller, case, grid point, draw, replicate."""
        base = self.base_identity()
        grid_points = [dict(zip(self.grid, combo)) for combo in itertools.product(*self.grid.values())]
        cases = self.cases or [("", {})]
        replicates = self.seeds if isinstance(self.seeds, list) else list(range(self.seeds))
        runs: list[Run] = []
        for controller in self.controllers:
            for label, case_values in cases:
                for point in grid_points:
                    for d in range(self.draw_count.get(controller, 1) if self.draws else 1):
                        drawn = {draw.key: draw.sample(_rng(self.seed, _DRAW_STREAM, d, _key_number(draw.key)))
                                 for draw in self.draws}
                        for j, replicate in enumerate(replicates):
                            seed = replicate if isinstance(self.seeds, list) else _derived_seed(self.seed, d, j)
                            values = {k: self.base_values[k] for k in self.swept_keys}
                            values.update(case_values)
                            values.update(point)
                            values.update(drawn)
                            overrides = dict(self.fixed)
                            for key, value in values.items():
                                if key in case_values or key in point:
                                    overrides[key] = value
                            for draw in self.draws:
                                overrides[draw.key] = draw.as_override(drawn[draw.key])
                            overrides = self.derive(overrides)
                            overrides.setdefault("sim.current.seed", seed)
                            runs.append(Run(len(runs), controller, seed, label, d, values, overrides,
                                            self.scenario, self.duration, self.keep_trajectories, base))
        return runs

    def derive(self, overrides: dict[str, Any]) -> dict[str, Any]:
        """``overrides`` with the derived keys replaced by the config key they set:
        ``sim.initial.pose`` = [x_0 + d cos theta, y_0 + d sin theta, z, psi] (module docstring)."""
        if not any(key in overrides for key in DERIVED):
            return overrides
        values = {key: overrides.get(key, self.derived_base[key]) for key in DERIVED}
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise SpecError(f"{self.source}: {key}: must be a finite number, got {value!r}")
        if values[OFFSET] < 0.0:
            raise SpecError(f"{self.source}: {OFFSET}: must be >= 0 (a distance, m), got {values[OFFSET]!r}")
        d, theta = float(values[OFFSET]), math.radians(values[OFFSET_BEARING])
        x_0, y_0 = self.path_start
        derived = {key: value for key, value in overrides.items() if key not in DERIVED}
        derived[POSE] = [x_0 + d * math.cos(theta), y_0 + d * math.sin(theta),
                         float(self.base_pose[2]), float(self.base_pose[3])]
        return derived

    def base_identity(self) -> dict[str, Any]:
        """The base configs' names and contents (a run's result depends on them)."""
        identity = {}
        for program, name in (("autopilot", self.autopilot), ("sim", self.sim), ("mission", self.mission)):
            section = Section.load(name)
            identity[program] = {"name": name, "data": section.to_dict()}
        return identity

    def extremes(self, runs: list[Run]) -> list[Run]:
        """The first run with each draw at each end of its range (``low``,
        ``high``, every ``values`` entry), so a range that reaches an invalid
        value fails on load even when no draw of this seed lands there."""
        probes = []
        for draw in self.draws:
            ends = draw.params["values"] if draw.distribution == "choice" else [
                draw.params[end] for end in ("low", "high") if end in draw.params]
            for value in ends:
                run = runs[0]
                values = run.values | {draw.key: draw.at(value)}
                overrides = run.overrides | {draw.key: draw.as_override(draw.at(value))}
                derived = {key: v for key, v in (values | self.fixed).items() if key in DERIVED}
                if derived:
                    overrides = self.derive({k: v for k, v in overrides.items() if k != POSE} | derived)
                probes.append(Run(**(run.to_dict() | {"values": values, "overrides": overrides})))
        return probes

    def validate_runs(self, runs: list[Run]) -> None:
        """Build each distinct run's configs once, so a bad value fails now, naming the key."""
        seen: set[tuple] = set()
        for run in self.extremes(runs) + runs:
            signature = tuple(sorted((k, json.dumps(v)) for k, v in run.overrides.items() if k != "sim.current.seed"))
            if signature in seen:
                continue
            seen.add(signature)
            try:
                build_configs(self.autopilot, self.sim, run)
            except ConfigError as exc:
                shown = ", ".join(f"{k} = {toml_value(v)}" for k, v in run.overrides.items() if k != "sim.current.seed")
                raise SpecError(f"{self.source}: run {run.index} ({run.controller}; {shown}): {exc}") from exc


def build_configs(autopilot: str, sim: str, run: Run) -> tuple[AutopilotConfig, SimConfig]:
    """The run's autopilot and simulator configs: the base files with its overrides."""
    ap = AutopilotConfig.from_section(Section.load(autopilot).with_overrides(run.program_overrides("autopilot")))
    return ap, SimConfig.load(sim, run.program_overrides("sim"))


def toml_value(value: Any) -> str:
    """``value`` as TOML text (the VALUE of a ``SECTION.KEY=VALUE`` override)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as a TOML value")


def _key_number(key: str) -> int:
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:4], "little")


def _rng(seed: int, *spawn_key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=spawn_key))


def _derived_seed(seed: int, draw: int, replicate: int) -> int:
    """Run seed of draw ``draw``, replicate ``replicate``: < 2**31, from the spec seed alone."""
    state = np.random.SeedSequence(seed, spawn_key=(_SEED_STREAM, draw, replicate)).generate_state(1)[0]
    return int(state) & 0x7FFF_FFFF


# -- loading ---------------------------------------------------------------

def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec (a path, or a name among configs/sweeps/)."""
    try:
        resolved = resolve_config_path(path, None)
    except ConfigError:
        resolved = resolve_config_path(Path("sweeps") / Path(path).name, None)
    try:
        with open(resolved, "rb") as handle:
            data = tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{resolved.name}: not valid TOML: {exc}") from exc
    return parse_spec(data, resolved.name)


def parse_spec(data: dict[str, Any], source: str = "<spec>") -> SweepSpec:
    """Validate a spec's data; every error is a :class:`SpecError` naming ``source`` and the key."""
    try:
        return _parse_spec(data, source)
    except SpecError:
        raise
    except ConfigError as exc:
        raise SpecError(str(exc)) from exc


def _parse_spec(data: dict[str, Any], source: str) -> SweepSpec:
    def error(key: str, message: str) -> SpecError:
        return SpecError(f"{source}: {key}: {message}")

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise error(unknown[0], f"unknown key; a spec has {', '.join(sorted(_TOP_KEYS))}")
    top = Section(data, source)
    name = top.string("name", default=Path(source).stem)
    if not name or not all(c.isalnum() or c in "-_" for c in name):
        raise error("name", f"must be letters, digits, - and _ (it marks the --results section), got {name!r}")
    seed = top.integer("seed", ge=0, default=0)
    duration = top.number("duration", gt=0.0, default=100.0)
    scenario = top.string("scenario", choices=SCENARIOS, default="noise")
    controllers = top.strings("controllers", choices=CONTROLLERS)
    if len(set(controllers)) != len(controllers):
        raise error("controllers", f"lists a controller twice: {controllers}")
    seeds_raw = data.get("seeds", 1)
    if isinstance(seeds_raw, list):
        if not seeds_raw or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31
                                    for s in seeds_raw):
            raise error("seeds", f"must be a count or a non-empty list of integers in [0, 2**31), got {seeds_raw!r}")
        seeds: list[int] | int = list(seeds_raw)
    else:
        seeds = top.integer("seeds", ge=1, default=1)
    autopilot = top.string("autopilot", default="autopilot.toml")
    sim = top.string("sim", default="sim.toml")
    mission = top.string("mission", default="study.toml")
    for key, file in (("autopilot", autopilot), ("sim", sim), ("mission", mission)):
        try:
            resolve_config_path(file)
        except ConfigError as exc:
            raise error(key, str(exc)) from exc
    keep = top.boolean("keep_trajectories", default=False)

    base_sections = {"autopilot": Section.load(autopilot), "sim": Section.load(sim)}
    derived: dict[str, Any] = {}

    def derived_base(where: str) -> dict[str, Any]:
        """The helix's first point, the base pose and the derived keys' base values (module docstring)."""
        if not derived:
            try:
                pose = base_sections["sim"].section("initial").vector("pose", 4)
                start = Section.load(mission).section("mission").vector("start", 4)
            except ConfigError as exc:
                raise error(where, f"needs the base [initial] pose and the helix's [mission] start: {exc}") from exc
            dx, dy = float(pose[0] - start[0]), float(pose[1] - start[1])
            derived.update(path_start=(float(start[0]), float(start[1])), base_pose=tuple(float(p) for p in pose),
                           values={OFFSET: math.hypot(dx, dy),
                                   OFFSET_BEARING: math.degrees(math.atan2(dy, dx)) % 360.0})
        return derived

    def check_key(where: str, key: str) -> Any:
        """The base value of a swept key (an error naming ``where`` if it is not a config key)."""
        if key in DERIVED:
            return derived_base(where)["values"][key]
        program, _, rest = key.partition(".")
        if program not in PROGRAMS or not rest:
            raise error(where, f"must start with one of {', '.join(p + '.' for p in PROGRAMS)}, got {key!r}")
        parts = rest.split(".")
        try:
            value = lookup_key(base_sections[program].to_dict(), parts)
        except KeyPathError as exc:
            known = ", ".join(sorted(exc.node)) if isinstance(exc.node, dict) else "no keys"
            at = ".".join([program] + parts[:exc.depth])
            raise error(where, f"{key!r} is not a key of {base_sections[program].source} ({at} has {known})") from None
        if isinstance(value, dict):
            raise error(where, f"{key!r} is a table; sweep one of its keys ({', '.join(sorted(value))})")
        return value

    def table(key: str) -> dict[str, Any]:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise error(key, f"must be a table, got {value!r}")
        return value

    fixed = {}
    for key, value in table("overrides").items():
        check_key(f"overrides.{key}", key)
        fixed[key] = value

    cases: list[tuple[str, dict[str, Any]]] = []
    raw_cases = data.get("case", [])
    if not isinstance(raw_cases, list) or not all(isinstance(c, dict) for c in raw_cases):
        raise error("case", "must be an array of tables ([[case]])")
    for i, raw in enumerate(raw_cases):
        label = raw.get("label", f"case {i + 1}")
        if not isinstance(label, str) or not label:
            raise error(f"case[{i}].label", f"must be a non-empty string, got {label!r}")
        values = {}
        for key, value in raw.items():
            if key != "label":
                check_key(f"case[{i}].{key}", key)
                values[key] = value
        cases.append((label, values))
    labels = [label for label, _ in cases]
    if len(set(labels)) != len(labels):
        raise error("case", f"labels must differ, got {labels}")

    grid = {}
    for key, values in table("grid").items():
        check_key(f"grid.{key}", key)
        if not isinstance(values, list) or not values:
            raise error(f"grid.{key}", f"must be a non-empty list of values, got {values!r}")
        grid[key] = values

    draws, draw_count = [], {}
    raw_draws = table("draws")
    for key, raw in raw_draws.items():
        if key == "count":
            continue
        where = f"draws.{key}"
        base = check_key(where, key)
        if not isinstance(raw, dict):
            raise error(where, f"must be a table (distribution = ...), got {raw!r}")
        draws.append(_parse_draw(Section(raw, source, where), key, base))
    if draws:
        count = raw_draws.get("count")
        if isinstance(count, dict):
            for c in controllers:
                if c not in count:
                    raise error("draws.count", f"gives no count for controller {c!r}")
            draw_count = {c: Section(count, source, "draws.count").integer(c, ge=1) for c in controllers}
        else:
            n = Section(raw_draws, source, "draws").integer("count", ge=1)
            draw_count = {c: n for c in controllers}
    elif "count" in raw_draws:
        raise error("draws.count", "given but no key is drawn (add [draws.\"KEY\"] tables)")

    seen: dict[str, str] = {}
    for origin, keys in (("case", {k for _, v in cases for k in v}), ("grid", set(grid)),
                         ("draws", {d.key for d in draws}), ("overrides", set(fixed))):
        for key in keys:
            if key in seen:
                raise error(f"{origin}.{key}", f"is also set in [{seen[key]}]; a key is set in one place")
            seen[key] = origin
    for key in DERIVED:
        if key in seen and POSE in seen:
            raise error(f"{seen[key]}.{key}", f"derives {POSE}, which [{seen[POSE]}] also sets; set one of them")

    report = Section(table("report"), source, "report")
    unknown = sorted(set(report.keys()) - {"heatmap", "bins"})
    if unknown:
        raise error(f"report.{unknown[0]}", "unknown key; [report] has heatmap, bins")
    spec = SweepSpec(name, source, seed, duration, scenario, controllers, seeds, autopilot, sim, mission, keep,
                     fixed, cases, grid, draws, draw_count, [], report.integer("bins", ge=2, le=20, default=4))
    swept = spec.swept_keys
    if report.has("heatmap"):
        axes = report.strings("heatmap")
        if len(axes) != 2 or axes[0] == axes[1]:
            raise error("report.heatmap", f"must name two different swept keys, got {axes}")
        for axis in axes:
            if axis not in swept:
                raise error("report.heatmap", f"{axis!r} is not swept; swept keys: {', '.join(swept) or 'none'}")
        spec.heatmap = axes
    else:
        spec.heatmap = swept[:2]
    spec.base_values = {key: check_key(key, key) for key in swept}
    if derived:
        spec.path_start, spec.base_pose = derived["path_start"], derived["base_pose"]
        spec.derived_base = derived["values"]
    spec.validate_runs(spec.plan())
    return spec


def _parse_draw(section: Section, key: str, base: Any) -> Draw:
    distribution = section.string("distribution", choices=DISTRIBUTIONS)
    allowed = {"uniform": {"low", "high"}, "normal": {"mean", "std", "low", "high"},
               "choice": {"values"}}[distribution] | {"distribution", "broadcast", "elements"}
    unknown = sorted(set(section.keys()) - allowed)
    if unknown:
        raise section.error(unknown[0], f"unknown key for a {distribution} draw; it takes {', '.join(sorted(allowed))}")
    params: dict[str, Any] = {}
    if distribution == "uniform":
        params = {"low": section.number("low"), "high": section.number("high")}
        if not params["low"] < params["high"]:
            raise section.error("high", f"must be > low = {params['low']}, got {params['high']}")
    elif distribution == "normal":
        params = {"mean": section.number("mean"), "std": section.number("std", gt=0.0)}
        for bound in ("low", "high"):
            if section.has(bound):
                params[bound] = section.number(bound)
        if params.get("low", -math.inf) >= params.get("high", math.inf):
            raise section.error("high", f"must be > low = {params['low']}, got {params['high']}")
    else:
        values = section.to_dict().get("values")
        if not isinstance(values, list) or not values:
            raise section.error("values", f"must be a non-empty list, got {values!r}")
        params = {"values": values}
    if section.has("broadcast") and section.has("elements"):
        raise section.error("elements", "give one of broadcast (one draw in every element) and elements "
                                        "(an independent draw per element), not both")
    counts = {}
    for name in ("broadcast", "elements"):
        counts[name] = section.integer(name, ge=1) if section.has(name) else 0
        if counts[name] and not isinstance(base, list):
            raise section.error(name, f"{key} is not a list (it is {base!r}); {name} is for list-valued keys")
        if counts[name] and len(base) != counts[name]:
            raise section.error(name, f"must be the length of the list {key} is, got {counts[name]} for {base!r}")
    if isinstance(base, list) and not any(counts.values()):
        raise section.error("broadcast", f"{key} is a list of {len(base)}; give broadcast = {len(base)} "
                                         f"(one draw in all) or elements = {len(base)} (a draw each)")
    return Draw(key, distribution, params, counts["broadcast"], counts["elements"])
