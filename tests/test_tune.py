"""`pneumo tune gains` and :mod:`pneumo_cli.tune`: on short cases (backstepping, step-20mm cut to
1.5 s, sensors=observer) with small budgets, so the file runs in about a minute on 2 cores."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pneumo_cli import tune
from pneumo_cli.batch import SerialExecutor
from pneumo_cli.cli.tune_cmd import app
from pneumo_cli.errors import PneumoError
from pneumo_cli.session import RunRequest, simulate

CTRL, TRAJ, DURATION = "backstepping", "step-20mm", 1.5
SIMULATION = {"k1": 60.0, "k2": 70.0, "k3": 500.0, "k4": 500.0}      # 4.4.2
HALVED = {k: v / 2 for k, v in SIMULATION.items()}                   # a deliberately poor start
OSCILLATING = {"k1": 300.0, "k2": 300.0, "k3": 500.0, "k4": 500.0}  # position loop far too fast
COMMON = dict(profile="3sd-t", ctrl=CTRL, trajectories=[TRAJ], start_gain_set="simulation", sensors="observer", duration=DURATION,
              plant="model")  # the machinery on the model; the twin default: test_tune_twin.py


def request(**kw) -> tune.TuneRequest:
    return tune.TuneRequest(**{**COMMON, **kw})


def _history(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def halved(tmp_path_factory):
    """Tuned from the halved gains on two worker processes, written as an overlay profile."""
    root = tmp_path_factory.mktemp("tune-halved")
    written = root / "profile" / "3sd-t-tuned.yaml"
    result = tune.tune_gains(request(start_gains=HALVED, budget=16, seed=0, executor="local:2",
                                     out=root / "out", save_name="auto", write_path=written))
    return result, written


def test_tuning_from_a_poor_start_lowers_the_cost(halved):
    result, _ = halved
    assert result.start.gains == HALVED and result.workers == 2
    assert not result.start.penalised and not result.best.penalised
    assert result.tuned_cost < 0.8 * result.start_cost          # a real improvement, not noise
    assert result.improved and result.best.index > 0
    assert result.evaluations == 16 and result.stopped == "budget" and result.signal is None
    for name, value in result.tuned_gains.items():
        r = result.ranges[name]
        assert r["lo"] <= value <= r["hi"] and r["scale"] == "log"
    # The history holds every evaluated point with its per-run RMSE; the best row is the result.
    rows = _history(result.history_path)
    assert [int(r["eval"]) for r in rows] == list(range(result.evaluations))
    best = min(rows, key=lambda r: float(r["cost_mm"]))
    assert float(best["cost_mm"]) == result.tuned_cost
    assert {k: float(best[k]) for k in SIMULATION} == result.tuned_gains
    assert float(best[f"rmse_mm[{TRAJ}]"]) == result.best.cases[0].rmse_mm
    # The kept run folders repeat the same numbers; tune.json and cases.csv hold the result.
    assert [c.rmse_mm for c in result.tuned_runs] == [c.rmse_mm for c in result.best.cases]
    folder = Path(result.folder)
    saved = json.loads((folder / "tune.json").read_text())
    assert saved["tuned_gains"] == result.tuned_gains and saved["tuned_cost_mm"] == result.tuned_cost
    cases = list(csv.DictReader(open(folder / "cases.csv", encoding="utf-8")))
    assert [c["case"] for c in cases] == [TRAJ]
    assert float(cases[0]["tuned_rmse_mm"]) == pytest.approx(result.best.cases[0].rmse_mm, rel=1e-5)
    assert float(cases[0]["rmse_change_percent"]) < -20
    # The convergence plot and the start-vs-tuned overlay of the worst case, as SVG: one mark a
    # candidate and the best so far falling to the tuned cost; the two runs over the reference.
    import xml.etree.ElementTree as ET

    svg = "{http://www.w3.org/2000/svg}"
    convergence = ET.parse(folder / "convergence.svg").getroot()
    marks = [e for e in convergence.iter() if e.get("class") == "trace" and e.get("data-label") != "best so far"]
    assert len(marks) == len(result.history)
    best = [e for e in convergence.iter(f"{svg}polyline") if e.get("data-label") == "best so far"]
    heights = [float(v) for v in " ".join(line.get("points") for line in best).split()][1::2]
    assert heights == sorted(heights)  # SVG y grows downwards: the best so far never rises
    overlay = ET.parse(folder / "worst-case.svg").getroot()
    labels = {e.get("data-label") for e in overlay.iter(f"{svg}polyline")}
    assert {"desired", "start", "tuned"} <= {label.split(" (")[0] for label in labels}


def test_the_overlay_profile_extends_the_base_and_reproduces_the_tuned_rmse(halved, tmp_path):
    result, written = halved
    assert result.profile_path == str(written) and result.saved_as == "auto"
    text = written.read_text()
    assert "extends: 3sd-t" in text and "1/s" in text       # a small overlay, in the base's units
    assert "cylinder" not in text and "simulation:" not in text
    outcome = simulate(RunRequest(profile=str(written), ctrl=CTRL, traj=TRAJ, gains="auto", duration=DURATION,
                                  sensors="observer", out=tmp_path / "repeat", plots=False))
    assert outcome.prepared.choice.gain_set == "auto"
    assert outcome.prepared.choice.gains_dump == result.tuned_gains
    assert outcome.metrics["rmse_mm"] == pytest.approx(result.tuned_cost, rel=1e-12)
    # The base's other gain sets are still reachable through the overlay.
    again = simulate(RunRequest(profile=str(written), ctrl=CTRL, traj=TRAJ, gains="simulation", duration=DURATION,
                                sensors="observer", out=tmp_path / "base", plots=False))
    assert again.prepared.choice.gains_dump == SIMULATION


@pytest.mark.slow
@pytest.mark.parametrize("method", ["nelder-mead", "cma"])
def test_deterministic_for_a_seed_whatever_the_executor(method, tmp_path):
    runs = [tune.tune_gains(request(budget=8, seed=3, method=method, duration=1.0, executor=e, out=tmp_path / e.replace(":", "-")))
            for e in ("serial", "local:2")]
    a, b = runs
    assert [(e.gains, e.cost) for e in a.history] == [(e.gains, e.cost) for e in b.history]
    assert a.tuned_gains == b.tuned_gains and a.start.gains == SIMULATION
    assert a.tuned_cost <= a.start_cost
    assert len({tuple(e.gains.values()) for e in a.history}) == a.evaluations == 8


def test_payload_is_plant_only_and_known_payload_is_not(tmp_path):
    """--payload changes the plant only (the controller keeps the profile's mass), as an independent
    `pneumo sim --set backend.sim.plant.load.moving_mass=…` run does; --known-payload changes both."""
    plan = tune.plan_tuning(request(payloads=["1106 g"], known_payloads=[1.106]))
    plant_only, known = plan.cases
    assert plant_only.key == f"{TRAJ}@1.106kg" and known.key == f"{TRAJ}@known-1.106kg"
    with tune.Evaluator(plan, SerialExecutor()) as ev:
        (evaluation,) = ev.evaluate_many([SIMULATION])
    by_plant = simulate(RunRequest(profile="3sd-t", ctrl=CTRL, traj=TRAJ, gains="simulation", duration=DURATION,
                                   sensors="observer", set=[("backend.sim.plant.load.moving_mass", "1.106 kg")],
                                   out=tmp_path / "plant", plots=False))
    assert by_plant.prepared.controller.__class__.__name__  # built from the profile's model
    assert by_plant.prepared.system.load.moving_mass_kg != pytest.approx(1.106)
    by_both = simulate(RunRequest(profile="3sd-t", ctrl=CTRL, traj=TRAJ, gains="simulation", duration=DURATION,
                                  sensors="observer", set=[("load.moving_mass", 1.106)], out=tmp_path / "both", plots=False))
    assert evaluation.cases[0].rmse_mm == by_plant.metrics["rmse_mm"]
    assert evaluation.cases[1].rmse_mm == by_both.metrics["rmse_mm"]
    assert evaluation.cases[0].rmse_mm != evaluation.cases[1].rmse_mm


def test_vary_makes_every_combination_of_plant_variants():
    plan = tune.plan_tuning(request(payloads=[1.106, 2.326], vary=["load.orientation=horizontal,vertical"]))
    assert [c.key for c in plan.cases] == [
        f"{TRAJ}@1.106kg,orientation=horizontal", f"{TRAJ}@1.106kg,orientation=vertical",
        f"{TRAJ}@2.326kg,orientation=horizontal", f"{TRAJ}@2.326kg,orientation=vertical",
    ]
    assert plan.cases[1].variant.plant == (("load.moving_mass", 1.106), ("load.orientation", "vertical"))
    assert all(c.variant.known == () for c in plan.cases)


# ---------------------------------------------------------------------------------------------
# The objective: graded, no plateaus


def _unstable(completed=1.0, max_error=5.0, key="c"):
    return tune.CaseScore(key, "oscillating/diverged", "", rmse_mm=1.0, max_error_mm=max_error, completed=completed)


def test_the_penalty_grows_with_the_distance_from_the_criterion():
    bound = 2.5
    by_error = [tune.case_cost(_unstable(max_error=e), bound) for e in (2.6, 3.0, 10.0, 100.0, 1e4)]
    by_stop = [tune.case_cost(_unstable(completed=f), bound) for f in (1.0, 0.9, 0.5, 0.1, 0.0)]
    for series in (by_error, by_stop):
        assert all(a < b for a, b in zip(series, series[1:]))        # strictly graded: no plateau
        assert all(tune.PENALTY_MM <= c < 1.5 * tune.PENALTY_MM for c in series)
    ok = tune.CaseScore("c", "ok", "", rmse_mm=0.05, max_error_mm=0.2)
    assert tune.case_cost(ok, bound) == 0.05
    assert tune.case_cost(ok, bound, max_error_weight=0.5) == pytest.approx(0.15)
    # One more unstable case always costs more than any stable set of cases can.
    bounds = [bound, bound]
    one_bad, _ = tune.total_cost([ok, _unstable(max_error=1e9, key="d")], bounds)
    two_bad, _ = tune.total_cost([_unstable(max_error=2.6, key="c"), _unstable(max_error=2.6, key="d")], bounds)
    stable_worst, _ = tune.total_cost([tune.CaseScore("c", "ok", "", rmse_mm=25.4), tune.CaseScore("d", "ok", "", rmse_mm=25.4)], bounds)
    assert stable_worst < tune.PENALTY_MM <= one_bad < 2 * tune.PENALTY_MM <= two_bad
    # The ratio objectives weigh each case relative to its start value.
    small, big = tune.CaseScore("c", "ok", "", rmse_mm=0.002), tune.CaseScore("d", "ok", "", rmse_mm=0.05)
    assert tune.total_cost([small, big], bounds, "mean-ratio", scales=[0.004, 0.05]) == (pytest.approx(0.75), False)
    assert tune.total_cost([small, big], bounds, "max-ratio", scales=[0.004, 0.05]) == (pytest.approx(1.0), False)
    assert tune.total_cost([small, big], bounds, "mean") == (pytest.approx(0.026), False)
    # An excluded (infeasible) case leaves the cost.
    assert tune.total_cost([ok, _unstable(key="d")], bounds, excluded=["d"]) == (0.05, False)


def test_oscillating_points_are_penalised_by_how_far_they_oscillate():
    plan = tune.plan_tuning(request(executor="serial"))
    worse = {**OSCILLATING, "k1": 600.0, "k2": 600.0}
    with tune.Evaluator(plan, SerialExecutor()) as ev:
        good, bad, worst = ev.evaluate_many([SIMULATION, OSCILLATING, worse])
    assert not good.penalised and good.cost == pytest.approx(good.cases[0].rmse_mm) and good.cost < 1.0
    assert bad.penalised and worst.penalised
    assert bad.cases[0].status == worst.cases[0].status == "oscillating/diverged"
    assert tune.PENALTY_MM < bad.cost < worst.cost < 1.5 * tune.PENALTY_MM


@pytest.fixture
def infeasible_traj(tmp_path):
    """A 7.5 mm sine at 8 Hz: far beyond what the valves can follow (Table 5.4.2 lost 4 Hz already)."""
    path = tmp_path / "sine-8hz-big.yaml"
    path.write_text("name: sine-8hz-big\nkind: sine\ncentre: 12.7 mm\namplitude: 7.5 mm\nfrequency: 8 Hz\nduration: 1.5 s\n")
    return str(path)


@pytest.mark.slow
def test_an_infeasible_case_is_named_while_the_others_are_still_optimised(infeasible_traj, tmp_path):
    result = tune.tune_gains(request(trajectories=[TRAJ, infeasible_traj], start_gains=HALVED, budget=26, seed=0,
                                     executor="local:2", out=tmp_path / "out"))
    assert result.infeasible == ["sine-8hz-big"]
    assert any("no stable gains within the bounds for sine-8hz-big" in n for n in result.notes)
    step = [c for c in result.best.cases if c.key == TRAJ][0]
    step_start = [c for c in result.start.cases if c.key == TRAJ][0]
    assert step.ok and step.rmse_mm < 0.8 * step_start.rmse_mm       # the feasible case improved ≥ 20 %
    # Its penalty was graded, candidate by candidate (no frozen plateau while it still counted).
    bound = 0.25 * 7.5
    penalties = [tune.case_cost(e.cases[1], bound) for e in result.history]
    assert all(tune.PENALTY_MM < p < 1.5 * tune.PENALTY_MM for p in penalties)
    assert len(set(penalties)) > 0.8 * len(penalties)
    # After the probe the infeasible case is out of the cost: the best cost is the step's RMSE.
    assert result.tuned_cost == pytest.approx(step.rmse_mm)


# ---------------------------------------------------------------------------------------------
# Checkpoint and resume


@pytest.mark.slow
def test_resume_continues_a_stopped_run_to_the_same_result(tmp_path):
    whole = tune.tune_gains(request(start_gains=HALVED, budget=10, seed=1, executor="serial", out=tmp_path / "whole"))
    part = tune.tune_gains(request(start_gains=HALVED, budget=6, seed=1, executor="serial", out=tmp_path / "part"))
    assert part.evaluations == 6
    resumed = tune.tune_gains(request(start_gains=HALVED, budget=10, seed=1, executor="serial", out=tmp_path / "part", resume=True))
    assert resumed.resumed_runs == 6 and resumed.simulations == 4 + 2      # 4 new candidates + start/tuned runs
    assert [(e.gains, e.cost) for e in resumed.history] == [(e.gains, e.cost) for e in whole.history]
    assert resumed.tuned_gains == whole.tuned_gains
    # A checkpoint of another request is refused; so is a second run into the same folder.
    with pytest.raises(PneumoError, match="different tuning run .*seed"):
        tune.tune_gains(request(start_gains=HALVED, budget=10, seed=2, executor="serial", out=tmp_path / "part", resume=True))
    with pytest.raises(PneumoError, match="add --resume"):
        tune.tune_gains(request(start_gains=HALVED, budget=10, seed=1, executor="serial", out=tmp_path / "part"))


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
        tune.plan_tuning(request(bounds=[bound]))


@pytest.mark.parametrize("args,message", [
    (["--gain", "k9=3"], "unknown key"),
    (["--payload", "-1"], "--payload -1: must be a positive mass"),
    (["--payload", "2 s"], "unit 's'"),
    (["--payload", "1.1", "--payload", "1100 g"], "given twice"),
    (["--known-payload", "0"], "--known-payload 0: must be a positive mass"),
    (["--vary", "load.orientation"], "expected KEY=V1,V2"),
    (["--vary", "controllers.backstepping.gains.simulation.k1=1,2"], "not a plant value"),
    (["--vary", "load.orientation=sideways"], "--vary load.orientation=sideways"),
    (["--vary", "load.moving_mass=1,2", "--payload", "1"], "varied twice"),
    (["--workers", "0"], "--workers 0"),
    (["--executor", "dask"], "--executor dask"),
    (["--method", "powell"], "--method powell"),
    (["--budget", "0"], "--budget 0"),
    (["--objective", "median"], "--objective median"),
    (["--max-error-weight", "-1"], "--max-error-weight"),
    (["--resume"], "nothing to resume"),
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


def test_cli_tunes_over_plant_payloads_and_writes_json(tmp_path):
    written = tmp_path / "robust.yaml"
    result = CliRunner().invoke(app, [
        "gains", "--plant", "model", "--ctrl", CTRL, "-t", TRAJ, "--gains", "simulation", "--duration", "1.5", "--sensors", "observer",
        "--payload", "1.106", "--payload", "1532 g", "--objective", "max", "--budget", "6", "--seed", "1",
        "--workers", "2", "--out", str(tmp_path / "out"), "--no-plots", "--json", "--save", "robust", "--write", str(written),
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


def test_cli_prints_the_before_after_table_with_units(tmp_path):
    result = CliRunner().invoke(app, [
        "gains", "--plant", "model", "--ctrl", CTRL, "-t", TRAJ, "--gains", "simulation", "--duration", "1.5", "--sensors", "observer",
        "--budget", "4", "--executor", "serial", "--out", str(tmp_path / "out"), "--no-plots",
    ], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    text = result.stdout
    for word in ("gain", "start (simulation)", "tuned", "k1", "k4", TRAJ, "RMSE start (mm)", "max |e| tuned (mm)", "cost", "history.csv"):
        assert word in text, text
    assert math.isfinite(json.loads((tmp_path / "out" / "tune.json").read_text())["tuned_cost_mm"])


def test_vary_changes_the_plant_only_as_an_independent_plant_override_does(tmp_path):
    plan = tune.plan_tuning(request(vary=["valves.model=bipolynomial,ideal"]))
    assert [c.key for c in plan.cases] == [f"{TRAJ}@valves.model=bipolynomial", f"{TRAJ}@valves.model=ideal"]
    with tune.Evaluator(plan, SerialExecutor()) as ev:
        (evaluation,) = ev.evaluate_many([SIMULATION])
    ideal_plant = simulate(RunRequest(profile="3sd-t", ctrl=CTRL, traj=TRAJ, gains="simulation", duration=DURATION,
                                      sensors="observer", set=[("backend.sim.plant.valves.model", "ideal")],
                                      out=tmp_path / "ideal", plots=False))
    assert ideal_plant.prepared.system.valves.model == "bipolynomial"   # the controller's model is unchanged
    assert evaluation.cases[1].rmse_mm == ideal_plant.metrics["rmse_mm"]
    assert evaluation.cases[0].rmse_mm != evaluation.cases[1].rmse_mm
