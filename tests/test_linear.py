"""`pneumo analyze linear`: the linearised loop checked against closed forms, against the nonlinear
objects it was built from, and against the time domain (`session.simulate`)."""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

control = pytest.importorskip("control")

from pneumo_cli import linear, session  # noqa: E402
from pneumo_cli.interfaces import Estimate, Reference  # noqa: E402

ENV = {**os.environ, "COLUMNS": "120", "TERM": "dumb", "NO_COLOR": "1", "PYTHONIOENCODING": "utf-8"}
CLOSED = (1.6, 1.6, 1.6, 1.6)  # every valve at its dead zone


def prepared(**kwargs):
    request = dict(ctrl="backstepping", gains="experiment", open_loop_default=False, tick_log=False, plots=False)
    request.update(kwargs)
    return session.prepare(session.RunRequest(**request))


@pytest.fixture(scope="module")
def nominal():
    return prepared()


def held_point(p, y=0.0127, v=0.0, stiction="sliding", voltages=CLOSED):
    op = linear.operating_point(p, position_m=y, velocity_m_per_s=v, stiction=stiction)
    op.voltages_V = voltages
    return op


# ------------------------------------------------------------------------------------------------
# The plant against closed forms


def test_closed_valves_stuck_plant_keeps_its_pressures(nominal):
    """Valves shut and the piston held: nothing moves, every mode is a constant (z = 1), and a flow
    into a chamber raises its pressure by κRT·dt/V per kg/s (3.3.10)."""
    plant = nominal.backend.plant
    op = held_point(nominal, stiction="stuck")
    A, B, C, D = linear.linear_plant(plant, op, 1e-3)
    assert np.allclose(A[2:, 2:], np.eye(2), atol=1e-9)
    assert np.allclose(A[0], [1, 0, 0, 0]) and np.allclose(A[1], 0)
    z = np.linalg.eigvals(A[np.ix_([0, 2, 3], [0, 2, 3])])
    assert np.allclose(z, 1.0, atol=1e-9)
    c = plant.constants
    expected_a = c.krt * 1e-3 / c.volume_a(op.y_m)
    expected_b = c.krt * 1e-3 / c.volume_b(op.y_m)
    assert B[2, 0] == pytest.approx(expected_a, rel=1e-6) and B[2, 1] == pytest.approx(-expected_a, rel=1e-6)
    assert B[3, 2] == pytest.approx(expected_b, rel=1e-6) and B[3, 3] == pytest.approx(-expected_b, rel=1e-6)
    assert abs(B[2, 2]) < 1e-9 * expected_a and abs(B[3, 0]) < 1e-9 * expected_b


def test_closed_valves_sliding_plant_is_the_pneumatic_spring(nominal):
    """Valves shut, the piston sliding (at rest: the friction's slope at v → 0⁺ is the viscous Fv):
    a mass on the two air springs, ω² = κ(pa·Aa²/Va + pb·Ab²/Vb)/M, 2ζω = Fv/M; and the two
    adiabatic invariants P·V^κ give two modes at z = 1."""
    plant = nominal.backend.plant
    op = held_point(nominal)
    A = linear.linear_plant(plant, op, 1e-3)[0]
    s = np.log(np.linalg.eigvals(A).astype(complex)) / 1e-3
    c = plant.constants
    y = op.y_m
    stiffness = c.kappa * (op.pa_Pa * c.area_a**2 / c.volume_a(y) + op.pb_Pa * c.area_b**2 / c.volume_b(y))
    fv = nominal.system.friction.viscous_N_s_per_m
    osc = s[np.abs(s.imag) > 1.0]
    assert len(osc) == 2
    assert abs(osc[0]) == pytest.approx(math.sqrt(stiffness / c.mass), rel=5e-3)
    assert -2 * osc[0].real == pytest.approx(fv / c.mass, rel=2e-2)
    still = s[np.abs(s.imag) <= 1.0]
    assert np.allclose(still, 0.0, atol=1e-3)


def test_linear_plant_gains_match_a_finite_difference_simulation(nominal):
    """A small constant extra flow into chamber A for 40 ticks: the linear model's pressure, velocity
    and position deviations are the nonlinear plant's (two runs of Plant.advance, with and without)."""
    plant = nominal.backend.plant
    op = linear.operating_point(nominal, at_s=0.5)  # mid-rise: sliding at 40 mm/s
    op.voltages_V = linear.linear_controller(nominal.controller, plant, op)[4]
    A, B, _, _ = linear.linear_plant(plant, op, 1e-3)
    c = plant.constants
    net = c.external_force(op.pa_Pa, op.pb_Pa) - plant.friction.sliding_force(op.v_m_per_s, 1)
    runs = []
    for extra in (0.0, 2e-7):
        twin, valves = linear._plant_copy(plant, net)
        valves[0].offset = extra
        twin.reset(op.y_m, op.pa_Pa, op.pb_Pa, op.v_m_per_s)
        states = []
        for _ in range(40):
            twin.advance(*op.voltages_V, 1e-3)
            states.append((twin.y, twin.v, twin.pa, twin.pb))
        runs.append(np.array(states))
    nonlinear = runs[1] - runs[0]
    x = np.zeros(4)
    lin = []
    for _ in range(40):
        x = A @ x + B[:, 0] * 2e-7
        lin.append(x.copy())
    lin = np.array(lin)
    for i in (0, 1, 2):  # y, v, pa
        scale = np.max(np.abs(nonlinear[:, i]))
        assert scale > 0
        assert np.max(np.abs(lin[:, i] - nonlinear[:, i])) < 0.02 * scale, i


# ------------------------------------------------------------------------------------------------
# The sensor chain and the controller against the objects they were built from


@pytest.mark.parametrize("mode", ["observer", "full"])
def test_linear_chain_is_the_sensor_chain(mode):
    p = prepared(sensors=mode)
    As, Bs, Cs, Ds, inputs = linear.linear_chain(p.chain)
    assert inputs == ["y", "pa", "pb"]
    rng = np.random.default_rng(1)
    y0, pa0, pb0 = 0.01, 4e5, 3.5e5
    chain = copy.deepcopy(p.chain)
    chain.reset()
    cal = chain.calibration
    from pneumo_cli.interfaces import RawSample

    def raw(y, pa, pb):
        return RawSample(cal.volts_pressure_a(pa), cal.volts_pressure_b(pb), cal.volts_position(y))

    chain.update(raw(y0, pa0, pb0))
    for _ in range(200):  # settle at the operating point: every state at its rest value
        chain.update(raw(y0, pa0, pb0))
    x = np.zeros(As.shape[0])
    worst = 0.0
    for _ in range(300):
        d = rng.normal(size=3) * [1e-5, 100.0, 100.0]
        est = chain.update(raw(y0 + d[0], pa0 + d[1], pb0 + d[2]))
        out = Cs @ x + Ds @ d
        x = As @ x + Bs @ d
        got = np.array([est.y - y0, est.v, est.a, est.pa - pa0, est.pb - pb0])
        worst = max(worst, float(np.max(np.abs(got - out) / np.array([1e-5, 1e-2, 10.0, 100.0, 100.0]))))
    assert worst < 1e-6


@pytest.mark.parametrize("at", [0.5, None], ids=["sliding branch", "at rest (stationary branch)"])
def test_linear_controller_reproduces_the_controller(nominal, at):
    """Small random estimates around the operating point, through deep copies of the controller and
    through its realisation: the same valve flows. At rest the friction feedforward differentiates the
    measured force (4.3.17's stationary branch), a memory the realisation must carry as a state."""
    plant = nominal.backend.plant
    op = linear.operating_point(nominal, at_s=at) if at is not None else linear.operating_point(nominal, position_m=0.0127)
    A, B, C, D, volts, flows0 = linear.linear_controller(nominal.controller, plant, op)
    if at is None:
        assert A.shape[0] >= 1
    ctrl = copy.deepcopy(nominal.controller)
    ctrl.reset()
    est = Estimate(op.y_m, op.v_m_per_s, op.a_m_per_s2, op.pa_Pa, op.pb_Pa)
    ref = Reference(op.y_m, op.v_m_per_s, op.a_m_per_s2, op.j_m_per_s3)
    for _ in range(50):
        linear._controller_flows(ctrl, plant, op, est, ref)
    rng = np.random.default_rng(2)
    x = np.zeros(A.shape[0])
    errors, sizes = [], []
    for _ in range(60):
        d = rng.normal(size=6) * [2e-7, 2e-6, 2e-4, 20.0, 20.0, 0.0]
        e = Estimate(est.y + d[0], est.v + d[1], est.a + d[2], est.pa + d[3], est.pb + d[4])
        flows = np.array(linear._controller_flows(ctrl, plant, op, e, ref)[1]) - np.array(flows0)
        out = C @ x + D @ d
        x = A @ x + B @ d
        chamber = np.array([flows[0] - flows[1], flows[2] - flows[3]])
        chamber_lin = np.array([out[0] - out[1], out[2] - out[3]])
        errors.append(np.abs(chamber - chamber_lin))
        sizes.append(np.abs(chamber))
    # The flow split at zero flow is a kink (one valve per direction): compare chamber flows w1 − w2, w3 − w4.
    err, size = np.array(errors), np.array(sizes)
    assert np.max(size) > 0
    assert np.max(err) < 0.05 * np.max(size)


def test_at_rest_and_stuck_the_loop_neither_grows_nor_decays_in_the_force(nominal):
    """Held at rest on 4.3.17's stationary branch, F̂f follows the measured force: the force
    difference is integrated, a pole on the unit circle and none outside, as the simulation at rest
    shows (its pressures settle and stay, they do not drift away)."""
    op = linear.operating_point(nominal, position_m=0.0127, stiction="stuck")
    result = linear.analyze_model(linear.linearize(nominal, op))
    # On the circle to within the finite differences: a growth of 2e-4 a tick would take 5 s to e-fold.
    assert abs(result.spectral_radius - 1.0) < 2e-4
    assert sum(abs(p.z) > 0.999 for p in result.poles) >= 2  # the position (held) and the force difference


# ------------------------------------------------------------------------------------------------
# Margins


def ramp_case(k, mass=1.106, **extra):
    return linear.LinearRequest(ctrl="backstepping", gains="experiment", traj="ramp-5mms", at_s=2.0,
                                gain=[("k1", k), ("k2", k)] if k else [], vary=[f"load.moving_mass={mass}"], **extra)


def test_delay_margin_predicts_the_delay_that_destabilises():
    """Delaying the position measurement a tick at a time, the loop goes unstable at the first whole
    number of ticks at or beyond the position loop's delay margin. A latency on the valves delays the
    pressure loops as well, so it destabilises sooner: the latency margin, searched directly, is
    at most the delay margin, and the loop with that latency is unstable while one tick fewer is not."""
    base = linear.analyze(ramp_case(0))[0]
    dm_ticks = base.margins["position"].delay_margin_ticks
    assert base.stable and 1.0 < dm_ticks < 20.0
    loop = base.model.loops["position"]
    unstable_at = None
    for n in range(1, 21):
        delayed = loop * control.tf([1.0], [1.0] + [0.0] * n, base.model.dt)
        if np.max(np.abs(control.feedback(delayed, 1).poles())) > 1.0:
            unstable_at = n
            break
    assert unstable_at == math.ceil(dm_ticks), (dm_ticks, unstable_at)
    latency = base.latency_margin_ticks
    assert latency is not None and 1 <= latency <= math.ceil(dm_ticks)
    assert np.max(np.abs(base.model.with_latency(latency).poles())) >= 1.0
    assert np.max(np.abs(base.model.with_latency(latency - 1).poles())) < 1.0
    again = linear.analyze(ramp_case(0, extra_latency_ticks=latency))[0]
    assert not again.stable and again.latency_margin_ticks == -1  # one tick less is stable again


def test_a_valve_lag_is_a_sampled_first_order_lag_and_costs_margin(nominal):
    """The lag block: pole exp(−T/τ), unit DC gain, its output the lag's mean over the tick (a held
    unit step gives 1 − (τ/T)(1 − exp(−T/τ)) in the first tick). In the loop it costs margin."""
    tau, dt = 2e-3, 1e-3
    A, B, C, D = linear._lag_block(linear.Actuator(order=1, time_constant_s=tau), dt)
    assert A[0, 0] == pytest.approx(math.exp(-dt / tau))
    assert (C @ np.linalg.solve(np.eye(1) - A, B) + D)[0, 0] == pytest.approx(1.0)
    assert D[0, 0] == pytest.approx(1 - tau / dt * (1 - math.exp(-dt / tau)))
    op = linear.operating_point(nominal)
    plain = linear.analyze_model(linear.linearize(nominal, op))
    lagged = linear.analyze_model(linear.linearize(nominal, linear.operating_point(nominal), linear.Actuator(order=1, time_constant_s=tau)))
    assert lagged.model.actuator.nstates == 4  # one lag state per valve
    for key in ("gain_margin_db", "phase_margin_deg", "delay_margin_s"):
        assert getattr(lagged.margins["position"], key) < getattr(plain.margins["position"], key), key


def oscillation(outcome, start=1.0):
    """The dominant frequency (Hz) and rms (m) of the tracking error after ``start`` s, from the log."""
    log = np.genfromtxt(outcome.folder / "log.csv", delimiter=",", names=True)
    t, e = log["t"], log["y_ref"] - log["y_true"]
    m = t >= start
    x = e[m] - np.polyval(np.polyfit(t[m], e[m], 2), t[m])
    spectrum = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    freqs = np.fft.rfftfreq(x.size, t[1] - t[0])
    return float(freqs[1 + np.argmax(spectrum[1:])]), float(np.std(x))


@pytest.mark.slow
def test_where_the_margin_says_unstable_the_simulation_oscillates_at_the_predicted_frequency(tmp_path):
    """k1 = k2 = 120 on the 1.106 kg plant sliding along the 5 mm/s ramp: negative margins, and the
    simulation settles into an oscillation at the phase crossover ± 20 %; k1 = k2 = 100: positive
    margins, and the simulation's oscillation dies out."""
    unstable = linear.analyze(ramp_case(120))[0]
    m = unstable.margins["position"]
    assert not unstable.stable and m.gain_margin_db < 0 and m.delay_margin_s < 0
    stable = linear.analyze(ramp_case(100))[0]
    assert stable.stable and stable.margins["position"].gain_margin_db > 0 and stable.margins["position"].delay_margin_s > 0
    runs = {}
    for k in (120, 100):
        request = session.RunRequest(ctrl="backstepping", gains="experiment", traj="ramp-5mms", gain=[("k1", k), ("k2", k)],
                                     set=[("backend.sim.plant.load.moving_mass", 1.106)], out=tmp_path / f"k{k}", plots=False)
        runs[k] = oscillation(session.simulate(request))
    freq, rms = runs[120]
    assert rms > 5e-6  # a sustained oscillation (metres)
    assert abs(freq - unstable.oscillation_hz) <= 0.2 * unstable.oscillation_hz, (freq, unstable.oscillation_hz)
    assert runs[100][1] < 0.01 * rms


def test_the_thesis_payloads_on_the_model(nominal):
    """The checked command's case: experiment gains, plant-only payloads; the lightest payload has the
    smallest delay margin (the thesis's 1.106 kg instability is where the margin is thinnest)."""
    results = linear.analyze(linear.LinearRequest(ctrl="backstepping", gains="experiment", vary=["load.moving_mass=1.106,1.532,2.326"]))
    margins = [r.margins["position"].delay_margin_s for r in results]
    assert [r.set["load.moving_mass"] for r in results] == [1.106, 1.532, 2.326]
    assert margins[0] == min(margins)
    assert all(r.stable for r in results)
    for r in results:  # stable: the limiting loop is the one with the smallest delay margin
        assert r.margins[r.limiting_loop].delay_margin_s == min(m.delay_margin_s for m in r.margins.values())
    # The API hands back python-control objects to go on with.
    assert isinstance(results[0].statespace, control.StateSpace) and results[0].statespace.dt == pytest.approx(1e-3)
    loop = results[0].model.loops["position"]
    gm, pm, *_ = control.stability_margins(loop, method="frd")
    assert 20 * math.log10(gm) == pytest.approx(results[0].margins["position"].gain_margin_db, abs=0.5)


# ------------------------------------------------------------------------------------------------
# The command


def pneumo(*args, env=ENV):
    return subprocess.run([sys.executable, "-m", "pneumo_cli", *args], capture_output=True, text=True, env=env, timeout=300)


def test_cli_json_and_plot(tmp_path):
    plot = tmp_path / "bode.png"
    result = pneumo("analyze", "linear", "--ctrl", "backstepping", "--gains", "experiment", "--vary", "load.moving_mass=1.106,2.326",
                    "--json", "--plot", str(plot))
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert [v["set"] for v in data["variants"]] == [{"load.moving_mass": 1.106}, {"load.moving_mass": 2.326}]
    for variant in data["variants"]:
        for key in ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "crossover_hz", "poles"):
            assert key in variant
        assert all(len(p) == 2 for p in variant["poles"])
        assert variant["delay_margin_s"] == pytest.approx(math.radians(variant["phase_margin_deg"]) / (2 * math.pi * variant["crossover_hz"]))
    assert plot.stat().st_size > 10_000


@pytest.mark.parametrize("args, message", [
    (["--at", "9 s"], "--at"),
    (["--position", "40 mm"], "stroke"),
    (["--vary", "loop.rate=1kHz,2kHz"], "not a plant value"),
    (["--stiction", "glued"], "--stiction"),
    (["--latency", "-1"], "--latency"),
])
def test_cli_bad_input_is_one_line(args, message):
    result = pneumo("analyze", "linear", "--ctrl", "backstepping", *args)
    assert result.returncode == 1
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.stderr


def test_missing_python_control_is_one_clear_line(tmp_path):
    blocker = tmp_path / "sitecustomize.py"
    blocker.write_text("import sys\nsys.modules['control'] = None\n")
    result = pneumo("analyze", "linear", "--ctrl", "backstepping", env={**ENV, "PYTHONPATH": str(tmp_path)})
    assert result.returncode == 1
    assert "pip install 'pneumo[analysis]'" in result.stderr and len(result.stderr.strip().splitlines()) == 1


QUIET = [("sensors.noise.pressure", 0), ("sensors.noise.position", 0), ("sensors.noise.adc_bits", 0)]


@pytest.mark.slow
@pytest.mark.parametrize("mass", [1.532, 2.326])
def test_on_the_rig_twin_the_unstable_modes_are_the_simulated_pressure_oscillation(tmp_path, mass):
    """3sd-t-rig (full sensor chain, 2 ms valve lag, one tick of latency, read from backend.rig):
    the linear loop is unstable, and the noise-free simulation's chamber pressure oscillates (bounded
    by the valves) at the frequency of one of its unstable modes, ± 20 %."""
    [result] = linear.analyze(linear.LinearRequest(profile="3sd-t-rig", ctrl="backstepping", gains="experiment", set=QUIET,
                                                   vary=[f"load.moving_mass={mass}"]))
    act = result.model.actuator_settings
    rig = session.prepare(session.RunRequest(profile="3sd-t-rig", ctrl="backstepping", open_loop_default=False)).backend.rig
    assert (act.latency_ticks, act.order, act.time_constant_s) == (1, 1, pytest.approx(rig.valve_dynamics.time_constant_s))
    assert act.time_constant_s > 0
    assert not result.stable and result.margins["pressure_a"].delay_margin_s < 0
    assert result.limiting_loop in ("pressure_a", "pressure_b")  # the instability is in the pressure loops
    unstable = [p.frequency_hz for p in result.poles if abs(p.z) > 1.0 + linear.MARGINAL]
    request = session.RunRequest(profile="3sd-t-rig", ctrl="backstepping", gains="experiment", out=tmp_path / "run", plots=False,
                                 set=[*QUIET, ("backend.sim.plant.load.moving_mass", mass)])
    session.simulate(request)
    log = np.genfromtxt(tmp_path / "run" / "log.csv", delimiter=",", names=True)
    t, pa = log["t"], log["pa_true"]
    m = (t >= 0.1) & (t < 0.9)
    x = pa[m] - np.polyval(np.polyfit(t[m], pa[m], 2), t[m])
    spectrum = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    freq = float(np.fft.rfftfreq(x.size, 1e-3)[1 + np.argmax(spectrum[1:])])
    assert np.std(x) > 500.0  # Pa: an oscillation, not the tracking's slow pressure changes
    assert any(abs(freq - f) <= 0.2 * f for f in unstable), (freq, unstable)


def test_help():
    for args in (["analyze", "--help"], ["analyze", "linear", "--help"]):
        result = pneumo(*args)
        assert result.returncode == 0 and "Usage:" in result.stdout, result.stderr
    assert "--vary" in result.stdout and "--stiction" in result.stdout


def test_a_command_that_jumps_at_the_operating_point_is_refused():
    """PVA's dead-zone compensation (4.2.2) switches by 2·dzc at u = 0, where the mid-rise point puts
    it: a relay has no slope, and the analysis says so instead of reporting a huge gain."""
    with pytest.raises(linear.LinearError, match="jumps"):
        linear.analyze(linear.LinearRequest(ctrl="pva"))
    assert linear.analyze(linear.LinearRequest(ctrl="pva", at_s=0.3))  # away from the switch: a model
