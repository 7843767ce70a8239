"""`pneumo report thesis`: rerun the thesis's simulation tables and compare with its numbers."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich import box
from rich.table import Table
from rich.text import Text

from pneumo_cli import report as reporting
from pneumo_cli import runfolder
from pneumo_cli.cli import completion
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, err_console, fail, handled, styled
from pneumo_cli.units import format_number

app = typer.Typer(help="Reproduce the thesis's result tables.", no_args_is_help=True)

TableOpt = Annotated[
    Optional[list[str]],
    typer.Option("--table", help="Which table(s): 4.4.1, 5.4.2 (simulations); 4.5.1, 4.5.2, 4.5.3, 5.2, 5.3 (the rig's experiments, five seeds each on the rig-grade twin); repeatable (default: 4.4.1 and 5.4.2)."),
]
ReportProfileOpt = Annotated[
    Optional[list[str]],
    typer.Option("--profile", "-p", help="NAME: the simulation tables' and the 3SD-T experiments' profile; SYSTEM=NAME: another system's experiments (sm-6=..., rm59104=...). Default: 3sd-t for the simulations, each system's rig-grade twin <system>-rig for the experiments.", autocompletion=completion.profiles),
]
RepeatsOpt = Annotated[int, typer.Option("--repeats", min=1, help="Seeds per experimental cell (the thesis repeated each experiment five times).")]
KeepRunsOpt = Annotated[bool, typer.Option("--keep-runs", help="Keep every experiment run's folder (log.csv, metrics.json) under OUT/runs; slower.")]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", "-w", min=1, help="Worker processes of the local executor (default: every core).")]
ExecutorOpt = Annotated[Optional[str], typer.Option("--executor", "-e", help="Where the cases run: local (default), local:N, serial, or dask://HOST:PORT.")]


SHORT = reporting.SHORT


def _print(report: reporting.Report) -> None:
    titles = reporting.TITLES
    notes: list[str] = []
    for name in reporting.SIMULATION_TABLES:
        rows = [r for r in report.cases if isinstance(r, reporting.CaseResult) and r.case.table == name]
        if not rows:
            continue
        table = Table(title=titles[name], title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
        table.add_column("ctrl", no_wrap=True)
        table.add_column("case", no_wrap=True)
        table.add_column("ours", justify="right", no_wrap=True)
        table.add_column("thesis", justify="right", no_wrap=True)
        table.add_column("ratio", justify="right", no_wrap=True)
        table.add_column("status", no_wrap=True)
        for r in rows:
            ratio_text = "—" if r.ratio is None else f"{r.ratio:.3g}"
            ratio: str | Text = styled(f"{ratio_text}!", "bold yellow") if r.flagged else f"{ratio_text} "
            status: str | Text
            if r.status == "ok":
                status = "ok"
            else:
                notes.append(f"({len(notes) + 1}) {SHORT.get(r.case.controller)} {r.case.label}: {r.reason}")
                status = Text.assemble(styled(r.status, "red"), f" ({len(notes)})")
            table.add_row(SHORT.get(r.case.controller, r.case.controller), r.case.label, format_number(r.rmse_mm, 4, fixed=True),
                          reporting.thesis_text(r.case), ratio, status)
        console.print(table)
    for title, header, body, flagged in reporting.experiment_blocks(report):
        table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
        for i, name in enumerate(header):
            table.add_column(name, no_wrap=True, justify="left" if i < 2 else "right")
        for row, loud in zip(body, flagged):
            cells: list[str | Text] = list(row)
            if "STATUS" in row[-1]:
                cells[-1] = styled(row[-1], "bold red")
                cells[-2] = styled(row[-2], "bold red")
            elif loud:
                cells[-1] = styled(row[-1], "bold yellow")
            table.add_row(*cells)
        console.print(table)
    console.print("PVA = pva (4.2), ID = inverse-dynamics (4.3), BS = backstepping (4.4)")
    for note in notes:
        console.print(note, markup=False)
    for line in reporting.summary_lines(report):
        style = "bold red" if line.startswith(("STATUS", "  t")) else None
        console.print(line, markup=False, style=style, soft_wrap=True)
    flagged_count = sum(1 for r in report.cases if r.flagged)
    console.print(f"'!' = ours and the thesis's differ by more than x{report.flag_factor:g}; flagged: {flagged_count} of {len(report.cases)} cases")
    console.print(f"status: {report.criterion}")
    console.print(f"sensors={report.sensors}; run folders and report.json in {report.folder}", soft_wrap=True)


def _profiles(values: list[str] | None) -> tuple[str | None, dict[str, str]]:
    """(bare profile, {system: profile}) from the --profile values."""
    bare: str | None = None
    per_system: dict[str, str] = {}
    for value in values or []:
        system, sep, name = value.partition("=")
        if sep:
            if not system or not name:
                fail(f"--profile {value}: expected NAME or SYSTEM=NAME")
            per_system[system] = name
        elif bare is not None:
            fail(f"--profile {value}: a bare profile given twice ({bare}, {value}); use SYSTEM=NAME for another system")
        else:
            bare = value
    return bare, per_system


@app.command("thesis")
@handled
def thesis(
    out: opt.OutOpt = None,
    as_json: opt.JsonOpt = False,
    profile: ReportProfileOpt = None,
    table: TableOpt = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = None,
    repeats: RepeatsOpt = reporting.REPEATS,
    keep_runs: KeepRunsOpt = False,
) -> None:
    """The thesis's tables beside ours: its simulations (4.4.1, 5.4.2) and its rig experiments.

    Table 4.4.1: inverse-dynamics and backstepping, simulation gains, on step-20mm, ramp-5mms,
    sine-1hz and sine-2hz. Table 5.4.2: retuned gains on a 7.5 mm sine at 1–4 Hz, ideal and real
    (bipolynomial) valves; both with sensors observer, one run folder per case. Every case whose RMSE
    differs from the thesis's by more than a factor 1.5 is flagged, and every run gets a status
    (ok, or oscillating/diverged by the stated criterion).

    The experiments (--table 4.5.1, 4.5.2, 4.5.3, 5.2, 5.3) run every cell the rig ran, the
    unstable ones included, five seeds each (--repeats), sensors full, the experiment gains, on each
    system's rig-grade twin (<system>-rig; --profile chooses another), and print the rig's mean ± sd
    beside ours against the measurement and the truth, the ratio, whether ours lies within the rig's
    mean ± 2 sd, both statuses, and every status disagreement. Table 4.5.1: the steady-state error
    per seed against the rig's range. Writes report.json under --out (default runs/report-TIMESTAMP).
    """
    tables = table or list(reporting.DEFAULT_TABLES)
    try:
        reporting.cases(tables)
    except ValueError as exc:
        fail(f"--table: {exc}")
    folder = Path(out) if out is not None else reporting.default_folder()

    def progress(res) -> None:
        if as_json:
            return
        if isinstance(res, reporting.ExperimentResult):
            err_console.print(f"  {res.case.key}: RMSE measured {format_number(res.rmse_measured_mm, 4, fixed=True)} mm "
                              f"over {len(res.runs)} seeds ({res.status}, {res.seconds:.1f} s)", markup=False)
        else:
            err_console.print(f"  {res.case.key}: RMSE {format_number(res.rmse_mm, 4, fixed=True)} mm ({res.status}, {res.seconds:.1f} s)",
                              markup=False)

    bare, per_system = _profiles(profile)
    report = reporting.thesis_report(folder, tables, bare, workers, on_result=progress, executor=executor,
                                     profiles=per_system, repeats=repeats, keep_runs=keep_runs)
    if as_json:
        print(runfolder.strict_json(report.as_dict(), indent=None))  # NaN and inf as null: strict JSON
    else:
        _print(report)
    errors = [r for r in report.cases if r.error]
    if errors:
        fail(f"{len(errors)} case(s) could not run, e.g. {errors[0].case.key}: {errors[0].error}")
