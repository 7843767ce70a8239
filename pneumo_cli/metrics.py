"""Run metrics: tracking errors (mm) and the loop's timing statistics (µs)."""

from __future__ import annotations

import math

import numpy as np

SSE_WINDOW_S = 1.0


def _stats(values: np.ndarray) -> dict[str, float]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"median": math.nan, "p99": math.nan, "max": math.nan}
    return {
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
    }


def position_error(log: dict) -> np.ndarray:
    """Reference minus position: the true position where the backend knows it (a simulator),
    else the measured one."""
    y = log["y_true"] if np.all(np.isfinite(log["y_true"])) and log["y_true"].size else log["y"]
    return log["y_ref"] - y


def tracking_metrics(log: dict, rise_end_s: float, ends_at_rest: bool, sse_window_s: float = SSE_WINDOW_S) -> dict:
    """RMSE over every sample (the rise included), max |e| after the rise, and the steady-state
    error (max |e| over the last ``sse_window_s`` of a trajectory that ends at rest), in mm."""
    t = log["t"]
    e = position_error(log)
    finite = np.isfinite(e)
    if not finite.any():
        return {"rmse_mm": None, "max_error_mm": None, "sse_mm": None}
    rmse = float(np.sqrt(np.mean(e[finite] ** 2)))
    after = finite & (t >= rise_end_s)
    max_error = float(np.max(np.abs(e[after]))) if after.any() else None
    sse = None
    if ends_at_rest and t.size:
        window = finite & (t >= max(rise_end_s, t[-1] - sse_window_s))
        if window.any():
            sse = float(np.max(np.abs(e[window])))
    mm = lambda x: None if x is None else x * 1e3  # noqa: E731
    return {"rmse_mm": mm(rmse), "max_error_mm": mm(max_error), "sse_mm": mm(sse)}


def timing_metrics(log: dict) -> dict:
    return {
        "timing_us": _stats(log["compute_us"]),
        "read_us": _stats(log["read_us"]),
        "write_us": _stats(log["write_us"]),
        "late_us": _stats(log["late_us"]),
    }
