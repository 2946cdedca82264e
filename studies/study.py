"""uuv-study: the paper's experiments in one process (no sockets).

Flies the paper's helix (section IV) with BSTT, FBSTT and MPC, in the
``constrained`` and ``noise`` scenarios, through the same estimator,
controllers and vehicle model that the HIL programs use, and writes

- ``DIR/summary.json``: one entry per controller and scenario (figures of
  merit) and the configuration used;
- ``DIR/tables.md``: Tables I-III beside the paper's values;
- ``DIR/fig6_constrained.png``, ``DIR/fig7_noise.png``: the form of the
  paper's Fig. 6 and 7; ``DIR/fig8_running_time.png``: Fig. 8.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from autopilot.configuration import CONTROLLERS, AutopilotConfig
from gcs_tools.paper_report import running_time_figure, tables_markdown, tracking_figure
from gcs_tools.progress import ProgressBar
from gcs_tools.run_record import summarize
from sim_vehicle.configuration import SimConfig
from uuv_core.config import ConfigError, Section

from .closed_loop import SCENARIOS, HelixMission, fly_in_process
from .results import write_section


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="uuv-study",
        description=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("study_out"), help="output folder (default: study_out)")
    parser.add_argument("--config", default="study.toml", help="study configuration (default: configs/study.toml)")
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS, help="subset of controllers to fly")
    parser.add_argument("--scenarios", nargs="+", choices=SCENARIOS, help="subset of scenarios")
    parser.add_argument("--duration", type=float, help="mission length in seconds (default: from the config, 100)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--results", type=Path, metavar="FILE",
                        help="also write the tables into FILE's 'study' section (docs/results.md)")
    return parser.parse_args(argv)


def run_study(args: argparse.Namespace) -> dict:
    study = Section.load(args.config)
    base = study.path.parent if study.path else None
    autopilot = AutopilotConfig.load(Section.load(study.string("autopilot"), base).path)
    sim = SimConfig.load(Section.load(study.string("sim"), base).path)
    duration = args.duration if args.duration is not None else study.number("duration", gt=0.0)
    if not duration > 0:
        raise ConfigError(f"--duration must be > 0, got {duration}")
    controllers = args.controllers or study.strings("controllers", choices=CONTROLLERS)
    scenarios = args.scenarios or study.strings("scenarios", choices=SCENARIOS)
    mission = HelixMission.from_config(study.section("mission"), duration)
    trajectory = mission.waypoint_trajectory()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    records, summaries = [], []
    for scenario in scenarios:
        for name in controllers:
            bar = ProgressBar(duration, f"{name} / {scenario}", enabled=not args.quiet)
            record = fly_in_process(name, scenario, autopilot, sim, trajectory, mission.helix, duration,
                                    progress=bar.update)
            bar.close()
            records.append(record)
            summaries.append(summarize(record))
    result = {
        "runs": summaries,
        "config": {
            "study": study.to_dict(),
            "autopilot": autopilot.section.to_dict(),
            "sim": sim.section.to_dict(),
            "duration": duration,
        },
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2, default=float))
    tables = tables_markdown(summaries)
    (out / "tables.md").write_text(tables)
    if args.results is not None:
        write_section(args.results, "study", "The paper's study (uuv-study)", tables,
                      f"uuv-study --out {out.name} --results {args.results}"
                      + (f" --controllers {' '.join(args.controllers)}" if args.controllers else "")
                      + (f" --duration {duration:g}" if args.duration else ""))
    if not args.no_figures:
        for scenario, figure in (("constrained", "fig6_constrained.png"), ("noise", "fig7_noise.png")):
            chosen = [r for r in records if r.scenario == scenario]
            if chosen:
                label = "constraints on" if scenario == "constrained" else "with the paper's noise, EKF-filtered"
                tracking_figure(chosen, f"3-D helix tracking, {label} (form of the paper's "
                                f"Fig. {6 if scenario == 'constrained' else 7})", out / figure)
        running_time_figure(summaries, out / "fig8_running_time.png", scenarios[0])
    return result


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        result = run_study(args)
    except ConfigError as exc:
        print(f"uuv-study: configuration error: {exc}", file=sys.stderr)
        return 2
    for run in result["runs"]:
        fe = run["final_error"]
        print(f"{run['controller']:>5} {run['scenario']:<11} peak |T_bar| demand {run['peak_abs_thrust_demand']:8.3f}  "
              f"saturated {100 * run['saturated_fraction']:5.1f} %  RMS(last 50 s) {run['rms_error_last_50s']:.4f} m  "
              f"final e = ({fe['x']:+.4f}, {fe['y']:+.4f}, {fe['z']:+.4f}, {fe['psi']:+.4f})  "
              f"step {run.get('step_time_us_median', float('nan')):.0f} us")
    print(f"wrote {args.out}/summary.json, tables.md and figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
