"""The plant as physics: invariants and closed-form cases (chapter 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumo_cli.session import RunRequest, execute, prepare

DT = 1e-3


def advance(plant, u, seconds):
    for _ in range(int(round(seconds / DT))):
        plant.advance(*u, DT)


def test_closed_valves_and_stuck_piston_keep_both_pressures(make_plant):
    plant = make_plant()
    c = plant.constants
    pa, pb = c.balanced_pressures()
    plant.reset(0.0127, pa, pb)
    advance(plant, (0.0, 0.0, 0.0, 0.0), 1.0)
    assert plant.pa == pytest.approx(pa, rel=0, abs=1e-9)
    assert plant.pb == pytest.approx(pb, rel=0, abs=1e-9)
    assert plant.y == 0.0127 and plant.v == 0.0


@pytest.mark.parametrize("friction", ["stribeck", "lugre"])
def test_moving_piston_with_closed_valves_is_adiabatic(make_plant, friction):
    """P·V^K stays constant in each chamber (3.3.10–3.3.11 with zero mass flow)."""
    plant = make_plant(friction=friction)
    c = plant.constants
    plant.reset(0.005, 0.5e6, 0.15e6)  # F_ext ≈ 26 N > Fs: the piston extends, compressing B
    k = c.kappa
    inv_a = plant.pa * c.volume_a(plant.y) ** k
    inv_b = plant.pb * c.volume_b(plant.y) ** k
    y0 = plant.y
    for _ in range(300):  # the run includes the impact on the extended stop
        plant.advance(0.0, 0.0, 0.0, 0.0, DT)
        assert plant.pa * c.volume_a(plant.y) ** k == pytest.approx(inv_a, rel=1e-6)
        assert plant.pb * c.volume_b(plant.y) ** k == pytest.approx(inv_b, rel=1e-6)
    assert plant.y - y0 > 2e-3, "the piston must actually have moved for this test to mean anything"


def test_no_flow_in_the_dead_zone(make_plant, system):
    plant = make_plant()
    c = plant.constants
    pa, pb = 0.3e6, 0.3e6 * c.area_a / c.area_b * 0.98  # below breakaway, far from both limits
    plant.reset(0.0127, pa, pb)
    assert abs(plant.external_force()) < system.friction.static_N
    dead = min(v.dead_zone_V for v in system.valves.as_list)
    advance(plant, (dead, dead, dead, dead), 0.5)
    assert plant.pa == pytest.approx(pa, abs=1e-9) and plant.pb == pytest.approx(pb, abs=1e-9)
    assert plant.valve_flows() == (0.0, 0.0, 0.0, 0.0)


def test_fixed_volume_filling_matches_the_closed_form(make_plant):
    """Ideal valve (constant flow k·u): at the extended stop V_a is fixed, so
    P_a(t) = P_a0 + K·R·T·ṁ·t / V_a exactly (3.3.10 with ẏ = 0)."""
    plant = make_plant(valve_model="ideal")
    c = plant.constants
    plant.reset(c.stroke, 0.2e6, 0.2e6)  # pushing into the extended stop: held there
    u = 0.05
    flow = plant.valves[0].flow(u, 0.2e6)
    assert flow > 0
    advance(plant, (u, 0.0, 0.0, 0.0), 0.05)
    expected = 0.2e6 + c.krt * flow * 0.05 / c.volume_a(c.stroke)
    assert plant.y == c.stroke
    assert expected < c.supply
    assert plant.pa == pytest.approx(expected, rel=1e-9)


def test_charging_stops_at_supply_pressure(make_plant):
    plant = make_plant()
    c = plant.constants
    plant.reset(c.stroke, 0.2e6, 0.2e6)
    history = []
    for _ in range(2000):
        plant.advance(5.0, 0.0, 0.0, 0.0, DT)
        history.append(plant.pa)
    history = np.array(history)
    assert np.all(np.diff(history) >= -1e-6), "charging never lowers the pressure"
    assert history.max() <= c.supply * (1 + 1e-4)
    assert history[-1] == pytest.approx(c.supply, rel=2e-3)
    assert plant.valves[0].flow(5.0, c.supply) == 0.0


@pytest.mark.parametrize("fraction", [0.0, 0.5, 0.95])
def test_piston_below_stiction_does_not_move(make_plant, system, fraction):
    plant = make_plant()
    c = plant.constants
    fs = system.friction.static_N
    pb = 0.3e6
    pa = (pb * c.area_b + c.atmosphere * c.area_rod + c.load_force + fraction * fs) / c.area_a
    plant.reset(0.0127, pa, pb)
    assert plant.external_force() == pytest.approx(fraction * fs, abs=1e-9)
    advance(plant, (0.0, 0.0, 0.0, 0.0), 1.0)
    assert plant.y == 0.0127 and plant.v == 0.0


@pytest.mark.parametrize("sign", [1, -1])
def test_piston_above_stiction_breaks_away_in_the_force_direction(make_plant, system, sign):
    plant = make_plant()
    c = plant.constants
    pb = 0.3e6
    pa = (pb * c.area_b + c.atmosphere * c.area_rod + sign * 1.2 * system.friction.static_N) / c.area_a
    plant.reset(0.0127, pa, pb)
    advance(plant, (0.0, 0.0, 0.0, 0.0), 0.02)
    assert sign * (plant.y - 0.0127) > 1e-6


def test_lugre_block_below_stiction_only_presliding(make_plant, system):
    plant = make_plant(friction="lugre")
    c = plant.constants
    fs = system.friction.static_N
    pb = 0.3e6
    pa = (pb * c.area_b + c.atmosphere * c.area_rod + 0.5 * fs) / c.area_a
    plant.reset(0.0127, pa, pb)
    advance(plant, (0.0, 0.0, 0.0, 0.0), 0.5)
    sigma0 = plant.friction.sigma0
    # The bristles deflect by about F/σ0 and then hold: no sliding.
    assert abs(plant.y - 0.0127) < 2.0 * fs / sigma0
    assert abs(plant.v) < 1e-5


def test_lugre_steady_sliding_follows_the_stribeck_curve(make_plant):
    plant = make_plant(friction="lugre")
    f = plant.friction
    for v in (0.005, 0.05, 0.2, -0.1):
        z = 0.0
        for _ in range(20000):  # relax the bristles at constant velocity for 0.2 s (explicit, stable step)
            z += 1e-5 * f.bristle_rate(z, v)
        assert f.force(z, f.bristle_rate(z, v), v) == pytest.approx(f.steady_force(v), rel=1e-3)


def test_end_stops_hold_while_pushed(make_plant):
    plant = make_plant()
    c = plant.constants
    plant.reset(0.0, 0.12e6, 0.6e6)  # pushing hard into the retracted stop
    advance(plant, (0.0, 0.0, 0.0, 0.0), 0.5)
    assert plant.y == 0.0 and plant.v == 0.0
    plant.reset(c.stroke - 1e-4, 0.6e6, 0.12e6)
    advance(plant, (0.0, 0.0, 0.0, 0.0), 0.5)
    assert plant.y == c.stroke and plant.v == 0.0


def _open_loop_positions(tmp_path, substep, friction="stribeck"):
    request = RunRequest(
        profile="3sd-t", ctrl="open-loop", traj="step-20mm", plots=False, out=tmp_path / f"run-{substep}-{friction}",
        set=[("backend.sim.substep", substep), ("friction.model", friction)], duration=3.0,
    )
    outcome = execute(prepare(request), request.out, plots=False)
    assert outcome.result.stop_reason is None
    return outcome.result.recorder.as_arrays()["y_true"]


@pytest.mark.parametrize("friction", ["stribeck", "lugre"])
def test_halving_the_substep_changes_the_open_loop_run_by_little(tmp_path, system, friction):
    coarse = _open_loop_positions(tmp_path, 1e-4, friction)
    fine = _open_loop_positions(tmp_path, 5e-5, friction)
    assert np.ptp(fine) > 0.5 * system.cylinder.stroke_m, "the open-loop run must sweep the stroke"
    assert np.max(np.abs(coarse - fine)) < 0.001 * system.cylinder.stroke_m  # 0.1 % of the stroke


def test_vertical_orientation_adds_the_weight(make_plant, system):
    plant = make_plant(overrides=[("load.orientation", "vertical")])
    assert plant.constants.load_force == pytest.approx(system.load.moving_mass_kg * 9.81)
    pa, pb = plant.constants.balanced_pressures()
    assert plant.constants.external_force(pa, pb) == pytest.approx(0.0, abs=1e-9)
    assert math.isclose(plant.constants.supply - pa, pb - plant.constants.atmosphere, rel_tol=1e-12)


def test_the_plants_per_tick_valve_functions_equal_the_valve_models(make_plant):
    """The integrator uses ``flow_at(u)`` (the fit collapsed at the held voltage): it must be the
    same function as ``flow(u, p)``, with ``None`` only where the valve passes nothing."""
    plant = make_plant()
    for valve in plant.valves:
        for u in np.linspace(0.0, 5.5, 56):
            q = valve.flow_at(float(u))
            for p in np.linspace(0.09e6, 0.7e6, 62):
                expected = valve.flow(float(u), float(p))
                got = 0.0 if q is None else q(float(p))
                assert got == pytest.approx(expected, rel=1e-9, abs=1e-15)


def test_plant_overrides_make_a_model_mismatch(tmp_path):
    """backend.sim.plant changes the simulated cylinder only: the controller keeps the profile's
    mass (the payload study of 5.2.1), so a heavier plant tracks worse than a matched one."""
    from pneumo_cli.errors import ProfileError

    def rmse(*sets):
        request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="sine-1hz", gains="simulation", plots=False,
                             out=tmp_path / f"r{len(list(tmp_path.iterdir()))}", duration=2.0, set=list(sets))
        prepared = prepare(request)
        outcome = execute(prepared, request.out, plots=False)
        return prepared, outcome.metrics["rmse_mm"]

    prepared, matched = rmse()
    assert prepared.backend.constants.mass == pytest.approx(1.532)
    prepared, heavier = rmse(("backend.sim.plant.load.moving_mass", "2.326 kg"))
    assert prepared.backend.constants.mass == pytest.approx(2.326)
    assert prepared.controller.constants.mass == pytest.approx(1.532)  # the model keeps the profile's
    assert heavier != matched
    with pytest.raises(ProfileError, match=r"backend\.sim\.plant\.load\.moving_mass"):
        rmse(("backend.sim.plant.load.moving_mass", "3 m"))


@pytest.mark.parametrize("traj", ["step-20mm", "sine-1hz"])
def test_the_heun_fast_path_equals_the_generic_integrator(tmp_path, traj):
    """The default integration (Heun, Stribeck) runs an inlined copy of the rates: it must give the
    generic path's closed-loop run to round-off."""
    def run(generic):
        request = RunRequest(profile="3sd-t", ctrl="backstepping", traj=traj, gains="simulation", plots=False,
                             out=tmp_path / f"{traj}-{generic}", duration=2.0)
        prepared = prepare(request)
        prepared.backend.plant.generic_only = generic
        return execute(prepared, request.out, plots=False).result.recorder.as_arrays()

    fast, generic = run(False), run(True)
    for name in ("y_true", "v_true", "pa_true", "pb_true", "u1", "u2", "u3", "u4"):
        scale = max(np.max(np.abs(generic[name])), 1e-12)
        assert np.max(np.abs(fast[name] - generic[name])) <= 1e-9 * scale, name
