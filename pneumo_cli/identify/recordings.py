"""Recordings: run folders and CSV files read into SI columns, and the zero-phase filter (3.4.1, 3.5)."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np

from pneumo_cli import units
from pneumo_cli.errors import PneumoError
from pneumo_cli.signals import Calibration
from pneumo_cli.profiles.schema import SystemProfile
from pneumo_cli.units import format_number

SystemSpec = Union[SystemProfile, str, Path, None]  # a profile, a shipped profile's name or a YAML path; None: a default
Column = Union[np.ndarray, None]                   # a signal a recording may lack




@dataclass
class Recording:
    """One recording in SI: time, position, absolute pressures, the four valve voltages."""

    source: str
    t: np.ndarray
    y: np.ndarray | None
    pa: np.ndarray | None
    pb: np.ndarray | None
    u: dict[int, np.ndarray]
    system: SystemProfile | None = None  # the profile the run was recorded with, when known
    notes: list[str] = field(default_factory=list)  # rows skipped, a cut last line
    experiment: dict | None = None  # a run folder's ``experiment`` note (kind, valve, step_at, ...)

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
        raise PneumoError(f"{source}: the samples are not evenly spaced in t (step {format_number(step, 6)} s ± {format_number(np.max(np.abs(dt - step)), 2)} s); expected a fixed sample rate")
    return 1.0 / step


def _log_file(path: Path) -> Path:
    return path / "log.csv" if path.is_dir() else path


RECORDING_FORMAT = (
    "a run folder, or a CSV with a header such as 't [s], u1 [V], u2 [V], u3 [V], u4 [V], y [mm], pa_abs [kPa], pb_abs [kPa]' "
    "(pressures pa_abs/pb_abs or pa_gauge/pb_gauge, or raw sensor volts 'pa [V]' through the profile's calibration)"
)

_ABS = ("abs", "absolute", "a")
_GAUGE = ("gauge", "g", "rel")


@dataclass
class Table:
    """A CSV table's columns as floats, with the lines they came from (for error messages)."""

    source: str
    header: list[str]
    data: np.ndarray
    lines: np.ndarray
    notes: list[str] = field(default_factory=list)

    def column(self, index: int) -> np.ndarray:
        return self.data[:, index]


def read_table(path: str | Path, skip_bad_rows: bool = False, tolerate_cut_last_line: bool = False) -> Table:
    """Read a CSV table of numbers: one header line, then rows of numbers (comma or tab separated;
    blank lines and ``#`` comments skipped). A malformed row is an error naming the file, the line
    and the column, unless ``skip_bad_rows`` (then it is skipped and counted in ``notes``).
    ``tolerate_cut_last_line``: a last line cut short (a run's log after a crash) is dropped with a note.
    """
    path = Path(path)
    source = str(path)
    _check_header_size(path, source)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise PneumoError(f"{source}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    numbered = [(n + 1, line) for n, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise PneumoError(f"{source}: empty; expected a header line and rows of numbers")
    header_line, first = numbered[0]
    delimiter = "," if "," in first else "\t" if "\t" in first else ";" if ";" in first else ","
    header = [h.strip() for h in next(csv.reader([first], delimiter=delimiter))]
    width = len(header)
    for k, name in enumerate(header):
        if name in header[:k]:
            raise PneumoError(f"{source}: line {header_line}: columns {header.index(name) + 1} and {k + 1} are both {name!r}; expected one column per signal")
    rows: list[list[float]] = []
    lines: list[int] = []
    skipped, first_bad = 0, None
    last_line = numbered[-1][0]
    ends_with_newline = text.endswith("\n")
    for n, line in numbered[1:]:
        cells = line.split(delimiter)
        problem: str | None = None
        values: list[float] | None = None
        if len(cells) != width:
            problem = f"{len(cells)} values; expected {width} (one per column of the header)"
        else:
            try:
                values = [float(c) for c in cells]
            except ValueError:
                for c, h in zip(cells, header):
                    try:
                        float(c)
                    except ValueError:
                        problem = f"column {h!r}: {c.strip()!r} is not a number; expected a number in every cell"
                        break
        if values is not None:  # no problem found
            rows.append(values)
            lines.append(n)
            continue
        if tolerate_cut_last_line and n == last_line and not ends_with_newline:
            return _table(source, header, rows, lines, [f"line {n}: the last line is cut short (a run that stopped while writing); dropped"])
        if not skip_bad_rows:
            raise PneumoError(f"{source}: line {n}: {problem} (or skip such rows with --skip-bad-rows)")
        skipped += 1
        first_bad = first_bad or n
    notes = [f"skipped {skipped} malformed rows (the first at line {first_bad})"] if skipped else []
    return _table(source, header, rows, lines, notes)


#: A recording has a dozen columns; a header of more is refused before the file is read.
MAX_COLUMNS = 1000
MAX_HEADER_BYTES = 1 << 16


def _check_header_size(path: Path, source: str) -> None:
    """Read up to the header line alone (bounded) and refuse an absurd one at once."""
    try:
        with open(path, encoding="utf-8-sig", newline="") as handle:
            for number in range(1, 10_001):
                line = handle.readline(MAX_HEADER_BYTES)
                if not line:
                    return
                if not line.strip() or line.lstrip().startswith("#"):
                    continue
                if len(line) >= MAX_HEADER_BYTES and not line.endswith("\n"):
                    raise PneumoError(f"{source}: line {number}: a header longer than {MAX_HEADER_BYTES // 1024} kB; "
                                      f"expected at most {MAX_COLUMNS} column names")
                columns = max(line.count(","), line.count("\t"), line.count(";")) + 1
                if columns > MAX_COLUMNS:
                    raise PneumoError(f"{source}: line {number}: {columns} columns; a recording has at most {MAX_COLUMNS}")
                return
    except (OSError, UnicodeDecodeError):
        return  # the read that follows names the problem


def _table(source: str, header: list[str], rows: list[list[float]], lines: list[int], notes: list[str]) -> Table:
    data = np.array(rows, dtype=float).reshape(-1, len(header))
    return Table(source, header, data, np.asarray(lines, dtype=int), notes)


def _split_header(header: str) -> tuple[str, str | None]:
    """``'pa_abs [kPa]'`` -> ('pa_abs', 'kPa'); ``'pa'`` -> ('pa', None)."""
    import re

    match = re.match(r"^\s*(?P<name>[^\[\(]*?)\s*(?:[\[\(]\s*(?P<unit>[^\]\)]*?)\s*[\]\)])?\s*$", header)
    if not match:
        return header.strip(), None
    return match.group("name").strip(), match.group("unit")


def _pressure_reference(name: str, unit: str) -> tuple[str, str, str | None]:
    """(base name, unit without qualifier, 'abs' | 'gauge' | None) from e.g. 'pa_gauge', 'kPa' or 'pa', 'kPa, abs'."""
    base, reference = name.lower(), None
    for suffix, kind in [(s, "abs") for s in ("_abs", "_absolute")] + [(s, "gauge") for s in ("_gauge", "_g")]:
        if base.endswith(suffix):
            base, reference = base[: -len(suffix)], kind
            break
    words = unit.replace(",", " ").split()
    if len(words) > 1 and words[-1].lower() in _ABS + _GAUGE + ("absolute",):
        reference = "abs" if words[-1].lower() in _ABS + ("absolute",) else "gauge"
        words = words[:-1]
    return base, " ".join(words), reference


def read_log(path: str | Path, skip_bad_rows: bool = False) -> dict[str, np.ndarray]:
    """A tick log (a run folder or a CSV with a header of column names) as numpy columns, as written."""
    table = _read_log_table(Path(path), skip_bad_rows)
    return {name: table.column(i) for i, name in enumerate(table.header)}


def _read_log_table(path: Path, skip_bad_rows: bool) -> Table:
    """:func:`read_log`'s table, with the notes of reading it and each row's line."""
    file = _log_file(path)
    if not file.is_file():
        what = "no log.csv in this folder" if path.is_dir() else "no such file"
        raise PneumoError(f"{path}: {what}; expected {RECORDING_FORMAT}")
    table = read_table(file, skip_bad_rows, tolerate_cut_last_line=path.is_dir() or file.name == "log.csv")
    if not any(_split_header(h)[0].lower() == "t" for h in table.header):
        raise PneumoError(f"{file}: no column 't'; expected {RECORDING_FORMAT}")
    return table


def _run_system(path: Path) -> SystemProfile | None:
    """The system profile a run folder was recorded with, or None."""
    from pneumo_cli.profiles import loader

    folder = path if path.is_dir() else path.parent
    profile = folder / "profile.yaml"
    if not profile.is_file():
        return None
    return loader.load_system(str(profile))[0]


def _with_units(source: str, log: dict[str, np.ndarray], atmosphere: float | None) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Columns of a recording whose headers carry units, in SI: (t, y, pa, pb, u, raw volts {name: column})."""
    out: dict[str, np.ndarray] = {}
    raw: dict[str, np.ndarray] = {}
    for header, values in log.items():
        name, unit = _split_header(header)
        key = name.lower()
        if key.startswith(("pa", "pb")) and unit is not None:
            key, unit, reference = _pressure_reference(name, unit)
        else:
            reference = None
        if key not in ("t", "y", "pa", "pb", "u1", "u2", "u3", "u4"):
            continue
        if unit is None:
            raise PneumoError(f"{source}: column {header!r} has no unit; expected a header like '{key} [{_EXAMPLE_UNIT[key]}]'")
        try:
            scale, dim = units.parse_unit(unit)
        except units.UnitError as exc:
            raise PneumoError(f"{source}: column {header!r}: {exc}; expected e.g. '{key} [{_EXAMPLE_UNIT[key]}]'") from None
        if key in out or key in raw:
            raise PneumoError(f"{source}: column {header!r}: a second {key} column; expected one column per signal")
        allowed = {"t": (units.TIME,), "u1": (units.VOLTAGE,), "u2": (units.VOLTAGE,), "u3": (units.VOLTAGE,), "u4": (units.VOLTAGE,),
                   "y": (units.LENGTH, units.VOLTAGE), "pa": (units.PRESSURE, units.VOLTAGE), "pb": (units.PRESSURE, units.VOLTAGE)}[key]
        if dim not in allowed:
            wanted = " or ".join(units.dimension_name(d) for d in allowed)
            raise PneumoError(f"{source}: column {header!r}: unit {unit!r} is {units.dimension_name(dim)}; expected {wanted}")
        if dim == units.VOLTAGE and key in ("y", "pa", "pb"):
            raw[key] = values * scale
            continue
        if dim == units.PRESSURE:
            if reference is None:
                raise PneumoError(
                    f"{source}: column {header!r}: absolute or gauge? expected '{key}_abs [{unit}]' or '{key}_gauge [{unit}]'"
                )
            values = values * scale
            if reference == "gauge":
                if atmosphere is None:
                    raise PneumoError(f"{source}: column {header!r} is gauge; expected a profile for the atmospheric pressure")
                values = values + atmosphere
            out[key] = values
            continue
        out[key] = values * scale
    if "t" not in out:
        raise PneumoError(f"{source}: no column 't [s]'; expected {RECORDING_FORMAT}")
    return out, raw


_EXAMPLE_UNIT = {"t": "s", "y": "mm", "pa": "kPa", "pb": "kPa", "u1": "V", "u2": "V", "u3": "V", "u4": "V"}


def _check_ranges(source: str, y: Column, pa: Column, pb: Column, u: dict[int, np.ndarray], system: SystemProfile | None) -> None:
    """Values no actuator of this kind produces: almost always a wrong unit or gauge taken as absolute."""
    for name, p in (("pa", pa), ("pb", pb)):
        if p is None:
            continue
        finite = p[np.isfinite(p)]
        if finite.size and float(np.min(finite)) < 30e3:
            raise PneumoError(
                f"{source}: {name} reaches {format_number(np.min(finite) / 1e3, 3)} kPa absolute, below any chamber pressure; "
                f"expected absolute pressure in the stated unit (is the column gauge, or in another unit?)"
            )
        if finite.size and float(np.max(finite)) > 5e6:
            raise PneumoError(f"{source}: {name} reaches {format_number(np.max(finite) / 1e6, 3)} MPa; expected chamber pressures below a few MPa (check the unit)")
    if y is not None and system is not None:
        stroke = system.cylinder.stroke_m
        finite = y[np.isfinite(y)]
        if finite.size and (float(np.min(finite)) < -0.2 * stroke or float(np.max(finite)) > 1.2 * stroke):
            raise PneumoError(
                f"{source}: y spans {format_number(np.min(finite) * 1e3, 4)} to {format_number(np.max(finite) * 1e3, 4)} mm, outside the {format_number(stroke * 1e3, 6)} mm stroke; "
                f"expected positions from the retracted end stop (check the unit)"
            )
    for i, values in u.items():
        finite = values[np.isfinite(values)]
        if finite.size and (float(np.min(finite)) < -0.5 or float(np.max(finite)) > 10.5):
            raise PneumoError(f"{source}: u{i} spans {format_number(np.min(finite), 3)} to {format_number(np.max(finite), 3)} V; expected valve voltages in 0–5 V")


def load_recording(path: str | Path, system: SystemSpec = None, signals: str = "auto", skip_bad_rows: bool = False) -> Recording:
    """A run folder, a run's log CSV, or a CSV recording with units in its header, as a
    :class:`Recording` in SI units (absolute pressures).

    A run folder's ``log.csv`` (column names without units, SI, absolute pressures) is read with
    ``signals``: ``raw`` (sensor volts through the calibration of the run's own profile, else of
    ``system``), ``estimate`` (the ``y``, ``pa``, ``pb`` columns), ``true`` (a simulator's
    ``*_true`` columns) or ``auto`` (raw when the volts and a calibration are there, else estimate).
    A recording with units (``t [s]``, ``u1 [V]``, ``y [mm]``, ``pa_abs [kPa]``, ``pb_gauge [bar]``,
    or raw ``pa [V]``) is converted by its units; raw volts go through the calibration of ``system``.
    """
    if signals not in ("auto", "raw", "estimate", "true"):
        raise PneumoError(f"signals: expected auto, raw, estimate or true, got {signals!r}")
    path = Path(path)
    table = _read_log_table(path, skip_bad_rows)
    log = {name: table.column(i) for i, name in enumerate(table.header)}
    notes, lines = list(table.notes), table.lines
    source = str(_log_file(path))
    own = _run_system(path)
    profile = own if own is not None else system
    if isinstance(profile, (str, Path)):
        from pneumo_cli.profiles import loader

        profile = loader.load_system(str(profile))[0]
    atmosphere = profile.gas.atmospheric_pressure_Pa if profile is not None else None
    if any(_split_header(h)[1] is not None for h in log):
        cols, raw = _with_units(source, log, atmosphere)
        if raw:
            if profile is None:
                raise PneumoError(f"{source}: raw sensor volts ({', '.join(raw)}); expected --profile for their calibration")
            cal = Calibration(profile.sensors, profile.gas.atmospheric_pressure_Pa)
            for key, volts in raw.items():
                if key in cols:
                    continue  # the physical column wins over the raw one
                cols[key] = _calibrated(cal, key, volts)
        t, y, pa, pb = cols["t"], cols.get("y"), cols.get("pa"), cols.get("pb")
        u = {i: cols[f"u{i}"] for i in range(1, 5) if f"u{i}" in cols}
    else:
        has_volts = all(k in log for k in ("y_V", "pa_V", "pb_V"))
        if signals == "auto":
            signals = "raw" if has_volts and profile is not None else "estimate"
        if signals == "raw":
            if not has_volts:
                raise PneumoError(f"{source}: no raw sensor columns y_V, pa_V, pb_V; expected them for signals=raw (or use signals=estimate)")
            if profile is None:
                raise PneumoError(f"{source}: no profile.yaml beside the log; expected a system profile to convert the sensor volts")
            cal = Calibration(profile.sensors, profile.gas.atmospheric_pressure_Pa)
            y, pa, pb = (_calibrated(cal, key, log[f"{key}_V"]) for key in ("y", "pa", "pb"))
        else:
            suffix = "_true" if signals == "true" else ""
            y, pa, pb = (log.get(name + suffix) for name in ("y", "pa", "pb"))
            if signals == "true" and pa is None and pb is None:
                raise PneumoError(f"{source}: no columns y_true, pa_true, pb_true; expected a simulator's log for signals=true")
        t = log["t"]
        u = {i: log[f"u{i}"] for i in range(1, 5) if f"u{i}" in log}
    if t.size < 2:
        raise PneumoError(f"{source}: {t.size} data rows; expected a recording of many samples")
    if skip_bad_rows:
        t, y, pa, pb, u, filled = _fill_skipped(t, y, pa, pb, u)
        if filled:
            notes.append(f"{filled} rows missing or not numbers; filled in by linear interpolation to keep the fixed sample rate")
    for name, column in [("t", t), ("y", y), ("pa", pa), ("pb", pb), *((f"u{i}", c) for i, c in u.items())]:
        if column is not None and not np.all(np.isfinite(column)):
            row = int(np.nonzero(~np.isfinite(column))[0][0])
            where = f"line {int(lines[row])}" if lines is not None and row < len(lines) else f"t = {format_number(t[row], 6)} s"
            raise PneumoError(f"{source}: {where}: {name} is {column[row]}; expected a measured value in every row (or skip such rows with --skip-bad-rows)")
    _check_ranges(source, y, pa, pb, u, profile)
    return Recording(source, t, y, pa, pb, u, profile, notes, _experiment(path))


def _calibrated(cal: Calibration, key: str, volts: np.ndarray) -> np.ndarray:
    """Sensor volts of column ``key`` (y, pa, pb) in SI through the calibration 3.2.1 of the loop's
    sensor chain (:class:`~pneumo_cli.signals.Calibration`: gain·volts + offset, P0 added to the
    gauge offsets), on a whole column at once."""
    convert = {"y": cal.position, "pa": cal.pressure_a, "pb": cal.pressure_b}[key]
    # The loop calls these with floats (hence their annotation); the same linear law holds elementwise.
    return convert(volts)  # type: ignore[arg-type,return-value]


def _fill_skipped(t: np.ndarray, y: Column, pa: Column, pb: Column, u: dict[int, np.ndarray]
                  ) -> tuple[np.ndarray, Column, Column, Column, dict[int, np.ndarray], int]:
    """Rows dropped (``--skip-bad-rows``) or holding NaN in a signal, put back on the fixed time
    grid by linear interpolation: the filters and the derivatives need evenly spaced samples."""
    columns = {"y": y, "pa": pa, "pb": pb, **{f"u{i}": c for i, c in u.items()}}
    good = np.isfinite(t)
    for c in columns.values():
        if c is not None:
            good &= np.isfinite(c)
    t_good = t[good]
    if t_good.size < 2:
        return t, y, pa, pb, u, 0
    step = float(np.median(np.diff(t_good)))
    if not step > 0:
        return t, y, pa, pb, u, 0
    grid = t_good[0] + step * np.arange(int(round((t_good[-1] - t_good[0]) / step)) + 1)
    filled = int(grid.size - t_good.size)
    if filled <= 0 and good.all():
        return t, y, pa, pb, u, 0
    def resampled(c: np.ndarray) -> np.ndarray:
        return np.interp(grid, t_good, c[good])

    return (grid, None if y is None else resampled(y), None if pa is None else resampled(pa), None if pb is None else resampled(pb),
            {i: resampled(c) for i, c in u.items()}, max(filled, int(np.count_nonzero(~good))))


def _experiment(path: Path) -> dict | None:
    """The ``experiment`` note an identification procedure left in a run folder's profile.yaml."""
    from pneumo_cli.errors import ProfileError
    from pneumo_cli.profiles.loader import MAX_YAML_BYTES, parse_yaml

    folder = path if path.is_dir() else path.parent
    profile = folder / "profile.yaml"
    if not profile.is_file() or profile.stat().st_size > MAX_YAML_BYTES:
        return None
    try:
        data = parse_yaml(profile.read_text(encoding="utf-8"), str(profile))  # size, depth and aliases bounded
    except (OSError, UnicodeDecodeError, ProfileError):
        return None
    note = data.get("experiment") if isinstance(data, dict) else None
    return note if isinstance(note, dict) else None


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
        raise PneumoError(f"cutoff: {format_number(cutoff_Hz, 6)} Hz; expected a value between 0 and half the sample rate ({format_number(0.5 * rate_Hz, 6)} Hz)")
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


def resolve_system(system: SystemSpec, folder: Path | None = None) -> SystemProfile:
    """The system profile ``system`` names (a SystemProfile, a shipped name or a YAML path); if
    None, the run folder's own profile, else 3sd-t."""
    from pneumo_cli.profiles import loader

    if system is None and folder is not None:
        system = _run_system(folder)
    if system is None:
        system = "3sd-t"
    if isinstance(system, (str, Path)):
        system = loader.load_system(str(system))[0]
    return system
