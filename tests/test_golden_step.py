"""A reference step response, kept under tests/golden and updated only deliberately
(PNEUMO_UPDATE_GOLDEN=1): any change to the plant, the valves, the sensor chain or the
backstepping controller that moves the response shows up here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from conftest import golden_file

from pneumo_cli.session import RunRequest, simulate

GOLDEN = Path(__file__).parent / "golden" / "step-backstepping-simulation.csv"
COLUMNS = ("t", "y_true", "pa_true", "pb_true", "u1", "u2", "u3", "u4")


def test_reference_step_response(tmp_path):
    outcome = simulate(RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", gains="simulation",
                                  sensors="observer", plots=False, out=tmp_path / "run"))
    log = outcome.result.recorder.as_arrays()
    every = slice(0, None, 25)  # 40 samples per second
    table = np.column_stack([log[name][every] for name in COLUMNS])
    golden_file(GOLDEN, lambda path: np.savetxt(path, table, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.12g"))
    golden = np.loadtxt(GOLDEN, delimiter=",", skiprows=1)
    assert golden.shape == table.shape
    scale = np.maximum(np.max(np.abs(golden), axis=0), 1e-12)
    worst = np.max(np.abs(table - golden) / scale, axis=0)
    assert np.all(worst < 1e-6), dict(zip(COLUMNS, worst))
