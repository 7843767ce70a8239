"""A tuning's batches share what the gains do not change (pneumo_cli/fast/batch.py:PreparedCache):
each case is prepared once for the whole search and each gain set's controller is built once,
and the outcomes stay those of a fresh plain run."""

from __future__ import annotations

import pytest

pytest.importorskip("numba")

from pneumo_cli import session  # noqa: E402
from pneumo_cli.batch import RunSpec, SerialExecutor, run_batch, run_spec  # noqa: E402
from pneumo_cli.fast.batch import PreparedCache  # noqa: E402

CASES = (("sine-2hz", (("load.moving_mass", "2.3 kg"),), ()),   # a plant-only payload: the controller keeps its model
         ("step-20mm", (), ()),
         ("sine-2hz", (), (("load.moving_mass", "2.3 kg"),)))    # a known payload: the controller's model changes too


def candidate(k1: float, tag: str) -> list[RunSpec]:
    return [RunSpec(key=f"{tag}:{i}", ctrl="backstepping", traj=traj, gains="simulation", duration=0.6,
                    plant=plant, set=known, gain=(("k1", k1),))
            for i, (traj, plant, known) in enumerate(CASES)]


def test_a_kept_cache_prepares_each_case_once_and_changes_no_outcome(monkeypatch):
    prepared_calls = []
    real_prepare = session.prepare

    def counting(request):
        prepared_calls.append(request.traj)
        return real_prepare(request)

    monkeypatch.setattr(session, "prepare", counting)
    cache = PreparedCache()
    first = run_batch(candidate(40.0, "a"), SerialExecutor(), cache=cache)
    after_first = len(prepared_calls)
    second = run_batch(candidate(90.0, "b"), SerialExecutor(), cache=cache)
    third = run_batch(candidate(40.0, "c"), SerialExecutor(), cache=cache)

    assert after_first == len(CASES) and len(prepared_calls) == after_first  # later batches load no profile
    assert len(cache.bases) == len(CASES)
    # one controller per gain set and controller model: the plant-only payload and the other
    # trajectory share it, the known payload (a different model) has its own
    assert len(cache.controllers) == 2 * 2
    assert all(o.metrics["path"] == "compiled-batch" for o in first + second + third)
    assert [o.metrics["rmse_mm"] for o in third] == [o.metrics["rmse_mm"] for o in first]
    assert [o.metrics["rmse_mm"] for o in first] != [o.metrics["rmse_mm"] for o in second]

    monkeypatch.setenv("PNEUMO_FAST", "0")
    for outcome, spec in zip(first + second, candidate(40.0, "a") + candidate(90.0, "b")):
        plain = run_spec(spec)
        assert plain.metrics["path"] == "python"
        assert (outcome.status, outcome.reason) == (plain.status, plain.reason), spec.key
        for key in ("rmse_mm", "max_error_mm", "sse_mm", "ticks", "stop_reason", "gain_set"):
            assert outcome.metrics[key] == plain.metrics[key], (spec.key, key)


def test_the_known_payload_reaches_the_controller_and_the_plant_only_one_does_not():
    cache = PreparedCache()
    outcomes = run_batch(candidate(60.0, "x"), SerialExecutor(), cache=cache)
    plant_only, known = outcomes[0], outcomes[2]
    assert plant_only.metrics["rmse_mm"] != known.metrics["rmse_mm"]
    masses = {key.set: controller.mass for key, (_choice, controller) in cache.controllers.items()}
    assert masses[()] != masses[(("load.moving_mass", "2.3 kg"),)]


def test_noisy_sensors_give_every_candidate_the_noise_a_fresh_run_draws(monkeypatch):
    """--sensors full: the base's noise, drawn once from the profile's seed, is what a fresh
    prepare of each candidate draws; a seed of its own gives a base of its own."""
    def spec(key, k1, seed=None):
        return RunSpec(key=key, ctrl="backstepping", traj="step-20mm", gains="simulation", duration=0.5,
                       sensors="full", seed=seed, gain=(("k1", k1),))

    cache = PreparedCache()
    specs = [spec("a", 50.0), spec("b", 80.0), spec("c", 50.0, seed=5)]
    later = [spec("d", 80.0), spec("e", 65.0)]
    cached = run_batch(specs, SerialExecutor(), cache=cache) + run_batch(later, SerialExecutor(), cache=cache)
    assert len(cache.bases) == 2 and all(o.metrics["path"] == "compiled-batch" for o in cached)
    monkeypatch.setenv("PNEUMO_FAST", "0")
    for outcome, one in zip(cached, specs + later):
        plain = run_spec(one)
        assert outcome.metrics["rmse_mm"] == plain.metrics["rmse_mm"], one.key
    assert cached[0].metrics["rmse_mm"] != cached[2].metrics["rmse_mm"]  # another seed, other noise
