#!/usr/bin/env python3
"""Does the MCAP logger keep up with the lockstep loop at full speed?

Runs ``uuv-gcs demo`` (simulator, autopilot and the ground station logging
every message to MCAP, lockstep at full speed) and compares, in that one
run, the messages the autopilot sent to the ground station with those the
log holds, per wall second, plus the sequence-number gaps the report found.

Usage: python -m bench.bench_logger
"""
from __future__ import annotations

import argparse
import ast
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gcs_tools.mcap_log import read_log
from studies.results import results_argument, run_with_results

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("logger", "The MCAP logger against the loop (bench_logger)", _run, args)


def _run(args) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        start = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "gcs_tools", "demo", "--out", str(out), "--no-noise"],
                              capture_output=True, text=True, cwd=ROOT)
        wall = time.monotonic() - start
        if done.returncode != 0:
            print(done.stdout + done.stderr, file=sys.stderr)
            return 1
        stopped = re.search(r"stopped: (\{.*\})", (out / "autopilot.log").read_text())
        sent = ast.literal_eval(stopped.group(1))["sent_gcs"] if stopped else float("nan")
        log = read_log(out / "demo.mcap")
        mavlink = sum(info.count for topic, info in log.channels.items() if topic.startswith("/mavlink/"))
        derived = log.message_count - mavlink
        span = (log.recovered_until_ns - log.start_ns) * 1e-9
        summary = json.loads((out / "summary.json").read_text())
        lost = sum(entry["lost"] for entry in summary["link"].values())
    print("\n## MCAP logger against the lockstep loop (one run of uuv-gcs demo)\n")
    print("| | messages | per wall second of logging |")
    print("|---|---|---|")
    print(f"| sent by the autopilot to the ground station | {sent} | {sent / span:.0f} |")
    print(f"| MAVLink messages in the log | {mavlink} | {mavlink / span:.0f} |")
    print(f"| derived Foxglove records in the log | {derived} | {derived / span:.0f} |")
    print(f"\nlogged / sent = {mavlink / sent:.4f}; sequence gaps found by the report: {lost}; "
          f"log spans {span:.1f} s of wall time (demo {wall:.1f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
