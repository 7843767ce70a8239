"""Results as data, for notebooks: a run folder read back, a simulation in memory, tables as pandas.

    >>> from pneumo_cli.results import load_run, simulate_in_memory
    >>> run = simulate_in_memory(ctrl="backstepping", traj="sine-1hz", duration=1.0)
    >>> run.metrics["rmse_mm"], run.log["y_m"][:3]          # numpy arrays, units in the names
    >>> df = run.to_dataframe()                              # pandas, if installed

Column names carry their unit as a suffix (``t_s``, ``y_m``, ``pa_Pa``, ``u1_V``, ``compute_us``,
``rmse_mm``), so a table keeps its units wherever it goes. Paths may be ``str`` or ``Path``.
Nothing here touches matplotlib's backend.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneumo_cli.errors import PneumoError
from pneumo_cli.recorder import COLUMNS, UNITS

_UNIT_SUFFIX = {"m/s": "m_per_s", "m/s^2": "m_per_s2"}


def unit_name(column: str, unit: str) -> str:
    """``("v", "m/s")`` → ``"v_m_per_s"``: a log column's name with its unit (once: ``compute_us``
    and ``y_V`` already carry theirs)."""
    suffix = _UNIT_SUFFIX.get(unit, unit)
    return column if column.endswith(f"_{suffix}") else f"{column}_{suffix}"


#: Log column → its name with the unit (``pa`` → ``pa_Pa``).
UNIT_NAMES = {c: unit_name(c, u) for c, u in zip(COLUMNS, UNITS)}


def with_units(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A tick log (recorder column names) renamed to names with units."""
    return {UNIT_NAMES.get(k, k): v for k, v in log.items()}


def _pandas():
    try:
        import pandas
    except ImportError:
        raise PneumoError("this needs pandas: pip install pandas (or pip install 'pneumo[pandas]')") from None
    return pandas


@dataclass
class Run:
    """One run as data: its resolved profile, its metrics and its tick log (numpy, units in the names)."""

    folder: Path | None
    profile: dict[str, Any]
    metrics: dict[str, Any]
    log: dict[str, np.ndarray] = field(repr=False)

    def to_dataframe(self):
        """The tick log as a pandas DataFrame indexed by ``t_s``."""
        df = _pandas().DataFrame(self.log)
        return df.set_index("t_s") if "t_s" in df else df

    def arrays(self) -> dict[str, np.ndarray]:
        return dict(self.log)


def load_run(path: str | os.PathLike) -> Run:
    """Read a run folder (or its ``log.csv``) back: profile, metrics and the whole tick log, through
    :func:`pneumo_cli.runfolder.load_run` (one-line errors for a folder that is not a run's)."""
    from pneumo_cli import runfolder

    folder = Path(path)
    if folder.is_file():
        folder = folder.parent
    run = runfolder.load_run(folder)
    return Run(run.folder, run.profile, run.metrics or {}, with_units(run.log()))


def simulate_in_memory(profile: str | os.PathLike = "3sd-t", **options: Any) -> Run:
    """``pneumo sim`` without a run folder: the same options as :class:`~pneumo_cli.session.RunRequest`
    (``ctrl``, ``traj``, ``gains``, ``set=[(key, value)]``, ``sensors``, ``duration``, ...).

    The loop writes its log to a temporary folder that is removed before this returns; the
    returned :class:`Run` holds everything in memory (``folder`` is None).
    """
    from pneumo_cli.session import RunRequest, execute, prepare

    options.pop("out", None)
    options.setdefault("plots", False)
    request = RunRequest(profile=os.fspath(profile), **options)
    prepared = prepare(request)
    scratch = Path(tempfile.mkdtemp(prefix="pneumo-"))
    try:
        outcome = execute(prepared, scratch / "run", plots=False)
        log = outcome.result.recorder.as_arrays()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return Run(None, prepared.resolved, outcome.metrics, with_units(log))


def rows_to_dataframe(rows: list[dict[str, Any]]):
    """A study's (or a batch's) rows as a pandas DataFrame; the columns already carry units."""
    return _pandas().DataFrame(rows)


def outcomes_to_dataframe(outcomes) -> Any:
    """Batch-engine outcomes as a DataFrame: key, status, reason, seconds, folder, and every
    scalar metric (``rmse_mm``, ``max_error_mm``, ...)."""
    records = []
    for o in outcomes:
        record = {"key": o.key, "status": getattr(o.status, "value", o.status), "reason": o.reason,
                  "seconds": o.seconds, "folder": o.folder}
        record.update({k: v for k, v in (o.metrics or {}).items() if not isinstance(v, (dict, list))})
        records.append(record)
    return _pandas().DataFrame(records)
