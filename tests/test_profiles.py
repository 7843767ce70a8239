"""Profiles: loading, units, overrides, round trip, and one-line errors for every bad input."""

from __future__ import annotations

import copy
from pathlib import Path
import subprocess
import sys

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from pneumo_cli import build, units
from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles import loader


def pneumo(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pneumo_cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.fixture(scope="module")
def base():
    data, _ = loader.read_yaml("3sd-t", loader.SYSTEMS)
    return data


def test_shipped_profiles_validate():
    for name in loader.shipped_names(loader.SYSTEMS):
        system, source = loader.load_system(name)
        build.check_system(system, source)
    for name in loader.shipped_names(loader.TRAJECTORIES):
        profile, source = loader.load_trajectory(name)
        build.build_trajectory(profile, source)


def test_thesis_values_are_transcribed():
    system, _ = loader.load_system("3sd-t")
    assert system.cylinder.bore_m == pytest.approx(9.525e-3)
    assert system.cylinder.rod_m == pytest.approx(3.175e-3)
    assert system.cylinder.stroke_m == pytest.approx(25.4e-3)
    assert system.cylinder.dead_volume_a_m3 == pytest.approx(5.52e-6)
    assert system.gas.supply_pressure_Pa == pytest.approx(0.65e6)
    assert system.friction.coulomb_N == 3.15 and system.friction.static_N == 5.66
    assert system.friction.viscous_N_s_per_m == 5.68 and system.friction.stribeck_velocity_m_per_s == 0.098
    assert system.load.moving_mass_kg == 1.532
    assert system.sensors.pressure_a.gain_Pa_per_V == pytest.approx(-0.3352e6)
    assert system.valves.v1.model_blocks["bipolynomial"]["coefficients"][0] == -1.0191e-04


def test_profiles_are_found_from_any_directory(tmp_path):
    result = pneumo("profiles", "list", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    for name in ("3sd-t", "step-20mm", "ramp-5mms", "sine-1hz", "sine-2hz"):
        assert name in result.stdout


def test_show_round_trips(tmp_path):
    shown = pneumo("profiles", "show", "3sd-t", "--set", "load.orientation=vertical")
    assert shown.returncode == 0, shown.stderr
    path = tmp_path / "resolved.yaml"
    path.write_text(shown.stdout)
    again = pneumo("profiles", "show", str(path))
    assert again.returncode == 0, again.stderr
    assert yaml.safe_load(again.stdout) == yaml.safe_load(shown.stdout)
    first, _ = loader.load_system("3sd-t", [("load.orientation", "vertical")])
    second, _ = loader.load_system(str(path))
    assert build.normalized(first) == build.normalized(second)
    assert second.load.load_force_N == pytest.approx(1.532 * 9.81)


def test_set_overrides_any_value_with_units():
    system, _ = loader.load_system("3sd-t", [loader.parse_assignment("cylinder.bore=6.35 mm"),
                                             loader.parse_assignment("gas.supply_pressure=5 bara")])
    assert system.cylinder.bore_m == pytest.approx(6.35e-3)
    assert system.gas.supply_pressure_Pa == pytest.approx(5e5)


def _mutate(data, path, value=None, delete=False):
    data = copy.deepcopy(data)
    node = data
    parts = path.split(".")
    for part in parts[:-1]:
        node = node[part]
    if delete:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return data


SYSTEM_CASES = [
    ("cylinder.bore", "abc", "cylinder.bore"),
    ("cylinder.bore", "-1 mm", "cylinder.bore"),
    ("cylinder.bore", "3 kg", "cylinder.bore"),
    ("cylinder.bore", [1, 2], "cylinder.bore"),
    ("cylinder.rod", "12 mm", "cylinder"),
    ("gas.supply_pressure", "0.05 MPaa", "gas"),
    ("gas.temperature", "-3 K", "gas.temperature"),
    ("load.orientation", "sideways", "load.orientation"),
    ("valves.model", "no-such-valve", "valves.model"),
    ("valves.v2.dead_zone", "7 V", "valves.v2.dead_zone"),
    ("valves.v1.bipolynomial.coefficients", [1.0, 2.0], "valves.v1.bipolynomial.coefficients"),
    ("valves.v1.nozle", {"area_max": 1e-7}, "valves.v1.nozle"),
    ("friction.model", "no-such-friction", "friction.model"),
    ("friction.static", "1 N", "friction"),
    ("backend.name", "no-such-backend", "backend.name"),
    ("backend.sim.substep", "5 ms", "backend.sim.substep"),
    ("controller", "no-such-controller", "controller"),
    ("controllers.backstepping.gain_set", "nope", "controllers.backstepping"),
    ("controllers.backstepping.gains.experiment.k1", "3 m", "controllers.backstepping.gains.experiment.k1"),
    ("controllers.inverse-dynamics.settings.velocity_threshold", "-1 mm/s", "controllers.inverse-dynamics.settings.velocity_threshold"),
    ("loop.rate", "0 Hz", "loop.rate"),
    ("sensors.mode", "psychic", "sensors.mode"),
    ("cylinder.bor", "3 mm", "cylinder.bor"),
    ("cylinder.bore", None, "cylinder.bore"),
    ("cylinder.bore", float("nan"), "cylinder.bore"),
    ("load.moving_mass", True, "load.moving_mass"),
    ("valves", [], "valves"),
    ("sensors.lowpass.cutoff", "600 Hz", ""),
]


@pytest.mark.parametrize("path,value,key", SYSTEM_CASES, ids=[c[0] + "=" + str(c[1]) for c in SYSTEM_CASES])
def test_bad_system_profile_gives_one_line(tmp_path, base, path, value, key):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_mutate(base, path, value)))
    with pytest.raises(ProfileError) as err:
        system, source = loader.load_system(str(bad))
        build.check_system(system, source)
    message = str(err.value)
    assert message.startswith(f"{bad}: {key}"), message
    assert "\n" not in message and "Traceback" not in message


@pytest.mark.parametrize("path", ["cylinder.stroke", "gas", "valves.v3", "sensors.position"])
def test_missing_key(tmp_path, base, path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_mutate(base, path, delete=True)))
    with pytest.raises(ProfileError, match=rf"^{bad}: {path}: missing"):
        loader.load_system(str(bad))


@pytest.mark.parametrize(
    "text,expect",
    [
        ("cylinder: [unclosed\n", "malformed YAML: line"),
        ("- a\n- b\n", "expected a mapping"),
        ("", "empty"),
        ("name: x\ncylinder: !!python/object:os.system ls\n", "malformed YAML"),
        ("name: a\nname: b\n", "key 'name' appears twice"),
    ],
)
def test_unreadable_yaml(tmp_path, text, expect):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ProfileError, match=expect):
        loader.load_system(str(bad))


TRAJECTORY_CASES = [
    ({"kind": "zigzag"}, "kind"),
    ({"kind": "sine", "centre": "12 mm", "frequency": "1 Hz", "duration": "5 s"}, "amplitude"),
    ({"kind": "sine", "centre": "12 mm", "amplitude": "2 mm", "frequency": "-1 Hz"}, "frequency"),
    ({"kind": "step", "start": "2 mm", "height": "20 kg"}, "height"),
    ({"kind": "ramp", "start": "2 mm", "speed": "5 mm/s", "sped": 3}, "sped"),
]


@pytest.mark.parametrize("data,key", TRAJECTORY_CASES)
def test_bad_trajectory(tmp_path, data, key):
    bad = tmp_path / "traj.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ProfileError) as err:
        profile, source = loader.load_trajectory(str(bad))
        build.build_trajectory(profile, source)
    assert str(err.value).startswith(f"{bad}: {key}"), str(err.value)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["sim", "--profile", "no-such-profile"], "no-such-profile: unknown system profile"),
        (["sim", "--profile", "missing/file.yaml"], "missing/file.yaml: no such file"),
        (["sim", "--set", "cylinder.bore=3 kg"], "--set cylinder.bore=3 kg: unit 'kg'"),
        (["sim", "--set", "justakey"], "--set justakey: expected KEY=VALUE, e.g. --set load.orientation=vertical"),
        (["sim", "--ctrl", "warp-drive"], "--ctrl warp-drive: unknown controller 'warp-drive'"),
        (["sim", "--traj", "no-such-traj"], "no-such-traj: unknown trajectory profile"),
        (["sim", "--ctrl", "backstepping", "--gains", "nope"], "no gain set 'nope'"),
        (["sim", "--ctrl", "backstepping", "--gain", "k9=3"], "--gain k9=3: backstepping has no gain k9 (its gains: k1, k2, k3, k4"),
        (["sim", "--valve-model", "quantum"], "unknown valve model 'quantum'"),
        (["sim", "--sensors", "psychic"], "--sensors psychic: Input should be"),
        (["sim", "--duration", "-1"], "--duration"),
        (["sim", "--traj", "step-20mm", "--set", "trajectory.height=30 mm"], "outside the 25.4 mm stroke"),
        (["sim", "--traj", "sine-1hz", "--set", "trajectory.amplitude=14 mm"], "reaches -1.300 mm"),
        (["sim", "--set", "sensors.lowpass.cutoff=600 Hz"], "below half the loop rate"),
    ],
)
def test_cli_errors_are_one_line_and_leave_no_run_folder(tmp_path, args, needle):
    result = pneumo(*args, "--out", str(tmp_path / "run"), "--no-plots", cwd=tmp_path)
    assert result.returncode == 1, (result.stdout, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert needle in lines[0], lines[0]
    assert not (tmp_path / "run").exists()


UNIT_TABLE = [
    ("mm", units.LENGTH, 1e-3), ("m", units.LENGTH, 1.0), ("um", units.LENGTH, 1e-6),
    ("MPa", units.PRESSURE, 1e6), ("kPa", units.PRESSURE, 1e3), ("bar", units.PRESSURE, 1e5),
    ("m^3", units.VOLUME, 1.0), ("mm^3", units.VOLUME, 1e-9), ("L", units.VOLUME, 1e-3),
    ("mm/s", units.VELOCITY, 1e-3), ("m/s^2", units.ACCELERATION, 1.0), ("N*s/m", units.DAMPING, 1.0),
    ("ms", units.TIME, 1e-3), ("Hz", units.FREQUENCY, 1.0), ("1/s", units.FREQUENCY, 1.0),
    ("J/(kg*K)", units.SPECIFIC_GAS_CONSTANT, 1.0), ("kg/s", units.MASS_FLOW, 1.0), ("g", units.MASS, 1e-3),
    ("MPa/V", units.PRESSURE_PER_VOLT, 1e6), ("dm^3/(s*bar)", units.SONIC_CONDUCTANCE, 1e-3 / 1e5),
]


@given(
    value=st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False),
    entry=st.sampled_from(UNIT_TABLE),
)
def test_unit_parsing_scales_to_si(value, entry):
    unit, dim, scale = entry
    assert units.parse_quantity(f"{value!r} {unit}", dim) == pytest.approx(value * scale, rel=1e-12, abs=1e-300)


@given(entry=st.sampled_from(UNIT_TABLE), other=st.sampled_from(UNIT_TABLE))
def test_wrong_dimension_is_rejected(entry, other):
    unit, dim, _ = entry
    if other[1] == dim:
        return
    with pytest.raises(units.UnitError, match="expected"):
        units.parse_quantity(f"1 {unit}", other[1])


@settings(max_examples=30, deadline=None)
@given(
    bore_mm=st.floats(min_value=4.0, max_value=40.0),
    mass=st.floats(min_value=0.1, max_value=20.0),
    orientation=st.sampled_from(["horizontal", "vertical"]),
    supply_bar=st.floats(min_value=2.0, max_value=6.9),
    substep_ms=st.floats(min_value=0.01, max_value=1.0),
)
def test_profile_round_trip_property(tmp_path_factory, bore_mm, mass, orientation, supply_bar, substep_ms):
    """load → dump → load gives the same profile, for any valid values written with units."""
    sets = [("cylinder.bore", f"{bore_mm!r} mm"), ("load.moving_mass", f"{mass!r} kg"), ("load.orientation", orientation),
            ("gas.supply_pressure", f"{supply_bar!r} bara"), ("backend.sim.substep", f"{substep_ms!r} ms")]
    first, _ = loader.load_system("3sd-t", sets)
    data = build.normalized(first)
    path = tmp_path_factory.mktemp("rt") / "p.yaml"
    path.write_text(loader.to_yaml(data))
    second, _ = loader.load_system(str(path))
    assert second == first or build.normalized(second) == data
    assert second.cylinder.bore_m == pytest.approx(bore_mm * 1e-3, rel=1e-12)
    assert second.gas.supply_pressure_Pa == pytest.approx(supply_bar * 1e5, rel=1e-12)


def test_example_profiles_validate():
    examples = sorted((Path(__file__).resolve().parent.parent / "examples" / "profiles").glob("*.yaml"))
    assert examples
    for path in examples:
        system, source = loader.load_system(str(path))
        build.check_system(system, source)
