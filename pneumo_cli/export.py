"""Tick-log export: CSV (written as the run goes, see :mod:`pneumo_cli.recorder`) and MATLAB .mat."""

from __future__ import annotations

from pathlib import Path

from pneumo_cli.recorder import COLUMNS, UNITS


def write_mat(path: Path, log: dict) -> None:
    from scipy.io import savemat

    data = {name: log[name] for name in COLUMNS if name in log}
    data["units"] = [f"{name} [{unit}]" for name, unit in zip(COLUMNS, UNITS)]
    tmp = path.with_suffix(".mat.tmp")
    savemat(tmp, data, do_compression=True, oned_as="column")
    tmp.replace(path)


def write_csv(path: Path, log: dict) -> None:
    import numpy as np

    names = [n for n in COLUMNS if n in log]
    table = np.column_stack([log[n] for n in names]) if names else np.zeros((0, 0))
    tmp = path.with_suffix(".csv.tmp")
    np.savetxt(tmp, table, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    tmp.replace(path)
