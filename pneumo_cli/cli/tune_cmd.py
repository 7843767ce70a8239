"""`pneumo tune gains`: optimise a controller's gains in simulation."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich import box
from rich.table import Table

from pneumo_cli import tune as tuning
from pneumo_cli import runfolder
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, err_console, handled

app = typer.Typer(help="Tune controller gains in simulation.", no_args_is_help=True)


@app.callback()
def tune() -> None:
    """Tune controller gains in simulation."""

TrajsOpt = Annotated[
    Optional[list[str]],
    typer.Option("--traj", "-t", help="A trajectory (shipped name or YAML path) to tune on; repeatable (default: the profile's)."),
]
StartGainsOpt = Annotated[Optional[str], typer.Option("--gains", help="The start gain set of the profile (default: the controller's gain_set).")]
StartGainOpt = Annotated[Optional[list[str]], typer.Option("--gain", help="One start gain, K=V, over the start set; repeatable.")]
BoundOpt = Annotated[
    Optional[list[str]],
    typer.Option("--bound", help="Search range of one gain, K=LO:HI in SI units or with units (LO=HI fixes it); repeatable. "
                                 f"Default: the start value ÷/× {tuning.DEFAULT_SPAN:g}, within the controller's limits."),
]
PayloadOpt = Annotated[
    Optional[list[str]],
    typer.Option("--payload", help="A moving mass to tune for (kg, or with a unit, e.g. 1106 g); repeatable: every trajectory "
                                   "runs at every payload (robust tuning, thesis 5.2.1: include the smallest)."),
]
ObjectiveOpt = Annotated[str, typer.Option("--objective", help="Cost over the runs: mean or max RMSE.")]
BudgetOpt = Annotated[int, typer.Option("--budget", help="Candidate gain sets to evaluate, the start set included "
                                                              "(each runs every trajectory × payload).")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the optimiser's restarts; a fixed seed repeats the result.")]
WorkersOpt = Annotated[int, typer.Option("--workers", help="Worker processes (at most 2).")]
SaveOpt = Annotated[Optional[str], typer.Option("--save", help="Name of a new gain set holding the tuned gains, written into a copy of the profile.")]
WriteOpt = Annotated[
    Optional[Path],
    typer.Option("--write", help="Where that profile copy goes (.yaml; default OUT/<profile>-<NAME>.yaml); "
                                 "load it with --profile PATH --gains NAME."),
]
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots", help="PNG plots in the start/ and tuned/ run folders.")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder (default: a new runs/tune-TIMESTAMP-... folder).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout (nothing else).")]


def _num(x, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{digits}g}"


def _cost(x: float, penalised: bool) -> str:
    return f"[red]{_num(x)} (penalised)[/]" if penalised else _num(x)


def _print(result: tuning.TuneResult) -> None:
    start, best = result.start, result.best
    title = f"{result.controller} · {result.profile} · tuned on {', '.join(result.cases)}"
    gains = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    gains.add_column("gain", no_wrap=True)
    gains.add_column("range", no_wrap=True)
    gains.add_column(f"start ({result.start_set or '—'})", justify="right", no_wrap=True)
    gains.add_column("tuned", justify="right", no_wrap=True)
    gains.add_column("×", justify="right", no_wrap=True)
    for name, rng in result.ranges.items():
        s, t = start.gains[name], best.gains[name]
        span = "fixed" if rng["scale"] == "fixed" else f"{rng['lo']:.4g}–{rng['hi']:.4g} ({rng['scale']})"
        factor = "—" if s == 0 else f"{t / s:.3g}"
        gains.add_row(name, span, f"{s:.6g}", f"{t:.6g}", factor)
    console.print(gains)
    cases = Table(title=f"RMSE in mm per run · cost = {result.objective} RMSE", title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    cases.add_column("run", no_wrap=True)
    cases.add_column("start", justify="right", no_wrap=True)
    cases.add_column("tuned", justify="right", no_wrap=True)
    cases.add_column("change", justify="right", no_wrap=True)
    cases.add_column("status (start → tuned)", no_wrap=True)
    for a, b in zip(start.cases, best.cases):
        change = "—" if not a.rmse_mm or b.rmse_mm is None else f"{100 * (b.rmse_mm / a.rmse_mm - 1):+.1f} %"
        cases.add_row(a.key, _num(a.rmse_mm), _num(b.rmse_mm), change, f"{a.status} → {b.status}")
    change = "—" if not start.cost else f"{100 * (best.cost / start.cost - 1):+.1f} %"
    cases.add_row("[bold]cost[/]", _cost(start.cost, start.penalised), _cost(best.cost, best.penalised), change, "")
    console.print(cases)
    console.print(
        f"{result.evaluations} of {result.budget} evaluations ({result.simulations} simulations, {result.seconds:.1f} s, "
        f"stopped: {result.stopped}); best at evaluation {best.index}; method: {result.method}, seed {result.seed}"
    )
    console.print(f"penalised: a run oscillating/diverged (the criterion of `pneumo report`, in tune.json) or failed; "
                  f"its cost is ≥ {result.penalty_mm:g} mm", markup=False)
    for note in result.notes:
        console.print(f"note: {note}", markup=False)
    console.print(f"history: {result.history_path}; run folders: {result.folder}/start, {result.folder}/tuned", markup=False)
    if result.profile_path:
        console.print(
            f"wrote {result.profile_path}: gain set {result.saved_as!r} "
            f"(pneumo sim --profile {result.profile_path} --ctrl {result.controller} --gains {result.saved_as})",
            markup=False,
        )


class _Progress:
    """A progress bar on an interactive stderr, else one line per improvement. Started on the
    first report, i.e. after the worker processes exist."""

    def __init__(self, show: bool):
        self.show = show
        self.bar = None
        self.task = None
        self.best = math.inf

    def __call__(self, ev: tuning.Evaluation, best: tuning.Evaluation, done: int, budget: int) -> None:
        if not self.show:
            return
        if not err_console.is_terminal:
            if best.cost < self.best:
                self.best = best.cost
                gains = ", ".join(f"{k}={v:.4g}" for k, v in best.gains.items())
                err_console.print(f"  #{ev.index}: cost {_num(best.cost)} mm ({gains})", markup=False)
            return
        if self.bar is None:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("best {task.fields[best]} mm"), TimeElapsedColumn(),
                                console=err_console, transient=True)
            self.bar.start()
            self.task = self.bar.add_task("tuning", total=budget, best="—")
        self.bar.update(self.task, completed=done, best=_num(best.cost))

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


@app.command("gains")
@handled
def gains(
    profile: opt.ProfileOpt = "3sd-t",
    ctrl: opt.CtrlOpt = None,
    traj: TrajsOpt = None,
    gains_set: StartGainsOpt = None,
    gain: StartGainOpt = None,
    bound: BoundOpt = None,
    payload: PayloadOpt = None,
    objective: ObjectiveOpt = "mean",
    budget: BudgetOpt = tuning.DEFAULT_BUDGET,
    seed: SeedOpt = 0,
    workers: WorkersOpt = tuning.MAX_WORKERS,
    set_: opt.SetOpt = None,
    duration: opt.DurationOpt = None,
    sensors: opt.SensorsOpt = None,
    valve_model: opt.ValveModelOpt = None,
    out: OutOpt = None,
    as_json: JsonOpt = False,
    save: SaveOpt = None,
    write: WriteOpt = None,
    plots: PlotsOpt = True,
) -> None:
    """Optimise a controller's gains in simulation: the lowest tracking RMSE that stays stable.

    Every candidate gain set runs on each --traj at each --payload; its cost is the mean (or max)
    RMSE, and a candidate with any run that oscillates, diverges or safe-stops is penalised, so
    the search stays in the stable region (thesis 4: maximise the gains without causing
    instability). Nelder–Mead in log-gain space from the start set, with seeded restarts, within
    --bound ranges; at most 2 worker processes. Writes history.csv (every evaluated point),
    tune.json and start/ and tuned/ run folders under --out; --save NAME adds the tuned gains to
    a copy of the profile (--write PATH).
    """
    from pneumo_cli import runfolder

    runfolder.check_folder_option(out, "--out", overwrite=None)  # before any work: not '', not a file, not a used folder
    runfolder.check_file_option(write, "--write", create_parents=True)
    start_gains = dict(opt.assignments(gain, "--gain"))
    plan = tuning.plan_tuning(
        profile, ctrl, traj, gains_set, bound, objective, budget, seed, workers, payload, sensors, valve_model,
        start_gains=start_gains, sets=opt.assignments(set_, "--set"), duration=duration, save_name=save, write_path=write,
    )
    progress = _Progress(show=not as_json)
    if not as_json:
        err_console.print(
            f"tuning {plan.controller} on {', '.join(c.key for c in plan.cases)}: up to {plan.budget} evaluations × "
            f"{len(plan.cases)} run(s), {plan.workers} worker(s)", markup=False,
        )
    folder = Path(out) if out is not None else tuning.default_folder(plan)
    try:
        result = tuning.tune_gains(out=folder, plots=plots, on_evaluation=progress, plan=plan)
    except KeyboardInterrupt:
        progress.stop()
        err_console.print(f"interrupted: every point evaluated so far is in {folder / 'history.csv'}", markup=False)
        sys.exit(130)
    finally:
        progress.stop()
    if as_json:
        print(runfolder.strict_json(result.as_dict(), indent=None))  # NaN and inf as null: strict JSON
    else:
        _print(result)
