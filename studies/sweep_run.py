"""One run of a sweep: fly a planned :class:`~studies.sweep_spec.Run` in
process and reduce it to the table's figures of merit.

This is what a Dask worker executes (:func:`fly_run`, by reference); the
orchestration is :mod:`studies.sweep`, the tables and figures
:mod:`studies.sweep_report`, and both take :data:`METRICS` from here.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from uuv_core.config import Section

from .closed_loop import HelixMission, fly_in_process
from .feasibility import helix_thrust_need
from .sweep_spec import Run, build_configs

#: the figures of merit of a run, in table order (:func:`figures_of_merit`)
METRICS = ("peak_demand", "saturated_fraction", "rms_last_50s", "final_error", "max_error", "rms_on_path",
           "thrust_need", "path_lag_s", "unconstrained_peak", "qp_active_fraction", "completed")
#: trajectory kept every this many control steps (0.5 s at 50 Hz)
TRAJECTORY_STRIDE = 25


def figures_of_merit(record) -> dict[str, Any]:
    """The table's figures of merit of one run.

    - ``peak_demand``: the largest demanded |T_bar| of any thruster at any
      step (summarize's ``peak_abs_thrust_demand``; the paper's claim is
      that it stays <= 1);
    - ``saturated_fraction``: the share of steps with some |T_bar| > 1
      (summarize's);
    - ``rms_last_50s``: RMS 3-D position error over mission time 50-100 s
      (the last 50 s) against the mission's reference at that mission time
      (summarize's ``rms_error_last_50s``): a trajectory is a function of
      time, so a path flown late counts as off it;
    - ``final_error``: the 3-D position error at the last step (mission time
      100 s) against where the mission asks the vehicle to be then (the
      helix's end), m;
    - ``max_error``: the largest 3-D position error over the last 50 s, on
      the mission's clock, m (summarize's ``max_error_last_50s``; the first
      seconds are the paper's 10 m start-up offset, common to all runs);
    - ``rms_on_path``: the RMS of ``rms_last_50s`` against the path at the
      time the controller tracked it (a reference governor's late path),
      beside ``path_lag_s``: how well the path's shape is held;
    - ``thrust_need``: the share of the true thrusters' limit that steady
      motion on the helix needs (:func:`studies.feasibility.helix_thrust_need`;
      filled in by :func:`fly_run`, NaN here);
    - ``path_lag_s``: how late the path is at the end, s (a reference
      governor's lag; 0 for the controllers without one);
    - ``unconstrained_peak``, ``qp_active_fraction``: for a controller with a
      prioritised allocation, the largest demand eq. (8) would have made and
      the share of steps the QP allocated (NaN for the others);
    - ``completed``: every step flown and the true state finite throughout.
    """
    from gcs_tools.run_record import summarize

    summary = summarize(record)
    finite = bool(np.all(np.isfinite(record.p_true)) and np.all(np.isfinite(record.T_demand)))
    return {
        "peak_demand": summary["peak_abs_thrust_demand"],
        "saturated_fraction": summary["saturated_fraction"],
        "rms_last_50s": summary["rms_error_last_50s"],
        "final_error": summary["final_position_error"],
        "max_error": summary["max_error_last_50s"],
        "rms_on_path": summary["rms_on_path_last_50s"],
        "thrust_need": math.nan,
        "path_lag_s": record.extra.get("path_lag_final_s", 0.0),
        "unconstrained_peak": record.extra.get("unconstrained_peak", math.nan),
        "qp_active_fraction": record.extra.get("qp_active_fraction", math.nan),
        "completed": finite,
    }


def fly_run(run: dict[str, Any]) -> dict[str, Any]:
    """Fly one planned run (a :meth:`Run.to_dict`); a run that fails is a
    result (``completed`` false, the error kept), not an exception."""
    spec_run = Run.from_dict(run)
    start = time.perf_counter()
    result: dict[str, Any] = {"id": spec_run.run_id, "run": run, "error": None}
    try:
        base = spec_run.base
        autopilot, sim = build_configs(base["autopilot"]["name"], base["sim"]["name"], spec_run)
        mission = HelixMission.from_config(Section.load(base["mission"]["name"]).section("mission"),
                                           spec_run.duration)
        record = fly_in_process(spec_run.controller, spec_run.scenario, autopilot, sim,
                                mission.waypoint_trajectory(), mission.helix, spec_run.duration, seed=spec_run.seed)
        result["metrics"] = figures_of_merit(record) | {"thrust_need": helix_thrust_need(sim, mission.helix)}
        if spec_run.keep_trajectory:
            result["trajectory"] = {
                "true": np.round(record.p_true[::TRAJECTORY_STRIDE, :3], 4).tolist(),
                "desired": np.round(record.p_desired[::TRAJECTORY_STRIDE, :3], 4).tolist(),
            }
    except Exception as exc:  # noqa: BLE001 -- a diverged run is a finding of the sweep
        result["metrics"] = {m: math.nan for m in METRICS[:-1]} | {"completed": False}
        result["error"] = f"{type(exc).__name__}: {exc}"
    result["wall_s"] = time.perf_counter() - start
    return result
