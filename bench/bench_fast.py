"""The compiled fast path against the plain Python path, in one run: per core, batched, whole sim.

All speeds are simulated seconds per wall second; every ratio is against the plain Python
reference measured in this same run (the closed loop of ``executor.run_loop`` with no files), so
a loaded machine slows both sides alike.

1. per core: one closed loop (backstepping on sine-1hz by default), plain loop vs compiled kernel;
2. batched: a robust-tuning-like batch (trajectories × payloads × gain variants) through
   ``batch.run_batch`` (the compiled batch kernel over every core), and optionally the same batch
   on the plain path (``--plain-batch``, slow);
3. the tick log of a compiled run (``--log-duration``, 60 s): the loop alone against the loop
   writing log.csv with the compiled formatter and with the former Python ``%`` writer, and the
   kernel timed per tick (the cycle counter) against untimed;
4. whole ``pneumo sim`` (a new process: imports, profile, loop, files, one figure) against a bare
   reference script that does the same simulation in plain Python and writes nothing. A short
   run in a fresh process takes the plain path by default (loading the kernel costs more than
   it saves); ``PNEUMO_FAST=always`` shows the compiled one.

    python bench/bench_fast.py [--duration 5] [--gain-variants 4] [--repeat 3] [--plain-batch] [--log-duration 60]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

TRAJECTORIES = ("sine-1hz", "step-20mm", "ramp-5mms")
PAYLOADS = ("1.2 kg", "1.532 kg", "2.3 kg")

BARE_REFERENCE = """
import sys
from pneumo_cli.executor import run_loop
from pneumo_cli.recorder import Recorder
from pneumo_cli.session import RunRequest, loop_setup, prepare
prepared = prepare(RunRequest(ctrl=sys.argv[1], traj=sys.argv[2], duration=float(sys.argv[3])))
n, budget, limits = loop_setup(prepared)
prepared.backend.open()
recorder = Recorder()
run_loop(prepared.backend, prepared.chain, prepared.controller, prepared.trajectory, recorder,
         prepared.system.loop.period_s, n, budget, limits)
if len(sys.argv) > 4:  # the same figure as pneumo sim's, drawn by the reference too
    from pathlib import Path
    from pneumo_cli.plots import plot_run
    plot_run(recorder.as_arrays(), Path(sys.argv[4]))
"""


def plain_loop(ctrl: str, traj: str, duration: float) -> float:
    """Wall seconds of the plain closed loop alone (no files), on one core."""
    from pneumo_cli.executor import run_loop
    from pneumo_cli.recorder import Recorder
    from pneumo_cli.session import RunRequest, loop_setup, prepare

    prepared = prepare(RunRequest(ctrl=ctrl, traj=traj, duration=duration))
    n, budget, limits = loop_setup(prepared)
    prepared.backend.open()
    cpu = time.process_time()
    wall = run_loop(prepared.backend, prepared.chain, prepared.controller, prepared.trajectory, Recorder(),
                    prepared.system.loop.period_s, n, budget, limits).wall_s
    return wall, time.process_time() - cpu


def planned_run(ctrl: str, traj: str, duration: float):
    """(prepared, twin, ticks, budget, limits) of one run, its backend opened and its twin planned."""
    from pneumo_cli import fast
    from pneumo_cli.session import RunRequest, loop_setup, prepare

    prepared = prepare(RunRequest(ctrl=ctrl, traj=traj, duration=duration))
    n, budget, limits = loop_setup(prepared)
    prepared.backend.open()
    twin, why = fast.plan(prepared, n, limits)
    assert twin is not None, why
    return prepared, twin, n, budget, limits


def kernel_alone(ctrl: str, traj: str, duration: float, timed: bool, *clocks: Callable[[], float]) -> tuple[float, ...]:
    """Seconds of each of ``clocks`` taken by the compiled kernel alone on one run (this thread runs it)."""
    import numpy as np

    from pneumo_cli import fast

    kernel = fast.load_kernel()
    _, twin, n, _, _ = planned_run(ctrl, traj, duration)
    log = np.empty((24, n))
    starts = [clock() for clock in clocks]
    kernel.run_ticks(twin.config, twin.kinds, twin.valves, twin.sos, twin.zi, twin.filter_state, twin.noise,
                     twin.state, twin.held, log, 0, n, twin.controller, timed)
    return tuple(clock() - start for clock, start in zip(clocks, starts))


def compiled_loop(ctrl: str, traj: str, duration: float) -> tuple[float, float]:
    """(wall, CPU) seconds of the compiled kernel alone on the same run, on one core."""
    wall, cpu = kernel_alone(ctrl, traj, duration, False, time.perf_counter, time.process_time)
    return wall, cpu


class PercentCsvWriter:
    """The compiled run's former log.csv writer: Python's ``%`` over blocks of 2000 rows."""

    def __init__(self, path: Path):
        from pneumo_cli.recorder import COLUMNS

        self._file = open(path, "w", encoding="utf-8", newline="")
        self._file.write(",".join(COLUMNS) + "\n")
        self._row = ",".join(["%.12g"] * len(COLUMNS)) + "\n"
        self.written = 0

    def write(self, table, start: int, end: int) -> None:
        for first in range(start, end, 2000):
            block = table[:, first:min(end, first + 2000)].T
            self._file.write((self._row * len(block)) % tuple(block.ravel().tolist()))
        self._file.flush()
        self.written = end

    def close(self) -> None:
        self._file.close()


def compiled_run(ctrl: str, traj: str, duration: float, log_path: Path | None, writer=None) -> tuple[float, float]:
    """(wall, CPU) seconds of ``fast.run``: the kernel in its thread, the log written as it goes."""
    from pneumo_cli import fast
    from pneumo_cli.fast import logfile

    prepared, twin, _, budget, limits = planned_run(ctrl, traj, duration)
    default = logfile.CsvWriter
    logfile.CsvWriter = writer or default
    try:
        start, cpu = time.perf_counter(), time.process_time()
        fast.run(prepared, twin, log_path, budget, limits)
        return time.perf_counter() - start, time.process_time() - cpu
    finally:
        logfile.CsvWriter = default


def log_section(ctrl: str, traj: str, duration: float, repeat: int) -> None:
    """The compiled run with and without its log.csv, each writer's bytes checked equal."""
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        alone = min(compiled_run(ctrl, traj, duration, None) for _ in range(repeat))
        compiled = min(compiled_run(ctrl, traj, duration, folder / "compiled.csv") for _ in range(repeat))
        percent = min(compiled_run(ctrl, traj, duration, folder / "percent.csv", PercentCsvWriter)
                      for _ in range(repeat))
        compiled_text = (folder / "compiled.csv").read_bytes()
        percent_text = (folder / "percent.csv").read_bytes()
        width = compiled_text.index(b"\n")

        def without_timing(text: bytes) -> list[bytes]:  # the timing columns differ from run to run
            return [b",".join(line.split(b",")[:20]) for line in text.split(b"\n")]

        same = compiled_text[:width] == percent_text[:width] and without_timing(compiled_text) == without_timing(percent_text)
        size = len(compiled_text) / 1e6
    untimed = min(kernel_alone(ctrl, traj, duration, False, time.thread_time)[0] for _ in range(repeat))
    timed = min(kernel_alone(ctrl, traj, duration, True, time.thread_time)[0] for _ in range(repeat))
    n = duration / 1e-3
    print(f"  tick log   {duration:g} s compiled run (fast.run), best of {repeat}; log.csv {size:.0f} MB, "
          f"the two writers' rows {'identical' if same else 'DIFFERENT'} but for the timing")
    print(f"             loop alone (no log)       : {alone[0]:6.3f} s  1.00x   [CPU {alone[1]:6.3f} s]")
    print(f"             loop + log.csv, compiled  : {compiled[0]:6.3f} s  {compiled[0] / alone[0]:5.2f}x   "
          f"[CPU {compiled[1]:6.3f} s, {compiled[1] / alone[1]:5.2f}x]")
    print(f"             loop + log.csv, Python %  : {percent[0]:6.3f} s  {percent[0] / alone[0]:5.2f}x   "
          f"[CPU {percent[1]:6.3f} s, {percent[1] / alone[1]:5.2f}x]  (compiled writer {percent[0] / compiled[0]:.1f}x faster)")
    print(f"             kernel untimed / timed    : {untimed / n * 1e6:5.2f} / {timed / n * 1e6:5.2f} us/tick CPU "
          f"({timed / untimed:5.3f}x with the cycle counter read 4 times a tick)")


def tuning_batch(ctrl: str, variants: int, duration: float | None = None):
    """Each case at its trajectory's own duration (sine 5 s, step 3 s, ramp 4 s) unless ``duration``."""
    from pneumo_cli.batch import RunSpec

    gains = {"backstepping": "k1", "inverse-dynamics": "lambda", "pva": "kp"}[ctrl]
    base = {"backstepping": 60.0, "inverse-dynamics": 70.0, "pva": 350.0}[ctrl]
    return [
        RunSpec(key=f"{traj}-{mass}-{g}", ctrl=ctrl, traj=traj, gains=None if ctrl == "pva" else "simulation",
                duration=duration, plant=(("load.moving_mass", mass),), gain=((gains, base * (1 + 0.05 * g)),))
        for traj in TRAJECTORIES for mass in PAYLOADS for g in range(variants)
    ]


def run_batch_timed(specs, plain: bool) -> tuple[float, float, float, list]:
    from pneumo_cli.batch import make_executor, run_batch

    previous = os.environ.get("PNEUMO_FAST")
    os.environ["PNEUMO_FAST"] = "0" if plain else "1"
    try:
        executor = make_executor("local")
        start, cpu = time.perf_counter(), time.process_time()
        outcomes = run_batch(specs, executor)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu  # cpu: this process's threads
        executor.close()
    finally:
        if previous is None:
            os.environ.pop("PNEUMO_FAST", None)
        else:
            os.environ["PNEUMO_FAST"] = previous
    simulated = sum(o.metrics.get("duration_s", 0.0) for o in outcomes)
    seen = sorted({str(o.metrics.get("path")) for o in outcomes} | {o.status.value for o in outcomes})
    return wall, cpu, simulated, seen


def process_seconds(argv: list[str], repeat: int, fast: str = "auto") -> float:
    best = float("inf")
    env = {**os.environ, "PNEUMO_FAST": fast}
    for _ in range(repeat):
        start = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True, env=env)
        best = min(best, time.perf_counter() - start)
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(argv)} failed:\n{done.stderr}")
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ctrl", default="backstepping")
    parser.add_argument("--traj", default="sine-1hz")
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--gain-variants", type=int, default=4, help="gain sets per trajectory x payload (9 cases each)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--plain-batch", action="store_true", help="also run the batch on the plain path (slow)")
    parser.add_argument("--log-duration", type=float, default=60.0, help="simulated s of the tick-log section (0: skip)")
    args = parser.parse_args()
    from pneumo_cli import fast

    if fast.disabled_reason():
        raise SystemExit(f"the fast path is off: {fast.disabled_reason()}")
    fast.load_kernel()
    d = args.duration
    plain, plain_cpu = min(plain_loop(args.ctrl, args.traj, d) for _ in range(args.repeat))
    compiled, compiled_cpu = min(compiled_loop(args.ctrl, args.traj, d) for _ in range(args.repeat))
    reference = d / plain
    n = d / 1e-3
    print(f"{args.ctrl} on {args.traj}, {d:g} s simulated (os.cpu_count() = {os.cpu_count()}; "
          f"load average {os.getloadavg()[0]:.1f})")
    print("  speeds in simulated s per wall s; [CPU time per tick, which a busy machine disturbs less]")
    print(f"  per core   plain loop (reference) : {reference:8.1f}            [{plain_cpu / n * 1e6:6.2f} us/tick]")
    print(f"             compiled kernel        : {d / compiled:8.1f}  {plain / compiled:6.1f}x   "
          f"[{compiled_cpu / n * 1e6:6.2f} us/tick, {plain_cpu / compiled_cpu:5.1f}x]")
    specs = tuning_batch(args.ctrl, args.gain_variants)
    run_batch_timed(specs[:2], plain=False)  # loads the batch kernel (compiled once per machine)
    wall, cpu, simulated, seen = run_batch_timed(specs, plain=False)
    reference_cpu = d / plain_cpu
    print(f"  batched    {len(specs)} runs (3 traj x 3 payloads x {args.gain_variants} gains, {simulated:g} sim s), run_batch:")
    print(f"             compiled batch kernel  : {simulated / wall:8.1f}  {simulated / wall / reference:6.1f}x   "
          f"[{simulated / cpu:7.1f} sim s per CPU s, {simulated / cpu / reference_cpu:5.1f}x]  {seen}")
    if args.plain_batch:
        wall, _, simulated, seen = run_batch_timed(specs, plain=True)
        print(f"             plain, local processes : {simulated / wall:8.1f}  {simulated / wall / reference:6.1f}x  {seen}")
    if args.log_duration > 0:
        log_section(args.ctrl, args.traj, args.log_duration, args.repeat)
    with tempfile.TemporaryDirectory() as scratch:
        bare = process_seconds([sys.executable, "-c", BARE_REFERENCE, args.ctrl, args.traj, str(d)], args.repeat)
        bare_plot = process_seconds([sys.executable, "-c", BARE_REFERENCE, args.ctrl, args.traj, str(d), scratch],
                                    args.repeat)
        sim = [sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", args.ctrl, "--traj", args.traj, "--duration", str(d),
               "--json", "--overwrite", "--out"]
        whole = process_seconds(sim + [str(Path(scratch) / "plots")], args.repeat)
        no_plots = process_seconds(sim + [str(Path(scratch) / "no-plots"), "--no-plots"], args.repeat)
        forced = process_seconds(sim + [str(Path(scratch) / "forced"), "--no-plots"], args.repeat, fast="always")
    print("  whole process, best of", args.repeat)
    print(f"             bare reference script  : {bare:6.2f} s   (with the same figure: {bare_plot:.2f} s)")
    print(f"             pneumo sim (plots)     : {whole:6.2f} s   {whole / bare:5.2f}x the reference, "
          f"{whole / bare_plot:5.2f}x the reference with its figure")
    print(f"             pneumo sim --no-plots  : {no_plots:6.2f} s   {no_plots / bare:5.2f}x the reference")
    print(f"             ... PNEUMO_FAST=always : {forced:6.2f} s   {forced / bare:5.2f}x the reference (kernel load included)")


if __name__ == "__main__":
    main()
