"""Physical checks of what otherwise only the golden step response guards: the trajectories'
derivatives, the observer's bandwidth, each chamber's calibration, the cylinder's areas.

Expected values are computed here from the thesis's numbers (transcribed below), not read back
from the code under test.
"""

from __future__ import annotations

import cmath
import math

import pytest

from pneumo_cli import registry
from pneumo_cli.build import build_friction, build_valves
from pneumo_cli.interfaces import RawSample
from pneumo_cli.physics import PlantConstants
from pneumo_cli.plant import Plant
from pneumo_cli.profiles.loader import load_system
from pneumo_cli.signals import SensorChain

# The 3SD-T of the thesis: bore 3/8 in, rod 1/8 in (3.3), calibrations 3.2.1-3.2.2, Kv of 4.2.3.
BORE_M, ROD_M = 9.525e-3, 3.175e-3
P0 = 101325.0
PRESSURE_A = (-0.3352e6, 0.7771e6)  # gauge Pa = gain * V + offset
PRESSURE_B = (-0.3352e6, 0.7738e6)
POSITION = (-0.00575, 0.0209)  # m = gain * V + offset
OBSERVER_GAIN = 200.0  # 1/s
RATE = 1000.0


# --- trajectories: derivatives against finite differences -------------------------------------

def trajectory(kind: str, **params):
    cls = registry.load("trajectories", kind)
    return cls(cls.Params.model_validate(params))


TRAJECTORIES = {
    "step": (dict(start=0.0027, height=0.020, rise_time=1.0, duration=3.0), [(0.0, 1.0), (1.0, 3.0)]),
    "ramp": (dict(start=0.0027, speed=0.005, duration=4.0), [(0.0, 4.0)]),
    "sine": (dict(centre=0.0127, amplitude=0.0075, frequency=1.0, duration=5.0), [(0.0, 0.5), (0.5, 5.0)]),
    "hold": (dict(position=0.0111, duration=2.0), [(0.0, 2.0)]),
}


def central(f, t, h):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("kind", list(TRAJECTORIES))
def test_trajectory_derivatives_match_finite_differences(kind):
    """v = dy/dt, a = dv/dt, j = da/dt inside every smooth piece (the sign of each included)."""
    params, pieces = TRAJECTORIES[kind]
    traj = trajectory(kind, **params)
    h = 1e-5
    scale = {"y": 0.0, "v": 0.0, "a": 0.0, "j": 0.0}
    for lo, hi in pieces:
        for i in range(1, 40):
            t = lo + (hi - lo) * i / 40
            ref = traj.at(t)
            fd_v = central(lambda s: traj.at(s).y, t, h)
            fd_a = central(lambda s: traj.at(s).v, t, h)
            fd_j = central(lambda s: traj.at(s).a, t, h)
            for name, exact, approx in (("v", ref.v, fd_v), ("a", ref.a, fd_a), ("j", ref.j, fd_j)):
                tolerance = 1e-6 * max(1.0, abs(exact)) + 1e-5 * abs(exact)
                assert exact == pytest.approx(approx, abs=tolerance), f"{kind} {name} at t={t}"
                scale[name] = max(scale[name], abs(exact))
    if kind in ("step", "sine"):
        assert scale["v"] > 0 and scale["a"] > 0 and scale["j"] > 0, "the test must exercise every derivative"
    if kind == "ramp":
        assert scale["v"] == pytest.approx(0.005) and scale["a"] == 0.0 and scale["j"] == 0.0
    if kind == "hold":
        assert scale == {"y": 0.0, "v": 0.0, "a": 0.0, "j": 0.0} and traj.at(1.3).y == 0.0111


def test_trajectories_are_continuous_where_their_pieces_meet():
    step = trajectory("step", **TRAJECTORIES["step"][0])
    sine = trajectory("sine", **TRAJECTORIES["sine"][0])
    eps = 1e-9
    for traj, t in ((step, 0.0), (step, 1.0), (sine, 0.0), (sine, 0.5)):
        before, after = traj.at(t - eps), traj.at(t + eps)
        assert after.y == pytest.approx(before.y, abs=1e-9) and after.v == pytest.approx(before.v, abs=1e-6)
    # The cycloid: starts and ends at rest, rises by the height, peak velocity 2h/T at mid-rise.
    assert step.at(0.0).y == pytest.approx(0.0027) and step.at(1.0).y == pytest.approx(0.0227)
    assert step.at(0.5).v == pytest.approx(2 * 0.020 / 1.0)
    assert step.at(0.5).y == pytest.approx(0.0027 + 0.010)
    # The sine: trough at 0, crest at half a period, then centre − A·cos(2πft).
    assert sine.at(0.0).y == pytest.approx(0.0127 - 0.0075) and sine.at(0.5).y == pytest.approx(0.0127 + 0.0075)
    assert sine.at(1.25).y == pytest.approx(0.0127 - 0.0075 * math.cos(2 * math.pi * 1.25))


# --- the observer: its pole is the profile's Kv ------------------------------------------------

def chain_for(mode: str = "observer", sets=()):
    system, _ = load_system("3sd-t", [("sensors.mode", mode), *sets])
    return SensorChain(system.sensors, system.gas.atmospheric_pressure_Pa, system.loop.rate_Hz), system


def position_volts(y: float) -> float:
    return (y - POSITION[1]) / POSITION[0]


def phasor(samples, w: float, dt: float, start: int) -> complex:
    """Least-squares fit of a·sin(wt) + b·cos(wt) + c over samples[start:]: the phasor a + ib
    (the signal is Im((a + ib)·e^{iwt}))."""
    import numpy as np

    k = np.arange(start, len(samples))
    basis = np.column_stack([np.sin(w * k * dt), np.cos(w * k * dt), np.ones(k.size)])
    (a, b, _), *_ = np.linalg.lstsq(basis, np.asarray(samples[start:]), rcond=None)
    return complex(a, b)


def steady_gain(chain, freq_Hz: float, field: str, amplitude_m: float = 1e-3, seconds: float = 1.0) -> complex:
    """Complex gain of the chain's ``field`` (v or a) against a position sine, in its steady state."""
    dt = 1.0 / RATE
    w = 2 * math.pi * freq_Hz
    n = int(round(max(seconds, 20 / freq_Hz) * RATE))
    chain.reset()
    out = []
    for k in range(n):
        y = 0.0127 + amplitude_m * math.sin(w * k * dt)
        out.append(getattr(chain.update(RawSample(pa_V=1.0, pb_V=1.0, y_V=position_volts(y))), field))
    return phasor(out, w, dt, n // 2) / amplitude_m


def lag_response(freq_Hz: float, pole_per_s: float) -> complex:
    """The thesis's discretisation of 4.2.3 (backward difference, exact first-order lag) at a pole."""
    dt = 1.0 / RATE
    alpha = math.exp(-pole_per_s * dt)
    z = cmath.exp(1j * 2 * math.pi * freq_Hz * dt)
    return (1 - alpha) * (1 - 1 / z) / dt / (1 - alpha / z)


@pytest.mark.parametrize("freq_Hz", [2.0, OBSERVER_GAIN / (2 * math.pi), 80.0])
def test_velocity_observer_has_its_pole_at_the_profiles_gain(freq_Hz):
    chain, system = chain_for()
    assert system.sensors.observer_gain_per_s == OBSERVER_GAIN
    measured = steady_gain(chain, freq_Hz, "v")
    expected = lag_response(freq_Hz, OBSERVER_GAIN)
    assert abs(measured) == pytest.approx(abs(expected), rel=2e-3)
    assert cmath.phase(measured) == pytest.approx(cmath.phase(expected), abs=2e-3)
    # The tolerance tells a pole 10 % off from the right one (at the higher frequencies).
    assert abs(abs(lag_response(freq_Hz, 1.1 * OBSERVER_GAIN)) - abs(expected)) > 2e-3 * abs(expected) or freq_Hz < 10


def test_velocity_observer_is_3_db_down_at_kv():
    """|v̂ / (jω y)| = 1/√2 at ω = Kv (4.2.4), to the discretisation's 2 %; and twice Kv moves it."""
    chain, _ = chain_for()
    w = OBSERVER_GAIN
    ratio = abs(steady_gain(chain, w / (2 * math.pi), "v")) / w
    assert ratio == pytest.approx(1 / math.sqrt(2), rel=0.02)
    faster, _ = chain_for(sets=[("sensors.observer_gain", "400 1/s")])
    ratio_faster = abs(steady_gain(faster, w / (2 * math.pi), "v")) / w
    assert ratio_faster == pytest.approx(1 / math.sqrt(1 + 0.25), rel=0.02)


def test_acceleration_is_the_observer_applied_twice():
    chain, _ = chain_for()
    f = 10.0
    measured = steady_gain(chain, f, "a")
    expected = lag_response(f, OBSERVER_GAIN) ** 2
    assert abs(measured) == pytest.approx(abs(expected), rel=3e-3)


def test_full_chain_lowpass_is_3_db_down_at_its_cutoff():
    """Butterworth 3.2.3 (200 Hz): a pressure tone at the cut-off comes out at 1/√2."""
    chain, system = chain_for("full")
    cutoff = system.sensors.lowpass.cutoff_Hz
    assert cutoff == 200.0
    dt = 1.0 / RATE
    chain.reset()
    out = []
    for k in range(2000):
        gauge = 0.3e6 + 0.05e6 * math.sin(2 * math.pi * cutoff * k * dt)
        volts = (gauge - PRESSURE_A[1]) / PRESSURE_A[0]
        out.append(chain.update(RawSample(pa_V=volts, pb_V=1.0, y_V=1.0)).pa)
    gain = abs(phasor(out, 2 * math.pi * cutoff, dt, 1000)) / 0.05e6
    assert gain == pytest.approx(1 / math.sqrt(2), rel=1e-3)


# --- calibrations: each chamber its own --------------------------------------------------------

@pytest.mark.parametrize("volts", [0.5, 1.0, 2.334, 3.7])
def test_each_sensor_uses_its_own_calibration(volts):
    chain, _ = chain_for()
    est = chain.update(RawSample(pa_V=volts, pb_V=volts, y_V=volts))
    assert est.pa == pytest.approx(PRESSURE_A[0] * volts + PRESSURE_A[1] + P0, abs=1e-6)
    assert est.pb == pytest.approx(PRESSURE_B[0] * volts + PRESSURE_B[1] + P0, abs=1e-6)
    assert est.pa - est.pb == pytest.approx(PRESSURE_A[1] - PRESSURE_B[1], abs=1e-6)  # 3.3 kPa apart, always
    assert est.y == pytest.approx(POSITION[0] * volts + POSITION[1], abs=1e-12)


def test_channels_are_not_crossed_with_different_calibrations():
    sets = [("sensors.pressure_b.gain", "-0.5 MPa/V"), ("sensors.pressure_b.offset", "0.9 MPa"),
            ("sensors.position.gain", "0.004 m/V"), ("sensors.position.offset", "0.001 m")]
    chain, _ = chain_for(sets=sets)
    est = chain.update(RawSample(pa_V=1.5, pb_V=0.8, y_V=2.0))
    assert est.pa == pytest.approx(PRESSURE_A[0] * 1.5 + PRESSURE_A[1] + P0)
    assert est.pb == pytest.approx(-0.5e6 * 0.8 + 0.9e6 + P0)
    assert est.y == pytest.approx(0.004 * 2.0 + 0.001)


def test_the_simulator_produces_each_chambers_volts_from_its_own_calibration():
    """SimBackend inverts each calibration: the volts it reads out calibrate back to the plant's
    true, and different, chamber pressures (checked with the thesis's lines, not the code's)."""
    from pneumo_cli.build import build_backend

    system, _ = load_system("3sd-t", [("initial.pressure_a", "0.45 MPa"), ("initial.pressure_b", "0.25 MPa"),
                                      ("initial.position", "7 mm")])
    backend = build_backend(system, 0.007)
    backend.open()
    raw = backend.read()
    assert PRESSURE_A[0] * raw.pa_V + PRESSURE_A[1] + P0 == pytest.approx(0.45e6, abs=1e-3)
    assert PRESSURE_B[0] * raw.pb_V + PRESSURE_B[1] + P0 == pytest.approx(0.25e6, abs=1e-3)
    assert POSITION[0] * raw.y_V + POSITION[1] == pytest.approx(0.007, abs=1e-12)


# --- the cylinder: areas from bore and rod, as the plant uses them -----------------------------

AREA_A = math.pi * BORE_M**2 / 4
AREA_ROD = math.pi * ROD_M**2 / 4
AREA_B = AREA_A - AREA_ROD


def test_areas_from_bore_and_rod():
    system, _ = load_system("3sd-t")
    c = PlantConstants(system)
    assert c.area_a == pytest.approx(AREA_A, rel=1e-12) and c.area_a == pytest.approx(7.1256e-5, rel=1e-4)
    assert c.area_rod == pytest.approx(AREA_ROD, rel=1e-12)
    assert c.area_b == pytest.approx(AREA_B, rel=1e-12) and c.area_b == pytest.approx(6.3338e-5, rel=1e-4)


def make_plant(integrator: str = "rk2", sets=()):
    system, _ = load_system("3sd-t", list(sets))
    return Plant(PlantConstants(system), build_valves(system), build_friction(system), 1e-4, integrator), system


@pytest.mark.parametrize("integrator", ["rk2", "rk4", "euler"])
def test_the_plant_moves_the_piston_with_these_areas(integrator):
    """Valves shut, piston sliding: each chamber keeps P·V^κ with V from *our* areas (3.3.8–3.3.9),
    and the acceleration at the start is the force balance 3.3.18 with those areas."""
    plant, system = make_plant(integrator)
    y0, pa0, pb0 = 0.005, 0.5e6, 0.15e6
    plant.reset(y0, pa0, pb0, v=0.01)  # sliding outward at 10 mm/s
    f = system.friction
    stribeck = f.coulomb_N + (f.static_N - f.coulomb_N) * math.exp(-(0.01 / f.stribeck_velocity_m_per_s) ** 2)
    friction = stribeck + f.viscous_N_s_per_m * 0.01
    force = pa0 * AREA_A - pb0 * AREA_B - P0 * AREA_ROD - friction
    assert plant.accel == pytest.approx(force / system.load.moving_mass_kg, rel=1e-9)
    # ... and the integrator (each one, the Heun fast path included) applies that force over a sub-step.
    plant.advance(0.0, 0.0, 0.0, 0.0, 1e-4)
    assert (plant.v - 0.01) / 1e-4 == pytest.approx(force / system.load.moving_mass_kg, rel=5e-3)
    plant.reset(y0, pa0, pb0, v=0.01)
    kappa = 1.4
    dead_a, dead_b, stroke = 5.52e-6, 4.81e-6, 25.4e-3

    def invariants():
        return (plant.pa * (AREA_A * plant.y + dead_a) ** kappa,
                plant.pb * (AREA_B * (stroke - plant.y) + dead_b) ** kappa)

    before = invariants()
    rel = 1e-6 if integrator != "euler" else 2e-3
    hit_the_stop = False
    for _ in range(300):  # through the impact on the extended end stop (inelastic, P·V^κ kept)
        plant.advance(0.0, 0.0, 0.0, 0.0, 1e-3)
        after = invariants()
        assert after[0] == pytest.approx(before[0], rel=rel) and after[1] == pytest.approx(before[1], rel=rel)
        hit_the_stop = hit_the_stop or plant.y == stroke
    assert plant.y - y0 > 3e-3 and hit_the_stop, "the piston must have travelled to the stop for the check to mean anything"


def test_balanced_pressures_give_zero_net_force_with_the_rod():
    """The initial state of a run: mid-range pressures (4.3.19) with P_a·A_a = P_b·A_b + P0·A_rod."""
    system, _ = load_system("3sd-t")
    pa, pb = PlantConstants(system).balanced_pressures()
    assert pa * AREA_A - pb * AREA_B - P0 * AREA_ROD == pytest.approx(0.0, abs=1e-9)
    assert pa + pb == pytest.approx(0.65e6 + P0)  # on the mid-range line P_a + P_b = P_s + P_0
