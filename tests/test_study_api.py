"""Results as data in Python: run folders read back, simulations in memory, DataFrames with units,
and the caller's matplotlib backend left alone."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from pneumo_cli.results import load_run, outcomes_to_dataframe, simulate_in_memory, with_units
from pneumo_cli.session import RunRequest, simulate

pd = pytest.importorskip("pandas")


def test_load_run_reads_back_what_sim_wrote(tmp_path):
    outcome = simulate(RunRequest(ctrl="backstepping", traj="sine-1hz", duration=0.3, out=tmp_path / "run", plots=False))
    run = load_run(tmp_path / "run")  # a Path
    again = load_run(str(tmp_path / "run" / "log.csv"))  # a str, the log file itself
    assert run.metrics == json.loads((tmp_path / "run" / "metrics.json").read_text()) == again.metrics
    assert run.profile["run"]["controller"] == "backstepping"
    log = outcome.result.recorder.as_arrays()
    assert run.log["t_s"].size == log["t"].size == 300
    np.testing.assert_allclose(run.log["y_m"], log["y"], rtol=1e-11)  # the CSV keeps 12 digits
    df = run.to_dataframe()
    assert df.index.name == "t_s" and {"y_m", "v_m_per_s", "a_m_per_s2", "pa_Pa", "u1_V", "compute_us"} <= set(df.columns)


def test_a_simulation_in_memory_matches_one_on_disk_and_leaves_no_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    memory = simulate_in_memory(ctrl="inverse-dynamics", traj="step-20mm", duration=0.4, sensors="full",
                                set=[("sensors.noise.seed", 3)])
    disk = simulate(RunRequest(ctrl="inverse-dynamics", traj="step-20mm", duration=0.4, sensors="full",
                               set=[("sensors.noise.seed", 3)], out=tmp_path / "disk", plots=False))
    assert memory.folder is None and memory.metrics["rmse_mm"] == disk.metrics["rmse_mm"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["disk"]  # nothing else was written here
    assert set(with_units(disk.result.recorder.as_arrays())) == set(memory.log)


def test_outcomes_become_a_dataframe_with_units_in_the_names():
    from pneumo_cli.batch import RunSpec, SerialExecutor, run_batch

    outcomes = run_batch([RunSpec("a", ctrl="backstepping", traj="sine-1hz", duration=0.2),
                          RunSpec("b", ctrl="backstepping", traj="nope")], SerialExecutor())
    df = outcomes_to_dataframe(outcomes)
    assert list(df["key"]) == ["a", "b"] and list(df["status"]) == ["ok", "error"]
    assert df.loc[0, "rmse_mm"] == outcomes[0].rmse_mm and "max_error_mm" in df


def test_library_code_leaves_the_callers_matplotlib_backend_alone(tmp_path):
    script = f"""
import matplotlib
matplotlib.use("svg")
from pneumo_cli.session import RunRequest, simulate
from pneumo_cli.study import parse, run_study
simulate(RunRequest(ctrl="backstepping", traj="sine-1hz", duration=0.2, out=r"{tmp_path / 'run'}", plots=True))
run_study(parse({{"name": "b", "controllers": ["backstepping"], "trajectories": ["sine-1hz"], "duration": 0.2,
                  "grid": {{"load.moving_mass": {{"values": ["1.4 kg", "1.6 kg"], "applies": "plant"}}}}}}, "b.yaml"),
          out=r"{tmp_path / 'study'}", executor="serial")
print(matplotlib.get_backend())
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "svg"
    assert (tmp_path / "run" / "overview.svg").is_file()
    assert len(list((tmp_path / "study" / "plots").glob("*.png"))) == 1


def test_the_package_ships_py_typed():
    from importlib import resources

    assert resources.files("pneumo_cli").joinpath("py.typed").is_file()
