#!/usr/bin/env python3
"""The lockstep HIL loop: real-time factor and where each step's time goes.

Starts uuv-sim (the paper's noise on) and uuv-autopilot as separate
processes, with a ground station receiving all telemetry (pymavlink, as
uuv-gcs would), flies the paper's 100 s helix in lockstep and prints:

1. the real-time factor (simulated seconds per wall second of the mission),
   next to the in-process real-time factor of the same helix
   (studies.closed_loop.fly_in_process: the same sensors, EKF and FBSTT in
   one process, no sockets), measured in turns in the same run, and their
   ratio: what the HIL loop costs over the computation it carries; and the
   same per step in microseconds: S, the in-process step, and H, what the
   HIL adds to it (its step period - S; the ratio is S / (S + H), so it
   falls when the shared code gets faster and H stays);
2. a per-step latency breakdown: simulator (physics + sensors + encoding,
   measured by uuv-sim), autopilot (EKF, controller, the rest of its step,
   from its CTRL telemetry), and what is left of the step period: the wire
   (two loopback datagram hops, parsing) and the process switches;
3. the same rounds with every telemetry stream off, and with both programs
   sleeping at once when they wait (``spin_wait`` 0), beside them: how much
   of the HIL's cost the ground-station traffic is, and what polling before
   sleeping saves;
4. the autopilot's side of a step timed inside it (bench.timed_autopilot):
   what is on the lockstep's critical path (parse, control step, reply) and
   what overlaps with the simulator's step (the telemetry built after the reply);
5. real-time mode (--speed 1): the simulator's step period jitter (p50, p99).

Usage: python -m bench.bench_hil [--rounds 3] [--realtime-seconds 5]
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from studies.results import results_argument, run_with_results

ROOT = Path(__file__).resolve().parent.parent

from gcs_tools.flight_record import _name
from tests.support.hil_harness import HilSession
from uuv_core.mavlink.ctrl import CTRL_LAYOUT
from uuv_core.signing import generate_key, write_key


def _timing(log: str, label: str) -> tuple[float, float]:
    match = re.search(label + r" p50 (\d+) us, p99 (\d+) us", log)
    return (float(match.group(1)), float(match.group(2))) if match else (float("nan"), float("nan"))


def _streams_off() -> list[str]:
    """--set arguments that turn every telemetry stream of configs/autopilot.toml off."""
    from uuv_core.config import Section

    rates = Section.load("autopilot.toml").section("telemetry")
    names = [name for name in rates.keys() if name.isupper()]
    return [arg for name in names for arg in ("--set", f"telemetry.{name}=0.0")]


#: --set arguments of each program that make it sleep at once when it waits
SLEEP_AT_ONCE = {"sim": ["--set", "hil.spin_wait=0"], "autopilot": ["--set", "mavlink.spin_wait=0"]}


def lockstep(workdir: Path, autopilot_args=(), phases: Path | None = None, sim_args=()) -> dict:
    """The helix flown in lockstep with a ground station; with ``phases``,
    the autopilot runs under bench.timed_autopilot, which writes there."""
    timed = None if phases is None else [sys.executable, "-m", "bench.timed_autopilot", str(phases)]
    session = HilSession(workdir, noise=True, sim_args=list(sim_args), autopilot_args=autopilot_args,
                         autopilot_program=timed).start()
    try:
        wall = session.fly_helix()
        ctrl = [m for m in session.recorded("DEBUG_FLOAT_ARRAY") if _name(m.name) == "CTRL"]
        received = session.link.received
    finally:
        session.stop()  # SIGTERM: the autopilot exits through main, and the timers write their file
    log = session.sim_log()
    if not ctrl:  # every stream off: the wall time is all there is
        return {"wall": wall, "steps": 0, "received": received, "sim": _timing(log, "compute per step"),
                "period": _timing(log, "step period")}
    data = np.array([list(m.data) for m in ctrl])
    mission = np.isfinite(data[:, CTRL_LAYOUT["mission_time"].start])
    part = {name: data[mission, CTRL_LAYOUT[name].start] for name in ("estimator_us", "controller_us", "autopilot_us")}
    return {"wall": wall, "steps": int(mission.sum()), "received": received,
            "sim": _timing(log, "compute per step"), "period": _timing(log, "step period"), **part}


def _shipped_spin() -> str:
    from uuv_core.config import Section

    sim = Section.load("sim.toml").section("hil").number("spin_wait")
    autopilot = Section.load("autopilot.toml").section("mavlink").number("spin_wait")
    return f"{sim:g}" if sim == autopilot else f"{sim:g} / {autopilot:g}"


def in_process_steps() -> int:
    """Control steps of the 100 s helix flown in process (t = 0 to 100 s, both included)."""
    from autopilot.configuration import AutopilotConfig

    return int(round(100.0 / AutopilotConfig.load().dt)) + 1


def in_process() -> float:
    """Wall seconds of the 100 s helix flown in process (noise, EKF, FBSTT)."""
    from autopilot.configuration import AutopilotConfig
    from sim_vehicle.configuration import SimConfig
    from studies.closed_loop import HelixMission, fly_in_process
    from uuv_core.config import Section

    autopilot, sim = AutopilotConfig.load(), SimConfig.load()
    mission = HelixMission.from_config(Section.load("study.toml").section("mission"), 100.0)
    trajectory = mission.waypoint_trajectory()
    start = time.perf_counter()
    fly_in_process("fbstt", "noise", autopilot, sim, trajectory, mission.helix, 100.0)
    return time.perf_counter() - start


def lockstep_without_receiver(workdir: Path, signing_key: Path | None = None) -> tuple[float, float]:
    """Simulator + autopilot only: telemetry is sent (to a port nobody reads),
    so no third process competes for the two cores.  (step period p50, p99).
    With ``signing_key`` every frame both ways is signed and verified."""
    from gcs_tools.processes import free_udp_port, program

    sim_port, gcs_port = free_udp_port(), free_udp_port()
    log = workdir / "sim-alone.log"
    signing = ["--signing-key", str(signing_key)] if signing_key else []
    with open(log, "w") as out:
        sim = subprocess.Popen(program("uuv-sim", "sim_vehicle") + ["--port", str(sim_port), "--duration", "100",
                                                                     "--quiet"] + signing,
                               stdout=out, stderr=subprocess.STDOUT)
        ap = subprocess.Popen(program("uuv-autopilot", "autopilot") + ["--sim", f"127.0.0.1:{sim_port}", "--gcs",
                                                                       f"127.0.0.1:{gcs_port}"] + signing,
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        try:
            sim.wait(120)
        finally:
            ap.terminate()
            ap.wait(10)
    return _timing(log.read_text(), "step period")


def realtime(workdir: Path, seconds: float) -> tuple[float, float]:
    session = HilSession(workdir, noise=True, sim_args=["--realtime", "--speed", "1"],
                         autopilot_args=["--realtime"]).start()
    try:
        time.sleep(seconds)
    finally:
        session.stop()
    return _timing(session.sim_log(), "step period")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--realtime-seconds", type=float, default=5.0)
    parser.add_argument("--rounds", type=int, default=3,
                        help="turns of (HIL with a ground station, in process) for the real-time factors")
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("hil", "Lockstep HIL speed and latency (bench_hil)", _run, args)


def _run(args) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        turns = []
        for i in range(max(args.rounds, 1)):
            print(f"round {i + 1}: the helix in lockstep with a ground station, then in process ...", file=sys.stderr)
            hil = lockstep(Path(tmp))
            silent = lockstep(Path(tmp), _streams_off())
            sleeping = lockstep(Path(tmp), SLEEP_AT_ONCE["autopilot"], sim_args=SLEEP_AT_ONCE["sim"])
            turns.append((hil, in_process(), silent, sleeping))
        r = min((t[0] for t in turns), key=lambda x: x["wall"])  # the least disturbed run for the breakdown
        print("the helix once more, the autopilot's phases timed ...", file=sys.stderr)
        phases_path = Path(tmp) / "phases.json"
        timed = lockstep(Path(tmp), phases=phases_path)
        phases = json.loads(phases_path.read_text()) if phases_path.exists() else {"phases": {}}
        print("lockstep without a ground station process ...", file=sys.stderr)
        alone = lockstep_without_receiver(Path(tmp))
        print("lockstep, alone, signed and unsigned side by side ...", file=sys.stderr)
        key = write_key(Path(tmp) / "bench.key", generate_key())
        pairs = [(lockstep_without_receiver(Path(tmp)), lockstep_without_receiver(Path(tmp), key))
                 for _ in range(2)]
        print(f"real time for {args.realtime_seconds:.0f} s ...", file=sys.stderr)
        jitter = realtime(Path(tmp), args.realtime_seconds)
    period = r["wall"] / max(r["steps"], 1) * 1e6
    est, ctl, ap = (float(np.median(r[k])) for k in ("estimator_us", "controller_us", "autopilot_us"))
    sim = r["sim"][0]
    print("\n## Lockstep HIL against in process, 100 s helix, noise, EKF, FBSTT, 50 Hz control\n")
    print("HIL: uuv-sim and uuv-autopilot as processes on loopback UDP, one pymavlink ground station "
          "parsing every message, default telemetry rates.  In process: studies.closed_loop.fly_in_process. "
          "Measured in turns, in the same run.\n")
    print("| round | HIL wall (s) | HIL x real time | in process wall (s) | in process x real time | HIL / in process |")
    print("|---|---|---|---|---|---|")
    for i, (hil, inproc, *_) in enumerate(turns, 1):
        print(f"| {i} | {hil['wall']:.2f} | {100 / hil['wall']:.1f} | {inproc:.2f} | {100 / inproc:.1f} "
              f"| {inproc / hil['wall']:.2f} |")
    hil_rtf = float(np.median([100 / t[0]["wall"] for t in turns]))
    inproc_rtf = float(np.median([100 / t[1] for t in turns]))
    ratio = float(np.median([t[1] / t[0]["wall"] for t in turns]))
    print(f"| **median** | | **{hil_rtf:.1f}** | | **{inproc_rtf:.1f}** | **{ratio:.2f}** |")
    silent_rtf = float(np.median([100 / t[2]["wall"] for t in turns]))
    print(f"\nThe same rounds with every telemetry stream off (the ground station then gets "
          f"{turns[0][2]['received']} messages, not {turns[0][0]['received']}): **{silent_rtf:.1f}x real time**, "
          f"{silent_rtf / hil_rtf:.2f} of the speed with them on; per round "
          + ", ".join(f"{100 / t[2]['wall']:.1f}x" for t in turns) + ".")
    sleeping_rtf = float(np.median([100 / t[3]["wall"] for t in turns]))
    print(f"\nThe same rounds with both programs sleeping at once when they wait (spin_wait 0 on both ends, "
          f"not the shipped {_shipped_spin()} s): **{sleeping_rtf:.1f}x real time**, ratio to in process "
          f"{float(np.median([t[1] / t[3]['wall'] for t in turns])):.2f}; polling first is "
          f"{hil_rtf / sleeping_rtf:.2f} of its speed; per round "
          + ", ".join(f"{100 / t[3]['wall']:.1f}x" for t in turns) + ".")
    print(f"\n- HIL with a ground station: **{hil_rtf:.1f}x real time**; in process: **{inproc_rtf:.1f}x**; "
          f"ratio **{ratio:.2f}** (median of the rounds' ratios)")
    # per step: S the in-process loop's computation, H what the HIL adds to it
    # (ratio = S / (S + H)); H does not shrink when the shared code gets faster
    n = in_process_steps()
    shared = float(np.median([t[1] / n * 1e6 for t in turns]))
    added = float(np.median([t[0]["wall"] / max(t[0]["steps"], 1) * 1e6 - t[1] / n * 1e6 for t in turns]))
    print(f"- per step: the in-process loop's computation S = **{shared:.0f} us**, what the HIL adds to it "
          f"H = **{added:.0f} us** (HIL step period - S, median of the rounds); the ratio is S / (S + H), "
          f"so 0.5 needs H <= S")
    print(f"- ground station received {r['received']} messages in the run below\n")
    print(f"Per step, the fastest HIL round ({r['wall']:.2f} s for {r['steps']} steps):\n")
    print("| part of a step | median (us) | share |")
    print("|---|---|---|")
    rows = [("simulator: physics + sensors + encode + send", sim), ("autopilot: EKF", est),
            ("autopilot: controller (FBSTT)", ctl), ("autopilot: rest until the reply is built", ap - est - ctl),
            ("wire, parsing, telemetry, process switches (the rest)", period - sim - ap)]
    for name, value in rows:
        print(f"| {name} | {value:.0f} | {100 * value / period:.0f} % |")
    print(f"| **step period** | **{period:.0f}** | 100 % |")
    tperiod = timed["wall"] / max(timed["steps"], 1) * 1e6
    print(f"\nThe autopilot's side of a step, timed inside it (bench.timed_autopilot; one more flight, "
          f"{100 / timed['wall']:.1f}x real time, step period {tperiod:.0f} us with the timers):\n")
    print("| phase of the autopilot | per step (us) | on the critical path |")
    print("|---|---|---|")
    critical = {"parse": "yes (up to the HIL_SENSOR)",
                "parse after the HIL_SENSOR (the truth)": "no: after the reply",
                "other simulator messages": ("those before the HIL_SENSOR (a fix, a DVL reading); "
                                             "the truth after it is not"),
                "control step (HIL_SENSOR, until the reply)": "yes",
                "sends (reply and telemetry)": "the reply only",
                "telemetry and the next EKF prediction, after the reply": "no: overlaps the simulator's step",
                "waiting (blocking select)": "the simulator's step and the wire"}
    for name in critical:
        value = phases["phases"].get(name, {}).get("per_step_us", float("nan"))
        print(f"| {name} | {value:.0f} | {critical[name]} |")
    whole = phases["phases"].get("whole poll of a simulator datagram", {}).get("per_step_us", float("nan"))
    print(f"| whole polls of the simulator's socket | {whole:.0f} | |")
    print(f"\nSimulator step period in lockstep: p50 {r['period'][0]:.0f} us, p99 {r['period'][1]:.0f} us")
    print("\n## Lockstep, simulator + autopilot only (telemetry sent, no ground-station process on the cores)\n")
    print(f"- step period p50 {alone[0]:.0f} us, p99 {alone[1]:.0f} us: **{20000 / alone[0]:.0f}x real time** (at p50)")
    print("\n## MAVLink 2 signing on both ends of the simulator link and the telemetry (alone, as above)\n")
    print("| run | unsigned p50 (us) | signed p50 (us) | signed / unsigned |")
    print("|---|---|---|---|")
    for i, (plain, signed) in enumerate(pairs, 1):
        print(f"| {i} | {plain[0]:.0f} | {signed[0]:.0f} | {signed[0] / plain[0]:.2f} |")
    print(f"\n## Real-time mode (speed 1, dt 20 ms): step period p50 {jitter[0]:.0f} us, p99 {jitter[1]:.0f} us "
          f"(jitter p99 - p50 = {jitter[1] - jitter[0]:.0f} us)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
