"""Sensor calibration (thesis 3.2.2): a straight line per sensor through a table of reference points."""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, NamedTuple, Sequence

import numpy as np

from pneumo_cli import units
from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import Backend
from pneumo_cli.profiles.schema import NoiseProfile
from pneumo_cli.identify.text import signed_number
from pneumo_cli.units import format_number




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
    residuals: list[float] = field(default_factory=list)   # per table row, SI (NaN: left out)
    flags: list[str] = field(default_factory=list)         # points pinned at the ADC rail or off the line


@dataclass
class SensorCalibration:
    source: str
    reference: str               # the reference column's header
    quantity: str                # "pressure" or "position"
    dimension: tuple
    sensors: list[SensorFit] = field(default_factory=list)
    lines: list[int] = field(default_factory=list)              # each point's line in the table
    reference_values: list[float] = field(default_factory=list)  # SI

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
    return _read_calibration_table(path)[:4]


def _read_calibration_table(path: str | Path) -> tuple[str, tuple, np.ndarray, list[tuple[str, str, np.ndarray]], list[int]]:
    """:func:`read_calibration_table` and the line number of each data row."""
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
    first = lines[0][1]
    dialect = "," if "," in first else "\t" if "\t" in first else ";" if ";" in first else ","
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
    data: list[list[float]] = []
    row_lines: list[int] = []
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
        row_lines.append(n)
    if len(data) < 3:
        raise PneumoError(f"{source}: {len(data)} data rows; expected at least 3 calibration points")
    table = np.array(data, dtype=float)
    ref_values = table[:, ref] * parsed[ref][1]
    name = parsed[ref][0].lower()
    if ref_dim == units.PRESSURE and "abs" in name:
        raise PneumoError(
            f"{source}: column {header[ref]!r} looks absolute; expected gauge pressure (the profile adds the atmospheric pressure, 3.2.1)"
        )
    if np.unique(ref_values).size < 2:
        raise PneumoError(f"{source}: column {header[ref]!r} holds one value ({format_number(table[0, ref], 6)}) on every row; expected at least two distinct reference points")
    seen: dict[str, str] = {}
    for i in sensors:
        norm = parsed[i][0].strip().lower()
        if norm in seen:
            raise PneumoError(f"{source}: columns {seen[norm]!r} and {header[i]!r} name the same sensor; expected one column per sensor")
        seen[norm] = header[i]
    for i in sensors:
        for j in sensors:
            if i < j and np.array_equal(table[:, i], table[:, j]):
                raise PneumoError(f"{source}: columns {header[i]!r} and {header[j]!r} are identical; expected each sensor's own readings (a duplicated column?)")
    out = [(header[i], parsed[i][0], table[:, i] * parsed[i][1]) for i in sensors]
    return header[ref], ref_dim, ref_values, out, row_lines


def _sensor_key(name: str, quantity: str) -> str:
    norm = re.sub(r"[^a-z0-9_]", "", name.lower().replace(" ", ""))
    key = _SENSOR_KEYS.get(norm) or _SENSOR_KEYS.get(norm.replace("_", ""))
    if key == "position" and quantity != "position":
        return norm or name
    if key in ("pressure_a", "pressure_b") and quantity != "pressure":
        return norm or name
    return key or name


def adc_rail_V(noise: NoiseProfile) -> float:
    """The ADC's rails: its input range (the profile's ``sensors.noise.adc_range``, which the
    simulator quantises over), symmetric about 0 V: ±5 V for 10 V."""
    return 0.5 * noise.adc_range_V


ADC_RAIL_V = adc_rail_V(NoiseProfile())  # the schema's default board: ±5 V
RAIL_TOLERANCE_V = 0.01   # a reading this close to a rail is pinned there, not measured


def calibrate_sensors(path: str | Path, rail_V: float = ADC_RAIL_V, outlier_sigmas: float = 4.0) -> SensorCalibration:
    """Fit each sensor column of a calibration table against its reference column (3.2.2).

    The table is a CSV with a header: one reference column with a unit (``gauge_pressure [MPa]``,
    ``position [mm]``) and one column per sensor in volts (``pa [V]``, ``pb [V]``). Gains and
    offsets come back in SI; a pressure offset is gauge (the profile adds P0), as in 3.2.1.

    Readings within 10 mV of the ADC rail (±``rail_V``) are pinned there, not measured: they are
    left out of the fit and flagged. A point whose residual exceeds ``outlier_sigmas`` times the
    residuals' robust spread (and a thousandth of the reference span) is flagged as off the line.
    """
    source = str(path)
    ref_header, ref_dim, reference, sensors, lines = _read_calibration_table(path)
    quantity = "pressure" if ref_dim == units.PRESSURE else "position"
    result = SensorCalibration(source, ref_header, quantity, ref_dim)
    span = float(np.ptp(reference))
    for header, name, volts in sensors:
        pinned = np.abs(np.abs(volts) - rail_V) <= RAIL_TOLERANCE_V
        flags = [f"line {lines[k]}: {format_number(volts[k], 6)} V is pinned at the ADC rail; left out of the fit" for k in np.nonzero(pinned)[0]]
        keep = ~pinned
        try:
            if np.unique(reference[keep]).size < 2:
                raise PneumoError(f"{int(np.count_nonzero(keep))} readings off the ADC rail at fewer than two distinct reference points; expected readings inside the ±{format_number(rail_V, 6)} V range")
            fit = calibrate_linear(reference[keep], volts[keep])
        except PneumoError as exc:
            raise PneumoError(f"{source}: column {header!r}: {str(exc).split(': ', 1)[-1]}") from None
        residuals = np.full(reference.size, np.nan)
        residuals[keep] = reference[keep] - (fit.gain * volts[keep] + fit.offset)
        # Off the line: each point against the line through the others (a leave-one-out residual,
        # so that a wrong point cannot hide by pulling the line towards itself).
        index = np.nonzero(keep)[0]
        if index.size > 3:
            for k in index:
                others = index[index != k]
                g, o, _ = calibrate_linear(reference[others], volts[others])
                rest = reference[others] - (g * volts[others] + o)
                spread = float(np.sqrt(np.sum(rest**2) / (rest.size - 2)))
                deleted = reference[k] - (g * volts[k] + o)
                if abs(deleted) > max(outlier_sigmas * spread, 1e-3 * span):
                    flags.append(f"line {lines[k]}: the point at {format_number(reference[k], 6)} (SI) is {signed_number(deleted, 3)} off the line through the others "
                                 f"({format_number(abs(deleted) / max(spread, 1e-300), 1, fixed=True)}× their scatter)")
        result.sensors.append(SensorFit(header, _sensor_key(name, quantity), fit.gain, fit.offset, *fit.stats,
                                        [float(r) for r in residuals], flags))
    result.lines = list(lines)
    result.reference_values = [float(r) for r in reference]
    return result


def read_sensor_points(backend: Backend, references: Iterable[float], quantity: str, readings: int = 1000) -> tuple[list[float], list[tuple[float, ...]]]:
    """The calibration experiment of 3.2.2 on a backend: for each reference value (SI: gauge Pa or
    m, as the user set it: a tank pressure, a gauge-block position) the mean of ``readings`` reads
    of the raw channels (1000, as the thesis). Pressure: (pa_V, pb_V) per point; position: (y_V,).
    The valves are held in the profile's safe state throughout (written after every read).
    ``references`` may be a generator that asks the user (it is consumed point by point)."""
    if quantity not in ("pressure", "position"):
        raise PneumoError(f"quantity: {quantity!r}; expected pressure or position")
    if readings < 1:
        raise PneumoError(f"--readings: {readings}; expected at least 1")
    refs: list[float] = []
    means: list[tuple[float, ...]] = []
    backend.safe()
    for reference in references:
        sums = [0.0, 0.0, 0.0]
        for _ in range(readings):
            raw = backend.read()
            sums[0] += raw.pa_V
            sums[1] += raw.pb_V
            sums[2] += raw.y_V
            backend.safe()
        mean = [s / readings for s in sums]
        refs.append(float(reference))
        means.append((mean[0], mean[1]) if quantity == "pressure" else (mean[2],))
    return refs, means


def write_calibration_table(path: str | Path, quantity: str, references: Sequence[float], means: Sequence[tuple[float, ...]], note: str = "",
                            overwrite: bool = True) -> Path:
    """A calibration table in the documented format (``gauge_pressure [MPa],pa [V],pb [V]`` or ``position [mm],y [V]``)."""
    path = Path(path)
    if quantity == "pressure":
        header, scale = "gauge_pressure [MPa],pa [V],pb [V]", 1e-6
    else:
        header, scale = "position [mm],y [V]", 1e3
    lines = [f"# {line}" for line in note.splitlines()] + [header]
    lines += [",".join([f"{r * scale:.6g}", *(f"{v:.6f}" for v in m)]) for r, m in zip(references, means)]  # data: full precision
    from pneumo_cli import runfolder

    return runfolder.write_output(path, "\n".join(lines) + "\n", "TABLE", overwrite=overwrite, create_parents=True)
