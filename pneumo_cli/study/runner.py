"""Run a study into its folder: validate every cell first, then the runs on an executor, each
finished run checkpointed at once (so Ctrl-C keeps it and ``resume`` skips it), then the rows,
the tables and the overlay plots.

The study folder::

    study.yaml              the definition as run (defaults filled in)
    scenarios/<slug>.yaml   each scenario's resolved system profile (backend.sim.plant included)
    runs/<key>/             one run folder per run (profile.yaml repeats it with `pneumo sim -p`)
    progress.jsonl          one line per finished run, appended as runs finish
    rows.csv, rows.json     one row per run
    tables.json, tables.txt the thesis's kinds of tables
    plots/*.png             Fig. 5.2.1-style overlays of the scenarios
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pneumo_cli import batch
from pneumo_cli.errors import PneumoError
from pneumo_cli.profiles import loader
from pneumo_cli.study import builtin, tables as tabling
from pneumo_cli.study.model import StudyDefinition
from pneumo_cli.study.plan import ROW_KEYS, Plan, PlannedRun, plan as make_plan

PROGRESS = "progress.jsonl"


@dataclass
class StudyResult:
    """What a study produced: one row per run (dicts with :data:`ROW_KEYS`), and its tables."""

    definition: StudyDefinition
    folder: Path | None
    rows: list[dict[str, Any]]
    tables: dict[str, Any]
    total: int
    plots: list[Path] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return len(self.rows) == self.total

    def to_dataframe(self):
        """The rows as a pandas DataFrame, units in the column names (``rmse_mm``, ``mean_force_N``)."""
        from pneumo_cli.results import rows_to_dataframe

        return rows_to_dataframe(self.rows)

    def array(self, key: str = "rmse_mm"):
        """One column of the rows as a numpy array (``None`` → NaN for numbers)."""
        import numpy as np

        values = [r.get(key) for r in self.rows]
        if all(v is None or isinstance(v, (int, float)) for v in values):
            return np.array([np.nan if v is None else v for v in values], dtype=float)
        return np.array(values, dtype=object)

    def text(self) -> str:
        return tabling.format_text(self.tables)


def load(ref: str | os.PathLike) -> StudyDefinition:
    """A study by shipped name or by path to a YAML file."""
    return builtin.load(ref)


def default_folder(definition: StudyDefinition, root: Path = Path("runs")) -> Path:
    from pneumo_cli.session import fresh_folder

    return fresh_folder(root, f"study-{definition.name}-")


def latest_folder(definition: StudyDefinition, root: Path = Path("runs")) -> Path | None:
    """The newest ``runs/study-NAME-*`` folder (what ``--resume`` continues without ``--out``)."""
    candidates = sorted(p for p in root.glob(f"study-{definition.name}-*") if (p / PROGRESS).is_file())
    return candidates[-1] if candidates else None


def _request(spec: batch.RunSpec):
    # batch._request passes ``out`` on to RunRequest.out (Path | None); its annotation says Path.
    return batch._request(spec, None)


def validate_plan(p: Plan, source: str) -> dict[str, dict]:
    """Prepare one run of every distinct cell before anything runs, so a bad scenario key, gain
    set or trajectory is one line naming the study file, and nothing is half-written. Returns each
    scenario's resolved system profile and, per run key, the facts the tables need (stroke,
    trajectory name)."""
    from pneumo_cli.session import prepare

    prepared_by_cell: dict[tuple, Any] = {}
    scenario_profiles: dict[str, dict] = {}
    facts: dict[str, dict] = {}
    for run in p.runs:
        cell = (run.scenario.slug, run.controller, run.gain_set, run.trajectory_index, run.sensors)
        prepared = prepared_by_cell.get(cell)
        if prepared is None:
            try:
                prepared = prepare(_request(run.spec))
            except PneumoError as exc:
                raise PneumoError(f"{source}: scenario {run.scenario.name!r}, {run.controller}, "
                                  f"trajectory {run.trajectory.name or 'default'}: {exc}") from None
            prepared_by_cell[cell] = prepared
            scenario_profiles.setdefault(run.scenario.slug, prepared.resolved["system"])
        facts[run.spec.key] = {
            "stroke_mm": prepared.system.cylinder.stroke_m * 1e3,
            "trajectory": run.trajectory.label or prepared.trajectory_profile.name,
            "profile": prepared.system.name,
            "valve_model": prepared.system.valves.model,
        }
    return {"scenarios": scenario_profiles, "facts": facts}


def mean_force_N(folder: str | None) -> float | None:
    """Mean driving force P_a·A_a − P_b·A_b − P_0·A_rod over the run (3.3.18's pressure terms),
    from the run folder's log and profile: in a vertical mounting it carries M·g more.

    Read with libyaml and numpy's C reader, two columns' worth: this runs after every study run."""
    if not folder:
        return None
    log_path, profile_path = Path(folder) / "log.csv", Path(folder) / "profile.yaml"
    if not (log_path.is_file() and profile_path.is_file()):
        return None
    import numpy as np
    import yaml

    from pneumo_cli.profiles.schema import SystemProfile

    with open(profile_path, encoding="utf-8") as handle:
        data = yaml.load(handle, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    system = loader.validate(SystemProfile, data["system"], str(profile_path), "system")
    with open(log_path, encoding="utf-8") as handle:
        header = handle.readline().strip().split(",")
    columns = [header.index(c) for c in ("pa_true", "pb_true", "pa", "pb")]
    values = np.loadtxt(log_path, delimiter=",", skiprows=1, usecols=columns, ndmin=2)
    if not values.size:
        return None
    pa, pb = values[:, 0], values[:, 1]
    if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
        pa, pb = values[:, 2], values[:, 3]  # no truth (a replayed or real run): the measurement
    if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
        return None
    cyl = system.cylinder
    force = pa * cyl.area_a_m2 - pb * cyl.area_b_m2 - system.gas.atmospheric_pressure_Pa * cyl.area_rod_m2
    return float(np.mean(force))


def run_one(spec: batch.RunSpec) -> batch.Outcome:
    """One study run in a worker: the batch engine's outcome, plus the mean driving force read
    from its run folder (so a remote worker computes it where the folder is)."""
    outcome = batch.run_spec(spec)
    try:
        outcome.metrics["mean_force_N"] = mean_force_N(outcome.folder)
    except Exception:  # a missing or cut log leaves the column empty, not the study broken
        outcome.metrics["mean_force_N"] = None
    return outcome


def _row(run: PlannedRun, done: dict, facts: dict) -> dict[str, Any]:
    m = done.get("metrics") or {}
    row = {
        "scenario": run.scenario.name,
        "controller": run.controller,
        "gain_set": run.gain_set or m.get("gain_set"),
        "trajectory": facts.get("trajectory") or m.get("trajectory"),
        "trajectory_index": run.trajectory_index,
        "sensors": run.sensors,
        "seed": run.seed,
        "repetition": run.repetition,
        "rmse_mm": m.get("rmse_mm"),
        "max_error_mm": m.get("max_error_mm"),
        "sse_mm": m.get("sse_mm"),
        "rmse_measured_mm": m.get("rmse_measured_mm"),
        "max_error_measured_mm": m.get("max_error_measured_mm"),
        "sse_measured_mm": m.get("sse_measured_mm"),
        "status": done.get("status"),
        "reason": done.get("reason"),
        "mean_force_N": m.get("mean_force_N"),
        "profile": facts.get("profile") or m.get("profile"),
        "valve_model": facts.get("valve_model") or m.get("valve_model"),
        "stroke_mm": facts.get("stroke_mm"),
        "seconds": done.get("seconds"),
        "key": run.spec.key,
        "folder": done.get("folder"),
    }
    for key, value in run.scenario.parameters:
        row[f"param:{key}"] = value
    # Strict JSON downstream: a non-finite number is no number.
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def _read_progress(folder: Path) -> dict[str, dict]:
    path = folder / PROGRESS
    done: dict[str, dict] = {}
    if not path.is_file():
        return done
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by a kill
        if item.get("status") != batch.RunStatus.ERROR.value:
            done[item["key"]] = item
    return done


def write_rows(folder: Path, rows: list[dict]) -> None:
    columns = list(ROW_KEYS) + sorted({k for r in rows for k in r if k.startswith("param:")})
    tmp = folder / "rows.csv.tmp"
    with open(tmp, "w", encoding="utf-8", newline="") as handle:
        writer = csv.DictWriter(handle, columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    tmp.replace(folder / "rows.csv")
    _write_json(folder / "rows.json", {"rows": rows})


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default) + "\n", encoding="utf-8")
    tmp.replace(path)


def _write_text_atomic(path: Path, text: str) -> None:
    """Written beside, then renamed over: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _json_default(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _spec_dict(spec: batch.RunSpec) -> dict:
    """A spec as JSON data, to tell on ``--resume`` whether a finished run is still the one asked for."""
    from dataclasses import asdict

    data = asdict(spec)
    return json.loads(json.dumps(data, default=_json_default))


def _check_same_plan(folder: Path, p: Plan, done: dict[str, dict]) -> None:
    planned = {r.spec.key: _spec_dict(r.spec) for r in p.runs}
    for key, item in done.items():
        before = item.get("spec")
        now = planned.get(key)
        if now is None or before is None:
            continue  # a run this plan no longer has is left out of the rows; an old line has no spec
        changed = [field for field in now if now[field] != before.get(field)]
        if changed:
            field = changed[0]
            raise PneumoError(
                f"--resume: {folder} was run with {field}={before.get(field)!r}, now {field}={now[field]!r} "
                f"(run {key}); resume with the same settings, or start a new --out"
            )


def _clear_unfinished(run_root: Path, todo: list[PlannedRun]) -> None:
    """A run cut short by Ctrl-C left part of its folder; it runs again from scratch (a run folder
    is written by one run, never topped up)."""
    import shutil

    for run in todo:
        target = Path(run.spec.out) if run.spec.out else None
        if target is not None and target.parent == run_root and target.is_dir():
            shutil.rmtree(target)


def _start_folder(folder: Path, definition: StudyDefinition, scenario_profiles: dict[str, dict]) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "study.yaml").write_text(loader.to_yaml(definition.model_dump(mode="json", exclude_none=True)), encoding="utf-8")
        scenario_dir = folder / "scenarios"
        scenario_dir.mkdir(exist_ok=True)
        for slug, system in scenario_profiles.items():
            (scenario_dir / f"{slug}.yaml").write_text(loader.to_yaml(system), encoding="utf-8")
        (folder / PROGRESS).touch()
    except OSError as exc:
        raise PneumoError(f"--out {folder}: cannot write the study folder: {exc.strerror or exc}") from None


def run_study(
    study: StudyDefinition | str | os.PathLike,
    out: str | os.PathLike | None = None,
    executor: batch.Executor | str | None = None,
    resume: bool = False,
    duration: float | None = None,
    repetitions: int | None = None,
    plots: bool = True,
    keep_runs: bool = True,
    workers: int | None = None,
    on_planned: Callable[[int, int], None] | None = None,
    on_row: Callable[[dict], None] | None = None,
    source: str | None = None,
) -> StudyResult:
    """Run ``study`` (a definition, a shipped name or a YAML path) into the folder ``out``.

    ``executor``: an :class:`~pneumo_cli.batch.Executor`, or its text (``local:N``,
    ``dask://HOST:PORT``). ``resume``: skip the runs already checkpointed in ``out``.
    ``keep_runs=False``: no folder at all (runs in temporary folders, no plots; rows in memory).
    ``on_planned(total, already_done)`` is called once before the runs, ``on_row(row)`` per
    finished run. On Ctrl-C the rows so far are written and KeyboardInterrupt propagates.
    """
    if isinstance(study, StudyDefinition):
        definition, source = study, source or f"study {study.name}"
    else:
        definition, source = builtin.load_with_source(study)
    folder = Path(out).resolve() if out is not None else (default_folder(definition).resolve() if keep_runs else None)
    if resume and folder is not None and not (folder / PROGRESS).is_file():
        raise PneumoError(f"--resume: {folder} holds no study to resume (no {PROGRESS})")
    if folder is not None and not resume and (folder / PROGRESS).is_file():
        raise PneumoError(f"--out {folder}: holds a study already; add --resume to continue it, or choose another folder")
    p = make_plan(definition, None if folder is None else str(folder / "runs"), duration, repetitions)
    checked = validate_plan(p, source)
    facts = checked["facts"]
    done = _read_progress(folder) if (resume and folder is not None) else {}
    if done and folder is not None:
        _check_same_plan(folder, p, done)
    # The executor before any file: a bad --executor or an unreachable cluster leaves nothing behind.
    owns_executor = executor is None or isinstance(executor, str)
    ex = make_executor(executor, workers) if executor is None or isinstance(executor, str) else executor
    try:
        if folder is not None:
            _start_folder(folder, definition, checked["scenarios"])
    except BaseException:
        if owns_executor:
            ex.close(cancel=True)
        raise
    todo = [r for r in p.runs if r.spec.key not in done]
    if resume and folder is not None:
        _clear_unfinished(folder / "runs", todo)
    if on_planned:
        on_planned(len(p.runs), len(p.runs) - len(todo))
    by_key = {r.spec.key: r for r in p.runs}
    progress_file = open(folder / PROGRESS, "a", encoding="utf-8") if folder is not None else None

    def finished(outcome: batch.Outcome) -> None:
        result = outcome.to_dict()
        result["spec"] = _spec_dict(by_key[outcome.key].spec)
        done[outcome.key] = result
        if progress_file is not None:
            progress_file.write(json.dumps(result, default=_json_default) + "\n")
            progress_file.flush()
        if on_row:
            on_row(_row(by_key[outcome.key], result, facts[outcome.key]))

    try:
        if todo:
            batch.run_batch([r.spec for r in todo], ex, on_outcome=finished, fn=run_one)
    finally:
        if progress_file is not None:
            progress_file.close()
        if owns_executor:
            ex.close()  # after an interruption run_batch has cancelled it already
        rows = [_row(r, done[r.spec.key], facts[r.spec.key]) for r in p.runs if r.spec.key in done]
        result_tables = tabling.build(definition, rows)
        if folder is not None:
            write_rows(folder, rows)
            _write_json(folder / "tables.json", result_tables)
            (folder / "tables.txt").write_text(tabling.format_text(result_tables) + "\n", encoding="utf-8")
    figures: list[Path] = []
    if plots and folder is not None:
        from pneumo_cli.study.plots import overlay_plots

        figures = overlay_plots(rows, folder / "plots")
    return StudyResult(definition, folder, rows, result_tables, len(p.runs), figures)


def make_executor(text: str | None, workers: int | None = None) -> batch.Executor:
    """``serial``, ``local``, ``local:N`` or ``dask://HOST:PORT`` (see :func:`pneumo_cli.batch.make_executor`)."""
    return batch.make_executor(text, workers)
