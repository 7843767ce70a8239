"""metrics.json recomputed from log.csv by a second, independent implementation (the csv module and
plain Python arithmetic, not pneumo's reader or numpy code): RMSE, maximum error after the rise,
steady-state error, tick and overrun counts, the timing statistics.

The tick count rule is the executor's: a run of ``duration`` seconds has the whole number of ticks
nearest to ``duration × rate`` (0.7 s → 700 at 1 kHz, 0.7006 s → 701, 0.0996 s → 100); an exact
half tick (0.7005 s) rounds to even (700), as Python's ``round`` does.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import subprocess
import sys
from decimal import ROUND_HALF_EVEN, Decimal
from pathlib import Path

import pytest

from pneumo_cli.session import RunRequest, execute, prepare

SSE_WINDOW_S = 1.0  # the steady-state error is the worst |e| over the run's last second (README)


def read_log(path: Path) -> dict[str, list[float]]:
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    return {name: [float(row[name]) for row in rows] for name in rows[0]} if rows else {}


def expected_ticks(duration: str, rate_Hz: int = 1000) -> int:
    return int((Decimal(duration) * rate_Hz).quantize(Decimal(1), rounding=ROUND_HALF_EVEN))


def _three(t: list[float], errors: list[float], rise_end_s: float, ends_at_rest: bool, suffix: str) -> dict:
    rmse = math.sqrt(math.fsum(e * e for e in errors) / len(errors))
    after = [abs(e) for ti, e in zip(t, errors) if ti >= rise_end_s]
    window_start = max(rise_end_s, t[-1] - SSE_WINDOW_S)
    window = [abs(e) for ti, e in zip(t, errors) if ti >= window_start]
    return {
        f"rmse{suffix}_mm": rmse * 1e3,
        f"max_error{suffix}_mm": max(after) * 1e3 if after else None,
        f"sse{suffix}_mm": max(window) * 1e3 if ends_at_rest and window else None,
    }


def recompute(log: dict[str, list[float]], rise_end_s: float, ends_at_rest: bool) -> dict:
    """RMSE over every tick, max |e| from the end of the rise on, steady-state error = max |e| over the
    last second of a trajectory that ends at rest, in mm; e = reference − true position (a simulator),
    and the same three against the measurement: e = reference − the logged estimate ``y``."""
    t = log["t"]
    truth = [ref - y for ref, y in zip(log["y_ref"], log["y_true"])]
    measured = [ref - y for ref, y in zip(log["y_ref"], log["y"])]
    return {**_three(t, truth, rise_end_s, ends_at_rest, ""), **_three(t, measured, rise_end_s, ends_at_rest, "_measured")}


def percentile(values: list[float], q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default, written out)."""
    ordered = sorted(values)
    position = (len(ordered) - 1) * q / 100.0
    low = math.floor(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def check_against_log(folder: Path, rise_end_s: float, ends_at_rest: bool, duration: str) -> dict:
    metrics = json.loads((folder / "metrics.json").read_text())
    log = read_log(folder / "log.csv")
    ticks = expected_ticks(duration)
    assert metrics["ticks"] == ticks == len(log["t"])
    assert log["t"] == [pytest.approx(k / 1000.0, abs=1e-12) for k in range(ticks)], "ticks are k / rate"
    mine = recompute(log, rise_end_s, ends_at_rest)
    for key, value in mine.items():
        if value is None:
            assert metrics[key] is None, key
        else:
            assert metrics[key] == pytest.approx(value, rel=1e-7, abs=1e-9), key
    budget_us = metrics["budget_us"]
    assert budget_us == pytest.approx(500.0)
    assert metrics["overruns"] == sum(1 for c in log["compute_us"] if c > budget_us)
    assert metrics["missed_ticks"] == 0
    assert metrics["overrun_rate"] == pytest.approx(metrics["overruns"] / ticks)
    for column, key in (("compute_us", "timing_us"), ("read_us", "read_us"), ("write_us", "write_us")):
        values = [v for v in log[column] if math.isfinite(v)]
        stats = metrics[key]
        if metrics.get("path", "python") != "python" and platform.machine().lower() not in ("x86_64", "amd64"):
            # no cycle counter for the compiled kernel here: its timing columns are empty, and so are the stats
            assert values == [] and all(stats[q] is None for q in ("max", "median", "p99")), (column, stats)
            continue
        assert len(values) == ticks, column  # both paths time every tick (the kernel with the cycle counter)
        assert stats["max"] == pytest.approx(max(values), rel=1e-9), column
        assert stats["median"] == pytest.approx(percentile(values, 50), rel=1e-9), column
        assert stats["p99"] == pytest.approx(percentile(values, 99), rel=1e-9), column
    return metrics


# (controller, trajectory, duration, rise end, ends at rest[, sensors])
RUNS = [
    ("backstepping", "sine-1hz", "1.3", 0.5, False, "full"),  # noisy estimate: the error is the true position's
    ("backstepping", "step-20mm", "0.7", 1.0, True),      # shorter than the rise: no max error after it
    ("backstepping", "step-20mm", "2.7006", 1.0, True),   # 2700.6 ticks -> 2701; the last second is after the rise
    ("inverse-dynamics", "step-20mm", "1.4005", 1.0, True),  # an exact half tick -> even (1400)
    ("inverse-dynamics", "sine-2hz", "0.7004", 0.25, False),  # rise = half a period; a sine has no steady state
    ("backstepping", "ramp-5mms", "0.0996", 0.0, False),  # 99.6 ticks -> 100
]


@pytest.fixture(params=["0", "always"], ids=["python", "compiled"])
def loop_path(request, monkeypatch):
    """Each run on the plain loop and on the compiled kernel (where numba is installed)."""
    if request.param == "always":
        pytest.importorskip("numba")
    monkeypatch.setenv("PNEUMO_FAST", request.param)
    return request.param


@pytest.mark.parametrize("run", RUNS, ids=[f"{c}-{t}-{d}" for c, t, d, *_ in RUNS])
def test_metrics_json_matches_the_log_recomputed(tmp_path, run, loop_path):
    ctrl, traj, duration, rise_end, at_rest, *sensors = run
    request = RunRequest(profile="3sd-t", ctrl=ctrl, traj=traj, duration=float(duration), plots=False,
                         out=tmp_path / "run", gains="simulation", sensors=sensors[0] if sensors else None)
    outcome = execute(prepare(request), request.out, plots=False)
    metrics = check_against_log(outcome.folder, rise_end, at_rest, duration)
    assert metrics["path"] == ("python" if loop_path == "0" else "compiled"), metrics["path"]
    assert metrics["rmse_mm"] > 0
    if float(duration) <= rise_end:
        assert metrics["max_error_mm"] is None
    if not at_rest:
        assert metrics["sse_mm"] is None
    if sensors:
        log = read_log(outcome.folder / "log.csv")
        assert max(abs(a - b) for a, b in zip(log["y"], log["y_true"])) > 1e-6, "the estimate differs from the truth"


def test_the_sse_and_max_error_windows_differ_from_the_rmse(tmp_path):
    """A run whose error is largest early: the three metrics must then come out different, so a
    metric computed over the wrong window cannot pass for the right one."""
    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=3.0, plots=False,
                         out=tmp_path / "run", gains="simulation")
    outcome = execute(prepare(request), request.out, plots=False)
    metrics = check_against_log(outcome.folder, 1.0, True, "3")
    log = read_log(outcome.folder / "log.csv")
    errors = [abs(r - y) for r, y in zip(log["y_ref"], log["y_true"])]
    mean_abs_mm = math.fsum(errors) / len(errors) * 1e3
    assert metrics["rmse_mm"] != pytest.approx(mean_abs_mm, rel=1e-3), "RMSE and mean |e| must be told apart here"
    assert metrics["max_error_mm"] < max(errors) * 1e3, "the worst error is in the rise, which max_error excludes"
    assert metrics["sse_mm"] < 0.5 * metrics["max_error_mm"], "the last second is calmer than just after the rise"


def test_overruns_in_metrics_are_the_ticks_over_budget_in_the_log(tmp_path):
    """A controller that really takes 0.7 ms on every 25th tick (0.5 ms budget): at least those ticks
    overrun, and metrics.json counts exactly the log's ticks over budget (whatever else the load adds)."""
    import time

    from pneumo_cli.interfaces import ValveCommand

    class SlowSometimes:
        def __init__(self):
            self.k = 0
            self.command = ValveCommand(2.0, 2.0, 2.0, 2.0)

        def reset(self):
            self.k = 0

        def step(self, t, ref, est):
            if self.k % 25 == 0:
                end = time.perf_counter() + 0.7e-3
                while time.perf_counter() < end:
                    pass
            self.k += 1
            return self.command

    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=0.5, plots=False,
                         out=tmp_path / "run")
    prepared = prepare(request)
    prepared.controller = SlowSometimes()
    outcome = execute(prepared, request.out, plots=False)
    metrics = check_against_log(outcome.folder, 1.0, True, "0.5")
    log = read_log(outcome.folder / "log.csv")
    assert all(log["compute_us"][k] > 500 for k in range(0, 500, 25))
    assert metrics["overruns"] >= 20 and metrics["stop_reason"] is None


ENV = {**os.environ, "COLUMNS": "100", "NO_COLOR": "1"}


def test_sim_json_through_the_cli_is_the_log_recomputed(tmp_path):
    out = tmp_path / "cli"
    result = subprocess.run(
        [sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", "backstepping", "--traj", "step-20mm",
         "--duration", "1.7", "--json", "--no-plots", "--out", str(out)],
        capture_output=True, text=True, env=ENV, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    printed = json.loads(result.stdout)
    written = json.loads((out / "metrics.json").read_text())
    assert {key: printed[key] for key in written} == written  # --json may add keys (e.g. the run folder)
    check_against_log(out, 1.0, True, "1.7")


@pytest.mark.parametrize("sensors", ["ideal", "full"])
def test_metrics_against_the_measurement_are_the_truths_with_ideal_sensors_and_differ_by_the_noise_with_full(
        tmp_path, sensors, loop_path):
    """The measured position is the logged estimate ``y``. With ideal sensors it is the truth, so
    each measured metric equals its truth twin exactly; with the full chain (noise, ADC, low-pass)
    the steady-state errors differ by the estimate's own error over the hold: by the triangle
    inequality |sse_measured − max|y − y_true|| ≤ sse over the last second, and that estimate error
    is of the order of the profile's position noise (0.02 mm)."""
    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=3.0, plots=False,
                         out=tmp_path / "run", gains="experiment", sensors=sensors)
    outcome = execute(prepare(request), request.out, plots=False)
    metrics = check_against_log(outcome.folder, 1.0, True, "3")
    if sensors == "ideal":
        for key in ("rmse", "max_error", "sse"):
            assert metrics[f"{key}_measured_mm"] == metrics[f"{key}_mm"], key
        return
    log = read_log(outcome.folder / "log.csv")
    hold = [abs(y - yt) for ti, y, yt in zip(log["t"], log["y"], log["y_true"]) if ti >= log["t"][-1] - SSE_WINDOW_S]
    estimate_error_mm = max(hold) * 1e3
    assert 0.005 < estimate_error_mm < 0.1, "the estimate's error over the hold is the noise's order"
    assert abs(metrics["sse_measured_mm"] - estimate_error_mm) <= metrics["sse_mm"] + 1e-9
    assert metrics["sse_measured_mm"] > 2 * metrics["sse_mm"], "the rig's steady-state error is mostly noise here"
    assert metrics["rmse_measured_mm"] != pytest.approx(metrics["rmse_mm"], rel=0.05)
