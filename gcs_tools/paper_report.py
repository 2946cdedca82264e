"""The paper's tables (I-III) and figures (6, 7, 8) from run records.

Used by the in-process study (``uuv-study``) and, on records rebuilt from a
flight log, by the ground station's report, so both look the same.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .run_record import AXES_POSE, AXES_VEL, RunRecord  # noqa: E402

#: The paper's published values (Tables I-III), for side-by-side comparison.
PAPER_TABLE_I = {
    "fbstt": [2.9535, 2.2922, 0.6965, 0.1214],
    "bstt": [220.8912, -319.6140, 0.7248, 0.1347],
    "desired": [1.0, 0.0, 0.5, 0.1],
}
PAPER_TABLE_II = {
    "fbstt": [0.9323, 0.5385, 0.8980, 0.5727, 0.3676],
    "bstt": [-52.8408, -30.5963, -52.8754, -30.5626, 0.3797],
}
PAPER_TABLE_III = {
    "fbstt": [0.9655, 0.8820, 0.9088, 0.8377, 0.4486],
    "bstt": [-38.5109, -25.3069, -38.4884, -25.2449, 0.4660],
}
COLOURS = {"fbstt": "tab:red", "bstt": "black", "mpc": "tab:blue", "fbstt_robust": "tab:green"}
LABELS = {"fbstt": "FBSTT", "bstt": "BSTT", "mpc": "MPC", "fbstt_robust": "FBSTT robust"}
#: the tables' row order: the paper's controllers, then ours
ORDER = ("fbstt", "bstt", "mpc", "fbstt_robust")


def _fmt(x: float) -> str:
    return f"{x:.4f}"


def _row(name: str, values) -> str:
    return "| " + name + " | " + " | ".join(_fmt(v) for v in values) + " |"


def tables_markdown(summaries: list[dict], desired_velocity=(1.0, 0.0, 0.5, 0.1)) -> str:
    """Tables I-III, ours beside the paper's, as Markdown."""
    by_key = {(s["controller"], s["scenario"]): s for s in summaries}
    lines = ["# Tables I-III: this emulator beside the paper", ""]
    lines += ["Signed value of largest magnitude over the 100 s helix; thrusts are the *demanded*",
              "(pre-saturation) normalised thrusts T_bar = T / T_m, as in the paper.", ""]
    # Table I
    lines += ["## Table I. Maximum control velocities, constrained", "",
              "| | u_c (m/s) | v_c (m/s) | w_c (m/s) | r_c (rad/s) |", "|---|---|---|---|---|"]
    for ctrl in ORDER:
        s = by_key.get((ctrl, "constrained"))
        if s:
            lines.append(_row(f"{LABELS[ctrl]} (ours)", [s["max_vc"][a] for a in AXES_VEL]))
        if ctrl in PAPER_TABLE_I:
            lines.append(_row(f"{LABELS[ctrl]} (paper)", PAPER_TABLE_I[ctrl]))
    lines.append(_row("Desired", desired_velocity))
    lines.append("")
    for number, scenario, paper in (("II", "constrained", PAPER_TABLE_II), ("III", "noise", PAPER_TABLE_III)):
        title = "constrained" if scenario == "constrained" else "with noise"
        lines += [f"## Table {number}. Maximum demanded normalised thrusts, {title}", "",
                  "| | T1 | T2 | T3 | T4 | T5 | saturated steps |", "|---|---|---|---|---|---|---|"]
        for ctrl in ORDER:
            s = by_key.get((ctrl, scenario))
            if s:
                values = [s["max_thrust_demand"][f"T{i}"] for i in range(1, 6)]
                lines.append(_row(f"{LABELS[ctrl]} (ours)", values) + f" {100 * s['saturated_fraction']:.1f} % |")
            if ctrl in paper:
                lines.append(_row(f"{LABELS[ctrl]} (paper)", paper[ctrl]) + " n/a |")
        lines.append("")
    lines += ["## Tracking", "",
              "| controller | scenario | final e_x (m) | e_y (m) | e_z (m) | e_psi (rad) | RMS 3-D error, last 50 s (m) | controller step median (us) |",
              "|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        fe = s["final_error"]
        lines.append(f"| {LABELS.get(s['controller'], s['controller'])} | {s['scenario']} | "
                     + " | ".join(f"{fe[a]:.4f}" for a in AXES_POSE)
                     + f" | {s['rms_error_last_50s']:.4f} | {s.get('step_time_us_median', float('nan')):.1f} |")
    lines.append("")
    est = [s for s in summaries if "estimation" in s]
    if est:
        lines += ["## Estimation (EKF against the raw sensors it fuses)", "",
                  "| controller | scenario | raw position RMS (m) | EKF position RMS (m) | raw heading RMS (rad) | EKF heading RMS (rad) |",
                  "|---|---|---|---|---|---|"]
        for s in est:
            e = s["estimation"]
            lines.append(f"| {LABELS.get(s['controller'], s['controller'])} | {s['scenario']} | "
                         f"{e['measurement_rms_position_m']:.4f} | {e['estimate_rms_position_m']:.4f} | "
                         f"{e['measurement_rms_heading_rad']:.4f} | {e['estimate_rms_heading_rad']:.4f} |")
        lines.append("")
    return "\n".join(lines)


def tracking_figure(records: list[RunRecord], title: str, path: Path) -> Path:
    """The form of the paper's Fig. 6 / Fig. 7: (a) trajectories in 3-D,
    (b) errors, (c) control velocities, (d) normalised forces."""
    fig = plt.figure(figsize=(15, 11))
    grid = fig.add_gridspec(4, 3, width_ratios=[1.4, 1, 1])
    ax3d = fig.add_subplot(grid[:, 0], projection="3d")
    desired = records[0].p_desired
    ax3d.plot(desired[:, 0], desired[:, 1], desired[:, 2], "g--", lw=1.5, label="desired")
    for rec in records:
        ax3d.plot(rec.p_true[:, 0], rec.p_true[:, 1], rec.p_true[:, 2], color=COLOURS.get(rec.controller),
                  lw=1.0, label=LABELS.get(rec.controller, rec.controller))
    ax3d.set_xlabel("x (m)")
    ax3d.set_ylabel("y (m)")
    ax3d.set_zlabel("z, depth (m)")
    ax3d.invert_zaxis()
    ax3d.legend(loc="upper left")
    ax3d.set_title("(a) trajectories")
    for row, axis in enumerate(AXES_POSE):
        ax = fig.add_subplot(grid[row, 1])
        for rec in records:
            e = rec.tracking_error()
            ax.plot(rec.t, e[:, row], color=COLOURS.get(rec.controller), lw=0.9,
                    label=LABELS.get(rec.controller, rec.controller))
        ax.set_ylabel(f"e_{axis} ({'rad' if axis == 'psi' else 'm'})")
        ax.grid(alpha=0.3)
        if row == 0:
            ax.set_title("(b) errors")
            ax.legend(fontsize=7)
        ax.set_xlabel("t (s)" if row == 3 else "")
    vel_axes = fig.add_subplot(grid[0:2, 2])
    for rec in records:
        for j, axis in enumerate(AXES_VEL):
            vel_axes.plot(rec.t, rec.v_c[:, j], color=COLOURS.get(rec.controller), lw=0.8,
                          ls=("-", "--", ":", "-.")[j], label=f"{LABELS.get(rec.controller)} {axis}_c")
    # symmetric-log scale: FBSTT's fractions of a m/s and BSTT's tens of m/s
    # on one panel, linear within +-1
    vel_axes.set_yscale("symlog", linthresh=1.0)
    vel_axes.set_title("(c) control velocities v_c (symlog)")
    vel_axes.legend(fontsize=6, ncol=2)
    vel_axes.grid(alpha=0.3)
    force_axes = fig.add_subplot(grid[2:4, 2])
    for rec in records:
        for j in range(5):
            force_axes.plot(rec.t, rec.T_demand[:, j], color=COLOURS.get(rec.controller), lw=0.7,
                            ls=("-", "--", ":", "-.", "-")[j], alpha=0.8,
                            label=f"{LABELS.get(rec.controller)} T{j + 1}")
    force_axes.axhline(1.0, color="grey", lw=1)
    force_axes.axhline(-1.0, color="grey", lw=1)
    force_axes.set_yscale("symlog", linthresh=1.0)
    force_axes.set_title("(d) demanded T_bar, limit +-1 (symlog)")
    force_axes.set_xlabel("t (s)")
    force_axes.legend(fontsize=6, ncol=3)
    force_axes.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def running_time_figure(summaries: list[dict], path: Path, scenario: str = "constrained") -> Path:
    """The form of the paper's Fig. 8: controller running time for the 100 s helix."""
    rows = [s for s in summaries if s["scenario"] == scenario and "step_time_us_median" in s]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    names = [LABELS.get(s["controller"], s["controller"]) for s in rows]
    colours = [COLOURS.get(s["controller"]) for s in rows]
    median = [s["step_time_us_median"] for s in rows]
    p99 = [s["step_time_us_p99"] for s in rows]
    total = [s["step_time_us_median"] * s["steps"] / 1e6 for s in rows]
    x = np.arange(len(rows))
    ax1.bar(x - 0.2, median, 0.4, color=colours, label="median")
    ax1.bar(x + 0.2, p99, 0.4, color=colours, alpha=0.5, label="p99")
    ax1.set_xticks(x, names)
    ax1.set_yscale("log")
    ax1.set_ylabel("controller time per step (us)")
    ax1.legend()
    ax1.grid(alpha=0.3, axis="y")
    ax2.bar(x, total, color=colours)
    ax2.set_xticks(x, names)
    ax2.set_ylabel("controller time for the 100 s helix (s)")
    ax2.set_yscale("log")
    ax2.grid(alpha=0.3, axis="y")
    fig.suptitle("Running time (same machine, same run)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
