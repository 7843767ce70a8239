"""A third-party controller on the compiled path (``fast_step``, docs/fast-path.md), in one run.

A PID controller written the way a plugin author would (a Python ``step`` and the same law as a
numba ``fast_step``) runs the same closed loop three ways, and each is given against the plain
loop of that controller measured in this same process:

1. the plain Python loop with its ``step`` (the reference);
2. the compiled kernel calling its ``fast_step``;
3. the compiled kernel with the built-in PVA controller (its law inlined in the kernel), to show
   what calling a step through a function pointer costs.

It also times what a new controller costs before its first compiled run: compiling its step for
the kernel's step type (the kernel itself is compiled once and cached, whatever the controller).

    python bench/bench_thirdparty.py [--duration 20] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit

from pneumo_cli.interfaces import ValveCommand


def pid_law():
    """A fresh numba function each call (so its compilation is measured, never taken from a cache)."""

    @njit
    def pid_step(params, state, t, yd, vd, ad, jd, y, v, a, pa, pb, out):
        kp, ki, kd, kff, dt, limit = params[0], params[1], params[2], params[3], params[4], params[5]
        e = yd - y
        integral = state[0] + ki * e * dt
        if integral > limit:
            integral = limit
        elif integral < -limit:
            integral = -limit
        state[0] = integral
        u = kp * e + integral + kd * (vd - v) + kff * vd
        if u >= 0.0:
            w = 5.0 if u > 5.0 else u
            out[0] = w
            out[3] = w
            out[1] = 0.0
            out[2] = 0.0
        else:
            w = -u
            w = 5.0 if w > 5.0 else w
            out[0] = 0.0
            out[3] = 0.0
            out[1] = w
            out[2] = w

    return pid_step


class Pid:
    """The same PID in Python."""

    fast_step = pid_law()

    def __init__(self, dt, kp=400.0, ki=300.0, kd=8.0, kff=20.0, limit=1.0):
        self.kp, self.ki, self.kd, self.kff, self.dt, self.limit = kp, ki, kd, kff, dt, limit
        self.command = ValveCommand()
        self.integral = 0.0

    def reset(self):
        self.integral = 0.0

    def fast_parameters(self):
        return (self.kp, self.ki, self.kd, self.kff, self.dt, self.limit), (self.integral,)

    def step(self, t, reference, estimate):
        e = reference.y - estimate.y
        integral = self.integral + self.ki * e * self.dt
        if integral > self.limit:
            integral = self.limit
        elif integral < -self.limit:
            integral = -self.limit
        self.integral = integral
        u = self.kp * e + integral + self.kd * (reference.v - estimate.v) + self.kff * reference.v
        cmd = self.command
        if u >= 0.0:
            w = 5.0 if u > 5.0 else u
            cmd.u1 = cmd.u4 = w
            cmd.u2 = cmd.u3 = 0.0
        else:
            w = -u
            w = 5.0 if w > 5.0 else w
            cmd.u1 = cmd.u4 = 0.0
            cmd.u2 = cmd.u3 = w
        return cmd


def prepared_run(ctrl: str, traj: str, duration: float, third_party: bool):
    from pneumo_cli.session import RunRequest, loop_setup, prepare

    prepared = prepare(RunRequest(ctrl=ctrl, traj=traj, duration=duration))
    if third_party:
        prepared.controller = Pid(prepared.system.loop.period_s)
    n, budget, limits = loop_setup(prepared)
    prepared.controller.reset()
    prepared.backend.open()
    return prepared, n, budget, limits


def plain(traj: str, duration: float) -> tuple[float, float, float]:
    from pneumo_cli.executor import run_loop
    from pneumo_cli.recorder import Recorder

    prepared, n, budget, limits = prepared_run("pva", traj, duration, True)
    recorder = Recorder()
    start, cpu = time.perf_counter(), time.process_time()
    run_loop(prepared.backend, prepared.chain, prepared.controller, prepared.trajectory, recorder,
             prepared.system.loop.period_s, n, budget, limits)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return wall, cpu, float(recorder.as_arrays()["y_true"][-1])


def compiled(traj: str, duration: float, third_party: bool) -> tuple[float, float, float]:
    from pneumo_cli import fast

    kernel = fast.load_kernel()
    prepared, n, budget, limits = prepared_run("pva", traj, duration, third_party)
    twin, why = fast.plan(prepared, n, limits)
    assert twin is not None, why
    log = np.empty((24, n))
    start, cpu = time.perf_counter(), time.process_time()
    kernel.run_ticks(twin.config, twin.kinds, twin.valves, twin.sos, twin.zi, twin.filter_state, twin.noise,
                     twin.state, twin.held, log, 0, n, twin.controller, False)
    return time.perf_counter() - start, time.process_time() - cpu, float(log[13, n - 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--traj", default="sine-1hz")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many runs of each")
    args = parser.parse_args()

    from pneumo_cli import fast
    from pneumo_cli.fast.steps import CompiledStep

    fast.load_kernel()
    timings = []
    for _ in range(3):
        law = pid_law()
        began = time.perf_counter()
        CompiledStep(law)
        timings.append(time.perf_counter() - began)
    print(f"compiling a new controller's step for the kernel: {', '.join(f'{t:.2f}' for t in timings)} s "
          "(three fresh functions; the kernel itself is not compiled again)")

    ticks = int(round(args.duration * 1000))
    reference = min((plain(args.traj, args.duration) for _ in range(args.repeat)), key=lambda r: r[1])
    third = min((compiled(args.traj, args.duration, True) for _ in range(args.repeat)), key=lambda r: r[1])
    builtin = min((compiled(args.traj, args.duration, False) for _ in range(args.repeat)), key=lambda r: r[1])
    assert third[2] == reference[2], "the compiled step must give the plain step's run"
    print(f"{args.duration:g} s of {args.traj}, best of {args.repeat}; CPU µs per tick, and the ratio to the plain loop")
    print(f"{'':44} {'wall s':>8} {'CPU µs/tick':>12} {'vs plain (wall / CPU)':>22}")
    rows = (("third-party PID, plain Python loop", reference), ("third-party PID, compiled fast_step", third),
            ("built-in PVA, compiled (law inlined)", builtin))
    for name, (wall, cpu, _) in rows:
        print(f"{name:44} {wall:8.3f} {cpu / ticks * 1e6:12.2f} {reference[0] / wall:10.1f}× / {reference[1] / cpu:.1f}×")


if __name__ == "__main__":
    main()
