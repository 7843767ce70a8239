"""The batch engine on a running ``dask.distributed`` cluster (``pip install 'pneumo[dask]'``).

``--executor dask://HOST:PORT`` connects a client to the scheduler at ``tcp://HOST:PORT`` (a
``tcp://`` or ``tls://`` address is taken as it is) and runs each spec as one task. The workers
need pneumo installed (the same version: a spec is unpickled and run there) and, for the run
folders to be kept, the study folder on a file system they share with this machine.
"""

from __future__ import annotations

from typing import Any, Callable, Iterator, Sequence

from pneumo_cli.errors import PneumoError

SCHEMES = ("dask://", "tcp://", "tls://")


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
        self.workers = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()))

    def imap_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if self.client is None:
            raise RuntimeError("this executor is closed")
        items = list(items)
        # pure=False: a spec run twice (a resumed study) is run again, not served from a cache.
        futures = self.client.map(fn, items, pure=False)
        self._futures = futures
        index_of = {f.key: i for i, f in enumerate(futures)}
        for future in self._distributed.as_completed(futures, loop=self.client.loop):
            yield index_of[future.key], future.result()
        self._futures = []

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
