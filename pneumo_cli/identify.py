"""Identification of the plant from recordings (thesis chapter 3): sensor calibration (3.2.2),
valve mass flow (3.4.1–3.4.2) with its bipolynomial surface (3.4.9), and friction (3.5).

Every function here works on plain numpy columns (a run folder's ``log.csv`` read back, or any
recording with the same column names), is callable from a notebook, and raises a one-line
:class:`~pneumo_cli.errors.PneumoError` naming the file and what was expected on bad input. The
``pneumo identify`` commands are thin layers on top.

Decisions on what the thesis leaves open (each is a keyword argument):

* Signals. The thesis differentiates the *raw* measurements, filtered offline with a zero-phase
  Butterworth filter (``filtfilt``). A run folder records both the raw sensor volts (``y_V``,
  ``pa_V``, ``pb_V``) and the loop's estimate (``y``, ``pa``, ``pb``: after the causal low-pass
  in ``sensors.mode: full``). ``signals="raw"`` (the default when the volts are there) converts the
  volts with the calibration of the profile the run was recorded with (its ``profile.yaml``);
  ``"estimate"`` takes the estimate columns, ``"true"`` a simulator's true state.
* Filtering. ``scipy.signal.butter`` in second-order sections and ``sosfiltfilt`` (filtfilt
  without the round-off of the transfer-function form at low cut-offs), odd extension at the ends
  (a ramp continues as a ramp, so a segment that starts with a steep rise is not bent over) about
  a fitted end value (see :func:`zero_phase`). 6th order for the valve pressures, as 3.4.1; 4th
  for the friction signals (3.5 gives no order).
  The cut-off is a parameter, as the thesis tuned it per data set.
* Valve flow mesh. 3.4.2.2 fits the surface after "down-sampling at a series of fixed pressure
  points by linear interpolation": each constant-voltage segment is interpolated at pressure
  points ``pressure_step`` apart, so that a slow approach to the final pressure does not outweigh
  the fast start. Samples with a flow below ``min_flow_fraction`` of the experiment's largest flow
  are left out: there the valve has shut (the final pressure P_f of 3.4.6) and the physical model
  is the clipped surface (zero), which a polynomial cannot follow.
* Friction. 3.5.3 holds while the piston slides and is not touching an end stop: samples within
  ``stop_margin`` of an end stop or slower than ``min_speed`` are left out, and so are their
  neighbours within three (end stop) and one and a half (stuck) periods of the cut-off: the
  zero-phase filter spreads an impact's force, and the step in acceleration when the piston
  sticks, over about that. Default cut-off 40 Hz: on the simulator it recovers the parameters both
  from exact signals and with the sensor noise of 3.2.3 (``sensors.mode: full``). Velocity bins: 1 mm/s wide below 0.01 m/s (the thesis's "smaller interval size ... for a
  better Stribeck velocity estimation"), 10 mm/s above, up to 0.4 m/s, on both signs.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, NamedTuple, Sequence

import numpy as np

from pneumo_cli import units
from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants

# --------------------------------------------------------------------------------------------
# Sensor calibration (3.2.2)
# --------------------------------------------------------------------------------------------


class FitStats(NamedTuple):
    """How well a straight line fits: R², the largest and the RMS residual (in the reference's SI unit)."""

    r2: float
    max_residual: float
    rms_residual: float
    n: int


class LinearFit(NamedTuple):
    """physical = gain · volts + offset, by least squares (``gain, offset, stats = calibrate_linear(...)``)."""

    gain: float
    offset: float
    stats: FitStats


def calibrate_linear(reference: Sequence[float], volts: Sequence[float]) -> LinearFit:
    """Least-squares line ``reference ≈ gain · volts + offset`` (the linear regression of 3.2.2).

    Units are the caller's: pass SI references to get SI gain (per volt) and offset.
    """
    x = np.asarray(volts, dtype=float).ravel()
    yv = np.asarray(reference, dtype=float).ravel()
    if x.shape != yv.shape:
        raise PneumoError(f"calibration: {x.size} voltages for {yv.size} reference values; expected one voltage per reference value")
    if x.size < 3:
        raise PneumoError(f"calibration: {x.size} points; expected at least 3 (two fix a line and leave no residual to judge it by)")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(yv))):
        raise PneumoError("calibration: non-finite values; expected numbers")
    if np.ptp(x) == 0.0:
        raise PneumoError("calibration: every voltage is the same; expected readings over a range of reference values")
    design = np.column_stack([x, np.ones_like(x)])
    (gain, offset), *_ = np.linalg.lstsq(design, yv, rcond=None)
    residual = yv - (gain * x + offset)
    total = float(np.sum((yv - yv.mean()) ** 2))
    r2 = 1.0 - float(np.sum(residual**2)) / total if total > 0 else float("nan")
    stats = FitStats(r2, float(np.max(np.abs(residual))), float(np.sqrt(np.mean(residual**2))), int(x.size))
    return LinearFit(float(gain), float(offset), stats)


_HEADER = re.compile(r"^\s*(?P<name>[^\[\(]*?)\s*(?:[\[\(]\s*(?P<unit>[^\]\)]*?)\s*[\]\)])?\s*$")

# Sensor column names (normalized: lower case, letters and digits) → the profile's sensors key.
_SENSOR_KEYS = {
    "pa": "pressure_a", "pressurea": "pressure_a", "pressure_a": "pressure_a", "chambera": "pressure_a",
    "pasensor": "pressure_a", "pasensorreading": "pressure_a", "ua": "pressure_a",
    "pb": "pressure_b", "pressureb": "pressure_b", "pressure_b": "pressure_b", "chamberb": "pressure_b",
    "pbsensor": "pressure_b", "pbsensorreading": "pressure_b", "ub": "pressure_b",
    "y": "position", "position": "position", "lvdt": "position", "uy": "position", "ysensor": "position",
}

# Display units for the table and the YAML block.
_DISPLAY = {units.PRESSURE: ("MPa", 1e6), units.LENGTH: ("m", 1.0)}


@dataclass
class SensorFit:
    column: str          # the table's column header
    key: str             # the profile key (sensors.<key>) or the column's name if unknown
    gain: float          # SI per volt (Pa/V or m/V)
    offset: float        # SI (Pa, gauge, for pressures; m for positions)
    r2: float
    max_residual: float  # SI
    rms_residual: float  # SI
    n: int


@dataclass
class SensorCalibration:
    source: str
    reference: str               # the reference column's header
    quantity: str                # "pressure" or "position"
    dimension: tuple
    sensors: list[SensorFit] = field(default_factory=list)

    @property
    def display_unit(self) -> tuple[str, float]:
        return _DISPLAY[self.dimension]


def _parse_header(source: str, header: str, index: int) -> tuple[str, float, tuple, str]:
    """(name, scale to SI, dimension, unit text) of one column header such as ``pa [V]``."""
    match = _HEADER.match(header)
    name = (match.group("name") if match else header).strip()
    unit = (match.group("unit") or "").strip() if match else ""
    if not unit:
        raise PneumoError(
            f"{source}: column {index + 1} {header!r} has no unit; expected a header like 'gauge_pressure [MPa]', "
            f"'position [mm]' or 'pa [V]'"
        )
    try:
        scale, dim = units.parse_unit(unit)
    except units.UnitError as exc:
        raise PneumoError(f"{source}: column {header!r}: {exc}") from None
    return name or f"column {index + 1}", scale, dim, unit


def read_calibration_table(path: str | Path) -> tuple[str, tuple, np.ndarray, list[tuple[str, str, np.ndarray]]]:
    """Read a calibration table: (reference header, reference dimension, reference values in SI,
    [(sensor header, sensor name, volts)]). Blank lines and ``#`` comments are skipped."""
    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise PneumoError(f"{source}: no such file; expected a CSV calibration table")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise PneumoError(f"{source}: cannot read: {exc}") from None
    lines = [(n + 1, line) for n, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise PneumoError(f"{source}: empty; expected a header line and rows of numbers")
    dialect = "\t" if "\t" in lines[0][1] and "," not in lines[0][1] else ","
    rows = [(n, next(csv.reader([line], delimiter=dialect))) for n, line in lines]
    header_line, header = rows[0]
    header = [h.strip() for h in header]
    if len(header) < 2:
        raise PneumoError(f"{source}: line {header_line}: one column; expected a reference column and at least one sensor column in volts")
    parsed = [_parse_header(source, h, i) for i, h in enumerate(header)]
    reference = [i for i, (_, _, dim, _) in enumerate(parsed) if dim != units.VOLTAGE]
    sensors = [i for i, (_, _, dim, _) in enumerate(parsed) if dim == units.VOLTAGE]
    if len(reference) != 1:
        if not reference:
            raise PneumoError(f"{source}: every column is in volts; expected one reference column with a pressure or length unit, e.g. 'gauge_pressure [MPa]'")
        names = ", ".join(repr(header[i]) for i in reference)
        raise PneumoError(f"{source}: several columns are not in volts ({names}); expected one reference column and sensor columns in V")
    ref = reference[0]
    ref_dim = parsed[ref][2]
    if ref_dim not in (units.PRESSURE, units.LENGTH):
        raise PneumoError(
            f"{source}: column {header[ref]!r}: unit {parsed[ref][3]!r} is {units.dimension_name(ref_dim)}; "
            f"expected a pressure (e.g. MPa) or a length (e.g. mm)"
        )
    data = []
    for n, row in rows[1:]:
        if len(row) != len(header):
            raise PneumoError(f"{source}: line {n}: {len(row)} values; expected {len(header)} (one per column of the header)")
        values = []
        for cell, h in zip(row, header):
            try:
                values.append(float(cell))
            except ValueError:
                raise PneumoError(f"{source}: line {n}: column {h!r}: {cell.strip()!r} is not a number; expected a number in every cell") from None
        data.append(values)
    if len(data) < 3:
        raise PneumoError(f"{source}: {len(data)} data rows; expected at least 3 calibration points")
    table = np.array(data, dtype=float)
    ref_values = table[:, ref] * parsed[ref][1]
    name = parsed[ref][0].lower()
    if ref_dim == units.PRESSURE and "abs" in name:
        raise PneumoError(
            f"{source}: column {header[ref]!r} looks absolute; expected gauge pressure (the profile adds the atmospheric pressure, 3.2.1)"
        )
    out = [(header[i], parsed[i][0], table[:, i] * parsed[i][1]) for i in sensors]
    return header[ref], ref_dim, ref_values, out


def _sensor_key(name: str, quantity: str) -> str:
    norm = re.sub(r"[^a-z0-9_]", "", name.lower().replace(" ", ""))
    key = _SENSOR_KEYS.get(norm) or _SENSOR_KEYS.get(norm.replace("_", ""))
    if key == "position" and quantity != "position":
        return norm or name
    if key in ("pressure_a", "pressure_b") and quantity != "pressure":
        return norm or name
    return key or name


def calibrate_sensors(path: str | Path) -> SensorCalibration:
    """Fit each sensor column of a calibration table against its reference column (3.2.2).

    The table is a CSV with a header: one reference column with a unit (``gauge_pressure [MPa]``,
    ``position [mm]``) and one column per sensor in volts (``pa [V]``, ``pb [V]``). Gains and
    offsets come back in SI; a pressure offset is gauge (the profile adds P0), as in 3.2.1.
    """
    source = str(path)
    ref_header, ref_dim, reference, sensors = read_calibration_table(path)
    quantity = "pressure" if ref_dim == units.PRESSURE else "position"
    result = SensorCalibration(source, ref_header, quantity, ref_dim)
    for header, name, volts in sensors:
        try:
            fit = calibrate_linear(reference, volts)
        except PneumoError as exc:
            raise PneumoError(f"{source}: column {header!r}: {str(exc).split(': ', 1)[-1]}") from None
        result.sensors.append(SensorFit(header, _sensor_key(name, quantity), fit.gain, fit.offset, *fit.stats))
    return result


# --------------------------------------------------------------------------------------------
# Recordings
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Valve mass flow (3.4.1) and the bipolynomial surface (3.4.9)
# --------------------------------------------------------------------------------------------

CHAMBER_OF_VALVE = {1: "a", 2: "a", 3: "b", 4: "b"}
CHARGING = {1: True, 2: False, 3: True, 4: False}
PARTNER = {1: 2, 2: 1, 3: 4, 4: 3}


@dataclass
class FlowSamples:
    """Mass flow measured through one valve: voltage (V), chamber pressure (Pa, absolute),
    flow (kg/s, ≥ 0 when the valve passes air the way it should), time (s), segment number."""

    u: np.ndarray
    p: np.ndarray
    flow: np.ndarray
    t: np.ndarray
    segment: np.ndarray

    @classmethod
    def empty(cls) -> "FlowSamples":
        z = np.zeros(0)
        return cls(z, z, z, z, np.zeros(0, dtype=int))

    @classmethod
    def concat(cls, parts: Iterable["FlowSamples"]) -> "FlowSamples":
        parts = list(parts)
        if not parts:
            return cls.empty()
        seg, offset = [], 0
        for part in parts:
            seg.append(part.segment + offset)
            offset += int(part.segment.max()) + 1 if part.segment.size else 0
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("u", "p", "flow", "t")), np.concatenate(seg))


def _segments(mask: np.ndarray, u: np.ndarray, tolerance: float = 1e-3) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` holds and ``u`` stays constant."""
    out = []
    n = mask.size
    k = 0
    while k < n:
        if not mask[k]:
            k += 1
            continue
        start = k
        while k + 1 < n and mask[k + 1] and abs(u[k + 1] - u[start]) <= tolerance:
            k += 1
        out.append((start, k + 1))
        k += 1
    return out


def measure_valve_flow(
    log: dict | Recording,
    constants: PlantConstants,
    chamber: str | None = None,
    valve_index: int = 1,
    cutoff_Hz: float = 40.0,
    order: int = 6,
    dead_zone_V: float = 1.6,
    position: float | None = None,
    min_samples: int = 20,
    max_motion_m: float = 0.5e-3,
    source: str = "recording",
) -> FlowSamples:
    """Mass flow of one valve from the chamber pressure at a fixed piston, eq. 3.4.2:
    ``ṁ = V / (K·R·T) · dP/dt`` with V the chamber volume at the held position (A_a·L + V_a0 at
    the extended stop), dP/dt the central difference of the zero-phase low-passed pressure.

    ``log`` holds columns ``t``, ``pa`` or ``pb`` (Pa, absolute), ``u<valve_index>`` (V) and
    optionally ``y`` (m) and the partner valve's voltage. Each stretch where the valve is open
    (``u > dead_zone_V``) at a constant voltage and the chamber's other valve is closed is one
    segment, filtered on its own. An exhaust valve's flow is ``−V/(KRT)·dP/dt``.
    """
    if valve_index not in CHAMBER_OF_VALVE:
        raise PneumoError(f"valve: {valve_index!r}; expected 1, 2, 3 or 4")
    own = CHAMBER_OF_VALVE[valve_index]
    chamber = (chamber or own).lower()
    if chamber not in ("a", "b"):
        raise PneumoError(f"chamber: {chamber!r}; expected a or b")
    if chamber != own:
        raise PneumoError(f"chamber {chamber.upper()}: valve {valve_index} is on chamber {own.upper()}")
    if isinstance(log, Recording):
        source = log.source
        cols = {"t": log.t, "y": log.y, "pa": log.pa, "pb": log.pb, **{f"u{i}": v for i, v in log.u.items()}}
    else:
        cols = log
    p_name, u_name, other_name = f"p{chamber}", f"u{valve_index}", f"u{PARTNER[valve_index]}"
    for name in ("t", p_name, u_name):
        if cols.get(name) is None:
            raise PneumoError(f"{source}: no column {name!r}; expected t, {p_name} and {u_name} for a valve {valve_index} experiment")
    t = np.asarray(cols["t"], dtype=float)
    p = np.asarray(cols[p_name], dtype=float)
    u = np.asarray(cols[u_name], dtype=float)
    other = cols.get(other_name)
    y = cols.get("y")
    rate = sample_rate(t, source)
    dt = 1.0 / rate
    mask = u > dead_zone_V
    if other is not None:
        mask &= np.asarray(other, dtype=float) <= dead_zone_V
    mask &= np.isfinite(p)
    parts = []
    for start, stop in _segments(mask, u):
        if stop - start < min_samples:
            continue
        seg_p = p[start:stop]
        if y is not None:
            # Drift between the first and the last fifth, by medians: a raw LVDT signal carries
            # its carrier ripple (3.2.3), which a range (max - min) would count as motion.
            seg_y = np.asarray(y[start:stop], dtype=float)
            fifth = max(1, seg_y.size // 5)
            ends = np.array([np.median(seg_y[:fifth]), np.median(seg_y[-fifth:]), np.median(seg_y)])
            motion = float(np.ptp(ends))
            if motion > max_motion_m:
                raise PneumoError(
                    f"{source}: the piston moved {motion * 1e3:.3f} mm while valve {valve_index} was at {u[start]:.3g} V "
                    f"(t = {t[start]:.3f}–{t[stop - 1]:.3f} s); expected it held at an end stop (3.4.1)"
                )
            held = float(np.median(seg_y)) if position is None else position
        else:
            held = position if position is not None else (constants.stroke if chamber == "a" else 0.0)
        volume = constants.volume_a(held) if chamber == "a" else constants.volume_b(held)
        smooth = zero_phase(seg_p, cutoff_Hz, rate, order)
        dp = np.gradient(smooth, dt)  # central differences inside, second order at the ends
        flow = volume / constants.krt * dp  # 3.4.2
        if not CHARGING[valve_index]:
            flow = -flow
        n = stop - start
        parts.append(FlowSamples(np.full(n, float(np.median(u[start:stop]))), smooth, flow, t[start:stop], np.zeros(n, dtype=int)))
    if not parts:
        raise PneumoError(
            f"{source}: valve {valve_index} is never open (above {dead_zone_V:g} V for {min_samples} samples) with valve "
            f"{PARTNER[valve_index]} closed; expected a valve {valve_index} step experiment (3.4.1)"
        )
    return FlowSamples.concat(parts)


def flow_mesh(
    samples: FlowSamples, pressure_step: float = 10e3, min_flow: float = 0.0,
    p_min: float = -math.inf, p_max: float = math.inf,
) -> FlowSamples:
    """Down-sample each segment at fixed pressure points, ``pressure_step`` apart, by linear
    interpolation (3.4.2.2), keeping only samples with flow above ``min_flow`` and pressures in
    [``p_min``, ``p_max``]."""
    parts = []
    for seg in np.unique(samples.segment):
        sel = (samples.segment == seg) & (samples.flow > min_flow) & (samples.p >= p_min) & (samples.p <= p_max)
        if np.count_nonzero(sel) < 2:
            continue
        p, f = samples.p[sel], samples.flow[sel]
        order = np.argsort(p, kind="stable")
        p, f = p[order], f[order]
        lo = math.ceil(p[0] / pressure_step) * pressure_step
        grid = np.arange(lo, p[-1] + 1e-9 * pressure_step, pressure_step)
        if grid.size == 0:
            continue
        flow = np.interp(grid, p, f)
        u = np.full(grid.size, float(samples.u[sel][0]))
        parts.append(FlowSamples(u, grid, flow, np.full(grid.size, np.nan), np.full(grid.size, int(seg))))
    return FlowSamples.concat(parts)


def _power_basis(x: np.ndarray, center: float, scale: float) -> np.ndarray:
    z = (x - center) / scale
    return np.column_stack([np.ones_like(z), z, z * z])


def fit_bipolynomial(u: Sequence[float], p: Sequence[float], flow: Sequence[float]) -> tuple[list[float], float]:
    """The nine coefficients ``[a, b, c, d, e, f, g, h, i]`` of eq. 3.4.9 (u in V, P in Pa, flow
    in kg/s) by linear least squares, and the RMSE of the fit (eq. 3.4.10, kg/s).

    For conditioning the fit is made in centred, scaled variables (u', P' of order one), then
    expanded back exactly into the powers of u and P the profile uses.
    """
    u = np.asarray(u, dtype=float).ravel()
    p = np.asarray(p, dtype=float).ravel()
    m = np.asarray(flow, dtype=float).ravel()
    if not (u.size == p.size == m.size):
        raise PneumoError(f"bipolynomial fit: {u.size} voltages, {p.size} pressures, {m.size} flows; expected equal numbers")
    if u.size < 9:
        raise PneumoError(f"bipolynomial fit: {u.size} samples; expected at least 9 for the 9 coefficients of 3.4.9")
    if np.unique(np.round(u, 6)).size < 3 or np.unique(np.round(p, 0)).size < 3:
        raise PneumoError("bipolynomial fit: expected at least 3 different voltages and 3 different pressures (a second-order surface in both)")
    cu, su = float(np.mean(u)), float(np.ptp(u)) / 2 or 1.0
    cp, sp = float(np.mean(p)), float(np.ptp(p)) / 2 or 1.0
    bu, bp = _power_basis(u, cu, su), _power_basis(p, cp, sp)
    # Column j*3+k is u'^j P'^k: the same order as [a..i] (a = u⁰P⁰, b = u⁰P¹, ..., i = u²P²).
    design = np.column_stack([bu[:, j] * bp[:, k] for j in range(3) for k in range(3)])
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0] = 1.0
    scaled, *_ = np.linalg.lstsq(design / norms, m, rcond=None)
    c = (scaled / norms).reshape(3, 3)
    # (x - c)^j / s^j = Σ_a binom(j, a) x^a (-c)^(j-a) / s^j
    def expansion(center, scale):
        t = np.zeros((3, 3))
        for j in range(3):
            for a in range(j + 1):
                t[j, a] = math.comb(j, a) * (-center) ** (j - a) / scale**j
        return t

    tu, tp = expansion(cu, su), expansion(cp, sp)
    raw = tu.T @ c @ tp  # raw[a, b] = Σ_jk tu[j, a] c[j, k] tp[k, b]
    coefficients = [float(x) for x in raw.ravel()]
    residual = m - bipolynomial(coefficients, u, p)
    return coefficients, float(np.sqrt(np.mean(residual**2)))


def bipolynomial(coefficients: Sequence[float], u, p):
    """Eq. 3.4.9 as it stands (no dead zone, no clipping): numpy-vectorised."""
    a, b, c, d, e, f, g, h, i = coefficients
    u = np.asarray(u, dtype=float)
    p = np.asarray(p, dtype=float)
    return (a + (b + c * p) * p) + (d + (e + f * p) * p) * u + (g + (h + i * p) * p) * u * u


@dataclass
class ValveIdentification:
    valve: int
    coefficients: list[float]
    rmse: float                 # eq. 3.4.10 over the mesh, kg/s
    max_flow: float             # the largest measured (mesh) flow, kg/s (Table 3.4.2, "measurement")
    fit_max_flow: float         # the fit's largest value over the measured mesh, kg/s (Table 3.4.2)
    voltages: list[float]
    pressure_range: tuple[float, float]
    mesh: FlowSamples
    samples: FlowSamples
    sources: list[str]


def resolve_system(system, folder: Path | None = None):
    from pneumo_cli.profiles import loader

    if system is None and folder is not None:
        system = _run_system(folder)
    if system is None:
        system = "3sd-t"
    if isinstance(system, (str, Path)):
        system = loader.load_system(str(system))[0]
    return system


def identify_valve(
    run_folders: Sequence[str | Path],
    system=None,
    valve: int = 1,
    cutoff_Hz: float = 40.0,
    order: int = 6,
    pressure_step: float = 10e3,
    min_flow_fraction: float = 0.02,
    limit_margin: float = 10e3,
    signals: str = "auto",
) -> ValveIdentification:
    """Identify one valve's bipolynomial flow surface (3.4.1–3.4.2) from a valve experiment: a set
    of runs, one per voltage (steps (1)–(5) of 3.4.1), each holding the piston at an end stop.

    ``system`` (a SystemProfile, a profile name or path; default: the first run's own profile,
    else 3sd-t) gives the chamber geometry, the gas constants and the valve's dead zone.

    The mesh leaves out pressures within ``limit_margin`` of the pressure the valve drives the
    chamber towards (Ps for a charging valve, P0 for an exhaust valve): there the flow collapses
    to zero (DESIGN: no charging at P ≥ Ps, no exhausting at P ≤ P0), which a second-order surface
    cannot follow, and the zero-phase filter spreads that collapse over the last few kPa.

    On experiments simulated with the shipped 3sd-t profile, valve 1 comes back to 0.1 % of its
    largest flow. Valves 2–4 come back to 9–14 %: their physical model is flat where it reaches
    the max_flow cap of Table 3.4.2 (valve 3 below 0.44 MPa, valves 2 and 4 near Ps) and zero on
    the falling branch, a clipped surface no second-order bipolynomial follows.
    """
    if valve not in CHAMBER_OF_VALVE:
        raise PneumoError(f"--valve: {valve!r}; expected 1, 2, 3 or 4")
    folders = [Path(f) for f in run_folders]
    if not folders:
        raise PneumoError("valve identification: no runs given; expected one run folder per voltage (3.4.1)")
    system = resolve_system(system, folders[0])
    constants = PlantConstants(system)
    dead_zone = system.valves.as_list[valve - 1].dead_zone_V
    parts, sources = [], []
    for folder in folders:
        rec = load_recording(folder, system, signals)
        parts.append(measure_valve_flow(rec, constants, None, valve, cutoff_Hz, order, dead_zone))
        sources.append(rec.source)
    samples = FlowSamples.concat(parts)
    top = float(np.max(samples.flow)) if samples.flow.size else 0.0
    if not top > 0:
        raise PneumoError(f"{sources[0]}: no positive flow through valve {valve}; expected the chamber pressure to {'rise' if CHARGING[valve] else 'fall'}")
    if CHARGING[valve]:
        p_min, p_max = -math.inf, constants.supply - limit_margin
    else:
        p_min, p_max = constants.atmosphere + limit_margin, math.inf
    mesh = flow_mesh(samples, pressure_step, min_flow_fraction * top, p_min, p_max)
    try:
        coefficients, rmse = fit_bipolynomial(mesh.u, mesh.p, mesh.flow)
    except PneumoError as exc:
        raise PneumoError(f"{', '.join(sources)}: {exc}") from None
    fitted = bipolynomial(coefficients, mesh.u, mesh.p)
    return ValveIdentification(
        valve, coefficients, rmse, float(np.max(mesh.flow)), float(np.max(fitted)),
        sorted(set(float(x) for x in np.round(mesh.u, 4))),
        (float(np.min(mesh.p)), float(np.max(mesh.p))), mesh, samples, sources,
    )


# --------------------------------------------------------------------------------------------
# Friction (3.5)
# --------------------------------------------------------------------------------------------


@dataclass
class FrictionSamples:
    v: np.ndarray        # velocity estimate, m/s
    force: np.ndarray    # friction estimate of 3.5.3, N
    a: np.ndarray        # acceleration estimate, m/s²


def friction_samples(
    log: dict | Recording,
    constants: PlantConstants,
    cutoff_Hz: float = 40.0,
    order: int = 4,
    stop_margin_m: float = 0.2e-3,
    min_speed: float = 1e-3,
    stop_guard_s: float | None = None,
    stick_guard_s: float | None = None,
    source: str = "recording",
) -> FrictionSamples:
    """Friction from the force balance 3.5.3, ``F_f = P_a·A_a − P_b·A_b − P0·A_rod − F_l − M·â``,
    on zero-phase-filtered position and pressures (the same filter on each, so the balance holds
    for the filtered signals too), velocity and acceleration by central differences.

    Left out: samples within ``stop_margin_m`` of an end stop and within ``stop_guard_s`` of one
    (default three periods of the cut-off: the filter spreads an impact's force over about that),
    samples slower than ``min_speed`` (stuck: 3.5.1's other branches) and within
    ``stick_guard_s`` of one (default one and a half periods: a piston that stops and sticks
    changes its acceleration at once, which the filter spreads too), and the first and last ``stop_guard_s`` of
    the record (the filter's ends).
    """
    if isinstance(log, Recording):
        source = log.source
        cols = {"t": log.t, "y": log.y, "pa": log.pa, "pb": log.pb}
    else:
        cols = log
    for name in ("t", "y", "pa", "pb"):
        if cols.get(name) is None:
            raise PneumoError(f"{source}: no column {name!r}; expected t, y, pa and pb for friction identification (3.5)")
    t = np.asarray(cols["t"], dtype=float)
    rate = sample_rate(t, source)
    dt = 1.0 / rate
    if t.size < 4 * (2 * order + 1):
        raise PneumoError(f"{source}: {t.size} samples; expected a longer recording")
    y = np.asarray(cols["y"], dtype=float)
    yf = zero_phase(y, cutoff_Hz, rate, order)
    paf = zero_phase(np.asarray(cols["pa"], dtype=float), cutoff_Hz, rate, order)
    pbf = zero_phase(np.asarray(cols["pb"], dtype=float), cutoff_Hz, rate, order)
    v = np.gradient(yf, dt)
    a = np.gradient(v, dt)
    c = constants
    force = paf * c.area_a - pbf * c.area_b - c.atmosphere * c.area_rod - c.load_force - c.mass * a  # 3.5.3
    stop_guard = 3.0 / cutoff_Hz if stop_guard_s is None else stop_guard_s
    stick_guard = 1.5 / cutoff_Hz if stick_guard_s is None else stick_guard_s
    at_stop = (yf <= stop_margin_m) | (yf >= c.stroke - stop_margin_m)
    stuck = np.abs(v) < min_speed
    bad = _dilate(at_stop, int(round(stop_guard * rate))) | _dilate(stuck, int(round(stick_guard * rate))) | ~np.isfinite(force)
    edge = int(round(stop_guard * rate))
    if edge > 0:
        bad[:edge] = True
        bad[-edge:] = True
    keep = ~bad
    return FrictionSamples(v[keep], force[keep], a[keep])


def _dilate(mask: np.ndarray, width: int) -> np.ndarray:
    """``mask`` widened by ``width`` samples on each side."""
    if width <= 0 or not mask.any():
        return mask.copy()
    return np.convolve(mask.astype(float), np.ones(2 * width + 1), mode="same") > 0.5


def velocity_bin_edges(v_max: float = 0.4, fine_below: float = 0.01, fine_step: float = 1e-3, coarse_step: float = 0.01) -> np.ndarray:
    """Bin edges on |v|: ``fine_step`` wide below ``fine_below``, ``coarse_step`` above, up to ``v_max`` (3.5)."""
    fine = np.arange(0.0, fine_below, fine_step)
    coarse = np.arange(fine_below, v_max + 0.5 * coarse_step, coarse_step)
    return np.unique(np.concatenate([fine, coarse]))


@dataclass
class FrictionMap:
    v: np.ndarray       # bin mean velocity (signed), m/s
    force: np.ndarray   # bin mean friction, N
    count: np.ndarray


def bin_friction(v: np.ndarray, force: np.ndarray, edges: np.ndarray | None = None, min_count: int = 5) -> FrictionMap:
    """Average the velocity-friction map over velocity bins, each sign separately (Fig. 3.5.3)."""
    edges = velocity_bin_edges() if edges is None else np.asarray(edges, dtype=float)
    out_v, out_f, out_n = [], [], []
    for sign in (-1.0, 1.0):
        speed = sign * v
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (speed > lo) & (speed <= hi)
            n = int(np.count_nonzero(sel))
            if n >= min_count:
                out_v.append(float(np.mean(v[sel])))
                out_f.append(float(np.mean(force[sel])))
                out_n.append(n)
    order = np.argsort(out_v)
    return FrictionMap(np.asarray(out_v)[order], np.asarray(out_f)[order], np.asarray(out_n, dtype=int)[order])


def stribeck(params: Sequence[float], v):
    """The sliding branch of 3.5.1: [Fc + (Fs − Fc)·exp(−(v/vs)²)]·sgn(v) + Fv·v."""
    fc, fs, fv, vs = params
    v = np.asarray(v, dtype=float)
    return (fc + (fs - fc) * np.exp(-((v / vs) ** 2))) * np.sign(v) + fv * v


def initial_guess(fmap: FrictionMap, fine_below: float = 0.01) -> tuple[float, float, float, float]:
    """The starting point the thesis reads off the averaged map (3.5: Fc = 3.5 N, Fs = 5.6 N,
    Fv = 6 N·s/m, vs = 0.1 m/s from Fig. 3.5.3), as a rule on the odd-folded map |v| → sgn(v)·F:

    * Fv and Fc: a straight line through the upper third of the speeds (slope, intercept);
    * Fs: the mean friction of the low-speed bins (below ``fine_below``), at least Fc;
    * vs: the speed where the friction above the line has fallen to 1/e of Fs − Fc.
    """
    speed = np.abs(fmap.v)
    folded = np.sign(fmap.v) * fmap.force
    order = np.argsort(speed)
    speed, folded = speed[order], folded[order]
    top = speed >= speed.max() * 2.0 / 3.0
    if np.count_nonzero(top) >= 2 and np.ptp(speed[top]) > 0:
        fv, fc = np.polyfit(speed[top], folded[top], 1)
    else:
        fv, fc = 0.0, float(np.min(folded))
    fv = max(float(fv), 0.0)
    fc = float(np.clip(fc, 0.0, np.max(folded)))
    low = speed < fine_below
    fs = float(np.mean(folded[low])) if np.any(low) else float(folded[0])
    fs = max(fs, fc)
    excess = folded - (fc + fv * speed)
    target = (fs - fc) / math.e
    below = np.nonzero(excess <= target)[0]
    vs = float(speed[below[0]]) if below.size and fs > fc else float(np.median(speed))
    vs = max(vs, 1e-3)
    return fc, fs, fv, vs


@dataclass
class FrictionIdentification:
    coulomb: float
    static: float
    viscous: float
    stribeck_velocity: float
    rmse: float                    # over the bins, N
    initial: tuple[float, float, float, float]
    map: FrictionMap
    n_samples: int
    sources: list[str]
    success: bool = True
    message: str = ""

    def as_tuple(self) -> tuple[float, float, float, float]:
        return self.coulomb, self.static, self.viscous, self.stribeck_velocity


def fit_stribeck(fmap: FrictionMap, initial: Sequence[float] | None = None):
    """Nonlinear least squares (``scipy.optimize.least_squares``, the ``lsqnonlin`` of 3.5) of the
    sliding branch of 3.5.1 on the binned map, both signs jointly. Parametrised with
    Fs = Fc + ΔF, ΔF ≥ 0, so the result always satisfies Fs ≥ Fc. Returns (params, rmse, result)."""
    from scipy.optimize import least_squares

    if fmap.v.size < 5:
        raise PneumoError(f"friction fit: {fmap.v.size} velocity bins with data; expected at least 5 (the model has 4 parameters)")
    fc0, fs0, fv0, vs0 = initial if initial is not None else initial_guess(fmap)
    x0 = np.array([max(fc0, 0.0), max(fs0 - fc0, 0.0), max(fv0, 0.0), max(vs0, 1e-3)])
    scale = np.array([max(abs(fc0), 1.0), max(abs(fs0 - fc0), 0.1), max(abs(fv0), 1.0), max(vs0, 1e-2)])

    def residual(x):
        fc, dfs, fv, vs = x
        return stribeck((fc, fc + dfs, fv, vs), fmap.v) - fmap.force

    result = least_squares(residual, x0, bounds=([0.0, 0.0, 0.0, 1e-4], [np.inf, np.inf, np.inf, 10.0]), x_scale=scale)
    fc, dfs, fv, vs = (float(x) for x in result.x)
    rmse = float(np.sqrt(np.mean(result.fun**2)))
    return (fc, fc + dfs, fv, vs), rmse, result


def identify_friction(
    logs: Sequence[dict | Recording | str | Path],
    constants: PlantConstants | None = None,
    cutoff_Hz: float = 40.0,
    order: int = 4,
    stop_margin_m: float = 0.2e-3,
    min_speed: float = 1e-3,
    stop_guard_s: float | None = None,
    stick_guard_s: float | None = None,
    edges: np.ndarray | None = None,
    min_count: int = 5,
    system=None,
    signals: str = "auto",
) -> FrictionIdentification:
    """Stribeck friction parameters Fc, Fs, Fv, vs (3.5.1) from open-loop recordings (3.5):
    friction samples by 3.5.3 (:func:`friction_samples`), averaged in velocity bins
    (:func:`bin_friction`), then fitted from the thesis's initial-guess rule (:func:`initial_guess`).

    ``logs``: recordings (dicts of columns or :class:`Recording`) or run folders / CSV paths.
    ``constants``: the plant's geometry and mass (default: from ``system``, or the first run's profile).
    """
    if not logs:
        raise PneumoError("friction identification: no recordings given; expected open-loop runs (3.5)")
    recordings, sources = [], []
    for item in logs:
        if isinstance(item, (str, Path)):
            rec = load_recording(item, system, signals)
            recordings.append(rec)
            sources.append(rec.source)
        else:
            recordings.append(item)
            sources.append(getattr(item, "source", "recording"))
    if constants is None:
        first = next((r.system for r in recordings if isinstance(r, Recording) and r.system is not None), None)
        constants = PlantConstants(resolve_system(system if system is not None else first))
    vs_, fs_ = [], []
    for rec, src in zip(recordings, sources):
        s = friction_samples(rec, constants, cutoff_Hz, order, stop_margin_m, min_speed, stop_guard_s, stick_guard_s, source=src)
        vs_.append(s.v)
        fs_.append(s.force)
    v = np.concatenate(vs_)
    force = np.concatenate(fs_)
    fmap = bin_friction(v, force, edges, min_count)
    if fmap.v.size < 5:
        raise PneumoError(
            f"{', '.join(sources)}: {v.size} sliding samples in {fmap.v.size} velocity bins; expected runs where the piston "
            f"slides in mid-stroke at a range of speeds (at least 5 bins of {min_count} samples)"
        )
    initial = initial_guess(fmap)
    params, rmse, result = fit_stribeck(fmap, initial)
    return FrictionIdentification(*params, rmse, initial, fmap, int(v.size), sources, bool(result.success), str(result.message))


# --------------------------------------------------------------------------------------------
# Synthetic experiments with pneumo's own simulator
# --------------------------------------------------------------------------------------------

DEFAULT_VOLTAGES = (1.8, 2.0, 2.2, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)


def _run(profile: str, sets: list, duration: float, out: Path, ctrl: str = "open-loop", note: dict | None = None, sensors: str | None = None) -> Path:
    from pneumo_cli.session import RunRequest, execute, prepare

    request = RunRequest(profile=profile, ctrl=ctrl, set=list(sets), duration=duration, out=out, plots=False, sensors=sensors)
    prepared = prepare(request)
    if note:
        prepared.resolved["experiment"] = note
    outcome = execute(prepared, out, plots=False)
    if outcome.result.stop_reason is not None:
        raise PneumoError(f"{out}: the simulated experiment stopped early: {outcome.result.stop_reason}")
    return outcome.folder


def simulate_valve_experiment(
    out: str | Path,
    valve: int = 1,
    voltages: Sequence[float] = DEFAULT_VOLTAGES,
    profile: str = "3sd-t",
    duration: float = 2.0,
    step_at: float = 0.1,
    sets: Sequence[tuple[str, Any]] = (),
    sensors: str | None = None,
) -> list[Path]:
    """The valve experiment of 3.4.1 on the simulator, one run folder per voltage under ``out``.

    The piston is held at an end stop by the chamber pressures: valves 1 and 2 (chamber A) at the
    extended stop y = L, valves 3 and 4 (chamber B) at the retracted stop y = 0 (the force pushes
    into the stop throughout). The measured chamber starts at P0 for a charging valve and at Ps for
    an exhaust valve, the other chamber at P0 (steps (1)–(2)); the valve under test is stepped to
    each voltage at ``step_at`` with the other three closed, for ``duration`` seconds (steps (3)–(5)).
    """
    from pneumo_cli.profiles import loader

    if valve not in CHAMBER_OF_VALVE:
        raise PneumoError(f"--valve: {valve!r}; expected 1, 2, 3 or 4")
    system, _ = loader.load_system(profile, list(sets))
    c = PlantConstants(system)
    chamber = CHAMBER_OF_VALVE[valve]
    start = c.supply if not CHARGING[valve] else c.atmosphere
    held = c.stroke if chamber == "a" else 0.0
    pa, pb = (start, c.atmosphere) if chamber == "a" else (c.atmosphere, start)
    base = [*sets, ("initial.position", held), ("initial.pressure_a", pa), ("initial.pressure_b", pb)]
    out = Path(out)
    folders = []
    for u in voltages:
        folder = out / f"v{valve}-{u:.2f}V"
        note = {"kind": "valve", "valve": valve, "voltage": float(u), "step_at": step_at,
                "description": "3.4.1: piston held at an end stop, one valve stepped, the others closed"}
        step = [("controllers.valve-step.settings", {"valve": valve, "voltage": float(u), "step_at": step_at})]
        folders.append(_run(profile, [*base, *step], duration, folder, "valve-step", note, sensors))
    return folders


# Open-loop signals of the friction experiment (3.5: "different input signals to the valves and
# different initial chamber pressures"), for the shipped clipped-sine ``open-loop`` controller:
# (amplitude V, frequency Hz, offset V, start position mm, start pressures in A and B as fractions
# of the way from P0 to Ps, or None for the balanced mid-range start). Chosen on the 3sd-t profile
# so that the piston slides in mid-stroke from a few mm/s to about 0.28 m/s (the thesis mapped
# 0–0.4 m/s; this 25.4 mm stroke leaves no room to slide much faster away from the end stops).
FRICTION_RUNS = (
    (1.0, 0.5, 2.0, 12.7, None),
    (2.0, 1.0, 1.0, 12.7, (0.3, 0.3)),
    (1.5, 2.0, 2.0, 12.7, None),
    (3.0, 2.0, 1.0, 12.7, (0.5, 0.5)),
    (2.0, 2.0, 2.0, 12.7, None),
)


def simulate_friction_experiment(
    out: str | Path,
    profile: str = "3sd-t",
    runs: Sequence[tuple] = FRICTION_RUNS,
    duration: float = 3.0,
    sets: Sequence[tuple[str, Any]] = (),
    sensors: str | None = None,
) -> list[Path]:
    """The friction experiment of 3.5 on the simulator: open-loop runs (the clipped-sine
    ``open-loop`` controller) with different valve signals and start pressures, one run folder
    each under ``out``. ``runs``: (amplitude V, frequency Hz, offset V, start position mm,
    None or (a, b) start pressures as fractions from P0 to Ps)."""
    from pneumo_cli.profiles import loader

    system, _ = loader.load_system(profile, list(sets))
    c = PlantConstants(system)
    out = Path(out)
    folders = []
    for n, (amplitude, frequency, offset, start_mm, pressures) in enumerate(runs, 1):
        run_sets = [
            *sets,
            ("controllers.open-loop.settings.amplitude", float(amplitude)),
            ("controllers.open-loop.settings.frequency", float(frequency)),
            ("controllers.open-loop.settings.offset", float(offset)),
            ("initial.position", float(start_mm) * 1e-3),
        ]
        if pressures is not None:
            span = c.supply - c.atmosphere
            run_sets += [("initial.pressure_a", c.atmosphere + pressures[0] * span), ("initial.pressure_b", c.atmosphere + pressures[1] * span)]
        note = {"kind": "friction", "amplitude": amplitude, "frequency": frequency, "offset": offset,
                "description": "3.5: open-loop run for the velocity-friction map"}
        folders.append(_run(profile, run_sets, duration, out / f"friction-{n}", None, note, sensors))
    return folders


# --------------------------------------------------------------------------------------------
# Profile blocks
# --------------------------------------------------------------------------------------------


def _g(x: float, digits: int = 6) -> str:
    return f"{x:.{digits}g}"


def calibration_block(cal: SensorCalibration) -> dict:
    """A ``sensors:`` block of the profile (3.2.1: gains per volt, gauge offsets)."""
    unit, scale = cal.display_unit
    block = {}
    for s in cal.sensors:
        block[s.key] = {"gain": f"{_g(s.gain / scale)} {unit}/V", "offset": f"{_g(s.offset / scale)} {unit}"}
    return {"sensors": block}


def valve_block(result: ValveIdentification) -> dict:
    """``valves: v<N>: {max_flow, bipolynomial: {coefficients, max_flow}}`` (3.4.9, Table 3.4.2)."""
    return {"valves": {f"v{result.valve}": {
        "max_flow": f"{result.max_flow:.4g} kg/s",
        "bipolynomial": {"coefficients": [float(f"{c:.5g}") for c in result.coefficients], "max_flow": f"{result.fit_max_flow:.4g} kg/s"},
    }}}


def friction_block(result: FrictionIdentification) -> dict:
    """``friction:`` parameters of 3.5.1."""
    return {"friction": {
        "coulomb": f"{result.coulomb:.4g} N",
        "static": f"{result.static:.4g} N",
        "viscous": f"{result.viscous:.4g} N*s/m",
        "stribeck_velocity": f"{result.stribeck_velocity:.4g} m/s",
    }}


def block_yaml(block: dict) -> str:
    """A profile block as YAML in the shipped profiles' style: nested mappings in block style,
    leaf mappings of a sensors block and lists in flow style (``{gain: ..., offset: ...}``, ``[a, ..., i]``)."""
    import yaml

    class _Dumper(yaml.SafeDumper):
        pass

    def represent_dict(dumper, data):
        flow = all(not isinstance(v, (dict, list)) for v in data.values()) and set(data) <= {"gain", "offset"}
        return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=flow)

    def represent_list(dumper, data):
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)

    _Dumper.add_representer(dict, represent_dict)
    _Dumper.add_representer(list, represent_list)
    return yaml.dump(block, Dumper=_Dumper, sort_keys=False, width=160, allow_unicode=True)


def write_block(path: str | Path, block: dict, comment: str = "") -> Path:
    """Write a profile block as YAML (a leading ``#`` comment says where it came from)."""
    path = Path(path)
    text = "".join(f"# {line}\n" for line in comment.splitlines()) + block_yaml(block)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise PneumoError(f"--write {path}: cannot write: {exc.strerror or exc}") from None
    return path
