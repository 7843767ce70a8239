"""The tick log of a compiled run: the rows in one numpy array, and the CSV file written from it
in blocks by compiled code, in exactly the format of :class:`pneumo_cli.recorder.Recorder` (same
header, same columns, the bytes of ``%.12g``), so every reader of ``log.csv`` reads it the same way.

A long run streams (:class:`LogTable`, :class:`StreamedRun`, :class:`StreamedLog`): the kernel's
table is mapped memory whose pages go back to the system once their ticks are on disk, and what
the end of the run needs of them (the metrics, ``log.mat``) is gathered chunk by chunk, so the
memory a run holds does not grow with its length."""

from __future__ import annotations

import math
import mmap
import tempfile
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from pneumo_cli.metrics import RunningMetrics
from pneumo_cli.recorder import COLUMNS, KEEP_TICKS, read_csv

if TYPE_CHECKING:  # csvformat imports numba, which a run without a log need not load
    from pneumo_cli.fast.csvformat import RowWriter

_BLOCK_ROWS = 1000  # the kernel's chunk: one compiled call formats it


class ArrayLog:
    """What callers use of a :class:`~pneumo_cli.recorder.Recorder` after a run, over the kernel's
    log: one row per column of :data:`~pneumo_cli.recorder.COLUMNS`, one column per tick."""

    def __init__(self, table, count: int, copy: bool = True):
        self._table = table
        self._copy = copy  # False: the columns are views (a batch's log, which nothing reuses)
        self.count = count
        self._index = {name: i for i, name in enumerate(COLUMNS)}

    in_memory = True  # the whole run is here: its metrics are exact
    error = None  # no write error (the CSV is written by CsvWriter)

    @property
    def written(self) -> int:
        return self.count

    def latest(self, name: str) -> float:
        if not self.count:
            return math.nan
        return float(self._table[self._index[name], self.count - 1])

    @property
    def table(self):
        """The logged ticks, one row per column of :data:`~pneumo_cli.recorder.COLUMNS` (a view)."""
        return self._table[:, : self.count]

    def as_arrays(self) -> dict:
        table = self._table[:, : self.count]
        return {name: table[i].copy() if self._copy else table[i] for i, name in enumerate(COLUMNS)}

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class CsvWriter:
    """``log.csv`` from the kernel's (columns, ticks) table, formatted by the compiled
    :mod:`~pneumo_cli.fast.csvformat` (the bytes Python's ``%.12g`` gives). :attr:`written` is the
    number of rows in the file; a call to :meth:`write` either writes its rows whole or raises
    before it wrote any (signals are held off by the caller, see :func:`pneumo_cli.fast.run`)."""

    def __init__(self, path: Path):
        self._file: IO[bytes] = open(path, "wb")
        self._file.write((",".join(COLUMNS) + "\n").encode("ascii"))
        self._file.flush()  # the header is on disk before the first tick: a reader (or a kill) finds a log, not nothing
        self._rows: RowWriter | None = None  # needs numba: made on the first write, after the kernel loads
        self.written = 0

    def write(self, table, start: int, end: int) -> None:
        """Ticks ``start`` to ``end`` (columns of ``table``) as rows; ``start`` is :attr:`written`."""
        if start != self.written:
            raise ValueError(f"log.csv holds {self.written} rows; rows from {start} cannot follow them")
        if self._rows is None:
            from pneumo_cli.fast.csvformat import RowWriter

            self._rows = RowWriter(len(COLUMNS), _BLOCK_ROWS)
        self._rows.write(self._file, table, start, end)
        self._file.flush()
        self.written = end

    @property
    def python_rows(self) -> int:
        """Rows Python formatted because the compiled formatter could not decide a rounding."""
        return 0 if self._rows is None else self._rows.python_rows

    def close(self) -> None:
        self._file.close()


_PAGE = mmap.PAGESIZE
#: Subtrees of numpy's pairwise summation up to this many values are read and summed by numpy itself.
_SUBTREE = 1 << 16


def can_release() -> bool:
    """Whether mapped pages can be handed back to the system (Linux, the BSDs, macOS)."""
    return hasattr(mmap, "MADV_DONTNEED") and hasattr(mmap, "MAP_ANONYMOUS")


class LogTable:
    """The kernel's (columns, ticks) table of a run of ``n`` ticks, the shape the kernel writes
    (column ``k`` for tick ``k``). Whole in memory, or ``streamed``: anonymous mapped memory (the
    same C-contiguous float64 array to the kernel) of which :meth:`release` hands back to the
    system every page whose ticks are written, so only the chunks under way are resident. A
    released page reads as zeros; nothing reads it again."""

    def __init__(self, n: int, streamed: bool):
        import numpy as np

        self.n = n
        width = len(COLUMNS)
        self.streamed = streamed and n > 0 and can_release()
        if self.streamed:
            flags = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | getattr(mmap, "MAP_NORESERVE", 0)
            self._map = mmap.mmap(-1, width * n * 8, flags=flags)
            self.array = np.frombuffer(self._map, dtype=np.float64).reshape(width, n)
        else:
            self.array = np.empty((width, n))
        self._released = [0] * width  # per row: the byte offset (in the map) released up to

    def release(self, done: int) -> None:
        """Give back the pages that hold only ticks before ``done`` (a page shared by two rows stays)."""
        if not self.streamed:
            return
        row_bytes = self.n * 8
        for j in range(len(self._released)):
            low = max(-(-j * row_bytes // _PAGE) * _PAGE, self._released[j])
            high = (j * row_bytes + done * 8) // _PAGE * _PAGE
            if high > low:
                self._map.madvise(mmap.MADV_DONTNEED, low, high - low)
                self._released[j] = high


class MeanSquare:
    """``np.mean(e[np.isfinite(e)] ** 2)`` of a column that streams by, bit for bit what numpy
    gives over the whole column: the finite values go to a scratch file, and :meth:`mean` replays
    numpy's pairwise summation over it (its split of n values into halves, ``n2 = n // 2`` less
    ``n2 % 8``, in ``pairwise_sum``), each subtree of up to :data:`_SUBTREE` values read back and
    summed by numpy itself."""

    def __init__(self, folder: Path):
        self._file = tempfile.TemporaryFile(dir=folder)
        self.count = 0

    def add(self, e) -> None:
        import numpy as np

        finite = e[np.isfinite(e)]
        self._file.write(np.ascontiguousarray(finite, dtype=np.float64).tobytes())
        self.count += int(finite.size)

    def mean(self) -> float:
        self._file.flush()
        return self._sum(0, self.count) / self.count if self.count else math.nan

    def _sum(self, start: int, n: int) -> float:
        import numpy as np

        if n <= _SUBTREE:
            self._file.seek(start * 8)
            values = np.frombuffer(self._file.read(n * 8), dtype=np.float64)
            return float(np.add.reduce(values ** 2))
        half = n // 2
        half -= half % 8
        return self._sum(start, half) + self._sum(start + half, n - half)

    def close(self) -> None:
        self._file.close()


class ExactRunningMetrics(RunningMetrics):
    """:class:`~pneumo_cli.metrics.RunningMetrics` whose RMSE is the one the whole log in memory
    gives (:class:`MeanSquare`), so a long compiled run's ``metrics.json`` does not depend on its
    being streamed: the maxima are exact anyway, the timing quantiles come from the histograms
    (to within 0.23 %, as for a long plain run)."""

    def __init__(self, columns, rise_end_s: float, folder: Path):
        super().__init__(columns, rise_end_s)
        index = {name: i for i, name in enumerate(columns)}
        self._columns = index["y_ref"], index["y_true"], index["y"]
        self._squares = (MeanSquare(folder), MeanSquare(folder))  # against y_true, against y

    def __call__(self, table) -> None:
        super().__call__(table)
        ref, y_true, y = self._columns
        self._squares[0].add(table[:, ref] - table[:, y_true])
        self._squares[1].add(table[:, ref] - table[:, y])

    def tracking(self, ends_at_rest: bool) -> dict:
        out = super().tracking(ends_at_rest)
        variant = 0 if (self.true_all_finite and self.rows) else 1
        if out.get("rmse_mm") is not None and self._squares[variant].count:
            out["rmse_mm"] = math.sqrt(self._squares[variant].mean()) * 1e3
        if out.get("rmse_measured_mm") is not None and self._squares[1].count:
            out["rmse_measured_mm"] = math.sqrt(self._squares[1].mean()) * 1e3
        return out

    def close(self) -> None:
        for squares in self._squares:
            squares.close()


class StreamedRun:
    """What the end of a streamed run needs of its ticks, gathered chunk by chunk: the metrics
    (:class:`ExactRunningMetrics`), the columns of ``log.mat`` as ``log.csv`` holds them (one
    scratch file each, in the run folder), the last tick's row."""

    def __init__(self, folder: Path, rise_end_s: float):
        self.metrics = ExactRunningMetrics(COLUMNS, rise_end_s, folder)
        self._columns = [tempfile.TemporaryFile(dir=folder) for _ in COLUMNS]
        self.rows = 0
        self.last: Any = None

    def add(self, table, start: int, end: int) -> None:
        """Ticks ``start`` to ``end`` of the kernel's (columns, ticks) ``table``, their timing settled."""
        from pneumo_cli.fast.csvformat import as_logged

        if end <= start:
            return
        chunk = table[:, start:end]
        self.metrics(chunk.T)
        logged = as_logged(chunk)
        for column, handle in zip(logged, self._columns):
            handle.write(column.astype("<f8", copy=False).tobytes())
        self.rows += end - start
        self.last = chunk[:, -1].copy()

    def write_mat(self, path: Path) -> int:
        """``log.mat`` from the gathered columns (what :func:`~pneumo_cli.export.write_mat_from_csv`
        writes from ``log.csv``, byte for byte, without parsing it)."""
        from pneumo_cli import export

        try:
            return export.write_mat_from_column_files(path, list(COLUMNS), self._columns, self.rows)
        finally:
            self.close()

    def close(self) -> None:
        for handle in self._columns:
            handle.close()
        self.metrics.close()


class StreamedLog:
    """What callers use of a :class:`~pneumo_cli.recorder.Recorder` after a long compiled run
    whose ticks went to ``log.csv`` chunk by chunk: the metrics streamed with it
    (:attr:`running`), ``log.mat`` from the gathered columns (:meth:`write_mat`), the log itself
    read back from the file as a long plain run's is."""

    in_memory = False
    error = None

    def __init__(self, path: Path, count: int, gathered: StreamedRun):
        self.path = path
        self.count = count
        self._gathered = gathered
        self._index = {name: i for i, name in enumerate(COLUMNS)}

    @property
    def written(self) -> int:
        return self.count

    @property
    def running(self) -> RunningMetrics:
        return self._gathered.metrics

    def latest(self, name: str) -> float:
        last = self._gathered.last
        return math.nan if last is None else float(last[self._index[name]])

    def as_arrays(self) -> dict:
        return read_csv(self.path)

    def write_mat(self, path: Path) -> int:
        return self._gathered.write_mat(path)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def streams(log_path: Path | None, n_ticks: int) -> bool:
    """Whether a compiled run streams its log: one written to a file and longer than the plain
    recorder keeps exactly in memory (:data:`~pneumo_cli.recorder.KEEP_TICKS`)."""
    return log_path is not None and n_ticks > KEEP_TICKS and can_release()
