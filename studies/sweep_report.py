"""A sweep's table, report and figures, from its runs and their results.

Success, per run: it completed, no control step demanded more than full
thrust (``saturated_fraction == 0``, i.e. peak demanded |T_bar| <= 1: the
paper's claim for FBSTT) and the RMS 3-D error over mission time 50-100 s
is below :data:`RMS_LIMIT` (the paper's noise is +-0.1 m).  The error is
measured against the mission's reference at mission time, what the user
asked for; a reference governor that runs the path late is off it by its
lag.  The error against the late path (``rms_on_path``) and the lag
(``path_lag_s``) are reported beside it.

A run is *feasible* when the helix's steady motion needs at most
:data:`FEASIBLE_NEED` of the true thrusters' limit on every thruster
(``thrust_need``, :mod:`studies.feasibility`): the report gives the success
rate over those runs, and the lag of the others.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from gcs_tools.paper_report import COLOURS, LABELS  # noqa: E402

from .results import write_section
from .sweep_run import METRICS  # noqa: E402
from .sweep_spec import Run, SweepSpec, toml_value  # noqa: E402

RMS_LIMIT = 0.1  #: m
LAG_LIMIT = 0.05  #: s: on time at the end (0.06 m along the helix at its 1.12 m/s)
FEASIBLE_NEED = 0.95  #: the share of the true thrust the helix may need to count as feasible
PERCENTILES = (5, 25, 50, 75, 95)


def success(table: pd.DataFrame) -> pd.Series:
    return table["completed"] & (table["saturated_fraction"] == 0.0) & (table["rms_last_50s"] < RMS_LIMIT)


def _column(values: list[Any]) -> list[Any]:
    """A swept key's column: numbers as floats, anything else as TOML text."""
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values]
    if all(isinstance(v, bool) for v in values):
        return values
    return [toml_value(v) for v in values]


def results_table(spec: SweepSpec, runs: list[Run], results: dict[str, dict]) -> pd.DataFrame:
    """One row per planned run with a result, in plan order."""
    rows = [(run, results[run.run_id]) for run in runs if run.run_id in results]
    data: dict[str, list] = {"controller": [r.controller for r, _ in rows], "seed": [r.seed for r, _ in rows]}
    if spec.has_cases:
        data["case"] = [r.case for r, _ in rows]
    for key in spec.swept_keys:
        data[key] = _column([r.values[key] for r, _ in rows])
    for metric in METRICS:
        data[metric] = [res["metrics"].get(metric, np.nan) for _, res in rows]
    table = pd.DataFrame(data)
    table["seed"] = table["seed"].astype("int64")
    table["completed"] = table["completed"].astype(bool)
    for metric in METRICS[:-1]:
        table[metric] = table[metric].astype(float)
    return table


def _lag(group: pd.DataFrame) -> str:
    if not len(group):
        return "-"
    lag = group["path_lag_s"].dropna()
    return f"{lag.median():.2f} / {lag.max():.2f}" if len(lag) else "-"


def _on_time(group: pd.DataFrame) -> str:
    """The share of runs whose path is at most LAG_LIMIT late at the end."""
    lag = group["path_lag_s"].dropna()
    return f"{100 * (lag <= LAG_LIMIT).mean():.0f} %" if len(lag) else "-"


def _case_label(spec: SweepSpec, row: pd.Series) -> str:
    """A case: its [[case]] label and its grid point (the draws are the population within it)."""
    parts = [str(row["case"])] if spec.has_cases else []
    parts += [f"{k.rsplit('.', 1)[-1]} = {row[k]:g}" if isinstance(row[k], float) else f"{k.rsplit('.', 1)[-1]} = {row[k]}"
              for k in spec.grid]
    return ", ".join(parts) or "all"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def report_markdown(spec: SweepSpec, table: pd.DataFrame, results: dict[str, dict], runs: list[Run]) -> str:
    ok = success(table)
    with_case = table.assign(_case=[_case_label(spec, row) for _, row in table.iterrows()], _ok=ok)
    swept = ", ".join(f"`{k}`" for k in spec.swept_keys) or "none"
    draws = ""
    if spec.draws:
        parts = []
        for d in spec.draws:
            p = d.params
            text = {"uniform": lambda: f"uniform [{p['low']:g}, {p['high']:g}]",
                    "normal": lambda: f"normal ({p['mean']:g}, {p['std']:g})",
                    "choice": lambda: "one of " + ", ".join(f"{v:g}" if isinstance(v, float) else str(v)
                                                            for v in p["values"])}[d.distribution]()
            parts.append(f"`{d.key}` {text}" + (f" (all {d.broadcast})" if d.broadcast else "")
                         + (f" (each of {d.elements})" if getattr(d, "elements", 0) else ""))
        counts = ", ".join(f"{LABELS.get(c, c)} {n}" for c, n in spec.draw_count.items())
        draws = f" Monte-Carlo draws per case: {counts}; " + "; ".join(parts) + "."
    lines = [
        f"Sweep `{spec.name}` ({spec.source}): {len(table)} runs of the {spec.duration:g} s helix, scenario "
        f"`{spec.scenario}`, spec seed {spec.seed}; swept: {swept}.{draws}",
        "",
        f"Success: the run completed, no control step demanded |T_bar| > 1, and the RMS 3-D error over mission "
        f"time {spec.duration - 50:g}-{spec.duration:g} s is below {RMS_LIMIT:g} m, against the mission's "
        f"reference at mission time (a path flown late is off it). *On path* is the same RMS against the path "
        f"at the time the controller tracked it, *lag* how late that path is at the end, *on time* the share "
        f"of runs at most {LAG_LIMIT:g} s late. Feasible: the helix's steady "
        f"motion needs at most {FEASIBLE_NEED:g} of the true thrusters' limit on every thruster "
        f"(`thrust_need`, computed from the simulator's true parameters).",
        "",
        "Success rate per controller and case:",
        "",
    ]
    feasible = with_case["thrust_need"] <= FEASIBLE_NEED
    with_case = with_case.assign(_feasible=feasible)
    rows = []
    for (controller, case), group in with_case.groupby(["controller", "_case"], sort=False):
        easy = group[group["_feasible"]]
        hard = group[~group["_feasible"] & group["thrust_need"].notna()]
        rows.append([LABELS.get(controller, controller), case, str(len(group)),
                     f"{100 * group['_ok'].mean():.0f} % ({int(group['_ok'].sum())})",
                     f"{len(easy)}: {100 * easy['_ok'].mean():.0f} %" if len(easy) else "0",
                     f"{100 * (group['saturated_fraction'] == 0).mean():.0f} %",
                     f"{group['peak_demand'].median():.3f}", f"{group['peak_demand'].max():.3f}",
                     f"{group['rms_last_50s'].median():.3f}", f"{group['rms_last_50s'].max():.3f}",
                     f"{group['rms_on_path'].median():.3f}" if group["rms_on_path"].notna().any() else "-",
                     _lag(easy), _on_time(easy), _lag(hard)])
    lines.append(_md_table(["controller", "case", "runs", "success", "feasible: success", "never over the limit",
                            "peak demand median", "peak demand max", "RMS median (m)", "RMS max (m)",
                            "on path RMS median (m)", "lag median / max, feasible (s)", "feasible: on time",
                            "lag median / max, infeasible (s)"], rows))
    governed = with_case[with_case["unconstrained_peak"].notna()]
    if len(governed):
        lines += ["", "With a prioritised allocation, the demand eq. (8) asked for before it, and how often "
                  "the QP allocated:", ""]
        rows = []
        for (controller, case), group in governed.groupby(["controller", "_case"], sort=False):
            rows.append([LABELS.get(controller, controller), case,
                         f"{group['unconstrained_peak'].median():.3f}", f"{group['unconstrained_peak'].max():.3f}",
                         f"{100 * (group['unconstrained_peak'] <= 1.0).mean():.0f} %",
                         f"{100 * group['qp_active_fraction'].max():.2f} %"])
        lines.append(_md_table(["controller", "case", "eq. (8) peak median", "eq. (8) peak max",
                                "runs with eq. (8) within 1", "steps allocated by the QP, max"], rows))
    lines += ["", "Percentiles per controller (all cases):", ""]
    rows = []
    for controller, group in table.groupby("controller", sort=False):
        for metric, unit in (("peak_demand", ""), ("rms_last_50s", " (m)"), ("rms_on_path", " (m)"),
                             ("saturated_fraction", ""), ("path_lag_s", " (s)"), ("thrust_need", "")):
            values = group[metric].dropna()
            cells = [f"{np.percentile(values, q):.3f}" if len(values) else "-" for q in PERCENTILES]
            rows.append([LABELS.get(controller, controller), f"{metric}{unit}"] + cells +
                        [f"{values.max():.3f}" if len(values) else "-"])
    lines.append(_md_table(["controller", "figure"] + [f"p{q}" for q in PERCENTILES] + ["max"], rows))
    failed = [results[r.run_id] for r in runs if r.run_id in results and results[r.run_id].get("error")]
    if failed:
        lines += ["", f"{len(failed)} runs did not complete; the first: {failed[0]['error']}"]
    return "\n".join(lines) + "\n"


def write_report(spec: SweepSpec, table: pd.DataFrame, runs: list[Run], results: dict[str, dict],
                 path: Path) -> str:
    body = report_markdown(spec, table, results, runs)
    path.write_text(f"# Sweep {spec.name}\n\n{body}")
    return body


def update_results_file(path: Path, name: str, body: str) -> None:
    """Write ``body`` into the section ``sweep-NAME`` of ``path`` (docs/results.md),
    replacing what is there (:func:`studies.results.write_section`)."""
    target = Path(path)
    shown = f"{target.parent.name}/{target.name}" if target.parent.name else target.name
    write_section(path, f"sweep-{name}", f"Robustness sweep: {name}", body,
                  f"uuv-sweep configs/sweeps/{name}.toml --out {name} --results {shown}")


# -- figures ---------------------------------------------------------------

def write_figures(spec: SweepSpec, table: pd.DataFrame, runs: list[Run], results: dict[str, dict],
                  out: Path) -> list[Path]:
    written = []
    if spec.keep_trajectories:
        written.append(tracking_figure(spec, runs, results, out / "tracking_3d.png"))
    if len(table):
        written.append(distributions_figure(spec, table, out / "distributions.png"))
    if len(spec.heatmap) == 2 and len(table):
        written.append(heatmap_figure(spec, table, out / "success_heatmap.png"))
    return written


def tracking_figure(spec: SweepSpec, runs: list[Run], results: dict[str, dict], path: Path) -> Path:
    """The form of the paper's Fig. 5: the 3-D helix tracked under each case
    (the first seed and draw of each controller and case)."""
    fig = plt.figure(figsize=(9, 8))
    ax = fig.add_subplot(projection="3d")
    shown, desired = set(), None
    colours = plt.get_cmap("viridis")
    groups = []
    for run in runs:
        result = results.get(run.run_id)
        key = (run.controller, run.case, json.dumps(run.values, sort_keys=True) if not spec.has_cases else "")
        if result is None or "trajectory" not in result or key in shown or run.draw:
            continue
        shown.add(key)
        groups.append((run, np.array(result["trajectory"]["true"])))
        if desired is None:
            desired = np.array(result["trajectory"]["desired"])
    if desired is not None:
        ax.plot(desired[:, 0], desired[:, 1], desired[:, 2], "k--", lw=1.5, label="desired")
    for i, (run, path_true) in enumerate(groups):
        label = run.case or ", ".join(f"{k.rsplit('.', 1)[-1]} = {v}" for k, v in run.values.items())
        if len(spec.controllers) > 1:
            label = f"{LABELS.get(run.controller, run.controller)} {label}"
        ax.plot(path_true[:, 0], path_true[:, 1], path_true[:, 2], lw=1.1,
                color=colours(i / max(1, len(groups) - 1)), label=label)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z, depth (m)")
    ax.invert_zaxis()
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"3-D helix tracking, {spec.name} (form of the paper's Fig. 5)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def distributions_figure(spec: SweepSpec, table: pd.DataFrame, path: Path) -> Path:
    """Box plots of peak demand and RMS, per controller (and case, when few)."""
    labelled = table.assign(_case=[_case_label(spec, row) for _, row in table.iterrows()])
    groups = list(labelled.groupby(["controller", "_case"], sort=False))
    if len(groups) > 12:
        groups = [((c, "all"), g) for c, g in labelled.groupby("controller", sort=False)]
    names = [f"{LABELS.get(c, c)}" + ("" if case == "all" else f"\n{case}") for (c, case), _ in groups]
    fig, axes = plt.subplots(1, 2, figsize=(max(8, 1.4 * len(groups) + 4), 5))
    for ax, metric, title in ((axes[0], "peak_demand", "peak demanded |T_bar|"),
                              (axes[1], "rms_last_50s", "RMS 3-D error, last 50 s (m)")):
        data = [g[metric].dropna().to_numpy() for _, g in groups]
        parts = ax.boxplot(data, patch_artist=True)
        ax.set_xticks(range(1, len(names) + 1), names, fontsize=7)
        for patch, ((controller, _), _) in zip(parts["boxes"], groups):
            patch.set_facecolor(COLOURS.get(controller, "grey"))
            patch.set_alpha(0.5)
        ax.axhline(1.0 if metric == "peak_demand" else RMS_LIMIT, color="grey", ls="--", lw=1)
        ax.set_yscale("log")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Sweep {spec.name}: {len(table)} runs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _axis_bins(values: pd.Series, bins: int) -> tuple[pd.Series, list[str]]:
    """Each value's bin and the bins' labels: the distinct values when few, else equal-width bins."""
    distinct = sorted(values.dropna().unique())
    if len(distinct) <= bins or not pd.api.types.is_numeric_dtype(values):
        labels = [f"{v:g}" if isinstance(v, float) else str(v) for v in distinct]
        return values.map({v: i for i, v in enumerate(distinct)}), labels
    edges = np.linspace(min(distinct), max(distinct), bins + 1)
    index = np.clip(np.digitize(values, edges[1:-1]), 0, bins - 1)
    return pd.Series(index, index=values.index), [f"{a:.3g}-{b:.3g}" for a, b in zip(edges[:-1], edges[1:])]


def heatmap_figure(spec: SweepSpec, table: pd.DataFrame, path: Path) -> Path:
    """Success rate over the two heat-map axes, one panel per controller."""
    kx, ky = spec.heatmap
    ix, xlabels = _axis_bins(table[kx], spec.bins)
    iy, ylabels = _axis_bins(table[ky], spec.bins)
    ok = success(table)
    controllers = list(dict.fromkeys(table["controller"]))
    fig, axes = plt.subplots(1, len(controllers), figsize=(4.8 * len(controllers) + 1, 4.5), squeeze=False)
    for ax, controller in zip(axes[0], controllers):
        mine = table["controller"] == controller
        rate = np.full((len(ylabels), len(xlabels)), np.nan)
        count = np.zeros_like(rate, dtype=int)
        for y in range(len(ylabels)):
            for x in range(len(xlabels)):
                cell = mine & (ix == x) & (iy == y)
                count[y, x] = int(cell.sum())
                if count[y, x]:
                    rate[y, x] = 100.0 * ok[cell].mean()
        image = ax.imshow(rate, origin="lower", cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
        for y in range(len(ylabels)):
            for x in range(len(xlabels)):
                if count[y, x]:
                    ax.text(x, y, f"{rate[y, x]:.0f} %\nn={count[y, x]}", ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(xlabels)), xlabels, fontsize=7, rotation=30)
        ax.set_yticks(range(len(ylabels)), ylabels, fontsize=7)
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_title(LABELS.get(controller, controller))
    fig.colorbar(image, ax=axes[0].tolist(), label="success (%)")
    fig.suptitle(f"Sweep {spec.name}: success rate")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
