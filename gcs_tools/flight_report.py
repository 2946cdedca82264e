"""The report of a flight log: the paper's tables and figures from an MCAP
file (docs/architecture.md), with truth-based errors and link statistics.

The figures of merit come from the same :func:`gcs_tools.run_record.summarize`
the in-process study uses, on the :class:`RunRecord` that
:func:`gcs_tools.flight_record.record_from_messages` rebuilds from the
logged truth (HIL_STATE_QUATERNION) and controller telemetry (CTRL).
"""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from uuv_core.geodesy import Origin

from .flight_record import record_from_messages
from .mcap_log import read_log
from .paper_report import tables_markdown, tracking_figure
from .run_record import summarize


def link_statistics(messages) -> dict:
    """Per source (system/component): messages received and sequence gaps.

    MAVLink numbers every message a component sends on a link 0..255; a jump
    of n > 1 between consecutive received messages means n - 1 were lost.
    """
    last: dict[tuple[int, int], int] = {}
    stats: dict[str, dict] = defaultdict(lambda: {"received": 0, "lost": 0, "by_type": defaultdict(int)})
    for msg in messages:
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        key = f"{source[0]}/{source[1]}"
        entry = stats[key]
        entry["received"] += 1
        entry["by_type"][msg.get_type()] += 1
        seq = msg.get_seq()
        if source in last:
            gap = (seq - last[source]) % 256
            if gap > 1:
                entry["lost"] += gap - 1
        last[source] = seq
    return {k: {"received": v["received"], "lost": v["lost"], "by_type": dict(v["by_type"])} for k, v in stats.items()}


def report_from_log(log_path: Path, out_dir: Path, origin: Origin | None = None, controller: str = "fbstt",
                    scenario: str = "hil") -> dict:
    """Write ``summary.json``, ``tables.md`` and ``fig_tracking.png`` for the
    last mission in the log; return the summary."""
    origin = origin or Origin.load()
    out_dir.mkdir(parents=True, exist_ok=True)
    log = read_log(log_path)
    messages = list(log.mavlink())
    record = record_from_messages(messages, origin, controller, scenario)
    summary = summarize(record)
    summary["log"] = {"path": str(log_path), "complete": log.complete, "messages": len(messages)}
    summary["link"] = link_statistics(messages)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    lines = [tables_markdown([summary]), "", "## Link statistics (from MAVLink sequence numbers)", "",
             "| source | received | lost | loss |", "|---|---|---|---|"]
    for source, entry in summary["link"].items():
        total = entry["received"] + entry["lost"]
        lines.append(f"| {source} | {entry['received']} | {entry['lost']} | "
                     f"{100 * entry['lost'] / max(total, 1):.2f} % |")
    (out_dir / "tables.md").write_text("\n".join(lines) + "\n")
    tracking_figure([record], f"Flight log {Path(log_path).name}: {controller.upper()} ({scenario})",
                    out_dir / "fig_tracking.png")
    return summary
