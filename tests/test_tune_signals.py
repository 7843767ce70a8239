"""Ctrl-C and SIGTERM in the middle of `pneumo tune gains`, as a user sends them: the run stops
within seconds with exit 130 / 143, no worker process outlives it, the best so far is written,
and ``--resume`` continues from the checkpoint."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ARGS = ["tune", "gains", "--plant", "model", "--ctrl", "backstepping", "-t", "step-20mm", "--gains", "simulation", "--sensors", "observer",
        "--duration", "1.5", "--workers", "2", "--no-plots", "--save", "best"]


def _rows(path: Path) -> int:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return max(0, sum(1 for _ in csv.reader(fh)) - 1)
    except OSError:
        return 0


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found.update(int(x) for x in text)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads worker processes from /proc (Linux)")
@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["ctrl-c", "sigterm"])
def test_a_signal_mid_run_stops_fast_keeps_the_best_and_leaves_no_worker(signum, code, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "pneumo_cli", *ARGS, "--budget", "400", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while _rows(out / "history.csv") < 4:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the tuning run made no progress"
            time.sleep(0.05)
        workers = _children(proc.pid)
        assert len(workers) >= 2
        began = time.monotonic()
        if signum == signal.SIGINT:
            os.killpg(proc.pid, signal.SIGINT)    # a terminal's Ctrl-C reaches the whole process group
        else:
            proc.send_signal(signal.SIGTERM)      # `kill PID`
        stdout, stderr = proc.communicate(timeout=30)
        elapsed = time.monotonic() - began
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == code, stderr
    assert elapsed < 5.0, f"took {elapsed:.1f} s to stop"
    gone = time.monotonic() + 3.0
    while any(_alive(p) for p in workers) and time.monotonic() < gone:
        time.sleep(0.05)
    assert not any(_alive(p) for p in workers), "a worker process outlived the run"
    assert "Traceback" not in stderr
    data = json.loads((out / "tune.json").read_text())
    assert data["stopped"].startswith("interrupted" if signum == signal.SIGINT else "terminated")
    assert data["evaluations"] >= 4 and data["tuned_cost_mm"] <= data["start_cost_mm"]
    assert (out / "3sd-t-best.yaml").is_file() and "--resume" in stderr

    # --resume continues from the checkpoint: the finished runs are not simulated again.
    done = data["evaluations"]
    resumed = subprocess.run([sys.executable, "-m", "pneumo_cli", *ARGS[:-2], "--budget", str(done + 2), "--out", str(out),
                              "--resume", "--json"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    again = json.loads(resumed.stdout)
    assert again["resumed_runs"] >= done and again["evaluations"] == done + 2
    assert again["stopped"] == "budget"
    assert [e for e in again["start_gains"]] == list(data["start_gains"])
