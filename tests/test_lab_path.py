"""A lab user's path (issue 22): the profile's controller is sim's default, global flags work
after the command, and overlays keep the identity of the rig they extend."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from pneumo_cli.cli.app import hoist_global_flags, main
from pneumo_cli.profiles.loader import load_system

CALIBRATION = Path(__file__).resolve().parents[1] / "examples" / "calibration" / "pressure-3.2.1.csv"


def pneumo(capsys, *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        main(list(args))
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def bench(tmp_path):
    rig = tmp_path / "bench-1.yaml"
    rig.write_text("extends: 3sd-t\nname: bench-1\ncylinder: {bore: 16 mm, stroke: 50 mm}\nload: {moving_mass: 0.8 kg}\n"
                   "gas: {supply_pressure: 6 barg}\nloop: {pressure_limit: 8 barg}\ntrajectory: hold\n")
    return rig


def test_sim_runs_the_profiles_controller_and_its_gain_sets(capsys, tmp_path):
    code, out, err = pneumo(capsys, "sim", "--duration", "0.1", "--no-plots", "--json", "--out", str(tmp_path / "a"))
    assert code == 0, err
    assert json.loads(out)["controller"] == "backstepping"  # 3sd-t's `controller:`
    code, out, err = pneumo(capsys, "sim", "--gains", "simulation", "--duration", "0.1", "--no-plots", "--json", "--out", str(tmp_path / "b"))
    assert code == 0, err
    metrics = json.loads(out)
    assert (metrics["controller"], metrics["gain_set"]) == ("backstepping", "simulation")
    code, out, err = pneumo(capsys, "sim", "--ctrl", "open-loop", "--duration", "0.1", "--no-plots", "--json", "--out", str(tmp_path / "c"))
    assert code == 0 and json.loads(out)["controller"] == "open-loop"


def test_global_flags_work_after_the_command(capsys, tmp_path):
    code, out, err = pneumo(capsys, "sim", "--duration", "0.1", "--no-plots", "--out", str(tmp_path / "q"), "-q")
    assert code == 0, err
    assert "No such option" not in err and "run folder:" in out
    assert hoist_global_flags(["sim", "-p", "x", "-q", "--", "-q"]) == ["-q", "sim", "-p", "x", "--", "-q"]
    assert hoist_global_flags(["sim", "-vv"]) == ["-vv", "sim"]
    assert hoist_global_flags(["sim", "--json"]) == ["sim", "--json"]


def test_an_overlay_that_changes_the_cylinder_is_not_the_base_cylinder(bench, tmp_path):
    system = load_system(str(bench))[0]
    assert system.name == "bench-1" and system.cylinder.model == ""
    assert "3sd-t with its" in system.description and "cylinder" in system.description
    same = tmp_path / "heavier.yaml"
    same.write_text("extends: 3sd-t\nload: {moving_mass: 2 kg}\n")
    assert load_system(str(same))[0].cylinder.model == "Clippard 3SD-T"  # the same cylinder, another load


def test_a_written_overlay_keeps_the_rigs_name(capsys, bench, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the run folder goes under ./runs
    written = tmp_path / "cal.yaml"
    code, out, err = pneumo(capsys, "calibrate", "sensors", str(CALIBRATION), "-p", str(bench), "--write", str(written))
    assert code == 0, err
    text = written.read_text()
    assert "3.2.1: pressure lines" in text and "pneumo calibrate sensors" in text
    system = load_system(str(written))[0]
    assert system.name == "bench-1"
    assert system.description.startswith("bench-1, with pneumo calibrate sensors")
    code, out, err = pneumo(capsys, "sim", "-p", str(written), "--duration", "0.1", "--no-plots", "--json")
    assert code == 0, err
    metrics = json.loads(out)
    assert metrics["profile"] == "bench-1" and "-bench-1-" in Path(metrics["run_folder"]).name


def test_a_position_calibration_overlay_says_so(capsys, bench, tmp_path):
    table = tmp_path / "position.csv"
    table.write_text("position [mm], y [V]\n0, 3.63\n5, 2.76\n10, 1.89\n15, 1.02\n20, 0.15\n")
    written = tmp_path / "pos.yaml"
    code, out, err = pneumo(capsys, "calibrate", "sensors", str(table), "-p", str(bench), "--write", str(written))
    assert code == 0, err
    text = written.read_text()
    assert "3.2.2: position lines" in text and "gauge" not in text


@pytest.fixture
def two_runs(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for traj in ("step-20mm", "sine-1hz"):
        code, _, err = pneumo(capsys, "sim", "--traj", traj, "--duration", "0.2", "--no-plots")
        assert code == 0, err
    return sorted((tmp_path / "runs").iterdir())


def test_listings_read_at_80_columns(capsys, two_runs):
    code, out, err = pneumo(capsys, "log", "list", "runs")
    assert code == 0, err
    lines = out.splitlines()
    for folder in two_runs:
        # the whole name on one line, with its RMSE and date
        (line,) = [line for line in lines if folder.name in line]
        assert line.endswith(folder.name) and line.startswith("20")
    code, out, err = pneumo(capsys, "log", "show", str(two_runs[0]))
    assert code == 0, err
    assert "timing_us.median" in out and "{" not in out
    assert not re.search(r"\d\.\d{8,}", out)  # numbers for people; metrics.json keeps them whole


def test_compare_warns_when_the_runs_are_not_alike(capsys, two_runs, tmp_path):
    code, out, err = pneumo(capsys, "log", "compare", *map(str, two_runs), "--out", str(tmp_path / "cmp.png"), "--json")
    assert code == 0, err
    assert "warning: the runs have different trajectories (sine-1hz, step-20mm)" in err
    assert "profiles" not in err  # the same profile: no warning about it
    rows = json.loads(out)["runs"]
    assert all("steady-state error mm" in row and "SSE mm" not in row for row in rows)


def test_a_simulations_summary_counts_overruns_without_warning_each(capsys, tmp_path):
    code, out, err = pneumo(capsys, "sim", "--duration", "0.3", "--no-plots", "--out", str(tmp_path / "r"))
    assert code == 0, err
    assert "warning: overrun" not in err
    assert "overruns (compute over budget)" in out and "steady-state error" in out
    assert "supply" in out and "6.5 bar absolute = 5.487 bar gauge" in out


def test_the_python_api_takes_a_mapping_of_assignments():
    from pneumo_cli.batch import RunSpec
    from pneumo_cli.results import simulate_in_memory

    by_mapping = simulate_in_memory("3sd-t", ctrl="backstepping", duration=0.2, set={"load.moving_mass": "2.3 kg"})
    by_pairs = simulate_in_memory("3sd-t", ctrl="backstepping", duration=0.2, set=[("load.moving_mass", "2.3 kg")])
    assert by_mapping.profile["system"]["load"]["moving_mass"] == 2.3
    assert by_mapping.metrics["rmse_mm"] == by_pairs.metrics["rmse_mm"]
    assert RunSpec("k", set={"a": 1}, plant={"b": 2}).overrides() == [("a", 1), ("backend.sim.plant.b", 2)]


def test_version_answers_without_the_cli_machinery():
    import subprocess
    import sys

    code = ("import sys; from pneumo_cli.cli.entry import main; main(['--version']); "
            "print(sorted(m for m in ('typer', 'click', 'rich', 'pydantic', 'numpy') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == ["pneumo 0.1.0", "[]"]
