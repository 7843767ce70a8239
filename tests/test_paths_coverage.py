"""Paths no other test executed, each run the way a user runs it (through the `pneumo` command) and
checked for what it should do: the ramp and hold trajectories in closed loop, the Euler
integrator, `log export --format csv`, `log plot`, the tuner's restarts."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ENV = {**os.environ, "COLUMNS": "120", "NO_COLOR": "1", "TERM": "dumb"}


def pneumo(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pneumo_cli", *map(str, args)], capture_output=True, text=True,
                          env=ENV, cwd=cwd, timeout=300)


def sim_json(out: Path, *args) -> dict:
    result = pneumo("sim", "--json", "--no-plots", "--out", out, *args)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def read_rows(path: Path) -> dict[str, list[float]]:
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    return {name: [float(r[name]) for r in rows] for name in rows[0]}


def test_hold_trajectory_brings_the_piston_to_the_position_and_keeps_it(tmp_path):
    hold = tmp_path / "hold-8mm.yaml"
    hold.write_text("name: hold-8mm\nkind: hold\nposition: 8 mm\nduration: 2 s\n")
    metrics = sim_json(tmp_path / "run", "--ctrl", "backstepping", "--traj", hold, "--set", "initial.position=5 mm")
    assert metrics["trajectory"] == "hold-8mm" and metrics["ticks"] == 2000 and metrics["stop_reason"] is None
    log = read_rows(tmp_path / "run" / "log.csv")
    assert set(log["y_ref"]) == {0.008} and log["y_true"][0] == pytest.approx(0.005)
    assert abs(log["y_true"][-1] - 0.008) < 0.02e-3, "settled on the held position"
    # A hold ends at rest: its steady-state error is defined, and small; the 3 mm start-up is in max |e|.
    assert metrics["sse_mm"] is not None and metrics["sse_mm"] < 0.02
    assert metrics["max_error_mm"] == pytest.approx(3.0, rel=1e-6)


def test_ramp_trajectory_is_tracked_at_its_speed(tmp_path):
    metrics = sim_json(tmp_path / "run", "--ctrl", "inverse-dynamics", "--gains", "simulation", "--traj", "ramp-5mms",
                       "--duration", "2")
    assert metrics["sse_mm"] is None, "a ramp does not end at rest"
    log = read_rows(tmp_path / "run" / "log.csv")
    t, y, ref = log["t"], log["y_true"], log["y_ref"]
    assert all(r == pytest.approx(0.0027 + 0.005 * ti, abs=1e-12) for ti, r in zip(t, ref))
    late = [abs(r - yi) for ti, r, yi in zip(t, ref, y) if ti >= 0.5]
    assert max(late) < 0.02e-3, "after the start-up the piston follows the ramp"
    speed = (y[-1] - y[1000]) / (t[-1] - t[1000])
    assert speed == pytest.approx(0.005, rel=0.01)


def test_euler_integrator_runs_and_agrees_with_heun(tmp_path):
    common = ("--ctrl", "backstepping", "--gains", "simulation", "--traj", "step-20mm", "--duration", "1.5")
    heun = sim_json(tmp_path / "rk2", *common)
    euler = sim_json(tmp_path / "euler", *common, "--set", "backend.sim.integrator=euler")
    profile = (tmp_path / "euler" / "profile.yaml").read_text()
    assert "integrator: euler" in profile
    y_heun = read_rows(tmp_path / "rk2" / "log.csv")["y_true"]
    y_euler = read_rows(tmp_path / "euler" / "log.csv")["y_true"]
    assert y_heun != y_euler, "the Euler path must really have run"
    assert max(abs(a - b) for a, b in zip(y_heun, y_euler)) < 0.05e-3
    assert euler["rmse_mm"] == pytest.approx(heun["rmse_mm"], rel=0.1)


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("log") / "run"
    metrics = sim_json(out, "--ctrl", "backstepping", "--traj", "sine-2hz", "--duration", "0.6")
    return out, metrics


def test_log_export_csv_holds_the_same_ticks(plain_run):
    out, metrics = plain_run
    result = pneumo("log", "export", out, "--format", "csv")
    assert result.returncode == 0, result.stderr
    target = out / "log-export.csv"
    assert str(target) in result.stdout + result.stderr
    exported, original = read_rows(target), read_rows(out / "log.csv")
    assert list(exported) == list(original)
    assert len(exported["t"]) == metrics["ticks"] == 600
    for name in original:
        for a, b in zip(exported[name], original[name]):
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-12), name
    chosen = out / "chosen.csv"
    assert pneumo("log", "export", out, "--format", "csv", "--out", chosen).returncode == 0
    assert read_rows(chosen)["y"] == exported["y"]


def test_log_export_refuses_an_unknown_format_in_one_line(plain_run):
    out, _ = plain_run
    result = pneumo("log", "export", out, "--format", "xlsx")
    assert result.returncode != 0 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "--format" in lines[0] and "xlsx" in lines[0]
    assert not (out / "log-export.xlsx").exists()


def test_log_plot_draws_every_panel(plain_run):
    out, _ = plain_run
    assert not (out / "overview.png").exists()  # the run was made with --no-plots
    result = pneumo("log", "plot", out)
    assert result.returncode == 0, result.stderr
    listed = [Path(line.strip()) for line in result.stdout.splitlines() if line.strip()]
    names = {p.name for p in listed}
    assert names == {"overview.png", "position.png", "error.png", "pressures.png", "valves.png"}
    for path in listed:
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        assert width > 300 and height > 200, path.name


def test_tuner_restarts_until_the_simplex_shrinks_and_reports_a_cost_a_rerun_confirms(tmp_path):
    """One free gain and a budget the search cannot spend: it stops 'converged', which happens only
    after restarts that found nothing better halved the simplex below its minimum size. The tuned
    gains are then simulated again by `pneumo sim` (not by the tuner) and give the reported RMSE."""
    out = tmp_path / "tune"
    result = pneumo("tune", "gains", "--plant", "model", "--ctrl", "backstepping", "-t", "step-20mm", "--gains", "simulation",
                    "--duration", "0.6", "--sensors", "observer", "--bound", "k1=30:200", "--bound", "k2=70:70",
                    "--bound", "k3=500:500", "--bound", "k4=500:500", "--budget", "150", "--seed", "3",
                    "--workers", "1", "--out", out, "--no-plots", "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["stopped"] == "converged" and data["evaluations"] < 150
    with open(out / "history.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    history = {name: [float(r[name]) for r in rows] for name in ("cost_mm", "k1")}
    best = min(range(len(history["cost_mm"])), key=lambda i: history["cost_mm"][i])
    assert data["tuned_cost_mm"] == pytest.approx(history["cost_mm"][best])
    assert data["tuned_gains"]["k1"] == pytest.approx(history["k1"][best])
    assert {k: data["tuned_gains"][k] for k in ("k2", "k3", "k4")} == {"k2": 70.0, "k3": 500.0, "k4": 500.0}
    assert 30.0 <= data["tuned_gains"]["k1"] <= 200.0
    assert data["tuned_cost_mm"] < data["start_cost_mm"]
    gains = [f"{k}={v!r}" for k, v in data["tuned_gains"].items()]
    rerun = sim_json(tmp_path / "rerun", "--ctrl", "backstepping", "--gains", "simulation", "--traj", "step-20mm",
                     "--duration", "0.6", "--sensors", "observer", *[x for g in gains for x in ("--gain", g)])
    assert rerun["rmse_mm"] == pytest.approx(data["tuned_rmse_mm"]["step-20mm"], rel=1e-9)
