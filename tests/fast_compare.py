"""The comparison of a plain and a compiled run's tick logs that the fast-path tests share: every
column but the per-tick timings equal, NaN in the same places, the first difference named."""

from __future__ import annotations

import numpy as np
import pytest

from pneumo_cli.recorder import COLUMNS

TIMING = ("read_us", "compute_us", "write_us", "late_us")


def assert_same_log(plain: dict, compiled: dict) -> None:
    assert len(plain["t"]) == len(compiled["t"])
    for name in COLUMNS:
        if name in TIMING:
            continue
        a, b = plain[name], compiled[name]
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        if not same.all():
            i = int(np.flatnonzero(~same)[0])
            pytest.fail(f"{name} differs first at tick {i}: plain {a[i]!r}, compiled {b[i]!r}")
