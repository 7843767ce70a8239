"""`pneumo log show|export|plot`: read a run folder without re-running it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pneumo_cli.cli.context import handled, console
from pneumo_cli.errors import PneumoError
from pneumo_cli.recorder import read_csv

app = typer.Typer(help="Inspect and export run folders.", no_args_is_help=True)

RunArg = Annotated[Path, typer.Argument(help="A run folder (holding log.csv).")]


def _log_path(run: Path) -> Path:
    path = run / "log.csv" if run.is_dir() else run
    if not path.is_file():
        raise PneumoError(f"{run}: no tick log (log.csv) found")
    return path


@app.command("show")
@handled
def show(run: RunArg) -> None:
    """Print a run's metrics and the length of its log."""
    log = read_csv(_log_path(run))
    metrics_path = (run if run.is_dir() else run.parent) / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {}
    table = Table(title=str(run), show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")
    table.add_row("ticks in log", str(len(log["t"])))
    if len(log["t"]):
        table.add_row("time span", f"{log['t'][0]:.3f} – {log['t'][-1]:.3f} s")
    for key, value in metrics.items():
        table.add_row(key, json.dumps(value) if isinstance(value, (dict, list)) else str(value))
    console.print(table)


@app.command("export")
@handled
def export(
    run: RunArg,
    fmt: Annotated[str, typer.Option("--format", "-f", help="csv or mat")] = "mat",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Output file (default: beside the log).")] = None,
) -> None:
    """Export a tick log to MATLAB .mat or a clean CSV."""
    from pneumo_cli import export as exporting

    if fmt not in ("csv", "mat"):
        raise PneumoError(f"--format: expected csv or mat, got {fmt!r}")
    path = _log_path(run)
    log = read_csv(path)
    target = out or path.with_name(f"log-export.{fmt}")
    (exporting.write_mat if fmt == "mat" else exporting.write_csv)(target, log)
    console.print(str(target))


@app.command("plot")
@handled
def plot(run: RunArg) -> None:
    """Draw a run's plots (overview.png and one PNG per panel) into its folder."""
    from pneumo_cli.plots import plot_run

    path = _log_path(run)
    for p in plot_run(read_csv(path), path.parent, title=str(run), panels=True):
        console.print(str(p))
