"""The tick log: columns of floats appended each tick, flushed to CSV as the run goes."""

from __future__ import annotations

import math
from array import array
from pathlib import Path
from typing import IO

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


class Recorder:
    """Per-tick values in one flat ``array('d')`` (row after row); ``append`` is the only call in
    the loop, and costs one C-level extend.

    With a ``path``, rows are written to CSV every ``flush_every`` ticks (and on :meth:`close`), so
    a crash loses at most the last flush interval.
    """

    def __init__(self, path: Path | None = None, flush_every: int = 100):
        self._data = array("d")
        self._width = len(COLUMNS)
        self._index = {name: i for i, name in enumerate(COLUMNS)}
        self.path = path
        self.flush_every = max(1, flush_every)
        self._written = 0
        self._pending: list = []
        # 12 significant digits: exact enough for every column, and 3x cheaper than repr().
        self._row_format = ",".join(["%.12g"] * len(COLUMNS)) + "\n"
        self._file: IO[str] | None = None
        self.count = 0
        if path is not None:
            self._file = open(path, "w", encoding="utf-8", newline="")
            self._file.write(",".join(COLUMNS) + "\n")
            self._file.flush()

    def append(self, row) -> None:
        """**real-time** ``row`` is a tuple of floats in :data:`COLUMNS` order."""
        self._data.extend(row)
        self.count += 1
        if self._file is not None:
            # Formatting one row per tick keeps the periodic flush down to one write call.
            self._pending.append(self._row_format % row)
            if len(self._pending) >= self.flush_every:
                self.flush()

    def latest(self, name: str) -> float:
        """The last recorded value of a column (NaN before the first tick); safe from another thread."""
        count = self.count
        if not count:
            return math.nan
        return self._data[(count - 1) * self._width + self._index[name]]

    def flush(self) -> None:
        if self._file is None:
            return
        pending = self._pending
        if pending:
            self._file.write("".join(pending))
            self._file.flush()
            self._written += len(pending)
            pending.clear()

    def close(self) -> None:
        if self._file is not None:
            self.flush()
            self._file.close()
            self._file = None

    def as_arrays(self) -> dict:
        import numpy as np

        table = np.frombuffer(self._data, dtype=float)[: self.count * self._width].reshape(-1, self._width)
        return {name: table[:, i].copy() for i, name in enumerate(COLUMNS)}


def read_csv(path: Path) -> dict:
    """A tick log back as numpy columns (tolerates a last line cut short by a crash)."""
    import numpy as np

    with open(path, encoding="utf-8") as handle:
        header = handle.readline().strip().split(",")
        rows = []
        for line in handle:
            parts = line.strip().split(",")
            if len(parts) != len(header):
                break
            try:
                rows.append([float(p) for p in parts])
            except ValueError:
                break
    data = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: data[:, i] for i, name in enumerate(header)}
