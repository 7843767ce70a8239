"""Real-time scheduling for the paced loop, where the OS permits it (as ros2_control does): a
SCHED_FIFO priority, one CPU, and memory locked against paging. Each is asked for separately; a
refusal is one line saying what to grant, and the run goes on without it.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import os
import sys
from dataclasses import dataclass, field

MCL_CURRENT = 1
MCL_FUTURE = 2


@dataclass
class Granted:
    """What the process got: recorded in metrics.json, refusals also printed."""

    scheduler: str = "normal"
    cpu: int | None = None
    memory_locked: bool = False
    refusals: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"scheduler": self.scheduler, "cpu": self.cpu, "memory_locked": self.memory_locked,
                "refusals": list(self.refusals)}


def _python() -> str:
    return os.path.realpath(sys.executable)


def _set_fifo(priority: int, granted: Granted, undo: contextlib.ExitStack) -> None:
    if not hasattr(os, "sched_setscheduler"):
        granted.refusals.append("real-time scheduling: SCHED_FIFO is not available on this OS; running at normal priority")
        return
    previous_policy = os.sched_getscheduler(0)
    previous_param = os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        granted.refusals.append(
            f"real-time scheduling refused (SCHED_FIFO priority {priority}): grant CAP_SYS_NICE "
            f"(sudo setcap cap_sys_nice+ep {_python()}) or an rtprio limit of at least {priority} "
            "(limits.conf: '@group - rtprio 99'), or start under chrt -f; running at normal priority")
        return
    except OSError as exc:
        granted.refusals.append(f"real-time scheduling refused (SCHED_FIFO priority {priority}): {exc.strerror}; "
                                "running at normal priority")
        return
    granted.scheduler = f"SCHED_FIFO {priority}"
    undo.callback(_quietly, os.sched_setscheduler, 0, previous_policy, previous_param)


def _pin(cpu: int | None, granted: Granted, undo: contextlib.ExitStack) -> None:
    if not hasattr(os, "sched_setaffinity"):
        granted.refusals.append("CPU pinning is not available on this OS")
        return
    previous = os.sched_getaffinity(0)
    target = max(previous) if cpu is None else cpu
    try:
        os.sched_setaffinity(0, {target})
    except (OSError, ValueError) as exc:
        allowed = ", ".join(str(c) for c in sorted(previous))
        granted.refusals.append(f"CPU pinning to CPU {target} refused ({getattr(exc, 'strerror', None) or exc}); "
                                f"this process may use CPUs {allowed} (loop.realtime.cpu)")
        return
    granted.cpu = target
    undo.callback(_quietly, os.sched_setaffinity, 0, previous)


def _lock_memory(granted: Granted, undo: contextlib.ExitStack) -> None:
    name = ctypes.util.find_library("c")
    if not sys.platform.startswith("linux") or name is None:
        granted.refusals.append("memory locking is not available on this OS")
        return
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        code = ctypes.get_errno()
        why = "not permitted" if code in (errno.EPERM, errno.ENOMEM) else os.strerror(code)
        granted.refusals.append(f"memory locking refused ({why}): grant CAP_IPC_LOCK or a memlock limit "
                                "(ulimit -l unlimited); pages may be swapped out during the run")
        return
    granted.memory_locked = True
    undo.callback(libc.munlockall)


def _quietly(func, *args) -> None:
    try:
        func(*args)
    except OSError:
        pass


@contextlib.contextmanager
def realtime_policy(policy):
    """Apply ``policy`` (a :class:`~pneumo_cli.profiles.schema.RealtimeProfile`) to the calling
    thread for the duration of the block; yields :class:`Granted`. Everything is undone on exit."""
    granted = Granted()
    with contextlib.ExitStack() as undo:
        if policy is not None and policy.enabled:
            _set_fifo(policy.priority, granted, undo)
            _pin(policy.cpu, granted, undo)
            if policy.lock_memory:
                _lock_memory(granted, undo)
        yield granted
