"""`pneumo study NAME|FILE.yaml` and `pneumo study list`: the thesis's chapter 5 as commands."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer
from rich import box
from rich.table import Table

from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, err_console, fail, handled, styled
from pneumo_cli.errors import PneumoError
from pneumo_cli.executor import Terminated
from pneumo_cli.exitcodes import ExitCode
from pneumo_cli.profiles.loader import parse_assignment

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

StudyArg = Annotated[Optional[str], typer.Argument(
    help="A shipped study (see `pneumo study list`), a study YAML file, or `list`; omit it to build a study from the options alone.",
)]
StudyOutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Study folder (default: runs/study-NAME-TIMESTAMP).")]
ExecutorOpt = Annotated[Optional[str], typer.Option(
    "--executor", "-e", help="Where the runs go: local (every core, the default), local:N, serial, or dask://HOST:PORT (a running Dask scheduler).",
)]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", "-w", min=1, help="Worker processes of the local executor (default: every core).")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue the study in --out (default: the newest runs/study-NAME-*), skipping finished runs.")]
RepetitionsOpt = Annotated[Optional[int], typer.Option("--repetitions", "-r", min=1, help="Runs per cell, noise seeds seed, seed+1, ... (default: the study's).")]
CtrlsOpt = Annotated[Optional[list[str]], typer.Option("--ctrl", "-c", help="Controller(s), repeatable; replaces the study's.")]
TrajsOpt = Annotated[Optional[list[str]], typer.Option("--traj", "-t", help="Trajectory (name or file), repeatable; replaces the study's.")]
GainSetsOpt = Annotated[Optional[list[str]], typer.Option("--gains", help="Gain set(s), repeatable; replaces the study's.")]
SensorsListOpt = Annotated[Optional[list[str]], typer.Option("--sensors", help="Sensor mode(s): ideal, observer, full; repeatable.")]
PlantOpt = Annotated[Optional[list[str]], typer.Option("--plant", help="A plant-only value KEY=VALUE (the controller keeps its model); repeatable.")]
GridOpt = Annotated[Optional[list[str]], typer.Option("--grid", help="Vary a value for plant and controller: KEY=V1,V2,...; repeatable (every combination).")]
GridPlantOpt = Annotated[Optional[list[str]], typer.Option("--grid-plant", help="Vary a plant-only value: KEY=V1,V2,...; repeatable.")]
SamplesOpt = Annotated[Optional[int], typer.Option("--samples", min=1, help="With --uniform-plant/--uniform: this many seeded random draws.")]
UniformOpt = Annotated[Optional[list[str]], typer.Option("--uniform", help="A random value for plant and controller: KEY=LOW,HIGH[,UNIT]; repeatable.")]
UniformPlantOpt = Annotated[Optional[list[str]], typer.Option("--uniform-plant", help="A random plant-only value: KEY=LOW,HIGH[,UNIT]; repeatable.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", min=0, help="First noise seed (and the random draws' seed).")]
RunFoldersOpt = Annotated[Optional[str], typer.Option(
    "--run-folders", help="A folder per run (all), none (the rows only, each with the command that repeats its run), "
                          "or auto: all for a study of at most 100 runs (default: the study's, auto).")]
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots", help="Write the overlay plots into the study folder.")]


def _split_values(text: str, option: str) -> tuple[str, list[Any]]:
    key, raw = parse_assignment(text, option)
    values = raw if isinstance(raw, list) else [parse_assignment(f"x={v}", option)[1] for v in str(raw).split(",")]
    if not values or any(v in ("", None) for v in values):
        raise PneumoError(f"{option} {text}: expected KEY=V1,V2,... with at least one value")
    return key, values


def _uniform(text: str, option: str, applies: str) -> tuple[str, dict]:
    key, raw = parse_assignment(text, option)
    parts = [p.strip() for p in str(raw).split(",")]
    try:
        low, high = float(parts[0]), float(parts[1])
    except (ValueError, IndexError):
        raise PneumoError(f"{option} {text}: expected KEY=LOW,HIGH[,UNIT], e.g. load.moving_mass=1.2,2.4,kg") from None
    entry: dict[str, Any] = {"uniform": [low, high], "applies": applies}
    if len(parts) > 2 and parts[2]:
        entry["unit"] = parts[2]
    return key, entry


def definition_from(name: str | None, **o) -> tuple[Any, str]:
    """The study to run: ``name`` (shipped or a file) with the options laid over it, or one built
    from the options alone."""
    from pneumo_cli.study import builtin
    from pneumo_cli.study.model import parse

    if name:
        base, source = builtin.load_with_source(name)
        data = base.model_dump(mode="json", exclude_none=True)
    else:
        data, source = {"name": "custom", "description": "a study given as options"}, "the command line"
    if o.get("profile"):
        data["profile"] = o["profile"]
        for scenario in data.get("scenarios", []):
            scenario.pop("profile", None)
    for option, key in (("ctrl", "controllers"), ("gains", "gain_sets"), ("sensors", "sensors")):
        if o.get(option):
            data[key] = list(o[option])
            for scenario in data.get("scenarios", []):
                scenario.pop(key, None)
    if o.get("traj"):
        data["trajectories"] = list(o["traj"])
        for scenario in data.get("scenarios", []):
            scenario.pop("trajectories", None)
    if o.get("set_"):
        data["set"] = {**data.get("set", {}), **dict(opt.assignments(o["set_"], "--set"))}
    if o.get("plant"):
        assigned = opt.assignments(o["plant"], "--plant")
        for (key, _), text in zip(assigned, o["plant"]):
            _plant_value(key, f"--plant {text}")
        data["plant"] = {**data.get("plant", {}), **dict(assigned)}
    grid = dict(data.get("grid", {}))
    for option, applies in (("grid", "both"), ("grid_plant", "plant")):
        for text in o.get(option) or []:
            key, values = _split_values(text, f"--{option.replace('_', '-')}")
            if applies == "plant":
                _plant_value(key, f"--grid-plant {text}")
            grid[key] = {"values": values, "applies": applies}
    if grid:
        data["grid"] = grid
    uniforms = [_uniform(t, "--uniform", "both") for t in o.get("uniform") or []]
    uniforms += [_uniform(t, "--uniform-plant", "plant") for t in o.get("uniform_plant") or []]
    for text, (key, _) in zip(o.get("uniform_plant") or [], uniforms[len(o.get("uniform") or []):]):
        _plant_value(key, f"--uniform-plant {text}")
    if uniforms or o.get("samples"):
        if not uniforms and "random" not in data:
            raise PneumoError("--samples: give the values to draw with --uniform or --uniform-plant")
        random = dict(data.get("random") or {"samples": 1, "seed": 0, "parameters": {}})
        random["parameters"] = {**random.get("parameters", {}), **dict(uniforms)}
        if o.get("samples"):
            random["samples"] = o["samples"]
        if o.get("seed") is not None:
            random["seed"] = o["seed"]
        data["random"] = random
    if o.get("seed") is not None:
        data["seed"] = o["seed"]
    return parse(data, source), source


def _plant_value(key: str, where: str) -> None:
    """A plant-only option names a value the simulated plant is built from (as tune --vary)."""
    from pneumo_cli.tune.plan import PLANT_SECTIONS

    if key.split(".")[0] not in PLANT_SECTIONS:
        raise PneumoError(f"{where}: {key} is not a plant value; expected a key under {', '.join(PLANT_SECTIONS)} "
                          "(--grid/--set/--uniform change a value for the controller and the plant alike)")


#: Rows per printed table; a 200-draw study's per-scenario tables are in tables.txt and rows.csv.
PRINT_LIMIT = 60


def print_list() -> None:
    from pneumo_cli.study import builtin

    table = Table(title="shipped studies", title_justify="left", box=box.SIMPLE_HEAD)
    table.add_column("name", style="bold", no_wrap=True)
    table.add_column("description")
    for name, description in builtin.describe():
        table.add_row(name, description)
    console.print(table)
    console.print("run one: pneumo study NAME [--repetitions 1] [--executor local:N | dask://HOST:PORT]")


def print_tables(result) -> None:
    """Rich tables on a terminal; on a pipe or file, the plain text of tables.txt (no width limit,
    so no number is ever cut)."""
    from pneumo_cli.study import tables as tabling

    t = result.tables
    if not console.is_terminal:
        print(tabling.format_text(t, limit=PRINT_LIMIT))
        print(f"{len(result.rows)} runs; rows.csv, rows.json, tables and plots in {result.folder}")
        return
    console.print(styled(f"study {t['study']}", "bold"), f": {t['description']}", sep="", soft_wrap=True)
    for title, header, body in tabling.blocks(t, limit=PRINT_LIMIT):
        table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
        for h in header:
            numeric = h.endswith(("mm", "N", "%", "runs", "seed"))
            table.add_column(h, overflow="fold", justify="right" if numeric else "left")
        for row in body:
            table.add_row(*row)
        console.print(table)
    console.print(tabling.LEGEND)
    console.print(f"status: {t['criterion']}", soft_wrap=True)
    console.print(f"{len(result.rows)} runs; rows.csv, rows.json, tables and plots in {result.folder}")


@handled
def study(
    name: StudyArg = None,
    out: StudyOutOpt = None,
    executor: ExecutorOpt = None,
    workers: WorkersOpt = None,
    resume: ResumeOpt = False,
    repetitions: RepetitionsOpt = None,
    duration: opt.DurationOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help='Print {"rows": [...]} on stdout (nothing else).')] = False,
    plots: PlotsOpt = True,
    profile: Annotated[Optional[str], typer.Option("--profile", "-p", help="System profile; replaces the study's.")] = None,
    ctrl: CtrlsOpt = None,
    traj: TrajsOpt = None,
    gains: GainSetsOpt = None,
    sensors: SensorsListOpt = None,
    set_: opt.SetOpt = None,
    plant: PlantOpt = None,
    grid: GridOpt = None,
    grid_plant: GridPlantOpt = None,
    samples: SamplesOpt = None,
    uniform: UniformOpt = None,
    uniform_plant: UniformPlantOpt = None,
    seed: SeedOpt = None,
    run_folders: RunFoldersOpt = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace the study (or run folder) in --out: emptied first.")] = False,
) -> None:
    """Run a study (chapter 5): many runs, tabled like the thesis; `pneumo study list` names them.

    A study varies scenarios (plant-only or shared profile values, a grid or seeded random draws),
    controllers, gain sets, trajectories, sensor modes and noise seeds. Prints the thesis's kinds of tables (RMSE mean ± sd per scenario and trajectory, change
    against the nominal scenario in %, RMSE normalised by stroke, unstable runs) and writes a
    study folder: rows.csv and rows.json (one row per run, each with its run folder),
    each scenario's resolved profile, tables and Fig. 5.2.1-style overlay plots. Ctrl-C keeps
    every finished run; `--resume` continues. `pneumo study list` names the shipped studies.
    """
    from pneumo_cli.study import runner

    if name == "list":
        print_list()
        return
    definition, source = definition_from(
        name, profile=profile, ctrl=ctrl, traj=traj, gains=gains, sensors=sensors, set_=set_, plant=plant,
        grid=grid, grid_plant=grid_plant, samples=samples, uniform=uniform, uniform_plant=uniform_plant, seed=seed,
    )
    if executor and workers and not executor.startswith("local"):
        fail(f"--workers applies to the local executor, not to --executor {executor}", ExitCode.USAGE)
    if workers:
        from pneumo_cli.batch import check_workers

        check_workers(workers)
    folder = out
    if resume and folder is None:
        folder = runner.latest_folder(definition)
        if folder is None:
            fail(f"--resume: no runs/study-{definition.name}-* folder to resume; give it with --out")
    folder = folder if folder is not None else runner.default_folder(definition)
    progress = _Progress(quiet=as_json)
    try:
        with progress:
            result = runner.run_study(
                definition, out=folder, executor=executor, workers=workers, resume=resume, duration=duration,
                repetitions=repetitions, plots=plots, on_planned=progress.planned, on_row=progress.row, source=source,
                run_folders=run_folders, overwrite=overwrite,
            )
    except (KeyboardInterrupt, Terminated) as exc:
        signal_code = ExitCode.SIGTERM if isinstance(exc, Terminated) else ExitCode.SIGINT
        where = folder
        fail(f"interrupted after {progress.finished} of {progress.total} runs; every finished run is kept in {where}; "
             f"continue with --resume --out {where}", signal_code)
    if as_json:
        print(json.dumps({"rows": result.rows, "folder": str(result.folder)}, default=str))
    else:
        print_tables(result)
    failed = [r for r in result.rows if r.get("status") == "error"]
    if failed:
        first = failed[0]
        fail(f"{len(failed)} of {len(result.rows)} runs ended in an error (their rows say why; --resume --out "
             f"{result.folder} runs them again); the first: {first['key']}: {first.get('reason')}")


class _Progress:
    """A progress bar with ETA on stderr (runs done of the planned total).

    The bar (and its refresh thread) starts at ``planned``, after the study has made its executor:
    local workers are forked before any thread of ours exists, and inherit the imports validation made."""

    def __init__(self, quiet: bool):
        self.quiet = quiet or not err_console.is_terminal
        self.total = 0
        self.finished = 0
        self._bar: Progress | None = None
        self._task: TaskID | None = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)
            self._bar = None

    def planned(self, total: int, done: int) -> None:
        self.total, self.finished = total, done
        if self.quiet:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        bar = Progress(TextColumn("[bold]runs"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                       TextColumn("ETA"), TimeRemainingColumn(), console=err_console, transient=True)
        bar.__enter__()
        self._bar = bar
        self._task = bar.add_task("runs", total=total, completed=done)

    def row(self, row: dict) -> None:
        self.finished += 1
        if self._bar is not None and self._task is not None:
            self._bar.update(self._task, advance=1)
