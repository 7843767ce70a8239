"""Running a profile end to end: the library function behind ``pneumo sim`` and ``pneumo run``.

Everything that can fail on bad input (profiles, plugins, gains) is resolved before the run folder
is created, so a bad command leaves nothing half-written behind.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import gc
import json
import math
import signal
import sys
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pneumo_cli import build
from pneumo_cli.errors import PneumoError, ProfileError
from pneumo_cli.executor import (BackendClock, Budget, Limits, LoopResult, LoopStats, MissedTicks, RealTimeClock, Terminated,
                                 VirtualClock, run_loop)
from pneumo_cli.metrics import timing_metrics, tracking_metrics
from pneumo_cli.profiles import loader
from pneumo_cli.profiles.schema import SystemProfile, TrajectoryProfile
from pneumo_cli.realtime import realtime_policy
from pneumo_cli.recorder import Recorder
from pneumo_cli.signals import SensorChain

OPEN_LOOP = "open-loop"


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
    tick_log: bool = True  # False: no log.csv / log.mat (tuning and study runs that keep only metrics)


@dataclass
class Prepared:
    system: SystemProfile
    source: str
    trajectory_profile: TrajectoryProfile
    trajectory_source: str
    trajectory: Any
    choice: build.ControllerChoice
    controller: Any
    backend: Any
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
    if request.sensors:
        system_sets.append(("sensors.mode", request.sensors))
    if request.valve_model:
        system_sets.append(("valves.model", request.valve_model))
    if request.backend:
        system_sets.append(("backend.name", request.backend))
    system, source = loader.load_system(request.profile, system_sets)
    build.check_system(system, source)
    if not request.allow_hardware:
        backend_cls, _ = build.backend_settings(system, None, source)
        if getattr(backend_cls, "drives_hardware", False):
            raise ProfileError(source, "backend.name", f"{system.backend.name!r} drives hardware; pneumo sim runs "
                               f"simulators only: use pneumo run --backend {system.backend.name}")
    # A run folder's profile.yaml repeats that run: its controller, gains, trajectory and duration
    # are the defaults, each still overridable on the command line.
    previous = loader.run_settings(request.profile) or {}
    ctrl = request.ctrl or previous.get("controller") or (OPEN_LOOP if request.open_loop_default else system.controller)
    gain_overrides = dict(request.gain)
    if previous and ctrl == previous.get("controller") and not request.gains:
        gain_overrides = {**previous.get("gains", {}), **gain_overrides}
    gain_set = request.gains or (previous.get("gain_set") if ctrl == previous.get("controller") else None)
    choice = build.choose_controller(system, ctrl, gain_set, gain_overrides, None, source)
    traj_ref = request.traj or (request.profile if previous else system.trajectory)
    trajectory_profile, trajectory_source = loader.load_trajectory(traj_ref, trajectory_sets)
    trajectory = build.build_trajectory(trajectory_profile, trajectory_source)
    duration = request.duration if request.duration is not None else previous.get("duration", trajectory.duration_s)
    if not (duration > 0 and math.isfinite(duration)):
        raise ProfileError("--duration", "", f"must be a positive number of seconds, got {duration!r}")
    _check_reference_in_stroke(trajectory, duration, system, trajectory_source)
    controller = build.build_controller(system, choice, None, source)
    backend = build.build_backend(system, trajectory.at(0.0).y, None, source)
    if system.sensors.mode == "ideal" and not getattr(backend, "provides_truth", False):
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
    return Prepared(system, source, trajectory_profile, trajectory_source, trajectory, choice, controller, backend, chain, duration, resolved)


def _check_reference_in_stroke(trajectory, duration: float, system: SystemProfile, source: str) -> None:
    """The reference must stay within the stroke: a step or sine beyond an end stop is a profile error."""
    stroke = system.cylinder.stroke_m
    n = max(2, int(duration * 200))
    positions = [trajectory.at(duration * i / n).y for i in range(n + 1)]
    low, high = min(positions), max(positions)
    if low < 0.0 or high > stroke:
        worst = low if low < 0.0 else high
        raise ProfileError(
            source, "", f"the reference reaches {worst * 1e3:.3f} mm, outside the {stroke * 1e3:g} mm stroke of "
            f"{system.name} (positions are from the retracted end stop, 0 to {stroke * 1e3:g} mm)"
        )


def fresh_folder(root: Path, prefix: str = "", suffix: str = "") -> Path:
    """``root/<prefix><timestamp><suffix>``, numbered ``-2``, ``-3``… if that exists already."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = root / f"{prefix}{stamp}{suffix}"
    folder, n = base, 1
    while folder.exists():
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    return folder


def default_folder(prepared: Prepared, root: Path = Path("runs")) -> Path:
    return fresh_folder(root, suffix=f"-{prepared.system.name}-{prepared.choice.name}-{prepared.trajectory_profile.name}")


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
    n_ticks = int(round(prepared.duration_s / period))
    budget = Budget(loop.budget_fraction * period, loop.overrun.policy, loop.overrun.max_consecutive)
    return n_ticks, budget, _limits(prepared.system, prepared.backend)


def execute(
    prepared: Prepared,
    out: Path | None = None,
    realtime: bool = False,
    plots: bool = True,
    on_progress: Callable[[int], None] | None = None,
    monitor: Callable[..., Any] | None = None,
    on_warning: Callable[[str], None] | None = None,
    tick_log: bool = True,
) -> RunOutcome:
    """Run a prepared setup and write its run folder (profile, tick log, metrics, plots).

    ``realtime`` paces the loop at the profile's rate (the backend's hardware clock when it has
    one, else sleep-then-spin on perf_counter). ``monitor(recorder, budget, n_ticks)`` may return a
    context manager that watches the run from another thread (the live view).
    """
    system = prepared.system
    loop = system.loop
    period = loop.period_s
    folder = Path(out) if out is not None else default_folder(prepared)
    n_ticks, budget, limits = loop_setup(prepared)
    backend = prepared.backend
    missed_policy = MissedTicks(loop.missed_ticks.policy, loop.missed_ticks.max_rate, loop.missed_ticks.max_consecutive)
    stats = LoopStats()
    prepared.controller.reset()
    prepared.chain.reset()
    if realtime:
        clock = BackendClock(backend) if getattr(backend, "realtime_clock", False) else RealTimeClock()
    else:
        clock = VirtualClock()
    granted = None
    fallback = getattr(backend, "fallback_reason", None)
    if fallback and on_warning is not None:
        on_warning(f"backend {system.backend.name}: software timing, since {fallback}")
    # The backend opens first: a board that is not there leaves no run folder behind.
    backend.open()
    from pneumo_cli import fast  # the compiled twin when every plugin has one (pneumo_cli/fast)

    twin, plain_reason = (None, "paced run") if realtime or monitor is not None else fast.plan(prepared, n_ticks, limits)
    recorder = None
    try:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise PneumoError(f"--out {folder}: cannot create the run folder: {exc.strerror or exc}") from None
        (folder / "profile.yaml").write_text(loader.to_yaml(prepared.resolved), encoding="utf-8")
        if twin is not None:
            result = fast.run(prepared, twin, folder / "log.csv" if tick_log else None, budget, limits, on_progress)
            recorder = result.recorder
        else:
            log_path = folder / "log.csv" if tick_log else None
            recorder = Recorder(log_path, flush_every=max(1, int(round(loop.flush_interval_s / period))))
            watcher = monitor(recorder, budget, n_ticks, stats) if monitor is not None else contextlib.nullcontext()
            # The watcher's thread starts first, so it does not inherit the loop's real-time policy.
            with watcher, (_realtime_process() if realtime else contextlib.nullcontext()), \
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
    log = recorder.as_arrays()
    metrics = summarize(prepared, result, log)
    metrics["clock"] = "virtual" if not realtime else ("hardware" if isinstance(clock, BackendClock) else "software")
    metrics["backend"] = getattr(backend, "run_info", None) or {"name": system.backend.name}
    metrics["realtime_policy"] = granted.as_dict() if granted is not None else None
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    from pneumo_cli import export

    if tick_log:
        export.write_mat(folder / "log.mat", log)
    if plots and result.ticks > 1:
        from pneumo_cli import plots as plotting

        open_loop = prepared.choice.name == OPEN_LOOP
        title = f"{system.name} · {prepared.choice.name}" + ("" if open_loop else f" · {prepared.trajectory_profile.name}")
        plotting.plot_run(log, folder, title=title, reference=not open_loop)
    return RunOutcome(folder, metrics, result, prepared)


def _limits(system: SystemProfile, backend) -> Limits:
    """The loop's safety limits from the profile: the optional stroke margin and pressure limit,
    each valve's voltage range, and the always-on sensor plausibility bounds."""
    loop = system.loop
    stroke = system.cylinder.stroke_m
    plausible = loop.plausibility
    vacuum = 0.0
    rail = getattr(backend, "input_range_V", None)
    return Limits(
        y_min=loop.stroke_margin_m if loop.stroke_margin_m > 0 else -math.inf,
        y_max=stroke - loop.stroke_margin_m if loop.stroke_margin_m > 0 else math.inf,
        pressure_max=loop.pressure_limit_Pa or math.inf,
        umax=min(v.max_voltage_V for v in system.valves.as_list),
        umax_each=tuple(v.max_voltage_V for v in system.valves.as_list),
        plausible_y=(-plausible.position_tolerance_m, stroke + plausible.position_tolerance_m),
        plausible_p=(vacuum - plausible.vacuum_tolerance_Pa, system.gas.supply_pressure_Pa + plausible.pressure_tolerance_Pa),
        rail_V=rail * (1.0 - 1e-6) if rail else math.inf,
        rail_ticks=plausible.rail_ticks,
    )


def summarize(prepared: Prepared, result: LoopResult, log: dict) -> dict:
    trajectory = prepared.trajectory
    if prepared.choice.name == OPEN_LOOP:
        tracking = {"rmse_mm": None, "max_error_mm": None, "sse_mm": None}
    else:
        tracking = tracking_metrics(log, trajectory.rise_end_s, trajectory.ends_at_rest)
    metrics = {
        **tracking,
        "ticks": result.ticks,
        "overruns": result.overruns,
        **timing_metrics(log),
        "missed_ticks": result.missed_ticks,
        "worst_lateness_us": result.worst_late_s * 1e6,
        "longest_missed_run": result.longest_miss_run,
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
    if metrics["path"] == "compiled":  # no per-tick timing inside the kernel: none rather than NaN
        for key in ("timing_us", "read_us", "write_us"):
            metrics[key] = {"median": None, "p99": None, "max": None}
    else:
        metrics["plain_reason"] = result.extra.get("plain_reason")
    return metrics


def simulate(request: RunRequest, on_progress: Callable[[int], None] | None = None) -> RunOutcome:
    """``pneumo sim`` as a function: prepare, then run on a virtual clock."""
    prepared = prepare(request)
    return execute(prepared, request.out, realtime=request.realtime, plots=request.plots, on_progress=on_progress,
                   tick_log=request.tick_log)
