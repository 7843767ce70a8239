"""`pneumo tune gains`: optimise a controller's gains in simulation, over plant variants."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

import typer
from rich import box
from rich.table import Table

from pneumo_cli import runfolder
from pneumo_cli import tune as tuning
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, err_console, handled, styled
from pneumo_cli.executor import Terminated, sigterm_raises
from pneumo_cli.exitcodes import ExitCode
from pneumo_cli.units import format_number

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
    typer.Option("--payload", help="A moving mass the plant carries (kg, or with a unit, e.g. 1106 g) while the controller keeps "
                                   "the profile's model (thesis 5.2.1); repeatable: every trajectory runs at every payload."),
]
KnownPayloadOpt = Annotated[
    Optional[list[str]],
    typer.Option("--known-payload", help="A moving mass that the plant carries and the controller's model knows; repeatable."),
]
VaryOpt = Annotated[
    Optional[list[str]],
    typer.Option("--vary", help="Plant-only variants of one profile value, KEY=V1,V2,… (e.g. load.orientation=horizontal,vertical, "
                                "gas.supply_pressure=5barg,6barg, valves.model=bipolynomial,ideal); repeatable: all combinations."),
]
ObjectiveOpt = Annotated[str, typer.Option("--objective", help="Cost over the stable cases: mean or max RMSE in mm (max: the worst case), or mean-ratio / max-ratio: each case's RMSE divided by the start's, so every case weighs alike.")]
MaxErrorOpt = Annotated[float, typer.Option("--max-error-weight", help="Adds this × max |e| after the rise to each case's RMSE.")]
MethodOpt = Annotated[str, typer.Option("--method", help="nelder-mead (local, fast, seeded restarts) or cma (CMA-ES, global).")]
BudgetOpt = Annotated[int, typer.Option("--budget", help="Candidate gain sets to evaluate, the start set included "
                                                         "(each runs every trajectory × variant).")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the optimiser; a fixed seed repeats the result.")]
ExecutorOpt = Annotated[Optional[str], typer.Option("--executor", help="Where runs go: local (every core, the default), local:N or serial.")]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", help="Shorthand for --executor local:N.")]
SaveOpt = Annotated[Optional[str], typer.Option("--save", help="Name of a new gain set holding the tuned gains, written as an overlay profile.")]
WriteOpt = Annotated[
    Optional[Path],
    typer.Option("--write", help="Where that overlay profile goes (.yaml; default OUT/<profile>-<NAME>.yaml); "
                                 "it extends the tuned profile: load it with --profile PATH --gains NAME."),
]
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots", help="The overview figure (overview.svg) in the start/ and tuned/ run folders.")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder (default: a new runs/tune-TIMESTAMP-... folder).")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue the stopped run in --out from its checkpoint.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout (nothing else).")]


def _cost(x: float, penalised: bool):
    return styled(f"{format_number(x)} (penalised)", "red") if penalised else format_number(x)


def _short(status: str) -> str:
    return "unstable" if status == "oscillating/diverged" else status


def _margin(text: str) -> tuple[int, float]:
    from pneumo_cli.errors import PneumoError

    ticks, sep, factor = text.partition(",")
    try:
        return int(ticks), float(factor) if sep else 1.5
    except ValueError:
        raise PneumoError(f"--margin {text}: expected TICKS,FACTOR, e.g. 1,1.5 (0,0: no margin cases)") from None


def _cost_unit(objective: str) -> str:
    return "× the start" if objective.endswith("-ratio") else "mm"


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
    cases = Table(title=f"per case · cost ({_cost_unit(result.objective)}): {result.objective} RMSE of the stable cases + penalties",
                  title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    cases.add_column("case", overflow="fold")
    justified: tuple[tuple[str, Literal["left", "right"]], ...] = (("RMSE start (mm)", "right"), ("RMSE tuned (mm)", "right"), ("change", "right"),
        ("max |e| start (mm)", "right"), ("max |e| tuned (mm)", "right"), ("status (start → tuned)", "left"))
    for name, justify in justified:
        cases.add_column(name, justify=justify)
    for row in tuning.case_rows(result):
        change = "—" if row["rmse_change_percent"] is None else f"{row['rmse_change_percent']:+.1f} %"
        status = f"{_short(row['start_status'])} → {_short(row['tuned_status'])}" + (" (infeasible)" if row["infeasible"] else "")
        cases.add_row(row["case"], format_number(row["start_rmse_mm"]), format_number(row["tuned_rmse_mm"]), change,
                      format_number(row["start_max_error_mm"]), format_number(row["tuned_max_error_mm"]), status)
    change = "—" if not start.cost else f"{100 * (best.cost / start.cost - 1):+.1f} %"
    cases.add_row(styled("cost", "bold"), _cost(start.cost, start.penalised), _cost(best.cost, best.penalised), change, "", "", "")
    console.print(cases)
    console.print(
        f"{result.evaluations} of {result.budget} evaluations ({result.simulations} simulations"
        + (f", {result.resumed_runs} from the checkpoint" if result.resumed_runs else "")
        + f", {result.seconds:.1f} s, {result.workers} worker(s), stopped: {result.stopped}); best at evaluation {best.index}; "
        f"method: {result.method}, seed {result.seed}", markup=False,
    )
    console.print(f"unstable: oscillating/diverged by the criterion in tune.json; each unstable or failed case adds "
                  f"{result.penalty_mm:g}–{1.5 * result.penalty_mm:g} to the cost, graded by its distance from the criterion", markup=False)
    console.print(f"tuned for plant {result.plant}, sensors {result.sensors}", markup=False)
    for note in result.notes:
        console.print(f"note: {note}", markup=False)
    folders = f"; run folders: {result.folder}/start, {result.folder}/tuned" if result.tuned_runs else ""
    console.print(f"history: {result.history_path}; table: {result.folder}/cases.csv{folders}"
                  + "".join(f"; {p}" for p in result.plots), markup=False)
    if result.profile_path:
        console.print(
            f"wrote {result.profile_path}: gain set {result.saved_as!r} "
            f"(pneumo sim --profile {result.profile_path} --ctrl {result.controller} --gains {result.saved_as})",
            markup=False,
        )


class _Progress:
    """A progress bar (runs done, ETA, best cost) on an interactive stderr, else one line per
    improvement. Started on the first report, i.e. after the worker processes exist."""

    def __init__(self, show: bool, total_runs: int, unit: str = "mm"):
        self.show = show
        self.unit = unit
        self.total = total_runs
        self.bar: Any = None  # a rich Progress, made on the first run (rich is imported then)
        self.task: Any = None
        self.best = math.inf
        self.best_text = "—"

    def _bar(self):
        if self.bar is None:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            bar = self.bar = Progress(TextColumn("[bold]tuning"), BarColumn(), MofNCompleteColumn(), TextColumn("runs · best {task.fields[best]} " + self.unit),
                                      TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=err_console, transient=True)
            bar.start()
            self.task = bar.add_task("tuning", total=self.total, best="—")
        return self.bar

    def run(self, done: int) -> None:
        if self.show and err_console.is_terminal:
            self._bar().update(self.task, completed=min(done, self.total), best=self.best_text)

    def evaluation(self, ev: tuning.Evaluation, best: tuning.Evaluation) -> None:
        if not self.show:
            return
        if best.cost < self.best:
            self.best = best.cost
            self.best_text = format_number(best.cost)
            if not err_console.is_terminal:
                gains = ", ".join(f"{k}={v:.4g}" for k, v in best.gains.items())
                err_console.print(f"  #{ev.index}: cost {format_number(best.cost)} {self.unit} ({gains})", markup=False)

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
    known_payload: KnownPayloadOpt = None,
    vary: VaryOpt = None,
    objective: ObjectiveOpt = "mean",
    max_error_weight: MaxErrorOpt = 0.0,
    method: MethodOpt = "nelder-mead",
    budget: BudgetOpt = tuning.DEFAULT_BUDGET,
    seed: SeedOpt = 0,
    executor: ExecutorOpt = None,
    workers: WorkersOpt = None,
    set_: opt.SetOpt = None,
    duration: opt.DurationOpt = None,
    sensors: opt.SensorsOpt = None,
    valve_model: opt.ValveModelOpt = None,
    out: OutOpt = None,
    resume: ResumeOpt = False,
    as_json: JsonOpt = False,
    save: SaveOpt = None,
    write: WriteOpt = None,
    overwrite: opt.ReplaceOpt = False,
    plots: PlotsOpt = True,
    plant: Annotated[str, typer.Option("--plant", help="twin: run the candidates on the profile's rig-grade twin (PROFILE-rig, or PROFILE itself when it has rig effects; docs/rig-twin.md), the default; model: on the profile as it stands.")] = "twin",
    margin: Annotated[str, typer.Option("--margin", help="On a twin, every case also runs with this many more ticks of latency and the valves this many times slower, TICKS,FACTOR; a candidate unstable there is penalised. 0,0: none.")] = "1,1.5",
) -> None:
    """Optimise a controller's gains in simulation: the lowest tracking RMSE that stays stable on every plant variant.

    Every candidate gain set runs on each --traj for each plant variant (--payload, --vary: the
    plant changes, the controller keeps the profile's model; --known-payload: both change). Its
    cost is the mean (or max) RMSE of the stable cases plus, per case that oscillates, diverges or
    safe-stops, a penalty graded by how far it is from the stability criterion (thesis 4: maximise
    the gains without causing instability). Cases no candidate stabilises are named and left out
    of the cost while the rest are optimised. Nelder–Mead with seeded restarts or CMA-ES, in
    log-gain space within --bound ranges, on every core. Ctrl-C or SIGTERM stops and writes the
    best so far (exit 130 / 143); --resume continues from the checkpoint in --out.
    """
    # Before any work: --out not '', not a file, not a used folder (unless it holds a run to resume,
    # which the tuning checks itself), and --write writable.
    if not resume and not (out is not None and (Path(out) / tuning.CHECKPOINT).is_file()):
        runfolder.check_folder_option(out, "--out", overwrite=None)
    runfolder.check_file_option(write, "--write", overwrite=overwrite, create_parents=True)
    if workers is not None:
        if executor is not None:
            raise typer.BadParameter("give --executor or --workers, not both")
        if workers < 1:
            from pneumo_cli.errors import PneumoError

            raise PneumoError(f"--workers {workers}: must be a whole number ≥ 1")
        from pneumo_cli.batch import check_workers

        check_workers(workers)
        executor = f"local:{workers}"
    margin_ticks, margin_factor = _margin(margin)
    request = tuning.TuneRequest(
        profile=profile, ctrl=ctrl, trajectories=list(traj or []), start_gain_set=gains_set,
        start_gains=dict(opt.assignments(gain, "--gain")), bounds=list(bound or []), payloads=list(payload or []),
        known_payloads=list(known_payload or []), vary=list(vary or []), objective=objective,
        max_error_weight=max_error_weight, method=method, budget=budget, seed=seed, executor=executor,
        sensors=sensors, valve_model=valve_model, sets=opt.assignments(set_, "--set"), duration=duration,
        save_name=save, write_path=write, out=out, plots=plots, resume=resume, overwrite=overwrite, plant=plant,
        margin_latency_ticks=margin_ticks, margin_lag_factor=margin_factor,
    )
    with sigterm_raises():
        try:
            plan = tuning.plan_tuning(request)
            # Fix and check the folder now, so that the progress and the interrupted message can name it.
            plan.request.out = tuning.output_folder(plan)
            progress = _Progress(show=not as_json, total_runs=(plan.budget + 2) * len(plan.cases), unit=_cost_unit(plan.objective))
            if not as_json:
                err_console.print(
                    f"tuning {plan.controller} on {', '.join(c.key for c in plan.cases)}: up to {plan.budget} evaluations × "
                    f"{len(plan.cases)} run(s), {plan.request.method}; output in {plan.request.out}", markup=False,
                )
            try:
                result = tuning.tune_gains(plan, on_run=progress.run, on_evaluation=progress.evaluation)
            finally:
                progress.stop()
        except Terminated:
            err_console.print("terminated (SIGTERM) before the start gains were scored: nothing written", markup=False)
            sys.exit(ExitCode.SIGTERM)
    if as_json:
        print(runfolder.strict_json(result.as_dict(), indent=None))  # NaN and inf as null: strict JSON
    else:
        _print(result)
    if result.signal:
        err_console.print(f"{result.stopped}: the best so far is written to {result.folder}; "
                          f"continue with --resume --out {result.folder}", markup=False)
        sys.exit(ExitCode.SIGINT if result.signal == "SIGINT" else ExitCode.SIGTERM)
