"""The compiled run's tick log: the compiled ``%.12g`` formatter against Python's, byte for byte;
the compiled run's log.csv against its own log formatted by Python; the rows on disk against the
ticks in metrics.json after every kind of stop; and the per-tick timing from the cycle counter."""

from __future__ import annotations

import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from fractions import Fraction

import numpy as np
import pytest

pytest.importorskip("numba")

from pneumo_cli import fast  # noqa: E402
from pneumo_cli.fast import csvformat  # noqa: E402
from pneumo_cli.recorder import COLUMNS  # noqa: E402
from pneumo_cli.session import RunRequest, execute, prepare  # noqa: E402

WIDTH = len(COLUMNS)


@pytest.fixture(scope="module", autouse=True)
def compiled_kernel():
    return fast.load_kernel()


def python_text(numbers: np.ndarray, width: int) -> bytes:
    """Rows of ``width`` numbers as the plain recorder writes them."""
    row = ",".join(["%.12g"] * width) + "\n"
    return ((row * (numbers.size // width)) % tuple(numbers.tolist())).encode("ascii")


def compiled_text(numbers: np.ndarray, width: int) -> tuple[bytes, int]:
    """The same rows through the compiled formatter; and how many rows Python had to format."""
    table = np.ascontiguousarray(numbers.reshape(-1, width).T)
    writer = csvformat.RowWriter(width, block_rows=1000)
    return writer.text(table), writer.python_rows


def assert_same_text(numbers: np.ndarray, width: int = WIDTH) -> int:
    numbers = numbers[: numbers.size - numbers.size % width]
    mine, by_python = compiled_text(numbers, width)
    expected = python_text(numbers, width)
    if mine != expected:
        for x in numbers:
            got, want = compiled_text(np.array([x]), 1)[0], ("%.12g\n" % x).encode()
            if got != want:
                pytest.fail(f"{x!r} ({x.hex()}): compiled {got!r}, Python {want!r}")
        pytest.fail("the texts differ, but no single number does")
    return by_python


def bits(pattern: np.ndarray) -> np.ndarray:
    return pattern.astype(np.uint64).view(np.float64)


def test_random_bit_patterns_format_as_python_does():
    rng = np.random.default_rng(20261221)
    numbers = bits(rng.integers(0, 2**64, size=1_200_000, dtype=np.uint64))
    assert_same_text(numbers)


def test_numbers_of_every_magnitude_format_as_python_does():
    rng = np.random.default_rng(7)
    # every binary exponent of the table's range, uniform mantissas, both signs: 2.4 million numbers
    exponent = rng.integers(-890, 966, size=2_400_000)
    numbers = np.ldexp(rng.random(2_400_000) + 0.5, exponent) * rng.choice([-1.0, 1.0], size=2_400_000)
    assert_same_text(numbers)


def test_neighbours_of_powers_of_ten_format_as_python_does():
    around = []
    for j in range(-325, 309):
        power = float(Fraction(10) ** j) if j > -324 else 5e-324
        for direction in (math.inf, -math.inf):
            x = power
            for _ in range(40):
                around.append(x)
                x = math.nextafter(x, direction)
    numbers = np.array(around)
    assert_same_text(np.concatenate([numbers, -numbers]))


def halves(rng, count: int) -> np.ndarray:
    """Doubles nearest to n + 1/2 units of the 12th digit (n of 12 digits), at every magnitude,
    and their neighbours: the roundings a scaled double cannot decide."""
    out = []
    for _ in range(count):
        digits = int(rng.integers(10**11, 10**12))
        e10 = int(rng.integers(-300, 300))
        exact = (Fraction(2 * digits + 1, 2)) * Fraction(10) ** (e10 - 11)
        x = float(exact)
        out += [math.nextafter(math.nextafter(x, -math.inf), -math.inf), math.nextafter(x, -math.inf), x,
                math.nextafter(x, math.inf), math.nextafter(math.nextafter(x, math.inf), math.inf)]
    return np.array(out)


def test_values_next_to_rounding_halves_and_exact_ties_format_as_python_does():
    rng = np.random.default_rng(3)
    near = halves(rng, 40_000)
    # exact ties: a 13th significant digit of exactly 5, which rounds half to even
    ties = np.array([m + 0.25 for m in rng.integers(10**10, 10**11, size=2000)]
                    + [m * 10.0 + 5.0 for m in rng.integers(10**11, 10**12, size=2000)]
                    + [m * 1000.0 + 500.0 for m in rng.integers(10**11, 10**12, size=2000)], dtype=float)
    assert_same_text(near)
    assert assert_same_text(ties, 1) == ties.size, "an exact tie must go to Python every time"


def test_special_values_subnormals_and_integers_format_as_python_does():
    rng = np.random.default_rng(11)
    special = [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 5e-324, -5e-324, 2.2250738585072014e-308,
               1.7976931348623157e308, 1e-4, 9.99999999999e-5, 9.999999999995e-5, 0.0001000000000005, 1e11, 1e12,
               999999999999.5, 999999999999.4, 123456789012.5, 1e16, 1e21, 1e22, 0.1, 0.2, 0.3, 1 / 3]
    payload_nans = bits(np.array([0x7FF0000000000001, 0xFFF8000000000123, 0x7FFFFFFFFFFFFFFF], dtype=np.uint64))
    subnormals = bits(rng.integers(1, 2**52, size=200_000, dtype=np.uint64))
    integers = np.concatenate([np.arange(-5000, 5000, dtype=float), rng.integers(-2**62, 2**62, size=200_000).astype(float),
                               rng.integers(-10**13, 10**13, size=200_000).astype(float)])
    assert_same_text(np.concatenate([special, payload_nans, subnormals, -subnormals, integers]), 1)


def _run(tmp_path, name, compiled, tick_log=True, **request):
    previous = os.environ.get("PNEUMO_FAST")
    os.environ["PNEUMO_FAST"] = "always" if compiled else "0"
    try:
        outcome = execute(prepare(RunRequest(plots=False, **request)), tmp_path / name, plots=False, tick_log=tick_log)
    finally:
        if previous is None:
            os.environ.pop("PNEUMO_FAST", None)
        else:
            os.environ["PNEUMO_FAST"] = previous
    assert outcome.metrics["path"] == ("compiled" if compiled else "python")
    return outcome


@pytest.mark.parametrize("compiled", [False, True], ids=["plain-log", "compiled-log"])
def test_real_logs_of_both_paths_format_as_python_does(tmp_path, compiled):
    outcome = _run(tmp_path, "real", compiled, profile="3sd-t", ctrl="backstepping", traj="sine-1hz", duration=3.0,
                   set=[("sensors.mode", "full")])
    log = outcome.result.recorder.as_arrays()
    numbers = np.stack([log[name] for name in COLUMNS], axis=1).ravel()
    assert numbers.size == 3000 * WIDTH
    assert_same_text(numbers)


def test_a_compiled_runs_csv_is_its_log_as_python_formats_it(tmp_path):
    outcome = _run(tmp_path, "csv", True, profile="3sd-t", ctrl="inverse-dynamics", traj="step-20mm", duration=2.5)
    log = outcome.result.recorder.as_arrays()
    numbers = np.stack([log[name] for name in COLUMNS], axis=1).ravel()
    expected = (",".join(COLUMNS) + "\n").encode() + python_text(numbers, WIDTH)
    assert (outcome.folder / "log.csv").read_bytes() == expected


def _rows_and_metrics(folder):
    metrics = json.loads((folder / "metrics.json").read_text())
    text = (folder / "log.csv").read_bytes()
    lines = text.split(b"\n")
    assert lines[-1] == b"", "the log ends with a whole row"
    rows = lines[1:-1]
    assert all(row.count(b",") == WIDTH - 1 for row in rows)
    if rows:
        assert float(rows[-1].split(b",")[0]) == pytest.approx((len(rows) - 1) / 1000.0, abs=1e-12)
    return len(rows), metrics


@pytest.mark.parametrize("signal_name, exit_code, after_bytes", [
    ("SIGTERM", 143, 200_000), ("SIGINT", 130, 200_000), ("SIGTERM", 143, 3_000_000), ("SIGINT", 130, 7_000_000),
])
def test_rows_on_disk_equal_the_ticks_after_a_signal(tmp_path, signal_name, exit_code, after_bytes):
    folder = tmp_path / "run"
    command = [sys.executable, "-m", "pneumo_cli", "sim", "--profile", "3sd-t", "--ctrl", "backstepping", "--traj",
               "sine-1hz", "--duration", "200", "--no-plots", "--out", str(folder)]
    process = subprocess.Popen(command, env={**os.environ, "PNEUMO_FAST": "always"}, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE)
    log = folder / "log.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if log.exists() and log.stat().st_size > after_bytes:
            process.send_signal(getattr(signal, signal_name))
            break
        time.sleep(0.0005)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == exit_code, stderr.decode()
    rows, metrics = _rows_and_metrics(folder)
    assert metrics["interrupted"] == signal_name and metrics["path"] == "compiled"
    assert 0 < rows == metrics["ticks"] < 200_000
    assert metrics["safe_state"]["tick"] == rows


def test_rows_on_disk_equal_the_ticks_after_a_safe_stop_and_at_the_end(tmp_path):
    stopped = _run(tmp_path, "stop", True, profile="3sd-t", ctrl="open-loop", duration=3.0,
                   set=[("loop.stroke_margin", "3 mm")])
    rows, metrics = _rows_and_metrics(stopped.folder)
    assert "outside the stroke limits" in metrics["stop_reason"]
    assert rows == metrics["ticks"] == stopped.result.ticks < 3000
    ended = _run(tmp_path, "end", True, profile="3sd-t", ctrl="pva", traj="step-20mm", duration=2.3456)
    rows, metrics = _rows_and_metrics(ended.folder)
    assert metrics["stop_reason"] is None and rows == metrics["ticks"] == 2346


def needs_counter():
    if not fast.kernel_times_ticks():
        pytest.skip("no cycle counter on this CPU: the compiled run is not timed per tick")


def test_each_compiled_tick_is_timed_within_the_loops_wall_time(tmp_path):
    needs_counter()
    # no log file: the loop's wall time is then the kernel's alone
    outcome = _run(tmp_path, "timed", True, tick_log=False, profile="3sd-t", ctrl="backstepping", traj="sine-1hz",
                   duration=20.0, set=[("sensors.mode", "full")])
    log = outcome.result.recorder.as_arrays()
    parts = np.stack([log["read_us"], log["compute_us"], log["write_us"]])
    assert np.isfinite(parts).all() and (parts >= 0).all() and (log["late_us"] == 0).all()
    assert (log["compute_us"] > 0).mean() > 0.99  # the controller's share is never free
    # The three parts of every tick lie inside the loop's wall time, and are most of it (the rest is
    # the trajectory, the guards, the log's stores, the chunk calls and the thread hand-over).
    total_s = parts.sum() * 1e-6
    assert 0.3 * outcome.result.wall_s < total_s < outcome.result.wall_s
    metrics = outcome.metrics
    assert metrics["timing_us"]["median"] == pytest.approx(float(np.median(log["compute_us"])))
    assert metrics["overruns"] == int((log["compute_us"] > metrics["budget_us"]).sum())


def test_overruns_are_counted_per_tick_as_the_budget_does():
    from pneumo_cli.executor import Budget

    rng = np.random.default_rng(5)
    compute_us = np.where(rng.random(5000) < 0.3, 900.0, 100.0)
    compute_us[1000:1040] = 600.0  # a long streak
    budget = Budget(500e-6)
    for value in compute_us:
        budget.check(value * 1e-6)
    k = fast.load_kernel()
    overruns, consecutive, worst = 0, 0, 0
    for start in range(0, 5000, 1000):  # chunk by chunk, as a run counts them
        overruns, consecutive, worst = k.count_overruns(compute_us, start, start + 1000, 500.0, overruns,
                                                        consecutive, worst)
    assert (overruns, consecutive, worst) == (budget.overruns, budget.consecutive, budget.worst_streak)
    assert worst >= 40


def test_signals_held_delays_a_signal_to_the_end_of_the_block():
    from pneumo_cli.fast import signals_held

    finished = []
    with pytest.raises(KeyboardInterrupt):
        with signals_held():
            signal.raise_signal(signal.SIGINT)
            finished.append("block")
    assert finished == ["block"]
    with signals_held(reraise=False):
        signal.raise_signal(signal.SIGINT)  # dropped: a stop already under way


def test_the_compiled_csv_writer_refuses_a_gap(tmp_path):
    from pneumo_cli.fast.logfile import CsvWriter

    writer = CsvWriter(tmp_path / "log.csv")
    table = np.zeros((WIDTH, 10))
    writer.write(table, 0, 4)
    with pytest.raises(ValueError, match="holds 4 rows"):
        writer.write(table, 5, 10)
    writer.close()
    assert (tmp_path / "log.csv").read_bytes().count(b"\n") == 5


def test_the_row_writer_gives_the_same_bytes_in_any_block_size():
    table = np.random.default_rng(1).normal(size=(WIDTH, 3000))
    writer = csvformat.RowWriter(WIDTH, block_rows=700)
    sink = io.BytesIO()
    writer.write(sink, table, 0, 3000)
    assert sink.getvalue() == writer.text(table) == python_text(table.T.ravel(), WIDTH)
