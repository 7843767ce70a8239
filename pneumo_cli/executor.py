"""The fixed-step loop shared by ``pneumo sim`` and ``pneumo run``.

One tick: read → estimate → control → clamp and guard → write → record, with the compute time
(estimate + control) checked against the budget. The clock is injected: a virtual clock runs as
fast as possible, a real-time clock paces ticks on ``next_tick += period``, and a backend clock
waits for a DAQ's hardware sample clock. On both paced clocks a late tick counts its missed cycles
and skips ahead, so lateness never turns into drift, and the missed-tick and overrun policies
apply; a virtual clock only reports the budget. Sensor plausibility is checked on every tick.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Protocol

from pneumo_cli.interfaces import Backend, BackendBase, Controller, Trajectory, ValveCommand
from pneumo_cli.recorder import NAN, LogWriteError, Recorder

if TYPE_CHECKING:  # annotations only: the loop does not depend on how estimates are made
    from pneumo_cli.signals import SensorChain

Timer = Callable[[], float]


class Clock(Protocol):
    """What paces the loop: ``wait(k, period)`` returns once tick ``k`` is due, with its lateness
    in seconds. ``realtime`` True: ticks follow the wall clock (the real-time policies apply)."""

    realtime: bool

    def start(self) -> None: ...

    def wait(self, k: int, period: float) -> float: ...


class VirtualClock:
    """Simulated time: never waits, never late."""

    realtime = False

    def start(self) -> None:
        pass

    def wait(self, k: int, period: float) -> float:
        return 0.0


class BackendClock:
    """The backend paces the loop: a DAQ's hardware sample clock. ``wait`` blocks in the backend's
    ``wait_for_sample_clock`` (which returns how many clock edges passed unseen) and reports those
    missed edges as lateness, so the loop counts and skips them as under the software clock. The
    edge that ended a late wait is already here: the tick it belongs to runs without waiting again."""

    realtime = True

    def __init__(self, backend: Backend | None = None):
        self.wait_edge: Callable[[], int] | None = (
            None if backend is None else BackendBase.member(backend, "wait_for_sample_clock"))
        self.ready_tick = -1

    def start(self) -> None:
        self.ready_tick = -1

    def wait(self, k: int, period: float) -> float:
        if k == self.ready_tick or self.wait_edge is None:
            return 0.0
        missed = self.wait_edge()
        if missed:
            self.ready_tick = k + missed
            return missed * period
        return 0.0


class Terminated(BaseException):
    """Raised in the loop's thread by the SIGTERM handler of ``pneumo run``."""


class RealTimeClock:
    """Sleep until shortly before the tick, then spin on ``perf_counter`` (the spin absorbs the
    sleep's jitter). ``wait`` returns the lateness of tick ``k`` in seconds."""

    realtime = True

    def __init__(self, timer: Timer = time.perf_counter, sleep: Callable[[float], None] = time.sleep, spin_s: float = 0.0005):
        self.timer = timer
        self.sleep = sleep
        self.spin = spin_s
        self.origin = 0.0

    def start(self) -> None:
        self.origin = self.timer()

    def wait(self, k: int, period: float) -> float:
        target = self.origin + k * period
        now = self.timer()
        remaining = target - now
        if remaining > self.spin:
            self.sleep(remaining - self.spin)
        while self.timer() < target:
            pass
        return self.timer() - target


@dataclass
class Budget:
    """Per-tick compute budget and the overrun policy (warn, or abort after N in a row)."""

    limit_s: float
    policy: str = "warn"
    max_consecutive: int = 10
    overruns: int = 0
    consecutive: int = 0
    worst_streak: int = 0

    def check(self, compute_s: float) -> bool:
        """True when the policy says stop."""
        if compute_s <= self.limit_s:
            self.consecutive = 0
            return False
        self.overruns += 1
        self.consecutive += 1
        if self.consecutive > self.worst_streak:
            self.worst_streak = self.consecutive
        return self.policy == "abort" and self.consecutive >= self.max_consecutive


@dataclass
class Limits:
    """Safety limits checked every tick. The stroke and pressure limits are the profile's optional
    ones; the plausibility bounds are always on (a reading no sensor on a sound plant can give:
    a position outside the physical stroke, a pressure below vacuum or far above supply, an input
    pinned at the ADC rail for ``rail_ticks`` ticks in a row)."""

    y_min: float = -math.inf
    y_max: float = math.inf
    pressure_max: float = math.inf
    umax: float = 5.0
    umax_each: tuple[float, float, float, float] | None = None
    plausible_y: tuple[float, float] = (-math.inf, math.inf)
    plausible_p: tuple[float, float] = (-math.inf, math.inf)
    rail_V: float = math.inf
    rail_ticks: int = 5


@dataclass
class MissedTicks:
    """The missed-tick policy of a paced run: ``abort`` stops (safe state) once a run of
    ``max_consecutive`` misses happens, the run can no longer end under ``max_rate`` (missed /
    scheduled ticks) or a gap between two control updates exceeds ``max_gap_s``; ``warn`` keeps
    going. Either way a run over its limits exits non-zero."""

    policy: str = "abort"
    max_rate: float = 0.01
    max_consecutive: int = 50
    max_gap_s: float = 0.02

    def gap_broken(self, gap_s: float) -> str | None:
        if gap_s > self.max_gap_s:
            return f"a {gap_s * 1e3:.1f} ms gap with no control update (limit {self.max_gap_s * 1e3:g} ms, loop.missed_ticks.max_gap)"
        return None

    def broken(self, missed: int, longest_run: int, scheduled: int) -> str | None:
        """Why the run broke its limits, or None."""
        if longest_run >= self.max_consecutive:
            return f"{longest_run} consecutive missed ticks (limit {self.max_consecutive})"
        if missed > self.max_rate * scheduled:
            return (f"missed {missed} of {scheduled} ticks ({100 * missed / max(1, scheduled):.2f} %, "
                    f"limit {100 * self.max_rate:g} %)")
        return None


class LoopStats:
    """Counters the loop updates as it runs, for the live panel and the status line."""

    __slots__ = ("missed", "worst_late_s", "longest_miss_run", "k")

    def __init__(self):
        self.missed = 0
        self.worst_late_s = 0.0
        self.longest_miss_run = 0
        self.k = 0


@dataclass
class LoopResult:
    ticks: int
    stop_reason: str | None
    overruns: int
    missed_ticks: int
    budget_s: float
    recorder: Recorder
    worst_overrun_streak: int = 0
    interrupted: str | None = None
    safe_at_tick: int | None = None
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)
    worst_late_s: float = 0.0
    longest_miss_run: int = 0
    realtime_limit: str | None = None  # the missed-tick or overrun limit the run broke, if any

    @property
    def completed(self) -> bool:
        return self.stop_reason is None


def run_loop(
    backend: Backend,
    chain: SensorChain,
    controller: Controller,
    trajectory: Trajectory,
    recorder: Recorder,
    period: float,
    n_ticks: int,
    budget: Budget,
    limits: Limits | None = None,
    clock: Clock | None = None,
    timer: Timer = time.perf_counter,
    on_progress: Callable[[int], None] | None = None,
    progress_every: int = 250,
    on_warning: Callable[[str], None] | None = None,
    warn_every_s: float = 1.0,
    missed_policy: MissedTicks | None = None,
    stats: LoopStats | None = None,
    flush_every_s: float | None = None,
) -> LoopResult:
    """Run ``n_ticks`` ticks. Any fault, Ctrl-C (KeyboardInterrupt) or SIGTERM (:class:`Terminated`)
    drives the backend to its safe state, keeps every tick recorded so far and returns with
    ``stop_reason`` set (and ``interrupted`` = "SIGINT" or "SIGTERM" for the two signals).

    On a paced clock, overruns and missed ticks under the ``warn`` policies go to ``on_warning``,
    at most once per ``warn_every_s`` of wall time; the ``abort`` policies stop the run. On a
    virtual clock the compute budget is only reported, never acted on, so that identical
    simulations give identical logs under any machine load. ``flush_every_s`` flushes the tick
    log by wall time (a crash then loses at most that much)."""
    clock = clock or VirtualClock()
    limits = limits or Limits()
    missed_policy = missed_policy or MissedTicks()
    stats = stats if stats is not None else LoopStats()
    paced = bool(clock.realtime)
    out = ValveCommand()
    u1max, u2max, u3max, u4max = limits.umax_each or (limits.umax,) * 4
    y_min, y_max, p_max = limits.y_min, limits.y_max, limits.pressure_max
    y_low, y_high = limits.plausible_y
    p_low, p_high = limits.plausible_p
    rail, rail_ticks = limits.rail_V, limits.rail_ticks
    pinned = 0
    isfinite = math.isfinite
    append = recorder.append
    flush = recorder.flush
    at = trajectory.at
    update = chain.update
    step = controller.step
    read = backend.read
    write = backend.write
    skip_ticks = BackendBase.member(backend, "skip")
    check = budget.check
    abort_on_miss = paced and missed_policy.policy == "abort"
    stop_reason: str | None = None
    realtime_limit: str | None = None
    gap_limit: str | None = None  # under warn: the first gap over max_gap, judged at the end
    missed = 0
    miss_run = 0
    k = 0
    ticks = 0
    interrupted = None
    last_warning = -math.inf
    last_miss_warning = -math.inf
    first_row = recorder.count  # the ticks of this run are the rows it adds (a signal between an
    # append and ``ticks += 1`` cannot make the count and the log disagree)
    clock.start()
    wall_start = time.perf_counter()
    last_flush = timer()
    try:
        while k < n_ticks:
            try:
                late = clock.wait(k, period)
            except Exception as exc:
                stop_reason = f"sample clock wait failed: {type(exc).__name__}: {exc}"
                break
            if late > stats.worst_late_s:
                stats.worst_late_s = late
            if late >= period:
                # Tick k's successors are already due: count them missed and skip ahead to the
                # next tick still in the future (ros2_control's policy), never drift.
                skipped = math.ceil(late / period - 1e-9)
                missed += min(skipped, n_ticks - k)
                miss_run += skipped
                if miss_run > stats.longest_miss_run:
                    stats.longest_miss_run = miss_run
                stats.missed = missed
                k += skipped
                skip_ticks(skipped)  # a simulator lets the world move on under the held command
                broken = missed_policy.gap_broken(late + period)  # the time since the last control update
                if broken is not None and gap_limit is None:
                    gap_limit = broken
                broken = broken or missed_policy.broken(missed, stats.longest_miss_run, n_ticks)
                if broken is not None and abort_on_miss:
                    realtime_limit = stop_reason = broken
                    break
                now = time.perf_counter()
                if on_warning is not None and now - last_miss_warning >= warn_every_s:
                    last_miss_warning = now
                    on_warning(f"missed ticks at t = {k * period:.3f} s: {skipped} now, {missed} so far "
                               f"(worst lateness {stats.worst_late_s * 1e3:.1f} ms)")
                continue
            miss_run = 0
            t = k * period
            t0 = timer()
            try:
                raw = read()
            except Exception as exc:
                stop_reason = f"backend read failed: {type(exc).__name__}: {exc}"
                break
            t1 = timer()
            try:
                est = update(raw)
            except Exception as exc:
                stop_reason = f"sensor chain failed: {type(exc).__name__}: {exc}"
                break
            ref = at(t)
            try:
                cmd = step(t, ref, est)
            except Exception as exc:
                stop_reason = f"controller raised {type(exc).__name__}: {exc}"
                _record(append, t, ref, est, raw, out, t1 - t0, timer() - t1, 0.0, late, nan_command=True)
                ticks += 1
                break
            u1, u2, u3, u4 = cmd.u1, cmd.u2, cmd.u3, cmd.u4
            y = est.y
            if not (isfinite(u1) and isfinite(u2) and isfinite(u3) and isfinite(u4)):
                stop_reason = "controller gave a non-finite valve command"
            elif not (isfinite(y) and isfinite(est.v) and isfinite(est.a) and isfinite(est.pa) and isfinite(est.pb)):
                stop_reason = "non-finite sensor estimate"
            elif y < y_low or y > y_high:
                stop_reason = (f"sensor fault: position {y * 1e3:.3f} mm is outside the physical stroke "
                               f"[{y_low * 1e3:.3f}, {y_high * 1e3:.3f}] mm (with its tolerance)")
            elif est.pa < p_low or est.pa > p_high or est.pb < p_low or est.pb > p_high:
                stop_reason = (f"sensor fault: chamber pressure {max(est.pa, est.pb) if est.pa > p_high or est.pb > p_high else min(est.pa, est.pb):.0f} Pa "
                               f"is outside the plausible [{p_low:.0f}, {p_high:.0f}] Pa")
            elif y < y_min or y > y_max:
                stop_reason = f"position {y * 1e3:.3f} mm outside the stroke limits [{y_min * 1e3:.3f}, {y_max * 1e3:.3f}] mm"
            elif est.pa > p_max or est.pb > p_max:
                stop_reason = f"chamber pressure above the limit {p_max:g} Pa"
            else:
                if -rail < raw.pa_V < rail and -rail < raw.pb_V < rail and -rail < raw.y_V < rail:
                    pinned = 0
                else:
                    pinned += 1
                    if pinned >= rail_ticks:
                        stop_reason = f"sensor fault: an input pinned at the ADC rail (±{rail:g} V) for {pinned} ticks"
            # Commands are always clamped to each valve's range.
            out.u1 = 0.0 if u1 < 0.0 else u1max if u1 > u1max else u1
            out.u2 = 0.0 if u2 < 0.0 else u2max if u2 > u2max else u2
            out.u3 = 0.0 if u3 < 0.0 else u3max if u3 > u3max else u3
            out.u4 = 0.0 if u4 < 0.0 else u4max if u4 > u4max else u4
            t2 = timer()
            if stop_reason is not None:
                _record(append, t, ref, est, raw, out, t1 - t0, t2 - t1, 0.0, late, nan_command=True)
                ticks += 1
                break
            try:
                write(out)
            except Exception as exc:
                stop_reason = f"backend write failed: {type(exc).__name__}: {exc}"
                _record(append, t, ref, est, raw, out, t1 - t0, t2 - t1, 0.0, late)
                ticks += 1
                break
            t3 = timer()
            truth = raw.truth  # the common path of _record, inlined: it runs every tick
            if truth is not None:
                append((t, ref.y, ref.v, ref.a, y, est.v, est.a, est.pa, est.pb, out.u1, out.u2, out.u3, out.u4,
                        truth.y, truth.v, truth.pa, truth.pb, raw.y_V, raw.pa_V, raw.pb_V,
                        (t1 - t0) * 1e6, (t2 - t1) * 1e6, (t3 - t2) * 1e6, late * 1e6))
            else:
                _record(append, t, ref, est, raw, out, t1 - t0, t2 - t1, t3 - t2, late)
            ticks += 1
            k += 1
            stats.k = k
            if check(t2 - t1) and paced:
                realtime_limit = stop_reason = (f"{budget.consecutive} consecutive overruns of the "
                                                f"{budget.limit_s * 1e6:.0f} us budget")
                break
            # On the virtual clock an overrun only says the compute would not fit the tick: the
            # summary counts them; a warning per event would mean nothing for a simulation.
            if paced and on_warning is not None and budget.consecutive and t3 - last_warning >= warn_every_s:
                last_warning = t3
                on_warning(f"overrun at t = {t:.3f} s: compute {(t2 - t1) * 1e6:.0f} us over the "
                           f"{budget.limit_s * 1e6:.0f} us budget ({budget.overruns} so far)")
            if flush_every_s is not None and t3 - last_flush >= flush_every_s:
                last_flush = t3
                flush()
            if on_progress is not None and k % progress_every == 0:
                on_progress(k)
    except KeyboardInterrupt:
        interrupted, stop_reason = "SIGINT", "interrupted (Ctrl-C)"
    except Terminated:
        interrupted, stop_reason = "SIGTERM", "terminated (SIGTERM)"
    except LogWriteError as exc:  # a full disk: the log cannot keep what the loop would do next
        stop_reason = str(exc)
    wall_s = time.perf_counter() - wall_start
    # On a paced run the safe state follows every end, a normal one too, while the loop's SIGTERM
    # handling is still in force: a signal before the backend's close cannot leave a driving command.
    if stop_reason is not None or paced:
        _safe(backend)
    if stop_reason is None and paced:  # a completed run judged on its whole schedule
        realtime_limit = gap_limit or missed_policy.broken(missed, stats.longest_miss_run, n_ticks)
    try:
        recorder.flush()
    except LogWriteError as exc:
        if stop_reason is None:
            stop_reason = str(exc)
            if not paced:
                _safe(backend)
    ticks = recorder.count - first_row
    safe_at_tick = ticks if stop_reason is not None else None
    stats.missed = missed
    return LoopResult(ticks, stop_reason, budget.overruns, missed, budget.limit_s, recorder, budget.worst_streak,
                      interrupted, safe_at_tick, wall_s, worst_late_s=stats.worst_late_s,
                      longest_miss_run=stats.longest_miss_run, realtime_limit=realtime_limit)


def _safe(backend) -> None:
    try:
        backend.safe()
    except Exception:  # the safe state is best effort once the backend itself has failed
        pass


def _record(append, t, ref, est, raw, out, read_s, compute_s, write_s, late_s, nan_command=False):
    truth = raw.truth
    if truth is not None:
        ty, tv, tpa, tpb = truth.y, truth.v, truth.pa, truth.pb
    else:
        ty = tv = tpa = tpb = NAN
    if nan_command:
        u1 = u2 = u3 = u4 = NAN
    else:
        u1, u2, u3, u4 = out.u1, out.u2, out.u3, out.u4
    append((
        t, ref.y, ref.v, ref.a,
        est.y, est.v, est.a, est.pa, est.pb,
        u1, u2, u3, u4,
        ty, tv, tpa, tpb,
        raw.y_V, raw.pa_V, raw.pb_V,
        read_s * 1e6, compute_s * 1e6, write_s * 1e6, late_s * 1e6,
    ))


@contextlib.contextmanager
def sigterm_raises():
    """While the block runs, SIGTERM raises :class:`Terminated` in the main thread, so that it ends
    a loop or a batch the way Ctrl-C does (safe state, workers ended, results kept) instead of the
    process vanishing. Elsewhere than in the main thread, signals cannot be caught: a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigterm(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
