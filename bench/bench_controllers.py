"""Time one ``step()`` of each built-in feedback controller against a trivial baseline.

Run: ``python bench/bench_controllers.py [--profile 3sd-t] [--calls 20000] [--repeats 5]``.

Every controller is built from the profile exactly as ``pneumo sim`` builds it (its gain set,
settings and the profile's valve models for the back-solve). The inputs are realistic and vary
from call to call: references along the 1 Hz sine of Table 4.3.1 (so the friction feedforward
passes through its sliding and stationary branches), estimates near them with small position,
velocity and acceleration errors and chamber pressures scattered over the working range (so the
distribution uses both valves of each chamber and the back-solve runs on every branch). The same
input sequence is fed to every controller, including a baseline trivial proportional controller
(u = Kp·e, four-valve mapping of 4.2.1) in the same process, and the script prints median and p99
per call (µs, from perf_counter_ns around each call, timer overhead included for all alike) and
the ratios to the baseline. No threshold is asserted: these are numbers to compare, on one machine,
in one run.
"""

from __future__ import annotations

import argparse
import gc
import math
import random
import statistics
import sys
import time

from pneumo_cli import build
from pneumo_cli.interfaces import Estimate, Reference, ValveCommand
from pneumo_cli.physics import PlantConstants
from pneumo_cli.profiles import loader

CONTROLLERS = (("pva", None), ("inverse-dynamics", "simulation"), ("backstepping", "simulation"))


class BaselineProportional:
    """u = Kp·(y_d − y), mapped to the four valves as a 4-way valve (4.2.1), clamped to 0–5 V."""

    def __init__(self, kp: float = 350.0, umax: float = 5.0):
        self.kp = kp
        self.umax = umax
        self.command = ValveCommand()

    def reset(self) -> None:
        pass

    def step(self, t, reference, estimate):
        u = self.kp * (reference.y - estimate.y)
        cmd = self.command
        if u >= 0.0:
            w = self.umax if u > self.umax else u
            cmd.u1 = cmd.u4 = w
            cmd.u2 = cmd.u3 = 0.0
        else:
            w = self.umax if -u > self.umax else -u
            cmd.u2 = cmd.u3 = w
            cmd.u1 = cmd.u4 = 0.0
        return cmd


def inputs(constants: PlantConstants, n: int, seed: int = 1):
    """``n`` (t, Reference, Estimate) triples along a 1 Hz, 7.5 mm sine with scattered estimates."""
    rng = random.Random(seed)
    centre, amp, w = 0.0127, 0.0075, 2.0 * math.pi
    lo, hi = constants.atmosphere + 2e4, constants.supply - 2e4
    out = []
    for k in range(n):
        t = k * 1e-3
        s, c = math.sin(w * t), math.cos(w * t)
        ref = Reference(centre - amp * c, amp * w * s, amp * w * w * c, -amp * w ** 3 * s)
        est = Estimate(
            ref.y + rng.gauss(0.0, 5e-5),
            ref.v + rng.gauss(0.0, 2e-3),
            ref.a + rng.gauss(0.0, 0.05),
            rng.uniform(lo, hi),
            rng.uniform(lo, hi),
        )
        out.append((t, ref, est))
    return out


def time_calls(controller, data, repeats: int) -> list[float]:
    """Per-call times (µs) of ``controller.step`` over ``data``, ``repeats`` passes, after a warm-up."""
    step = controller.step
    clock = time.perf_counter_ns
    for t, ref, est in data[:1000]:
        step(t, ref, est)
    samples: list[float] = []
    append = samples.append
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            controller.reset()
            for t, ref, est in data:
                t0 = clock()
                step(t, ref, est)
                append((clock() - t0) * 1e-3)
    finally:
        if gc_was:
            gc.enable()
    return samples


def time_overhead(data, repeats: int) -> float:
    """Median µs of the timing harness alone (two clock reads around a no-op)."""
    clock = time.perf_counter_ns
    samples = []
    for _ in range(repeats):
        for _t, _ref, _est in data:
            t0 = clock()
            samples.append((clock() - t0) * 1e-3)
    return statistics.median(samples)


def p99(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="3sd-t")
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    system, source = loader.load_system(args.profile, [])
    constants = PlantConstants(system)
    data = inputs(constants, args.calls)
    rows = []
    base = time_calls(BaselineProportional(), data, args.repeats)
    base_med = statistics.median(base)
    rows.append(("baseline (P only)", base_med, p99(base)))
    for name, gain_set in CONTROLLERS:
        profile = system.controllers.get(name)
        chosen = gain_set if profile is not None and gain_set in profile.gains else None
        choice = build.choose_controller(system, name, chosen, None, None, source)
        controller = build.build_controller(system, choice, None, source)
        samples = time_calls(controller, data, args.repeats)
        rows.append((f"{name} ({choice.gain_set or '-'})", statistics.median(samples), p99(samples)))
    overhead = time_overhead(data, 1)
    print(f"python {sys.version.split()[0]}, {args.calls} calls x {args.repeats} passes, "
          f"timer overhead ~{overhead:.2f} µs/call (included in every row)")
    print(f"{'controller':28s} {'median µs':>10s} {'p99 µs':>10s} {'x baseline':>11s} {'net x':>7s}")
    for label, med, hi in rows:
        net = (med - overhead) / max(base_med - overhead, 1e-9)
        print(f"{label:28s} {med:10.2f} {hi:10.2f} {med / base_med:11.2f} {net:7.2f}")
    print("net x: ratio with the timer overhead subtracted from both.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
