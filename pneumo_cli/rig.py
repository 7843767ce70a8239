"""The rig-grade twin's plant-only effects: what a real bench has and the controllers' model does not.

Each law is written once here, as a plain scalar function over floats and tuples (the subset numba
compiles): the simulator backend calls it as Python, the compiled kernel compiles this same source
(``numba.njit`` of these functions, see ``pneumo_cli/fast/kernel.py``), so the two paths agree bit for
bit by construction. Constants are computed once per run (:func:`lag_constants`), never per tick.

The effects, in the order a command meets them on its way to the chambers (docs/rig-twin.md):

1. **I/O latency**: a command computed at tick k acts on the plant from tick k + d. On
   hardware-timed single point I/O the output written at one sample clock is updated at the next
   one, so d = 1 is the NI-DAQmx loop of ``pneumo run``.
2. **DAC quantisation**: each voltage rounded to the nearest of 2^bits levels over the DAC's range.
3. **Valve opening dynamics**: each valve's effective opening voltage follows its command through a
   first-order lag ``tau·u̇_e = u − u_e`` or a second-order one ``ü_e = ω²(u − u_e) − 2ζω·u̇_e``,
   with an optional rate limit |u̇_e| ≤ r (the spool of a proportional valve; the thesis, 3.4.1,
   treats the opening as instantaneous). Both are discretised exactly for a command held over a
   sub-step (zero-order hold), so the step response is the continuous one at every sub-step.
4. **Leakage**: laminar leaks ṁ = g·ΔP from each chamber to the atmosphere and across the piston,
   applied after each sub-step as the exact solution for the sub-step's fixed volumes:
   ``P − P0`` decays as exp(−κRT·g·h/V) (3.3.10 with ṁ = −g(P − P0)), and across the piston the
   difference ``Pa − Pb`` decays as exp(−κRT·g·(1/Va + 1/Vb)·h) while Pa·Va + Pb·Vb is kept (no gas
   is lost through the seal).

Run-to-run friction variation is drawn once per run (``SimBackend``) and does not reach this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

#: The most ticks of latency the twin models (the kernel's command queue has this many slots).
MAX_LATENCY_TICKS = 8


class RigParameters(NamedTuple):
    """The rig block's numbers as both paths use them (a simulator backend's ``rig_parameters``)."""

    latency_ticks: int
    dac_lsb: float          # V, 0: none
    lag_order: int          # 0 none, 1, 2
    lag: tuple[float, float, float, float, float, float]  # lag_constants()
    rate_step: float        # V per sub-step, 0: no rate limit
    leak_a: float           # kg/(s·Pa)
    leak_b: float
    leak_ab: float
    substeps: int           # per loop period
    substep_s: float

    @property
    def leaky(self) -> bool:
        return self.leak_a > 0.0 or self.leak_b > 0.0 or self.leak_ab > 0.0

    @property
    def per_substep(self) -> bool:
        """Whether the valves' voltages or the leaks change within a loop period."""
        return self.lag_order != 0 or self.leaky


@dataclass
class RigState:
    """What the rig's effects carry from tick to tick: the commands in flight (oldest first, four
    voltages each), each valve's effective voltage and its rate."""

    queue: list[float] = field(default_factory=lambda: [0.0] * (4 * MAX_LATENCY_TICKS))
    ue: list[float] = field(default_factory=lambda: [0.0] * 4)
    ued: list[float] = field(default_factory=lambda: [0.0] * 4)

    @classmethod
    def fresh(cls, held: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> RigState:
        """At rest with ``held`` applied since long before: in flight, and the valves' openings."""
        return cls(list(held) * MAX_LATENCY_TICKS, list(held), [0.0] * 4)


def delay(queue, ticks, u1, u2, u3, u4):
    """The command that acts now: the one computed ``ticks`` ticks ago (``queue`` holds them, oldest
    first, and takes the new one at its end); with 0 ticks, the new command itself."""
    if ticks == 0:
        return u1, u2, u3, u4
    o1, o2, o3, o4 = queue[0], queue[1], queue[2], queue[3]
    last = 4 * (ticks - 1)
    for i in range(last):
        queue[i] = queue[i + 4]
    queue[last] = u1
    queue[last + 1] = u2
    queue[last + 2] = u3
    queue[last + 3] = u4
    return o1, o2, o3, o4


def lag_constants(order: int, time_constant_s: float, bandwidth_Hz: float, damping: float, h: float
                  ) -> tuple[float, float, float, float, float, float]:
    """The exact zero-order-hold discretisation over a sub-step ``h`` of the valve lag:
    (a, 0, 0, 0, 0, 0) for the first order (u_e ← u + (u_e − u)·a, a = exp(−h/tau)), or the
    second order's transition matrix and input vector (Φ11, Φ12, Φ21, Φ22, Γ1, Γ2) for the state
    (u_e, u̇_e). Computed once per run in Python."""
    if order == 1:
        return (math.exp(-h / time_constant_s), 0.0, 0.0, 0.0, 0.0, 0.0)
    w = 2.0 * math.pi * bandwidth_Hz
    z = damping
    # x = u_e - u obeys x'' + 2 z w x' + w^2 x = 0 for a held u: its free response over h.
    if z < 1.0:
        wd = w * math.sqrt(1.0 - z * z)
        e = math.exp(-z * w * h)
        c, s = math.cos(wd * h), math.sin(wd * h)
        p11 = e * (c + z * w / wd * s)
        p12 = e * s / wd
        p21 = -e * w * w / wd * s
        p22 = e * (c - z * w / wd * s)
    elif z == 1.0:
        e = math.exp(-w * h)
        p11 = e * (1.0 + w * h)
        p12 = e * h
        p21 = -e * w * w * h
        p22 = e * (1.0 - w * h)
    else:
        r = w * math.sqrt(z * z - 1.0)
        s1, s2 = -z * w + r, -z * w - r
        e1, e2 = math.exp(s1 * h), math.exp(s2 * h)
        d = s1 - s2
        p11 = (s1 * e2 - s2 * e1) / d
        p12 = (e1 - e2) / d
        p21 = s1 * s2 * (e2 - e1) / d
        p22 = (s1 * e1 - s2 * e2) / d
    # u_e = u + x, u̇_e = x': the held input enters through (1 - Φ11, -Φ21).
    return (p11, p12, p21, p22, 1.0 - p11, -p21)


def lag_step(order, k, rate_step, u, ue, ued):
    """One sub-step of one valve's opening dynamics towards the held command ``u`` from the
    effective voltage ``ue`` and its rate ``ued`` (``k``: :func:`lag_constants`; ``rate_step``:
    the rate limit times the sub-step, or 0 for none). Returns the new (ue, ued)."""
    if order == 1:
        new = u + (ue - u) * k[0]
        new_rate = 0.0
    else:
        new = k[0] * ue + k[1] * ued + k[4] * u
        new_rate = k[2] * ue + k[3] * ued + k[5] * u
    if rate_step > 0.0:
        if new - ue > rate_step:
            new = ue + rate_step
        elif ue - new > rate_step:
            new = ue - rate_step
    return new, new_rate


def quantise(u, lsb):
    """A DAC's output for the voltage ``u`` (``lsb``: the range over 2^bits; 0 for none)."""
    if lsb > 0.0:
        return round(u / lsb) * lsb
    return u


def leak_step(pa, pb, va, vb, p0, krt, leak_a, leak_b, leak_ab, h):
    """The chamber pressures after a sub-step ``h`` of laminar leakage (conductances in kg/(s·Pa)),
    exact for the sub-step's chamber volumes ``va``, ``vb``. Returns (pa, pb)."""
    if leak_a > 0.0:
        pa = p0 + (pa - p0) * math.exp(-krt * leak_a * h / va)
    if leak_b > 0.0:
        pb = p0 + (pb - p0) * math.exp(-krt * leak_b * h / vb)
    if leak_ab > 0.0:
        kept = pa * va + pb * vb
        diff = (pa - pb) * math.exp(-krt * leak_ab * (1.0 / va + 1.0 / vb) * h)
        total = va + vb
        pa = (kept + vb * diff) / total
        pb = (kept - va * diff) / total
    return pa, pb
