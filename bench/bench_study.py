"""Study throughput, as ratios measured in this one run (a loaded machine slows every side alike).

1. the 200-run study ``pneumo study --ctrl backstepping --traj sine-1hz --grid-plant
   load.moving_mass=<200 values>`` (5 s runs, rows only), in simulated seconds per wall second,
   against the pure-Python reference simulator (the plain closed loop, no files) on one run;
   target ≥ 50×. Timed twice: ``run_study`` in this process (the kernel loaded) and the whole
   command in a new process (imports, kernel load, files);
2. the 2-core batch efficiency: the same 200 runs through the compiled batch with their
   preparation (a fresh :class:`~pneumo_cli.fast.batch.PreparedCache`, the outcomes and the
   study's measures), against cores × the batch kernel's own speed on one core over the same
   runs, prepared beforehand; target ≥ 85 %;
3. with ``--executors``: the study on ``local:N`` and on a Dask cluster of N worker processes over
   TCP, as a speed ratio (target ≥ 0.9), rows compared.

    python bench/bench_study.py [--runs 200] [--duration 5] [--workers 2] [--executors] [--no-cli]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def values(runs: int) -> list[str]:
    return [f"{1.0 + 1.4 * i / max(1, runs - 1):.4f} kg" for i in range(runs)]


def definition(runs: int, duration: float):
    from pneumo_cli.study import parse

    return parse({"name": "bench", "controllers": ["backstepping"], "trajectories": ["sine-1hz"], "duration": duration,
                  "grid": {"load.moving_mass": {"values": values(runs), "applies": "plant"}}}, "bench_study.py")


def reference_speed(duration: float) -> float:
    """Simulated seconds per wall second of the plain Python closed loop (one run, no files)."""
    from pneumo_cli.executor import run_loop
    from pneumo_cli.recorder import Recorder
    from pneumo_cli.session import RunRequest, loop_setup, prepare

    prepared = prepare(RunRequest(ctrl="backstepping", traj="sine-1hz", duration=duration))
    n, budget, limits = loop_setup(prepared)
    prepared.backend.open()
    result = run_loop(prepared.backend, prepared.chain, prepared.controller, prepared.trajectory, Recorder(),
                      prepared.system.loop.period_s, n, budget, limits)
    return duration / result.wall_s


def study_in_process(runs: int, duration: float, root: str) -> tuple[float, list]:
    from pneumo_cli.study import run_study

    start = time.perf_counter()
    result = run_study(definition(runs, duration), out=os.path.join(root, "in-process"), plots=False)
    return time.perf_counter() - start, result.rows


def study_command(runs: int, duration: float, root: str) -> float:
    grid = "load.moving_mass=" + ",".join(v.replace(" ", "") for v in values(runs))
    command = [sys.executable, "-m", "pneumo_cli", "study", "--ctrl", "backstepping", "--traj", "sine-1hz",
               "--grid-plant", grid, "--duration", f"{duration:g}", "--out", os.path.join(root, "command"), "--json"]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"pneumo study failed: {done.stderr.strip()[-500:]}")
    return wall


def batch_efficiency(runs: int, duration: float, cores: int) -> tuple[float, float, float]:
    """(kernel sim-s/s on one core, kernel + preparation sim-s/s on ``cores``, efficiency)."""
    import numba
    import numpy as np

    from pneumo_cli import fast
    from pneumo_cli.fast import batch as fast_batch
    from pneumo_cli.study.plan import plan
    from pneumo_cli.study.runner import measure_run

    module = fast.load_kernel()
    specs = [r.spec for r in plan(definition(runs, duration), None).runs]
    simulated = runs * duration
    # kernel alone, one core: the runs prepared beforehand, then run in the kernel's groups
    cache = fast_batch.PreparedCache(keep_variants=False)
    ready = [fast_batch._prepare(spec, cache) for spec in specs]
    twins = [r[1] for r in ready if r is not None]
    assert len(twins) == runs, "every run takes the compiled path"
    previous = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        kernel_s = 0.0
        per_group = max(1, fast_batch.TICKS_PER_THREAD // twins[0].n_ticks)
        for first in range(0, runs, per_group):
            group = twins[first:first + per_group]
            arrays = fast_batch._stack(group)
            ticks, stops = np.zeros(len(group), dtype=np.int64), np.zeros(len(group), dtype=np.int64)
            start = time.perf_counter()
            with numba.parallel_chunksize(1):
                fast_batch._run_group(module, arrays, group, ticks, stops)
            kernel_s += time.perf_counter() - start
    finally:
        numba.set_num_threads(previous)
    one_core = simulated / kernel_s
    # kernel + preparation + outcomes, every core, from nothing prepared
    start = time.perf_counter()
    done = fast_batch.run_specs(specs, cores, None, fast_batch.PreparedCache(keep_variants=False), measure_run)
    whole_s = time.perf_counter() - start
    assert len(done) == runs
    both = simulated / whole_s
    return one_core, both, both / (cores * one_core)


def executors(runs: int, duration: float, workers: int, root: str) -> None:
    """The study on ``local:N`` (the compiled batch here, on N threads) and on a Dask cluster of N
    single-threaded worker processes over TCP (chunks of runs, each on a worker's compiled batch)."""
    from distributed import LocalCluster

    from pneumo_cli.study import run_study

    def timed(executor):
        start = time.perf_counter()
        result = run_study(definition(runs, duration), out=tempfile.mkdtemp(prefix="study-", dir=root),
                           executor=executor, plots=False)
        return time.perf_counter() - start, [{k: v for k, v in r.items() if k != "seconds"} for r in result.rows]

    local_s, local = timed(f"local:{workers}")
    print(f"local:{workers:<19d} {local_s:7.2f} s")
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        timed(address)  # the workers' first study loads pneumo and the kernel: not what is compared
        dask_s, on_dask = timed(address)
    print(f"dask ({workers} processes, TCP)  {dask_s:7.2f} s   x{local_s / dask_s:.2f} local:{workers}'s speed "
          f"(target 0.9)   rows identical: {on_dask == local}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--executors", action="store_true", help="also local:N against Dask, rows compared")
    parser.add_argument("--no-cli", action="store_true", help="skip the whole command in a new process")
    args = parser.parse_args()
    from pneumo_cli import fast

    fast.load_kernel()
    simulated = args.runs * args.duration
    reference = reference_speed(args.duration)
    print(f"{args.runs} runs of {args.duration:g} s ({simulated:g} simulated s), {os.cpu_count()} cores")
    print(f"pure-Python reference     {reference:8.1f} sim-s/s   x1")
    with tempfile.TemporaryDirectory(prefix="bench-study-") as root:
        wall, rows = study_in_process(args.runs, args.duration, root)
        ok = sum(1 for r in rows if r["status"] == "ok")
        print(f"study, in process         {simulated / wall:8.1f} sim-s/s   x{simulated / wall / reference:.1f}   "
              f"({wall:.2f} s, {ok} of {len(rows)} ok; target x50)")
        if not args.no_cli:
            wall = study_command(args.runs, args.duration, root)
            print(f"pneumo study (new process){simulated / wall:8.1f} sim-s/s   x{simulated / wall / reference:.1f}   "
                  f"({wall:.2f} s: imports, kernel load, files)")
        one, both, efficiency = batch_efficiency(args.runs, args.duration, args.workers)
        print(f"batch kernel, one core    {one:8.1f} sim-s/s")
        print(f"kernel + preparation, {args.workers} cores {both:7.1f} sim-s/s   efficiency {efficiency:.0%} of "
              f"{args.workers} x one core's kernel (target 85 %)")
        if args.executors:
            executors(args.runs, args.duration, args.workers, root)


if __name__ == "__main__":
    main()
