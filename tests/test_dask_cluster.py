"""A study on a Dask scheduler and workers started as separate processes over TCP (the ``dask
scheduler`` / ``dask worker`` commands): runs in chunks, one worker killed (SIGKILL) mid-study, its
chunk run again by the other with the dead worker's run folders reclaimed, and the rows those of
``local:2``. And a study with a run in ``error`` exits non-zero saying which."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from pneumo_cli.batch import RunSpec  # noqa: E402
from pneumo_cli.batch_dask import chunks  # noqa: E402
from pneumo_cli.study import parse, run_study  # noqa: E402

DASK = str(Path(sys.executable).parent / "dask")


def _wait(condition, what: str, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def cluster(tmp_path):
    """A scheduler and two single-threaded workers without nannies (a killed worker stays dead)."""
    if not os.path.exists(DASK):
        pytest.skip("no dask command next to this Python")
    scheduler_file = tmp_path / "scheduler.json"
    logs = open(tmp_path / "dask.log", "w")
    processes = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                   "--scheduler-file", str(scheduler_file)], stdout=logs, stderr=logs)]
    try:
        address = _wait(lambda: scheduler_file.is_file() and json.loads(scheduler_file.read_text() or "{}").get("address"),
                        "the scheduler")
        for i in range(2):
            processes.append(subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                               "--name", f"w{i}", "--local-directory", str(tmp_path / f"w{i}")],
                                              stdout=logs, stderr=logs))
        with distributed.Client(address, timeout="20s") as client:
            _wait(lambda: len(client.scheduler_info()["workers"]) == 2, "two workers")
        yield address, processes[1:]
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                process.kill()
            process.wait(timeout=30)
        logs.close()


STUDY = {
    "name": "dask-kill", "controllers": ["backstepping"], "gain_sets": ["experiment"], "trajectories": ["sine-1hz"],
    "sensors": ["full"], "duration": 0.6, "run_folders": "all",
    "grid": {"load.moving_mass": {"values": [f"{1.1 + 0.05 * i:.2f} kg" for i in range(24)], "applies": "plant"}},
}


def _comparable(rows):
    return [{k: v for k, v in r.items() if k not in ("seconds", "folder")} for r in rows]


@pytest.mark.slow
def test_a_worker_killed_mid_study_has_its_runs_redone(tmp_path, cluster):
    address, workers = cluster
    definition = parse(STUDY, "dask-kill.yaml")
    seen: list[dict] = []

    def on_row(row):
        seen.append(row)
        if len(seen) == 4 and workers[0].poll() is None:
            workers[0].send_signal(signal.SIGKILL)  # mid-study: the other chunks are under way

    on_dask = run_study(definition, out=tmp_path / "dask", executor=address.replace("tcp://", "dask://"), plots=False,
                        on_row=on_row)
    assert workers[0].poll() is not None, "the worker was killed"
    local = run_study(definition, out=tmp_path / "local", executor="local:2", plots=False)
    assert len(on_dask.rows) == 24 and all(r["status"] == "ok" for r in on_dask.rows), \
        [r["reason"] for r in on_dask.rows if r["status"] != "ok"]
    assert _comparable(on_dask.rows) == _comparable(local.rows)
    assert all((Path(r["folder"]) / "log.csv").is_file() for r in on_dask.rows)


def test_chunks_are_sized_from_the_runs_lengths():
    specs = [RunSpec(key=f"k{i}", duration=10.0 if i < 4 else 1.0) for i in range(44)]  # 40 + 40 simulated s
    groups = chunks(specs, workers=2)
    assert [i for group in groups for i in group] == list(range(44))  # consecutive, each run once
    lengths = [sum(specs[i].duration for i in group) for group in groups]
    assert len(groups) == 8 and max(lengths) <= 15.0 and min(lengths) >= 5.0
    assert chunks(specs[:3], workers=2) == [[0], [1], [2]]  # never more chunks than runs
    assert chunks([], workers=2) == []


def test_a_study_with_a_run_in_error_exits_non_zero_naming_it(tmp_path):
    code = (
        "import sys\n"
        "from pneumo_cli import batch\n"
        "real = batch.run_spec\n"
        "def failing(spec, measure=None):\n"
        "    if 'moving_mass=1.6' in spec.key or '1.6' in str(spec.plant):\n"
        "        return batch.Outcome(spec.key, batch.RunStatus.ERROR, 'RuntimeError: planted', {}, None, 0.0)\n"
        "    return real(spec, measure)\n"
        "batch.run_spec = failing\n"
        "from pneumo_cli.cli.app import main\n"
        "main(sys.argv[1:])\n"
    )
    done = subprocess.run([sys.executable, "-c", code, "study", "--ctrl", "pva", "--traj", "step-20mm", "--duration", "0.2",
                           "--grid-plant", "load.moving_mass=1.2kg,1.6kg", "--executor", "serial", "--run-folders", "all",
                           "--no-plots", "--out", str(tmp_path / "st")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: 1 of 2 runs ended in an error") and "RuntimeError: planted" in lines[0]
    assert "1.6" in lines[0]
