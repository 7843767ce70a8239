"""The compiled fast path: the closed loop of a simulated run in one numba kernel.

:func:`plan` gives the twin of a prepared run when every plugin of it has one (else ``None`` and
the reason), :func:`run` runs it and returns the same :class:`~pneumo_cli.executor.LoopResult` the
plain executor does. numba is optional: without it (or with ``PNEUMO_FAST=0``) every run takes
the plain Python path. The kernel is compiled once per machine and cached; a read-only install
caches under the user's cache folder instead of the package's.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, cast

if TYPE_CHECKING:
    from pneumo_cli.recorder import Recorder

CHUNK_TICKS = 1000  # ticks per kernel call: Ctrl-C and progress are seen between calls
#: Loading the compiled kernel into a new process costs ~0.5 s (numba's import and cache); the
#: plain loop runs ~20 simulated s per wall s. So a short run in a fresh process stays plain
#: unless told otherwise (PNEUMO_FAST=always), and the third simulation of a process loads it.
COLD_MIN_TICKS = 15000
COLD_PLAIN_RUNS = 2

_kernel = None
_cold_declined = 0


@functools.lru_cache(maxsize=1)
def _numba_installed() -> bool:
    return importlib.util.find_spec("numba") is not None


def _setting() -> str:
    return os.environ.get("PNEUMO_FAST", "auto").strip().lower()


def disabled_reason() -> str | None:
    """Why the fast path is off on this machine (None when it is on)."""
    if _setting() in ("0", "off", "no", "false"):
        return "PNEUMO_FAST=0"
    if not _numba_installed():
        return "numba is not installed (pip install 'pneumo[fast]')"
    return None


def _cache_dir() -> Path | None:
    """Where numba keeps the compiled kernel: next to this file when that folder is writable,
    else (a read-only install) under the user's cache folder, via NUMBA_CACHE_DIR."""
    here = Path(__file__).parent
    if "NUMBA_CACHE_DIR" in os.environ:
        return Path(os.environ["NUMBA_CACHE_DIR"])
    pycache = here / "__pycache__"
    try:
        pycache.mkdir(exist_ok=True)
        probe = pycache / ".pneumo-write-test"
        probe.write_text("")
        probe.unlink()
        return pycache
    except OSError:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        folder = base / "pneumo" / "numba"
        folder.mkdir(parents=True, exist_ok=True)
        os.environ["NUMBA_CACHE_DIR"] = str(folder)  # numba reads it when first imported
        return folder


def _cached(folder: Path | None) -> bool:
    return folder is not None and any(folder.rglob("kernel.run_ticks-*.nbi"))


def load_kernel(notice: Callable[[str], None] | None = None):
    """The compiled kernel module; compiles (with a one-line notice) the first time on a machine."""
    global _kernel
    if _kernel is not None:
        return _kernel
    folder = _cache_dir()
    fresh = not _cached(folder)
    if fresh:
        # "warning:" like the CLI's other one-line notes on stderr (scripts read the one "error:" line)
        (notice or _stderr)("warning: compiling the fast simulation kernel (once per machine, takes a few seconds)…")
    import pneumo_cli.fast.kernel as module
    from pneumo_cli.fast import csvformat

    global _tick_clock
    module.warm_up()
    csvformat.warm_up()
    _tick_clock = TickClock(module.read_cycles)
    _kernel = module
    return module


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def plan(prepared, n_ticks: int, limits):
    """(twin, None) when the run can take the compiled path, else (None, why not)."""
    global _cold_declined
    reason = disabled_reason()
    if reason is not None:
        return None, reason
    if _kernel is None and _setting() != "always" and n_ticks < COLD_MIN_TICKS and _cold_declined < COLD_PLAIN_RUNS:
        _cold_declined += 1
        return None, "a short run in a fresh process: loading the compiled kernel costs more than it saves"
    from pneumo_cli.fast.twin import NoTwin, build

    try:
        return build(prepared, n_ticks, limits), None
    except NoTwin as exc:
        return None, str(exc)
    except (AttributeError, TypeError, KeyError) as exc:  # a built-in plugin changed shape: stay correct, go plain
        return None, f"twin extraction failed: {type(exc).__name__}: {exc}"


def stop_message(code: int, row, limits, pinned: int = 0) -> str | None:
    """The executor's stop reason for a kernel stop code (the same words, the same numbers)."""
    from pneumo_cli.fast import layout as L

    if code == L.RUNNING:
        return None
    if code == L.STOP_COMMAND:
        return "controller gave a non-finite valve command"
    if code == L.STOP_STEP_RAISED:  # numba keeps no message: PNEUMO_FAST=0 runs the Python step and shows it
        return "controller raised an exception in its compiled fast_step"
    if code == L.STOP_ESTIMATE:
        return "non-finite sensor estimate"
    if code == L.STOP_IMPLAUSIBLE_Y:
        y = float(row[4])
        low, high = limits.plausible_y
        return (f"sensor fault: position {y * 1e3:.3f} mm is outside the physical stroke "
                f"[{low * 1e3:.3f}, {high * 1e3:.3f}] mm (with its tolerance)")
    if code == L.STOP_IMPLAUSIBLE_P:
        pa, pb = float(row[7]), float(row[8])
        low, high = limits.plausible_p
        worst = max(pa, pb) if pa > high or pb > high else min(pa, pb)
        return f"sensor fault: chamber pressure {worst:.0f} Pa is outside the plausible [{low:.0f}, {high:.0f}] Pa"
    if code == L.STOP_RAIL:
        return f"sensor fault: an input pinned at the ADC rail (±{limits.rail_V:g} V) for {pinned} ticks"
    if code == L.STOP_POSITION:
        y = float(row[4])
        return (f"position {y * 1e3:.3f} mm outside the stroke limits [{limits.y_min * 1e3:.3f}, "
                f"{limits.y_max * 1e3:.3f}] mm")
    return f"chamber pressure above the limit {limits.pressure_max:g} Pa"


class TickClock:
    """Cycle counts to microseconds: the counter against ``time.perf_counter_ns`` from the moment
    the kernel loaded to now, so the rate is known better the longer the process runs (after 1 s,
    to about 1e-6)."""

    def __init__(self, read_cycles: Callable[[], int]):
        self._read = read_cycles
        self._base = (time.perf_counter_ns(), read_cycles())

    @property
    def available(self) -> bool:
        return self._read() != 0 and _constant_rate_counter()

    def us_per_cycle(self) -> float:
        ns, cycles = time.perf_counter_ns(), self._read()
        elapsed = cycles - self._base[1]
        return (ns - self._base[0]) / elapsed / 1e3 if elapsed > 0 else math.nan


@functools.lru_cache(maxsize=1)
def _constant_rate_counter() -> bool:
    """False where Linux says the time-stamp counter's rate follows the CPU's clock (no
    ``constant_tsc``): its counts would not be time. Elsewhere the rate measured is trusted."""
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return True
    return "flags" not in cpuinfo or "constant_tsc" in cpuinfo


_tick_clock: TickClock | None = None


def kernel_times_ticks() -> bool:
    """Whether the loaded kernel times each tick (a cycle counter on this CPU, see :class:`TickClock`)."""
    return _tick_clock is not None and _tick_clock.available


@contextlib.contextmanager
def signals_held(reraise: bool = True) -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block is done, then act as their handlers say (raise
    KeyboardInterrupt or :class:`~pneumo_cli.executor.Terminated`); ``reraise=False`` drops them
    (a stop already under way). What the block writes is then written whole or not at all. Only
    the main thread receives Python signals, so elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous: dict[int, Any] = {number: signal.signal(number, lambda received, frame: caught.append(received))
                for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
    if caught and reraise:
        handler = previous[caught[0]]
        if callable(handler):
            handler(caught[0], None)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(caught[0])


def run(prepared, twin, log_path: Path | None, budget, limits, on_progress=None, progress_every: int = 250,
        notice: Callable[[str], None] | None = None):
    """Run the twin in chunks of :data:`CHUNK_TICKS` and write the tick log (CSV, the recorder's
    format) as it goes: the kernel computes chunk i+1 in a helper thread (it releases the GIL)
    while this thread writes chunk i. Ctrl-C or SIGTERM between chunks stops like the plain loop
    does: the safe state, and every tick computed so far kept and logged, the log holding exactly
    the ticks the result reports (the bookkeeping of a chunk holds signals off until it is done).

    Each tick is timed in the kernel with the CPU's cycle counter (see :class:`TickClock`), its
    compute time checked against the budget as the plain loop does on a virtual clock: reported,
    never acted on. Without a cycle counter the timing rows stay NaN and the budget is judged
    per chunk from its mean time per tick.

    A run longer than :data:`~pneumo_cli.recorder.KEEP_TICKS` with a log file streams: memory
    stays at the chunks under way (see :mod:`pneumo_cli.fast.logfile`); its recorder is then a
    :class:`~pneumo_cli.fast.logfile.StreamedLog`, with the metrics gathered and ``log.mat``'s
    columns ready."""
    import concurrent.futures

    from pneumo_cli.executor import LoopResult, Terminated
    from pneumo_cli.fast import layout as L
    from pneumo_cli.fast.logfile import ArrayLog, CsvWriter, LogTable, StreamedLog, StreamedRun, streams
    from pneumo_cli.fast.twin import write_back

    writer = CsvWriter(log_path) if log_path is not None else None  # before the kernel loads, which may take seconds
    k = load_kernel(notice)
    clock = _tick_clock if kernel_times_ticks() else None
    n = twin.n_ticks
    # One row per column of the tick log. A long run with a log file streams: the pages of the
    # ticks written go back to the system, and the metrics and log.mat are gathered as it goes.
    table = LogTable(n, streams(log_path, n))
    log = table.array
    gathered = StreamedRun(log_path.parent, prepared.trajectory.rise_end_s) if table.streamed and log_path else None
    done = 0  # ticks the kernel has computed
    settled = 0  # ... whose timing is in microseconds and checked against the budget
    code = 0
    interrupted = None
    stop_reason = None
    limit_us = budget.limit_s * 1e6

    def chunk(start):
        began = time.perf_counter()
        ticks, code = k.run_ticks(twin.config, twin.kinds, twin.valves, twin.sos, twin.zi, twin.filter_state,
                                  twin.noise, twin.state, twin.held, log, start, min(n, start + CHUNK_TICKS),
                                  twin.controller, clock is not None)
        return ticks, code, time.perf_counter() - began

    def settle(end: int, seconds: float, stopped: bool) -> None:
        """Ticks ``settled`` to ``end``: cycles to microseconds, and the budget of each tick but a
        stop tick (the plain loop does not check the tick it stops on)."""
        nonlocal settled
        if clock is not None:
            log[20:23, settled:end] *= clock.us_per_cycle()
            budget.overruns, budget.consecutive, budget.worst_streak = k.count_overruns(
                log[21], settled, end - 1 if stopped else end, limit_us, budget.overruns, budget.consecutive,
                budget.worst_streak)
        else:
            ticks = end - settled
            if ticks and seconds / ticks > budget.limit_s:  # the mean per tick, plant included: over-counts
                budget.overruns += ticks
                budget.consecutive += ticks
                budget.worst_streak = max(budget.worst_streak, budget.consecutive)
            else:
                budget.consecutive = 0
        settled = end

    def consume(start: int, end: int) -> None:
        """Ticks ``start`` to ``end``, settled, to log.csv (and, streaming, to what the end of
        the run needs of them); then their memory goes."""
        if writer is not None:
            writer.write(log, start, end)
        if gathered is not None:
            gathered.add(log, start, end)
        table.release(end)

    wall_start = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="pneumo-kernel") as pool:
        running = pool.submit(chunk, 0) if n else None
        try:
            while running is not None:
                ticks, code, seconds = running.result()  # a signal lands here (or in on_progress)
                with signals_held():
                    running = None
                    previous, done = done, done + ticks
                    settle(done, seconds, code != 0)
                if on_progress is not None:
                    for tick in range((previous // progress_every + 1) * progress_every, done + 1, progress_every):
                        if code == 0 or tick < done:
                            on_progress(tick)
                with signals_held():
                    if code == 0 and done < n:
                        running = pool.submit(chunk, done)
                    consume(previous, done)
        except (KeyboardInterrupt, Terminated) as exc:
            with signals_held(reraise=False):  # a second Ctrl-C: the stop is already under way
                interrupted = "SIGINT" if isinstance(exc, KeyboardInterrupt) else "SIGTERM"
                stop_reason = "interrupted (Ctrl-C)" if interrupted == "SIGINT" else "terminated (SIGTERM)"
                if running is not None:  # the chunk under way finishes (milliseconds): its ticks are kept
                    ticks, code, seconds = running.result()
                    done += ticks
                    settle(done, seconds, code != 0)
    with signals_held(reraise=interrupted is None):
        if writer is not None and writer.written < done:
            consume(writer.written, done)
    wall_s = time.perf_counter() - wall_start
    last_row = (gathered.last if gathered is not None else log[:, done - 1]) if done else None
    if stop_reason is None:
        stop_reason = stop_message(code, last_row, limits, int(twin.state[L.S_PINNED]))
    write_back(prepared, twin)
    safe_at_tick = None
    if stop_reason is not None:
        try:
            prepared.backend.safe()
        except Exception:
            pass
        safe_at_tick = done
    if writer is not None:
        writer.close()
    # what callers use of a Recorder after a run
    recorder = cast("Recorder", StreamedLog(log_path, done, gathered) if gathered is not None and log_path
                    else ArrayLog(log, done))
    result = LoopResult(done, stop_reason, budget.overruns, 0, budget.limit_s, recorder, budget.worst_streak,
                        interrupted, safe_at_tick, wall_s)
    result.extra["path"] = "compiled"
    return result
