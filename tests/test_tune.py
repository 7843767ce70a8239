"""`pneumo tune gains` and :mod:`pneumo_cli.tune`: on a short case (backstepping, step-20mm cut to
1.5 s, sensors=observer) with small budgets, so the file runs in well under a minute on 2 cores."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pneumo_cli import tune
from pneumo_cli.cli.tune_cmd import app
from pneumo_cli.errors import PneumoError
from pneumo_cli.session import RunRequest, simulate

CTRL, TRAJ, DURATION = "backstepping", "step-20mm", 1.5
SIMULATION = {"k1": 60.0, "k2": 70.0, "k3": 500.0, "k4": 500.0}      # 4.4.2
HALVED = {k: v / 2 for k, v in SIMULATION.items()}                   # a deliberately poor start
OSCILLATING = {"k1": 300.0, "k2": 300.0, "k3": 500.0, "k4": 500.0}  # position loop far too fast
COMMON = dict(profile="3sd-t", ctrl=CTRL, trajectories=[TRAJ], start_gain_set="simulation", sensors="observer", duration=DURATION)


def _history(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def halved(tmp_path_factory):
    """Tuned from the halved gains, written into a profile copy."""
    root = tmp_path_factory.mktemp("tune-halved")
    written = root / "profile" / "3sd-t-tuned.yaml"
    result = tune.tune_gains(**COMMON, start_gains=HALVED, budget=30, seed=0, workers=2,
                             out=root / "out", save_name="auto", write_path=written)
    return result, written


def test_tuning_from_a_poor_start_lowers_the_cost(halved):
    result, _ = halved
    assert result.start.gains == HALVED
    assert not result.start.penalised and not result.best.penalised
    assert result.tuned_cost < 0.8 * result.start_cost          # a real improvement, not noise
    assert result.improved and result.best.index > 0
    assert result.evaluations == 30 and result.stopped == "budget"
    # Every tuned gain within its search range (default: start ÷/× 10, inside the Gains model's limits).
    for name, value in result.tuned_gains.items():
        r = result.ranges[name]
        assert r["lo"] <= value <= r["hi"] and r["scale"] == "log"
    # The history holds every evaluated point with its per-run RMSE; the best row is the result.
    rows = _history(result.history_path)
    assert len(rows) == result.evaluations
    assert [int(r["eval"]) for r in rows] == list(range(result.evaluations))
    best = min(rows, key=lambda r: float(r["cost_mm"]))
    assert float(best["cost_mm"]) == result.tuned_cost
    assert {k: float(best[k]) for k in SIMULATION} == result.tuned_gains
    assert float(best[f"rmse_mm[{TRAJ}]"]) == result.best.cases[0].rmse_mm
    # The kept run folders repeat the same numbers; tune.json holds the result.
    assert [c.rmse_mm for c in result.tuned_runs] == [c.rmse_mm for c in result.best.cases]
    saved = json.loads((Path(result.folder) / "tune.json").read_text())
    assert saved["tuned_gains"] == result.tuned_gains and saved["tuned_cost_mm"] == result.tuned_cost


def test_the_written_profile_loads_and_reproduces_the_tuned_rmse(halved, tmp_path):
    result, written = halved
    assert result.profile_path == str(written) and result.saved_as == "auto"
    outcome = simulate(RunRequest(profile=str(written), ctrl=CTRL, traj=TRAJ, gains="auto", duration=DURATION,
                                  sensors="observer", out=tmp_path / "repeat", plots=False))
    assert outcome.prepared.choice.gain_set == "auto"
    assert outcome.prepared.choice.gains_dump == result.tuned_gains
    assert outcome.metrics["rmse_mm"] == pytest.approx(result.tuned_cost, rel=1e-12)
    # The copy keeps the other gain sets and the profile's default set.
    text = written.read_text()
    assert "simulation:" in text and "gain_set: experiment" in text


def test_deterministic_for_a_fixed_seed_and_never_worse_than_the_start(tmp_path):
    runs = [tune.tune_gains(**COMMON, budget=12, seed=3, workers=w, out=tmp_path / f"w{w}") for w in (1, 2)]
    a, b = runs
    assert [(e.gains, e.cost) for e in a.history] == [(e.gains, e.cost) for e in b.history]
    assert a.tuned_gains == b.tuned_gains and a.tuned_cost == b.tuned_cost
    assert a.start.gains == SIMULATION
    assert a.tuned_cost <= a.start_cost


def test_a_point_known_to_oscillate_gets_the_penalty():
    plan = tune.plan_tuning(**COMMON, workers=1)
    with tune.Evaluator(plan) as ev:
        bad, good = ev.evaluate_many([OSCILLATING, SIMULATION])
    assert bad.penalised and bad.cases[0].status == "oscillating/diverged"
    assert bad.cost >= tune.PENALTY_MM
    assert not good.penalised and good.cost == pytest.approx(good.cases[0].rmse_mm) and good.cost < 1.0


def test_a_destabilising_bound_region_is_penalised_and_never_chosen(tmp_path):
    # Position gains bounded into the unstable region, pressure gains fixed: every candidate the
    # search proposes oscillates; the result keeps the (stable) start set and says so.
    result = tune.tune_gains(**COMMON, bounds=["k1=200:400", "k2=200:400", "k3=500:500", "k4=500:500"],
                             budget=8, seed=0, workers=2, out=tmp_path / "out")
    searched = result.history[1:]
    assert searched and all(e.penalised and e.cost >= tune.PENALTY_MM for e in searched)
    assert all(200 <= e.gains["k1"] <= 400 and e.gains["k3"] == 500 for e in searched)
    assert result.best.index == 0 and result.tuned_gains == SIMULATION and not result.improved
    assert any("beat the start" in n for n in result.notes)
    assert all(r["penalised"] == "1" for r in _history(result.history_path)[1:])


# ---------------------------------------------------------------------------------------------
# Bad input: one line, exit 1, nothing written.

BAD_BOUNDS = [
    ("k1=10-200", "expected K=LO:HI"),
    ("k1", "expected K=LO:HI"),
    ("k9=1:2", "unknown gain 'k9'"),
    ("k1=0:100", "greater than 0"),
    ("k1=-5:100", "greater than 0"),
    ("k1=200:10", "LO must not exceed HI"),
    ("k1=10 V:200", "unit 'V'"),
]


@pytest.mark.parametrize("bound,message", BAD_BOUNDS, ids=[b for b, _ in BAD_BOUNDS])
def test_bad_bounds_are_one_line_errors(bound, message, tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["gains", "--ctrl", CTRL, "-t", TRAJ, "--duration", "1.5", "--bound", bound,
                                      "--out", str(out), "--budget", "3"])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], result.stderr
    assert result.stdout == ""
    assert not out.exists()
    with pytest.raises(PneumoError, match=message.replace("(", r"\(")):
        tune.plan_tuning(**COMMON, bounds=[bound])


@pytest.mark.parametrize("args,message", [
    (["--gain", "k9=3"], "unknown key"),
    (["--payload", "-1"], "positive mass"),
    (["--payload", "2 s"], "unit 's'"),
    (["--workers", "3"], "--workers 3"),
    (["--budget", "0"], "--budget 0"),
    (["--objective", "median"], "--objective median"),
    (["--save", "simulation"], "already has a gain set 'simulation'"),
    (["--save", "x", "--write", "{tmp}/out.txt"], "must be a .yaml"),
    (["--ctrl", "open-loop"], "no tracking error"),
    (["--bound", "k1=10:20", "--bound", "k1=30:40"], "bounded twice"),
], ids=lambda v: v if isinstance(v, str) else " ".join(v))
def test_other_bad_input_is_a_one_line_error(args, message, tmp_path):
    out = tmp_path / "out"
    base = ["gains", "--ctrl", CTRL, "-t", TRAJ, "--duration", "1.5", "--out", str(out), "--budget", "3"]
    result = CliRunner().invoke(app, base + [a.replace("{tmp}", str(tmp_path)) for a in args])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not out.exists() and not (tmp_path / "out.txt").exists()


def test_cli_tunes_robustly_over_payloads_and_writes_json(tmp_path):
    written = tmp_path / "robust.yaml"
    result = CliRunner().invoke(app, [
        "gains", "--ctrl", CTRL, "-t", TRAJ, "--gains", "simulation", "--duration", "1.5", "--sensors", "observer",
        "--payload", "1.106", "--payload", "1532 g", "--objective", "max", "--budget", "6", "--seed", "1",
        "--out", str(tmp_path / "out"), "--no-plots", "--json", "--save", "robust", "--write", str(written),
    ])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["cases"] == [f"{TRAJ}@1.106kg", f"{TRAJ}@1.532kg"]
    assert set(data["start_rmse_mm"]) == set(data["cases"])
    assert data["tuned_cost_mm"] <= data["start_cost_mm"]
    assert data["tuned_cost_mm"] == pytest.approx(max(data["tuned_rmse_mm"].values()))
    assert data["evaluations"] <= 6 and data["simulations"] == 2 * data["evaluations"] + 4
    assert data["profile_path"] == str(written) and written.is_file()
    rows = _history(data["history"])
    assert len(rows) == data["evaluations"] and f"rmse_mm[{TRAJ}@1.106kg]" in rows[0]


def test_cli_prints_the_comparison_table(tmp_path):
    result = CliRunner().invoke(app, [
        "gains", "--ctrl", CTRL, "-t", TRAJ, "--gains", "simulation", "--duration", "1.5", "--sensors", "observer",
        "--budget", "4", "--workers", "1", "--out", str(tmp_path / "out"), "--no-plots",
    ], env={"COLUMNS": "160"})
    assert result.exit_code == 0, result.output
    text = result.stdout
    for word in ("gain", "start (simulation)", "tuned", "k1", "k4", TRAJ, "cost", "history.csv"):
        assert word in text, text
    assert math.isfinite(json.loads((tmp_path / "out" / "tune.json").read_text())["tuned_cost_mm"])
