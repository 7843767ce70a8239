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

#: Stability criterion: a limit cycle is the position error's fast part (the error minus its
#: moving average over this window, i.e. what is faster than about 20 Hz) swinging beyond
#: ±LIMIT_CYCLE_AMPLITUDE_M (or LIMIT_CYCLE_FRACTION of the amplitude, if larger) on alternate sides
#: LIMIT_CYCLE_SWINGS times in a row, each swing within LIMIT_CYCLE_MAX_HALF_PERIOD_S of the last:
#: a sustained oscillation (what a rig's operator calls unstable), not the one or two swings of a
#: velocity reversal.
LIMIT_CYCLE_WINDOW_S = 0.051
LIMIT_CYCLE_AMPLITUDE_M = 0.1e-3
LIMIT_CYCLE_FRACTION = 0.005
LIMIT_CYCLE_SWINGS = 8
LIMIT_CYCLE_MAX_HALF_PERIOD_S = 0.1

CRITERION = (
    f"'oscillating/diverged' when the run ended in a safe stop, or after the initial rise the "
    f"maximum |error| exceeds {DIVERGED_FRACTION:.0%} of the reference's amplitude (half its "
    f"peak-to-peak range), or the piston reached an end stop (within {END_STOP_MARGIN_M * 1e3:g} mm) "
    f"that the reference stays clear of, or the error's part faster than about 20 Hz swings beyond "
    f"±{LIMIT_CYCLE_AMPLITUDE_M * 1e3:g} mm (or {LIMIT_CYCLE_FRACTION:.1%} of the amplitude) "
    f"{LIMIT_CYCLE_SWINGS} times in a row (a limit cycle); else 'ok'"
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


def measured_error(log: dict) -> np.ndarray:
    """Reference minus the *measured* position: the sensor chain's estimate ``y`` that the loop fed
    to the controller and logged, which is all a rig records (noise and filter lag included)."""
    return log["y_ref"] - log["y"]


#: The tracking metrics' keys, in mm: against the truth where the backend knows it (a simulator;
#: else the measurement), and against the measurement (what a rig's RMSE is taken against).
TRACKING_KEYS = ("rmse_mm", "max_error_mm", "sse_mm", "rmse_measured_mm", "max_error_measured_mm", "sse_measured_mm")


def no_tracking() -> dict:
    """Every tracking metric, none defined (an open-loop run, an empty log)."""
    return dict.fromkeys(TRACKING_KEYS)


def _error_metrics(t: np.ndarray, e: np.ndarray, rise_end_s: float, ends_at_rest: bool,
                   sse_window_s: float) -> tuple[float | None, float | None, float | None]:
    """(RMSE, max |e| after the rise, steady-state error) of one error signal, in m."""
    finite = np.isfinite(e)
    if not finite.any():
        return None, None, None
    rmse = float(np.sqrt(np.mean(e[finite] ** 2)))
    after = finite & (t >= rise_end_s)
    max_error = float(np.max(np.abs(e[after]))) if after.any() else None
    sse = None
    if ends_at_rest and t.size:
        window = finite & (t >= max(rise_end_s, t[-1] - sse_window_s))
        if window.any():
            sse = float(np.max(np.abs(e[window])))
    return rmse, max_error, sse


def _mm(values) -> list[float | None]:
    return [None if x is None else x * 1e3 for x in values]


def tracking_metrics(log: dict, rise_end_s: float, ends_at_rest: bool, sse_window_s: float = SSE_WINDOW_S) -> dict:
    """RMSE over every sample (the rise included), max |e| after the rise, and the steady-state
    error (max |e| over the last ``sse_window_s`` of a trajectory that ends at rest), in mm; each
    against the truth (:func:`position_error`) and against the measurement (:func:`measured_error`)."""
    t = log["t"]
    truth = _error_metrics(t, position_error(log), rise_end_s, ends_at_rest, sse_window_s)
    measured = _error_metrics(t, measured_error(log), rise_end_s, ends_at_rest, sse_window_s)
    return dict(zip(TRACKING_KEYS, _mm(truth) + _mm(measured)))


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
    cycle = limit_cycle(t, y_ref - y, amplitude)
    if cycle is not None:
        frequency, size = cycle
        return RunStatus.UNSTABLE, f"limit cycle: ±{size * 1e3:.3g} mm at {frequency:.3g} Hz"
    return RunStatus.OK, f"max |e| after the rise {worst * 1e3:.3g} mm"


def limit_cycle(t: np.ndarray, error: np.ndarray, amplitude: float) -> tuple[float, float] | None:
    """(frequency Hz, swing m) of the first sustained oscillation of the error's fast part by
    :data:`CRITERION`, or None."""
    if t.size < 3:
        return None
    dt = float(t[1] - t[0])
    width = max(3, int(round(LIMIT_CYCLE_WINDOW_S / dt)) | 1)
    if error.size <= 2 * width:
        return None
    fast = (error - np.convolve(error, np.ones(width) / width, mode="same"))[width:-width]
    threshold = max(LIMIT_CYCLE_AMPLITUDE_M, LIMIT_CYCLE_FRACTION * amplitude)
    beyond = np.flatnonzero(np.abs(fast) > threshold)
    if beyond.size < LIMIT_CYCLE_SWINGS:
        return None
    sides = np.sign(fast[beyond])
    # one swing per run of samples beyond the threshold on one side
    starts = np.concatenate(([0], np.flatnonzero(sides[1:] != sides[:-1]) + 1))
    at = beyond[starts]
    max_gap = LIMIT_CYCLE_MAX_HALF_PERIOD_S / dt
    run = 1
    for i in range(1, at.size):
        run = run + 1 if at[i] - at[i - 1] <= max_gap else 1
        if run >= LIMIT_CYCLE_SWINGS:
            swings = at[i - run + 1:i + 1]
            half_period = float(np.mean(np.diff(swings))) * dt
            size = float(np.max(np.abs(fast[swings[0]:swings[-1] + 1])))
            return 0.5 / half_period, size
    return None


class RunningMetrics:
    """:func:`tracking_metrics` and :func:`timing_metrics` computed chunk by chunk as the tick log
    streams (a :class:`~pneumo_cli.recorder.Recorder` listener), in memory that does not grow with
    the run: sums and maxima for the errors, the last ``sse_window_s`` of rows for the steady-state
    error, and log-spaced histograms (0.1 % wide bins) for the timing quantiles."""

    BINS_PER_DECADE = 1000
    LOW_US, DECADES = 1e-3, 10  # 1 ns to 10 s

    def __init__(self, columns, rise_end_s: float, sse_window_s: float = SSE_WINDOW_S):
        index = {name: i for i, name in enumerate(columns)}
        self._t, self._ref, self._y, self._y_true = index["t"], index["y_ref"], index["y"], index["y_true"]
        self._timing = {key: index[name] for key, name in
                        (("timing_us", "compute_us"), ("read_us", "read_us"), ("write_us", "write_us"), ("late_us", "late_us"))}
        self.rise_end_s = rise_end_s
        self.sse_window_s = sse_window_s
        self.rows = 0
        self.true_all_finite = True
        self.last_t = math.nan
        # per error variant (0: against y_true, 1: against y): sum of squares, count, max after rise
        self._sq = [0.0, 0.0]
        self._n = [0, 0]
        self._max_after = [-math.inf, -math.inf]
        self._tail: list = []  # (t, e_true, e_measured) chunks covering the last window
        n_bins = self.BINS_PER_DECADE * self.DECADES + 2
        self._hist = {key: np.zeros(n_bins, dtype=np.int64) for key in self._timing}
        self._max = {key: -math.inf for key in self._timing}

    def __call__(self, table: np.ndarray) -> None:
        if not len(table):
            return
        t = table[:, self._t]
        ref = table[:, self._ref]
        y_true = table[:, self._y_true]
        self.rows += len(table)
        self.last_t = float(t[-1])
        if self.true_all_finite and not np.all(np.isfinite(y_true)):
            self.true_all_finite = False
        after = t >= self.rise_end_s
        errors = (ref - y_true, ref - table[:, self._y])
        for i, e in enumerate(errors):
            finite = np.isfinite(e)
            if finite.any():
                self._sq[i] += float(np.dot(e[finite], e[finite]))
                self._n[i] += int(finite.sum())
                sel = finite & after
                if sel.any():
                    self._max_after[i] = max(self._max_after[i], float(np.max(np.abs(e[sel]))))
        self._tail.append((t.copy(), errors[0].copy(), errors[1].copy()))
        while len(self._tail) > 1 and self._tail[1][0][0] < self.last_t - self.sse_window_s:
            self._tail.pop(0)
        for key, column in self._timing.items():
            values = table[:, column]
            values = values[np.isfinite(values)]
            if values.size:
                self._max[key] = max(self._max[key], float(values.max()))
                self._hist[key] += np.bincount(self._bin(values), minlength=self._hist[key].size)

    def _bin(self, values: np.ndarray) -> np.ndarray:
        top = self.BINS_PER_DECADE * self.DECADES
        with np.errstate(divide="ignore", invalid="ignore"):
            scaled = np.log10(np.maximum(values, self.LOW_US * 0.5) / self.LOW_US) * self.BINS_PER_DECADE
        index = np.where(values < self.LOW_US, 0, np.clip(np.floor(scaled).astype(np.int64) + 1, 1, top + 1))
        return index.astype(np.int64)

    def _value(self, index: int) -> float:
        if index == 0:
            return 0.0
        return self.LOW_US * 10 ** ((index - 0.5) / self.BINS_PER_DECADE)

    def _quantile(self, key: str, q: float) -> float:
        counts = self._hist[key]
        total = int(counts.sum())
        if total == 0:
            return math.nan
        # numpy's default (linear) percentile sits at rank q·(n-1); take the bin holding that rank.
        rank = q * (total - 1)
        index = int(np.searchsorted(np.cumsum(counts), math.floor(rank) + 1))
        return min(self._value(index), self._max[key])

    def _variant(self, i: int, ends_at_rest: bool) -> tuple[float | None, float | None, float | None]:
        """(RMSE, max |e| after the rise, steady-state error) in m of error variant ``i``."""
        if not self._n[i]:
            return None, None, None
        rmse = math.sqrt(self._sq[i] / self._n[i])
        max_error = self._max_after[i] if self._max_after[i] > -math.inf else None
        sse = None
        if ends_at_rest and self.rows:
            start = max(self.rise_end_s, self.last_t - self.sse_window_s)
            worst = -math.inf
            for t, *errors in self._tail:
                e = errors[i]
                sel = np.isfinite(e) & (t >= start)
                if sel.any():
                    worst = max(worst, float(np.max(np.abs(e[sel]))))
            sse = worst if worst > -math.inf else None
        return rmse, max_error, sse

    def tracking(self, ends_at_rest: bool) -> dict:
        truth = 0 if (self.true_all_finite and self.rows) else 1
        return dict(zip(TRACKING_KEYS, _mm(self._variant(truth, ends_at_rest)) + _mm(self._variant(1, ends_at_rest))))

    def timing(self) -> dict:
        out = {}
        for key in self._timing:
            if self._max[key] == -math.inf:
                out[key] = {"median": math.nan, "p99": math.nan, "max": math.nan}
            else:
                out[key] = {"median": self._quantile(key, 0.5), "p99": self._quantile(key, 0.99), "max": self._max[key]}
        return out
