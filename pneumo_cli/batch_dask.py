"""The batch engine on a running ``dask.distributed`` cluster (``pip install 'pneumo[dask]'``).

``--executor dask://HOST:PORT`` connects a client to the scheduler at ``tcp://HOST:PORT`` (a
``tcp://`` or ``tls://`` address is taken as it is) and runs the specs in chunks, many runs per
task (:func:`chunks`: sized from the runs' simulated lengths, a few chunks per worker), so Dask's
per-task cost is paid per chunk, not per run; each worker loads the compiled kernel once
(:meth:`DaskExecutor.warm`). The workers need pneumo installed (the same version: a spec is
unpickled and run there) and, for the run folders to be kept, the study folder on a file system
they share with this machine. A worker that dies mid-chunk has its chunk run again by another
(Dask reschedules it); a study run's folder left by the dead worker is reclaimed
(``pneumo_cli.study.runner.run_one``).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterator, Sequence

from pneumo_cli.errors import PneumoError

SCHEMES = ("dask://", "tcp://", "tls://")
#: Chunks per worker: enough that the workers finish together (and that a lost worker costs
#: little), few enough that Dask's per-task cost stays small against a chunk's runs.
CHUNKS_PER_WORKER = 4
DEFAULT_RUN_S = 5.0  # a spec without a duration: the shipped trajectories' length


def run_length(item: Any) -> float:
    """The simulated seconds of a run spec (its duration, else :data:`DEFAULT_RUN_S`); 1 for anything else."""
    duration = getattr(item, "duration", None)
    if duration is None:
        return DEFAULT_RUN_S if hasattr(item, "duration") else 1.0
    return float(duration) if math.isfinite(duration) and duration > 0 else DEFAULT_RUN_S


def chunks(items: Sequence[Any], workers: int, per_worker: int = CHUNKS_PER_WORKER) -> list[list[int]]:
    """The indices of ``items`` in consecutive chunks of about equal simulated length, about
    ``per_worker`` chunks per worker (never more chunks than items)."""
    lengths = [run_length(item) for item in items]
    total = sum(lengths)
    if not items:
        return []
    target = total / max(1, min(len(items), workers * per_worker))
    out: list[list[int]] = [[]]
    filled = 0.0
    for index, length in enumerate(lengths):
        if out[-1] and filled + length / 2 > target:
            out.append([])
            filled = 0.0
        out[-1].append(index)
        filled += length
    return out


def _apply_each(fn: Callable[[Any], Any], batch: list) -> list:
    """A task: ``fn`` over a chunk of items, in order."""
    return [fn(item) for item in batch]


def _warm() -> bool:
    """On a worker: load the compiled kernel (once per process) where numba is installed."""
    try:
        from pneumo_cli import fast

        if fast.disabled_reason() is None:
            fast.load_kernel(lambda message: None)
            return True
    except Exception:
        pass
    return False


def is_dask_address(text: str | None) -> bool:
    return text is not None and text.strip().startswith(SCHEMES)


def scheduler_address(text: str) -> str:
    """``dask://HOST:PORT`` → ``tcp://HOST:PORT``; a ``tcp://`` / ``tls://`` address unchanged."""
    text = text.strip()
    address = "tcp://" + text[len("dask://"):] if text.startswith("dask://") else text
    host, _, port = address.split("://", 1)[1].rpartition(":")
    if not host or not port.isdigit():
        raise PneumoError(f"--executor {text}: expected dask://HOST:PORT (the scheduler's address, e.g. dask://10.0.0.5:8786)")
    return address


class DaskExecutor:
    """Runs ``fn`` over items as tasks on a Dask cluster; the cluster is not ours to stop, so
    :meth:`close` cancels our pending tasks and disconnects the client only."""

    def __init__(self, address: str, timeout_s: float = 10.0, client: Any = None):
        try:
            import distributed
        except ImportError:
            raise PneumoError("--executor dask://: needs dask.distributed: pip install 'pneumo[dask]'") from None
        self._distributed = distributed
        if client is None:
            target = scheduler_address(address)
            try:
                client = distributed.Client(target, timeout=f"{timeout_s}s", set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise PneumoError(f"--executor {address}: no Dask scheduler answered at {target}: {exc}") from None
        self.client = client
        self._futures: list = []
        self._warmed = False
        self.workers = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()))

    def imap_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """``(index, fn(items[index]))`` as chunks finish (:func:`chunks`)."""
        import functools

        items = list(items)
        each = functools.partial(_apply_each, fn)
        for indices, results in self.imap_chunks(each, items):
            yield from zip(indices, results)

    def imap_chunks(self, chunk_fn: Callable[[list], list], items: Sequence[Any]) -> Iterator[tuple[list[int], list]]:
        """``(indices, chunk_fn([items[i] for i in indices]))`` for each chunk, as they finish;
        ``chunk_fn`` returns one result per item, in order."""
        if self.client is None:
            raise RuntimeError("this executor is closed")
        items = list(items)
        groups = chunks(items, self.workers)
        self.warm()
        # pure=False: a spec run twice (a resumed study) is run again, not served from a cache.
        futures = self.client.map(chunk_fn, [[items[i] for i in group] for group in groups], pure=False)
        self._futures = futures
        group_of = {f.key: groups[i] for i, f in enumerate(futures)}
        for future in self._distributed.as_completed(futures, loop=self.client.loop):
            yield group_of[future.key], future.result()
        self._futures = []

    def warm(self) -> None:
        """Load the compiled kernel on every worker, all at once, before the chunks go out (a
        worker that joins later loads it with its first chunk)."""
        if not self._warmed and self.client is not None:
            try:
                self.client.run(_warm)
            except Exception:  # a worker that cannot: its runs take the plain path, same results
                pass
            self._warmed = True

    def close(self, cancel: bool = False) -> None:
        client, self.client = self.client, None
        if client is None:
            return
        if self._futures:
            try:
                client.cancel(self._futures, force=True)
            except Exception:  # the scheduler may be gone already; nothing of ours remains to stop
                pass
            self._futures = []
        client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(cancel=exc[0] is not None)
