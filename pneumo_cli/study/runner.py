"""Run a study into its folder: validate every cell first, then the runs on an executor, each
finished run checkpointed at once (so Ctrl-C keeps it and ``resume`` skips it), then the rows,
the tables and the overlay plots.

The study folder::

    study.yaml              the definition as run (defaults filled in)
    scenarios/<slug>.yaml   each scenario's resolved system profile (backend.sim.plant included)
    runs/<key>/             one run folder per run (profile.yaml repeats it with `pneumo sim -p`),
                            where kept (``run_folders``); every row names the command that repeats it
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
from pneumo_cli.study.model import AUTO_FOLDERS_UP_TO, StudyDefinition
from pneumo_cli.study.plan import ROW_KEYS, Plan, PlannedRun, plan as make_plan

PROGRESS = "progress.jsonl"
STUDY_MARK = "study.json"  # {"study": name, "fingerprint": ...}: what --resume checks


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


def validate_plan(p: Plan, source: str, scenario_profiles_wanted: bool = True) -> dict[str, dict]:
    """Prepare every distinct cell before anything runs, so a bad scenario key, gain set or
    trajectory is one line naming the study file, and nothing is half-written. Returns each
    scenario's resolved system profile and, per run key, the facts the tables need (stroke,
    trajectory name).

    A cell is prepared once without its plant-only values (its root, shared by every scenario
    that differs only in those), and each distinct plant-only value is checked once on its own
    root by building the simulated plant with it: a 200-value grid costs one preparation and 200
    plants, not 200 preparations."""
    import dataclasses

    from pneumo_cli.profiles import loader as profile_loader
    from pneumo_cli.session import prepare

    roots: dict[Any, Any] = {}
    dumped: dict[int, dict] = {}
    checked: set[tuple] = set()
    scenario_profiles: dict[str, dict] = {}
    facts: dict[str, dict] = {}

    def blame(run: PlannedRun, exc: PneumoError) -> PneumoError:
        return PneumoError(f"{source}: scenario {run.scenario.name!r}, {run.controller}, "
                           f"trajectory {run.trajectory.name or 'default'}: {exc}")

    for run in p.runs:
        root_spec = dataclasses.replace(run.spec, key="", plant=(), seed=None, out=None)
        prepared = roots.get(root_spec)
        if prepared is None:
            try:
                prepared = roots[root_spec] = prepare(_request(root_spec))
            except PneumoError as exc:
                raise blame(run, exc) from None
        for assignment in run.spec.plant:
            if (root_spec, assignment) in checked:
                continue
            try:
                _check_plant_value(prepared, assignment, dumped)
            except PneumoError as exc:
                raise blame(run, exc) from None
            checked.add((root_spec, assignment))
        if scenario_profiles_wanted and run.scenario.slug not in scenario_profiles:
            # what prepare() resolves for the scenario's first run: the root's profile, its
            # plant-only values and noise seed set as RunSpec.overrides sets them
            extra = [(batch.PLANT_PREFIX + key, value) for key, value in run.spec.plant]
            if run.spec.seed is not None:
                extra.append(("sensors.noise.seed", int(run.spec.seed)))
            system = profile_loader.apply_overrides(prepared.resolved["system"], extra, source)
            scenario_profiles[run.scenario.slug] = system
        facts[run.spec.key] = {
            "stroke_mm": prepared.system.cylinder.stroke_m * 1e3,
            "trajectory": run.trajectory.label or prepared.trajectory_profile.name,
            "profile": prepared.system.name,
            "valve_model": prepared.system.valves.model,
        }
    return {"scenarios": scenario_profiles, "facts": facts}


def _check_plant_value(prepared, assignment: tuple[str, Any], dumped: dict[int, dict]) -> None:
    """A plant-only value on its own, as the simulated plant takes it: the backend's ``plant``
    partial profile (``backend.<name>.plant``) merged into the profile and validated. Raises a
    ProfileError naming the key."""
    from pneumo_cli import build
    from pneumo_cli.profiles import loader as profile_loader
    from pneumo_cli.profiles.schema import SystemProfile

    system = prepared.system
    _, settings = build.backend_settings(system, None, prepared.source)
    if "plant" not in type(settings).model_fields:
        raise PneumoError(f"backend {system.backend.name!r} takes no plant-only values (plant: {assignment[0]})")
    data = dumped.get(id(prepared))
    if data is None:
        data = dumped[id(prepared)] = profile_loader.dump(system)
    plant = profile_loader.apply_overrides(settings.plant, [assignment], prepared.source)
    merged = _with_values(data, _flat(plant))
    profile_loader.validate(SystemProfile, merged, f"{system.name}.yaml", f"backend.{system.backend.name}.plant")


def _with_values(data: dict, assignments: list[tuple[str, Any]]) -> dict:
    """``data`` with each dotted key set, copying only the mappings on the keys' paths (the rest
    is shared: the result is validated, never changed)."""
    result = dict(data)
    for key, value in assignments:
        node = result
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            node[part] = dict(child) if isinstance(child, dict) else {}
            node = node[part]
        node[parts[-1]] = value
    return result


def _flat(tree: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """A nested mapping as dotted assignments (``{load: {moving_mass: x}}`` → ``load.moving_mass = x``)."""
    out: list[tuple[str, Any]] = []
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            out += _flat(value, f"{prefix}{key}.")
        else:
            out.append((f"{prefix}{key}", value))
    return out


def _as_logged(table):
    """Each number as log.csv holds it (``float('%.12g' % x)``): a study's measures from a log in
    memory then equal those read back from a run folder's log.csv, bit for bit."""
    import numpy as np

    try:
        from pneumo_cli.fast.csvformat import as_logged
    except ImportError:  # no numba: Python formats and parses each number
        return np.array([[float("%.12g" % x) for x in row] for row in np.asarray(table, dtype=float)])
    return as_logged(table)


def measure_run(prepared, log: dict) -> dict:
    """A study's measures of one run from its log: the mean driving force
    P_a·A_a − P_b·A_b − P_0·A_rod (3.3.18's pressure terms; in a vertical mounting it carries M·g
    more), from the true pressures where the backend knows them, else the measured ones."""
    import numpy as np

    pa, pb = _as_logged(np.stack([log["pa_true"], log["pb_true"]]))
    if not (pa.size and np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
        pa, pb = _as_logged(np.stack([log["pa"], log["pb"]]))
    if not (pa.size and np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
        return {"mean_force_N": None}
    system = prepared.system
    cyl = system.cylinder
    force = pa * cyl.area_a_m2 - pb * cyl.area_b_m2 - system.gas.atmospheric_pressure_Pa * cyl.area_rod_m2
    return {"mean_force_N": float(np.mean(force))}


def run_one(spec: batch.RunSpec) -> batch.Outcome:
    """One study run in a worker: the batch engine's outcome with the study's measures
    (:func:`measure_run`), computed where the run ran. A run folder that a dead process left
    (a worker killed mid-run: its lock is no longer held) is the study's own, and is reclaimed."""
    if spec.out:
        _reclaim(Path(spec.out))
    return batch.run_spec(spec, measure_run)


def _reclaim(folder: Path) -> None:
    import shutil

    from pneumo_cli import runfolder

    if folder.is_dir() and not folder.is_symlink() and not runfolder.is_locked(folder):
        shutil.rmtree(folder, ignore_errors=True)


def run_chunk(specs: list[batch.RunSpec]) -> list[batch.Outcome]:
    """A chunk of a study's runs in one worker (a Dask task): those without a folder on the
    compiled batch kernel (the worker's one thread, the preparation shared), the rest one by one
    (:func:`run_one`); one outcome per spec, in order."""
    from pneumo_cli import fast

    outcomes: dict[str, batch.Outcome] = {}
    folderless = [s for s in specs if not s.out]
    if len(folderless) > 1 and fast.disabled_reason() is None:
        from pneumo_cli.fast.batch import PreparedCache, run_specs

        for index, outcome in run_specs(folderless, 1, None, PreparedCache(keep_variants=False), measure_run).items():
            outcomes[folderless[index].key] = outcome
    return [outcomes.get(s.key) or run_one(s) for s in specs]


def repeat_command(spec: batch.RunSpec) -> str:
    """The ``pneumo sim`` command line that repeats a study's run (the row of a run without a folder names it)."""
    import shlex

    parts = ["pneumo", "sim", "--profile", spec.profile]
    for option, value in (("--ctrl", spec.ctrl), ("--traj", spec.traj), ("--gains", spec.gains),
                          ("--sensors", spec.sensors), ("--valve-model", spec.valve_model)):
        if value:
            parts += [option, value]
    for key, value in spec.gain:
        parts += ["--gain", f"{key}={value}"]
    if spec.duration is not None:
        parts += ["--duration", repr(spec.duration)]
    for key, value in spec.overrides():
        parts += ["--set", f"{key}={value}"]
    return shlex.join(parts)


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
        "repeat": repeat_command(run.spec),
    }
    for key, value in run.scenario.parameters:
        row[f"param:{key}"] = value
    # Strict JSON downstream: a non-finite number is no number.
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def _read_progress(folder: Path, planned: set[str] | None = None) -> dict[str, dict]:
    """The finished runs of ``progress.jsonl``, each line checked: a JSON object with a ``key`` of
    this study's runs (``planned``), a known ``status``, ``metrics`` a mapping, ``spec`` (where
    present) a mapping. A bad line is a :class:`PneumoError` naming the file and the line; only a
    last line cut short by a kill (no newline at its end) is dropped (that run is run again). A
    run recorded in ``error`` is run again too; a later line for a key replaces an earlier one."""
    path = folder / PROGRESS
    done: dict[str, dict] = {}
    if not path.is_file():
        return done
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        where = path.read_bytes()[: exc.start].count(b"\n") + 1
        raise PneumoError(f"--resume: {path}: line {where}: not text; expected one JSON object per finished run") from None
    except OSError as exc:
        raise PneumoError(f"--resume: {path}: cannot read: {exc.strerror or exc}") from None
    lines = text.split("\n")
    statuses = {status.value for status in batch.RunStatus}
    for lineno, line in enumerate(lines[:-1], start=1):  # lines[-1]: after the last newline ("" or cut short)
        def bad(what: str, lineno: int = lineno) -> PneumoError:
            return PneumoError(f"--resume: {path}: line {lineno}: {what}; the folder's progress was changed by hand or "
                               f"damaged: fix or remove that line, or start a new --out")

        if not line.strip():
            raise bad("an empty line")
        try:
            item = json.loads(line)
        except json.JSONDecodeError as exc:
            raise bad(f"not JSON ({exc.msg})") from None
        if not isinstance(item, dict):
            raise bad(f"a JSON {type(item).__name__}, expected an object with key, status and metrics")
        key = item.get("key")
        if not isinstance(key, str):
            raise bad("no run key (\"key\": a string)")
        if planned is not None and key not in planned:
            raise bad(f"run {key!r} is not one of this study's runs")
        if item.get("status") not in statuses:
            raise bad(f"status {item.get('status')!r}, expected one of {', '.join(sorted(statuses))}")
        if not isinstance(item.get("metrics"), dict):
            raise bad("\"metrics\" is not a mapping")
        if "spec" in item and not isinstance(item["spec"], dict):
            raise bad("\"spec\" is not a mapping")
        for name, kinds in (("reason", (str, type(None))), ("folder", (str, type(None))), ("seconds", (int, float, type(None)))):
            if name in item and not isinstance(item[name], kinds):
                raise bad(f"\"{name}\" is a {type(item[name]).__name__}")
        if item["status"] == batch.RunStatus.ERROR.value:
            done.pop(key, None)
        else:
            done[key] = item
    return done


def fingerprint(definition: StudyDefinition, duration: float | None, repetitions: int | None) -> str:
    """What makes a study the same study on ``--resume``: its definition as run (defaults filled
    in) and the command line's duration and repetitions, hashed."""
    import hashlib

    data = {"definition": definition.model_dump(mode="json", exclude={"description"}), "duration": duration,
            "repetitions": repetitions}
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:32]


def _read_mark(folder: Path) -> dict | None:
    try:
        data = json.loads((folder / STUDY_MARK).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _check_out_folder(folder: Path, definition: StudyDefinition, print_: str, resume: bool, overwrite: bool) -> None:
    """Refuse, before anything runs, an ``--out`` that is not this study's to write: another
    study (unless ``--resume`` of the same one, or ``overwrite``), a run folder or any other
    non-empty folder (unless ``overwrite``, which empties a pneumo folder and refuses any other),
    a folder another live process holds."""
    from pneumo_cli import runfolder

    if folder.exists() and not folder.is_dir():
        raise PneumoError(f"--out {folder}: is a file, not a folder")
    if runfolder.is_locked(folder):
        raise PneumoError(f"--out {folder}: in use by another pneumo process ({runfolder._lock_owner(folder)}); "
                          f"wait for it to end, or choose another --out")
    entries = [e for e in os.listdir(folder) if e != runfolder.LOCK] if folder.is_dir() else []
    is_study = (folder / PROGRESS).is_file() or (folder / STUDY_MARK).is_file()
    if resume:
        if not (folder / PROGRESS).is_file():
            raise PneumoError(f"--resume: {folder} holds no study to resume (no {PROGRESS})")
        return
    if not entries:
        return
    if is_study and not overwrite:
        raise PneumoError(f"--out {folder}: holds a study already; add --resume to continue it, --overwrite to replace "
                          f"it, or choose another folder")
    if not overwrite:
        what = "a run folder" if runfolder.looks_like_run_folder(folder) else "not empty and not a study folder"
        raise PneumoError(f"--out {folder}: {what}; choose a new folder, or add --overwrite to empty it first")
    if not (is_study or runfolder.looks_like_run_folder(folder)):
        raise PneumoError(f"--out {folder}: not a pneumo study or run folder; refusing to empty it (choose a new folder)")


def _check_fingerprint(folder: Path, print_: str) -> None:
    """``--resume``: the folder's mark names this very study (checked after the runs' specs,
    whose message names the setting that changed)."""
    mark = _read_mark(folder)
    if mark is None and (folder / STUDY_MARK).exists():
        raise PneumoError(f"--resume: {folder / STUDY_MARK}: not the JSON a study folder's mark holds; start a new --out")
    if mark is not None and mark.get("fingerprint") != print_:
        raise PneumoError(f"--resume: {folder} holds study {mark.get('study')!r} as defined then, not this definition "
                          f"(fingerprint {mark.get('fingerprint')} ≠ {print_}); resume with the same study, options, "
                          f"--duration and --repetitions, or start a new --out")


def _empty_folder(folder: Path) -> None:
    import shutil

    from pneumo_cli import runfolder

    for name in os.listdir(folder):
        if name == runfolder.LOCK:
            continue
        entry = folder / name
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


class _StudyClaim:
    """This process's exclusive hold on a study folder (an flock'ed lock file, as run folders
    have, see :mod:`pneumo_cli.runfolder`), until :meth:`release` or the process ends."""

    def __init__(self, folder: Path):
        import fcntl

        from pneumo_cli import runfolder

        self.folder = folder
        lock = folder / runfolder.LOCK
        try:
            self._fd: int | None = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as exc:
            raise PneumoError(f"--out {folder}: cannot lock the study folder: {exc.strerror or exc}") from None
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self._fd)
            self._fd = None
            raise PneumoError(f"--out {folder}: in use by another pneumo process ({runfolder._lock_owner(folder)}); "
                              f"wait for it to end, or choose another --out") from None
        import socket

        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"pid {os.getpid()} on {socket.gethostname()} (study)\n".encode())

    def release(self) -> None:
        from pneumo_cli import runfolder

        if self._fd is None:
            return
        try:
            os.unlink(self.folder / runfolder.LOCK)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None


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
    """A spec as JSON data (what ``json.loads(json.dumps(...))`` gives), to tell on ``--resume``
    whether a finished run is still the one asked for."""
    from dataclasses import fields

    return {f.name: _as_json_data(getattr(spec, f.name)) for f in fields(spec)}


def _as_json_data(value: Any) -> Any:
    if isinstance(value, (tuple, list)):
        return [_as_json_data(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _as_json_data(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


def _outcome_dict(outcome: batch.Outcome) -> dict:
    """:meth:`~pneumo_cli.batch.Outcome.to_dict` without its deep copy (the metrics are not changed after)."""
    from dataclasses import fields

    data = {f.name: getattr(outcome, f.name) for f in fields(outcome)}
    data["status"] = outcome.status.value
    return data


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
    run_folders: str | None = None,
    overwrite: bool = False,
    on_planned: Callable[[int, int], None] | None = None,
    on_row: Callable[[dict], None] | None = None,
    source: str | None = None,
) -> StudyResult:
    """Run ``study`` (a definition, a shipped name or a YAML path) into the folder ``out``.

    ``executor``: an :class:`~pneumo_cli.batch.Executor`, or its text (``local:N``,
    ``dask://HOST:PORT``). ``resume``: skip the runs already checkpointed in ``out``.
    ``keep_runs=False``: no folder at all (runs in temporary folders, no plots; rows in memory).
    ``run_folders`` (``all``, ``none``, ``auto``; default: the definition's): a folder per run
    under ``out/runs``, or rows only (each naming the command that repeats its run).
    ``out`` is claimed for the study's duration: another study's folder, a run folder or any other
    non-empty folder is refused unless ``overwrite`` (which empties a pneumo folder first);
    ``resume`` checks the folder's fingerprint (:func:`fingerprint`) and every progress line.
    ``on_planned(total, already_done)`` is called once before the runs, ``on_row(row)`` per
    finished run. On Ctrl-C the rows so far are written and KeyboardInterrupt propagates.
    """
    if isinstance(study, StudyDefinition):
        definition, source = study, source or f"study {study.name}"
    else:
        definition, source = builtin.load_with_source(study)
    folder = Path(out).resolve() if out is not None else (default_folder(definition).resolve() if keep_runs else None)
    print_ = fingerprint(definition, duration, repetitions)
    if folder is not None:
        _check_out_folder(folder, definition, print_, resume, overwrite)
    p = make_plan(definition, None if folder is None else str(folder / "runs"), duration, repetitions)
    # Without run folders the rows name what repeats each run; the scenarios' resolved profiles
    # (one file each, thousands in a large study) are written with the run folders only.
    keeps_folders = folder is not None and _keeps_run_folders(run_folders or definition.run_folders, len(p.runs))
    if folder is not None and not keeps_folders:
        p = make_plan(definition, None, duration, repetitions)
    checked = validate_plan(p, source, scenario_profiles_wanted=keeps_folders)
    facts = checked["facts"]
    done = _read_progress(folder, {r.spec.key for r in p.runs}) if (resume and folder is not None) else {}
    if done and folder is not None:
        _check_same_plan(folder, p, done)
    if resume and folder is not None:
        _check_fingerprint(folder, print_)
    # The executor before any file: a bad --executor or an unreachable cluster leaves nothing behind.
    owns_executor = executor is None or isinstance(executor, str)
    ex = make_executor(executor, workers) if executor is None or isinstance(executor, str) else executor
    claim: _StudyClaim | None = None
    try:
        if folder is not None:
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise PneumoError(f"--out {folder}: cannot create the study folder: {exc.strerror or exc}") from None
            claim = _StudyClaim(folder)
            if overwrite and not resume:
                _empty_folder(folder)
            _start_folder(folder, definition, checked["scenarios"] if keeps_folders else {})
            _write_json(folder / STUDY_MARK, {"study": definition.name, "fingerprint": print_, "runs": len(p.runs)})
    except BaseException:
        if claim is not None:
            claim.release()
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
        result = _outcome_dict(outcome)
        result["spec"] = _spec_dict(by_key[outcome.key].spec)
        done[outcome.key] = result
        if progress_file is not None:
            progress_file.write(json.dumps(result, default=_json_default) + "\n")
            progress_file.flush()
        if on_row:
            on_row(_row(by_key[outcome.key], result, facts[outcome.key]))

    try:
        try:
            if todo:
                _run_all([r.spec for r in todo], ex, finished)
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
    finally:
        if claim is not None:
            claim.release()
    return StudyResult(definition, folder, rows, result_tables, len(p.runs), figures)


def _keeps_run_folders(choice: str, runs: int) -> bool:
    if choice not in ("auto", "all", "none"):
        raise PneumoError(f"--run-folders {choice}: expected all, none or auto")
    return choice == "all" or (choice == "auto" and runs <= AUTO_FOLDERS_UP_TO)


def _run_all(specs: list[batch.RunSpec], ex: batch.Executor, finished: Callable[[batch.Outcome], None]) -> None:
    """The runs without a folder in this process on the compiled batch kernel (every core, the
    preparation shared: :class:`~pneumo_cli.fast.batch.PreparedCache`), on a local executor; the
    rest (kept folders, plugins without a compiled twin, no numba, a remote executor) on ``ex``."""
    from pneumo_cli import fast

    from pneumo_cli.batch_dask import DaskExecutor

    if isinstance(ex, DaskExecutor):
        for _, outcomes in ex.imap_chunks(run_chunk, specs):
            for outcome in outcomes:
                finished(outcome)
        return
    ran: set[str] = set()
    folderless = [s for s in specs if not s.out]
    if len(folderless) > 1 and fast.disabled_reason() is None and isinstance(ex, (batch.SerialExecutor, batch.LocalExecutor)):
        from pneumo_cli.fast.batch import PreparedCache, run_specs

        done = run_specs(folderless, ex.workers, finished, PreparedCache(keep_variants=False), measure_run)
        ran = {folderless[i].key for i in done}
    rest = [s for s in specs if s.key not in ran]
    if rest:
        batch.run_batch(rest, ex, on_outcome=finished, fn=run_one)


def make_executor(text: str | None, workers: int | None = None) -> batch.Executor:
    """``serial``, ``local``, ``local:N`` or ``dask://HOST:PORT`` (see :func:`pneumo_cli.batch.make_executor`)."""
    return batch.make_executor(text, workers)
