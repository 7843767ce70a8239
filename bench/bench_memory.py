"""Peak memory of ``pneumo sim`` against the run's length, in one run of this script.

Each run is a new process (``pneumo sim --ctrl backstepping --traj sine-1hz --no-plots --duration N``)
whose peak resident set size is read from ``getrusage(RUSAGE_CHILDREN)`` after it ends. The
compiled path loads numba and the kernel (a fixed ~120 MB more than a plain run, whatever the
length): its runs are compared with the shortest compiled run, the plain ones with the shortest
plain run. The streamed log keeps every compiled run within a few MB of the shortest.

    python bench/bench_memory.py [--durations 5,300,1000] [--plain-durations 5,300]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LIMIT_MB = 30.0


def peak_mb(duration: float, folder: Path, fast: str) -> tuple[float, float, str]:
    """(peak RSS in MB, wall seconds, path taken) of one ``pneumo sim`` in a child process."""
    script = (
        "import resource, subprocess, sys\n"
        "done = subprocess.run(sys.argv[1:], stdout=subprocess.PIPE)\n"
        "sys.stdout.write(done.stdout.decode())\n"
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
        "sys.exit(done.returncode)\n"
    )
    command = [sys.executable, "-c", script, sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", "backstepping",
               "--traj", "sine-1hz", "--no-plots", "--json", "--duration", f"{duration:g}", "--out", str(folder)]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "PNEUMO_FAST": fast})
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"pneumo sim --duration {duration:g} failed: {done.stderr.strip().splitlines()[-1:]}")
    *metrics, kb = done.stdout.strip().splitlines()
    return int(kb) / 1024.0, wall, json.loads("\n".join(metrics))["path"]


def series(label: str, durations: list[float], fast: str, root: Path) -> bool:
    base = None
    ok = True
    for i, duration in enumerate(durations):
        mb, wall, path = peak_mb(duration, root / f"{label}-{i}", fast)
        base = mb if base is None else base
        grows = mb - base
        ok &= grows <= LIMIT_MB
        print(f"{label:<9} {duration:7g} s  {path:<9} peak RSS {mb:7.1f} MB  ({grows:+6.1f} MB against "
              f"{durations[0]:g} s)  {wall:6.1f} s wall")
    return ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", default="5,300,1000", help="compiled runs (PNEUMO_FAST=always), seconds")
    parser.add_argument("--plain-durations", default="5,60", help="plain runs (PNEUMO_FAST=0), seconds; empty: none")
    args = parser.parse_args()
    compiled = [float(x) for x in args.durations.split(",") if x]
    plain = [float(x) for x in args.plain_durations.split(",") if x]
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as root:
        ok = series("compiled", compiled, "always", Path(root))
        if plain:
            ok &= series("plain", plain, "0", Path(root))
        default, _, path = peak_mb(compiled[0], Path(root) / "default", "auto")
        print(f"default   {compiled[0]:7g} s  {path:<9} peak RSS {default:7.1f} MB  (a short run in a fresh process "
              f"stays plain: no numba loaded)")
    print(f"every series within {LIMIT_MB:g} MB of its shortest run: {ok}")


if __name__ == "__main__":
    main()
