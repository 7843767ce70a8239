"""Identification on recordings pneumo did not make: an independent synthetic rig
(tests/synthetic_rig.py: its own chamber, nozzle-valve and stick/slip friction physics, the sensor
noise, tones and 12-bit ADC of 3.2.3), written as a lab's CSV files with units in the headers,
fed through the commands. Truth is the rig's, not a profile's.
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
from typer.testing import CliRunner

from pneumo_cli import identify
from pneumo_cli.cli.app import app
from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants
from pneumo_cli.profiles.loader import load_system

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_rig import Rig, Sensors, TrueFriction, write_recording  # noqa: E402

runner = CliRunner()
VOLTAGES = (1.8, 2.0, 2.2, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)
OPEN_LOOP = ((1.0, 4.0, 2.5, 0.0), (0.5, 2.0, 2.0, 0.0), (1.0, 4.0, 2.0, 0.0), (1.0, 2.0, 2.0, 0.0), (2.0, 4.0, 2.0, 0.3), (1.0, 4.0, 3.0, 0.0))
SPEEDS = (0.005, 0.01, 0.02, 0.05, 0.1)
FRICTION_SETS = {
    "thesis": TrueFriction(3.15, 5.66, 5.68, 0.098),
    "low-ratio": TrueFriction(4.0, 4.6, 8.0, 0.03),         # Fs/Fc = 1.15
    "small-vs": TrueFriction(2.5, 5.0, 12.0, 0.012),        # vs = 12 mm/s, larger viscous term
    "viscous": TrueFriction(2.0, 3.5, 15.0, 0.05),
}


def one_line_error(result, *fragments):
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


# --------------------------------------------------------------------------------------------
# Valves: all four, through the command, against the rig's own flow law
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def valve_recordings(tmp_path_factory):
    root = tmp_path_factory.mktemp("rig-valves")
    rig = Rig(seed=11)
    return rig, {v: [write_recording(root / f"v{v}" / f"{u:.2f}V.csv", rig.valve_run(v, u)) for u in VOLTAGES] for v in (1, 2, 3, 4)}


@pytest.mark.parametrize("valve", [1, 2, 3, 4])
def test_valve_round_trip_on_the_independent_rig(valve_recordings, valve, tmp_path):
    rig, files = valve_recordings
    overlay = tmp_path / f"v{valve}.yaml"
    result = runner.invoke(app, ["identify", "valve", *map(str, files[valve]), "--valve", str(valve), "--json", "--write", str(overlay)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    ident = identify.identify_valve(identify.ValveRequest(files[valve], "3sd-t", valve))
    true = rig.true_flow(valve, ident.mesh.u, ident.mesh.p)
    top = float(true.max())
    # The check of the issue: the identified maximum flow within 5 % of the true maximum over the
    # measured region (we see 0.5–2 %), for the model as the plant evaluates it (capped).
    assert data["max_flow_kg_per_s"] == pytest.approx(top, rel=0.05)
    model = ident.model_flow(ident.mesh.u, ident.mesh.p)
    assert model.max() == pytest.approx(top, rel=0.05)
    # The surface as a whole: a second-order bipolynomial cannot follow the rig's nozzle law with a
    # closing seal exactly, but its RMS error over the mesh stays within 4 % of the maximum.
    assert np.sqrt(np.mean((model - true) ** 2)) < 0.04 * top
    assert set(data["models"]) == {"bipolynomial", "sectional"}
    assert data["models"]["bipolynomial"]["rmse_kg_per_s"] < data["models"]["sectional"]["rmse_kg_per_s"]  # as Table 3.4.1
    # The overlay loads as a profile, validates, and runs.
    assert overlay.read_text().count("extends:") == 1
    system, _ = load_system(str(overlay))
    block = system.valves.as_list[valve - 1].model_blocks["bipolynomial"]
    assert np.allclose(block["coefficients"], data["models"]["bipolynomial"]["block"]["coefficients"])
    assert system.valves.as_list[valve - 1].max_flow_kg_per_s == pytest.approx(data["max_flow_kg_per_s"], rel=1e-3)
    other = system.valves.as_list[(valve % 4)]  # another valve keeps the base's values
    assert other.max_flow_kg_per_s == load_system("3sd-t")[0].valves.as_list[valve % 4].max_flow_kg_per_s
    assert runner.invoke(app, ["profiles", "validate", str(overlay)]).exit_code == 0


def test_an_overlay_runs_in_sim(valve_recordings, tmp_path):
    _, files = valve_recordings
    overlay = tmp_path / "v1.yaml"
    assert runner.invoke(app, ["identify", "valve", *map(str, files[1]), "--write", str(overlay)]).exit_code == 0
    result = runner.invoke(app, ["sim", "--profile", str(overlay), "--duration", "0.3", "--out", str(tmp_path / "run"), "--no-plots"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "run" / "log.csv").is_file()
    ran, _ = load_system(str(tmp_path / "run"))  # the run's resolved profile holds the identified valve
    written, _ = load_system(str(overlay))
    coefficients = ran.valves.v1.model_blocks["bipolynomial"]["coefficients"]
    assert list(coefficients) == list(written.valves.v1.model_blocks["bipolynomial"]["coefficients"])
    assert list(coefficients) != list(load_system("3sd-t")[0].valves.v1.model_blocks["bipolynomial"]["coefficients"])
    assert ran.valves.v1.max_flow_kg_per_s == pytest.approx(written.valves.v1.max_flow_kg_per_s)


def test_write_never_overwrites_the_input(valve_recordings, tmp_path):
    _, files = valve_recordings
    target = files[1][0]
    before = target.read_text()
    one_line_error(runner.invoke(app, ["identify", "valve", *map(str, files[1]), "--write", str(target)]), "exists")
    # --overwrite replaces an existing file, never an input
    one_line_error(runner.invoke(app, ["identify", "valve", *map(str, files[1]), "--write", str(target), "--overwrite"]),
                   "is an input")
    assert target.read_text() == before


def test_valve_coverage_warning(valve_recordings):
    _, files = valve_recordings
    result = identify.identify_valve(identify.ValveRequest(files[1][:5], "3sd-t", 1))  # 1.8–3.0 V only
    assert any("highest voltage measured is 3 V" in w for w in result.warnings)


def test_valve_plot(valve_recordings, tmp_path):
    _, files = valve_recordings
    result = identify.identify_valve(identify.ValveRequest(files[2], "3sd-t", 2))
    path = identify.plot_valve(result, tmp_path / "v2.png")
    assert path.stat().st_size > 10_000


# --------------------------------------------------------------------------------------------
# Friction: several sets of true values, open-loop and constant-velocity runs
# --------------------------------------------------------------------------------------------


def friction_recordings(root: Path, friction: TrueFriction, seed: int = 3) -> list[Path]:
    rig = Rig(friction=friction, seed=seed)
    files = [write_recording(root / f"ol{k}.csv", rig.open_loop_run(a, f, o, duration=2.0, shift=s)) for k, (a, f, o, s) in enumerate(OPEN_LOOP)]
    files += [write_recording(root / f"cv{k}.csv", rig.constant_velocity_run(v)) for k, v in enumerate(SPEEDS)]
    return files


@pytest.mark.parametrize("name", list(FRICTION_SETS))
def test_friction_round_trip_on_the_independent_rig(name, tmp_path):
    truth = FRICTION_SETS[name]
    files = friction_recordings(tmp_path, truth)
    result = runner.invoke(app, ["identify", "friction", *map(str, files), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    params = (data["coulomb_N"], data["static_N"], data["viscous_N_s_per_m"], data["stribeck_velocity_m_per_s"])
    v = np.concatenate([-np.linspace(0.2, 0.005, 200), np.linspace(0.005, 0.2, 200)])
    rms = float(np.sqrt(np.mean((identify.stribeck(params, v) - truth.curve(v)) ** 2)))
    assert rms < 0.1  # N, over 5–200 mm/s (we see 0.005–0.03 N)
    assert data["static_N"] == pytest.approx(truth.static, rel=0.15)
    assert data["stribeck_velocity_m_per_s"] == pytest.approx(truth.stribeck_velocity, rel=0.15)
    assert not data["degenerate"] and data["converged"]
    errors = data["standard_errors"]
    assert all(0 < e < math.inf for e in errors.values())
    # The cut-off matters little: 28 and 56 Hz give the same curve within 0.1 N RMS too.
    for other in data["cutoff_sensitivity"].values():
        assert other is not None
        assert float(np.sqrt(np.mean((identify.stribeck(other, v) - truth.curve(v)) ** 2))) < 0.1


def test_friction_without_stribeck_hump_is_degenerate(tmp_path):
    files = friction_recordings(tmp_path, TrueFriction(3.0, 3.0, 6.0, 0.05))
    result = runner.invoke(app, ["identify", "friction", *map(str, files)])
    line = one_line_error(result, "degenerate", "--force")
    assert "no Stribeck hump" in line
    forced = runner.invoke(app, ["identify", "friction", *map(str, files), "--force", "--json"])
    assert forced.exit_code == 0 and json.loads(forced.stdout)["degenerate"] is True


def test_friction_plot(tmp_path):
    files = friction_recordings(tmp_path, FRICTION_SETS["thesis"])[:6]
    result = identify.identify_friction(identify.FrictionRequest(files, system="3sd-t"))
    assert identify.plot_friction(result, tmp_path / "map.png").stat().st_size > 10_000


# --------------------------------------------------------------------------------------------
# The recording format
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def one_run():
    rig = Rig(seed=5)
    return rig.open_loop_run(1.0, 4.0, 2.5, duration=1.0)


def test_units_gauge_and_raw_volts_read_alike(one_run, tmp_path):
    a = identify.load_recording(write_recording(tmp_path / "abs.csv", one_run, "units"), "3sd-t")
    g = identify.load_recording(write_recording(tmp_path / "gauge.csv", one_run, "gauge"), "3sd-t")
    r = identify.load_recording(write_recording(tmp_path / "raw.csv", one_run, "raw"), "3sd-t")  # the rig's calibration is 3sd-t's
    for rec in (g, r):
        assert np.allclose(rec.y, a.y, atol=1e-8)
        assert np.allclose(rec.pa, a.pa, atol=1.0) and np.allclose(rec.pb, a.pb, atol=1.0)
    assert a.pa.min() > 0.9e5  # absolute


def test_run_folder_log_keeps_working(tmp_path):
    folders = identify.simulate_valve_experiment(identify.ValveExperiment(tmp_path / "sim", valve=1, voltages=(5.0,), duration=0.5))
    rec = identify.load_recording(folders[0])
    system = load_system("3sd-t")[0]
    tau = identify.fill_time(PlantConstants(system), [v.max_flow_kg_per_s for v in system.valves.as_list])
    # at least 0.5 s to extend and then until the piston stays at the stop (at most tau more),
    # 1.5 s at most to vent, 0.5 s step: the run is as long as the longest of them all
    assert rec.t.size == int(round((0.5 + tau + 1.5 + 0.5) * 1000)) and rec.pa.max() > 5e5


def bad_file(tmp_path, one_run, name, edit):
    path = write_recording(tmp_path / name, one_run)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")
    return path


def test_a_bad_cell_is_an_error_naming_the_line_or_skipped_on_request(one_run, tmp_path):
    def spoil(lines):
        lines[301] = lines[301].replace(",", ",x", 1)  # data row 300
        return lines

    path = bad_file(tmp_path, one_run, "cell.csv", spoil)
    line = one_line_error(runner.invoke(app, ["validate", str(path)]), str(path), "line 302", "is not a number")
    assert "--skip-bad-rows" in line
    with pytest.raises(PneumoError, match="line 302"):
        identify.load_recording(path, "3sd-t")
    rec = identify.load_recording(path, "3sd-t", skip_bad_rows=True)
    assert rec.notes[0] == "skipped 1 malformed rows (the first at line 302)"
    assert rec.t.size == 1000 and "filled in by linear interpolation" in rec.notes[1]  # the fixed rate kept
    assert np.allclose(np.diff(rec.t), 1e-3)
    skipped = runner.invoke(app, ["validate", str(path), "--skip-bad-rows"])
    assert skipped.exit_code == 0 and "skipped 1 malformed rows" in " ".join(skipped.stderr.split())


def test_a_nan_in_a_signal_is_an_error_naming_the_line(one_run, tmp_path):
    def spoil(lines):
        cells = lines[101].split(",")
        cells[5] = "nan"
        lines[101] = ",".join(cells)
        return lines

    path = bad_file(tmp_path, one_run, "nan.csv", spoil)
    one_line_error(runner.invoke(app, ["validate", str(path)]), str(path), "line 102: y is nan")
    one_line_error(runner.invoke(app, ["identify", "friction", str(path)]), str(path), "line 102: y is nan")
    rec = identify.load_recording(path, "3sd-t", skip_bad_rows=True)
    assert rec.t.size == 1000 and np.all(np.isfinite(rec.y))


def test_semicolons_separate_too(one_run, tmp_path):
    path = write_recording(tmp_path / "comma.csv", one_run)
    semi = tmp_path / "semi.csv"
    semi.write_text(path.read_text().replace(",", ";"))
    assert np.array_equal(identify.load_recording(semi, "3sd-t").pa, identify.load_recording(path, "3sd-t").pa)


@pytest.mark.parametrize("header, expected", [
    ("t [s],u1 [V],u2 [V],u3 [V],u4 [V],y [mm],pa [kPa],pb_abs [kPa]", "absolute or gauge"),
    ("t [s],u1 [V],u2 [V],u3 [V],u4 [V],y [mm],pa_abs [Pa],pb_abs [Pa]", "below any chamber pressure"),
    ("t [s],u1 [V],u2 [V],u3 [V],u4 [V],y [m],pa_abs [kPa],pb_abs [kPa]", "outside the 25.4 mm stroke"),
    ("t [s],u1 [V],u2 [V],u3 [V],u4 [V],y [N],pa_abs [kPa],pb_abs [kPa]", "expected length"),
    ("t [s],u1 [V],u2 [V],u3 [V],u4 [V],y,pa_abs [kPa],pb_abs [kPa]", "has no unit"),
    ("t [s],u1 [V],u2 [V],u3 [V],u4 [V],y [mm],pa_abs [kPa],pa_abs [kPa]", "are both 'pa_abs [kPa]'"),
    ("t [s],u1 [V],u2 [V],u3 [V],u4 [V],y [mm],pa_abs [kPa],pa_gauge [kPa]", "a second pa column"),
    ("time [s],u1 [V],u2 [V],u3 [V],u4 [V],y [mm],pa_abs [kPa],pb_abs [kPa]", "no column 't'"),
])
def test_misread_units_are_one_line(one_run, tmp_path, header, expected):
    path = bad_file(tmp_path, one_run, "units.csv", lambda lines: [lines[0], header, *lines[2:]])
    one_line_error(runner.invoke(app, ["validate", str(path)]), str(path), expected)
    one_line_error(runner.invoke(app, ["identify", "friction", str(path)]), str(path), expected)


# --------------------------------------------------------------------------------------------
# Calibration refusals and flags
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, expected", [
    ("gauge_pressure [MPa],pa [V]\n0.2,2.3\n0.2,2.0\n0.2,1.7\n", "at least two distinct reference points"),
    ("gauge_pressure [MPa],pa [V],pa [V]\n0,2.3,2.3\n0.1,2.0,2.0\n0.2,1.7,1.7\n", "name the same sensor"),
    ("gauge_pressure [MPa],pa [V],pb [V]\n0,2.3,2.3\n0.1,2.0,2.0\n0.2,1.7,1.7\n", "are identical"),
    ("position [mm],y [V]\n0,5.0\n5,5.0\n10,5.0\n15,4.999\n", "fewer than two distinct reference points"),
])
def test_calibration_refusals(tmp_path, text, expected):
    path = tmp_path / "table.csv"
    path.write_text(text)
    one_line_error(runner.invoke(app, ["calibrate", "sensors", str(path)]), str(path), expected)


def test_saturated_lvdt_points_are_flagged_and_left_out(tmp_path):
    positions = np.arange(0.0, 26.0, 2.5)  # mm
    volts = np.clip((positions * 1e-3 - 0.0209) / -0.00575, -5.0, 5.0)  # the last points pinned at -5 V? no: the first above 3.63 V
    volts = np.where(positions > 22.0, -5.0, volts)  # a saturated LVDT: pinned at the rail beyond 22 mm
    path = tmp_path / "lvdt.csv"
    path.write_text("position [mm],y [V]\n" + "".join(f"{p:g},{v:.4f}\n" for p, v in zip(positions, volts)))
    result = runner.invoke(app, ["calibrate", "sensors", str(path), "--json"])
    assert result.exit_code == 0, result.output
    (s,) = json.loads(result.stdout)["sensors"]
    assert round(s["gain_SI_per_V"], 5) == -0.00575 and round(s["offset_SI"], 4) == 0.0209
    assert len(s["flags"]) == 2 and all("pinned at the ADC rail" in f for f in s["flags"])
    assert "line 11" in s["flags"][0]
    assert "pinned at the ADC rail" in runner.invoke(app, ["calibrate", "sensors", str(path)]).stderr


def test_a_point_off_the_line_is_named(tmp_path):
    table = (Path(__file__).parents[1] / "examples" / "calibration" / "pressure-3.2.1.csv").read_text()
    path = tmp_path / "typo.csv"
    path.write_text(table.replace("0.3,1.423,1.413", "0.3,1.523,1.413"))  # a mistyped reading
    result = runner.invoke(app, ["calibrate", "sensors", str(path), "--json"])
    assert result.exit_code == 0
    pa, pb = json.loads(result.stdout)["sensors"]
    assert len(pa["flags"]) == 1 and "line 7" in pa["flags"][0] and "off the line" in pa["flags"][0]
    assert pb["flags"] == []
    shown = runner.invoke(app, ["calibrate", "sensors", str(path)])
    assert "residual per point" in shown.stdout and "off the line" in shown.stderr


# --------------------------------------------------------------------------------------------
# pneumo validate (3.6) and the experiments on a backend
# --------------------------------------------------------------------------------------------


def test_validate_on_a_run_of_the_same_model_and_on_another_rig(tmp_path, one_run):
    folders = identify.simulate_friction_experiment(identify.FrictionExperiment(tmp_path / "sim", runs=identify.FRICTION_RUNS[:1], speeds=(), sensors="ideal"))
    result = runner.invoke(app, ["validate", str(folders[0]), "--json", "--plot", str(tmp_path / "v.png")])
    assert result.exit_code == 0, result.output
    same = json.loads(result.stdout)["metrics"]
    assert same["y"]["rmse"] < 1e-5 and same["pa"]["rmse"] < 50  # the model against itself: the same trajectory
    assert (tmp_path / "v.png").stat().st_size > 10_000
    other = json.loads(runner.invoke(app, ["validate", str(write_recording(tmp_path / "rig.csv", one_run)), "--json"]).stdout)["metrics"]
    assert other["pa"]["rmse"] > 100 * same["pa"]["rmse"]  # another plant is told apart


def test_validate_needs_the_valve_voltages(tmp_path, one_run):
    path = bad_file(tmp_path, one_run, "nou.csv", lambda lines: [lines[0]] + [",".join(row.split(",")[:1] + row.split(",")[5:]) for row in lines[1:]])
    one_line_error(runner.invoke(app, ["validate", str(path)]), str(path), "no column u1, u2, u3, u4")


def test_valve_experiment_on_the_sim_backend(tmp_path):
    result = runner.invoke(app, ["identify", "valve", "--backend", "sim", "--valve", "2", "--out", str(tmp_path / "v2"), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    # The simulated valve 2 is the profile's bipolynomial capped at its block's 2.56e-4 kg/s.
    assert len(data["runs"]) == 9 and data["max_flow_kg_per_s"] == pytest.approx(2.56e-4, rel=0.05)


FAKE = Path(__file__).parent / "fake_nidaqmx"


def test_valve_experiment_on_the_ni_stand_in(tmp_path, monkeypatch):
    for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.syspath_prepend(str(FAKE))
    import nidaqmx

    assert getattr(nidaqmx, "FAKE", False)
    # The stand-in's plant starts in mid-stroke at balanced pressures: the procedure itself drives
    # the piston to the extended stop and vents chamber A (3.4.1 (1)-(2)) before the step.
    nidaqmx.rig.reset()
    try:
        folders = identify.simulate_valve_experiment(identify.ValveExperiment(tmp_path / "ni", valve=1, voltages=(5.0,), duration=0.6, backend="nidaqmx", sensors="observer"))
        assert len(folders) == 1 and (folders[0] / "log.csv").is_file()
        writes = np.array(nidaqmx.rig.writes)
        assert tuple(writes[-1]) == (0.0, 5.0, 0.0, 5.0)  # the safe state at the end (vent)
        assert np.any((writes[:, 0] == 5.0) & (writes[:, 3] == 5.0))  # step (1): extend
        assert nidaqmx.rig.open_tasks() == []
        assert nidaqmx.rig.plant.plant.y == pytest.approx(0.0254, abs=1e-4)
        samples = identify.measure_valve_flow(identify.load_recording(folders[0]), PlantConstants(load_system("3sd-t")[0]), identify.FlowMeasurement(valve=1))
        assert samples.flow.max() == pytest.approx(2.46e-4, rel=0.05)  # the stand-in's plant is 3sd-t
    finally:
        for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.")]:
            del sys.modules[name]


def test_identify_commands_through_the_process(tmp_path):
    env = {**os.environ, "COLUMNS": "120", "NO_COLOR": "1", "TERM": "dumb"}
    missing = tmp_path / "missing.csv"
    result = subprocess.run([sys.executable, "-m", "pneumo_cli", "validate", str(missing)], capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1 and str(missing) in result.stderr


def test_friction_samples_round_trip_is_robust_to_constants():
    # Guard: the geometry used for the rig is the 3sd-t profile's.
    c = PlantConstants(load_system("3sd-t")[0])
    rig = Rig()
    assert c.area_a == pytest.approx(rig.area_a) and c.area_b == pytest.approx(rig.area_b) and c.mass == rig.mass
    assert Sensors().pa_gain == pytest.approx(load_system("3sd-t")[0].sensors.pressure_a.gain_Pa_per_V)


def test_the_example_recordings_load_and_validate():
    root = Path(__file__).parents[1] / "examples" / "recordings" / "bench-1"
    profile = str(root / "bench-1.yaml")
    physical = identify.load_recording(root / "open-loop.csv", profile)
    assert physical.t.size == 3000 and 0.0 <= physical.y.min() and physical.y.max() <= 0.040 + 1e-4
    valve = identify.load_recording(root / "valves" / "v1-5.0V.csv", profile)
    assert valve.pa[-1] > valve.pa[0] + 4e5 and set(valve.u) == {1, 2, 3, 4}  # P0 to the 5 barg supply
    result = runner.invoke(app, ["validate", str(root / "open-loop.csv"), "-p", profile, "--json"])
    assert result.exit_code == 0, result.output


@pytest.fixture
def stand_in(monkeypatch):
    for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.syspath_prepend(str(FAKE))
    import nidaqmx

    assert getattr(nidaqmx, "FAKE", False)
    nidaqmx.rig.reset()
    yield nidaqmx
    for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.")]:
        del sys.modules[name]


def test_calibration_measured_on_the_ni_stand_in(stand_in, tmp_path):
    """3.2.2 on a backend: the user sets each tank pressure (here: the stand-in's plant), the
    procedure averages the raw channels; the fit gives back the calibration the stand-in's sensors
    have (the 3sd-t profile's, eq. 3.2.1)."""
    from pneumo_cli.build import build_backend

    # The sensors of the stand-in sit on the chambers, so the valves hold (all closed) while it reads:
    # the 'hold' safe state; on a rig the sensors sit on the calibration tank.
    hold = [("loop.safe_state", "hold")]
    stand_in.rig.reset(overrides=hold)
    system, source = load_system("3sd-t", [("backend.name", "nidaqmx"), *hold])
    device = build_backend(system, None, None, source)
    plant = stand_in.rig.plant.plant
    p0 = 101325.0

    def points():
        for gauge in (0.0, 0.1e6, 0.2e6, 0.3e6, 0.4e6, 0.5e6):
            plant.reset(0.0127, p0 + gauge, p0 + gauge)
            yield gauge

    device.open()
    try:
        refs, means = identify.read_sensor_points(device, points(), "pressure", readings=50)
    finally:
        device.close()
    table = identify.write_calibration_table(tmp_path / "cal.csv", "pressure", refs, means)
    cal = identify.calibrate_sensors(table)
    by_key = {s.key: s for s in cal.sensors}
    assert round(by_key["pressure_a"].gain / 1e6, 4) == -0.3352 and round(by_key["pressure_a"].offset / 1e6, 4) == 0.7771
    assert round(by_key["pressure_b"].offset / 1e6, 4) == 0.7738
    assert tuple(stand_in.rig.writes[-1]) == (0.0, 0.0, 0.0, 0.0)  # valves left in the (hold) safe state
    assert stand_in.rig.open_tasks() == []


def test_calibration_on_the_simulator_refuses_a_tank_that_does_not_change(tmp_path, monkeypatch):
    # The simulated cylinder is no tank: every point reads the same, which the fit refuses in one line.
    from pneumo_cli.cli import identify_cmd

    monkeypatch.setattr(identify_cmd, "_stdin_is_terminal", lambda: True)  # typed as if at a terminal
    result = runner.invoke(app, ["calibrate", "sensors", str(tmp_path / "t.csv"), "--backend", "sim", "--readings", "5"],
                           input="0 MPa\n0.1 MPa\nnonsense\n0.2 MPa\n\n")
    assert result.exit_code == 1
    assert "every voltage is the same" in result.stderr.strip().splitlines()[-1]
    assert "not read" in result.stderr  # the bad entry was asked again, not taken
    assert (tmp_path / "t.csv").read_text().count("\n") == 5  # note, header, three points


def test_friction_experiment_on_the_ni_stand_in(stand_in, tmp_path):
    folders = identify.simulate_friction_experiment(identify.FrictionExperiment(
        tmp_path / "ni", runs=identify.FRICTION_RUNS[:1], speeds=(0.02,), duration=0.5, backend="nidaqmx", sensors="observer"))
    assert [f.name for f in folders] == ["friction-1", "constant-velocity-1"]
    assert all((f / "log.csv").is_file() for f in folders)
    assert tuple(stand_in.rig.writes[-1]) == (0.0, 5.0, 0.0, 5.0)
    assert stand_in.rig.open_tasks() == []


def test_sectional_block_written_only_when_both_laws_were_measured(valve_recordings, tmp_path):
    _, files = valve_recordings
    charging = identify.valve_block(identify.identify_valve(identify.ValveRequest(files[1], "3sd-t", 1)))["valves"]["v1"]
    exhausting = identify.valve_block(identify.identify_valve(identify.ValveRequest(files[2], "3sd-t", 2)))["valves"]["v2"]
    assert {"bipolynomial", "sectional"} <= set(charging) and float(charging["sectional"]["breakpoint"].split()[0]) > 1.6
    assert "sectional" not in exhausting and "bipolynomial" in exhausting


def test_one_file_with_several_steps_and_the_drive_to_the_stop(tmp_path):
    """A lab's single recording: for each voltage, extend (V1 + V4), vent A (V2), step V1. The
    drives to the stop are left out (named in the notes), the steps measured."""
    rig = Rig(seed=5)
    parts, t0 = [], 0.0
    for u in (2.5, 3.5, 5.0):
        def command(t, *_, u=u):
            return [5.0, 0.0, 0.0, 5.0] if t < 0.5 else [0.0, 5.0, 0.0, 0.0] if t < 1.0 else [u, 0.0, 0.0, 0.0]
        d = rig.measure(rig.simulate(command, 2.5, 0.5 * rig.stroke, 3e5, 3e5))
        d["t"] = d["t"] + t0
        t0 = d["t"][-1] + 1e-3
        parts.append(d)
    path = write_recording(tmp_path / "steps.csv", {k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    rec = identify.load_recording(path, "3sd-t")
    samples = identify.measure_valve_flow(rec, PlantConstants(load_system("3sd-t")[0]), identify.FlowMeasurement(valve=1))
    assert sorted(set(samples.u)) == [2.5, 3.5, 5.0]
    assert len(samples.notes) == 3 and all("left out: the piston moved" in n for n in samples.notes)
    top = samples.flow[samples.u == 5.0].max()
    assert top == pytest.approx(rig.true_flow(1, [5.0], [rig.atmosphere + 5e3])[0], rel=0.05)


def test_recorded_valve_voltages_with_noise_still_make_segments(valve_recordings):
    rig, files = valve_recordings
    rng = np.random.default_rng(0)
    recs = []
    for f in files[3]:
        rec = identify.load_recording(f, "3sd-t")
        rec.u[3] = rec.u[3] + np.where(rec.u[3] > 0, 0.005 * rng.standard_normal(rec.t.size), 0.0)  # 5 mV on the read-back
        recs.append(rec)
    c = PlantConstants(load_system("3sd-t")[0])
    flows = identify.FlowSamples.concat(identify.measure_valve_flow(r, c, identify.FlowMeasurement(valve=3)) for r in recs)
    assert sorted(set(np.round(flows.u, 1))) == list(VOLTAGES)  # one segment per step, each at its own voltage
    assert len(np.unique(flows.segment)) == len(VOLTAGES)


def test_stop_to_stop_runs_with_a_small_vs_are_refused_not_misreported(tmp_path):
    """Open-loop runs that slam from stop to stop leave little slow sliding: with vs = 12 mm/s the
    fit cannot resolve vs, and says so (exit 1) instead of printing a wrong vs as converged."""
    rig = Rig(friction=FRICTION_SETS["small-vs"], seed=1)
    runs = ((1.0, 0.5, 2.0, None), (2.0, 1.0, 1.0, (0.3, 0.3)), (1.5, 2.0, 2.0, None), (3.0, 2.0, 1.0, (0.5, 0.5)), (2.0, 2.0, 2.0, None))
    files = [write_recording(tmp_path / f"ol{k}.csv", rig.open_loop_run(a, f, o, duration=3.0, pressures=p)) for k, (a, f, o, p) in enumerate(runs)]
    line = one_line_error(runner.invoke(app, ["identify", "friction", *map(str, files)]), "degenerate")
    assert "vs" in line
