"""The tick log of a compiled run: the rows in one numpy array, and the CSV file written from it
in blocks by compiled code, in exactly the format of :class:`pneumo_cli.recorder.Recorder` (same
header, same columns, the bytes of ``%.12g``), so every reader of ``log.csv`` reads it the same way."""

from __future__ import annotations

import math
from pathlib import Path
from typing import IO, TYPE_CHECKING

from pneumo_cli.recorder import COLUMNS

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
