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
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, err_console, fail, handled, styled
from pneumo_cli.units import format_number

app = typer.Typer(help="Reproduce the thesis's result tables.", no_args_is_help=True)

TableOpt = Annotated[
    Optional[list[str]],
    typer.Option("--table", help="Which table(s): 4.4.1, 5.4.2; 4.5.3 and 5.3 (experiments, against a simulated rig); repeatable (default: 4.4.1 and 5.4.2)."),
]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", "-w", min=1, help="Worker processes of the local executor (default: every core).")]
ExecutorOpt = Annotated[Optional[str], typer.Option("--executor", "-e", help="Where the cases run: local (default), local:N, serial, or dask://HOST:PORT.")]


SHORT = {reporting.ID: "ID", reporting.BS: "BS", reporting.PVA: "PVA"}


def _print(report: reporting.Report) -> None:
    titles = reporting.TITLES
    notes: list[str] = []
    for name in reporting.TABLES:
        rows = [r for r in report.cases if r.case.table == name]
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
    console.print("PVA = pva (4.2), ID = inverse-dynamics (4.3), BS = backstepping (4.4)")
    for note in notes:
        console.print(note, markup=False)
    flagged = sum(1 for r in report.cases if r.flagged)
    console.print(f"'!' = ours and the thesis's differ by more than x{report.flag_factor:g}: {flagged} of {len(report.cases)} cases")
    console.print(f"status: {report.criterion}")
    console.print(f"sensors={report.sensors}; run folders and report.json in {report.folder}")


@app.command("thesis")
@handled
def thesis(
    out: opt.OutOpt = None,
    as_json: opt.JsonOpt = False,
    profile: opt.ProfileOpt = "3sd-t",
    table: TableOpt = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = None,
) -> None:
    """Tables 4.4.1 and 5.4.2: our RMSE next to the thesis's, sensors=observer.

    Table 4.4.1: inverse-dynamics and backstepping, simulation gains, on step-20mm, ramp-5mms,
    sine-1hz and sine-2hz. Table 5.4.2: retuned gains on a 7.5 mm sine at 1–4 Hz, ideal and real
    (bipolynomial) valves. Cases run in parallel (every core by default); every case whose RMSE
    differs from the thesis's by more than a factor 1.5 is flagged, and every run gets a status
    (ok, or oscillating/diverged by the stated criterion). Writes one run folder per case and
    report.json under --out (default runs/report-TIMESTAMP). `--table 4.5.3` adds the experiments'
    table (PVA, inverse dynamics, backstepping; experiment gains) and `--table 5.3` the other
    cylinders' (SM-6, RM59104; Table 5.3.3 gains), each against a simulated rig (sensors full): a
    plausibility check, not a reproduction.
    """
    tables = table or list(reporting.DEFAULT_TABLES)
    try:
        reporting.cases(tables)
    except ValueError as exc:
        fail(f"--table: {exc}")
    folder = Path(out) if out is not None else reporting.default_folder()

    def progress(res: reporting.CaseResult) -> None:
        if not as_json:
            err_console.print(f"  {res.case.key}: RMSE {format_number(res.rmse_mm, 4, fixed=True)} mm ({res.status}, {res.seconds:.1f} s)")

    report = reporting.thesis_report(folder, tables, profile, workers, on_result=progress, executor=executor)
    if as_json:
        print(runfolder.strict_json(report.as_dict(), indent=None))  # NaN and inf as null: strict JSON
    else:
        _print(report)
    errors = [r for r in report.cases if r.error]
    if errors:
        fail(f"{len(errors)} case(s) could not run, e.g. {errors[0].case.key}: {errors[0].error}")
