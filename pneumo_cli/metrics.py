"""Run metrics: tracking errors (mm) and the loop's timing statistics (µs)."""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

SSE_WINDOW_S = 1.0

#: Stability criterion: after the initial rise, a maximum |error| above this fraction of the
#: reference's amplitude (half its peak-to-peak range over the run) means the loop lost the motion.
DIVERGED_FRACTION = 0.25
#: Stability criterion: the piston within this distance of an end stop (m) after the rise, while the
#: reference stays further inside, means it hit the stop.
END_STOP_MARGIN_M = 0.05e-3

CRITERION = (
    f"'oscillating/diverged' when the run ended in a safe stop, or after the initial rise the "
    f"maximum |error| exceeds {DIVERGED_FRACTION:.0%} of the reference's amplitude (half its "
    f"peak-to-peak range), or the piston reached an end stop (within {END_STOP_MARGIN_M * 1e3:g} mm) "
    f"that the reference stays clear of; else 'ok'"
)


class RunStatus(str, Enum):
    """A run's status by :data:`CRITERION` (``error``: it could not be set up or it crashed)."""

    OK = "ok"
    UNSTABLE = "oscillating/diverged"
    ERROR = "error"

    def __str__(self) -> str:
        return self.value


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


def classify(log: dict, rise_end_s: float, stroke_m: float, stop_reason: str | None) -> tuple[RunStatus, str]:
    """(status, reason) of a run by the criterion :data:`CRITERION`."""
    if stop_reason:
        return RunStatus.UNSTABLE, f"safe stop: {stop_reason}"
    t = log["t"]
    y_ref = log["y_ref"]
    y = log["y_true"] if log["y_true"].size and np.all(np.isfinite(log["y_true"])) else log["y"]
    if not t.size:
        return RunStatus.UNSTABLE, "no ticks"
    if not np.all(np.isfinite(y)):
        return RunStatus.UNSTABLE, "non-finite position"
    amplitude = 0.5 * float(np.ptp(y_ref))
    after = t >= rise_end_s
    if not after.any():
        return RunStatus.OK, "run ends before the rise does"
    err = np.abs(y_ref[after] - y[after])
    worst = float(err.max())
    if amplitude > 0 and worst > DIVERGED_FRACTION * amplitude:
        return RunStatus.UNSTABLE, (
            f"max |e| after the rise {worst * 1e3:.3g} mm > {DIVERGED_FRACTION:.0%} of the amplitude {amplitude * 1e3:.3g} mm"
        )
    ya, ra = y[after], y_ref[after]
    low = (ya <= END_STOP_MARGIN_M) & (ra > 2 * END_STOP_MARGIN_M)
    high = (ya >= stroke_m - END_STOP_MARGIN_M) & (ra < stroke_m - 2 * END_STOP_MARGIN_M)
    if low.any() or high.any():
        return RunStatus.UNSTABLE, "the piston hit an end stop the reference stays clear of"
    return RunStatus.OK, f"max |e| after the rise {worst * 1e3:.3g} mm"
