"""Running a profile end to end: the library function behind ``pneumo sim`` and ``pneumo run``.

Everything that can fail on bad input (profiles, plugins, gains) is resolved before the run folder
is created, so a bad command leaves nothing half-written behind.
"""

from __future__ import annotations

from collections.abc import Mapping

import contextlib
import gc
import math
import signal
import sys
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pneumo_cli import build, runfolder
from pneumo_cli.errors import ProfileError
from pneumo_cli.executor import (BackendClock, Budget, Clock, Limits, LoopResult, LoopStats, MissedTicks, RealTimeClock,
                                 Terminated, VirtualClock, run_loop, sigterm_raises)
from pneumo_cli.interfaces import Backend, BackendBase, Controller, Trajectory
from pneumo_cli.metrics import RunningMetrics, no_tracking, timing_metrics, tracking_metrics
from pneumo_cli.profiles import loader
from pneumo_cli.profiles.schema import SystemProfile, TrajectoryProfile
from pneumo_cli.realtime import realtime_policy
from pneumo_cli.recorder import COLUMNS, ROW_BYTES_ESTIMATE, Recorder, read_decimated
from pneumo_cli.signals import SensorChain
from pneumo_cli.units import format_number

OPEN_LOOP = "open-loop"
#: The most ticks one run may plan (about 30 years at 1 kHz): a bound that keeps tick counts exact integers.
MAX_TICKS = 1e12


@dataclass
class RunRequest:
    """What a user asks for; every field has the meaning of the CLI option of the same name."""

    profile: str = "3sd-t"
    ctrl: str | None = None
    traj: str | None = None
    gains: str | None = None
    gain: list[tuple[str, Any]] = field(default_factory=list)
    set: list[tuple[str, Any]] = field(default_factory=list)
    duration: float | None = None
    out: Path | None = None
    sensors: str | None = None
    valve_model: str | None = None
    plots: bool = True
    realtime: bool = False
    backend: str | None = None
    open_loop_default: bool = True
    allow_hardware: bool = True  # False for `pneumo sim`: a backend that drives hardware is refused
    overwrite: bool = False  # an existing non-empty run folder (one pneumo wrote) is emptied first
    tick_log: bool = True  # False: no log.csv / log.mat (tuning and study runs that keep only metrics)

    def __post_init__(self) -> None:
        # A notebook writes set={"load.moving_mass": "2 kg"}: a mapping is the same assignments.
        self.set = assignment_list(self.set)
        self.gain = assignment_list(self.gain)


def assignment_list(assignments: Any) -> list[tuple[str, Any]]:
    """``--set``-style assignments as a list of (key, value) pairs, from pairs or a mapping."""
    if isinstance(assignments, Mapping):
        return [(str(key), value) for key, value in assignments.items()]
    return list(assignments)


@dataclass
class Prepared:
    system: SystemProfile
    source: str
    trajectory_profile: TrajectoryProfile
    trajectory_source: str
    trajectory: Trajectory
    choice: build.ControllerChoice
    controller: Controller
    backend: Backend
    chain: SensorChain
    duration_s: float
    resolved: dict


@dataclass
class RunOutcome:
    folder: Path
    metrics: dict
    result: LoopResult
    prepared: Prepared

    @property
    def ok(self) -> bool:
        return self.result.stop_reason is None


def _as_typed(value: object) -> str:
    """A ``--set`` / ``--gain`` value as the user gave it, for an error message."""
    if isinstance(value, str):
        return value
    if isinstance(value, (dict, list)):
        return loader.to_yaml({"v": value})[3:].strip()
    return "null" if value is None else format_number(value, digits=None)


def _split_overrides(assignments):
    system, trajectory = [], []
    for key, value in assignments:
        if key.startswith("trajectory."):
            trajectory.append((key[len("trajectory."):], value))
        else:
            system.append((key, value))
    return system, trajectory


def prepare(request: RunRequest) -> Prepared:
    """Load, override, validate and build everything a run needs; creates no file."""
    system_sets, trajectory_sets = _split_overrides(request.set)
    origins = {key: f"--set {key}={_as_typed(value)}" for key, value in system_sets}
    trajectory_origins = {key: f"--set trajectory.{key}={_as_typed(value)}" for key, value in trajectory_sets}
    for option, key, value in (("--sensors", "sensors.mode", request.sensors), ("--valve-model", "valves.model", request.valve_model),
                               ("--backend", "backend.name", request.backend)):
        if value:
            system_sets.append((key, value))
            origins[key] = f"{option} {value}"
    try:
        system, source = loader.load_system(request.profile, system_sets)
        build.check_system(system, source)
    except ProfileError as err:
        raise build.blame_option(err, origins, err.source) if origins else err from None
    if not request.allow_hardware:
        backend_cls, _ = build.backend_settings(system, None, source)
        if BackendBase.member(backend_cls, "drives_hardware"):
            raise ProfileError(source, "backend.name", f"{system.backend.name!r} drives hardware; pneumo sim runs "
                               f"simulators only: use pneumo run --backend {system.backend.name}")
    # A run folder's profile.yaml repeats that run: its controller, gains, trajectory and duration
    # are the defaults, each still overridable on the command line.
    previous = runfolder.run_settings(request.profile) or {}
    ctrl = request.ctrl or previous.get("controller") or (OPEN_LOOP if request.open_loop_default else system.controller)
    gain_overrides = dict(request.gain)
    gain_text = {key: f"--gain {key}={_as_typed(value)}" for key, value in request.gain}
    if previous and ctrl == previous.get("controller") and not request.gains:
        gain_overrides = {**previous.get("gains", {}), **gain_overrides}
    gain_set = request.gains or (previous.get("gain_set") if ctrl == previous.get("controller") else None)
    choice = build.choose_controller(system, ctrl, gain_set, gain_overrides, None, source, option_text=gain_text)
    traj_ref = request.traj or (request.profile if previous else system.trajectory)
    try:
        trajectory_profile, trajectory_source = loader.load_trajectory(traj_ref, trajectory_sets)
        trajectory = build.build_trajectory(trajectory_profile, trajectory_source)
    except ProfileError as err:
        raise build.blame_option(err, trajectory_origins, err.source) if trajectory_origins else err from None
    duration = request.duration if request.duration is not None else previous.get("duration", trajectory.duration_s)
    if not (duration > 0 and math.isfinite(duration)):
        raise ProfileError("--duration", "", f"must be a positive number of seconds, got {duration!r}")
    ticks = duration / system.loop.period_s
    if not ticks <= MAX_TICKS:  # inf too: an overflowing duration is refused, never converted
        raise ProfileError("--duration", "", f"{duration:g} s is {ticks:.3g} ticks of the {system.loop.rate_Hz:g} Hz loop, "
                           f"more than the {MAX_TICKS:.0e} a run may hold")
    n_ticks = int(round(ticks))
    if n_ticks < 1:
        raise ProfileError("--duration", "", f"{duration:g} s is less than one tick of the {system.loop.rate_Hz:g} Hz loop; a run needs at least one tick")
    out = runfolder.check_folder_option(request.out, "--out", request.overwrite)
    runfolder.check_disk_space(out or runfolder.RUNS_ROOT, n_ticks * ROW_BYTES_ESTIMATE)
    _check_reference_in_stroke(trajectory, duration, system, trajectory_source)
    controller = build.build_controller(system, choice, None, source)
    backend = build.build_backend(system, trajectory.at(0.0).y, None, source)
    if system.sensors.mode == "ideal" and not BackendBase.member(backend, "provides_truth"):
        raise ProfileError(source, "sensors.mode", f"'ideal' needs a backend that knows the true state (a simulator), not {system.backend.name!r}")
    chain = SensorChain(system.sensors, system.gas.atmospheric_pressure_Pa, system.loop.rate_Hz)
    resolved = {
        "system": build.normalized(system, source),
        "trajectory": {**loader.dump(trajectory_profile)},
        "run": {
            "controller": choice.name,
            "gain_set": choice.gain_set,
            "gains": choice.gains_dump,
            "settings": choice.settings_dump,
            "duration": duration,
            "realtime": request.realtime,
        },
    }
    runfolder.absolute_paths(resolved)
    return Prepared(system, source, trajectory_profile, trajectory_source, trajectory, choice, controller, backend, chain, duration, resolved)


def _check_reference_in_stroke(trajectory: Trajectory, duration: float, system: SystemProfile, source: str) -> None:
    """The reference must stay within the stroke: a step or sine beyond an end stop is a profile error."""
    stroke = system.cylinder.stroke_m
    # 200 samples a second over the trajectory itself, sparser over a long hold after it.
    span = min(duration, max(trajectory.duration_s, 1.0))
    n = min(max(2, int(span * 200)), 200_000)
    positions = [trajectory.at(span * i / n).y for i in range(n + 1)]
    if duration > span:
        positions += [trajectory.at(span + (duration - span) * i / 1000).y for i in range(1, 1001)]
    low, high = min(positions), max(positions)
    if low < 0.0 or high > stroke:
        worst = low if low < 0.0 else high
        raise ProfileError(
            source, "", f"the reference reaches {worst * 1e3:.3f} mm, outside the {stroke * 1e3:g} mm stroke of "
            f"{system.name} (positions are from the retracted end stop, 0 to {stroke * 1e3:g} mm)"
        )


fresh_folder = runfolder.fresh_folder


def default_folder(prepared: Prepared, root: Path = runfolder.RUNS_ROOT) -> Path:
    return runfolder.default_folder(prepared.system.name, prepared.choice.name, prepared.trajectory_profile.name, root)


@contextlib.contextmanager
def _realtime_process():
    """For a paced run: SIGTERM stops the loop like Ctrl-C does (safe state, log kept), a short GIL
    switch interval keeps helper threads (the live view) from delaying a tick, and the cyclic
    garbage collector waits until the run is over (a full collection can take milliseconds; the
    loop's garbage is acyclic and freed by reference counting anyway)."""
    previous_interval = sys.getswitchinterval()
    gc_was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    previous_handler = None
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        def on_sigterm(signum, frame):
            raise Terminated()

        previous_handler = signal.signal(signal.SIGTERM, on_sigterm)
    sys.setswitchinterval(2e-4)
    try:
        yield
    finally:
        if gc_was_enabled:
            gc.enable()
        sys.setswitchinterval(previous_interval)
        if in_main:
            signal.signal(signal.SIGTERM, previous_handler)


def loop_setup(prepared: Prepared) -> tuple[int, Budget, Limits]:
    """The tick count, the compute budget and the safety limits of a prepared run."""
    loop = prepared.system.loop
    period = loop.period_s
    n_ticks = int(round(prepared.duration_s / period))  # the nearest whole tick (0.7 s: 700); a half rounds to even
    budget = Budget(loop.budget_fraction * period, loop.overrun.policy, loop.overrun.max_consecutive)
    return n_ticks, budget, _limits(prepared.system, prepared.backend)


def settle(prepared: Prepared) -> None:
    """After the backend has opened: the sensor chain's pre-roll of ``sensors.settle`` on a backend
    whose plant rests before t = 0 (a simulator: the valves shut and the piston stuck keep its
    state exactly, so the plant is not integrated; the pre-roll's samples are not logged)."""
    system = prepared.system
    ticks = int(round(system.sensors.settle_s / system.loop.period_s))
    if ticks > 0 and BackendBase.member(prepared.backend, "settles_at_rest"):
        prepared.chain.settle(prepared.backend.read, ticks)


def execute(
    prepared: Prepared,
    out: Path | None = None,
    realtime: bool = False,
    plots: bool = True,
    on_progress: Callable[[int], None] | None = None,
    monitor: Callable[..., Any] | None = None,
    on_warning: Callable[[str], None] | None = None,
    overwrite: bool = False,
    tick_log: bool = True,
) -> RunOutcome:
    """Run a prepared setup and write its run folder (profile, tick log, metrics, plots).

    ``realtime`` paces the loop at the profile's rate (the backend's hardware clock when it has
    one, else sleep-then-spin on perf_counter). ``monitor(recorder, budget, n_ticks)`` may return a
    context manager that watches the run from another thread (the live view).

    The run folder is claimed first (exclusively: a second writer is refused), the tick log streams
    to it and the metrics are computed as it streams, so memory does not grow with the run's length.
    """
    system = prepared.system
    loop = system.loop
    period = loop.period_s
    folder = Path(out) if out is not None else default_folder(prepared)
    n_ticks, budget, limits = loop_setup(prepared)
    if n_ticks < 1:
        raise ProfileError("--duration", "", f"{prepared.duration_s:g} s is less than one tick; a run needs at least one tick")
    backend = prepared.backend
    missed_policy = MissedTicks(loop.missed_ticks.policy, loop.missed_ticks.max_rate, loop.missed_ticks.max_consecutive,
                                loop.missed_ticks.max_gap_s)
    stats = LoopStats()
    prepared.controller.reset()
    prepared.chain.reset()
    clock: Clock
    if realtime:
        clock = BackendClock(backend) if backend.realtime_clock else RealTimeClock()
    else:
        clock = VirtualClock()
    granted = None
    fallback = BackendBase.member(backend, "fallback_reason")
    if fallback and on_warning is not None:
        on_warning(f"backend {system.backend.name}: software timing, since {fallback}")
    created = not folder.exists()
    claimed = runfolder.claim(folder, "--out", overwrite)
    try:
        try:
            # The backend opens before anything is written: a board that is not there leaves no run behind.
            backend.open()
        except BaseException:
            claimed.release()
            if created:
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise
        settle(prepared)
        from pneumo_cli import fast  # the compiled twin when every plugin has one (pneumo_cli/fast)

        recorder = None
        running = RunningMetrics(COLUMNS, prepared.trajectory.rise_end_s)
        try:
            runfolder.write_text(folder / runfolder.PROFILE, loader.to_yaml(prepared.resolved))
            twin, plain_reason = (None, "paced run") if realtime or monitor is not None else fast.plan(prepared, n_ticks, limits)
            if twin is not None:
                with sigterm_raises():
                    result = fast.run(prepared, twin, folder / runfolder.LOG if tick_log else None, budget, limits,
                                      on_progress)
                recorder = result.recorder
            else:
                recorder = Recorder(folder / runfolder.LOG if tick_log else None,
                                    flush_every=max(1, int(round(loop.flush_interval_s / period))), on_chunk=running)
                watcher = monitor(recorder, budget, n_ticks, stats) if monitor is not None else contextlib.nullcontext()
                # The watcher's thread starts first, so it does not inherit the loop's real-time policy.
                with watcher, (_realtime_process() if realtime else sigterm_raises()), \
                        (realtime_policy(loop.realtime) if realtime else contextlib.nullcontext()) as granted:
                    if granted is not None and on_warning is not None:
                        for refusal in granted.refusals:
                            on_warning(refusal)
                    result = run_loop(
                        backend, prepared.chain, prepared.controller, prepared.trajectory, recorder,
                        period, n_ticks, budget, limits, clock, on_progress=on_progress, on_warning=on_warning,
                        missed_policy=missed_policy, stats=stats, flush_every_s=loop.flush_interval_s,
                    )
                result.extra["path"], result.extra["plain_reason"] = "python", plain_reason
        finally:
            if recorder is not None:
                recorder.close()
            with warnings.catch_warnings(record=True) as caught:  # a backend's close problems: one line each
                warnings.simplefilter("always")
                backend.close()
            for caught_warning in caught:
                (on_warning or warnings.warn)(str(caught_warning.message))
        # SIGTERM while the folder is being written ends the command like Ctrl-C: every file either
        # whole or absent (no temporary left), a message, exit 143.
        with sigterm_raises():
            # A short run is still whole in memory: its metrics are exact. A long one's come from the
            # streaming accumulators (timing quantiles then to within 0.23 %, see RunningMetrics).
            log = recorder.as_arrays() if recorder.in_memory else None
            running = getattr(recorder, "running", running)  # a streamed compiled run gathered its own
            metrics = summarize(prepared, result, log, None if log is not None else running)
            metrics["clock"] = "virtual" if not realtime else ("hardware" if isinstance(clock, BackendClock) else "software")
            metrics["backend"] = BackendBase.member(backend, "run_info") or {"name": system.backend.name}
            metrics["realtime_policy"] = granted.as_dict() if granted is not None else None
            if recorder.error is not None:
                metrics["log_error"] = f"{folder / runfolder.LOG}: {recorder.error.strerror or recorder.error} after {recorder.written} ticks"
            try:
                runfolder.write_text(folder / runfolder.METRICS, runfolder.strict_json(metrics) + "\n")
            except runfolder.RunFolderError as exc:
                if recorder.error is None:
                    raise
                metrics["metrics_error"] = str(exc)
            if recorder.error is not None:
                # A full disk is a safe stop (the loop stopped at the failed flush): the outcome goes
                # back with its metrics, for the command to print; no log.mat or plots to fill it further.
                if result.stop_reason is None:
                    result.stop_reason = metrics["log_error"]
                if "metrics_error" in metrics:
                    result.stop_reason += f"; {metrics['metrics_error']}"
                return RunOutcome(folder, metrics, result, prepared)
            from pneumo_cli import svgplot

            if tick_log:
                _write_mat(folder, recorder, result)
            if plots and result.ticks > 1:
                if log is None:
                    log = read_decimated(folder / runfolder.LOG)
                open_loop = prepared.choice.name == OPEN_LOOP
                title = f"{system.name} · {prepared.choice.name}" + ("" if open_loop else f" · {prepared.trajectory_profile.name}")
                svgplot.write_overview(log, folder / runfolder.OVERVIEW, title=title, reference=not open_loop)
    finally:
        claimed.release()
    return RunOutcome(folder, metrics, result, prepared)


def _write_mat(folder: Path, recorder: Recorder, result: LoopResult) -> None:
    """``log.mat`` beside ``log.csv``, with the numbers the CSV holds: read back from it, or, after
    a compiled run whose whole table is in memory, converted as the CSV's text reads back
    (``csvformat.as_logged``, bit for bit) without parsing the file."""
    from pneumo_cli import export

    streamed = getattr(recorder, "write_mat", None)
    if streamed is not None:  # a long compiled run gathered log.mat's columns as it went
        streamed(folder / runfolder.MAT)
        return
    table = getattr(recorder, "table", None) if result.extra.get("path") == "compiled" else None
    if table is None:
        export.write_mat_from_csv(folder / runfolder.MAT, folder / runfolder.LOG)
        return
    from pneumo_cli.fast.csvformat import as_logged

    export.write_mat_columns(folder / runfolder.MAT, dict(zip(COLUMNS, as_logged(table))))


def _limits(system: SystemProfile, backend: Backend) -> Limits:
    """The loop's safety limits from the profile: the optional stroke margin and pressure limit,
    each valve's voltage range, and the always-on sensor plausibility bounds."""
    loop = system.loop
    stroke = system.cylinder.stroke_m
    plausible = loop.plausibility
    vacuum = 0.0
    rail = BackendBase.member(backend, "input_range_V")
    u1max, u2max, u3max, u4max = (valve.max_voltage_V for valve in system.valves.as_list)
    return Limits(
        y_min=loop.stroke_margin_m if loop.stroke_margin_m > 0 else -math.inf,
        y_max=stroke - loop.stroke_margin_m if loop.stroke_margin_m > 0 else math.inf,
        pressure_max=loop.pressure_limit_Pa or math.inf,
        umax=min(v.max_voltage_V for v in system.valves.as_list),
        umax_each=(u1max, u2max, u3max, u4max),
        plausible_y=(-plausible.position_tolerance_m, stroke + plausible.position_tolerance_m),
        plausible_p=(vacuum - plausible.vacuum_tolerance_Pa, system.gas.supply_pressure_Pa + plausible.pressure_tolerance_Pa),
        rail_V=rail * (1.0 - 1e-6) if rail else math.inf,
        rail_ticks=plausible.rail_ticks,
    )


def summarize(prepared: Prepared, result: LoopResult, log: dict | None = None, running: RunningMetrics | None = None) -> dict:
    """The run's metrics, from the whole log in memory or from the metrics streamed with it."""
    trajectory = prepared.trajectory
    if prepared.choice.name == OPEN_LOOP:
        tracking = no_tracking()
    elif running is not None:
        tracking = running.tracking(trajectory.ends_at_rest)
    elif log is not None:
        tracking = tracking_metrics(log, trajectory.rise_end_s, trajectory.ends_at_rest)
    else:
        raise ValueError("summarize: needs the log in memory or the metrics streamed with it")
    if running is not None:
        timing = running.timing()
    elif log is not None:
        timing = timing_metrics(log)
    else:
        raise ValueError("summarize: needs the log in memory or the metrics streamed with it")
    metrics = {
        **tracking,
        "ticks": result.ticks,
        "overruns": result.overruns,
        **timing,
        "missed_ticks": result.missed_ticks,
        "worst_lateness_us": result.worst_late_s * 1e6,
        "longest_missed_run": result.longest_miss_run,
        # the longest time between two control updates: a period plus the worst lateness
        "longest_gap_ms": (prepared.system.loop.period_s + result.worst_late_s) * 1e3,
        "realtime_limit": result.realtime_limit,
        "overrun_rate": (result.overruns + result.missed_ticks) / max(1, result.ticks + result.missed_ticks),
        "safe_state": None if result.safe_at_tick is None else {
            "tick": result.safe_at_tick, "mode": prepared.system.loop.safe_state,
        },
        "budget_us": result.budget_s * 1e6,
        "loop_wall_s": result.wall_s,
        "stop_reason": result.stop_reason,
        "interrupted": result.interrupted,
        "realtime": prepared.resolved["run"]["realtime"],
        "profile": prepared.system.name,
        "controller": prepared.choice.name,
        "gain_set": prepared.choice.gain_set,
        "trajectory": prepared.trajectory_profile.name,
        "sensors": prepared.system.sensors.mode,
        "valve_model": prepared.system.valves.model,
        "duration_s": prepared.duration_s,
        "path": result.extra.get("path", "python"),  # "compiled": the numba twin ran (pneumo_cli/fast)
    }
    if metrics["path"] == "compiled":  # a kernel without a cycle counter times no tick: none rather than NaN
        for key in ("timing_us", "read_us", "write_us"):
            if math.isnan(metrics[key]["median"]):
                metrics[key] = {"median": None, "p99": None, "max": None}
    else:
        metrics["plain_reason"] = result.extra.get("plain_reason")
    return metrics


def simulate(request: RunRequest, on_progress: Callable[[int], None] | None = None) -> RunOutcome:
    """``pneumo sim`` as a function: prepare, then run on a virtual clock."""
    prepared = prepare(request)
    return execute(prepared, request.out, realtime=request.realtime, plots=request.plots, on_progress=on_progress,
                   overwrite=request.overwrite, tick_log=request.tick_log)
