"""The rig-grade twin's plant-only effects (pneumo_cli/rig.py), each tested as physics against its
closed form, then on both paths: the compiled kernel compiles the same functions, so a run with
every effect on gives the plain path's tick log bit for bit."""

from __future__ import annotations

import math
import os
import statistics

import numpy as np
import pytest

from pneumo_cli import rig
from pneumo_cli.session import RunRequest, execute, prepare

H = 1e-4


def _lag_trace(order, tau=0.0, bandwidth=0.0, damping=0.7, rate=0.0, n=400, u=4.0, ue=1.0):
    k = rig.lag_constants(order, tau, bandwidth, damping, H)
    ued = 0.0
    out = []
    for _ in range(n):
        ue, ued = rig.lag_step(order, k, rate * H, u, ue, ued)
        out.append(ue)
    return np.array(out)


def test_a_first_order_lag_follows_its_step_response_at_every_substep():
    tau = 5e-3
    trace = _lag_trace(1, tau=tau, u=4.0, ue=1.0)
    t = H * np.arange(1, trace.size + 1)
    expected = 4.0 + (1.0 - 4.0) * np.exp(-t / tau)
    assert np.max(np.abs(trace - expected)) < 1e-12
    # one time constant: 63.2 % of the way
    i = int(round(tau / H)) - 1
    assert (trace[i] - 1.0) / 3.0 == pytest.approx(1.0 - math.exp(-1.0), abs=1e-12)


@pytest.mark.parametrize("damping", [0.3, 1.0, 2.5])
def test_a_second_order_lag_follows_its_closed_form_step_response(damping):
    f = 80.0
    w = 2 * math.pi * f
    trace = _lag_trace(2, bandwidth=f, damping=damping, u=1.0, ue=0.0, n=600)
    t = H * np.arange(1, trace.size + 1)
    z = damping
    if z < 1:
        wd = w * math.sqrt(1 - z * z)
        expected = 1 - np.exp(-z * w * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t))
    elif z == 1:
        expected = 1 - np.exp(-w * t) * (1 + w * t)
    else:
        r = w * math.sqrt(z * z - 1)
        s1, s2 = -z * w + r, -z * w - r
        expected = 1 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2)
    assert np.max(np.abs(trace - expected)) < 1e-9
    if z < 1:  # underdamped: the overshoot of a second-order system
        assert trace.max() - 1 == pytest.approx(math.exp(-z * math.pi / math.sqrt(1 - z * z)), rel=1e-3)


def test_a_rate_limit_caps_the_slew_and_then_lets_the_lag_finish():
    trace = _lag_trace(1, tau=1e-3, rate=500.0, u=4.0, ue=1.0, n=200)  # 500 V/s: 0.05 V a sub-step
    steps = np.diff(np.concatenate([[1.0], trace]))
    assert steps.max() <= 500.0 * H * (1 + 1e-12)
    assert steps[:40] == pytest.approx(500.0 * H)  # slewing: 3 V at 0.05 V per step takes 60 steps
    assert trace[-1] == pytest.approx(4.0, abs=1e-6)


def test_the_delay_returns_each_command_ticks_later_in_order():
    queue = [0.0] * (4 * rig.MAX_LATENCY_TICKS)
    seen = [rig.delay(queue, 3, k, k + 0.1, k + 0.2, k + 0.3) for k in range(1, 8)]
    assert [s[0] for s in seen] == [0.0, 0.0, 0.0, 1, 2, 3, 4]
    assert seen[5] == (3, 3.1, 3.2, 3.3)
    assert rig.delay(queue, 0, 9, 8, 7, 6) == (9, 8, 7, 6)


def test_dac_quantisation_rounds_to_the_nearest_level():
    lsb = 10.0 / 2**12
    for u in np.linspace(0, 5, 97):
        q = rig.quantise(float(u), lsb)
        assert abs(q - u) <= lsb / 2 + 1e-15
        assert q / lsb == pytest.approx(round(q / lsb), abs=1e-9)
    assert rig.quantise(3.3, 0.0) == 3.3


def test_a_leak_to_the_atmosphere_decays_as_its_closed_form():
    p0, krt, g, va, vb = 101325.0, 1.4 * 287 * 293.15, 2e-12, 7e-6, 6e-6
    pa = pb = 5e5
    for _ in range(2000):
        pa, pb = rig.leak_step(pa, pb, va, vb, p0, krt, g, 0.0, 0.0, H)
    t = 2000 * H
    assert pa == pytest.approx(p0 + (5e5 - p0) * math.exp(-krt * g * t / va), rel=1e-12)
    assert pb == 5e5


def test_a_leak_across_the_piston_keeps_the_gas_and_equalises():
    p0, krt, g, va, vb = 101325.0, 1.4 * 287 * 293.15, 5e-12, 7e-6, 3e-6
    pa, pb = 6e5, 2e5
    kept = pa * va + pb * vb
    for _ in range(3000):
        pa, pb = rig.leak_step(pa, pb, va, vb, p0, krt, 0.0, 0.0, g, H)
    assert pa * va + pb * vb == pytest.approx(kept, rel=1e-12)
    t = 3000 * H
    assert pa - pb == pytest.approx(4e5 * math.exp(-krt * g * (1 / va + 1 / vb) * t), rel=1e-9)


# --- on the simulator -----------------------------------------------------------------------


def _prepared(sets, ctrl="valve-step", duration=0.3, **extra):
    return prepare(RunRequest(profile="3sd-t", ctrl=ctrl, duration=duration, set=list(sets), plots=False, **extra))


def _run(tmp_path, name, sets, compiled=False, **request):
    previous = os.environ.get("PNEUMO_FAST")
    os.environ["PNEUMO_FAST"] = "1" if compiled else "0"
    try:
        outcome = execute(_prepared(sets, **request), tmp_path / f"{name}-{int(compiled)}", plots=False)
    finally:
        if previous is None:
            os.environ.pop("PNEUMO_FAST", None)
        else:
            os.environ["PNEUMO_FAST"] = previous
    return outcome


VALVE_STEP = [("controllers.valve-step.settings.valve", 1), ("controllers.valve-step.settings.voltage", 4.0),
              ("controllers.valve-step.settings.step_at", 0.05), ("sensors.mode", "ideal")]


def test_latency_shifts_the_plants_response_by_exactly_its_ticks(tmp_path):
    base = _run(tmp_path, "l0", VALVE_STEP).result.recorder.as_arrays()
    late = _run(tmp_path, "l3", VALVE_STEP + [("backend.sim.rig.latency_ticks", 3)]).result.recorder.as_arrays()
    for name in ("pa_true", "pb_true", "y_true"):
        assert np.array_equal(late[name][3:], base[name][:-3]), name
    assert not np.array_equal(late["pa_true"], base["pa_true"])
    assert np.array_equal(late["u1"], base["u1"])  # the log keeps the command as it was sent


def test_a_valve_lag_delays_the_chamber_filling_by_about_its_time_constant(tmp_path):
    base = _run(tmp_path, "g0", VALVE_STEP).result.recorder.as_arrays()
    lag = _run(tmp_path, "g1", VALVE_STEP + [("backend.sim.rig.valve_dynamics.order", 1),
                                             ("backend.sim.rig.valve_dynamics.time_constant", "10 ms")]).result.recorder.as_arrays()
    p0 = base["pa_true"][0]
    rise = lambda p: int(np.argmax(p > p0 + 0.5 * (p.max() - p0)))  # noqa: E731
    shift_ms = rise(lag["pa_true"]) - rise(base["pa_true"])
    assert 5 <= shift_ms <= 15  # a first-order lag behind a fast fill delays it by about tau


def test_closed_valves_and_a_leak_follow_the_closed_form_on_the_plant(tmp_path):
    g = 3e-12
    sets = [("controllers.valve-step.settings.voltage", 0.0), ("sensors.mode", "ideal"),
            ("backend.sim.rig.leak.a", f"{g} kg/(s*Pa)"), ("backend.sim.rig.friction.scale", 10)]
    run = _run(tmp_path, "leak", sets, duration=0.5)
    log = run.result.recorder.as_arrays()
    prepared = _prepared(sets)
    c = prepared.backend.constants
    assert np.all(log["y_true"] == log["y_true"][0])  # stuck: the volumes stay
    va = c.area_a * log["y_true"][0] + c.dead_a
    t = log["t"]
    pa0 = log["pa_true"][0]
    expected = c.atmosphere + (pa0 - c.atmosphere) * np.exp(-c.krt * g * t / va)
    assert np.max(np.abs(log["pa_true"] - expected) / pa0) < 1e-9
    assert np.all(log["pb_true"] == log["pb_true"][0])


def test_friction_spread_varies_the_plant_from_run_to_run_and_not_the_controller():
    factors = []
    for seed in range(60):
        p = _prepared([("backend.sim.rig.friction.spread", 0.1), ("sensors.noise.seed", seed)], ctrl="backstepping")
        f, model = p.backend.plant_system.friction, p.system.friction
        factors.append(f.coulomb_N / model.coulomb_N)
        assert f.static_N / model.static_N == pytest.approx(factors[-1])
        assert p.controller.friction.fs == model.static_N  # the controller keeps the model
    again = _prepared([("backend.sim.rig.friction.spread", 0.1), ("sensors.noise.seed", 7)], ctrl="backstepping")
    assert again.backend.plant_system.friction.coulomb_N / again.system.friction.coulomb_N == factors[7]
    assert statistics.mean(factors) == pytest.approx(1.0, abs=0.05)
    assert statistics.stdev(factors) == pytest.approx(0.1, rel=0.3)


def test_every_effect_off_is_the_models_plant():
    p = _prepared([], ctrl="backstepping")
    assert p.backend.rig_parameters is None
    assert p.backend.plant_system is p.system


def test_a_settled_start_begins_within_the_noise(tmp_path):
    sets = [("sensors.mode", "full"), ("sensors.noise.seed", 0)]
    run = _run(tmp_path, "settle", sets, ctrl="backstepping", duration=0.05)
    log = run.result.recorder.as_arrays()
    assert abs(log["y"][0] - log["y_true"][0]) < 0.05e-3  # the noise is ±0.02 mm after the low-pass
    unsettled = _run(tmp_path, "unsettled", sets + [("sensors.settle", "0 s")], ctrl="backstepping", duration=0.05)
    first = unsettled.result.recorder.as_arrays()
    assert abs(first["y"][0] - first["y_true"][0]) > abs(log["y"][0] - log["y_true"][0])


# --- both paths -----------------------------------------------------------------------------

RIG_CASES = {
    "lag1-latency-dac-full": ("backstepping", "sine-1hz", [
        ("backend.sim.rig.valve_dynamics.order", 1), ("backend.sim.rig.valve_dynamics.time_constant", "3 ms"),
        ("backend.sim.rig.latency_ticks", 1), ("backend.sim.rig.dac.bits", 12), ("sensors.mode", "full"),
        ("backend.sim.rig.friction.spread", 0.05), ("sensors.noise.seed", 3)]),
    "lag2-rate-leaks": ("inverse-dynamics", "step-20mm", [
        ("backend.sim.rig.valve_dynamics.order", 2), ("backend.sim.rig.valve_dynamics.bandwidth", "70 Hz"),
        ("backend.sim.rig.valve_dynamics.damping", 0.6), ("backend.sim.rig.valve_dynamics.rate_limit", "800 V/s"),
        ("backend.sim.rig.leak.a", "1e-12 kg/(s*Pa)"), ("backend.sim.rig.leak.across", "2e-12 kg/(s*Pa)")]),
    "latency-only-lugre": ("backstepping", "step-20mm", [
        ("backend.sim.rig.latency_ticks", 2), ("friction.model", "lugre"), ("backend.sim.rig.friction.scale", 1.1)]),
}


@pytest.mark.parametrize("case", sorted(RIG_CASES))
def test_the_compiled_rig_is_the_plain_rig_bit_for_bit(tmp_path, case):
    pytest.importorskip("numba")
    from fast_compare import assert_same_log

    from pneumo_cli import fast

    fast.load_kernel()

    ctrl, traj, sets = RIG_CASES[case]
    request = dict(ctrl=ctrl, traj=traj, duration=1.2, gains="experiment")
    plain = _run(tmp_path, case, sets, compiled=False, **request)
    compiled = _run(tmp_path, case, sets, compiled=True, **request)
    assert plain.metrics["path"] == "python" and compiled.metrics["path"] == "compiled", compiled.metrics.get("plain_reason")
    assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())
    assert plain.metrics["rmse_mm"] == compiled.metrics["rmse_mm"]
