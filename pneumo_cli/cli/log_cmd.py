"""`pneumo log show|export|plot`: read a run folder without re-running it.

Every read is strict and streamed: a malformed row, a wrong header or a corrupt metrics.json is
one line naming the file (and the line); memory stays at one chunk of rows whatever the log's length.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pneumo_cli import runfolder
from pneumo_cli.cli.context import handled, console, err_console
from pneumo_cli.errors import PneumoError
from pneumo_cli.units import format_number
from pneumo_cli.recorder import iter_csv

app = typer.Typer(help="Inspect and export run folders.", no_args_is_help=True)

RunArg = Annotated[Path, typer.Argument(help="A run folder (holding log.csv), or a log CSV file.")]


def _metrics_beside(log: Path) -> dict:
    return runfolder.load_metrics(log.parent / runfolder.METRICS) or {}


@app.command("show")
@handled
def show(run: RunArg) -> None:
    """Print a run's metrics and the length of its log."""
    path = runfolder.log_path(run)
    ticks, first, last = 0, None, None
    for _, table in iter_csv(path):
        if len(table):
            if first is None:
                first = float(table[0, 0]) if table.shape[1] else None
            last = float(table[-1, 0])
            ticks += len(table)
    metrics = _metrics_beside(path)
    shown = Table(title=str(run), show_header=False, title_justify="left")
    shown.add_column("key", style="bold")
    shown.add_column("value", overflow="fold")
    shown.add_row("ticks in log", str(ticks))
    if ticks:
        shown.add_row("time span", f"{first:.3f} - {last:.3f} s")
    for key, value in _flattened(metrics):
        shown.add_row(key, value)
    console.print(shown)
    counted = metrics.get("ticks")
    if metrics and counted != ticks:
        from pneumo_cli.cli.context import warn

        warn(f"{path.parent / runfolder.METRICS} counts {counted} ticks but {path} holds {ticks}: "
             "these metrics belong to another run (or to a log cut short)")


def _flattened(value, prefix: str = ""):
    """(key, text) rows of a metrics mapping for people: nested mappings as ``timing_us.median``,
    numbers with :func:`format_number` (4 significant digits; ``metrics.json`` keeps them in full)."""
    if isinstance(value, dict):
        if not value and prefix:
            yield prefix, "—"
        for key, item in value.items():
            yield from _flattened(item, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(value, list):
        if all(isinstance(item, (int, float)) and not isinstance(item, bool) for item in value):
            yield prefix, ", ".join(format_number(item) for item in value) or "—"
        else:
            yield prefix, json.dumps(value)
    else:
        yield prefix, format_number(value)


@app.command("export")
@handled
def export(
    run: RunArg,
    fmt: Annotated[str, typer.Option("--format", "-f", help="csv or mat")] = "mat",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Output file (default: log-export.FORMAT beside the log). A symlink or a device (e.g. /dev/stdout) is written through, never replaced.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing regular output file.")] = False,
) -> None:
    """Export a tick log to MATLAB .mat or a clean CSV (streamed: any length of log)."""
    from pneumo_cli import export as exporting

    if fmt not in ("csv", "mat"):
        raise PneumoError(f"--format: expected csv or mat, got {fmt!r}")
    path = runfolder.log_path(run)
    target = out if out is not None else path.with_name(f"log-export.{fmt}")
    runfolder.check_file_option(target, "--out", overwrite=overwrite)
    if target.exists() and target.resolve() == path.resolve():
        raise PneumoError(f"--out {target}: is the tick log itself; choose another file")
    rows = (exporting.write_mat_from_csv if fmt == "mat" else exporting.write_csv_from_csv)(target, path)
    # On stderr: the export itself may be going to stdout.
    err_console.print(f"wrote {target} ({rows} ticks)", markup=False, highlight=False, soft_wrap=True)


@app.command("plot")
@handled
def plot(run: RunArg) -> None:
    """Draw a run's plots (overview.png and one PNG per panel) into its folder."""
    from pneumo_cli.export import plot_log
    from pneumo_cli.recorder import COLUMNS, read_decimated
    from pneumo_cli.session import OPEN_LOOP

    path = runfolder.log_path(run)
    for name in runfolder.PLOTS[1:]:  # a symlink planted among them is refused before anything is drawn
        runfolder.check_output(path.parent / name, inside=True)
    log = read_decimated(path)
    missing = [name for name in ("t", "y", "y_ref", "pa", "pb", "u1", "u2", "u3", "u4") if name not in log]
    if missing:
        raise PneumoError(f"{path}: no column {', '.join(missing)}; expected a pneumo tick log ({','.join(COLUMNS[:4])},...)")
    if len(log["t"]) < 2:
        raise PneumoError(f"{path}: {len(log['t'])} ticks; a plot needs at least 2")
    for name in ("y_true", "pa_true", "pb_true"):
        log.setdefault(name, log["t"] * float("nan"))
    try:
        open_loop = _metrics_beside(path).get("controller") == OPEN_LOOP
    except runfolder.RunFolderError:  # the plots do not need the metrics; only the title does
        open_loop = False
    for p in plot_log(log, path.parent, title=str(run), reference=not open_loop, panels=True):
        console.print(str(p), soft_wrap=True)
