"""Studies at scale: rows without run folders (the compiled batch, each plant-only variant derived
from one prepared root) equal to the rows of the same study with a folder per run; every row names
the command that repeats it; folders where asked; a bad plant-only value refused up front."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys

import pytest

from pneumo_cli.errors import PneumoError
from pneumo_cli.study import builtin, parse, run_study
from pneumo_cli.study import runner

MEASURED = ("status", "reason", "rmse_mm", "max_error_mm", "sse_mm", "mean_force_N", "scenario", "seed", "key", "repeat")


def _study(**extra):
    return parse({
        "name": "scale", "controllers": ["backstepping"], "gain_sets": ["experiment"], "trajectories": ["sine-1hz"],
        "sensors": ["full"], "duration": 1.2, "repetitions": 2,
        "grid": {"load.moving_mass": {"values": ["1.1 kg", "1.9 kg", "2.6 kg"], "applies": "plant"},
                 "friction.coulomb": {"values": ["2.9 N", "3.6 N"], "applies": "plant"}},
        **extra,
    }, "test_study_scale.py")


def _measured(rows):
    return [{k: r[k] for k in MEASURED} for r in rows]


def test_rows_without_run_folders_equal_rows_with_them(tmp_path):
    pytest.importorskip("numba")
    kept = run_study(_study(), out=tmp_path / "kept", executor="serial", plots=False, run_folders="all")
    bare = run_study(_study(), out=tmp_path / "bare", executor="serial", plots=False, run_folders="none")
    assert len(kept.rows) == len(bare.rows) == 12
    assert all(r["folder"] for r in kept.rows) and not any(r["folder"] for r in bare.rows)
    assert _measured(bare.rows) == _measured(kept.rows)
    assert len({r["rmse_mm"] for r in bare.rows}) == 12  # every payload, friction and seed changes the run
    assert all(r["mean_force_N"] is not None for r in bare.rows)
    assert not (tmp_path / "bare" / "runs").exists() and not any((tmp_path / "bare" / "scenarios").iterdir())
    assert (tmp_path / "bare" / "rows.csv").is_file()


def test_a_rows_command_repeats_its_run(tmp_path):
    result = run_study(_study(repetitions=1), out=tmp_path / "st", executor="serial", plots=False, run_folders="none")
    row = result.rows[-1]
    command = shlex.split(row["repeat"])
    assert command[:2] == ["pneumo", "sim"]
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", *command[1:], "--no-plots", "--json",
                           "--out", str(tmp_path / "again")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["rmse_mm"] == row["rmse_mm"]


def test_run_folders_auto_keeps_them_for_small_studies_only(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "AUTO_FOLDERS_UP_TO", 3)
    small = _study(repetitions=1, grid={"load.moving_mass": {"values": ["1.1 kg", "1.9 kg"], "applies": "plant"}},
                   duration=0.3)
    large = _study(repetitions=1, duration=0.3)
    kept = run_study(small, out=tmp_path / "small", executor="serial", plots=False)
    assert all(r["folder"] for r in kept.rows) and len(kept.rows) == 2
    bare = run_study(large, out=tmp_path / "large", executor="serial", plots=False)
    assert len(bare.rows) == 6 and not any(r["folder"] for r in bare.rows)
    for name in builtin.names():  # the chapter-5 studies keep a folder per run, for their figures
        assert builtin.load(name).run_folders == "all", name


def test_a_bad_plant_value_is_refused_before_anything_runs(tmp_path):
    study = _study(grid={"load.moving_mass": {"values": ["1.1 kg", "-3 kg"], "applies": "plant"}})
    with pytest.raises(PneumoError) as caught:
        run_study(study, out=tmp_path / "st", executor="serial", plots=False, run_folders="none")
    assert str(caught.value).startswith("study scale: scenario ") and "backend.sim.plant.load.moving_mass" in str(caught.value)
    assert not (tmp_path / "st").exists()


def test_run_folders_must_be_a_known_choice(tmp_path):
    with pytest.raises(PneumoError, match="--run-folders some: expected all, none or auto"):
        run_study(_study(), out=tmp_path / "st", executor="serial", plots=False, run_folders="some")
