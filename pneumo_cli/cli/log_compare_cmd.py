"""`pneumo log compare RUN…` (runs overlaid, with their metrics) and `pneumo log list [DIR]`."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer
from rich import box
from rich.table import Table

from pneumo_cli import runfolder
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, handled, warn
from pneumo_cli.errors import PneumoError
from pneumo_cli.units import format_number

if TYPE_CHECKING:
    from pneumo_cli.recorder import Columns
    from pneumo_cli.results import Run

RunsArg = Annotated[list[Path], typer.Argument(help="Run folders (each holding log.csv), two or more to compare.")]
SignalOpt = Annotated[Optional[list[str]], typer.Option(
    "--signal", "-s", help="Signal panel(s): y (position), e (error), v, pa, pb, u1-u4; repeatable (default: y and e).",
)]
CompareOutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="The PNG to write (default: runs/compare-TIMESTAMP.png).")]
HtmlOpt = Annotated[Optional[Path], typer.Option(
    "--html", help="Also write an interactive HTML file (zoom, hover; self-contained, works offline). Needs plotly: pip install 'pneumo[html]'.",
)]
LabelOpt = Annotated[Optional[list[str]], typer.Option("--label", "-l", help="Legend label per run, in order (default: the folder name).")]


def metrics_table(runs) -> tuple[list[str], list[list[str]]]:
    header = ["run", "profile", "controller", "trajectory", "RMSE mm", "max |e| mm", "steady-state error mm", "stop"]
    body = []
    for label, run in runs:
        m = run.metrics
        body.append([label, format_number(m.get("profile")), format_number(m.get("controller")), format_number(m.get("trajectory")),
                     format_number(m.get("rmse_mm")), format_number(m.get("max_error_mm")), format_number(m.get("sse_mm")),
                     m.get("stop_reason") or "—"])
    return header, body


def _load(folders: list[Path], labels) -> list[tuple[str, Run, Columns]]:
    from pneumo_cli.recorder import read_csv
    from pneumo_cli.results import load_run

    if labels and len(labels) != len(folders):
        raise PneumoError(f"--label: {len(labels)} labels for {len(folders)} runs; give one per run or none")
    loaded = []
    for n, folder in enumerate(folders):
        run = load_run(folder)
        where = run.folder if run.folder is not None else folder
        label = labels[n] if labels else (where.name or str(folder))
        loaded.append((label, run, read_csv(where / "log.csv")))
    names = [label for label, _, _ in loaded]
    if len(set(names)) != len(names):  # same folder names in different places: tell them apart
        loaded = [(str(run.folder), run, log) for _, run, log in loaded]
    return loaded


def write_html(loaded, path: Path, signals, table, overwrite: bool = True) -> Path:
    """The overlay as one interactive, self-contained HTML page (plotly), the metrics table under it."""
    import html

    try:
        import plotly.graph_objects as go
        from plotly.subplots import make_subplots
    except ImportError:
        raise PneumoError("--html needs plotly: pip install 'pneumo[html]' (or pip install plotly)") from None
    from pneumo_cli.study.plots import SIGNALS

    fig = make_subplots(rows=len(signals), cols=1, shared_xaxes=True, vertical_spacing=0.04)
    for n, (label, _, log) in enumerate(loaded):
        colour = f"hsl({(n * 67) % 360}, 70%, 45%)"
        for row, signal in enumerate(signals, start=1):
            if signal == "y" and n == 0:
                fig.add_trace(go.Scatter(x=log["t"], y=log["y_ref"] * 1e3, name="desired", line={"dash": "dash", "color": "gray"}), row=row, col=1)
            fig.add_trace(go.Scatter(x=log["t"], y=SIGNALS[signal][1](log), name=label, legendgroup=label,
                                     showlegend=row == 1, line={"color": colour, "width": 1.2}), row=row, col=1)
            fig.update_yaxes(title_text=SIGNALS[signal][0].replace("$", ""), row=row, col=1)
    fig.update_xaxes(title_text="time [s]", row=len(signals), col=1)
    fig.update_layout(height=280 * len(signals) + 120, title=f"{len(loaded)} runs compared", hovermode="x unified")
    header, body = table
    rows = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r) + "</tr>" for r in body)
    page = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>pneumo log compare</title>"
        "<style>table{border-collapse:collapse;font:13px sans-serif}td,th{border:1px solid #bbb;padding:3px 8px}</style>"
        f"</head><body>{fig.to_html(full_html=False, include_plotlyjs=True)}"
        "<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + f"</tr>{rows}</table></body></html>"
    )
    return runfolder.write_output(path, page, "--html", overwrite=overwrite)


def compare_runs(folders: list[Path], out: Path, signals=None, labels=None, html: Path | None = None,
                 overwrite: bool = True) -> tuple[Path, tuple]:
    """Overlay the runs in ``folders`` into the PNG ``out`` (and the HTML page ``html``); returns
    the PNG and the metrics table."""
    from pneumo_cli.study.plots import DEFAULT_SIGNALS, check_signals, overlay

    signals = check_signals(signals or DEFAULT_SIGNALS)
    if out.suffix.lower() != ".png" and not runfolder.is_stream(out):
        raise PneumoError(f"--out {out}: expected a .png file")
    if html is not None and html.suffix.lower() not in (".html", ".htm") and not runfolder.is_stream(html):
        raise PneumoError(f"--html {html}: expected a .html file")
    runfolder.check_file_option(out, "--out", overwrite=overwrite, create_parents=True)
    runfolder.check_file_option(html, "--html", overwrite=overwrite, create_parents=True)
    loaded = _load(folders, labels)
    table = metrics_table([(label, run) for label, run, _ in loaded])
    if html is not None:
        write_html(loaded, html, signals, table, overwrite)
    path = overlay([(label, log) for label, _, log in loaded], out, f"{len(loaded)} runs compared", signals, table, "--out", overwrite)
    return path, table


@handled
def compare(
    runs: RunsArg,
    signal: SignalOpt = None,
    out: CompareOutOpt = None,
    label: LabelOpt = None,
    html: HtmlOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help='Print {"figure": PNG, "runs": [...]} on stdout.')] = False,
    overwrite: opt.ReplaceOpt = False,
) -> None:
    """Overlay runs on shared axes (position and error by default), with their metrics in a table
    under the plot and on the terminal; writes one PNG."""
    from pneumo_cli.session import fresh_folder

    if len(runs) < 1:
        raise PneumoError("give at least one run folder")
    target = out or fresh_folder(Path("runs"), "compare-", ".png")
    path, (header, body) = compare_runs(runs, target, signal, label, html, overwrite)
    for column, plural, why in (("trajectory", "trajectories", "their errors are against different references"),
                                ("profile", "profiles", "they ran different systems (or different settings of one)")):
        values = sorted({row[header.index(column)] for row in body})
        if len(values) > 1:
            warn(f"the runs have different {plural} ({', '.join(values)}): {why}")
    if as_json:
        print(json.dumps({"figure": str(path), "html": None if html is None else str(html),
                          "runs": [dict(zip(header, row)) for row in body]}))
        return
    table = Table(box=box.SIMPLE_HEAD, title=f"{len(body)} runs", title_justify="left")
    for h in header:
        table.add_column(h, justify="right" if h.endswith("mm") else "left", overflow="fold")
    for row in body:
        table.add_row(*row)
    console.print(table)
    console.print(str(path))
    if html is not None:
        console.print(str(html))


def find_runs(root: Path) -> list[Path]:
    """Every run folder under ``root`` (a folder holding metrics.json and log.csv), the newest last."""
    if (root / "metrics.json").is_file():
        return [root]
    found = [p.parent for p in root.rglob("metrics.json") if (p.parent / "log.csv").is_file()]
    return sorted(found, key=lambda p: (p / "metrics.json").stat().st_mtime)


def run_summary(folder: Path) -> dict:
    path = folder / "metrics.json"
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        m = {}
    stamp = _dt.datetime.fromtimestamp(path.stat().st_mtime).isoformat(timespec="seconds")
    return {
        "folder": str(folder), "profile": m.get("profile"), "controller": m.get("controller"),
        "trajectory": m.get("trajectory"), "rmse_mm": m.get("rmse_mm"), "stop_reason": m.get("stop_reason"),
        "date": stamp,
    }


@handled
def list_runs(
    root: Annotated[Path, typer.Argument(help="Where to look (searched recursively).")] = Path("runs"),
    as_json: Annotated[bool, typer.Option("--json", help='Print {"runs": [...]} on stdout.')] = False,
) -> None:
    """List the run folders under DIR: profile, controller, trajectory, RMSE and date."""
    if not root.is_dir():
        raise PneumoError(f"{root}: no such folder")
    runs = [run_summary(folder) for folder in find_runs(root)]
    if as_json:
        print(json.dumps({"runs": runs}))
        return
    names = []
    for r in runs:
        try:
            names.append(str(Path(r["folder"]).relative_to(root)))
        except ValueError:
            names.append(r["folder"])
    # A default folder name already says its profile, controller and trajectory
    # (<stamp>-<profile>-<controller>-<trajectory>): a column that every name repeats is left out,
    # so the names stay whole on one line of an 80-column terminal (--json keeps every field).
    shown = [key for key in ("profile", "controller", "trajectory")
             if not all(str(r[key]) in Path(name).name for r, name in zip(runs, names))]
    # One line per run, the name last and whole (a script or a user copies it; a table at 80
    # columns folded each name over five lines).
    rows = [[r["date"].replace("T", " ")[:16], format_number(r["rmse_mm"]) + (" (stopped)" if r["stop_reason"] else ""),
             *[format_number(r[key]) for key in shown], name] for r, name in zip(runs, names)]
    header = ["date", "RMSE mm", *shown, "run"]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header) - 1)]
    console.print(f"{len(runs)} runs under {root}", markup=False, highlight=False, soft_wrap=True)
    for row in [header, *rows]:
        cells = [cell.rjust(w) if i == 1 else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths))]
        console.print("  ".join([*cells, row[-1]]), markup=False, highlight=False, soft_wrap=True)
