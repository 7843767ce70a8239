"""`pneumo sim`: a closed-loop (or open-loop) simulation on a virtual clock."""

from __future__ import annotations

from rich.table import Table

from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import handled, console, err_console, fail, styled
from pneumo_cli.exitcodes import ExitCode
from pneumo_cli.session import RunOutcome, RunRequest, execute, prepare
from pneumo_cli.units import describe_pressure, format_number


def request_from_options(profile, ctrl, traj, gains, gain, set_, duration, out, sensors, valve_model, plots, **extra) -> RunRequest:
    from pneumo_cli import runfolder

    runfolder.check_folder_option(out, "--out", extra.get("overwrite", False))
    return RunRequest(
        profile=profile, ctrl=ctrl, traj=traj, gains=gains,
        gain=opt.assignments(gain, "--gain"), set=opt.assignments(set_, "--set"),
        duration=duration, out=out, sensors=sensors, valve_model=valve_model, plots=plots, **extra,
    )


def _warn(message: str) -> None:
    from pneumo_cli.cli.context import warn  # shown under -q too, unlike the progress on err_console

    warn(message)


def run_with_progress(request: RunRequest, as_json: bool, realtime: bool = False) -> RunOutcome:
    prepared = prepare(request)
    if realtime:
        from pneumo_cli.cli.live import live_view

        monitor = status_lines(err_console) if as_json or not err_console.is_terminal else live_view(err_console)
        return execute(prepared, request.out, realtime=True, plots=request.plots, monitor=monitor, on_warning=_warn,
                       overwrite=request.overwrite)
    period = prepared.system.loop.period_s
    total = int(round(prepared.duration_s / period))
    show = not as_json and prepared.duration_s > 1.0 and err_console.is_terminal
    if not show:
        return execute(prepared, request.out, realtime=realtime, plots=request.plots, on_warning=_warn, overwrite=request.overwrite)
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn  # a bar only on a terminal

    with Progress(
        TextColumn("{task.description}", style="bold", markup=False), BarColumn(), TextColumn("{task.completed}/{task.total} ticks"),
        TimeRemainingColumn(), console=err_console, transient=True,
    ) as progress:
        task = progress.add_task(f"{prepared.choice.name} · {prepared.trajectory_profile.name}", total=total)
        return execute(prepared, request.out, realtime=realtime, plots=request.plots, on_warning=_warn,
                       on_progress=lambda k: progress.update(task, completed=k), overwrite=request.overwrite)


def print_summary(outcome: RunOutcome) -> None:
    m = outcome.metrics
    table = Table(title=f"{m['profile']} · {m['controller']} · {m['trajectory']}", show_header=False, title_justify="left")
    table.add_column("metric", style="bold")
    table.add_column("value", justify="right")
    table.add_row("RMSE", format_number(m["rmse_mm"], 4, "mm"))
    table.add_row("max error after rise", format_number(m["max_error_mm"], 4, "mm"))
    table.add_row("steady-state error", format_number(m["sse_mm"], 4, "mm"))
    # Against the logged measurement (the sensor chain's estimate), as a rig's RMSE is taken.
    table.add_row("RMSE, measured", format_number(m.get("rmse_measured_mm"), 4, "mm"))
    table.add_row("steady-state error, measured", format_number(m.get("sse_measured_mm"), 4, "mm"))
    table.add_row("ticks", str(m["ticks"]))
    t = m["timing_us"]
    table.add_row("compute median / p99 / max", f"{format_number(t['median'], 3)} / {format_number(t['p99'], 3)} / {format_number(t['max'], 3)} µs")
    table.add_row("budget", f"{m['budget_us']:.0f} µs")
    table.add_row("overruns (compute over budget)", str(m["overruns"]))
    if m.get("realtime"):
        table.add_row("timing", _timing(m))
        table.add_row("missed ticks", f"{m['missed_ticks']}  (longest run {m.get('longest_missed_run', 0)}, "
                                      f"worst lateness {m.get('worst_lateness_us', 0.0) / 1e3:.2f} ms)")
        table.add_row("longest gap", f"{m.get('longest_gap_ms', 0.0):.2f} ms without a control update")
        table.add_row("late or over-budget ticks", f"{100 * m['overrun_rate']:.2f} %  (overruns and missed ticks, of all)")
        policy = m.get("realtime_policy") or {}
        table.add_row("scheduling", f"{policy.get('scheduler', 'normal')}, CPU {policy.get('cpu', '—')}, "
                                    f"memory {'locked' if policy.get('memory_locked') else 'not locked'}")
    table.add_row("gain set", str(m.get("gain_set") or "—"))
    table.add_row("sensors / valves", f"{m['sensors']} / {m['valve_model']}")
    gas, limit = outcome.prepared.system.gas, outcome.prepared.system.loop.pressure_limit_Pa
    table.add_row("supply", describe_pressure(gas.supply_pressure_Pa, gas.atmospheric_pressure_Pa))
    table.add_row("pressure limit", describe_pressure(limit, gas.atmospheric_pressure_Pa) if limit is not None else "none")
    path = str(m.get("path", "python"))  # compiled (pneumo_cli/fast) or python
    table.add_row("loop", path if not m.get("plain_reason") else f"{path} ({m['plain_reason']})")
    console.print(table)
    # On a line of its own, never cut to the terminal's width: a script or a user copies it.
    console.print(f"run folder: {outcome.folder}", markup=False, highlight=False, soft_wrap=True)


EXIT_CODES = {"SIGINT": ExitCode.SIGINT, "SIGTERM": ExitCode.SIGTERM}


def _timing(m: dict) -> str:
    board = m.get("backend") or {}
    text = f"{m.get('clock', '—')} clock"
    if board.get("timing"):
        text += f" (board: {board['timing']}"
        if board.get("fallback_reason"):
            text += f", fell back: {board['fallback_reason']}"
        text += ")"
    return text


def status_lines(console, every_s: float = 2.0):
    """A ``monitor`` for runs whose stderr is not a terminal: one status line every ``every_s``."""
    import contextlib
    import threading

    def monitor(recorder, budget, n_ticks, stats):
        @contextlib.contextmanager
        def running():
            done = threading.Event()

            def report():
                while not done.wait(every_s):
                    console.print(f"status: t = {recorder.latest('t'):.3f} s, {recorder.count}/{n_ticks} ticks, "
                                  f"missed {stats.missed}, overruns {budget.overruns}, "
                                  f"worst lateness {stats.worst_late_s * 1e3:.2f} ms", soft_wrap=True,
                                  markup=False, emoji=False, highlight=False)

            thread = threading.Thread(target=report, name="pneumo-status", daemon=True)
            thread.start()
            try:
                yield
            finally:
                done.set()
                thread.join()

        return running()

    return monitor


def histogram(values, unit: str = "µs", bins: int = 8, width: int = 30) -> str:
    """A text histogram of per-tick times."""
    import numpy as np

    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return "(no samples)"
    top = max(float(np.percentile(values, 99.9)), 1e-9)
    edges = np.linspace(0.0, top, bins + 1)
    counts, _ = np.histogram(np.clip(values, 0.0, top), bins=edges)
    peak = max(int(counts.max()), 1)
    rows = []
    for lo, hi, n in zip(edges[:-1], edges[1:], counts):
        rows.append(f"{lo:8.1f}–{hi:<8.1f}{unit} {'█' * int(round(width * n / peak)):<{width}} {n}")
    return "\n".join(rows)


def print_timing(outcome: RunOutcome) -> None:
    recorder = outcome.result.recorder
    if recorder.in_memory:
        log = recorder.as_arrays()
    else:
        from pneumo_cli.recorder import read_columns

        assert recorder.path is not None  # a recorder not in memory writes a file
        log = read_columns(recorder.path, ("compute_us", "late_us"))
    console.print(styled("compute time per tick", "bold"), "(estimate + control)")
    console.print(histogram(log["compute_us"]))
    console.print(styled("lateness of each tick", "bold"), "against the 1/rate schedule")
    console.print(histogram(log["late_us"]))
    m = outcome.metrics
    console.print(f"{'missed (a period or more late)':<26} {m['missed_ticks']} ticks, longest run "
                  f"{m.get('longest_missed_run', 0)}, worst lateness {m.get('worst_lateness_us', 0.0):.0f} µs")


def finish(outcome: RunOutcome, as_json: bool, timing: bool = False) -> None:
    if as_json:
        from pneumo_cli import runfolder

        print(runfolder.strict_json({**outcome.metrics, "run_folder": str(outcome.folder.absolute())}, indent=None))
    else:
        print_summary(outcome)
        if timing:
            print_timing(outcome)
    result = outcome.result
    if result.stop_reason is not None:
        code = EXIT_CODES.get(result.interrupted or "")
        if code is None:
            code = ExitCode.REALTIME_LIMIT if result.realtime_limit else ExitCode.SAFE_STOP
        fail(f"safe stop after {result.ticks} ticks: {result.stop_reason} (log kept in {outcome.folder})", int(code))
    if result.realtime_limit:
        fail(f"the run broke its real-time limits: {result.realtime_limit} (loop.missed_ticks; log kept in "
             f"{outcome.folder})", int(ExitCode.REALTIME_LIMIT))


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
    backend: opt.BackendOpt = None,
    overwrite: opt.OverwriteOpt = False,
) -> None:
    """Simulate the plant on a virtual clock (as fast as possible).

    The controller is --ctrl NAME, else the profile's (its `controller:` key), in closed loop on
    the trajectory (--traj, default the profile's); `--ctrl open-loop` is the open-loop validation
    of section 3.6 (clipped sine voltages on the four valves). On the virtual clock compute
    overruns are counted in the summary, not warned about one by one.
    Writes a run folder: profile.yaml, log.csv, log.mat, metrics.json and overview.svg.
    """
    request = request_from_options(profile, ctrl, traj, gains, gain, set_, duration, out, sensors, valve_model, plots,
                                   backend=backend, allow_hardware=False, overwrite=overwrite, open_loop_default=False)
    finish(run_with_progress(request, as_json), as_json)


@handled
def run(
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
    backend: opt.BackendOpt = None,
    overwrite: opt.OverwriteOpt = False,
) -> None:
    """Run the loop in real time at the profile's rate: on hardware (e.g. --backend nidaqmx) or,
    on the sim backend, as a hardware-in-the-loop rehearsal.

    The controller defaults to the profile's (backstepping for 3sd-t), the duration to the
    trajectory's. Ctrl-C or SIGTERM drive the valves to the safe state and keep every tick logged
    (exit 130 / 143); any fault does the same with exit 3; a run over its missed-tick or overrun
    limits exits 4.
    """
    request = request_from_options(profile, ctrl, traj, gains, gain, set_, duration, out, sensors, valve_model, plots,
                                   realtime=True, backend=backend, open_loop_default=False, overwrite=overwrite)
    finish(run_with_progress(request, as_json, realtime=True), as_json, timing=True)
