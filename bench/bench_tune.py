"""Tuning speed: a robust tuning's effective simulation speed against the plain reference simulator.

In one run, so that a loaded machine slows both sides alike:

1. the reference: the plain Python closed loop (``executor.run_loop``, backstepping on sine-1hz,
   no files) on one core, in simulated seconds per wall second (best of ``--repeat``);
2. a robust tuning exactly as a user runs it (``tune.tune_gains``: 150 Nelder-Mead evaluations of
   backstepping over 3 trajectories × 3 plant payloads, the start and tuned run folders and the
   two plots included), timed from the call to its return; its effective speed is every simulated
   second it ran divided by that wall time;
3. optionally (``--plain-budget N``) the same tuning on the plain path (``PNEUMO_FAST=0``) for N
   evaluations, for the before/after ratio (150 plain evaluations take minutes).

CPU seconds are printed beside wall seconds: on a shared machine they are the steadier number.

    python bench/bench_tune.py [--budget 150] [--repeat 3] [--plain-budget 10]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

TRAJECTORIES = ("sine-1hz", "step-20mm", "ramp-5mms")
PAYLOADS = ("1.2 kg", "1.532 kg", "2.3 kg")


def cpu_seconds() -> float:
    """User + system time of this process (all its threads) and of its reaped children."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total


def reference_speed(repeat: int) -> tuple[float, float]:
    """(simulated s per wall s, per CPU s) of the plain closed loop on one core."""
    from pneumo_cli.executor import run_loop
    from pneumo_cli.recorder import Recorder
    from pneumo_cli.session import RunRequest, loop_setup, prepare

    best_wall = best_cpu = float("inf")
    for _ in range(repeat):
        prepared = prepare(RunRequest(ctrl="backstepping", traj="sine-1hz", duration=5.0))
        n, budget, limits = loop_setup(prepared)
        prepared.backend.open()
        cpu = time.process_time()
        result = run_loop(prepared.backend, prepared.chain, prepared.controller, prepared.trajectory, Recorder(),
                          prepared.system.loop.period_s, n, budget, limits)
        best_wall, best_cpu = min(best_wall, result.wall_s), min(best_cpu, time.process_time() - cpu)
    return 5.0 / best_wall, 5.0 / best_cpu


def timed_tuning(budget: int, root: Path, plain: bool):
    """(wall s, CPU s, simulated s, result) of one robust tuning."""
    from pneumo_cli import tune

    request = tune.TuneRequest(
        ctrl="backstepping", trajectories=TRAJECTORIES, start_gain_set="simulation", payloads=PAYLOADS,
        budget=budget, out=root / ("plain" if plain else "fast"), plots=False,
    )
    previous = os.environ.get("PNEUMO_FAST")
    os.environ["PNEUMO_FAST"] = "0" if plain else "auto"
    try:
        plan = tune.plan_tuning(request)
        began, cpu = time.perf_counter(), cpu_seconds()
        result = tune.tune_gains(plan)
        wall, cpu = time.perf_counter() - began, cpu_seconds() - cpu
    finally:
        if previous is None:
            os.environ.pop("PNEUMO_FAST", None)
        else:
            os.environ["PNEUMO_FAST"] = previous
    per_case = {c.key: c.duration_s for c in plan.cases}
    evaluated = sum(per_case[s.key] for ev in result.history for s in ev.cases)
    folders = 2 * sum(per_case.values())  # the start and tuned run folders
    return wall, cpu, evaluated + folders, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=150)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--plain-budget", type=int, default=0, help="also tune on the plain path for N evaluations")
    args = parser.parse_args()
    from pneumo_cli import fast

    fast.load_kernel()  # compiled (or loaded from the cache) before any timing
    ref_wall, ref_cpu = reference_speed(args.repeat)
    print(f"reference: plain closed loop, one core      {ref_wall:7.1f} simulated s per wall s ({ref_cpu:.1f} per CPU s)")
    with tempfile.TemporaryDirectory(prefix="bench-tune-") as scratch:
        wall, cpu, simulated, result = timed_tuning(args.budget, Path(scratch), plain=False)
        speed = simulated / wall
        print(f"robust tuning, {result.evaluations} evaluations × {len(result.cases)} cases ({result.simulations} simulations, "
              f"{simulated:.0f} simulated s): {wall:.1f} s wall, {cpu:.1f} s CPU")
        print(f"  effective speed                           {speed:7.1f} simulated s per wall s = "
              f"{speed / ref_wall:.1f}× the reference (CPU: {simulated / cpu / ref_cpu:.1f}×)")
        if args.plain_budget:
            p_wall, p_cpu, p_sim, p_result = timed_tuning(args.plain_budget, Path(scratch), plain=True)
            p_speed = p_sim / p_wall
            print(f"the same tuning on the plain path, {p_result.evaluations} evaluations: {p_wall:.1f} s wall, {p_cpu:.1f} s CPU")
            print(f"  effective speed                           {p_speed:7.1f} simulated s per wall s = "
                  f"{p_speed / ref_wall:.1f}× the reference; compiled ÷ plain {speed / p_speed:.1f}×")
            same = [e.cost for e in p_result.history] == [e.cost for e in result.history[: len(p_result.history)]]
            print(f"  the first {len(p_result.history)} evaluations' costs are {'identical' if same else 'DIFFERENT'} on both paths")


if __name__ == "__main__":
    main()
