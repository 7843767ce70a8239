"""`pneumo run` as a lab user meets it: real-time pacing on the sim backend, signals, kill -9."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pneumo_cli.recorder import read_csv
from pneumo_cli.session import RunRequest, execute, prepare

RATE = 1000.0


def start_run(tmp_path: Path, duration: float = 6.0, *extra: str) -> tuple[subprocess.Popen, Path]:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pneumo_cli", "run", "--profile", "3sd-t", "--ctrl", "backstepping",
         "--traj", "sine-1hz", "--duration", str(duration), "--out", str(out), "--no-plots",
         # a shared test machine misses ticks: these tests are about signals, so warn (by explicit choice)
         "--set", "loop.missed_ticks.policy=warn", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    return proc, out


def wait_for_ticks(log: Path, seconds: float, timeout: float = 60.0) -> None:
    """Wait until the run has logged ``seconds`` of ticks."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.is_file():
            data = read_csv(log)
            if len(data["t"]) and data["t"][-1] >= seconds:
                return
        time.sleep(0.02)
    raise AssertionError("the run did not get going")


def test_run_paces_in_real_time_on_the_sim_backend(tmp_path):
    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=1.0, realtime=True,
                         plots=False, out=tmp_path / "rt", open_loop_default=False,
                         set=[("loop.missed_ticks.policy", "warn")])  # a shared machine misses ticks
    prepared = prepare(request)
    start = time.perf_counter()
    outcome = execute(prepared, request.out, realtime=True, plots=False)
    wall = time.perf_counter() - start
    m = outcome.metrics
    assert m["realtime"] is True and m["stop_reason"] is None
    assert m["ticks"] + m["missed_ticks"] == 1000
    assert wall >= 0.99  # paced, not as fast as possible (no upper bound: the machine is shared)
    log = read_csv(tmp_path / "rt" / "log.csv")
    assert len(log["t"]) == m["ticks"]
    assert set(log) >= {"read_us", "compute_us", "write_us", "late_us"}


@pytest.mark.parametrize("sig,code,reason", [(signal.SIGINT, 130, "interrupted (Ctrl-C)"), (signal.SIGTERM, 143, "terminated (SIGTERM)")])
def test_signal_drives_the_safe_state_and_keeps_every_tick(tmp_path, sig, code, reason):
    proc, out = start_run(tmp_path)
    wait_for_ticks(out / "log.csv", 0.5)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    # Under load the run may also print throttled warnings and status lines; the error is one line.
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    others = [line for line in stderr.splitlines() if line.strip() and not line.startswith(("error:", "warning:", "status:"))]
    assert len(errors) == 1 and reason in errors[0] and others == [], stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stop_reason"] == reason
    assert metrics["safe_state"] == {"tick": metrics["ticks"], "mode": "vent"}
    log = read_csv(out / "log.csv")
    assert len(log["t"]) == metrics["ticks"], "a stop other than kill -9 loses no tick"
    assert 0.5 <= log["t"][-1] < 6.0


def test_kill_9_leaves_a_readable_log_of_whole_rows(tmp_path):
    """A SIGKILL gives no chance to clean up: what is on disk is a header and whole rows (a cut
    last line is dropped by the reader). How much can be lost is a property of the flush policy,
    tested on a fake clock below, not here against the wall clock."""
    proc, out = start_run(tmp_path)
    log = out / "log.csv"
    wait_for_ticks(log, 0.3)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    data = read_csv(log)
    header = log.read_text().splitlines()[0].split(",")
    assert header[0] == "t" and len(data["t"]) > 0
    assert list(data["t"]) == sorted(data["t"])


def test_the_log_on_disk_is_never_more_than_one_flush_interval_behind(tmp_path):
    """The tick log is flushed every flush_every_s of the loop's timer (here a fake one): at every
    tick, the oldest row not yet on disk was recorded at most one interval (plus one tick) ago, so
    a kill -9 loses at most that much."""
    from pneumo_cli.executor import Budget, run_loop
    from pneumo_cli.recorder import Recorder
    from tests.test_executor import PERIOD, Chain, Ctrl, FakeBackend, Traj

    class Wall:
        now = 0.0

        def timer(self) -> float:
            self.now += 0.37e-3  # a few calls a tick: about a millisecond a tick, not evenly
            return self.now

    wall = Wall()
    path = tmp_path / "log.csv"
    appended_at: list[float] = []
    behind: list[float] = []

    class Watching(Ctrl):
        def step(self, t, ref, est):
            on_disk = len(path.read_text().splitlines()) - 1
            if on_disk < len(appended_at):
                behind.append(wall.now - appended_at[on_disk])
            appended_at.append(wall.now)
            return super().step(t, ref, est)

    recorder = Recorder(path, flush_every=10**6)  # never by count: by time only
    result = run_loop(FakeBackend(), Chain(), Watching(), Traj(), recorder, PERIOD, 600, Budget(1.0), timer=wall.timer,
                      flush_every_s=0.1)
    recorder.close()
    assert result.completed and max(behind) > 0.09  # rows did wait for the interval
    tick_s = 4 * 0.37e-3
    assert max(behind) <= 0.1 + tick_s


def test_stroke_margin_and_pressure_limit_stop_a_simulation_safely(tmp_path):
    """Open loop drives the piston into its stops: with a 1 mm margin that is a safe stop."""
    request = RunRequest(profile="3sd-t", ctrl="open-loop", duration=3.0, plots=False, out=tmp_path / "m",
                         set=[("loop.stroke_margin", "1 mm")])
    outcome = execute(prepare(request), request.out, plots=False)
    reason = outcome.result.stop_reason
    assert reason is not None and "outside the stroke limits [1.000, 24.400] mm" in reason
    assert outcome.metrics["safe_state"]["tick"] == outcome.result.ticks
    log = read_csv(tmp_path / "m" / "log.csv")
    assert len(log["t"]) == outcome.result.ticks and (log["y"][-1] > 0.0244 or log["y"][-1] < 0.001)
    request = RunRequest(profile="3sd-t", ctrl="open-loop", duration=3.0, plots=False, out=tmp_path / "p",
                         set=[("loop.pressure_limit", "0.68 MPaa"), ("initial.pressure_a", "0.69 MPa")])
    outcome = execute(prepare(request), request.out, plots=False)
    assert "pressure above the limit" in outcome.result.stop_reason
    assert outcome.result.ticks == 1 and outcome.metrics["safe_state"] == {"tick": 1, "mode": "vent"}


def test_sim_backend_lets_the_plant_run_through_missed_ticks():
    """A missed tick on the rig still lets time pass under the held command: the simulator does the same."""
    from pneumo_cli.build import build_backend
    from pneumo_cli.interfaces import ValveCommand
    from pneumo_cli.profiles.loader import load_system

    system, _ = load_system("3sd-t")
    backend = build_backend(system, 0.0127)
    backend.open()
    for _ in range(60):  # long enough for the piston to break away and move, not to reach the stop
        backend.write(ValveCommand(5.0, 0.0, 0.0, 5.0))
    y1, t1 = backend.plant.y, backend.plant.time
    assert 0.0127 < y1 < system.cylinder.stroke_m
    backend.skip(3)
    assert backend.plant.time == pytest.approx(t1 + 0.003)
    assert backend.plant.y > y1  # still extending under the held command


def test_live_panel_shows_the_latest_tick():
    from rich.console import Console

    from pneumo_cli.cli.live import panel
    from pneumo_cli.executor import Budget
    from pneumo_cli.recorder import COLUMNS, Recorder

    recorder = Recorder()
    values = {name: 0.0 for name in COLUMNS}
    values.update(t=1.234, y_ref=0.0127, y=0.0125, pa=0.41e6, pb=0.37e6, u1=3.2, u2=1.6, u3=1.6, u4=4.1, compute_us=12.5)
    recorder.append(tuple(values[name] for name in COLUMNS))
    budget = Budget(5e-4)
    budget.overruns = 3
    from pneumo_cli.executor import LoopStats

    stats = LoopStats()
    stats.missed, stats.worst_late_s = 17, 0.0042
    console = Console(record=True, width=100)
    console.print(panel(recorder, budget, 5000, stats))
    text = console.export_text()
    for expected in ("1.234 s", "(1/5000 ticks)", "12.700 /   12.500 mm", "+0.2000 mm", "0.4100 / 0.3700 MPa",
                     "3.20 1.60 1.60 4.10 V", "12.5 µs", "missed ticks", "17  (worst lateness 4.20 ms)"):
        assert expected in text, expected
    assert re.search(r"^\W*overruns\W+3\W*$", text, re.MULTILINE), text  # the overruns row itself, not any "3"


def test_timing_histogram_counts_every_finite_sample():
    import math

    from pneumo_cli.cli.running import histogram

    values = [1.0] * 50 + [10.0] * 30 + [100.0] * 20 + [math.nan]
    text = histogram(values, bins=4)
    counts = [int(line.split()[-1]) for line in text.splitlines()]
    assert sum(counts) == 100 and len(counts) == 4
    assert histogram([]) == "(no samples)"


def test_identical_simulations_with_the_abort_policy_match_under_any_load(tmp_path):
    """A virtual-clock run never acts on the wall-clock budget: a budget no tick can meet, with
    policy abort, still gives a complete run, and two runs give the same log."""
    sets = [("loop.budget_fraction", 1e-6), ("loop.overrun.policy", "abort"), ("loop.overrun.max_consecutive", 1)]
    logs = []
    for name in ("a", "b"):
        request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=0.3, plots=False,
                             out=tmp_path / name, set=sets)
        outcome = execute(prepare(request), request.out, plots=False)
        assert outcome.ok and outcome.metrics["ticks"] == 300 and outcome.metrics["overruns"] > 0
        logs.append(read_csv(tmp_path / name / "log.csv"))
    for column in ("t", "y", "pa", "pb", "u1", "u2", "u3", "u4", "y_true"):
        assert (logs[0][column] == logs[1][column]).all(), column


def test_status_lines_when_stderr_is_not_a_terminal(tmp_path):
    from rich.console import Console

    from pneumo_cli.cli.running import status_lines
    from pneumo_cli.executor import Budget, LoopStats
    from pneumo_cli.recorder import COLUMNS, Recorder

    recorder = Recorder()
    recorder.append(tuple(0.5 if name == "t" else 0.0 for name in COLUMNS))
    stats = LoopStats()
    stats.missed = 3
    console = Console(record=True, width=200, force_terminal=False)
    with status_lines(console, every_s=0.05)(recorder, Budget(5e-4), 1000, stats):
        time.sleep(0.3)
    lines = console.export_text().splitlines()
    assert lines and all(line.startswith("status: t = 0.500 s, 1/1000 ticks, missed 3, overruns 0") for line in lines)


def test_a_real_time_policy_is_granted_or_refused_in_one_line():
    """Either way the run may go on; a refusal names what to grant. Whatever was granted is undone."""
    import os

    from pneumo_cli.profiles.schema import RealtimeProfile
    from pneumo_cli.realtime import realtime_policy

    before_policy, before_cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    with realtime_policy(RealtimeProfile(priority=10, lock_memory=False)) as granted:
        if granted.scheduler == "normal":
            assert any("CAP_SYS_NICE" in r and "rtprio" in r for r in granted.refusals), granted.refusals
        else:
            assert granted.scheduler == "SCHED_FIFO 10" and os.sched_getscheduler(0) == os.SCHED_FIFO
        assert granted.cpu is None or os.sched_getaffinity(0) == {granted.cpu}
        assert all("\n" not in r for r in granted.refusals)
    assert os.sched_getscheduler(0) == before_policy and os.sched_getaffinity(0) == before_cpus
