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
    """Per-tick values in ``array('d')`` columns; ``append`` is the only call in the loop.

    With a ``path``, rows are written to CSV every ``flush_every`` ticks (and on :meth:`close`), so
    a crash loses at most the last flush interval.
    """

    def __init__(self, path: Path | None = None, flush_every: int = 100):
        self.columns = {name: array("d") for name in COLUMNS}
        self._cols = [self.columns[name] for name in COLUMNS]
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
        """**real-time** ``row`` is a sequence of floats in :data:`COLUMNS` order."""
        for column, value in zip(self._cols, row):
            column.append(value)
        self.count += 1
        if self._file is not None:
            # Formatting one row per tick keeps the periodic flush down to one write call.
            self._pending.append(self._row_format % row)
            if len(self._pending) >= self.flush_every:
                self.flush()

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

        return {name: np.frombuffer(col, dtype=float).copy() if len(col) else np.zeros(0) for name, col in self.columns.items()}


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
