"""Tuning speed: a `pneumo tune gains` run on every core against the same run in one process.

Both runs evaluate the same candidates (the search is deterministic whatever the executor), over
3 Table 4.4.1 trajectories × 3 plant payloads of the 5.2.1 experiment; the ratio serial ÷ local is
the speed-up of the batch engine's worker processes, and the local run's wall time, scaled to
150 evaluations, is the number the tuning issue asks for (< 2 min on a 2-core machine).

    python bench/bench_tune.py [--budget 20] [--method nelder-mead] [--workers N]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from pneumo_cli import tune

TRAJECTORIES = ("step-20mm", "sine-1hz", "sine-2hz")
PAYLOADS = (1.106, 1.532, 2.326)


def cpu_seconds() -> float:
    """User + system time of this process and of its finished children (the reaped workers)."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total


def timed(executor: str, budget: int, method: str, root: Path) -> tuple[float, float, tune.TuneResult]:
    request = tune.TuneRequest(
        ctrl="backstepping", trajectories=TRAJECTORIES, start_gain_set="simulation", sensors="observer",
        payloads=PAYLOADS, budget=budget, method=method, executor=executor, out=root / executor.replace(":", "-"),
    )
    began, cpu = time.perf_counter(), cpu_seconds()
    result = tune.tune_gains(request)
    return time.perf_counter() - began, cpu_seconds() - cpu, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=20)
    parser.add_argument("--method", default="nelder-mead", choices=tune.METHODS)
    parser.add_argument("--workers", type=int, default=None, help="local workers (default: every core)")
    args = parser.parse_args()
    local = f"local:{args.workers}" if args.workers else "local"
    with tempfile.TemporaryDirectory(prefix="bench-tune-") as scratch:
        root = Path(scratch)
        serial_s, serial_cpu, serial = timed("serial", args.budget, args.method, root)
        local_s, local_cpu, parallel = timed(local, args.budget, args.method, root)
    assert [e.cost for e in serial.history] == [e.cost for e in parallel.history], "the executors disagree"
    runs = parallel.simulations
    per_eval = local_s / parallel.evaluations
    print(f"{parallel.evaluations} evaluations × {len(parallel.cases)} cases ({runs} simulations incl. start/tuned runs)")
    print(f"serial     {serial_s:7.1f} s wall, {serial_cpu:7.1f} s CPU ({serial.simulations / serial_s:5.2f} runs/s)")
    print(f"{local:<10} {local_s:7.1f} s wall, {local_cpu:7.1f} s CPU ({runs / local_s:5.2f} runs/s, {parallel.workers} workers)")
    print(f"speed-up   {serial_s / local_s:7.2f} × (wall; on a busy machine the CPU seconds are the steadier number)")
    planned = (150 + 2) * len(parallel.cases)          # 150 candidates, then the start and tuned runs
    print(f"150 evaluations at this rate: {150 * per_eval:.0f} s wall; "
          f"{planned * local_cpu / runs / parallel.workers:.0f} s on {parallel.workers} idle cores "
          f"({local_cpu / runs:.3f} CPU s per simulation)")


if __name__ == "__main__":
    main()
