"""One law, one home: identification evaluates the laws the plant and the plugins use, and the
plant's inlined fast path is pinned to the shared functions it copies.

Each test compares the forms on many points (random states of the 3sd-t rig, both signs, the
edges of each branch): the array forms of identification against the scalar ones of the loop,
and the plant's inlined Heun step against the same step written with the shared functions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumo_cli import identify, physics, registry
from pneumo_cli.build import build_friction, build_valves
from pneumo_cli.identify import recordings
from pneumo_cli.physics import PlantConstants
from pneumo_cli.plant import STUCK, Plant
from pneumo_cli.profiles.loader import load_system
from pneumo_cli.signals import Calibration

SYSTEM, _ = load_system("3sd-t")
C = PlantConstants(SYSTEM)
F = SYSTEM.friction
RNG = np.random.default_rng(20261221)


def _velocities() -> np.ndarray:
    """Both signs, from creep to beyond the fastest stroke, around vs, and zero."""
    vs = F.stribeck_velocity_m_per_s
    edges = np.array([0.0, 1e-9, -1e-9, vs, -vs, 0.5 * vs, -2 * vs])
    return np.concatenate([edges, RNG.uniform(-0.4, 0.4, 500), RNG.uniform(-3 * vs, 3 * vs, 500)])


# --- Stribeck 3.5.1 --------------------------------------------------------------------------


def test_identification_fits_with_the_one_stribeck_law():
    v = _velocities()
    params = (F.coulomb_N, F.static_N, F.viscous_N_s_per_m, F.stribeck_velocity_m_per_s)
    array = physics.stribeck_friction_array(v, *params)
    assert np.array_equal(identify.stribeck(params, v), array)  # a reordering wrapper, nothing more
    excess, inv_vs = F.static_N - F.coulomb_N, 1.0 / F.stribeck_velocity_m_per_s
    for x, expected in zip(v, array):
        direction = 1.0 if x > 0 else -1.0 if x < 0 else 0.0
        assert physics.stribeck_friction(float(x), direction, F.coulomb_N, excess, inv_vs, F.viscous_N_s_per_m) == pytest.approx(
            float(expected), rel=1e-13, abs=1e-13)


@pytest.mark.parametrize("vs", [0.003, 0.012, 0.098, 0.3])
def test_the_regressors_of_the_linear_start_are_the_law(vs):
    """3.5.1 for a fixed vs is linear in (Fc, Fs − Fc, Fv) with these three regressors; the linear
    start of the friction fit solves for them."""
    v = _velocities()
    r0, r1, r2 = physics.stribeck_regressors(v, vs)
    for fc, fs, fv in ((3.15, 5.66, 5.68), (0.0, 2.0, 0.0), (4.0, 4.0, 15.0), (1.0, 9.0, 0.5)):
        linear = fc * r0 + (fs - fc) * r1 + fv * r2
        assert np.allclose(linear, physics.stribeck_friction_array(v, fc, fs, fv, vs), rtol=1e-13, atol=1e-13)
    # and they are its derivatives in those parameters (central differences)
    h = 1e-6
    for k, column in enumerate((r0, r1, r2)):
        step = np.zeros(3)
        step[k] = h
        plus = physics.stribeck_friction_array(v, 3.0 + step[0], 5.0 + step[0] + step[1], 6.0 + step[2], vs)
        minus = physics.stribeck_friction_array(v, 3.0 - step[0], 5.0 - step[0] - step[1], 6.0 - step[2], vs)
        assert np.allclose((plus - minus) / (2 * h), column, atol=1e-7)


def test_the_plants_inlined_heun_step_is_the_shared_laws():
    """Plant._advance_heun_static inlines 3.5.1 (physics.stribeck_friction), F_ext
    (PlantConstants.external_force), the volumes 3.3.8–3.3.9 and 3.3.10–3.3.11. One sub-step of it,
    sliding clear of the stops, equals Heun's step written with the shared functions."""
    valves, friction = build_valves(SYSTEM), build_friction(SYSTEM)
    assert friction.stribeck_terms() is not None  # the inlined branch is the one under test
    fc, excess, inv_vs, fv = friction.stribeck_terms()
    h = 1e-4
    compared = 0
    for _ in range(300):
        plant = Plant(C, valves, friction, h, "rk2")
        y = float(RNG.uniform(0.2, 0.8) * C.stroke)
        v = float(RNG.choice([-1, 1]) * RNG.uniform(0.01, 0.3))
        pa, pb = (float(x) for x in RNG.uniform(C.atmosphere + 2e4, C.supply - 2e4, 2))
        u = [float(x) for x in RNG.uniform(0.0, 5.0, 4)]
        plant.reset(y, pa, pb, v)
        plant.advance(*u, h)
        q = [plant._flow_at[i](u[i]) for i in range(4)]

        def rates(y, v, pa, pb, mode, q=q):
            flows = [(qi(p) if qi else 0.0) for qi, p in zip(q, (pa, pa, pb, pb))]
            va, vb = C.volume_a(y), C.volume_b(y)
            # 3.3.10–3.3.11 with the net flows 3.3.12–3.3.13
            dpa = (C.krt * (flows[0] - flows[1]) - C.kappa * C.area_a * pa * v) / va
            dpb = (C.krt * (flows[2] - flows[3]) + C.kappa * C.area_b * pb * v) / vb
            force = C.external_force(pa, pb) - physics.stribeck_friction(v, mode, fc, excess, inv_vs, fv)
            return v, force / C.mass, dpa, dpb

        mode = 1.0 if v > 0 else -1.0
        k1 = rates(y, v, pa, pb, mode)
        state = (y, v, pa, pb)
        euler = tuple(s + h * k for s, k in zip(state, k1))
        k2 = rates(*euler, mode)
        expected = tuple(s + 0.5 * h * (a + b) for s, a, b in zip(state, k1, k2))
        if plant.mode == STUCK or expected[1] * mode <= 0.0:
            continue  # stuck or reversed in the step: the stick/slip rules apply, not the law alone
        compared += 1
        got = (plant.y, plant.v, plant.pa, plant.pb)
        for name, a, b, scale in zip(("y", "v", "pa", "pb"), got, expected, (C.stroke, 0.3, C.supply, C.supply)):
            assert a == pytest.approx(b, rel=1e-12, abs=1e-12 * scale), name
    assert compared > 250


# --- chamber 3.3.10 / 3.4.2 and the force balance 3.5.3 ---------------------------------------


@pytest.mark.parametrize("valve", [1, 2, 3, 4])
def test_the_flow_identification_measures_inverts_the_plants_chamber_law(valve):
    """3.4.2 is 3.3.10 at v = 0 solved for the flow: the pressure rate the plant integrates for a
    held piston, through PlantConstants.held_chamber_flow, gives back the valve's flow."""
    valves, friction = build_valves(SYSTEM), build_friction(SYSTEM)
    chamber_a = valve in (1, 2)
    y = C.stroke if chamber_a else 0.0
    for _ in range(200):
        u = [0.0] * 4
        u[valve - 1] = float(RNG.uniform(1.7, 5.0))
        pa, pb = (float(x) for x in RNG.uniform(C.atmosphere + 1e3, C.supply - 1e3, 2))
        plant = Plant(C, valves, friction, 1e-4, "rk4")
        plant.reset(y, pa, pb)
        plant._held = tuple(u)
        plant._q = tuple(plant._flow_at[i](u[i]) for i in range(4))
        _, _, dpa, dpb, _ = plant._rates(y, 0.0, pa, pb, 0.0, STUCK, *plant._q)
        flows = plant.valve_flows()
        net = flows[0] - flows[1] if chamber_a else flows[2] - flows[3]
        volume = C.volume_a(y) if chamber_a else C.volume_b(y)
        measured = C.held_chamber_flow(volume, dpa if chamber_a else dpb)
        assert measured == pytest.approx(net, rel=1e-12, abs=1e-18)
    rates = RNG.uniform(-1e6, 1e6, 50)
    assert np.array_equal(C.held_chamber_flow(C.volume_a(C.stroke), rates),
                          [C.held_chamber_flow(C.volume_a(C.stroke), float(r)) for r in rates])


def test_the_force_balance_uses_the_loops_external_force():
    pa, pb = RNG.uniform(C.atmosphere, C.supply, (2, 400))
    array = C.external_force(pa, pb)
    assert np.array_equal(array, [C.external_force(float(a), float(b)) for a, b in zip(pa, pb)])


# --- bipolynomial 3.4.9 and sectional 3.4.5 ---------------------------------------------------


def test_identification_evaluates_the_one_bipolynomial():
    assert identify.bipolynomial is physics.bipolynomial
    from pneumo_cli.identify import valves

    assert valves.bipolynomial is physics.bipolynomial


def _sectional(valve: int, charging: bool):
    cls = registry.load("valve_models", "sectional")
    block = SYSTEM.valves.v1.model_blocks["sectional"]  # the thesis gives valve 1's
    return cls(SYSTEM.valves.as_list[valve - 1], cls.Params.model_validate(block), SYSTEM.gas, charging)


@pytest.mark.parametrize("charging", [True, False])
def test_the_sectional_fit_regresses_on_the_plugins_pressure_terms(charging):
    """Below the cap, the plugin's flow is the fitted area times the pressure term identification
    fits the area on: A11(u)·low_opening_term (region 1), A12(u)·high_opening_term (region 2 and
    exhausting)."""
    model = _sectional(1 if charging else 2, charging)
    cls = type(model)
    ps, p0 = SYSTEM.gas.supply_pressure_Pa, SYSTEM.gas.atmospheric_pressure_Pa
    u = RNG.uniform(model.dead_zone + 1e-3, model.max_voltage, 3000)
    p = RNG.uniform(p0 - 2e4, ps + 2e4, 3000)
    low = cls.low_opening_term(u, p, (model._pf1, model._pf0))
    high = cls.high_opening_term(p, charging, ps, p0)
    compared = 0
    for uk, pk, lk, hk in zip(u, p, low, high):
        m = model.flow(float(uk), float(pk))
        if m >= model.max_flow or m == 0.0:
            continue
        compared += 1
        if charging and uk <= model.breakpoint:
            area = ((model._l3 * uk + model._l2) * uk + model._l1) * uk + model._l0
            assert m == pytest.approx(area * lk, rel=1e-13)
        else:
            assert m == pytest.approx((model._h1 * uk + model._h0) * hk, rel=1e-13)
    assert compared > 1000
    # No flow where the plugin's pressure limits say none: the terms are zero there too.
    assert np.all(cls.high_opening_term(np.array([ps, ps + 1e4] if charging else [p0, p0 - 1e4]), charging, ps, p0) == 0.0)


# --- sensor calibration 3.2.1 -----------------------------------------------------------------


def test_raw_volts_are_converted_by_the_loops_calibration():
    cal = Calibration(SYSTEM.sensors, SYSTEM.gas.atmospheric_pressure_Pa)
    volts = RNG.uniform(-5.0, 5.0, 300)
    for key, scalar in (("y", cal.position), ("pa", cal.pressure_a), ("pb", cal.pressure_b)):
        array = recordings._calibrated(cal, key, volts)
        assert np.array_equal(array, [scalar(float(x)) for x in volts])
    assert not math.isclose(cal.pa_offset, SYSTEM.sensors.pressure_a.offset_Pa)  # P0 is added (3.2.1)
