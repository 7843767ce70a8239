"""`pneumo study`: definitions, plans, the study folder, resume, the CLI, and physics seen through studies."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pneumo_cli.batch import SerialExecutor
from pneumo_cli.cli.app import app
from pneumo_cli.errors import PneumoError, ProfileError
from pneumo_cli.results import load_run
from pneumo_cli.study import builtin, names, parse, run_study
from pneumo_cli.study.plan import plan

runner = CliRunner()
REQUIRED = {"scenario", "controller", "trajectory", "seed", "rmse_mm", "status", "folder"}


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


# --- definitions -----------------------------------------------------------------------------


def test_every_shipped_study_loads_and_plans():
    assert set(names()) >= {"payload", "orientation", "generality", "valve-limits"}
    for name in names():
        p = plan(builtin.load(name), None)
        assert p.runs, name


def test_payload_varies_the_plant_only_and_orientation_both():
    payload = plan(builtin.load("payload"), None)
    heavy = [r for r in payload.runs if r.scenario.name == "2.326 kg"]
    assert heavy and all(r.spec.plant == (("load.moving_mass", "2.326 kg"),) and not r.spec.set for r in heavy)
    assert len(payload.runs) == 3 * 2 * 2 * 5  # scenarios × controllers × trajectories × repetitions
    assert sorted({r.seed for r in payload.runs}) == [0, 1, 2, 3, 4]
    orientation = plan(builtin.load("orientation"), None)
    vertical = [r for r in orientation.runs if r.scenario.name == "vertical"]
    assert all(("load.orientation", "vertical") in r.spec.set and not r.spec.plant for r in vertical)


@pytest.mark.parametrize("data, key, words", [
    ({"name": "x", "scenarios": [{"name": "a", "plnat": {}}]}, "scenarios.0.plnat", "unknown key"),
    ({"name": "x", "nominal": "b", "scenarios": [{"name": "a"}]}, "", "nominal 'b' is not one of the scenarios"),
    ({"name": "x", "random": {"samples": 3, "parameters": {"load.moving_mass": {"uniform": [2, 1]}}}},
     "random.parameters.load.moving_mass", "low must not exceed high"),
    ({"name": "x", "repetitions": 0}, "repetitions", "greater than 0"),
    ({"name": "x", "thesis": {"source": "t", "rmse_mm": {"nominl": {"pva": [0.1]}}}}, "", "'nominl' is not one of the scenarios"),
    ({"name": "x", "sensors": ["noisy"]}, "sensors.0", "'ideal', 'observer' or 'full'"),
])
def test_a_bad_definition_is_one_line_naming_the_file_and_key(tmp_path, data, key, words):
    path = _write(tmp_path / "bad.yaml", data)
    with pytest.raises(ProfileError) as err:
        builtin.load(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert key in message and words in message


def test_the_cli_refuses_a_bad_study_in_one_line_and_writes_nothing(tmp_path):
    path = _write(tmp_path / "bad.yaml", {"name": "x", "trajectories": ["step-20mm"], "scenarios": [{"name": "a", "plant": {"load.moving_mass": "-1 kg"}}]})
    out = tmp_path / "study"
    result = runner.invoke(app, ["study", str(path), "--out", str(out), "--executor", "serial"])
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "bad.yaml" in lines[0] and "moving_mass" in lines[0]
    assert "Traceback" not in result.output
    assert not out.exists()


def test_grid_and_random_draws_multiply_the_scenarios_and_the_draws_are_seeded():
    data = {
        "name": "g", "controllers": ["backstepping"], "trajectories": ["sine-1hz"],
        "scenarios": [{"name": "h"}, {"name": "v", "set": {"load.orientation": "vertical"}}],
        "grid": {"friction.coulomb": {"values": ["3 N", "4 N"], "applies": "plant"}},
        "random": {"samples": 3, "seed": 7, "parameters": {"load.moving_mass": {"uniform": [1.2, 2.4], "unit": "kg", "applies": "both"}}},
    }
    first, again = plan(parse(data, "g.yaml"), None), plan(parse(data, "g.yaml"), None)
    assert len(first.scenarios) == 2 * 2 * 3
    masses = [dict(s.set)["load.moving_mass"] for s in first.scenarios]
    assert masses == [dict(s.set)["load.moving_mass"] for s in again.scenarios]
    values = [float(m.split()[0]) for m in masses]
    assert all(1.2 <= v <= 2.4 for v in values) and len(set(values)) == 3
    assert all(dict(s.plant)["friction.coulomb"] in ("3 N", "4 N") for s in first.scenarios)
    assert all(dict(s.set).get("load.orientation") == "vertical" for s in first.scenarios if s.name.startswith("v"))
    reseeded = dict(data, random={**data["random"], "seed": 8})
    assert [dict(s.set)["load.moving_mass"] for s in plan(parse(reseeded, "g.yaml"), None).scenarios] != masses


# --- running -----------------------------------------------------------------------------------

SMALL = {
    "name": "small", "controllers": ["backstepping", "inverse-dynamics"], "gain_sets": ["experiment"],
    "trajectories": ["sine-1hz"], "sensors": ["full"], "repetitions": 2, "nominal": "1.532 kg", "duration": 0.3,
    "scenarios": [{"name": "1.532 kg"}, {"name": "2.326 kg", "plant": {"load.moving_mass": "2.326 kg"}}],
}


def test_a_study_folder_holds_rows_scenario_profiles_tables_and_overlays(tmp_path):
    result = run_study(parse(SMALL, "small.yaml"), out=tmp_path / "s", executor=SerialExecutor())
    folder = tmp_path / "s"
    assert result.complete and len(result.rows) == 2 * 2 * 2
    rows_json = json.loads((folder / "rows.json").read_text())["rows"]
    assert rows_json == json.loads(json.dumps(result.rows))
    assert (folder / "rows.csv").read_text().count("\n") == len(result.rows) + 1
    for row in result.rows:
        assert REQUIRED <= row.keys() and row["status"] == "ok" and row["rmse_mm"] > 0
        assert (Path(row["folder"]) / "profile.yaml").is_file()
    # Repetitions differ by their noise seed only, so their RMSEs differ a little.
    pair = [r["rmse_mm"] for r in result.rows if r["scenario"] == "1.532 kg" and r["controller"] == "backstepping"]
    assert len(pair) == 2 and pair[0] != pair[1] and pair[0] == pytest.approx(pair[1], rel=0.6)
    heavy = yaml.safe_load(next((folder / "scenarios").glob("s002-*.yaml")).read_text())
    assert heavy["load"]["moving_mass"] == pytest.approx(1.532)  # the controller's model is nominal
    assert heavy["backend"]["sim"]["plant"]["load"]["moving_mass"] in ("2.326 kg", 2.326)
    assert sorted(p.name for p in result.plots) == sorted(p.name for p in (folder / "plots").glob("*.png")) and len(result.plots) == 2
    text = (folder / "tables.txt").read_text()
    assert "mean ± sd" in text and "change" in text
    df = result.to_dataframe()
    assert list(df["rmse_mm"]) == [r["rmse_mm"] for r in result.rows] == list(result.array("rmse_mm"))
    assert list(result.array("scenario")) == [r["scenario"] for r in result.rows]


def test_ctrl_c_keeps_finished_runs_and_resume_runs_only_the_rest(tmp_path):
    definition = parse(SMALL, "small.yaml")
    folder = tmp_path / "s"
    seen: list[dict] = []

    def interrupt_after_three(row):
        seen.append(row)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(definition, out=folder, executor=SerialExecutor(), on_row=interrupt_after_three, plots=False)
    kept = json.loads((folder / "rows.json").read_text())["rows"]
    assert [r["key"] for r in kept] == sorted([r["key"] for r in seen], key=[r["key"] for r in kept].index)
    assert len(kept) == 3
    stamps = {r["key"]: (Path(r["folder"]) / "log.csv").stat().st_mtime_ns for r in kept}
    with pytest.raises(PneumoError, match="--resume"):
        run_study(definition, out=folder, executor=SerialExecutor())
    with pytest.raises(PneumoError, match="duration=0.3, now duration=0.4"):
        run_study(definition, out=folder, executor=SerialExecutor(), resume=True, duration=0.4)
    unfinished = folder / "runs" / next(r.spec.key for r in plan(definition, str(folder / "runs")).runs if r.spec.key not in stamps)
    unfinished.mkdir(parents=True)
    (unfinished / "log.csv").write_text("t,y\n0.0,")  # what a run cut short leaves behind
    resumed_rows: list[dict] = []
    resumed = run_study(definition, out=folder, executor=SerialExecutor(), resume=True, on_row=resumed_rows.append, plots=False)
    assert resumed.complete and len(resumed_rows) == len(resumed.rows) - 3
    assert {k: (Path(r["folder"]) / "log.csv").stat().st_mtime_ns for k, r in ((r["key"], r) for r in resumed.rows) if k in stamps} == stamps
    fresh = run_study(definition, out=tmp_path / "fresh", executor=SerialExecutor(), plots=False)
    assert [(r["key"], r["rmse_mm"]) for r in resumed.rows] == [(r["key"], r["rmse_mm"]) for r in fresh.rows]


def test_study_json_rows_and_a_cell_reproduced_by_an_independent_sim(tmp_path):
    path = _write(tmp_path / "small.yaml", {**SMALL, "controllers": ["backstepping"], "repetitions": 1})
    result = runner.invoke(app, ["study", str(path), "--out", str(tmp_path / "s"), "--executor", "serial", "--json", "--no-plots"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["rows"]
    assert len(rows) == 2 and all(REQUIRED <= r.keys() for r in rows)
    heavy = next(r for r in rows if r["scenario"] == "2.326 kg")
    # The same settings by hand, as a user would type them ...
    by_hand = runner.invoke(app, [
        "sim", "--ctrl", "backstepping", "--traj", "sine-1hz", "--gains", "experiment", "--sensors", "full",
        "--duration", "0.3", "--set", "backend.sim.plant.load.moving_mass=2.326 kg", "--set", "sensors.noise.seed=0",
        "--no-plots", "--json", "--out", str(tmp_path / "by-hand"),
    ])
    assert by_hand.exit_code == 0, by_hand.output
    assert json.loads(by_hand.stdout)["rmse_mm"] == heavy["rmse_mm"]
    # ... and from the run folder's profile.yaml, which repeats the run.
    again = runner.invoke(app, ["sim", "-p", str(Path(heavy["folder"]) / "profile.yaml"), "--no-plots", "--json", "--out", str(tmp_path / "again")])
    assert again.exit_code == 0, again.output
    assert json.loads(again.stdout)["rmse_mm"] == heavy["rmse_mm"]


def test_study_list_names_the_shipped_studies():
    result = runner.invoke(app, ["study", "list"])
    assert result.exit_code == 0
    for name in ("payload", "orientation", "generality", "valve-limits"):
        assert name in result.output


def test_a_study_from_options_alone(tmp_path):
    result = runner.invoke(app, [
        "study", "--ctrl", "backstepping", "--traj", "sine-1hz", "--duration", "0.3", "--grid-plant", "load.moving_mass=1.2 kg,2 kg",
        "--executor", "serial", "--json", "--no-plots", "--out", str(tmp_path / "s"),
    ])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["rows"]
    assert [r["param:load.moving_mass"] for r in rows] == ["1.2 kg", "2 kg"]
    assert rows[0]["rmse_mm"] != rows[1]["rmse_mm"]


# --- physics through studies ---------------------------------------------------------------------


def test_a_vertical_mounting_raises_the_mean_driving_force_by_m_g(tmp_path):
    """Averaged over a rest-to-rest move, M·a averages out and friction is the same both ways up:
    the pressure force differs by the load F_l = M·g (3.3.18)."""
    study = {
        "name": "o", "controllers": ["backstepping"], "gain_sets": ["experiment"], "trajectories": ["step-20mm"],
        "sensors": ["observer"], "duration": 2.0, "nominal": "horizontal",
        "scenarios": [{"name": "horizontal"}, {"name": "vertical", "set": {"load.orientation": "vertical"}}],
    }
    result = run_study(parse(study, "o.yaml"), out=tmp_path / "o", executor=SerialExecutor(), plots=False)
    force = {r["scenario"]: r["mean_force_N"] for r in result.rows}
    assert force["vertical"] - force["horizontal"] == pytest.approx(1.532 * 9.81, rel=0.05)


def _oscillation_Hz(run) -> float:
    y = run.log["y_true_m"]
    x = y - y.mean()
    crossings = np.flatnonzero(np.diff(np.sign(x)) != 0)
    t = run.log["t_s"][crossings]
    return (len(crossings) - 1) / 2.0 / (t[-1] - t[0])


def test_a_lighter_payload_raises_the_natural_frequency(tmp_path):
    """Valves shut, friction off, the piston let go off its equilibrium: the trapped air is a
    spring, and the payload oscillates on it at sqrt(k/M)/(2π), faster for a lighter payload."""
    masses = [0.8, 1.532, 2.326]
    study = {
        "name": "f", "controllers": ["open-loop"], "sensors": ["ideal"], "duration": 1.0,
        "set": {"controllers.open-loop.settings.amplitude": "0 V", "friction.coulomb": "0 N", "friction.static": "0 N",
                "friction.viscous": "0.5 N*s/m", "initial.position": "10 mm", "initial.pressure_a": "0.4 MPa",
                "initial.pressure_b": "0.3 MPa"},
        "grid": {"load.moving_mass": {"values": [f"{m} kg" for m in masses], "applies": "plant"}},
    }
    result = run_study(parse(study, "f.yaml"), out=tmp_path / "f", executor=SerialExecutor(), plots=False)
    frequency = [_oscillation_Hz(load_run(r["folder"])) for r in result.rows]
    assert frequency[0] > frequency[1] > frequency[2]
    # Nearly sqrt(M) scaling (the air spring is nonlinear at this amplitude).
    assert frequency[0] / frequency[2] == pytest.approx(math.sqrt(masses[2] / masses[0]), rel=0.08)


def test_the_module_runs_without_a_terminal(tmp_path):
    """`python -m pneumo_cli study` under a pipe: no progress bar, the rows still come back."""
    out = subprocess.run(
        [sys.executable, "-m", "pneumo_cli", "study", "--ctrl", "backstepping", "--traj", "sine-1hz", "--duration", "0.2",
         "--executor", "serial", "--no-plots", "--json", "--out", str(tmp_path / "s")],
        capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert len(json.loads(out.stdout)["rows"]) == 1 and out.stderr == ""


@pytest.mark.slow
def test_ctrl_c_on_the_command_line_keeps_finished_runs_leaves_no_worker_and_resume_finishes(tmp_path):
    import os
    import signal
    import time

    folder = tmp_path / "s"
    study = _write(tmp_path / "many.yaml", {
        "name": "many", "controllers": ["backstepping"], "trajectories": ["sine-1hz"], "duration": 0.3, "repetitions": 6,
        "sensors": ["full"],
    })
    command = [sys.executable, "-m", "pneumo_cli", "study", str(study), "--out", str(folder), "--executor", "local:2", "--no-plots"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    progress = folder / "progress.jsonl"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (progress.is_file() and progress.read_text().count("\n") >= 2):
        time.sleep(0.05)
    children = subprocess.run(["pgrep", "-P", str(process.pid)], capture_output=True, text=True).stdout.split()
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == 130, stderr
    assert "continue with --resume" in stderr and "Traceback" not in stderr
    kept = json.loads((folder / "rows.json").read_text())["rows"]
    assert 2 <= len(kept) < 6 and all(r["status"] == "ok" for r in kept)
    time.sleep(0.5)
    assert children and not [pid for pid in children if os.path.exists(f"/proc/{pid}")]  # the workers are gone
    resumed = subprocess.run(command + ["--resume", "--json"], capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    rows = json.loads(resumed.stdout)["rows"]
    assert len(rows) == 6 and [r["key"] for r in kept] == [r["key"] for r in rows if r["key"] in {k["key"] for k in kept}]
    assert all(r["rmse_mm"] == k["rmse_mm"] for r in rows for k in kept if r["key"] == k["key"])


@pytest.mark.slow
def test_a_plain_install_lists_and_runs_the_shipped_studies(tmp_path):
    """`pip install .` (not editable) ships the study package and the study YAMLs."""
    import os
    import shutil
    import sysconfig

    root = Path(__file__).resolve().parents[1]
    source = tmp_path / "source"
    shutil.copytree(root, source, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "runs", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis"))
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target), str(source)],
        capture_output=True, text=True, timeout=300,
    )
    assert install.returncode == 0, install.stderr
    assert sorted(p.name for p in (target / "pneumo_profiles" / "studies").glob("*.yaml")) == [
        "generality.yaml", "orientation.yaml", "payload.yaml", "valve-limits.yaml"]
    assert (target / "pneumo_cli" / "py.typed").is_file()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), sysconfig.get_paths()["purelib"]])}

    def pneumo(*args):
        code = ("import sys, pneumo_cli, runpy; assert pneumo_cli.__file__.startswith(%r), pneumo_cli.__file__; "
                "sys.argv = ['pneumo', *%r]; runpy.run_module('pneumo_cli', run_name='__main__')" % (str(target), list(args)))
        return subprocess.run([sys.executable, "-S", "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)

    listed = pneumo("study", "list")
    assert listed.returncode == 0, listed.stderr
    assert all(name in listed.stdout for name in ("payload", "orientation", "generality", "valve-limits"))
    ran = pneumo("study", "valve-limits", "--duration", "0.2", "--executor", "serial", "--out", "vl")
    assert ran.returncode == 0, ran.stderr
    assert "Table 5.4.2" in ran.stdout and "ideal valves" in ran.stdout and "16 runs" in ran.stdout


def test_the_documented_example_study_is_valid_and_has_the_size_the_docs_give(tmp_path):
    import re

    text = (Path(__file__).resolve().parents[1] / "docs" / "studies.md").read_text(encoding="utf-8")
    block = re.search(r"## Writing a study\n\n```yaml\n(.*?)```", text, re.S).group(1)
    p = plan(parse(yaml.safe_load(block), "docs/studies.md"), None)
    assert (len(p.scenarios), len(p.runs)) == (30, 600)
