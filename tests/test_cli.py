"""The CLI as a user meets it: help everywhere, golden --help pages, the metrics contract."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import golden_file

from pneumo_cli import registry

GOLDEN = Path(__file__).parent / "golden"
ENV = {**os.environ, "COLUMNS": "100", "TERM": "dumb", "NO_COLOR": "1", "PYTHONIOENCODING": "utf-8", "LANG": "C.UTF-8"}

COMMANDS = [
    [], ["sim"], ["run"], ["profiles"], ["profiles", "list"], ["profiles", "show"], ["profiles", "validate"],
    ["plugins"], ["plugins", "list"], ["log"], ["log", "show"], ["log", "export"], ["log", "plot"],
    ["report"], ["report", "thesis"], ["tune"], ["tune", "gains"],
    ["identify"], ["identify", "valve"], ["identify", "friction"], ["identify", "sensors"], ["calibrate"], ["calibrate", "sensors"],
]


def pneumo(*args, env=ENV, cwd=None):
    return subprocess.run([sys.executable, "-m", "pneumo_cli", *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=120)


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "pneumo")
def test_every_command_has_help(command):
    result = pneumo(*command, "--help")
    assert result.returncode == 0, result.stderr
    text = result.stdout
    assert "Usage:" in text
    # The first paragraph of help is there, not an empty docstring.
    body = [line for line in text.splitlines()[3:] if line.strip() and not set(line.strip()) <= set("╭─╮│╰╯ ")]
    assert body, text


@pytest.mark.parametrize("name", ["pneumo", "sim", "run"])
def test_golden_help(name):
    args = [] if name == "pneumo" else [name]
    text = pneumo(*args, "--help").stdout
    path = GOLDEN / f"help-{name}.txt"
    golden_file(path, lambda p: p.write_text(text))
    assert text == path.read_text(), f"--help of {name} changed; if on purpose, rerun with PNEUMO_UPDATE_GOLDEN=1"


def test_every_plugin_has_help_and_a_contract():
    """Each schema field has an explicit YAML key (the attribute name is that key plus its SI unit,
    e.g. k1 -> k1_per_s), and an unknown key is refused, not ignored."""
    from pydantic import ValidationError

    for kind in registry.KINDS:
        for plugin in registry.find(kind):
            cls = registry.load(kind, plugin.name)
            assert (cls.__doc__ or "").strip(), plugin.label
            for schema in registry._REQUIRED_SCHEMAS[kind]:
                model = getattr(cls, schema)
                for field_name, field in model.model_fields.items():
                    assert isinstance(field.alias, str) and field.alias, f"{plugin.label} {schema}.{field_name}: no YAML key"
                    assert field_name == field.alias or field_name.startswith(field.alias + "_"), (plugin.label, field_name)
                with pytest.raises(ValidationError, match="not_a_key|Extra inputs"):
                    model.model_validate({"not_a_key": 1})


def test_plugins_list_shows_kind_name_and_distribution():
    result = pneumo("plugins", "list", env={**ENV, "COLUMNS": "250"})
    assert result.returncode == 0, result.stderr
    for group in ("pneumo.controllers", "pneumo.valve_models", "pneumo.friction_models", "pneumo.backends"):
        assert group in result.stdout
    assert "backstepping" in result.stdout and "pneumo 0.1.0" in result.stdout


def test_sim_json_metrics_contract_and_run_folder(tmp_path):
    out = tmp_path / "run"
    result = pneumo("sim", "--ctrl", "backstepping", "--traj", "step-20mm", "--json", "--out", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    metrics = json.loads(result.stdout)
    for key in ("rmse_mm", "max_error_mm", "sse_mm", "ticks", "overruns", "timing_us"):
        assert key in metrics
    assert set(metrics["timing_us"]) == {"median", "p99", "max"}
    assert metrics["ticks"] == 3000 and metrics["sse_mm"] is not None
    for name in ("profile.yaml", "log.csv", "log.mat", "metrics.json", "overview.svg"):
        assert (out / name).is_file(), name
    assert not (out / "position.png").exists()  # one figure per sim; `pneumo log plot` draws the panels
    assert metrics.pop("run_folder") == str(out)  # --json names the run folder, absolute
    assert json.loads((out / "metrics.json").read_text()) == metrics
    # The resolved profile repeats the run: same controller, gains, trajectory, duration, result.
    again = pneumo("sim", "--profile", str(out), "--json", "--no-plots", "--out", str(tmp_path / "again"), cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    repeated = json.loads(again.stdout)
    assert (repeated["controller"], repeated["trajectory"], repeated["ticks"]) == ("backstepping", "step-20mm", 3000)
    assert repeated["rmse_mm"] == metrics["rmse_mm"] and repeated["sse_mm"] == metrics["sse_mm"]


def test_default_run_folder_is_timestamped_under_runs(tmp_path):
    result = pneumo("sim", "--duration", "0.2", "--no-plots", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    folders = list((tmp_path / "runs").iterdir())
    assert len(folders) == 1 and folders[0].name.endswith("-3sd-t-backstepping-step-20mm")  # the profile's controller


def test_log_export_and_show(tmp_path):
    out = tmp_path / "run"
    assert pneumo("sim", "--duration", "0.3", "--no-plots", "--out", str(out)).returncode == 0
    shown = pneumo("log", "show", str(out))
    assert shown.returncode == 0 and "300" in shown.stdout
    exported = pneumo("log", "export", str(out), "--format", "mat")
    assert exported.returncode == 0, exported.stderr
    from scipy.io import loadmat

    mat = loadmat(out / "log-export.mat")
    assert mat["t"].shape == (300, 1) and mat["pa"].shape == (300, 1)
    bad = pneumo("log", "show", str(tmp_path / "nothing"))
    assert bad.returncode == 1 and "no tick log" in bad.stderr
