"""The tick log of a compiled run: the rows in one numpy array, and the CSV file written from it
in blocks, in exactly the format of :class:`pneumo_cli.recorder.Recorder` (same header, same
columns, ``%.12g``), so every reader of ``log.csv`` reads it the same way."""

from __future__ import annotations

import math
from pathlib import Path

from pneumo_cli.recorder import COLUMNS

_BLOCK_ROWS = 2000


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

    def as_arrays(self) -> dict:
        table = self._table[:, : self.count]
        return {name: table[i].copy() if self._copy else table[i] for i, name in enumerate(COLUMNS)}

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class CsvWriter:
    """``log.csv`` from blocks of rows: one ``%`` formatting call per block of rows."""

    def __init__(self, path: Path):
        self._file = open(path, "w", encoding="utf-8", newline="")
        self._file.write(",".join(COLUMNS) + "\n")
        self._file.flush()  # the header is on disk before the first tick: a reader (or a kill) finds a log, not nothing
        self._row = ",".join(["%.12g"] * len(COLUMNS)) + "\n"

    def write(self, rows) -> None:
        for start in range(0, len(rows), _BLOCK_ROWS):
            block = rows[start:start + _BLOCK_ROWS]
            self._file.write((self._row * len(block)) % tuple(block.ravel().tolist()))
        self._file.flush()

    def close(self) -> None:
        self._file.close()
