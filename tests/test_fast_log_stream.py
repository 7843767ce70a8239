"""A long compiled run streams its log: the same log.csv, log.mat and metrics.json as the run held
whole in memory, byte for byte; the RMSE replayed as numpy sums a whole column; the pages of
written ticks handed back. (Its peak memory against a short run's is measured in
bench/bench_memory.py.)"""

from __future__ import annotations

import json
import math
import mmap

import numpy as np
import pytest

pytest.importorskip("numba")

from pneumo_cli import fast  # noqa: E402
from pneumo_cli.export import write_mat_from_csv  # noqa: E402
from pneumo_cli.fast import logfile  # noqa: E402
from pneumo_cli.recorder import COLUMNS, KEEP_TICKS  # noqa: E402
from pneumo_cli.session import RunRequest, execute, prepare  # noqa: E402

WALL = ("loop_wall_s", "wall_s")  # wall-clock times: the only fields two identical runs may differ in


@pytest.fixture(autouse=True)
def compiled(monkeypatch):
    monkeypatch.setenv("PNEUMO_FAST", "always")
    # the per-tick timing columns are wall-clock counts: without them two runs agree byte for byte
    monkeypatch.setattr(fast, "kernel_times_ticks", lambda: False)
    fast.load_kernel()


def _run(folder, **request):
    return execute(prepare(RunRequest(plots=False, **request)), folder, plots=False)


def _deterministic(metrics: dict) -> dict:
    return {key: value for key, value in metrics.items() if key not in WALL and not key.endswith("wall_s")}


CASES = {
    "sine, noisy sensors": dict(profile="3sd-t", ctrl="backstepping", traj="sine-1hz", duration=12.3456,
                                set=[("sensors.mode", "full")]),
    "step, ends at rest": dict(profile="3sd-t", ctrl="inverse-dynamics", traj="step-20mm", duration=14.0),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_streamed_run_writes_what_the_run_held_in_memory_writes(tmp_path, monkeypatch, case):
    request = CASES[case]
    assert request["duration"] * 1000 > KEEP_TICKS
    streamed = _run(tmp_path / "streamed", **request)
    assert isinstance(streamed.result.recorder, logfile.StreamedLog)
    monkeypatch.setattr(logfile, "streams", lambda log_path, n_ticks: False)
    whole = _run(tmp_path / "whole", **request)
    assert isinstance(whole.result.recorder, logfile.ArrayLog)
    for name in ("log.csv", "log.mat"):
        assert (streamed.folder / name).read_bytes() == (whole.folder / name).read_bytes(), name
    mine = json.loads((streamed.folder / "metrics.json").read_text())
    theirs = json.loads((whole.folder / "metrics.json").read_text())
    assert _deterministic(mine) == _deterministic(theirs)
    assert mine["rmse_mm"] is not None and mine["ticks"] == round(request["duration"] * 1000)
    if "step" in case:
        assert mine["sse_mm"] is not None  # the steady-state window of the last ticks, streamed
    # the .mat gathered during the run is the one the CSV gives when read back
    write_mat_from_csv(tmp_path / "from-csv.mat", streamed.folder / "log.csv")
    assert (tmp_path / "from-csv.mat").read_bytes() == (streamed.folder / "log.mat").read_bytes()


def test_a_streamed_safe_stop_keeps_every_tick_and_names_the_last_one(tmp_path, monkeypatch):
    # the open-loop default drives the piston out: the stroke limit stops it on a known tick
    request = dict(profile="3sd-t", ctrl="open-loop", duration=30.0, set=[("loop.stroke_margin", "3 mm")])
    monkeypatch.setattr(logfile, "streams", lambda log_path, n_ticks: log_path is not None and n_ticks > 100)
    streamed = _run(tmp_path / "streamed", **request)
    monkeypatch.setattr(logfile, "streams", lambda log_path, n_ticks: False)
    whole = _run(tmp_path / "whole", **request)
    assert isinstance(streamed.result.recorder, logfile.StreamedLog)
    assert streamed.result.stop_reason == whole.result.stop_reason and "outside the stroke limits" in whole.result.stop_reason
    assert streamed.result.ticks == whole.result.ticks < 30000
    assert (streamed.folder / "log.csv").read_bytes() == (whole.folder / "log.csv").read_bytes()
    assert streamed.result.recorder.latest("y") == whole.result.recorder.latest("y")


@pytest.mark.parametrize("n", [1, 7, 8, 9, 127, 128, 129, 1000, 65536, 65537, 131080, 400_003, 1_234_567])
def test_the_mean_square_replays_numpys_summation(tmp_path, n):
    rng = np.random.default_rng(n)
    e = rng.standard_normal(n) * 10.0 ** rng.uniform(-7, 1, n)  # many magnitudes: the order of sums shows
    e[rng.random(n) < 0.01] = np.nan
    accumulated = logfile.MeanSquare(tmp_path)
    for part in np.array_split(e, max(1, n // 4999)):
        accumulated.add(part)
    finite = np.isfinite(e)
    want = float(np.mean(e[finite] ** 2)) if finite.any() else math.nan
    got = accumulated.mean()
    assert got == want or (math.isnan(got) and math.isnan(want))
    assert accumulated.count == int(finite.sum())


@pytest.mark.skipif(not logfile.can_release(), reason="no madvise on this system")
def test_released_pages_are_the_written_ticks_only():
    n = 20_000
    table = logfile.LogTable(n, streamed=True)
    assert table.streamed and table.array.flags.c_contiguous and table.array.flags.writeable
    table.array[:] = 1.0
    table.release(9_000)
    per_page = mmap.PAGESIZE // 8
    for row in (0, 5, len(COLUMNS) - 1):
        values = table.array[row]
        row_start = row * n
        first_kept = ((row_start + 9_000) // per_page) * per_page - row_start  # the page holding tick 9000 stays
        assert (values[first_kept:] == 1.0).all()
        given_back = values[: first_kept][((-row_start) % per_page):]  # whole pages of this row before it
        assert given_back.size > 8000 and (given_back == 0.0).all()
