"""One flight's time series as plain arrays, and the paper's figures of merit.

A :class:`RunRecord` is what the in-process study produces directly and what
a flight log (MCAP) is turned back into, so the tables and figures are
computed the same way from both.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uuv_core.gnc import ssa


AXES_POSE = ("x", "y", "z", "psi")
AXES_VEL = ("u", "v", "w", "r")


@dataclass
class RunRecord:
    controller: str  #: "fbstt", "bstt" or "mpc"
    scenario: str  #: "constrained" or "noise"
    t: np.ndarray  #: (N,) mission time of each control step, s
    p_true: np.ndarray  #: (N, 4) true pose at t
    #: (N, 4) the mission's desired pose at the same mission time: what the
    #: user asked for (a trajectory is a function of time), the errors' reference
    p_desired: np.ndarray
    p_estimate: np.ndarray  #: (N, 4) the estimator's pose the controller used
    p_measured: np.ndarray | None  #: (N, 4) raw pose measurements taken at t (NaN where none arrived)
    v_c: np.ndarray  #: (N, 4) commanded body velocity (Table I)
    v_true: np.ndarray  #: (N, 4) true body velocity
    T_demand: np.ndarray  #: (N, 5) demanded normalised thrust (Tables II/III)
    T_applied: np.ndarray  #: (N, 5) applied (saturated) normalised thrust
    step_time_s: np.ndarray  #: (N,) controller compute time per step, s (NaN if unknown)
    extra: dict = field(default_factory=dict)
    #: (N, 4) the reference the controller tracked, at its path time: behind
    #: ``p_desired`` by a reference governor's lag (None: the same as p_desired)
    p_path: np.ndarray | None = None

    def tracking_error(self) -> np.ndarray:
        """(N, 4) e = p_d - p_true with the heading wrapped (eq. 10)."""
        e = self.p_desired - self.p_true
        e[:, 3] = ssa(e[:, 3])
        return e


def signed_extreme(values: np.ndarray) -> list[float]:
    """Per column, the signed value of largest magnitude (the paper's tables)."""
    idx = np.nanargmax(np.abs(values), axis=0)
    return [float(values[i, j]) for j, i in enumerate(idx)]


def summarize(record: RunRecord, last_window_s: float = 50.0) -> dict:
    """The figures of merit of one run (the fields of summary.json).

    The errors are the mission's, at mission time: over the last
    ``last_window_s`` of the record against the mission's pose at each
    step's mission time, and at the last step against the pose the mission
    asks for then (the helix's end).  ``rms_on_path_last_50s`` is the same
    RMS against the path the controller tracked (late by ``path_lag_s``)."""
    e = record.tracking_error()
    window = record.t >= record.t[-1] - last_window_s
    position_error = np.linalg.norm(e[:, :3], axis=1)
    p_path = record.p_desired if record.p_path is None else record.p_path
    path_error = np.linalg.norm(p_path[:, :3] - record.p_true[:, :3], axis=1)
    summary = {
        "controller": record.controller,
        "scenario": record.scenario,
        "duration_s": float(record.t[-1]),
        "steps": int(len(record.t)),
        "max_vc": dict(zip(AXES_VEL, signed_extreme(record.v_c))),
        "max_thrust_demand": {f"T{i + 1}": v for i, v in enumerate(signed_extreme(record.T_demand))},
        "peak_abs_thrust_demand": float(np.max(np.abs(record.T_demand))),
        "max_thrust_applied": float(np.max(np.abs(record.T_applied))),
        "saturated_fraction": float(np.mean(np.any(np.abs(record.T_demand) > 1.0, axis=1))),
        "final_error": dict(zip(AXES_POSE, (float(x) for x in e[-1]))),
        "rms_error_last_50s": float(np.sqrt(np.mean(position_error[window] ** 2))),
        "max_error_last_50s": float(np.max(position_error[window])),
        "final_position_error": float(position_error[-1]),
        "rms_on_path_last_50s": float(np.sqrt(np.mean(path_error[window] ** 2))),
    }
    times = record.step_time_s[np.isfinite(record.step_time_s)]
    if len(times):
        summary["step_time_us_median"] = float(np.median(times) * 1e6)
        summary["step_time_us_p99"] = float(np.percentile(times, 99) * 1e6)
    if record.p_measured is not None:
        summary["estimation"] = estimation_errors(record)
    summary.update(record.extra)
    return summary


def estimation_errors(record: RunRecord, warmup_s: float = 5.0) -> dict:
    """RMS errors against truth of the estimate and of the raw measurements,
    each over the instants at which a fresh measurement arrived (so neither
    is charged for the staleness of a 10 Hz fix)."""
    keep = record.t >= warmup_s
    truth = record.p_true[keep]
    measured = record.p_measured[keep]
    estimate = record.p_estimate[keep]
    result = {}
    fresh_position = np.all(np.isfinite(measured[:, :3]), axis=1)
    fresh_heading = np.isfinite(measured[:, 3])
    for label, data in (("estimate", estimate), ("measurement", measured)):
        err = data - truth
        position = err[fresh_position, :3]
        heading = ssa(err[fresh_heading, 3])
        result[f"{label}_rms_position_m"] = float(np.sqrt(np.mean(np.sum(position ** 2, axis=1))))
        result[f"{label}_rms_heading_rad"] = float(np.sqrt(np.mean(heading ** 2)))
    return result
