"""Identification on data pneumo's plant did not generate, through the `pneumo identify` command.

The recordings are written here from closed-form models with parameters of our own choosing, not
the profile's: for the valves, a chamber held at an end stop and charged or exhausted by a flow law
whose pressure trace integrates in closed form (a tanh); for friction, a prescribed piston motion
with the chamber-B pressure that the force balance 3.5.3 demands under a chosen Stribeck law.
The identified values must come back to those parameters (here they do to 0.01-0.5 %; the
tolerances are 0.5 % of the largest flow and 2-5 % on the friction parameters).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# The 3sd-t geometry and gas (the thesis's numbers), which the identifier takes from --profile 3sd-t.
P0, PS = 101325.0, 0.65e6
KRT = 1.4 * 287.0 * 293.15
AREA_A = math.pi * 9.525e-3**2 / 4
AREA_ROD = math.pi * 3.175e-3**2 / 4
AREA_B = AREA_A - AREA_ROD
STROKE, DEAD_A, DEAD_B, MASS = 25.4e-3, 5.52e-6, 4.81e-6, 1.532
DEAD_ZONE = 1.6
RATE = 1000.0
COLUMNS = ("t", "y", "pa", "pb", "u1", "u2", "u3", "u4")
ENV = {**os.environ, "COLUMNS": "120", "NO_COLOR": "1"}


def write_log(folder: Path, columns: dict[str, np.ndarray]) -> Path:
    folder.mkdir(parents=True)
    table = np.column_stack([columns[name] for name in COLUMNS])
    np.savetxt(folder / "log.csv", table, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.12g")
    return folder


def pneumo_json(*args) -> dict:
    result = subprocess.run([sys.executable, "-m", "pneumo_cli", *map(str, args), "--json"], capture_output=True,
                            text=True, env=ENV, timeout=300)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


# --- valves ------------------------------------------------------------------------------------

# Our own flow laws (not the profile's): charging m = K·(u − dz)·(1 − q²), exhausting
# m = K·(u − dz)·q·(2 − q), q = (P − P0)/(Ps − P0); both lie in the bipolynomial family 3.4.9.
FLOW_GAIN = {1: 5.0e-5, 2: 4.2e-5, 3: 6.1e-5, 4: 3.3e-5}  # kg/(s·V)
VOLTAGES = (2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)


def chamber_volume(valve: int) -> float:
    """The measured chamber at its end stop: A at the extended stop, B at the retracted one."""
    return AREA_A * STROKE + DEAD_A if valve in (1, 2) else AREA_B * STROKE + DEAD_B


def true_flow(valve: int, u, p):
    q = (np.asarray(p) - P0) / (PS - P0)
    shape = 1 - q * q if valve in (1, 3) else q * (2 - q)
    return FLOW_GAIN[valve] * (np.asarray(u) - DEAD_ZONE) * shape


def valve_run(folder: Path, valve: int, u: float, duration: float = 2.0, step_at: float = 0.1) -> Path:
    """dq/dt = ±c·(shape) with c = KRT/V · K(u − dz)/(Ps − P0): q = tanh(c·τ) when charging from P0,
    q = 1 − tanh(c·τ) when exhausting from Ps (τ = time since the step)."""
    t = np.arange(int(duration * RATE)) / RATE
    tau = np.clip(t - step_at, 0.0, None)
    c = KRT / chamber_volume(valve) * FLOW_GAIN[valve] * (u - DEAD_ZONE) / (PS - P0)
    q = np.tanh(c * tau) if valve in (1, 3) else 1.0 - np.tanh(c * tau)
    p = P0 + (PS - P0) * q
    other = np.full_like(t, P0)
    columns = {"t": t, "y": np.full_like(t, STROKE if valve in (1, 2) else 0.0),
               "pa": p if valve in (1, 2) else other, "pb": p if valve in (3, 4) else other}
    for i in range(1, 5):
        columns[f"u{i}"] = np.where(t >= step_at, u, 0.0) if i == valve else np.zeros_like(t)
    return write_log(folder, columns)


@pytest.mark.parametrize("valve", [1, 2, 3, 4])
def test_valve_identification_recovers_an_analytic_flow_law(tmp_path, valve):
    runs = [valve_run(tmp_path / f"v{valve}-{u:.1f}V", valve, u) for u in VOLTAGES]
    result = pneumo_json("identify", "valve", *runs, "--valve", valve, "--profile", "3sd-t")
    assert result["valve"] == valve and result["voltages_V"] == list(VOLTAGES)
    low, high = result["pressure_range_Pa"]
    u, p = np.meshgrid(np.linspace(2.0, 5.0, 13), np.linspace(low, high, 25))
    a, b, c, d, e, f, g, h, i = result["coefficients"]
    fitted = (a + (b + c * p) * p) + (d + (e + f * p) * p) * u + (g + (h + i * p) * p) * u * u  # 3.4.9
    truth = true_flow(valve, u, p)
    top = float(np.max(truth))
    assert np.max(np.abs(fitted - truth)) < 0.005 * top, f"valve {valve}: worst {np.max(np.abs(fitted - truth)) / top:.2%}"
    assert result["max_flow_kg_per_s"] == pytest.approx(top, rel=0.005)
    # The range is the one the law spans (the 10 kPa margin at the pressure it drives towards).
    assert (high - low) > 0.6 * (PS - P0)


# --- friction ----------------------------------------------------------------------------------

FRICTION = {"coulomb_N": 2.0, "static_N": 4.0, "viscous_N_s_per_m": 8.0, "stribeck_velocity_m_per_s": 0.03}


def friction_force(v):
    fc, fs, fv, vs = (FRICTION[k] for k in ("coulomb_N", "static_N", "viscous_N_s_per_m", "stribeck_velocity_m_per_s"))
    return np.sign(v) * (fc + (fs - fc) * np.exp(-(v / vs) ** 2)) + fv * v  # 3.5.1, sliding


def friction_run(folder: Path, freq_Hz: float, amplitude_m: float, seconds: float = 4.0) -> Path:
    """y = mid-stroke + A·sin(2πft); P_a a slow wave of our choosing; P_b from 3.5.3:
    P_a·A_a − P_b·A_b − P0·A_rod − M·a = F_f(v)."""
    t = np.arange(int(seconds * RATE)) / RATE
    w = 2 * math.pi * freq_Hz
    y = STROKE / 2 + amplitude_m * np.sin(w * t)
    v = amplitude_m * w * np.cos(w * t)
    a = -amplitude_m * w * w * np.sin(w * t)
    pa = 0.35e6 + 0.04e6 * np.sin(2 * math.pi * 0.7 * t)
    pb = (pa * AREA_A - P0 * AREA_ROD - MASS * a - friction_force(v)) / AREA_B
    zeros = np.zeros_like(t)
    return write_log(folder, {"t": t, "y": y, "pa": pa, "pb": pb, "u1": zeros, "u2": zeros, "u3": zeros, "u4": zeros})


def test_friction_identification_recovers_a_stribeck_law_from_prescribed_motion(tmp_path):
    runs = [friction_run(tmp_path / f"f{f:g}", f, amp) for f, amp in ((0.3, 8e-3), (1.0, 6e-3), (2.5, 8e-3), (5.0, 8e-3))]
    result = pneumo_json("identify", "friction", *runs, "--profile", "3sd-t")
    assert result["converged"]
    assert result["coulomb_N"] == pytest.approx(FRICTION["coulomb_N"], rel=0.02)
    assert result["static_N"] == pytest.approx(FRICTION["static_N"], rel=0.02)
    assert result["viscous_N_s_per_m"] == pytest.approx(FRICTION["viscous_N_s_per_m"], rel=0.02)
    assert result["stribeck_velocity_m_per_s"] == pytest.approx(FRICTION["stribeck_velocity_m_per_s"], rel=0.05)
    # Not the profile's values: the result comes from the data, not from the profile it is compared with.
    assert result["profile_values"]["coulomb_N"] != pytest.approx(FRICTION["coulomb_N"], rel=0.1)
