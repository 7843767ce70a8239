"""`pneumo sim`: a closed-loop (or open-loop) simulation on a virtual clock."""

from __future__ import annotations

import json
import math

from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import handled, console, err_console, fail
from pneumo_cli.session import RunOutcome, RunRequest, execute, prepare


def request_from_options(profile, ctrl, traj, gains, gain, set_, duration, out, sensors, valve_model, plots, **extra) -> RunRequest:
    return RunRequest(
        profile=profile, ctrl=ctrl, traj=traj, gains=gains,
        gain=opt.assignments(gain, "--gain"), set=opt.assignments(set_, "--set"),
        duration=duration, out=out, sensors=sensors, valve_model=valve_model, plots=plots, **extra,
    )


def run_with_progress(request: RunRequest, as_json: bool, realtime: bool = False) -> RunOutcome:
    prepared = prepare(request)
    period = prepared.system.loop.period_s
    total = int(round(prepared.duration_s / period))
    show = not as_json and prepared.duration_s > 1.0 and err_console.is_terminal
    if not show:
        return execute(prepared, request.out, realtime=realtime, plots=request.plots)
    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} ticks"),
        TimeRemainingColumn(), console=err_console, transient=True,
    ) as progress:
        task = progress.add_task(f"{prepared.choice.name} · {prepared.trajectory_profile.name}", total=total)
        return execute(prepared, request.out, realtime=realtime, plots=request.plots,
                       on_progress=lambda k: progress.update(task, completed=k))


def _fmt(value, unit: str = "", digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        if math.isnan(value):
            return "—"
        return f"{value:.{digits}g}{unit}"
    return f"{value}{unit}"


def print_summary(outcome: RunOutcome) -> None:
    m = outcome.metrics
    table = Table(title=f"{m['profile']} · {m['controller']} · {m['trajectory']}", show_header=False, title_justify="left")
    table.add_column("metric", style="bold")
    table.add_column("value", justify="right")
    table.add_row("RMSE", _fmt(m["rmse_mm"], " mm"))
    table.add_row("max error after rise", _fmt(m["max_error_mm"], " mm"))
    table.add_row("steady-state error", _fmt(m["sse_mm"], " mm"))
    table.add_row("ticks", str(m["ticks"]))
    t = m["timing_us"]
    table.add_row("compute median / p99 / max", f"{_fmt(t['median'], '', 3)} / {_fmt(t['p99'], '', 3)} / {_fmt(t['max'], '', 3)} µs")
    table.add_row("budget", f"{m['budget_us']:.0f} µs")
    table.add_row("overruns", str(m["overruns"]))
    if m.get("missed_ticks"):
        table.add_row("missed ticks", str(m["missed_ticks"]))
    table.add_row("gain set", str(m.get("gain_set") or "—"))
    table.add_row("sensors / valves", f"{m['sensors']} / {m['valve_model']}")
    table.add_row("run folder", str(outcome.folder))
    console.print(table)


def finish(outcome: RunOutcome, as_json: bool) -> None:
    if as_json:
        print(json.dumps(outcome.metrics))
    else:
        print_summary(outcome)
    if outcome.result.stop_reason is not None:
        fail(f"safe stop after {outcome.result.ticks} ticks: {outcome.result.stop_reason} (log kept in {outcome.folder})")


@handled
def sim(
    profile: opt.ProfileOpt = "3sd-t",
    ctrl: opt.CtrlOpt = None,
    traj: opt.TrajOpt = None,
    gains: opt.GainsOpt = None,
    gain: opt.GainOpt = None,
    set_: opt.SetOpt = None,
    duration: opt.DurationOpt = None,
    out: opt.OutOpt = None,
    as_json: opt.JsonOpt = False,
    sensors: opt.SensorsOpt = None,
    valve_model: opt.ValveModelOpt = None,
    plots: opt.PlotsOpt = True,
) -> None:
    """Simulate the plant on a virtual clock (as fast as possible).

    Without --ctrl: the open-loop validation of section 3.6 (clipped sine voltages on the four
    valves). With --ctrl NAME: closed loop on the trajectory (--traj, default the profile's).
    Writes a run folder: profile.yaml, log.csv, log.mat, metrics.json and PNG plots.
    """
    request = request_from_options(profile, ctrl, traj, gains, gain, set_, duration, out, sensors, valve_model, plots)
    finish(run_with_progress(request, as_json), as_json)
