"""The tick log: one row of floats appended each tick, streamed to CSV as the run goes.

Memory does not grow with a run's length: rows wait in a small buffer until the next flush, which
writes them to ``log.csv`` and hands them to the ``on_chunk`` listeners (the run's streaming metrics,
see :class:`pneumo_cli.metrics.RunningMetrics`). An exact in-memory copy is kept only for the first
:data:`KEEP_TICKS` ticks (short runs, and tests, read it back without rounding); past that,
:meth:`Recorder.as_arrays` reads the file.

Reading a log back (:func:`read_csv`, :func:`iter_csv`) is strict: a malformed row is an error naming
the file and the line, never a silent stop. Only a last line cut short by a crash (no newline at its
end) is dropped.
"""

from __future__ import annotations

import math
import os
from array import array
from pathlib import Path
from typing import IO, TYPE_CHECKING, Callable, Iterator

from pneumo_cli.errors import PneumoError

if TYPE_CHECKING:
    import numpy as np

    Table = np.ndarray  # (rows, columns) floats, one column per header name
    Columns = dict[str, np.ndarray]  # a log as named 1-D float columns

COLUMNS = (
    "t", "y_ref", "v_ref", "a_ref",
    "y", "v", "a", "pa", "pb",
    "u1", "u2", "u3", "u4",
    "y_true", "v_true", "pa_true", "pb_true",
    "y_V", "pa_V", "pb_V",
    "read_us", "compute_us", "write_us", "late_us",
)
UNITS = (
    "s", "m", "m/s", "m/s^2",
    "m", "m/s", "m/s^2", "Pa", "Pa",
    "V", "V", "V", "V",
    "m", "m/s", "Pa", "Pa",
    "V", "V", "V",
    "us", "us", "us", "us",
)
NAN = math.nan
KEEP_TICKS = 10_000  # 10 s at 1 kHz, 1.9 MB: the exact in-memory copy of a short run
# Disk bytes per tick, for a space check before a run: ~270 in log.csv, ~90 in log.mat, and 192
# in the per-column scratch files while log.mat is built.
ROW_BYTES_ESTIMATE = 600
MAX_LOG_COLUMNS = 1000  # a tick log has 24 columns; an absurd header is refused before any row is read


class LogError(PneumoError):
    """A tick log that cannot be read; one line naming the file (and the line). Not a ValueError:
    callers that wrap a reader's ValueError in "cannot read" would name the file twice."""


class _Rows:
    """The rows not yet flushed, with what the flush of them has done so far; replaced whole (one
    assignment) when the flush completes."""

    __slots__ = ("chunk", "pending", "base", "committed", "written", "kept", "fed")

    def __init__(self, base: int, committed: int):
        self.chunk = array("d")
        self.pending: list[str] = []
        self.base = base  # bytes in log.csv before these rows
        self.committed = committed  # rows flushed before these
        self.written = False
        self.kept = False
        self.fed = 0  # listeners that have these rows


class LogWriteError(PneumoError):
    """The tick log could not be written (a full disk): raised once, by the flush that failed."""


class Recorder:
    """Per-tick rows in a flat ``array('d')`` buffer; ``append`` is the only call in the loop.

    With a ``path``, every ``flush_every`` ticks (and on :meth:`flush` / :meth:`close`) the buffered
    rows go to the CSV in one write and to each ``on_chunk(table)`` listener as an (n, columns)
    numpy array. A write that fails (a full disk) is remembered in :attr:`error` and raised once
    as :class:`LogWriteError` (the loop stops in the safe state); later rows are dropped.

    Signals: an exception (Ctrl-C, SIGTERM) may arrive between any two bytecodes. A row is counted
    once it is in both buffers (a row caught half-appended is dropped by the next flush), and a
    flush clears its buffers only after the file holds them: an interrupted flush is simply done
    again, continuing from the bytes the file already has (so every counted row is on disk, once).
    """

    def __init__(
        self,
        path: Path | None = None,
        flush_every: int = 100,
        on_chunk: Callable | list[Callable] | None = None,
        keep_ticks: int | None = KEEP_TICKS,
    ):
        self._width = len(COLUMNS)
        self._index = {name: i for i, name in enumerate(COLUMNS)}
        self.path = path
        self.flush_every = max(1, flush_every)
        self._chunk_limit = self.flush_every * self._width
        self._data = array("d")  # the exact copy, while it is kept
        self._keep_ticks = None if path is None else keep_ticks
        self._keeping = True
        self._listeners = [on_chunk] if callable(on_chunk) else list(on_chunk or [])
        # 12 significant digits: exact enough for every column, and 3x cheaper than repr().
        self._row_format = ",".join(["%.12g"] * len(COLUMNS)) + "\n"
        self._file: int | None = None  # an O_APPEND descriptor: one os.write per flush, no Python-side buffer
        self._last: tuple | None = None
        self._rows = _Rows(0, 0)
        self.written = 0
        self.error: OSError | None = None
        if path is not None:
            from pneumo_cli.runfolder import write_text

            # The file appears with its header already in it (a reader never sees it empty).
            header = ",".join(COLUMNS) + "\n"
            write_text(path, header)
            self._file = os.open(path, os.O_WRONLY | os.O_APPEND)
            self._rows = _Rows(len(header.encode()), 0)
            self.append = self._append_streaming
        else:
            self.append = self._append_memory

    def add_listener(self, on_chunk: Callable) -> None:
        self._listeners.append(on_chunk)

    @property
    def _chunk(self) -> array:
        return self._rows.chunk

    @property
    def count(self) -> int:
        """Rows recorded so far (a row caught half-appended by a signal is not one)."""
        rows = self._rows
        buffered = len(rows.chunk) // self._width
        return rows.committed + (min(buffered, len(rows.pending)) if self._file is not None else buffered)

    def _append_streaming(self, row) -> None:
        """**real-time** ``row`` is a tuple of floats in :data:`COLUMNS` order."""
        # Formatting one row per tick keeps the periodic flush down to one write call. The two
        # buffers grow by one call each (atomic under signals); flush drops a row caught between.
        line = self._row_format % row
        rows = self._rows
        rows.chunk.extend(row)
        rows.pending.append(line)
        self._last = row
        if len(rows.pending) >= self.flush_every:
            self.flush()

    def _append_memory(self, row) -> None:
        """**real-time** ``row`` is a tuple of floats in :data:`COLUMNS` order."""
        chunk = self._rows.chunk
        chunk.extend(row)
        self._last = row
        if len(chunk) >= self._chunk_limit:
            self.flush()

    def latest(self, name: str) -> float:
        """The last recorded value of a column (NaN before the first tick); safe from another thread."""
        last = self._last
        return math.nan if last is None else last[self._index[name]]

    def flush(self) -> None:
        """Write the buffered rows, then hand them to the listeners, then start new buffers, in
        that order, each step safe to repeat: a flush interrupted anywhere (a signal) is completed
        by the next one with every row on disk once and fed to the listeners once."""
        rows = self._rows
        chunk, pending = rows.chunk, rows.pending
        n = len(chunk) // self._width
        if self._file is not None:
            n = min(n, len(pending))
            del pending[n:]
            if len(chunk) > n * self._width:  # a row caught half-appended: not counted, dropped
                del chunk[n * self._width:]
        if not n:
            return
        ended = rows.base
        if self._file is not None and self.error is None:
            data = "".join(pending).encode("utf-8")
            ended = rows.base + len(data)
            try:
                self._write_from(rows.base, data)
            except OSError as exc:
                self.error = exc
                self._feed(rows, chunk, n)
                self._rows = _Rows(ended, rows.committed + n)
                raise LogWriteError(f"{self.path}: cannot write the tick log: {exc.strerror or exc} after {self.written} ticks") from exc
            rows.written = True
        self._feed(rows, chunk, n)
        if rows.written:
            self.written = rows.committed + n
        self._rows = _Rows(ended, rows.committed + n)  # the commit: one assignment

    def _write_from(self, base: int, data: bytes) -> None:
        """Append ``data`` to the log, which held ``base`` bytes before it; the file's own size says
        how much an interrupted earlier attempt wrote already."""
        fd = self._file
        assert fd is not None
        done = os.fstat(fd).st_size - base
        while done < len(data):
            os.write(fd, data[done:] if done else data)
            done = os.fstat(fd).st_size - base

    def _feed(self, rows: "_Rows", chunk: array, n: int) -> None:
        if not rows.kept:
            if self._keeping:
                if self._keep_ticks is None or rows.committed + n <= self._keep_ticks:
                    self._data.extend(chunk)
                else:
                    self._keeping = False
                    self._data = array("d")
            rows.kept = True
        if self._listeners:
            import numpy as np

            table = np.frombuffer(chunk, dtype=float).reshape(-1, self._width)
            while rows.fed < len(self._listeners):
                listener = self._listeners[rows.fed]
                listener(table)
                rows.fed += 1

    def close(self) -> None:
        try:
            self.flush()
        except LogWriteError:
            pass  # remembered in self.error, which the caller reports
        if self._file is not None:
            try:
                os.close(self._file)
            except OSError as exc:
                self.error = self.error or exc
            self._file = None

    @property
    def in_memory(self) -> bool:
        """Whether :meth:`as_arrays` can answer from memory (exactly) rather than from the file."""
        return self._keeping

    def as_arrays(self) -> Columns:
        """Every recorded tick as numpy columns: from memory while it holds the whole run, else
        read back from the CSV (12 significant digits)."""
        import numpy as np

        if not self._keeping and self.path is not None:  # only a log on disk stops keeping
            self.flush()
            return read_csv(self.path)
        data = self._data + self._chunk if self._chunk else self._data
        table = np.frombuffer(data, dtype=float)[: self.count * self._width].reshape(-1, self._width)
        return {name: table[:, i].copy() for i, name in enumerate(COLUMNS)}


# ------------------------------------------------------------------------------ reading back


def _open_log(path: Path) -> IO[str]:
    try:
        return open(path, encoding="utf-8", newline="")
    except IsADirectoryError:
        raise LogError(f"{path}: is a folder; expected a tick log (log.csv)") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _header(handle: IO[str], path: Path) -> list[str]:
    try:
        line = handle.readline(1 << 16)
    except UnicodeDecodeError:
        raise LogError(f"{path}: line 1: not text (expected a CSV header of column names)") from None
    if not line:
        raise LogError(f"{path}: empty; expected a CSV header line (t,y_ref,...)")
    names = [name.strip() for name in line.rstrip("\r\n").split(",")]
    if not line.endswith("\n") and len(line) >= 1 << 16:
        raise LogError(f"{path}: line 1: a header longer than 64 kB; expected CSV column names")
    if len(names) > MAX_LOG_COLUMNS:
        raise LogError(f"{path}: line 1: {len(names)} columns; a tick log has {len(COLUMNS)}, at most {MAX_LOG_COLUMNS} are read")
    if "t" not in names:
        raise LogError(f"{path}: line 1: not a tick log header (no column 't'); expected column names such as {','.join(COLUMNS[:4])},...")
    for name in names:
        if not name or not all(c.isalnum() or c == "_" for c in name):
            raise LogError(f"{path}: line 1: {name!r} is not a column name; expected names such as {','.join(COLUMNS[:4])},...")
    seen = set()
    for name in names:
        if name in seen:
            raise LogError(f"{path}: line 1: column {name!r} appears twice")
        seen.add(name)
    return names


def _bad_row(path: Path, lineno: int, line: str, width: int) -> LogError:
    parts = line.rstrip("\r\n").split(",")
    if len(parts) != width:
        return LogError(f"{path}: line {lineno}: {len(parts)} fields, expected {width} (one per column of the header)")
    for i, part in enumerate(parts):
        try:
            float(part)
        except ValueError:
            shown = part if len(part) <= 20 else part[:20] + "..."
            return LogError(f"{path}: line {lineno}: field {i + 1} is {shown!r}, expected a number")
    return LogError(f"{path}: line {lineno}: malformed row")


def _parse(lines: list[str], first_lineno: int, path: Path, width: int) -> Table:
    """Rows of numbers as an (n, width) array; the first malformed line is an error."""
    import numpy as np

    for offset, line in enumerate(lines):
        # loadtxt would accept a quoted or whitespace-separated field; a log has neither.
        if line.count(",") != width - 1:
            raise _bad_row(path, first_lineno + offset, line, width)
    try:
        table = np.loadtxt(lines, delimiter=",", dtype=float, ndmin=2, comments=None, quotechar=None)
    except ValueError:
        for offset, line in enumerate(lines):
            try:
                [float(p) for p in line.split(",")]
            except ValueError:
                raise _bad_row(path, first_lineno + offset, line, width) from None
        raise LogError(f"{path}: lines {first_lineno}-{first_lineno + len(lines) - 1}: malformed rows") from None
    return table.reshape(-1, width)


def iter_csv(path: Path, rows: int = 5000) -> Iterator[tuple[list[str], Table]]:
    """The tick log in chunks of at most ``rows`` rows: ``(header, table)`` pairs, ``table`` an
    (n, columns) array. Memory stays at one chunk whatever the log's length."""
    import numpy as np

    path = Path(path)
    with _open_log(path) as handle:
        header = _header(handle, path)
        width = len(header)
        lineno = 1
        lines: list[str] = []
        first = 2
        try:
            for line in handle:
                lineno += 1
                if not line.endswith("\n"):
                    if line.strip() and line.count(",") == width - 1:
                        try:
                            [float(p) for p in line.split(",")]
                            lines.append(line)
                        except ValueError:
                            pass  # the last line of a crashed run, cut short: dropped
                    break
                if not line.strip():
                    raise LogError(f"{path}: line {lineno}: empty line inside the log")
                lines.append(line)
                if len(lines) >= rows:
                    yield header, _parse(lines, first, path, width)
                    lines, first = [], lineno + 1
        except UnicodeDecodeError:
            raise LogError(f"{path}: line {lineno + 1}: not text (a corrupt or binary file)") from None
        if lines or first == 2:
            yield header, _parse(lines, first, path, width) if lines else np.zeros((0, width))


def read_csv(path: Path) -> Columns:
    """A tick log back as numpy columns. A malformed row is a :class:`LogError` naming the file and
    line; only a last line cut short by a crash is dropped."""
    import numpy as np

    header: list[str] = []
    tables: list[Table] = []
    for header, table in iter_csv(path):  # noqa: B007 - the last header names the columns, used below
        tables.append(table)
    data = np.concatenate(tables) if len(tables) > 1 else tables[0]
    return {name: data[:, i].copy() for i, name in enumerate(header)}


def read_columns(path: Path, names: tuple[str, ...], rows: int = 5000) -> Columns:
    """Only some columns of a log (missing ones are NaN), read in chunks."""
    import numpy as np

    parts: dict[str, list[np.ndarray]] = {name: [] for name in names}
    for header, table in iter_csv(path, rows):
        index = {name: i for i, name in enumerate(header)}
        for name in names:
            parts[name].append(table[:, index[name]] if name in index else np.full(len(table), np.nan))
    return {name: np.concatenate(chunks) if chunks else np.zeros(0) for name, chunks in parts.items()}


def count_rows(path: Path) -> int:
    return sum(len(table) for _, table in iter_csv(path))


def read_decimated(path: Path, max_points: int = 3000, rows: int = 5000) -> Columns:
    """The log thinned for plotting in bounded memory: of every bucket of consecutive rows, the
    rows where ``y`` (or ``t``) is lowest and highest, so that extremes survive."""
    import numpy as np

    total = count_rows(path)
    bucket = max(1, math.ceil(total / max(1, max_points // 2)))
    kept: list[Table] = []
    header: list[str] = []
    carry: Table | None = None
    for header, table in iter_csv(path, rows):
        if carry is not None and len(carry):
            table = np.concatenate([carry, table])
        whole = (len(table) // bucket) * bucket
        carry = table[whole:]
        kept.append(_thin(table[:whole], bucket, header))
    if carry is not None and len(carry):
        kept.append(_thin(carry, len(carry), header))
    data = np.concatenate(kept) if kept else np.zeros((0, len(header)))
    return {name: data[:, i].copy() for i, name in enumerate(header)}


def _thin(table: Table, bucket: int, header: list[str]) -> Table:
    import numpy as np

    if bucket <= 1 or len(table) == 0:
        return table
    key = header.index("y_true") if "y_true" in header and np.isfinite(table[:, header.index("y_true")]).all() else (
        header.index("y") if "y" in header else 0)
    groups = table.reshape(-1, bucket, table.shape[1])
    values = np.nan_to_num(groups[:, :, key], nan=0.0)
    lo, hi = np.argmin(values, axis=1), np.argmax(values, axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    rows = np.arange(len(groups))
    return np.stack([groups[rows, first], groups[rows, second]], axis=1).reshape(-1, table.shape[1])
