"""Recordings: run folders and CSV files read into SI columns, and the zero-phase filter (3.4.1, 3.5)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pneumo_cli.errors import PneumoError




@dataclass
class Recording:
    """One recording in SI: time, position, absolute pressures, the four valve voltages."""

    source: str
    t: np.ndarray
    y: np.ndarray | None
    pa: np.ndarray | None
    pb: np.ndarray | None
    u: dict[int, np.ndarray]
    system: Any = None    # the SystemProfile the run was recorded with, when known

    @property
    def rate(self) -> float:
        return sample_rate(self.t, self.source)


def sample_rate(t: np.ndarray, source: str = "recording") -> float:
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        raise PneumoError(f"{source}: {t.size} samples; expected a recording of many samples")
    dt = np.diff(t)
    step = float(np.median(dt))
    if not step > 0 or np.any(dt <= 0):
        raise PneumoError(f"{source}: the time column t is not increasing; expected samples in time order")
    if np.max(np.abs(dt - step)) > 0.05 * step:
        raise PneumoError(f"{source}: the samples are not evenly spaced in t (step {step:g} s ± {np.max(np.abs(dt - step)):.2g} s); expected a fixed sample rate")
    return 1.0 / step


def _log_file(path: Path) -> Path:
    return path / "log.csv" if path.is_dir() else path


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """A tick log (a run folder or a CSV with a header of column names) as numpy columns."""
    from pneumo_cli.recorder import read_csv

    path = Path(path)
    file = _log_file(path)
    if not file.is_file():
        what = "no log.csv in this folder" if path.is_dir() else "no such file"
        raise PneumoError(f"{path}: {what}; expected a run folder or a CSV tick log")
    try:
        log = read_csv(file)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise PneumoError(f"{file}: cannot read the tick log: {exc}") from None
    if "t" not in log:
        raise PneumoError(f"{file}: no column 't'; expected a tick log with columns t, y, pa, pb, u1..u4 (or y_V, pa_V, pb_V)")
    return log


def _run_system(path: Path):
    """The system profile a run folder was recorded with, or None."""
    from pneumo_cli.profiles import loader

    folder = path if path.is_dir() else path.parent
    profile = folder / "profile.yaml"
    if not profile.is_file():
        return None
    return loader.load_system(str(profile))[0]


def load_recording(path: str | Path, system=None, signals: str = "auto") -> Recording:
    """A run folder (or log CSV) as a :class:`Recording` in SI units.

    ``signals``: ``raw`` (sensor volts through the calibration of the run's own profile, else of
    ``system``), ``estimate`` (the ``y``, ``pa``, ``pb`` columns), ``true`` (a simulator's
    ``*_true`` columns) or ``auto`` (raw when the volts and a calibration are there, else estimate).
    """
    from pneumo_cli.signals import Calibration

    if signals not in ("auto", "raw", "estimate", "true"):
        raise PneumoError(f"signals: expected auto, raw, estimate or true, got {signals!r}")
    path = Path(path)
    log = read_log(path)
    source = str(_log_file(path))
    own = _run_system(path)
    profile = own if own is not None else system
    if isinstance(profile, str):
        from pneumo_cli.profiles import loader

        profile = loader.load_system(profile)[0]
    has_volts = all(k in log for k in ("y_V", "pa_V", "pb_V"))
    if signals == "auto":
        signals = "raw" if has_volts and profile is not None else "estimate"
    if signals == "raw":
        if not has_volts:
            raise PneumoError(f"{source}: no raw sensor columns y_V, pa_V, pb_V; expected them for signals=raw (or use signals=estimate)")
        if profile is None:
            raise PneumoError(f"{source}: no profile.yaml beside the log; expected a system profile to convert the sensor volts")
        cal = Calibration(profile.sensors, profile.gas.atmospheric_pressure_Pa)
        y = cal.y_gain * log["y_V"] + cal.y_offset
        pa = cal.pa_gain * log["pa_V"] + cal.pa_offset
        pb = cal.pb_gain * log["pb_V"] + cal.pb_offset
    else:
        suffix = "_true" if signals == "true" else ""
        y, pa, pb = (log.get(name + suffix) for name in ("y", "pa", "pb"))
        if signals == "true" and pa is None and pb is None:
            raise PneumoError(f"{source}: no columns y_true, pa_true, pb_true; expected a simulator's log for signals=true")
    u = {i: log[f"u{i}"] for i in range(1, 5) if f"u{i}" in log}
    return Recording(source, log["t"], y, pa, pb, u, profile)


def zero_phase(x: np.ndarray, cutoff_Hz: float, rate_Hz: float, order: int = 6) -> np.ndarray:
    """Butterworth low-pass run forward and backward (Matlab's ``filtfilt``: no phase lag), in
    second-order sections.

    The ends are padded by an odd reflection (a ramp continues as a ramp, so a segment that starts
    on a steep rise is not bent over) about the end value of a quadratic fitted to the first and
    last period of the cut-off, not about the raw end sample: with noisy data a reflection
    about one noisy sample would offset the whole padding by that sample's noise.
    """
    from scipy import signal

    x = np.asarray(x, dtype=float)
    n = x.size
    if not 0.0 < cutoff_Hz < 0.5 * rate_Hz:
        raise PneumoError(f"cutoff: {cutoff_Hz:g} Hz; expected a value between 0 and half the sample rate ({0.5 * rate_Hz:g} Hz)")
    if n < 4:
        raise PneumoError(f"{n} samples; expected more to filter")
    sos = signal.butter(order, cutoff_Hz, btype="low", fs=rate_Hz, output="sos")
    pad = min(n - 1, max(3 * (2 * order + 1), int(3.0 * rate_Hz / cutoff_Hz)))
    k = min(n, max(5, int(rate_Hz / cutoff_Hz)))
    s = np.arange(k, dtype=float)
    first = float(np.polyval(np.polyfit(s, x[:k], 2), 0.0))
    last = float(np.polyval(np.polyfit(s, x[n - k:], 2), k - 1.0))
    head = 2.0 * first - x[pad:0:-1]
    tail = 2.0 * last - x[n - 2:n - 2 - pad:-1]
    extended = np.concatenate([head, x, tail])
    return signal.sosfiltfilt(sos, extended, padtype=None)[pad:pad + n]


def resolve_system(system, folder: Path | None = None):
    from pneumo_cli.profiles import loader

    if system is None and folder is not None:
        system = _run_system(folder)
    if system is None:
        system = "3sd-t"
    if isinstance(system, (str, Path)):
        system = loader.load_system(str(system))[0]
    return system
