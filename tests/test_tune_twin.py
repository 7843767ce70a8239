"""Tuning on the rig-grade twin by default, with stability-margin cases that penalise a candidate
which is stable on the twin but not with one more tick of latency and slower valves."""

from __future__ import annotations

import pytest

from pneumo_cli import tune
from pneumo_cli.batch import SerialExecutor
from pneumo_cli.tune.objective import PENALTY_MM, CaseScore, total_cost

BASE = dict(profile="3sd-t", ctrl="backstepping", trajectories=["step-20mm"], start_gain_set="experiment",
            duration=1.2)


def test_the_default_plant_is_the_profiles_twin_with_margin_cases():
    plan = tune.plan_tuning(tune.TuneRequest(**BASE))
    assert plan.request.profile == "3sd-t-rig"
    assert "rig-grade twin" in plan.plant and plan.sensors == "full"
    nominal, margin = plan.cases
    assert not nominal.margin and margin.margin and margin.key == "step-20mm@margin"
    assert dict(margin.variant.known) == {"backend.sim.rig.latency_ticks": 2,
                                          "backend.sim.rig.valve_dynamics.time_constant": pytest.approx(1.5 * 1.912e-3)}
    assert nominal.seed == margin.seed  # the same noise and friction draw
    assert any("stability margin" in note for note in plan.notes)


def test_the_model_stays_available_by_name_and_has_no_margin_cases():
    plan = tune.plan_tuning(tune.TuneRequest(**BASE, plant="model"))
    assert plan.request.profile == "3sd-t" and [c.margin for c in plan.cases] == [False]
    assert "the model" in plan.plant


def test_a_profile_without_a_twin_is_tuned_on_the_model_with_a_note(tmp_path):
    mine = tmp_path / "bench-9.yaml"
    mine.write_text("extends: 3sd-t\nname: bench-9\n", encoding="utf-8")
    plan = tune.plan_tuning(tune.TuneRequest(**{**BASE, "profile": str(mine)}))
    assert plan.request.profile == str(mine)
    assert any("no rig-grade twin" in note for note in plan.notes)


def _score(key, status, rmse):
    return CaseScore(key=key, status=status, reason="", rmse_mm=rmse, max_error_mm=rmse, completed=1.0)


def test_a_stable_margin_case_costs_nothing_and_an_unstable_one_the_penalty():
    bounds = [5.0, 5.0]
    stable = [_score("step", "ok", 0.05), _score("step@margin", "ok", 0.07)]
    cost, penalised = total_cost(stable, bounds, penalty_only={"step@margin"})
    assert cost == pytest.approx(0.05) and not penalised
    shaky = [_score("step", "ok", 0.05), _score("step@margin", "oscillating/diverged", 0.4)]
    cost, penalised = total_cost(shaky, bounds, penalty_only={"step@margin"})
    assert penalised and cost >= PENALTY_MM + 0.05


def test_a_candidate_unstable_only_with_one_more_tick_is_penalised():
    """The thesis's experiment gains on the 3SD-T twin (1 tick of latency, 1.9 ms valves) track the
    1 Hz sine, but limit-cycle with 2 ticks and 2.9 ms valves: the margin case makes the candidate
    unstable, so it pays the penalty although every nominal case is stable."""
    request = tune.TuneRequest(**{**BASE, "trajectories": ["sine-1hz"], "duration": 2.0})
    plan = tune.plan_tuning(request)
    gains = {"k1": 60.0, "k2": 45.0, "k3": 400.0, "k4": 400.0}
    with tune.Evaluator(plan, SerialExecutor()) as ev:
        (evaluation,) = ev.evaluate_many([gains])
    nominal, margin = evaluation.cases
    assert nominal.ok and nominal.rmse_mm < 0.2
    assert margin.key == "sine-1hz@margin" and not margin.ok
    assert evaluation.penalised and evaluation.cost >= PENALTY_MM
    plain = tune.plan_tuning(tune.TuneRequest(**{**BASE, "trajectories": ["sine-1hz"], "duration": 2.0}, margin_latency_ticks=0,
                                              margin_lag_factor=0.0))
    with tune.Evaluator(plain, SerialExecutor()) as ev:
        (without,) = ev.evaluate_many([gains])
    assert not without.penalised and without.cost == pytest.approx(nominal.rmse_mm)
