"""Identification (thesis chapter 3): sensor calibration 3.2.2, valve flow 3.4.1–3.4.2 with the
bipolynomial surface 3.4.9, friction 3.5 — on the thesis's own calibration data and on
experiments simulated with pneumo's plant, whose true parameters are the shipped 3sd-t profile's.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pneumo_cli import identify
from pneumo_cli.build import build_valves, check_system
from pneumo_cli.cli.identify_cmd import app as identify_app
from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants
from pneumo_cli.profiles.loader import load_system
from pneumo_cli.signals import Calibration

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "examples" / "calibration" / "pressure-3.2.1.csv"
runner = CliRunner()


def load_block(path):
    """A written overlay (``extends: 3sd-t`` + the identified keys): it must load and validate, plugins included."""
    text = Path(path).read_text()
    assert "extends:" in text
    system, source = load_system(str(path))
    check_system(system, source)
    return system


# --------------------------------------------------------------------------------------------
# Sensor calibration, Table 3.2.1 → eq. 3.2.1
# --------------------------------------------------------------------------------------------


def test_calibration_reproduces_eq_3_2_1():
    cal = identify.calibrate_sensors(TABLE)
    assert cal.quantity == "pressure"
    by_key = {s.key: s for s in cal.sensors}
    assert set(by_key) == {"pressure_a", "pressure_b"}
    # 3.2.1: Pa = -0.3352 u_a + 0.7771 + P0, Pb = -0.3352 u_b + 0.7738 + P0 (MPa), to the printed rounding.
    assert round(by_key["pressure_a"].gain / 1e6, 4) == -0.3352
    assert round(by_key["pressure_a"].offset / 1e6, 4) == 0.7771
    assert round(by_key["pressure_b"].gain / 1e6, 4) == -0.3352
    assert round(by_key["pressure_b"].offset / 1e6, 4) == 0.7738
    for s in cal.sensors:
        assert s.n == 7 and s.r2 > 0.999
        assert s.max_residual < 6e3  # Pa: under a third of the gauge's 20 kPa division


def test_calibrate_linear_is_exact_on_a_line():
    volts = np.linspace(0.5, 4.5, 9)
    gain, offset, stats = identify.calibrate_linear(-0.00575 * volts + 0.0209, volts)
    assert gain == pytest.approx(-0.00575, rel=1e-12)
    assert offset == pytest.approx(0.0209, rel=1e-12)
    assert stats.r2 == pytest.approx(1.0) and stats.max_residual < 1e-15 and stats.n == 9


def test_position_table_in_mm(tmp_path):
    volts = np.array([3.5, 2.5, 1.5, 0.5, -0.5, -1.0])
    table = tmp_path / "lvdt.csv"
    table.write_text("position [mm],y [V]\n" + "".join(f"{1e3 * (-0.00575 * v + 0.0209):.6f},{v}\n" for v in volts))
    cal = identify.calibrate_sensors(table)
    (s,) = cal.sensors
    assert cal.quantity == "position" and s.key == "position"
    assert s.gain == pytest.approx(-0.00575, rel=1e-6) and s.offset == pytest.approx(0.0209, rel=1e-6)


def test_sensors_cli_json_and_block(tmp_path):
    block = tmp_path / "cal.yaml"
    result = runner.invoke(identify_app, ["sensors", str(TABLE), "--json", "--write", str(block)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert [s["key"] for s in data["sensors"]] == ["pressure_a", "pressure_b"]
    assert data["sensors"][0]["profile_gain_SI_per_V"] == pytest.approx(-0.3352e6)
    system = load_block(block)
    cal = Calibration(system.sensors, system.gas.atmospheric_pressure_Pa)
    assert cal.pa_gain == pytest.approx(-0.3352e6, abs=50) and cal.pb_gain == pytest.approx(-0.3352e6, abs=50)
    assert cal.pa_offset - 101325 == pytest.approx(0.7771e6, abs=50)
    assert cal.pb_offset - 101325 == pytest.approx(0.7738e6, abs=50)
    table = runner.invoke(identify_app, ["sensors", str(TABLE)])
    assert table.exit_code == 0 and "-0.3352" in table.stdout and "0.7771" in table.stdout


# --------------------------------------------------------------------------------------------
# Valve flow: 3.4.2 and the bipolynomial surface 3.4.9
# --------------------------------------------------------------------------------------------


def test_fit_bipolynomial_recovers_a_surface_exactly():
    system = load_system("3sd-t")[0]
    true = system.valves.v1.model_blocks["bipolynomial"]["coefficients"]
    u, p = np.meshgrid(np.linspace(2.0, 5.0, 13), np.linspace(1.1e5, 6.3e5, 27))
    flow = identify.bipolynomial(true, u.ravel(), p.ravel())
    coefficients, rmse = identify.fit_bipolynomial(u.ravel(), p.ravel(), flow)
    # Exact data: even the ill-conditioned raw coefficients come back (to round-off in the
    # scaled basis), and the surface to a tiny fraction of its range.
    assert np.allclose(coefficients, true, rtol=1e-5, atol=0)
    assert rmse < 1e-12


@pytest.fixture(scope="module")
def valve_experiment(tmp_path_factory):
    return identify.simulate_valve_experiment(identify.ValveExperiment(tmp_path_factory.mktemp("valve1"), valve=1, duration=1.5))


def test_valve_identification_recovers_the_profile_flow(valve_experiment):
    system = load_system("3sd-t")[0]
    result = identify.identify_valve(identify.ValveRequest(valve_experiment, system, valve=1))
    valve = build_valves(system)[0]  # the plant's valve 1: the profile's bipolynomial, made physical
    mesh = result.mesh
    true = np.array([valve.flow(u, p) for u, p in zip(mesh.u, mesh.p)])
    fitted = identify.bipolynomial(result.coefficients, mesh.u, mesh.p)
    top = true.max()
    # The measured region: 2–5 V (1.8 V gives less than 2 % of the largest flow and is left out),
    # from just above P0 up to Ps minus 10 kPa.
    assert result.voltages[0] <= 2.0 and result.voltages[-1] == 5.0
    assert result.pressure_range[0] < 0.12e6 and result.pressure_range[1] > 0.6e6
    # Measured flows (3.4.2) and the fitted surface against the true flow, as fractions of the
    # largest flow. The piston is exactly still, so 3.4.2 is exact up to the filter; the step follows
    # the venting of chamber A (3.4.1 (2)), whose pressure still falls at the step: the filter spreads
    # that kink over the first few kPa (2.1 % at 5 V and 110 kPa).
    assert np.max(np.abs(mesh.flow - true)) / top < 0.03
    assert np.max(np.abs(fitted - true)) / top < 0.03
    assert result.max_flow == pytest.approx(2.46e-4, rel=0.02)      # Table 3.4.2, measurement
    assert result.fit_max_flow == pytest.approx(2.458e-4, rel=0.02)  # the fit's maximum
    assert result.rmse < 0.01 * top


def test_valve_cli_block_loads_into_a_profile(valve_experiment, tmp_path):
    block = tmp_path / "v1.yaml"
    result = runner.invoke(identify_app, ["valve", *map(str, valve_experiment), "--valve", "1", "--json", "--write", str(block)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert len(data["coefficients"]) == 9 and data["models"]["bipolynomial"]["max_error_fraction"] < 0.03
    system = load_block(block)
    written = system.valves.v1.model_blocks["bipolynomial"]["coefficients"]
    assert np.allclose(written, data["coefficients"], rtol=1e-4)


# --------------------------------------------------------------------------------------------
# Friction 3.5
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def friction_experiment(tmp_path_factory):
    return identify.simulate_friction_experiment(identify.FrictionExperiment(tmp_path_factory.mktemp("friction")))


def test_friction_identification_recovers_stribeck(friction_experiment):
    system = load_system("3sd-t")[0]
    result = identify.identify_friction(identify.FrictionRequest(friction_experiment, constants=PlantConstants(system)))
    fc, fs, fv, vs = result.as_tuple()
    f = system.friction
    # Tolerances. Fs is pinned by the low-speed bins directly (within 2 %). Fc and Fv trade off
    # against each other: the runs reach only ~0.26 m/s in mid-stroke (2.7·vs; the 25.4 mm stroke
    # leaves no room to slide faster away from the end stops, the thesis mapped up to 0.4 m/s),
    # where the Stribeck term has not quite died out, and a 0.05 N bias in the upper bins (the
    # filter's spread of stick and end-stop transitions) moves Fc by ~0.1 N and Fv by ~0.4 N·s/m:
    # Fc within 5 %, Fv within 10 %. vs sets the curvature of the whole low-speed branch: 5 %.
    assert fs == pytest.approx(f.static_N, rel=0.02)
    assert fc == pytest.approx(f.coulomb_N, rel=0.05)
    assert fv == pytest.approx(f.viscous_N_s_per_m, rel=0.10)
    assert vs == pytest.approx(f.stribeck_velocity_m_per_s, rel=0.05)
    assert result.success and result.rmse < 0.05
    # Both signs of velocity are in the map, including the fine bins below 0.01 m/s.
    assert (result.map.v < 0).any() and (result.map.v > 0).any()
    assert np.min(np.abs(result.map.v)) < 0.01 and np.max(np.abs(result.map.v)) > 0.2
    # The binned map itself against the profile's Stribeck curve, over the speeds the checks use.
    true = identify.stribeck((f.coulomb_N, f.static_N, f.viscous_N_s_per_m, f.stribeck_velocity_m_per_s), result.map.v)
    inside = np.abs(result.map.v) <= 0.2
    assert np.max(np.abs(result.map.force - true)[inside]) < 0.1


def test_initial_guess_rule_on_an_exact_map():
    edges = identify.velocity_bin_edges()
    centres = 0.5 * (edges[1:] + edges[:-1])
    v = np.concatenate([-centres[::-1], centres])
    true = (3.15, 5.66, 5.68, 0.098)
    fmap = identify.FrictionMap(v, identify.stribeck(true, v), np.full(v.size, 10))
    fc, fs, fv, vs = identify.initial_guess(fmap)
    # The guess (the best of a vs grid with linear least squares for the rest; the thesis read its
    # Fc = 3.5, Fs = 5.6, Fv = 6, vs = 0.1 off the map by eye):
    # near, not exact; the fit then lands on the truth.
    assert 2.5 < fc < 4.0 and 5.3 < fs < 5.8 and 3.0 < fv < 9.0 and 0.07 < vs < 0.13
    params, rmse, _, errors = identify.fit_stribeck(fmap)
    assert np.allclose(params, true, rtol=1e-4) and rmse < 1e-6


def test_friction_cli_json_and_block(friction_experiment, tmp_path):
    block = tmp_path / "friction.yaml"
    result = runner.invoke(identify_app, ["friction", *map(str, friction_experiment), "--json", "--write", str(block)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["static_N"] == pytest.approx(5.66, rel=0.02)
    system = load_block(block)
    assert system.friction.model == "stribeck" and system.friction.static_N == pytest.approx(data["static_N"], rel=1e-3)


# --------------------------------------------------------------------------------------------
# Bad input: one line naming the file and what was expected
# --------------------------------------------------------------------------------------------


def one_line_error(result, *fragments):
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def test_bad_calibration_tables(tmp_path):
    missing = tmp_path / "nope.csv"
    one_line_error(runner.invoke(identify_app, ["sensors", str(missing)]), str(missing), "no such file")
    cases = {
        "few.csv": ("gauge_pressure [MPa],pa [V]\n0.0,2.3\n0.1,2.0\n", "expected at least 3"),
        "dimension.csv": ("gauge_pressure [s],pa [V]\n0,2.3\n0.1,2.0\n0.2,1.7\n", "expected a pressure"),
        "nounit.csv": ("gauge_pressure,pa [V]\n0,2.3\n0.1,2.0\n0.2,1.7\n", "has no unit"),
        "twoplain.csv": ("gauge_pressure [MPa],pa [MPa]\n0,2.3\n0.1,2.0\n0.2,1.7\n", "not in volts"),
        "text.csv": ("gauge_pressure [MPa],pa [V]\n0,2.3\n0.1,two\n0.2,1.7\n", "'two' is not a number"),
        "ragged.csv": ("gauge_pressure [MPa],pa [V],pb [V]\n0,2.3,2.3\n0.1,2.0\n0.2,1.7,1.7\n", "expected 3"),
        "absolute.csv": ("absolute_pressure [MPa],pa [V]\n0.1,2.3\n0.2,2.0\n0.3,1.7\n", "expected gauge pressure"),
        "unknown.csv": ("gauge_pressure [furlong],pa [V]\n0,2.3\n0.1,2.0\n0.2,1.7\n", "unknown unit"),
    }
    for name, (text, expected) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        one_line_error(runner.invoke(identify_app, ["sensors", str(path)]), str(path), expected)
        with pytest.raises(PneumoError, match=re.escape(expected)):
            identify.calibrate_sensors(path)


def test_bad_valve_and_friction_inputs(tmp_path, friction_experiment, valve_experiment):
    missing = tmp_path / "no-such-run"
    one_line_error(runner.invoke(identify_app, ["valve", str(missing)]), str(missing), "expected a run folder")
    # A log without the chamber pressure.
    log = tmp_path / "nopressure.csv"
    log.write_text("t,u1,u2\n" + "".join(f"{k / 1000},{5.0 if k > 10 else 0.0},0\n" for k in range(200)))
    one_line_error(runner.invoke(identify_app, ["valve", str(log), "--valve", "1"]), str(log), "no column 'pa'")
    # A friction run is no valve experiment: the piston moves.
    one_line_error(runner.invoke(identify_app, ["valve", str(friction_experiment[0]), "--valve", "1"]), "log.csv", "expected it held at an end stop")
    # A valve experiment is no friction experiment: the piston never slides.
    one_line_error(runner.invoke(identify_app, ["friction", *map(str, valve_experiment[:2])]), "log.csv", "expected runs where the piston slides")
    # A log without a position for friction.
    one_line_error(runner.invoke(identify_app, ["friction", str(log)]), str(log), "no column 'y'")
    one_line_error(runner.invoke(identify_app, ["valve", str(log), "--valve", "7"]), "--valve", "expected 1, 2, 3 or 4")
    one_line_error(runner.invoke(identify_app, ["valve", str(log), "--pressure-step", "3 s"]), "--pressure-step", "expected pressure")
    one_line_error(runner.invoke(identify_app, ["friction"]), "no runs given")
    with pytest.raises(PneumoError, match="at least 9"):
        identify.fit_bipolynomial([2, 3, 4], [1e5, 2e5, 3e5], [0, 1, 2])


def test_identify_through_the_pneumo_command(tmp_path):
    from pneumo_cli.cli.app import app

    if "identify" not in {group.name for group in app.registered_groups}:
        pytest.skip("the identify sub-app is not registered in pneumo_cli/cli/app.py yet")
    env = {**os.environ, "COLUMNS": "100", "NO_COLOR": "1", "TERM": "dumb"}
    missing = tmp_path / "missing.csv"
    result = subprocess.run([sys.executable, "-m", "pneumo_cli", "identify", "sensors", str(missing)],
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [f"error: {missing}: no such file; expected a CSV calibration table"]
    ok = subprocess.run([sys.executable, "-m", "pneumo_cli", "identify", "sensors", str(TABLE), "--json"],
                        capture_output=True, text=True, env=env, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert round(json.loads(ok.stdout)["sensors"][0]["gain_SI_per_V"] / 1e6, 4) == -0.3352
