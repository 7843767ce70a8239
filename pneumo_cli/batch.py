"""The batch engine: a list of run specifications in, typed outcomes out, on one executor interface.

Everything that runs many simulations (``report thesis``, ``tune gains``, ``study``) goes through
:func:`run_batch`. A :class:`RunSpec` is a plain, picklable description of one simulation; a worker
turns it into a :class:`~pneumo_cli.session.RunRequest`, runs it and returns an :class:`Outcome`
whose status comes from the one stability criterion (:func:`pneumo_cli.metrics.classify`).

Executors: :class:`SerialExecutor` (in this process) and :class:`LocalExecutor` (worker processes,
every core by default). A remote engine plugs in behind the same :class:`Executor` protocol
(:func:`make_executor` resolves ``serial``, ``local``, ``local:N``).

Interruption: Ctrl-C or SIGTERM during a batch stops it within a second — pending runs are cancelled,
worker processes are terminated (and die by themselves should this process be killed outright) — and
the signal is re-raised (``KeyboardInterrupt`` / :class:`~pneumo_cli.executor.Terminated`) after
``on_outcome`` has seen every run that finished, so a caller can checkpoint and resume.
"""

from __future__ import annotations

from collections.abc import Mapping

import concurrent.futures as futures
import contextlib
import math
import multiprocessing
import os
import signal
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence

from pneumo_cli.errors import PneumoError
from pneumo_cli.executor import Terminated, sigterm_raises
from pneumo_cli.metrics import CRITERION, RunStatus, classify

__all__ = [
    "CRITERION", "Executor", "LocalExecutor", "Outcome", "RunSpec", "RunStatus", "SerialExecutor",
    "make_executor", "run_batch", "run_spec",
]

#: The simulator's partial profile merged into the plant only (the controllers keep the model).
PLANT_PREFIX = "backend.sim.plant."

Assignments = tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class RunSpec:
    """One simulation, as plain data (picklable, hashable): the meaning of each field is that of
    the ``pneumo sim`` option of the same name.

    ``set`` changes the profile that the controller and the plant both see; ``plant`` changes the
    simulated plant only (a robustness question: the controller keeps the profile's model).
    ``seed`` is the sensor-noise seed (``sensors.noise.seed``). Without ``out`` the run goes to a
    temporary folder that is removed afterwards (``Outcome.folder`` is then None).
    """

    key: str
    profile: str = "3sd-t"
    ctrl: str | None = None
    traj: str | None = None
    gains: str | None = None
    gain: Assignments = ()
    set: Assignments = ()
    plant: Assignments = ()
    sensors: str | None = None
    valve_model: str | None = None
    duration: float | None = None
    seed: int | None = None
    out: str | None = None
    plots: bool = False

    def __post_init__(self) -> None:
        # set={"key": value} (a mapping) is the same assignments as set=[("key", value)].
        for name in ("gain", "set", "plant"):
            value = getattr(self, name)
            if isinstance(value, Mapping):
                object.__setattr__(self, name, tuple((str(k), v) for k, v in value.items()))

    def overrides(self) -> list[tuple[str, Any]]:
        """Every ``--set`` assignment the run needs, the plant-only ones under :data:`PLANT_PREFIX`."""
        sets = list(self.set) + [(PLANT_PREFIX + key, value) for key, value in self.plant]
        if self.seed is not None:
            sets.append(("sensors.noise.seed", int(self.seed)))
        return sets


@dataclass
class Outcome:
    """The typed result of one :class:`RunSpec`.

    ``metrics`` is the run's ``metrics.json`` content (empty when the run could not be set up);
    ``status`` follows :data:`~pneumo_cli.metrics.CRITERION`, ``error`` when the run raised.
    """

    key: str
    status: RunStatus
    reason: str
    metrics: dict = field(default_factory=dict)
    folder: str | None = None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == RunStatus.OK

    def metric(self, key: str) -> float | None:
        """A number of ``metrics`` (``rmse_measured_mm``, ...), None where missing or not finite."""
        value = self.metrics.get(key)
        return None if value is None or not math.isfinite(value) else float(value)

    @property
    def rmse_mm(self) -> float | None:
        """RMSE against the true position (the measured one where the backend knows no truth)."""
        return self.metric("rmse_mm")

    @property
    def rmse_measured_mm(self) -> float | None:
        """RMSE against the logged measurement, as a rig's RMSE is taken."""
        return self.metric("rmse_measured_mm")

    @property
    def sse_mm(self) -> float | None:
        return self.metric("sse_mm")

    @property
    def sse_measured_mm(self) -> float | None:
        """Steady-state error against the logged measurement."""
        return self.metric("sse_measured_mm")

    @property
    def stop_reason(self) -> str | None:
        return self.metrics.get("stop_reason")

    def to_dict(self) -> dict:
        data = asdict(self)
        data["status"] = self.status.value
        return data


def _request(spec: RunSpec, out: Path | None):
    from pneumo_cli.session import RunRequest

    return RunRequest(
        profile=spec.profile, ctrl=spec.ctrl, traj=spec.traj, gains=spec.gains, gain=list(spec.gain),
        set=spec.overrides(), duration=spec.duration, out=out, sensors=spec.sensors,
        valve_model=spec.valve_model, plots=spec.plots,
        tick_log=bool(spec.out),  # a run whose folder is thrown away writes no per-tick log
    )


def judge(prepared, metrics: dict, log: dict) -> tuple[RunStatus, str]:
    """A finished run's status by the one criterion (shared by run_spec and the compiled batch)."""
    from pneumo_cli.session import OPEN_LOOP

    status, reason = classify(log, prepared.trajectory.rise_end_s, prepared.system.cylinder.stroke_m,
                              metrics.get("stop_reason"))
    if status == RunStatus.OK and metrics.get("rmse_mm") is None and prepared.choice.name != OPEN_LOOP:
        status, reason = RunStatus.UNSTABLE, "no finite RMSE"
    return status, reason


def run_spec(spec: RunSpec, measure: Callable[[Any, dict], dict] | None = None) -> Outcome:
    """Simulate one spec and classify it (a top-level function, so a worker process can run it).
    ``measure(prepared, columns) -> dict``: more metrics from the run's log (a study's).

    A run that raises gives an ``error`` outcome: one bad case does not sink a batch. A run stopped
    by Ctrl-C or SIGTERM re-raises the signal: it is the batch that was interrupted, not the run.
    """
    from pneumo_cli.session import simulate

    start = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="pneumo-batch-") as scratch:
            out = Path(spec.out) if spec.out else Path(scratch) / "run"
            outcome = simulate(_request(spec, out))
            result = outcome.result
            if result.interrupted == "SIGINT":
                raise KeyboardInterrupt
            if result.interrupted == "SIGTERM":
                raise Terminated()
            metrics = outcome.metrics
            columns = result.recorder.as_arrays()
            status, reason = judge(outcome.prepared, metrics, columns)
            if measure is not None:
                metrics.update(measure(outcome.prepared, columns))
            return Outcome(spec.key, status, reason, metrics, str(out) if spec.out else None,
                           time.perf_counter() - start)
    except (KeyboardInterrupt, Terminated):
        raise
    except Exception as exc:
        return Outcome(spec.key, RunStatus.ERROR, f"{type(exc).__name__}: {exc}", {}, None,
                       time.perf_counter() - start)


class Executor(Protocol):
    """Runs a function over items somewhere (this process, local processes, a cluster)."""

    workers: int

    def imap_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """``(index, fn(items[index]))`` for every item, in the order they finish."""
        ...

    def close(self, cancel: bool = False) -> None:
        """Release the workers; ``cancel`` drops pending work and stops running work at once."""
        ...


class SerialExecutor:
    """Everything in this process, one after another (for debugging, profiling, tiny batches)."""

    workers = 1

    def imap_unordered(self, fn, items):
        for index, item in enumerate(items):
            yield index, fn(item)

    def close(self, cancel: bool = False) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(cancel=exc[0] is not None)


def _worker_init() -> None:
    """In each worker: Ctrl-C belongs to the parent (it cancels the batch), and a worker never
    outlives the parent, not even a ``kill -9`` of it (Linux's parent-death signal)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with contextlib.suppress(Exception):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def default_workers() -> int:
    """Every core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def max_workers() -> int:
    """The most worker processes one executor may start: simulations are CPU-bound, so more than
    a few per core only cost memory (each worker holds a Python with numpy) and process slots."""
    limit = max(8, 4 * default_workers())
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
        if soft != resource.RLIM_INFINITY:
            limit = min(limit, max(1, soft // 2))
    except (ImportError, OSError, ValueError, AttributeError):
        pass
    return limit


def check_workers(workers: int, option: str = "--workers") -> None:
    """Refuse, before any process starts, more workers than :func:`max_workers`."""
    limit = max_workers()
    if workers > limit:
        raise PneumoError(f"{option}: {workers} worker processes; this machine may run at most {limit} "
                          f"({default_workers()} cores, up to 4 workers each)")


class LocalExecutor:
    """Worker processes on this machine (every core by default).

    Workers are forked where the platform can (so a script without a ``__main__`` guard works) and
    started eagerly: the pool exists before the caller starts threads of its own (a progress bar).
    """

    def __init__(self, workers: int | None = None):
        self.workers = max(1, int(workers)) if workers else default_workers()
        check_workers(self.workers, "--executor local:N / --workers")
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork" if "fork" in methods else None)
        self._pool: futures.ProcessPoolExecutor | None = futures.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=context, initializer=_worker_init,
        )
        for started in [self._pool.submit(int) for _ in range(self.workers)]:
            started.result()

    def imap_unordered(self, fn, items):
        if self._pool is None:
            raise RuntimeError("this executor is closed")
        pending = {self._pool.submit(fn, item): index for index, item in enumerate(items)}
        while pending:
            # A timeout keeps the wait interruptible: Ctrl-C reaches this thread within it.
            done, _ = futures.wait(pending, timeout=0.2, return_when=futures.FIRST_COMPLETED)
            for fut in done:
                index = pending.pop(fut)
                yield index, fut.result()

    def close(self, cancel: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if cancel:
            processes = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                with contextlib.suppress(Exception):
                    process.terminate()
            for process in processes:
                with contextlib.suppress(Exception):
                    process.join(timeout=2.0)
                    if process.is_alive():
                        process.kill()
        else:
            pool.shutdown(wait=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(cancel=exc[0] is not None)


def make_executor(text: str | None = None, workers: int | None = None) -> Executor:
    """``serial``, ``local`` (every core, or ``workers``), ``local:N``, or ``dask://HOST:PORT`` (a
    running Dask scheduler; :mod:`pneumo_cli.batch_dask`)."""
    text = (text or "local").strip()
    if text.startswith(("dask://", "tcp://", "tls://")):
        from pneumo_cli.batch_dask import DaskExecutor

        return DaskExecutor(text)
    scheme, _, arg = text.partition(":")
    if scheme == "serial" and not arg:
        return SerialExecutor()
    if scheme == "local":
        if arg:
            try:
                workers = int(arg)
            except ValueError:
                workers = 0
            if workers < 1:
                raise PneumoError(f"--executor {text}: expected local:N with N a whole number ≥ 1")
            check_workers(workers, f"--executor {text}")
        if (workers or default_workers()) == 1:
            return SerialExecutor()
        return LocalExecutor(workers)
    raise PneumoError(f"--executor {text}: unknown executor; expected serial, local, local:N or dask://HOST:PORT")


def _compiled(specs, workers: int, on_outcome, cache) -> dict:
    from pneumo_cli import fast

    if fast.disabled_reason() is not None or len(specs) < 2:
        return {}
    from pneumo_cli.fast.batch import run_specs

    return run_specs(specs, workers, on_outcome, cache)


def run_batch(
    specs: Iterable[RunSpec],
    executor: Executor | None = None,
    on_outcome: Callable[[Outcome], None] | None = None,
    fn: Callable[[RunSpec], Outcome] = run_spec,
    cache: Any = None,
) -> list[Outcome]:
    """Run every spec on ``executor`` (default: a :class:`LocalExecutor` on every core, closed at the
    end) and return the outcomes in spec order; ``on_outcome`` sees each as it finishes.

    ``cache``: a :class:`pneumo_cli.fast.batch.PreparedCache` that the caller keeps from one batch
    to the next (a tuning's candidates), so that what the gains do not change is prepared once."""
    specs = list(specs)
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        duplicated = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"run keys must be unique in a batch: {', '.join(duplicated)}")
    own = executor is None
    if executor is None:
        executor = SerialExecutor() if len(specs) <= 1 else make_executor("local")
    outcomes: list[Outcome | None] = [None] * len(specs)
    cancelled = False
    try:
        with sigterm_raises():
            if fn is run_spec:  # the compiled batch kernel takes what it can (pneumo_cli/fast/batch.py)
                for index, outcome in _compiled(specs, executor.workers, on_outcome, cache).items():
                    outcomes[index] = outcome
            rest = [i for i, o in enumerate(outcomes) if o is None]
            for position, outcome in executor.imap_unordered(fn, [specs[i] for i in rest]):
                index = rest[position]
                outcomes[index] = outcome
                if on_outcome is not None:
                    on_outcome(outcome)
    except BaseException:
        cancelled = True
        executor.close(cancel=True)
        raise
    finally:
        if own and not cancelled:
            executor.close()
    return [o for o in outcomes if o is not None]
