"""``units.format_number``, the one way numbers are printed for people, against independent oracles:
``decimal`` for the rounding, ``float()`` / ``int()`` for the full form reading back, and the CLI
for the places that used to carry a copy of their own."""

from __future__ import annotations

import math
import random
import struct
import subprocess
import sys
from decimal import ROUND_HALF_EVEN, Decimal

import numpy as np
import pytest

from pneumo_cli.units import format_number


def _samples(n: int = 2000) -> list[float]:
    rng = random.Random(20261221)
    values = [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 0.5, 2.5, 1e-7, 12345.678]
    values += [rng.uniform(-1, 1) * 10 ** rng.randint(-12, 12) for _ in range(n)]
    values += [struct_float(rng.getrandbits(64)) for _ in range(n)]
    return [v for v in values if math.isfinite(v)]


def struct_float(bits: int) -> float:
    """The double whose IEEE 754 bits are ``bits`` (every exponent equally likely)."""
    return struct.unpack("<d", bits.to_bytes(8, "little"))[0]


@pytest.mark.parametrize("places", [0, 2, 3, 4])
def test_fixed_is_the_exact_value_rounded_half_even_with_its_trailing_zeros(places):
    quantum = Decimal(1).scaleb(-places)
    for x in _samples(500):
        if abs(x) > 1e15:
            continue  # Decimal would print these in exponent form; the tables never hold them
        text = format_number(x, places, fixed=True)
        expected = Decimal(x).quantize(quantum, rounding=ROUND_HALF_EVEN)
        assert Decimal(text) == expected, (x, text)
        assert len(text.partition(".")[2]) == places, text  # trailing zeros kept: columns line up


@pytest.mark.parametrize("digits", [1, 3, 4, 6])
def test_significant_digits_are_the_exact_value_rounded_to_that_many(digits):
    for x in _samples(500):
        text = format_number(x, digits)
        if x == 0:
            assert float(text) == 0.0
            continue
        exponent = Decimal(x).adjusted()
        quantum = Decimal(1).scaleb(exponent - digits + 1)
        expected = Decimal(x).quantize(quantum, rounding=ROUND_HALF_EVEN)
        assert Decimal(text) == expected, (x, text)


def test_full_form_reads_back_as_the_same_number():
    for x in _samples():
        text = format_number(x, digits=None)
        assert float(text) == x and math.copysign(1.0, float(text)) == math.copysign(1.0, x), (x, text)
        significant = text.split("e")[0].lstrip("-").replace(".", "").lstrip("0").rstrip("0")
        if len(significant) > 1:  # the shortest such text: one digit fewer no longer reads back
            assert float(f"{x:.{len(significant) - 1}g}") != x, (x, text)
    for n in (0, -1, 7, 10**30, -(10**40) + 1):
        assert int(format_number(n, digits=None)) == n
    assert format_number(0.1, digits=None) == "0.1"
    assert format_number(float("nan"), digits=None) == "nan"
    assert format_number(-math.inf, digits=None) == "-inf"


def test_missing_values_never_print_as_numbers():
    for missing in (None, math.nan, math.inf, -math.inf, np.nan):
        assert format_number(missing) == "—"
        assert format_number(missing, 4, "mm") == "—"
        assert format_number(missing, 2, fixed=True) == "—"
    assert format_number(None, digits=None) == "—"


def test_numpy_scalars_print_like_python_numbers():
    for x in (0.1, 2.5, -3.25e-5, 1234.5678):
        assert format_number(np.float64(x), 4) == format_number(x, 4)
        assert format_number(np.float32(x), 3, fixed=True) == format_number(float(np.float32(x)), 3, fixed=True)
        assert format_number(np.float64(x), digits=None) == format_number(x, digits=None)
    assert format_number(np.int64(12), digits=None) == "12"


def test_units_follow_after_a_space_and_non_numbers_print_as_they_are():
    assert format_number(0.068712, 3, "mm") == "0.0687 mm"
    assert format_number(True) == "True" and format_number("rk2") == "rk2"


def test_the_run_summary_prints_its_metrics_with_format_number(tmp_path):
    """``pneumo sim``'s summary shows the errors the run's metrics hold, to 4 significant digits."""
    import json

    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", "pva", "--duration", "1.2", "--out", str(out),
                           "--no-plots"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    rows = {cells[1].strip(): cells[2].strip() for cells in (line.split("│") for line in done.stdout.splitlines()) if len(cells) == 4}
    for row, key in (("RMSE", "rmse_mm"), ("max error after rise", "max_error_mm"), ("steady-state error", "sse_mm")):
        assert isinstance(metrics[key], float)
        assert rows[row] == f"{metrics[key]:.4g} mm"


def test_a_set_value_is_echoed_in_full_in_an_error(tmp_path):
    """An error about a ``--set`` value quotes the value as given, every digit of it."""
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", "--set", "cylinder.bore=-0.0123456789012345",
                           "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=300)
    assert done.returncode != 0
    assert "--set cylinder.bore=-0.0123456789012345:" in done.stderr
    assert "Traceback" not in done.stderr
