"""A compiled run writes log.mat from its table in memory, converted exactly as log.csv's text
reads back (pneumo_cli/fast/csvformat.py:as_logged), so the two files hold the same numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("numba")

from pneumo_cli.fast.csvformat import as_logged  # noqa: E402
from pneumo_cli.recorder import COLUMNS  # noqa: E402


def as_text_reads_back(values: np.ndarray) -> np.ndarray:
    return np.array([float("%.12g" % x) for x in values.ravel()]).reshape(values.shape)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    both_nan = np.isnan(a) & np.isnan(b)
    return bool(np.all(both_nan | (a.view(np.uint64) == b.view(np.uint64))))


def test_random_bit_patterns_read_back_as_their_text():
    rng = np.random.default_rng(7)
    bits = rng.integers(0, 2**63, size=120_000, dtype=np.uint64) | (rng.integers(0, 2, size=120_000, dtype=np.uint64) << np.uint64(63))
    values = bits.view(np.float64).reshape(24, -1)
    assert same_bits(as_logged(values), as_text_reads_back(values))


def test_log_like_magnitudes_ties_and_specials_read_back_as_their_text():
    rng = np.random.default_rng(3)
    magnitudes = 10.0 ** rng.uniform(-30, 30, 60_000) * rng.choice([-1.0, 1.0], 60_000)
    decades = np.array([10.0 ** k for k in range(-25, 26)])
    near = np.concatenate([np.nextafter(decades, 0), decades, np.nextafter(decades, np.inf)])
    ties = (np.arange(1, 2001) + 0.5) * 1e-12 * 1e11  # 12 significant digits and a half: exact ties
    halves = np.array([(123456789012 + 0.5) * 10.0 ** k for k in range(-20, 20)])
    specials = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
                         0.1, 0.2, 0.3, 1 / 3, 2.7e-3, 4e5, 101325.0, 1e-300, 123456789012.5, 999999999999.5])
    values = np.concatenate([magnitudes, near, ties, halves, specials])
    got, want = as_logged(values.reshape(1, -1)), as_text_reads_back(values.reshape(1, -1))
    assert same_bits(got, want)
    assert np.signbit(got[0, np.flatnonzero(values == 0.0)]).tolist() == np.signbit(values[values == 0.0]).tolist()


def test_a_compiled_runs_mat_holds_what_its_csv_holds(tmp_path):
    from scipy.io import loadmat

    out = tmp_path / "run"
    env = {**os.environ, "PNEUMO_FAST": "always"}
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", "backstepping", "--traj", "sine-1hz",
                           "--duration", "1.5", "--sensors", "full", "--no-plots", "--json", "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["path"] == "compiled"
    csv = np.loadtxt(out / "log.csv", delimiter=",", skiprows=1)
    mat = loadmat(out / "log.mat")
    assert csv.shape == (1500, len(COLUMNS))
    for i, name in enumerate(COLUMNS):
        assert mat[name].shape == (1500, 1) and same_bits(mat[name][:, 0], csv[:, i]), name
    assert [str(u).strip() for u in mat["units"]][:2] == ["t [s]", "y_ref [m]"]
