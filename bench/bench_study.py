"""Study throughput: a seeded random study on 1 worker (the baseline), on N local workers, and on a
local Dask cluster with N single-threaded worker processes, all in this process; wall times as
ratios to the baseline, and the rows of every executor compared (they must be identical).

    python bench/bench_study.py [--runs 200] [--workers 2] [--duration 0.5] [--no-dask]

A machine shared with other work gives noisy ratios; the identity of the rows is exact.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from pneumo_cli.study import parse, run_study


def definition(runs: int, duration: float):
    return parse({
        "name": "bench",
        "controllers": ["backstepping"],
        "gain_sets": ["experiment"],
        "trajectories": ["sine-1hz"],
        "sensors": ["full"],
        "duration": duration,
        "random": {"samples": runs, "seed": 2026, "parameters": {
            "load.moving_mass": {"uniform": [1.1, 2.4], "unit": "kg", "applies": "plant"},
            "friction.coulomb": {"uniform": [2.5, 3.8], "unit": "N", "applies": "plant"},
        }},
    }, "bench_study.py")


def comparable(rows):
    return [{k: v for k, v in r.items() if k not in ("seconds", "folder")} for r in rows]


def timed(study, executor, root):
    start = time.perf_counter()
    result = run_study(study, out=os.path.join(root, executor.replace(":", "-").replace("/", "")), executor=executor, plots=False)
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--duration", type=float, default=0.5)
    parser.add_argument("--no-dask", action="store_true")
    args = parser.parse_args()
    study = definition(args.runs, args.duration)
    with tempfile.TemporaryDirectory(prefix="bench-study-") as root:
        base_s, base = timed(study, "serial", root)
        print(f"{args.runs} runs of {args.duration:g} s, cores {os.cpu_count()}")
        print(f"serial (1 worker)      {base_s:7.1f} s   x1.00")
        local_s, local = timed(study, f"local:{args.workers}", root)
        same = comparable(local.rows) == comparable(base.rows)
        print(f"local:{args.workers:<16d} {local_s:7.1f} s   x{base_s / local_s:.2f} faster   rows identical: {same}")
        if not args.no_dask:
            from distributed import LocalCluster

            with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
                address = cluster.scheduler_address.replace("tcp://", "dask://")
                dask_s, on_dask = timed(study, address, root)
            same = comparable(on_dask.rows) == comparable(base.rows)
            print(f"dask ({args.workers} processes)     {dask_s:7.1f} s   x{base_s / dask_s:.2f} faster   rows identical: {same}")
        unstable = sum(1 for r in base.rows if r["status"] != "ok")
        print(f"{unstable} of {len(base.rows)} runs unstable")


if __name__ == "__main__":
    main()
