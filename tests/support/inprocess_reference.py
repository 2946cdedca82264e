"""Reference numbers of the in-process study, to check that its figures do not move.

:func:`fingerprint` flies one controller through one scenario of the study
(configs/study.toml, the paper's 100 s helix, the paper's noise in
``noise``) with :func:`studies.closed_loop.fly_in_process` and reduces the
run to numbers: every recorded series sampled every ``STRIDE`` steps, the
sums of each series over the whole run, and the RMS 3-D error of the truth
against the analytic helix over the last 50 s.  tests/unit/test_inprocess_reference.py
compares them with the stored file, element by element to 1e-6.

    python tests/support/inprocess_reference.py [FILE]

writes the stored file (default: tests/unit/data/inprocess_reference.json)
with whichever checkout's code the interpreter imports.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

#: the runs fingerprinted: the study's controllers and scenarios
RUNS = [(c, s) for s in ("constrained", "noise") for c in ("fbstt", "bstt", "mpc")]
#: the recorded series compared (p_desired is the reference's, not the loop's)
SERIES = ("p_true", "v_true", "p_estimate", "p_measured", "v_c", "T_demand", "T_applied")
STRIDE = 100
DEFAULT_FILE = Path(__file__).resolve().parents[1] / "unit" / "data" / "inprocess_reference.json"


def fingerprint(controller: str, scenario: str, duration: float | None = None) -> dict:
    """The numbers of one study run (module docstring).  ``duration``: fly
    only the first ``duration`` seconds of the study's mission (the same
    trajectory, so the rows flown are the full run's; no sums, no RMS)."""
    from autopilot.configuration import AutopilotConfig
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
    if duration is not None:
        return out
    t = np.asarray(record.t)
    helix = np.array([mission.helix.sample(float(ti)).p[:3] for ti in t])
    e = record.p_true[:, :3] - helix
    last = t >= t[-1] - 50.0
    out["rms_last_50s"] = float(np.sqrt(np.mean(np.sum(e[last] ** 2, axis=1))))
    return out


def differences(stored: dict, new: dict, tolerance: float = 1e-6) -> list[str]:
    """Where ``new`` departs from ``stored`` by more than ``tolerance``
    (absolute), one line each; only the keys and rows ``new`` has."""
    lines = []
    for key, value in new.items():
        a = np.asarray(value, dtype=float)
        b = np.asarray(stored[key], dtype=float)[:len(a)] if a.ndim else np.asarray(stored[key], dtype=float)
        worst = float(np.max(np.abs(a - b))) if a.size else 0.0
        if not worst <= tolerance:
            lines.append(f"{key}: differs by {worst:.3g}")
    return lines


def load(path: Path = DEFAULT_FILE) -> dict:
    return json.loads(Path(path).read_text())["runs"]


def main(argv=None) -> int:
    """``FILE``: write the fingerprints; ``--check [FILE]``: compare with them."""
    argv = sys.argv[1:] if argv is None else argv
    check = "--check" in argv
    rest = [a for a in argv if a != "--check"]
    path = Path(rest[0]) if rest else DEFAULT_FILE
    if check:
        stored, failed = load(path), 0
        for c, s in RUNS:
            lines = differences(stored[f"{c}/{s}"], fingerprint(c, s))
            failed += bool(lines)
            print(f"{c}/{s}: " + ("; ".join(lines) if lines else "unchanged to 1e-6"))
        return 1 if failed else 0
    numbers = {f"{c}/{s}": fingerprint(c, s) for c, s in RUNS}
    path.write_text(json.dumps({"stride": STRIDE, "runs": numbers}, indent=None) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
