"""uuv-autopilot with timers on the phases of its simulator-link poll, for
bench/bench_hil.py: ``python -m bench.timed_autopilot OUT.json [autopilot args]``.

The autopilot is the real one (``autopilot.__main__.main``); the timers wrap,
for each datagram from the simulator, the parse (the read, and each message's
decoding as the autopilot takes it), the handling
of each message (the HIL_SENSOR one is the control step and builds the
reply), the step's telemetry (built after the reply, with ``reply_first``)
and every send, and the blocking waits in ``select`` (``select.select`` is
replaced for the whole process: the autopilot's main loop is its only
caller).  At exit the sums and medians (us per step) go to OUT.json.

This splits the lockstep step into what is on its critical path (parse,
control step, reply) and what overlaps with the simulator's work (the
telemetry), which the autopilot's own CTRL timings do not.
"""
from __future__ import annotations

import atexit
import json
import sys
import time
from collections import defaultdict


def _install(out_path: str) -> None:
    import numpy as np

    import autopilot.app as app
    import autopilot.core as core

    spans: dict[str, list[float]] = defaultdict(list)
    state = {"in_sim_poll": False}

    def wrap(owner, name: str, key):
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                label = key(args)
                if label is not None:
                    spans[label].append(time.perf_counter() - start)

        setattr(owner, name, timed)

    in_sim = lambda args: state["in_sim_poll"]  # noqa: E731
    from uuv_core.mavlink.link import DatagramReader

    # a datagram is read by next_datagram and its messages decoded one at a
    # time as the autopilot takes them: both are the parse
    original_next = DatagramReader.next_datagram

    def next_datagram(self):
        start = time.perf_counter()
        messages = original_next(self)
        if not state["in_sim_poll"]:
            return messages
        spans["parse"].append(time.perf_counter() - start)
        return None if messages is None else _timed(messages)

    def _timed(messages):
        label = "parse"
        while True:
            start = time.perf_counter()
            msg = next(messages, None)
            spans[label].append(time.perf_counter() - start)
            if msg is None:
                return
            if msg.get_type() == "HIL_SENSOR":
                label = "parse after the HIL_SENSOR (the truth)"
            yield msg

    DatagramReader.next_datagram = next_datagram
    wrap(core.AutopilotCore, "handle_sim",
         lambda a: "control step (HIL_SENSOR, until the reply)" if a[1].get_type() == "HIL_SENSOR"
         else "other simulator messages")
    wrap(core.AutopilotCore, "step_telemetry", lambda a: "telemetry and the next EKF prediction, after the reply")
    wrap(app.Autopilot, "send", lambda a: "sends (reply and telemetry)" if in_sim(a) else None)

    original_poll = app.Autopilot.poll

    def poll(self, link):
        state["in_sim_poll"] = link.is_sim
        start = time.perf_counter()
        try:
            return original_poll(self, link)
        finally:
            if link.is_sim:
                spans["whole poll of a simulator datagram"].append(time.perf_counter() - start)
            state["in_sim_poll"] = False

    app.Autopilot.poll = poll
    original_select = app.select.select

    def select(rlist, wlist, xlist, timeout=None):
        start = time.perf_counter()
        try:
            return original_select(rlist, wlist, xlist, timeout)
        finally:
            if timeout:
                spans["waiting (blocking select)"].append(time.perf_counter() - start)

    app.select.select = select

    def dump() -> None:
        steps = len(spans.get("control step (HIL_SENSOR, until the reply)", ())) or 1
        table = {name: {"per_step_us": float(np.sum(values)) / steps * 1e6,
                        "median_us": float(np.median(values)) * 1e6, "count": len(values)}
                 for name, values in spans.items()}
        with open(out_path, "w") as f:
            json.dump({"steps": steps, "phases": table}, f, indent=1)

    atexit.register(dump)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    _install(argv[0])
    from autopilot.__main__ import main as autopilot_main

    return autopilot_main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
