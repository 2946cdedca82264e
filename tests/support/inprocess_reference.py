"""Reference numbers of the in-process study, to check that its figures do not move.

:func:`fingerprint` flies one controller through one scenario of the study
(configs/study.toml, the paper's 100 s helix, the paper's noise in
``noise``) with :func:`studies.closed_loop.fly_in_process` and reduces the
run to numbers: every recorded series sampled every ``STRIDE`` steps, the
sums of each series over the whole run, the RMS 3-D error of the truth
against the analytic helix over the last 50 s (``rms_last_50s``) and the
study's own figures of merit (:data:`FIGURES`, from
:func:`gcs_tools.run_record.summarize`).

The numbers are the bits of one machine's floating point, and not every
controller carries them to another CPU (other SIMD paths in numpy, other
OpenBLAS kernels, other rounding in OSQP): :data:`RULES` holds, per
controller, what a run must reproduce and why, and :func:`differences`
applies it.  tests/unit/test_inprocess_reference.py runs it.

    python tests/support/inprocess_reference.py [--only NAME ...] [--replace] [FILE]
    python tests/support/inprocess_reference.py --check [--only NAME ...] [FILE]

writes (or, with ``--check``, compares with) the stored file (default:
tests/unit/data/inprocess_reference.json) with whichever checkout's code the
interpreter imports.  ``--only`` names controllers (``mpc``) or runs
(``mpc/noise``); the other entries are left as stored.  In a regenerated
entry each stored number that still holds to its rule keeps its stored value
(the file does not churn with each machine's rounding), one that does not is
rewritten, and the script says which moved; numbers the entry lacks are
added.  ``--replace`` rewrites the named entries whatever they give.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: the study's controllers fingerprinted, in both scenarios
CONTROLLERS = ("fbstt", "fbstt_robust", "bstt", "mpc")
SCENARIOS = ("constrained", "noise")
#: the runs fingerprinted
RUNS = [(c, s) for s in SCENARIOS for c in CONTROLLERS]
#: the recorded series compared (p_desired is the reference's, not the loop's)
SERIES = ("p_true", "v_true", "p_estimate", "p_measured", "v_c", "T_demand", "T_applied")
#: the study's figures of merit of a whole run stored (summarize's names;
#: final_error is (x, y, z, psi) of p_desired - p_true at the end)
FIGURES = ("peak_abs_thrust_demand", "saturated_fraction", "final_error",
           "rms_error_last_50s", "max_error_last_50s")
STRIDE = 100
DEFAULT_FILE = Path(__file__).resolve().parents[1] / "unit" / "data" / "inprocess_reference.json"


# --- the checks a rule is made of ----------------------------------------------------------
# Each check names stored keys; a key the new fingerprint lacks (a run of the
# first seconds has no sums and no whole-run figures) is not checked, nor one
# the stored entry lacks (the test checks that it has them all).  Series
# are compared over the rows the new fingerprint has.

@dataclass(frozen=True)
class Within:
    """Every element within ``tol`` (absolute) of the stored one."""
    keys: tuple[str, ...]
    tol: float

    def failures(self, stored: dict, new: dict) -> list[str]:
        out = []
        for key in self.keys:
            if key in new and key in stored:
                a, b = _pair(stored, new, key)
                worst = float(np.max(np.abs(a - b))) if a.size else 0.0
                if not worst <= self.tol:
                    out.append(f"{key}: differs by {worst:.3g} (> {self.tol:g})")
        return out


@dataclass(frozen=True)
class RmsWithin:
    """The RMS over all elements of (new - stored) within ``tol``."""
    keys: tuple[str, ...]
    tol: float

    def failures(self, stored: dict, new: dict) -> list[str]:
        out = []
        for key in self.keys:
            if key in new and key in stored:
                a, b = _pair(stored, new, key)
                rms = float(np.sqrt(np.mean((a - b) ** 2))) if a.size else 0.0
                if not rms <= self.tol:
                    out.append(f"{key}: RMS difference {rms:.3g} (> {self.tol:g})")
        return out


@dataclass(frozen=True)
class Between:
    """The new figure in [lo, hi]; no stored value is needed."""
    key: str
    lo: float = -math.inf
    hi: float = math.inf

    @property
    def keys(self) -> tuple[str, ...]:
        return (self.key,)

    def failures(self, stored: dict, new: dict) -> list[str]:
        if self.key not in new:
            return []
        value = float(new[self.key])
        if self.lo <= value <= self.hi:
            return []
        return [f"{self.key}: {value:.6g} outside [{self.lo:g}, {self.hi:g}]"]


@dataclass(frozen=True)
class Relative:
    """The new figure within ``rel`` of the stored one, relatively."""
    keys: tuple[str, ...]
    rel: float

    def failures(self, stored: dict, new: dict) -> list[str]:
        out = []
        for key in self.keys:
            if key in new and key in stored:
                a, b = _pair(stored, new, key)
                worst = float(np.max(np.abs(a - b) / np.abs(b)))
                if not worst <= self.rel:
                    out.append(f"{key}: differs by {worst:.3g} of the stored value (> {self.rel:g})")
        return out


def _pair(stored: dict, new: dict, key: str) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(new[key], dtype=float)
    b = np.asarray(stored[key], dtype=float)
    return a, (b[:len(a)] if a.ndim else b)


@dataclass(frozen=True)
class Rule:
    why: str  #: why this is what carries from one machine to another
    checks: tuple


_ALL = SERIES + tuple(name + "_sum" for name in SERIES) + ("rms_last_50s",) + FIGURES
_EXACT_WHY = ("smooth and never saturated in the study (peak demand 0.86-0.88): a rounding-level "
              "change (another CPU's SIMD paths or BLAS kernels) stays at rounding level over "
              "the 100 s (1e-14 in the series, 1e-11 in the sums of 5001 steps, measured "
              "between two machines and with numpy's AVX2/AVX-512 paths and OpenBLAS's kernel "
              "switched), so every series, sum and figure is held to 1e-6.")

#: Per controller, what a run must reproduce of the stored entry and why.
#: This is the table docs/paper.md points to.
RULES: dict[str, Rule] = {
    "fbstt": Rule(_EXACT_WHY, (Within(_ALL, 1e-6),)),
    "fbstt_robust": Rule(
        "at its limit (peak demand 1.0, held there by its prioritised allocation, never "
        "beyond) and its governor picks the path's rate among discrete candidates, so a "
        "rounding-level change can tip a choice at the edge of the limit, and the run after "
        "it follows the other choice.  Between the machine that stored the entries and an "
        "AMD EPYC the constrained run's positions moved by 1.5e-4 m, velocities by 9.1e-4 "
        "m/s, one sampled demand by 0.0086 (RMS 0.0011 over the sampled rows), v_c by 0.0027 "
        "(RMS 3e-4), the error figures by 4.9e-5 m and the sums over the 5001 steps by 0.11; "
        "the noise run held to 1e-6.  So: positions within 1e-3 m, velocities 1e-2 m/s, the "
        "error figures 5e-4 m, the thrust series by the RMS of their difference, 0.01, v_c "
        "by 0.005, the sums by 1 (2e-4 a step), and the peak demand and saturated fraction "
        "exactly (1e-6): the bound and whether it is crossed do not move.  A changed law or "
        "gain moves every row, and the positions first, by far more.",
        (Within(("p_true", "p_estimate", "p_measured"), 1e-3),
         Within(("v_true",), 1e-2),
         Within(("rms_last_50s", "rms_error_last_50s", "max_error_last_50s", "final_error"), 5e-4),
         RmsWithin(("T_demand", "T_applied"), 0.01),
         RmsWithin(("v_c",), 0.005),
         Within(tuple(name + "_sum" for name in SERIES), 1.0),
         Within(("peak_abs_thrust_demand", "saturated_fraction"), 1e-6))),
    "mpc": Rule(
        "OSQP stops once its residuals are below eps_abs = eps_rel = 1e-6, so the iterate it "
        "returns moves with the rounding of its iterations by about that much; at 1e-4 that "
        "grew in the closed loop to 1e-2 m over 100 s between two machines, at 1e-6 a "
        "rewritten model kernel (the same equations, other rounding) moved the noise run by "
        "3.8e-7 m in position, 4.2e-6 m/s in velocity and 4.7e-5 in one demanded thrust, and "
        "the constrained run by 1e-8.  Held to the order of the solver's tolerance, with room "
        "for a machine's: positions to 1e-3 m, velocities to 1e-2 m/s, the study's error "
        "figures to 1e-3 m, the thrust series by the RMS of their difference over the sampled "
        "rows, 0.05 (a single step at 0.1 adds 0.018 over the 30 values of the first 10 s; a "
        "changed law or weight moves every row, and the positions first), v_c likewise by "
        "0.02, and the peak demand at the bound: at most 1 + 1e-3 (T_bar is projected onto "
        "[-1, 1]; 1e-3 is OSQP's residue if that projection goes) and within 1e-3 of the "
        "stored peak.",
        (Within(("p_true", "p_estimate", "p_measured"), 1e-3),
         Within(("v_true",), 1e-2),
         Within(("rms_last_50s", "rms_error_last_50s", "max_error_last_50s", "final_error"), 1e-3),
         RmsWithin(("T_demand", "T_applied"), 0.05),
         RmsWithin(("v_c",), 0.02),
         Within(("peak_abs_thrust_demand",), 1e-3),
         Between("peak_abs_thrust_demand", hi=1.0 + 1e-3))),
    "bstt": Rule(
        "saturated every step, where the applied thrust is clipped and the loop is chaotic: "
        "a rounding-level change grows to 0.035 m (constrained) and 0.5 m (noise) in "
        "position and 12 in a sampled demand between two machines, so no series is "
        "compared.  What carries is the study's finding, with bounds well inside the "
        "figures it gives on every machine tried (peak demand 29.8-35.4, saturated "
        "fraction 1.0, RMS error over the last 50 s 12.78-13.37 m): it demands far beyond "
        "the limit (peak > 10), saturates most of the run (> 0.5), loses the helix (RMS over "
        "the last 50 s > 5 m) and that RMS stays within 10 % of the stored one (0.3 % "
        "measured).",
        (Between("peak_abs_thrust_demand", lo=10.0),
         Between("saturated_fraction", lo=0.5),
         Between("rms_last_50s", lo=5.0),
         Between("rms_error_last_50s", lo=5.0),
         Relative(("rms_last_50s", "rms_error_last_50s"), 0.1))),
}


def fingerprint(controller: str, scenario: str, duration: float | None = None) -> dict:
    """The numbers of one study run (module docstring).  ``duration``: fly
    only the first ``duration`` seconds of the study's mission (the same
    trajectory, so the rows flown are the full run's); such a run has the
    sampled series and the peak demand of the seconds flown, no sums and no
    whole-run figures."""
    from autopilot.configuration import AutopilotConfig
    from gcs_tools.run_record import summarize
    from sim_vehicle.configuration import SimConfig
    from studies.closed_loop import HelixMission, fly_in_process
    from uuv_core.config import Section

    study = Section.load("study.toml")
    full = study.number("duration")
    mission = HelixMission.from_config(study.section("mission"), full)
    flown = full if duration is None else duration
    record = fly_in_process(controller, scenario, AutopilotConfig.load(), SimConfig.load(),
                            mission.waypoint_trajectory(), mission.helix, flown)
    out: dict = {}
    for name in SERIES:
        series = np.asarray(getattr(record, name), dtype=float)
        sampled = series[::STRIDE]
        out[name] = np.where(np.isfinite(sampled), sampled, 0.0).tolist()
        if duration is None:
            out[name + "_sum"] = np.nansum(series, axis=0).tolist()
    out["peak_abs_thrust_demand"] = float(np.max(np.abs(record.T_demand)))
    if duration is not None:
        return out
    t = np.asarray(record.t)
    helix = np.array([mission.helix.sample(float(ti)).p[:3] for ti in t])
    e = record.p_true[:, :3] - helix
    last = t >= t[-1] - 50.0
    out["rms_last_50s"] = float(np.sqrt(np.mean(np.sum(e[last] ** 2, axis=1))))
    summary = summarize(record)
    for name in FIGURES:
        value = summary[name]
        out[name] = list(value.values()) if isinstance(value, dict) else value
    return out


def differences(stored: dict, new: dict, controller: str) -> list[str]:
    """Where ``new`` departs from ``stored`` by more than ``controller``'s
    rule allows, one line each (keys ``new`` lacks are not checked)."""
    lines = []
    for check in RULES[controller].checks:
        lines += check.failures(stored, new)
    return lines


def load(path: Path = DEFAULT_FILE) -> dict:
    return json.loads(Path(path).read_text())["runs"]


def _selected(names: list[str]) -> list[tuple[str, str]]:
    if not names:
        return list(RUNS)
    unknown = [n for n in names if n not in CONTROLLERS and tuple(n.split("/", 1)) not in RUNS]
    if unknown:
        raise SystemExit(f"unknown run or controller: {', '.join(unknown)} "
                         f"(choose from {', '.join(CONTROLLERS)} or controller/scenario)")
    return [(c, s) for c, s in RUNS if c in names or f"{c}/{s}" in names]


def main(argv=None) -> int:
    """Module docstring."""
    import argparse
    parser = argparse.ArgumentParser(description="Write or check the in-process study's reference numbers.")
    parser.add_argument("file", nargs="?", type=Path, default=DEFAULT_FILE)
    parser.add_argument("--only", nargs="+", default=[], metavar="NAME",
                        help="controllers (mpc) or runs (mpc/noise); the other entries stay as stored")
    parser.add_argument("--check", action="store_true", help="compare whole runs with the file, per RULES")
    parser.add_argument("--replace", action="store_true",
                        help="rewrite the named entries even where they hold to their rule")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    path = args.file
    runs = _selected(args.only)
    stored = load(path) if path.exists() else {}
    if args.check:
        failed = 0
        for c, s in runs:
            lines = differences(stored[f"{c}/{s}"], fingerprint(c, s), c)
            failed += bool(lines)
            print(f"{c}/{s}: " + ("; ".join(lines) if lines else "holds to its rule"), flush=True)
        return 1 if failed else 0
    numbers = dict(stored)
    for c, s in runs:
        key = f"{c}/{s}"
        new = fingerprint(c, s)
        old = stored.get(key)
        if old is None or args.replace:
            numbers[key] = new
            print(f"{key}: written", flush=True)
            continue
        # key by key: a number that holds to its rule keeps its stored value
        moved = {name: differences({name: old[name]}, {name: new[name]}, c)
                 for name in new if name in old}
        moved = {name: lines for name, lines in moved.items() if lines}
        numbers[key] = {name: (old[name] if name in old and name not in moved else value)
                        for name, value in new.items()}
        added = sorted(set(new) - set(old))
        report = [line for lines in moved.values() for line in lines]
        print(f"{key}: " + (f"rewrote {', '.join(moved)} ({'; '.join(report)}), kept the rest"
                            if moved else "holds to its rule, stored values kept")
              + (f"; added {', '.join(added)}" if added else ""), flush=True)
    ordered = {f"{c}/{s}": numbers[f"{c}/{s}"] for c, s in RUNS if f"{c}/{s}" in numbers}
    ordered.update({k: v for k, v in numbers.items() if k not in ordered})
    path.write_text(json.dumps({"stride": STRIDE, "runs": ordered}, indent=None) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
