"""Writing profiles and finding one's way in the CLI: units, the profile search path, every error of
a file at once, the default controller checked, listings as JSON, plugin details, completion, -q/-v."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pneumo_cli import units
from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles import loader

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "profiles" / "systems" / "3sd-t.yaml"
ENV = {**os.environ, "COLUMNS": "200", "TERM": "dumb", "NO_COLOR": "1", "PYTHONIOENCODING": "utf-8", "LANG": "C.UTF-8"}


def pneumo(*args, env=None):
    return subprocess.run([sys.executable, "-m", "pneumo_cli", *args], capture_output=True, text=True, env=env or ENV, timeout=120)


def shipped() -> dict:
    return yaml.safe_load(SHIPPED.read_text())


# ---------------------------------------------------------------------------------------- units


@pytest.mark.parametrize(("text", "dim", "si"), [
    ("0.375 in", units.LENGTH, 0.009525),  # the 3SD-T bore, 3/8 in
    ("1 ft", units.LENGTH, 0.3048),
    ("1 psi", units.PRESSURE, 6894.757293168361),  # lbf/in² with the exact pound and g0
    ("1 lbf", units.FORCE, 4.4482216152605),
    ("20 °C", units.TEMPERATURE, 293.15),
    ("20 degC", units.TEMPERATURE, 293.15),
    ("68 degF", units.TEMPERATURE, 293.15),
    ("-40 degF", units.TEMPERATURE, 233.15),
    ("1 psi/V", units.PRESSURE_PER_VOLT, 6894.757293168361),
])
def test_imperial_and_celsius_units(text, dim, si):
    assert units.parse_quantity(text, dim) == pytest.approx(si, rel=1e-12)


def test_gauge_pressures_add_the_atmosphere_given_else_the_standard_one():
    assert units.parse_quantity("0 psig", units.PRESSURE) == units.STANDARD_ATMOSPHERE_PA
    assert units.parse_quantity("5 barg", units.PRESSURE, atmosphere_Pa=1.0e5) == pytest.approx(6.0e5)
    assert units.parse_quantity("80 psig", units.PRESSURE, atmosphere_Pa=1.0e5) == pytest.approx(80 * 6894.757293168361 + 1.0e5)


def test_offset_units_must_stand_alone_and_keep_their_dimension():
    with pytest.raises(units.UnitError, match=r"'psig/V'.*must stand alone"):
        units.parse_quantity("3 psig/V", units.PRESSURE_PER_VOLT)
    with pytest.raises(units.UnitError, match=r"unit 'degC' is temperature \(K\), expected pressure"):
        units.parse_quantity("3 degC", units.PRESSURE)


def test_a_profile_in_imperial_and_gauge_units_loads_to_the_same_numbers(tmp_path):
    data = shipped()
    data["gas"]["supply_pressure"] = "80 psig"
    data["gas"]["temperature"] = "20 °C"
    data["cylinder"]["bore"] = "0.375 in"
    path = tmp_path / "imperial.yaml"
    path.write_text(yaml.safe_dump(data))
    system, _ = loader.load_system(str(path))
    reference, _ = loader.load_system("3sd-t")
    atmosphere = reference.gas.atmospheric_pressure_Pa  # the profile's own, the reference of psig
    assert system.gas.supply_pressure_Pa == pytest.approx(80 * 6894.757293168361 + atmosphere)
    assert system.gas.temperature_K == pytest.approx(293.15)
    assert system.cylinder.area_a_m2 == pytest.approx(reference.cylinder.area_a_m2, rel=1e-12)


def test_a_plugin_block_in_gauge_units_uses_the_profiles_atmosphere(tmp_path):
    from pneumo_cli import build

    data = shipped()
    data["gas"]["atmospheric_pressure"] = "95 kPa"
    data["controllers"]["backstepping"]["settings"].update({"pressure_split": "mean-pressure", "mean_pressure": "2 barg"})
    path = tmp_path / "highland.yaml"
    path.write_text(yaml.safe_dump(data))
    system, source = loader.load_system(str(path))
    choice = build.choose_controller(system, "backstepping", None, None, None, source)
    assert choice.settings.mean_pressure_Pa == pytest.approx(2.0e5 + 95e3)


# ------------------------------------------------------------------------------ search path


@pytest.fixture
def lab(tmp_path, monkeypatch):
    """A lab's own profile folder on PNEUMO_PROFILE_PATH, and an empty user folder."""
    folder = tmp_path / "lab"
    (folder / "systems").mkdir(parents=True)
    (folder / "trajectories").mkdir()
    data = shipped()
    data["name"] = "bench-7"
    data["description"] = "our bench"
    (folder / "systems" / "bench-7.yaml").write_text(yaml.safe_dump(data))
    (folder / "trajectories" / "nudge.yaml").write_text("description: a small step\nkind: step\nstart: 5 mm\nheight: 2 mm\nduration: 0.3 s\n")
    monkeypatch.setenv("PNEUMO_PROFILE_PATH", str(folder))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    return folder


def test_names_resolve_on_the_search_path_before_the_shipped_profiles(lab, tmp_path):
    system, source = loader.load_system("bench-7")
    assert system.name == "bench-7" and source == str(lab / "systems" / "bench-7.yaml")
    user = tmp_path / "config" / "pneumo" / "profiles" / "systems"
    user.mkdir(parents=True)
    shadow = shipped()
    shadow["description"] = "my own 3sd-t"
    (user / "3sd-t.yaml").write_text(yaml.safe_dump(shadow))
    assert loader.available(loader.SYSTEMS)["3sd-t"] == str(user)
    assert loader.available(loader.SYSTEMS)["sm-6"] == "shipped"
    assert loader.load_system("3sd-t")[1] == str(user / "3sd-t.yaml")


def test_the_cli_lists_and_runs_a_lab_profile(lab, tmp_path):
    env = {**ENV, "PNEUMO_PROFILE_PATH": str(lab), "XDG_CONFIG_HOME": str(tmp_path / "config")}
    listed = pneumo("profiles", "list", "--json", env=env)
    assert listed.returncode == 0, listed.stderr
    rows = {(r["kind"], r["name"]): r for r in json.loads(listed.stdout)}
    assert rows[("system", "bench-7")]["origin"] == str(lab / "systems")
    assert rows[("trajectory", "nudge")]["description"] == "a small step"
    assert rows[("system", "3sd-t")]["origin"] == "shipped"
    ran = pneumo("sim", "-p", "bench-7", "-t", "nudge", "--ctrl", "backstepping", "--no-plots", "--json", "--out", str(tmp_path / "run"), env=env)
    assert ran.returncode == 0, ran.stderr
    metrics = json.loads(ran.stdout)
    assert metrics["profile"] == "bench-7" and metrics["trajectory"] == "nudge" and metrics["ticks"] == 300


def test_an_unknown_name_says_where_it_was_looked_up(lab):
    with pytest.raises(ProfileError, match=r"unknown system profile; known: 3sd-t, 3sd-t-rig, bench-7, .*PNEUMO_PROFILE_PATH"):
        loader.load_system("bench-8")


# --------------------------------------------------------------------------- validation


def test_every_problem_of_a_file_is_reported_at_once(tmp_path):
    data = shipped()
    data["cylinder"]["stroke"] = "5 kg"
    data["load"]["moving_mass"] = -1
    data["friction"]["lugre"] = {"bristle_stiffness": "stiff"}
    data["controllers"]["backstepping"]["settings"]["friction_rate"] = "sometimes"
    schema_errors = tmp_path / "schema.yaml"
    schema_errors.write_text(yaml.safe_dump(data))
    result = pneumo("profiles", "validate", str(schema_errors))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr  # still one line, the file named once
    assert lines[0].startswith(f"error: {schema_errors}: cylinder.stroke: unit 'kg' is mass")
    assert "; load.moving_mass: " in lines[0]
    assert "Traceback" not in result.stderr
    data = shipped()
    data["friction"]["lugre"] = {"bristle_stiffness": "stiff"}
    data["controllers"]["backstepping"]["settings"]["friction_rate"] = "sometimes"
    block_errors = tmp_path / "blocks.yaml"
    block_errors.write_text(yaml.safe_dump(data))
    result = pneumo("profiles", "validate", str(block_errors))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    first, second = lines[0].split("; ")
    assert first.startswith(f"error: {block_errors}: friction.lugre.bristle_stiffness: expected a number with a unit of stiffness")
    assert second.startswith("controllers.backstepping.settings.friction_rate: ")


def test_validate_checks_the_default_controller_and_its_gains(tmp_path):
    data = shipped()
    controller = data["controller"]
    entry = data["controllers"][controller]
    default_set = entry.get("gain_set") or "simulation"
    first_gain = next(iter(entry["gains"][default_set]))
    del entry["gains"][default_set][first_gain]
    path = tmp_path / "incomplete.yaml"
    path.write_text(yaml.safe_dump(data))
    result = pneumo("profiles", "validate", str(path))
    assert result.returncode == 1
    assert f"controllers.{controller}.gains.{default_set}.{first_gain}: missing" in result.stderr
    assert pneumo("profiles", "validate", "3sd-t").returncode == 0


# ------------------------------------------------------------------------------- the CLI


def test_plugins_show_reads_units_bounds_and_defaults_from_the_models():
    from pneumo_plugins.friction import LuGreFriction

    result = pneumo("plugins", "show", "lugre", "--json")
    assert result.returncode == 0, result.stderr
    details = json.loads(result.stdout)
    assert details["kind"] == "friction_models" and details["doc"].startswith("LuGre dynamic friction")
    fields = {f["key"]: f for f in details["schemas"]["Params"]}
    model = LuGreFriction.Params.model_fields["bristle_stiffness_N_per_m"]
    assert fields["bristle_stiffness"]["default"] == model.default
    assert fields["bristle_stiffness"]["si_unit"] == "N/m" and fields["bristle_stiffness"]["bounds"] == {"gt": 0}
    assert fields["bristle_damping"]["bounds"] == {"ge": 0}
    table = pneumo("plugins", "show", "backstepping")
    assert table.returncode == 0 and "k1" in table.stdout and "required" in table.stdout
    unknown = pneumo("plugins", "show", "nope")
    assert unknown.returncode == 1 and unknown.stderr.startswith("error: unknown plugin 'nope'; installed: ")


def test_plugins_list_as_json_names_every_registered_plugin():
    from pneumo_cli import registry

    result = pneumo("plugins", "list", "--json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert {(r["kind"], r["name"]) for r in rows} == {(p.kind, p.name) for k in registry.KINDS for p in registry.find(k)}
    assert all(r["error"] is None for r in rows if r["distribution"] == "pneumo")


def _complete(words: str) -> list[str]:
    env = {**ENV, "_PNEUMO_COMPLETE": "complete_bash", "COMP_WORDS": words, "COMP_CWORD": str(len(words.split(" ")) - 1)}
    result = subprocess.run([sys.executable, "-c", "from pneumo_cli.cli.app import main; main()"], capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 0, result.stderr
    return result.stdout.split()


def test_shell_completion_offers_profiles_controllers_trajectories_and_gain_sets():
    assert "backstepping" in _complete("pneumo sim --ctrl ") and _complete("pneumo sim --ctrl inv") == ["inverse-dynamics"]
    assert "3sd-t" in _complete("pneumo sim --profile ")
    assert "sine-1hz" in _complete("pneumo sim --traj ")
    gain_sets = set(_complete("pneumo sim -p 3sd-t --ctrl backstepping --gains "))
    assert gain_sets == set(shipped()["controllers"]["backstepping"]["gains"])


def test_quiet_and_verbose(tmp_path):
    quiet = pneumo("-q", "sim", "--duration", "0.1", "--no-plots", "--out", str(tmp_path / "q"))
    assert quiet.returncode == 0 and "3sd-t" in quiet.stdout  # the summary table still on stdout
    # Only warnings (an overrun on a loaded machine) may reach stderr under -q.
    assert all(line.startswith("warning: ") for line in quiet.stderr.splitlines()), quiet.stderr
    noted = pneumo("identify", "valve", "--simulate", "--voltages", "2.5,3.5,4.5", "--out", str(tmp_path / "notes"))
    silenced = pneumo("-q", "identify", "valve", "--simulate", "--voltages", "2.5,3.5,4.5", "--out", str(tmp_path / "quiet-notes"))
    assert noted.returncode == silenced.returncode == 0
    assert "3 runs in" in noted.stderr and "runs in" not in silenced.stderr  # the note, and only the note, is gone
    assert all(line.startswith("warning: ") for line in silenced.stderr.splitlines()), silenced.stderr
    verbose = pneumo("-v", "sim", "--duration", "0.1", "--no-plots", "--json", "--out", str(tmp_path / "v"))
    assert verbose.returncode == 0
    assert "pneumo.controllers[open-loop] = pneumo_plugins.controllers.open_loop:ClippedSineOpenLoop from pneumo" in verbose.stderr
    assert json.loads(verbose.stdout)["ticks"] == 100  # stdout stays the JSON alone


def test_the_number_formatter():
    assert units.format_number(0.068712, 3, "mm") == "0.0687 mm"
    assert units.format_number(0.068712, 2, "mm", fixed=True) == "0.07 mm"
    assert units.format_number(None) == units.format_number(float("nan")) == units.format_number(float("inf")) == "—"
    assert units.format_number(1500) == "1500" and units.format_number("rk2") == "rk2"
