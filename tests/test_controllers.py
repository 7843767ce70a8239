"""The controllers of thesis chapter 4 (pva, inverse-dynamics, backstepping) and their shared pieces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumo_cli import build
from pneumo_cli.errors import ProfileError
from pneumo_cli.interfaces import Estimate, Reference
from pneumo_cli.physics import PlantConstants
from pneumo_cli.profiles.loader import load_system
from pneumo_cli.session import RunRequest, execute, prepare, simulate
from pneumo_plugins.controllers.backstepping import BacksteppingController
from pneumo_plugins.controllers.common import (
    FlowDistributor,
    FrictionFeedforward,
    MeanPressureSplit,
    MidRangeSplit,
    ModelBasedSettings,
    RateEstimator,
    make_split,
)
from pneumo_plugins.controllers.inverse_dynamics import InverseDynamicsController
from pneumo_plugins.controllers.pva import PvaController
from pneumo_plugins.trajectories import Sine

SYSTEM, SOURCE = load_system("3sd-t")
C = PlantConstants(SYSTEM)
PS, P0 = C.supply, C.atmosphere
DT = SYSTEM.loop.period_s


def controller(name, gain_set=None, settings=None, valve_model=None, system=SYSTEM):
    choice = build.choose_controller(system, name, gain_set, None, settings, SOURCE)
    return build.build_controller(system, choice, valve_model, SOURCE)


# ---------------------------------------------------------------------------------------------
# (a) distribution 4.3.32–4.3.35 and the back-solve of 3.4.3
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def valves():
    return build.build_valves(SYSTEM)


def test_positive_chamber_flow_charges_negative_exhausts(valves):
    dist = FlowDistributor(valves, 0.5 * (PS + P0))
    v1, v2, v3, v4 = valves
    pa, pb = 3.0e5, 4.0e5
    cmd = dist.distribute(1.0e-4, -0.5e-4, pa, pb)
    # A charges through V1, V2 closed; B exhausts through V4, V3 closed.
    assert v1.flow(cmd.u1, pa) == pytest.approx(1.0e-4, rel=1e-9)
    assert v2.flow(cmd.u2, pa) == 0.0 and cmd.u2 == pytest.approx(v2.dead_zone)
    assert v3.flow(cmd.u3, pb) == 0.0 and cmd.u3 == pytest.approx(v3.dead_zone)
    assert v4.flow(cmd.u4, pb) == pytest.approx(0.5e-4, rel=1e-9)
    cmd = dist.distribute(-0.6e-4, 0.5e-4, pa, pb)
    assert v1.flow(cmd.u1, pa) == 0.0
    assert v2.flow(cmd.u2, pa) == pytest.approx(0.6e-4, rel=1e-9)
    assert v3.flow(cmd.u3, pb) == pytest.approx(0.5e-4, rel=1e-9)
    assert v4.flow(cmd.u4, pb) == 0.0
    # Zero desired flow (4.3.32: ṁ_ad ≤ 0 → exhaust branch with ṁ_2d = 0) closes both valves.
    cmd = dist.distribute(0.0, 0.0, pa, pb)
    assert all(v.flow(u, p) == 0.0 for v, u, p in zip(valves, cmd.as_tuple(), (pa, pa, pb, pb)))


def test_distribution_reuses_one_command_and_clamps(valves):
    dist = FlowDistributor(valves, 0.5 * (PS + P0))
    first = dist.distribute(1e-4, 1e-4, 3e5, 3e5)
    second = dist.distribute(1.0, -1.0, 3e5, 3e5)  # far above every valve's capacity
    assert first is second
    assert second.u1 == pytest.approx(5.0) and second.u4 == pytest.approx(5.0)
    assert all(0.0 <= u <= 5.0 for u in second.as_tuple())


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_back_solve_inverts_the_flow_inside_the_valve_range(valves, index):
    """flow(voltage_for(m, P), P) == m for flows the valve can deliver at P (below its cap and
    above the tiny flat-vertex region the bipolynomial docstring lists)."""
    valve = valves[index]
    checked = 0
    for p in np.linspace(1.2e5, 6.3e5, 18):
        p = float(p)
        top = max(valve.flow(u, p) for u in np.linspace(1.6, 5.0, 69))
        if top <= 1e-6:
            continue  # this valve passes (almost) nothing at this pressure
        for fraction in (0.05, 0.2, 0.5, 0.8, 0.97):
            m = fraction * min(top, 0.999 * valve.max_flow)
            u = valve.voltage_for(m, p)
            assert valve.dead_zone <= u <= valve.max_voltage
            assert valve.flow(u, p) == pytest.approx(m, rel=1e-6, abs=1e-12)
            checked += 1
    assert checked >= 40


def test_back_solve_through_the_distributor_with_ideal_valves():
    ideal = build.build_valves(SYSTEM, "ideal")
    dist = FlowDistributor(ideal, 0.5 * (PS + P0))
    assert (dist.closed1, dist.closed2, dist.closed3, dist.closed4) == (0.0, 0.0, 0.0, 0.0)
    cmd = dist.distribute(2e-3, -3e-3, 3e5, 4e5)  # ten times the real valves' flow
    assert ideal[0].flow(cmd.u1, 3e5) == pytest.approx(2e-3)
    assert ideal[3].flow(cmd.u4, 4e5) == pytest.approx(3e-3)


# ---------------------------------------------------------------------------------------------
# (b) closed loop: the step of Table 4.3.1 held within ±0.02 mm
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "ctrl, gains",
    [("pva", None), ("inverse-dynamics", "simulation"), ("backstepping", "simulation")],
)
def test_closed_loop_step_steady_state_error(tmp_path, ctrl, gains):
    outcome = simulate(RunRequest(
        profile="3sd-t", ctrl=ctrl, traj="step-20mm", plots=False, out=tmp_path / ctrl,
        sensors="observer", gains=gains,
    ))
    m = outcome.metrics
    assert outcome.ok, m["stop_reason"]
    # 4.3.2: "the SSE of the step response is in the range of ±0.02 mm" (simulation). The PVA
    # controller also reaches it in simulation (the thesis's ±0.04 mm is on the rig).
    assert m["sse_mm"] is not None and m["sse_mm"] <= 0.02
    assert m["rmse_mm"] < (1.0 if ctrl == "pva" else 0.1)


def test_mean_pressure_split_in_closed_loop(tmp_path):
    """The second strategy runs end to end and holds the chamber pressures' mean at P_m."""
    outcome = simulate(RunRequest(
        profile="3sd-t", ctrl="backstepping", traj="step-20mm", plots=False, out=tmp_path / "mean",
        sensors="observer", gains="simulation",
        set=[("controllers.backstepping.settings.pressure_split", "mean-pressure"),
             ("controllers.backstepping.settings.mean_pressure", "0.45 MPa")],
    ))
    assert outcome.ok and outcome.metrics["sse_mm"] <= 0.02
    log = outcome.result.recorder.as_arrays()
    late = log["t"] > 2.0
    mean = 0.5 * (log["pa"][late] + log["pb"][late])
    assert np.median(mean) == pytest.approx(4.5e5, rel=0.03)


# ---------------------------------------------------------------------------------------------
# (c) the math
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("force", [-40.0, -5.0, 0.0, 3.7, 25.0])
def test_mid_range_split_satisfies_4_3_18_and_4_3_19(force):
    split = MidRangeSplit(C, None)
    split.desired(force, 123.0, 0.01, 0.0)
    assert split.pa * C.area_a - split.pb * C.area_b == pytest.approx(force, abs=1e-9)   # 4.3.18
    assert PS - split.pa == pytest.approx(split.pb - P0, abs=1e-7)                        # 4.3.19
    assert (split.pa, split.pb) == pytest.approx(C.mid_range_pressures(force), abs=1e-7)  # 4.3.20–21
    total = C.area_a + C.area_b
    assert (split.dpa, split.dpb) == pytest.approx((123.0 / total, -123.0 / total))        # 4.3.31


def test_mean_pressure_split_keeps_the_mean_and_the_force():
    settings = ModelBasedSettings.model_validate({"pressure_split": "mean-pressure", "mean_pressure": "0.3 MPa"})
    split = make_split(C, settings)
    assert isinstance(split, MeanPressureSplit)
    for force in (-20.0, 0.0, 11.0):
        split.desired(force, -50.0, 0.01, 0.0)
        assert split.pa * C.area_a - split.pb * C.area_b == pytest.approx(force, abs=1e-9)
        assert 0.5 * (split.pa + split.pb) == pytest.approx(3.0e5)
        assert split.dpa * C.area_a - split.dpb * C.area_b == pytest.approx(-50.0)
        assert split.dpa + split.dpb == pytest.approx(0.0, abs=1e-9)
    mid = ModelBasedSettings.model_validate({"pressure_split": "mean-pressure", "mean_pressure": 0.5 * (PS + P0)})
    a, b = make_split(C, mid), MidRangeSplit(C, None)
    a.desired(7.0, 1.0, 0.0, 0.0)
    b.desired(7.0, 1.0, 0.0, 0.0)
    assert (a.pa, a.pb) == pytest.approx((b.pa, b.pb))


def test_split_settings_are_validated():
    with pytest.raises(ValueError, match="mean_pressure"):
        ModelBasedSettings.model_validate({"pressure_split": "mean-pressure"})
    with pytest.raises(ValueError, match="mid-range"):
        ModelBasedSettings.model_validate({"pressure_split": "stiffest"})
    with pytest.raises(ProfileError, match="controllers.inverse-dynamics.settings"):
        build.choose_controller(SYSTEM, "inverse-dynamics", None, None, {"pressure_split": "nope"}, SOURCE)
    bad = ModelBasedSettings.model_validate({"pressure_split": "mean-pressure", "mean_pressure": "0.9 MPa"})
    with pytest.raises(ValueError, match="between"):
        make_split(C, bad)


@pytest.fixture
def friction():
    return build.build_friction(SYSTEM)


def test_friction_feedforward_branches(friction):
    fs = friction.breakaway_force
    ff = FrictionFeedforward(friction, C, 1e-3, DT)
    # Sliding: the identified Stribeck curve at the *desired* velocity, F_ext ignored.
    for vd in (2e-3, -2e-3, 0.05, -0.2):
        assert ff.estimate(vd, 100.0) == friction.steady_force(vd)
    assert ff.estimate(0.05, 0.0) == pytest.approx(3.15 + 2.51 * math.exp(-(0.05 / 0.098) ** 2) + 5.68 * 0.05)
    # Stationary (|v_d| ≤ v_th, the threshold itself included): F_ext below Fs, else ±Fs.
    for vd in (0.0, 1e-3, -1e-3, 4e-4):
        assert ff.estimate(vd, 2.0) == 2.0
        assert ff.estimate(vd, -fs + 0.01) == pytest.approx(-fs + 0.01)
        assert ff.estimate(vd, fs) == fs
        assert ff.estimate(vd, 50.0) == fs
        assert ff.estimate(vd, -50.0) == -fs
    # F_ext is the currently applied force F_p − F_l − P0·A_rod.
    pa, pb = 4.2e5, 3.1e5
    assert ff.external_force(pa, pb) == pytest.approx(C.external_force(pa, pb))


def test_friction_derivative(friction):
    ff = FrictionFeedforward(friction, C, 1e-3, DT, mode="numeric")
    # Sliding branch: analytic chain rule (∂F/∂v)(v_d)·a_d.
    for vd in (0.003, -0.03, 0.15):
        h = 1e-7
        slope = (friction.steady_force(vd + h) - friction.steady_force(vd - h)) / (2 * h)
        assert ff.slope(vd) == pytest.approx(slope, rel=1e-5)
        ff.update(vd, 0.7, 0.0)
        assert ff.derivative == pytest.approx(slope * 0.7, rel=1e-5)
    # Stationary branch: backward difference of F̂f = F_ext; the first sample after the change of
    # branch is not differentiated (the jump is a step, not a rate).
    ff.update(0.0, 0.0, 1.0)
    assert ff.derivative == 0.0
    ff.update(0.0, 0.0, 1.002)
    assert ff.derivative == pytest.approx(2.0)
    ff.update(0.0, 0.0, 1.005)
    assert ff.derivative == pytest.approx(3.0)
    ff.update(0.0, 0.0, 80.0)   # saturates at Fs
    ff.update(0.0, 0.0, 90.0)
    assert ff.derivative == 0.0
    for mode in ("sliding", "off"):
        other = FrictionFeedforward(friction, C, 1e-3, DT, mode=mode)
        other.update(0.0, 0.0, 1.0)
        other.update(0.0, 0.0, 2.0)
        assert other.derivative == 0.0
        other.update(0.05, 1.0, 0.0)
        assert other.derivative == (0.0 if mode == "off" else pytest.approx(ff.slope(0.05)))


def test_rate_estimator():
    raw = RateEstimator(DT)
    assert [raw.update(0.5 * k * DT) for k in range(4)] == pytest.approx([0.0, 0.5, 0.5, 0.5])
    raw.restart()
    assert raw.update(100.0) == 0.0
    filtered = RateEstimator(DT, cutoff_Hz=50.0)
    values = [filtered.update(2.0 * k * DT) for k in range(400)]
    assert values[1] < 2.0 and values[-1] == pytest.approx(2.0)


class _Recorder:
    """Wraps a model-based controller and keeps (t, P_a, P_b, P_ad, P_bd) of every tick."""

    def __init__(self, inner):
        self.inner = inner
        self.rows = []

    def reset(self):
        self.inner.reset()
        self.rows.clear()

    def step(self, t, reference, estimate):
        cmd = self.inner.step(t, reference, estimate)
        self.rows.append((t, estimate.pa, estimate.pb, self.inner.pa_d, self.inner.pb_d))
        return cmd


@pytest.mark.parametrize("ctrl", ["inverse-dynamics", "backstepping"])
def test_pressure_loops_track_with_ideal_valves_and_sensors(tmp_path, ctrl):
    """5.4's ideal case: with the desired flows delivered exactly and the true states measured, the
    pressure loops 4.3.24/4.3.27 (4.4.25/4.4.26) hold P_a, P_b on their moving desired values.
    Checked on the monotonic stretches of the 1 Hz sine (between the velocity reversals, where
    F̂f of 4.3.17 jumps on purpose)."""
    prepared = prepare(RunRequest(
        profile="3sd-t", ctrl=ctrl, traj="sine-1hz", gains="simulation", valve_model="ideal",
        sensors="ideal", plots=False, duration=2.0,
    ))
    recorder = _Recorder(prepared.controller)
    prepared.controller = recorder
    outcome = execute(prepared, tmp_path / ctrl, plots=False)
    assert outcome.ok
    rows = np.array(recorder.rows)
    t = rows[:, 0]
    for start in (0.55, 1.05, 1.55):
        window = (t > start) & (t < start + 0.4)
        e_pa = rows[window, 3] - rows[window, 1]
        e_pb = rows[window, 4] - rows[window, 2]
        assert np.ptp(rows[window, 3]) > 3e3     # the desired pressure moves by kPa ...
        assert np.max(np.abs(e_pa)) < 10.0       # ... and is tracked within 10 Pa
        assert np.max(np.abs(e_pb)) < 10.0
    assert outcome.metrics["rmse_mm"] < 0.01


def _sine_inputs(n=400, t0=0.55):
    """References along the 1 Hz sine and estimates of a smooth motion near it whose v̂, â are the
    exact derivatives of ŷ (so every derivative in the controllers is consistent)."""
    sine = Sine(Sine.Params.model_validate({"centre": 0.0127, "amplitude": 0.0075, "frequency": 1.0}))
    eps, w2 = 5e-5, 2 * math.pi * 3.0
    out = []
    for k in range(n):
        t = t0 + k * DT
        r = sine.at(t)
        est = Estimate(
            r.y + eps * math.sin(w2 * t), r.v + eps * w2 * math.cos(w2 * t), r.a - eps * w2 * w2 * math.sin(w2 * t),
            3.5e5 + 2e4 * math.sin(5 * t), 3.6e5 - 1e4 * math.cos(4 * t),
        )
        out.append((t, r, est))
    return out


@pytest.mark.parametrize("cls", [InverseDynamicsController, BacksteppingController])
def test_desired_pressure_rate_is_the_derivative_of_the_desired_pressure(cls, friction):
    """The feedforward Ṗ_ad (4.3.30 with the desired jerk; α̇2 from β̇ of 4.4.22) equals the time
    derivative of P_ad (α2) along a smooth motion, on the sliding branch of 4.3.17."""
    name = "inverse-dynamics" if cls is InverseDynamicsController else "backstepping"
    ctrl = controller(name, "simulation")
    inputs = _sine_inputs()
    pa_d, dpa = [], []
    for t, r, est in inputs:
        assert abs(r.v) > 1e-3  # the sliding branch throughout
        ctrl.step(t, r, est)
        pa_d.append(ctrl.split.pa)
        dpa.append(ctrl.split.dpa)
    pa_d, dpa = np.array(pa_d), np.array(dpa)
    numeric = (pa_d[2:] - pa_d[:-2]) / (2 * DT)
    scale = np.max(np.abs(numeric))
    assert scale > 1e4
    assert np.max(np.abs(dpa[1:-1] - numeric)) < 2e-3 * scale


def test_backstepping_flows_match_the_equations(friction):
    """One tick of 4.4.5–4.4.26 written out longhand."""
    ctrl = controller("backstepping", "simulation", valve_model="ideal")
    g = SYSTEM.controllers["backstepping"].gains["simulation"]
    k1, k2, k3, k4 = (float(g[k].split()[0]) for k in ("k1", "k2", "k3", "k4"))
    r = Reference(0.0123, 0.02, 0.3, -4.0)
    e = Estimate(0.0121, 0.018, 0.25, 3.9e5, 3.4e5)
    ctrl.step(0.5, r, e)
    M, Aa, Ab = C.mass, C.area_a, C.area_b
    z1 = r.y - e.y
    z1d = r.v - e.v
    z2 = k1 * z1 + z1d
    beta = r.a + k1 * z1d + z1 + k2 * z2
    ff = friction.steady_force(r.v)
    fd = M * beta + ff + C.load_force + P0 * C.area_rod
    a2 = (Ab * (PS + P0) + fd) / (Aa + Ab)
    a3 = (Aa * (PS + P0) - fd) / (Aa + Ab)
    z2d = k1 * z1d + (r.a - e.a)
    beta_d = r.j + k1 * (r.a - e.a) + z1d + k2 * z2d
    h = 1e-7
    dff = (friction.steady_force(r.v + h) - friction.steady_force(r.v - h)) / (2 * h) * r.a
    rate = (M * beta_d + dff) / (Aa + Ab)
    va, vb = C.volume_a(e.y), C.volume_b(e.y)
    a4 = va / C.krt * (k3 * (a2 - e.pa) + z2 * Aa / M + rate) + Aa / C.rt * e.v * e.pa
    a5 = vb / C.krt * (k4 * (a3 - e.pb) - z2 * Ab / M - rate) - Ab / C.rt * e.v * e.pb
    assert ctrl.pa_d == pytest.approx(a2) and ctrl.pb_d == pytest.approx(a3)
    assert ctrl.flow_a == pytest.approx(a4, rel=1e-6) and ctrl.flow_b == pytest.approx(a5, rel=1e-6)


def test_pva_structure_dzc_and_siso_mapping():
    ctrl = controller("pva")
    kp, kv, ka, kvff, kaff, dzc = 350.0, 15.0, 0.5, 15.0, 1.1, 2.5
    r = Reference(0.010, 0.004, 0.02, 0.0)
    e = Estimate(0.0099, 0.003, 0.01, 3e5, 3e5)
    u_pva = kp * (r.y - e.y) - kv * e.v - ka * e.a + kvff * r.v + kaff * r.a
    assert u_pva > 0
    cmd = ctrl.step(0.0, r, e)
    assert cmd.as_tuple() == pytest.approx((u_pva + dzc, 0.0, 0.0, u_pva + dzc))   # 4.2.2, 4.2.1 (u ≥ 0)
    e = Estimate(0.0105, 0.003, 0.01, 3e5, 3e5)
    u_pva = kp * (r.y - e.y) - kv * e.v - ka * e.a + kvff * r.v + kaff * r.a
    assert u_pva < 0
    cmd = ctrl.step(0.0, r, e)
    assert cmd.as_tuple() == pytest.approx((0.0, -(u_pva - dzc), -(u_pva - dzc), 0.0))  # u < 0
    cmd = ctrl.step(0.0, Reference(0.02), Estimate(0.0))  # saturated
    assert cmd.as_tuple() == (5.0, 0.0, 0.0, 5.0)
    assert isinstance(ctrl, PvaController)


def test_gains_take_units_and_are_bounded():
    choice = build.choose_controller(SYSTEM, "pva", None, {"kp": "0.35 V/mm"}, None, SOURCE)
    assert choice.gains.kp_V_per_m == pytest.approx(350.0)
    with pytest.raises(ProfileError, match="kp"):
        build.choose_controller(SYSTEM, "pva", None, {"kp": "3 V/s"}, None, SOURCE)
    with pytest.raises(ProfileError, match="lambda"):
        build.choose_controller(SYSTEM, "inverse-dynamics", "simulation", {"lambda": -1}, None, SOURCE)
    choice = build.choose_controller(SYSTEM, "backstepping", "simulation", None, None, SOURCE)
    assert (choice.settings.gamma1, choice.settings.gamma2, choice.settings.gamma3) == (1.0, 1.0, 1.0)
    assert choice.settings.velocity_threshold_m_per_s == pytest.approx(1e-3)


# ---------------------------------------------------------------------------------------------
# The thesis report's bookkeeping (pneumo_cli.report): cases, flags, the status criterion
# ---------------------------------------------------------------------------------------------


def test_report_cases_and_transcribed_numbers():
    from pneumo_cli import report

    all_cases = report.cases()
    assert len(all_cases) == 8 + 16
    assert len({c.key for c in all_cases}) == len(all_cases)
    t441 = {(c.controller, c.trajectory): c.thesis_rmse_mm for c in all_cases if c.table == "4.4.1"}
    assert t441[("inverse-dynamics", "sine-2hz")] == 0.0640 and t441[("backstepping", "step-20mm")] == 0.0079
    t542 = {(c.controller, c.valves, c.frequency_Hz): c for c in all_cases if c.table == "5.4.2"}
    assert t542[("backstepping", "real", 4.0)].thesis_rmse_mm == 22.4924
    assert t542[("inverse-dynamics", "ideal", 3.0)].gains == "retuned"
    assert {c.trajectory for c in t542.values()} == {"sine-1hz"}
    with pytest.raises(ValueError):
        report.cases(["9.9.9"])
    assert not report.is_flagged(report.ratio(0.011, 0.0074))     # x1.49
    assert report.is_flagged(report.ratio(0.012, 0.0074))         # x1.62
    assert report.is_flagged(report.ratio(0.004, 0.0074))         # x0.54
    assert report.is_flagged(report.ratio(None, 0.0074))


def test_report_status_criterion():
    from pneumo_cli import report

    t = np.arange(0.0, 2.0, DT)
    y_ref = 0.0127 - 0.0075 * np.cos(2 * np.pi * t)
    good = {"t": t, "y_ref": y_ref, "y_true": y_ref + 1e-5, "y": y_ref}
    assert report.classify(good, 0.5, 0.0254, None)[0] == "ok"
    lost = {"t": t, "y_ref": y_ref, "y_true": y_ref + 0.003 * np.sin(40 * t), "y": y_ref}
    status, reason = report.classify(lost, 0.5, 0.0254, None)
    assert status == "oscillating/diverged" and "amplitude" in reason
    assert report.classify(good, 0.5, 0.0254, "position outside the stroke")[0] == "oscillating/diverged"
    stop = {"t": t, "y_ref": y_ref, "y_true": np.where(t > 1.5, 0.0, y_ref), "y": y_ref}
    assert report.classify(stop, 0.5, 0.0254, None)[0] == "oscillating/diverged"


def test_report_runs_one_case(tmp_path):
    from pneumo_cli import report

    case = next(c for c in report.cases(["4.4.1"]) if c.trajectory == "step-20mm" and c.controller == "backstepping")
    result = report.run_case(case, str(tmp_path))
    assert result.error is None and result.status == "ok"
    assert result.rmse_mm is not None and result.ratio == pytest.approx(result.rmse_mm / 0.0079)
    assert (tmp_path / case.key / "metrics.json").is_file()


def test_the_experiments_table_runs_on_a_simulated_rig():
    """Table 4.5.3 (on request): PVA, ID and BS with experiment gains against the rig's numbers,
    simulated with the full sensor chain."""
    from pneumo_cli import report

    rows = report.cases(["4.5.3"])
    assert len(rows) == 9 and {c.sensors for c in rows} == {"full"} and {c.gains for c in rows} == {"experiment"}
    assert {c.controller for c in rows} == {"pva", "inverse-dynamics", "backstepping"}
    assert report.TABLE_4_5_3[("pva", "sine-1hz")] == 0.9226
    assert [c.table for c in report.cases()] == ["4.4.1"] * 8 + ["5.4.2"] * 16  # the default tables


def test_the_other_cylinders_table_runs_each_case_on_its_own_system():
    from pneumo_cli import report

    rows = report.cases(["5.3"])
    assert len(rows) == 16 and {c.system for c in rows} == {"sm-6", "rm59104"}
    assert all(c.trajectory.startswith(c.system) for c in rows)
    unstable = [c for c in rows if c.thesis_rmse_mm is None]
    assert [(c.system, c.controller, c.trajectory) for c in unstable] == [("sm-6", "inverse-dynamics", "sm-6-sine-2hz")]
    assert report.thesis_text(unstable[0]) == "unstable" and report.ratio(0.1, None) is None
    assert len({c.key for c in rows}) == 16
