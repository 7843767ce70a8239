"""The compiled closed loop: the plant, the valve models, the friction models, the sensor chain,
the controllers and the trajectories of the built-in plugins, and the executor's guards, in one
numba kernel.

Every function here is a twin of a Python method and repeats its arithmetic operation for
operation, in the same order (IEEE doubles, no fast-math, no fused multiply-add), so the fast
path gives the plain path's numbers bit for bit. The Python method each one mirrors is named in
its docstring; change both together. Configuration arrives in flat float arrays whose layouts are
the index constants below (filled by :mod:`pneumo_cli.fast.twin`), so one compiled kernel serves
every combination of plugins and is compiled once per machine (``cache=True``).
"""

from __future__ import annotations

import math
import platform
from typing import Any, Callable, cast

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

JIT: dict[str, Any] = dict(cache=True, error_model="numpy", nogil=True)
#: On x86-64, llvm.readcyclecounter reads the time-stamp counter (rdtsc), which ticks at one
#: constant rate on every core where the CPU has an invariant TSC (constant_tsc and nonstop_tsc in
#: /proc/cpuinfo; Intel and AMD CPUs since about 2008). Elsewhere (ARM's cycle counter traps in
#: user space on Linux) the kernel reads 0 and the run is not timed per tick.
CYCLE_COUNTER = platform.machine().lower() in ("x86_64", "amd64")

from pneumo_cli import rig as _rig  # noqa: E402  (the rig effects' laws: compiled here from their one source)
from pneumo_cli.fast import steps as _steps  # noqa: E402,F401  (silences numba's note on first-class functions)
from pneumo_cli.fast.layout import *  # noqa: F401,F403,E402  (module globals are compile-time constants)

# The rig-grade effects are not twins: numba compiles the very functions the simulator backend calls.
# (numba's cache keys on this file: after editing pneumo_cli/rig.py, touch this one too.)
rig_delay = njit(**JIT)(_rig.delay)
rig_quantise = njit(**JIT)(_rig.quantise)
rig_lag_step = njit(**JIT)(_rig.lag_step)
rig_leak_step = njit(**JIT)(_rig.leak_step)


@njit(**JIT)
def py_max(a, b):
    """Python's ``max(a, b)`` (the first argument unless the second is greater: NaN stays where it is)."""
    return b if b > a else a


@njit(**JIT)
def py_min(a, b):
    return b if b < a else a


# --- valves ------------------------------------------------------------------------------------


@njit(**JIT)
def sectional_low(w, u, p):
    """SectionalValve._low"""
    area = ((w[S_L3] * u + w[S_L2]) * u + w[S_L1]) * u + w[S_L0]
    if area <= 0.0:
        return 0.0
    dp = w[S_PF1] * u + w[S_PF0] - p
    if dp <= 0.0:
        return 0.0
    return area * dp * math.sqrt(dp)


@njit(**JIT)
def opening_pressure_factor(kind, w, p):
    """NozzleValve / Iso6358Valve.pressure_factor"""
    if w[V_CHARGING] != 0.0:
        pu, pd = w[V_PS], p
    else:
        pu, pd = p, w[V_P0]
    if pu <= pd:
        return 0.0
    if kind == NOZZLE:
        r = pd / pu
        if r <= w[N_CRIT]:
            return pu * w[N_CHOKED]
        y = r ** w[N_INV_K]
        return pu * math.sqrt(w[N_SUBSONIC] * y * (y - r))
    r = pd / pu
    b = w[I_B]
    if r <= b:
        psi = 1.0
    elif r <= w[I_LAM]:
        t = (r - b) * w[I_INV_1MB]
        psi = math.sqrt(1.0 - t * t)
    elif r < 1.0:
        psi = w[I_LAM_SLOPE] * (1.0 - r)
    else:
        psi = 0.0
    return w[I_GAIN] * pu * psi


@njit(**JIT)
def valve_flow(kind, w, u, p):
    """``flow(u, p)`` of the valve models (the bipolynomial's is never used by the loop)."""
    if kind == SECTIONAL:
        if u <= w[V_DZ]:
            return 0.0
        if u > w[V_UMAX]:
            u = w[V_UMAX]
        if w[V_CHARGING] != 0.0:
            if p >= w[V_PS]:
                return 0.0
            if u <= w[S_BREAK]:
                m = sectional_low(w, u, p)
            else:
                area = w[S_H1] * u + w[S_H0]
                if area <= 0.0:
                    return 0.0
                m = area * math.sqrt(w[V_PS] - p)
        else:
            if p <= w[V_P0]:
                return 0.0
            area = w[S_H1] * u + w[S_H0]
            if area <= 0.0:
                return 0.0
            m = area * math.sqrt(p - w[V_P0])
        cap = w[V_CAP]
        return cap if m > cap else m
    if kind == NOZZLE or kind == ISO6358:
        if u <= w[V_DZ]:
            return 0.0
        g = opening_pressure_factor(kind, w, p)
        if g <= 0.0:
            return 0.0
        if u >= w[V_UMAX]:
            x = 1.0
        else:
            x = (u - w[V_DZ]) * w[O_INV_SPAN]
            if w[O_LINEAR] == 0.0:
                x = x ** w[O_EXP]
        m = w[O_SCALE] * x * g
        cap = w[V_CAP]
        return cap if m > cap else m
    if kind == IDEAL:
        if u <= 0.0:
            return 0.0
        if w[V_CHARGING] != 0.0:
            if p >= w[V_PS]:
                return 0.0
        elif p <= w[V_P0]:
            return 0.0
        if u > w[V_UMAX]:
            u = w[V_UMAX]
        return w[D_GAIN] * u
    return math.nan


@njit(**JIT)
def hold_valve(kind, w, u, held):
    """Plant._flow_at: what the plant keeps of a valve for one held voltage (BipolynomialValve.flow_at
    collapses the fit to a quadratic in P; the others evaluate ``flow(u, p)``)."""
    held[0] = u
    if kind != BIPOLYNOMIAL:
        held[1] = 1.0
        return
    if u <= w[V_DZ]:
        held[1] = 0.0  # None: shut at every pressure
        return
    held[1] = 1.0
    if u > w[V_UMAX]:
        u = w[V_UMAX]
    a, b, c, d, e, f, g, h, i = w[6], w[7], w[8], w[9], w[10], w[11], w[12], w[13], w[14]
    held[2] = a + (d + g * u) * u
    held[3] = b + (e + h * u) * u
    held[4] = c + (f + i * u) * u
    held[5] = d + 2.0 * g * u
    held[6] = e + 2.0 * h * u
    held[7] = f + 2.0 * i * u


# A held valve as one tuple of floats: its 20 parameters, then what hold_valve kept (u, active,
# m0, m1, m2, s0, s1, s2). Tuples pass by value; array arguments cost ~25 ns a call in numba.
H_U, H_ACTIVE, H_M0, H_M1, H_M2, H_S0, H_S1, H_S2 = 20, 21, 22, 23, 24, 25, 26, 27


@njit(**JIT)
def pack_valve(w, held):
    return (w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8], w[9], w[10], w[11], w[12], w[13], w[14],
            w[15], w[16], w[17], w[18], w[19], held[0], held[1], held[2], held[3], held[4], held[5], held[6],
            held[7])


@njit(**JIT)
def held_flow(kind, t, p):
    """``q(p)`` of Plant.advance: the held valve's flow at pressure ``p`` (0 for a shut one)."""
    if t[H_ACTIVE] == 0.0:
        return 0.0
    if kind != BIPOLYNOMIAL:
        return valve_flow(kind, t, t[H_U], p)
    if t[V_CHARGING] != 0.0:
        if p >= t[V_PS]:
            return 0.0
    elif p <= t[V_P0]:
        return 0.0
    if t[H_S0] + (t[H_S1] + t[H_S2] * p) * p < -1e-12 * abs(t[9] + (t[10] + t[11] * p) * p):
        return 0.0
    m = t[H_M0] + (t[H_M1] + t[H_M2] * p) * p
    if m <= 0.0:
        return 0.0
    cap = t[V_CAP]
    return cap if m > cap else m


@njit(**JIT)
def voltage_for(kind, w, flow, p):
    """``voltage_for(flow, p)`` of the valve models (the back-solve of 3.4.3)."""
    dz = w[V_DZ]
    umax = w[V_UMAX]
    charging = w[V_CHARGING] != 0.0
    if kind == BIPOLYNOMIAL:
        if flow <= 0.0:
            return dz
        if charging:
            if p >= w[V_PS]:
                return dz
        elif p <= w[V_P0]:
            return dz
        if flow >= w[V_CAP]:
            return umax
        c2 = w[12] + (w[13] + w[14] * p) * p
        c1 = w[9] + (w[10] + w[11] * p) * p
        c0 = w[6] + (w[7] + w[8] * p) * p - flow
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc < 0.0:
            u = -c1 / (2.0 * c2)
        else:
            sq = math.sqrt(disc)
            if c1 >= 0.0:
                den = c1 + sq
                if den <= 0.0:
                    return umax if c0 < 0.0 else dz
                u = -2.0 * c0 / den
            elif c2 > 0.0:
                u = (sq - c1) / (2.0 * c2)
            else:
                return umax
        if u < dz:
            return dz
        if u > umax:
            return umax
        return u
    if kind == SECTIONAL:
        if flow <= 0.0:
            return dz
        if charging:
            if p >= w[V_PS]:
                return dz
            if flow >= w[V_CAP]:
                return umax
            top = w[S_U1TOP]
            if top > dz and flow <= sectional_low(w, top, p):
                lo = dz
                hi = top
                for _ in range(BISECTION_STEPS):
                    mid = 0.5 * (lo + hi)
                    if sectional_low(w, mid, p) < flow:
                        lo = mid
                    else:
                        hi = mid
                return 0.5 * (lo + hi)
            if top >= umax:
                return umax
            u = (flow / math.sqrt(w[V_PS] - p) - w[S_H0]) / w[S_H1]
            low = top if top > dz else dz
        else:
            if p <= w[V_P0]:
                return dz
            if flow >= w[V_CAP]:
                return umax
            u = (flow / math.sqrt(p - w[V_P0]) - w[S_H0]) / w[S_H1]
            low = dz
        if u < low:
            return low
        if u > umax:
            return umax
        return u
    if kind == NOZZLE or kind == ISO6358:
        if flow <= 0.0:
            return dz
        g = opening_pressure_factor(kind, w, p)
        if g <= 0.0:
            return dz
        if flow >= w[V_CAP]:
            return umax
        x = flow / (w[O_SCALE] * g)
        if x >= 1.0:
            return umax
        if w[O_LINEAR] == 0.0:
            x = x ** w[O_INV_EXP]
        return dz + w[O_SPAN] * x
    if kind == IDEAL:
        if flow <= 0.0:
            return 0.0
        if charging:
            if p >= w[V_PS]:
                return 0.0
        elif p <= w[V_P0]:
            return 0.0
        u = flow * w[D_INV_GAIN]
        return umax if u > umax else u
    return math.nan


# --- plant -------------------------------------------------------------------------------------


# The plant's constants as one tuple (see above: no array arguments in the sub-step loop).
(P_AREA_A, P_AREA_B, P_STROKE, P_DEAD_A, P_DEAD_B, P_KAPPA, P_KRT, P_P0ROD, P_LOAD, P_INV_MASS, P_BREAKAWAY,
 P_STICK_V, P_FC, P_EXCESS, P_INV_VS, P_FV, P_SIGMA0, P_SIGMA1, P_DYNAMIC) = range(19)


@njit(**JIT)
def plant_constants(c):
    return (c[C_AREA_A], c[C_AREA_B], c[C_STROKE], c[C_DEAD_A], c[C_DEAD_B], c[C_KAPPA], c[C_KRT], c[C_P0ROD],
            c[C_LOAD], c[C_INV_MASS], c[C_BREAKAWAY], c[C_STICK_V], c[C_FC], c[C_EXCESS], c[C_INV_VS], c[C_FV],
            c[C_SIGMA0], c[C_SIGMA1], c[C_DYNAMIC])


@njit(**JIT)
def rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y, v, pa, pb, z, mode):
    """The closures ``rates`` of Plant._make_rates (static and dynamic friction)."""
    area_a = pc[P_AREA_A]
    area_b = pc[P_AREA_B]
    va = area_a * y + pc[P_DEAD_A]
    vb = area_b * (pc[P_STROKE] - y) + pc[P_DEAD_B]
    ma = held_flow(k0, t0, pa) - held_flow(k1, t1, pa)
    mb = held_flow(k2, t2, pb) - held_flow(k3, t3, pb)
    krt = pc[P_KRT]
    dpa = (krt * ma - pc[P_KAPPA] * area_a * pa * v) / va
    dpb = (krt * mb + pc[P_KAPPA] * area_b * pb * v) / vb
    if mode == 0.0:
        return 0.0, 0.0, dpa, dpb, 0.0
    inv_vs = pc[P_INV_VS]
    if pc[P_DYNAMIC] != 0.0:
        x = v * inv_vs
        g = pc[P_FC] + pc[P_EXCESS] * math.exp(-x * x)
        dz = v - pc[P_SIGMA0] * abs(v) * z / g
        friction = pc[P_SIGMA0] * z + pc[P_SIGMA1] * dz + pc[P_FV] * v
        force = pa * area_a - pb * area_b - pc[P_P0ROD] - pc[P_LOAD] - friction
        return v, force * pc[P_INV_MASS], dpa, dpb, dz
    x = v * inv_vs
    friction = mode * (pc[P_FC] + pc[P_EXCESS] * math.exp(-x * x)) + pc[P_FV] * v
    force = pa * area_a - pb * area_b - pc[P_P0ROD] - pc[P_LOAD] - friction
    return v, force * pc[P_INV_MASS], dpa, dpb, 0.0


@njit(**JIT)
def end_stops_and_sticking(pc, y, v, pa, pb, mode, dynamic, offset):
    """The end-stop and stick/slip rules after each sub-step of Plant.advance."""
    stroke = pc[P_STROKE]
    area_a = pc[P_AREA_A]
    area_b = pc[P_AREA_B]
    if y < 0.0 or y > stroke:
        clamped = 0.0 if y < 0.0 else stroke
        kappa = pc[P_KAPPA]
        pa *= ((area_a * y + pc[P_DEAD_A]) / (area_a * clamped + pc[P_DEAD_A])) ** kappa
        pb *= ((area_b * (stroke - y) + pc[P_DEAD_B]) / (area_b * (stroke - clamped) + pc[P_DEAD_B])) ** kappa
        y = clamped
    if y <= 0.0:
        if v < 0.0:
            v = 0.0
            mode = 0.0
    elif y >= stroke:
        if v > 0.0:
            v = 0.0
            mode = 0.0
    if not dynamic and mode != 0.0:
        reversed_ = v * mode <= 0.0
        stick_velocity = pc[P_STICK_V]
        if reversed_ or -stick_velocity < v < stick_velocity:
            breakaway = pc[P_BREAKAWAY]
            f_ext = pa * area_a - pb * area_b - offset
            if -breakaway <= f_ext <= breakaway:
                mode = 0.0
                v = 0.0
            elif reversed_:
                mode = 1.0 if f_ext > 0.0 else -1.0
                v = 0.0
    return y, v, pa, pb, mode


@njit(**JIT)
def advance(c, kinds, valves, held, s):
    """Plant.advance over one loop period with the held voltages s[S_U1..S_U4]."""
    advance_held(c, kinds, valves, held, s, s[S_U1], s[S_U2], s[S_U3], s[S_U4], int(c[C_STEPS]), c[C_H])


@njit(**JIT)
def rig_tick(c, kinds, valves, held, s):
    """SimBackend._rig_tick: one loop period of the rig-grade plant with the command s[S_U1..S_U4]."""
    queue = s[S_RIG_QUEUE:S_RIG_QUEUE + RIG_QUEUE_WIDTH]
    u1, u2, u3, u4 = rig_delay(queue, int(c[C_RIG_LATENCY]), s[S_U1], s[S_U2], s[S_U3], s[S_U4])
    lsb = c[C_RIG_LSB]
    u1, u2, u3, u4 = rig_quantise(u1, lsb), rig_quantise(u2, lsb), rig_quantise(u3, lsb), rig_quantise(u4, lsb)
    steps = int(c[C_STEPS])
    h = c[C_H]
    if c[C_RIG_PER_SUBSTEP] == 0.0:
        advance_held(c, kinds, valves, held, s, u1, u2, u3, u4, steps, h)
        return
    order = int(c[C_RIG_ORDER])
    lag = (c[C_RIG_LAG], c[C_RIG_LAG + 1], c[C_RIG_LAG + 2], c[C_RIG_LAG + 3], c[C_RIG_LAG + 4], c[C_RIG_LAG + 5])
    rate_step = c[C_RIG_RATE]
    leak_a, leak_b, leak_ab = c[C_RIG_LEAK_A], c[C_RIG_LEAK_B], c[C_RIG_LEAK_AB]
    leaky = leak_a > 0.0 or leak_b > 0.0 or leak_ab > 0.0
    ue, ued = S_RIG_UE, S_RIG_UED
    for _ in range(steps):
        if order:
            s[ue], s[ued] = rig_lag_step(order, lag, rate_step, u1, s[ue], s[ued])
            s[ue + 1], s[ued + 1] = rig_lag_step(order, lag, rate_step, u2, s[ue + 1], s[ued + 1])
            s[ue + 2], s[ued + 2] = rig_lag_step(order, lag, rate_step, u3, s[ue + 2], s[ued + 2])
            s[ue + 3], s[ued + 3] = rig_lag_step(order, lag, rate_step, u4, s[ue + 3], s[ued + 3])
        else:
            s[ue], s[ue + 1], s[ue + 2], s[ue + 3] = u1, u2, u3, u4
        advance_held(c, kinds, valves, held, s, s[ue], s[ue + 1], s[ue + 2], s[ue + 3], 1, h)
        if leaky:
            y = s[S_Y]
            s[S_PA], s[S_PB] = rig_leak_step(s[S_PA], s[S_PB], c[C_AREA_A] * y + c[C_DEAD_A],
                                             c[C_AREA_B] * (c[C_STROKE] - y) + c[C_DEAD_B], c[C_RIG_P0], c[C_KRT],
                                             leak_a, leak_b, leak_ab, h)


@njit(**JIT)
def advance_held(c, kinds, valves, held, s, u1, u2, u3, u4, steps, h):
    """Plant.advance over ``steps`` sub-steps of ``h`` with the voltages u1..u4 held."""
    hold_valve(kinds[0], valves[0], u1, held[0])
    hold_valve(kinds[1], valves[1], u2, held[1])
    hold_valve(kinds[2], valves[2], u3, held[2])
    hold_valve(kinds[3], valves[3], u4, held[3])
    pc = plant_constants(c)
    k0, k1, k2, k3 = kinds[0], kinds[1], kinds[2], kinds[3]
    t0 = pack_valve(valves[0], held[0])
    t1 = pack_valve(valves[1], held[1])
    t2 = pack_valve(valves[2], held[2])
    t3 = pack_valve(valves[3], held[3])
    stroke = pc[P_STROKE]
    area_a = pc[P_AREA_A]
    area_b = pc[P_AREA_B]
    offset = pc[P_P0ROD] + pc[P_LOAD]
    breakaway = pc[P_BREAKAWAY]
    dynamic = pc[P_DYNAMIC] != 0.0
    integrator = int(c[C_INTEGRATOR])
    y, v, pa, pb, z, mode = s[S_Y], s[S_V], s[S_PA], s[S_PB], s[S_Z], s[S_MODE]
    if integrator == INTEGRATOR_RK2 and not dynamic:
        # Plant._advance_heun_static
        dead_a = pc[P_DEAD_A]
        dead_b = pc[P_DEAD_B]
        krt = pc[P_KRT]
        kaa = pc[P_KAPPA] * area_a
        kab = pc[P_KAPPA] * area_b
        p0_rod = pc[P_P0ROD]
        load = pc[P_LOAD]
        inv_mass = pc[P_INV_MASS]
        fc, excess, inv_vs, fv = pc[P_FC], pc[P_EXCESS], pc[P_INV_VS], pc[P_FV]
        h2 = 0.5 * h
        for _ in range(steps):
            if mode == 0.0:
                f_ext = pa * area_a - pb * area_b - offset
                if f_ext > breakaway and y < stroke:
                    mode = 1.0
                elif f_ext < -breakaway and y > 0.0:
                    mode = -1.0
            va = area_a * y + dead_a
            vb = area_b * (stroke - y) + dead_b
            ma = held_flow(k0, t0, pa) - held_flow(k1, t1, pa)
            mb = held_flow(k2, t2, pb) - held_flow(k3, t3, pb)
            dpa1 = (krt * ma - kaa * pa * v) / va
            dpb1 = (krt * mb + kab * pb * v) / vb
            if mode == 0.0:
                pae, pbe = pa + h * dpa1, pb + h * dpb1
                ma = held_flow(k0, t0, pae) - held_flow(k1, t1, pae)
                mb = held_flow(k2, t2, pbe) - held_flow(k3, t3, pbe)
                pa += h2 * (dpa1 + (krt * ma - kaa * pae * v) / va)
                pb += h2 * (dpb1 + (krt * mb + kab * pbe * v) / vb)
            else:
                x = v * inv_vs
                fr = mode * (fc + excess * math.exp(-x * x)) + fv * v
                dv1 = (pa * area_a - pb * area_b - p0_rod - load - fr) * inv_mass
                ye, ve, pae, pbe = y + h * v, v + h * dv1, pa + h * dpa1, pb + h * dpb1
                va = area_a * ye + dead_a
                vb = area_b * (stroke - ye) + dead_b
                ma = held_flow(k0, t0, pae) - held_flow(k1, t1, pae)
                mb = held_flow(k2, t2, pbe) - held_flow(k3, t3, pbe)
                x = ve * inv_vs
                fr = mode * (fc + excess * math.exp(-x * x)) + fv * ve
                dv2 = (pae * area_a - pbe * area_b - p0_rod - load - fr) * inv_mass
                y += h2 * (v + ve)
                v += h2 * (dv1 + dv2)
                pa += h2 * (dpa1 + (krt * ma - kaa * pae * ve) / va)
                pb += h2 * (dpb1 + (krt * mb + kab * pbe * ve) / vb)
            y, v, pa, pb, mode = end_stops_and_sticking(pc, y, v, pa, pb, mode, False, offset)
        s[S_Y], s[S_V], s[S_PA], s[S_PB], s[S_MODE] = y, v, pa, pb, mode
        return
    for _ in range(steps):
        if mode == 0.0:
            f_ext = pa * area_a - pb * area_b - offset
            if dynamic:
                if (y <= 0.0 and f_ext > 0.0) or (y >= stroke and f_ext < 0.0) or 0.0 < y < stroke:
                    mode = 1.0
            elif f_ext > breakaway and y < stroke:
                mode = 1.0
            elif f_ext < -breakaway and y > 0.0:
                mode = -1.0
        if integrator == INTEGRATOR_RK2 or integrator == INTEGRATOR_RK2_GENERIC:
            dy1, dv1, dpa1, dpb1, dz1 = rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y, v, pa, pb, z, mode)
            dy2, dv2, dpa2, dpb2, dz2 = rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y + h * dy1, v + h * dv1,
                                              pa + h * dpa1, pb + h * dpb1, z + h * dz1, mode)
            h2 = 0.5 * h
            y += h2 * (dy1 + dy2)
            v += h2 * (dv1 + dv2)
            pa += h2 * (dpa1 + dpa2)
            pb += h2 * (dpb1 + dpb2)
            z += h2 * (dz1 + dz2)
        elif integrator == INTEGRATOR_RK4:
            h2 = 0.5 * h
            dy1, dv1, dpa1, dpb1, dz1 = rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y, v, pa, pb, z, mode)
            dy2, dv2, dpa2, dpb2, dz2 = rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y + h2 * dy1, v + h2 * dv1,
                                              pa + h2 * dpa1, pb + h2 * dpb1, z + h2 * dz1, mode)
            dy3, dv3, dpa3, dpb3, dz3 = rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y + h2 * dy2, v + h2 * dv2,
                                              pa + h2 * dpa2, pb + h2 * dpb2, z + h2 * dz2, mode)
            dy4, dv4, dpa4, dpb4, dz4 = rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y + h * dy3, v + h * dv3,
                                              pa + h * dpa3, pb + h * dpb3, z + h * dz3, mode)
            h6 = h / 6.0
            y += h6 * (dy1 + 2.0 * (dy2 + dy3) + dy4)
            v += h6 * (dv1 + 2.0 * (dv2 + dv3) + dv4)
            pa += h6 * (dpa1 + 2.0 * (dpa2 + dpa3) + dpa4)
            pb += h6 * (dpb1 + 2.0 * (dpb2 + dpb3) + dpb4)
            z += h6 * (dz1 + 2.0 * (dz2 + dz3) + dz4)
        else:
            dy1, dv1, dpa1, dpb1, dz1 = rates(pc, k0, k1, k2, k3, t0, t1, t2, t3, y, v, pa, pb, z, mode)
            v += h * dv1
            y += h * (v if (dynamic or mode != 0.0) else 0.0)
            pa += h * dpa1
            pb += h * dpb1
            z += h * dz1
        y, v, pa, pb, mode = end_stops_and_sticking(pc, y, v, pa, pb, mode, dynamic, offset)
    s[S_Y], s[S_V], s[S_PA], s[S_PB], s[S_Z], s[S_MODE] = y, v, pa, pb, z, mode


@njit(**JIT)
def plant_accel(c, kinds, valves, held, s):
    """Plant.accel"""
    pc = plant_constants(c)
    t0 = pack_valve(valves[0], held[0])
    t1 = pack_valve(valves[1], held[1])
    t2 = pack_valve(valves[2], held[2])
    t3 = pack_valve(valves[3], held[3])
    return rates(pc, kinds[0], kinds[1], kinds[2], kinds[3], t0, t1, t2, t3, s[S_Y], s[S_V], s[S_PA], s[S_PB],
                 s[S_Z], s[S_MODE])[1]


# --- trajectories ------------------------------------------------------------------------------

TWO_PI = 2.0 * math.pi


@njit(**JIT)
def cycloid(t, rise_time, height):
    """trajectories.cycloid"""
    tau = t / rise_time
    w = TWO_PI / rise_time
    s, co = math.sin(w * t), math.cos(w * t)
    return (height * (tau - s / TWO_PI), height / rise_time * (1.0 - co), height / rise_time * w * s,
            height / rise_time * w * w * co)


@njit(**JIT)
def reference(c, t):
    """``at(t)`` of CycloidStep (start, height, rise), Ramp (start, speed), Sine (centre, amplitude,
    omega, half period), Hold (position)."""
    kind = int(c[C_TRAJ])
    if kind == TRAJ_STEP:
        start, height, rise = c[C_T0], c[C_T1], c[C_T2]
        if t <= 0.0:
            return start, 0.0, 0.0, 0.0
        if t >= rise:
            return start + height, 0.0, 0.0, 0.0
        y, v, a, j = cycloid(t, rise, height)
        return start + y, v, a, j
    if kind == TRAJ_RAMP:
        if t < 0.0:
            return c[C_T0], 0.0, 0.0, 0.0
        return c[C_T0] + c[C_T1] * t, c[C_T1], 0.0, 0.0
    if kind == TRAJ_SINE:
        centre, amp, w, half = c[C_T0], c[C_T1], c[C_T2], c[C_T3]
        trough = centre - amp
        if t <= 0.0:
            return trough, 0.0, 0.0, 0.0
        if t < half:
            y, v, a, j = cycloid(t, half, 2.0 * amp)
            return trough + y, v, a, j
        s, co = math.sin(w * t), math.cos(w * t)
        return centre - amp * co, amp * w * s, amp * w * w * co, -amp * w * w * w * s
    return c[C_T0], 0.0, 0.0, 0.0


# --- controllers -------------------------------------------------------------------------------


@njit(**JIT)
def steady_force(c, v):
    """_StribeckCurve.steady_force with the controller's friction model."""
    x = v * c[K_INV_VS]
    magnitude = c[K_FC] + c[K_EXCESS] * math.exp(-x * x)
    return (magnitude if v > 0.0 else -magnitude if v < 0.0 else 0.0) + c[K_FV] * v


@njit(**JIT)
def rate_update(c, s, x):
    """RateEstimator.update (VelocityObserver.update)"""
    if s[S_RATE_PRIMED] == 0.0:
        s[S_RATE_PREV] = x
        s[S_RATE_PRIMED] = 1.0
    rate = c[K_RATE_ALPHA] * s[S_RATE_RATE] + c[K_RATE_BETA] * (x - s[S_RATE_PREV]) * c[K_RATE_INV_DT]
    s[S_RATE_PREV] = x
    s[S_RATE_RATE] = rate
    return rate


@njit(**JIT)
def friction_feedforward(c, s, v_d, a_d, f_ext):
    """FrictionFeedforward.update (its derivative left in s[S_FF_DERIV])."""
    v_th = c[K_VTH]
    mode = int(c[K_RATE_MODE])
    if v_d > v_th or v_d < -v_th:
        ff = steady_force(c, v_d)
        branch = 1.0 if v_d > 0.0 else -1.0
        if mode == RATE_OFF:
            s[S_FF_DERIV] = 0.0
        else:
            x = v_d * c[K_INV_VS]
            e = c[K_EXCESS] * math.exp(-x * x) * 2.0 * x * c[K_INV_VS]
            slope = c[K_FV] - e if v_d > 0.0 else c[K_FV] + e
            s[S_FF_DERIV] = slope * a_d
        if s[S_FF_BRANCH] != branch:
            s[S_FF_BRANCH] = branch
            s[S_RATE_PRIMED] = 0.0
        return ff
    fs = c[K_FS]
    ff = fs if f_ext >= fs else -fs if f_ext <= -fs else f_ext
    if s[S_FF_BRANCH] != 0.0:
        s[S_FF_BRANCH] = 0.0
        s[S_RATE_PRIMED] = 0.0
    s[S_FF_DERIV] = rate_update(c, s, ff) if mode == RATE_NUMERIC else 0.0
    return ff


@njit(**JIT)
def distribute(c, kinds, valves, flow_a, flow_b, pa, pb, out):
    """FlowDistributor.distribute over the controller's valve models (rows 4..7)."""
    if flow_a > 0.0:
        u = voltage_for(kinds[4], valves[4], flow_a, pa)
        out[0] = 0.0 if u < 0.0 else c[K_UMAX1] if u > c[K_UMAX1] else u
        out[1] = c[K_CLOSED2]
    else:
        out[0] = c[K_CLOSED1]
        u = voltage_for(kinds[5], valves[5], -flow_a, pa)
        out[1] = 0.0 if u < 0.0 else c[K_UMAX2] if u > c[K_UMAX2] else u
    if flow_b > 0.0:
        u = voltage_for(kinds[6], valves[6], flow_b, pb)
        out[2] = 0.0 if u < 0.0 else c[K_UMAX3] if u > c[K_UMAX3] else u
        out[3] = c[K_CLOSED4]
    else:
        out[2] = c[K_CLOSED3]
        u = voltage_for(kinds[7], valves[7], -flow_b, pb)
        out[3] = 0.0 if u < 0.0 else c[K_UMAX4] if u > c[K_UMAX4] else u


@njit(**JIT)
def compiled_control(c, kinds, valves, s, t, ry, rv, ra, rj, y, v, a, pa, pb, out, custom):
    """A third-party controller's compiled step (``custom``: the step, its parameters, its state;
    pneumo_cli/fast/steps.py); the command goes to ``out``."""
    step, params, state = custom
    if not step(params, state, t, ry, rv, ra, rj, y, v, a, pa, pb, out):  # it raised: stop, as the executor does
        s[S_STEP_RAISED] = 1.0
        out[0] = out[1] = out[2] = out[3] = math.nan
        return
    if c[C_CTRL] == CTRL_COMPILED_FLOWS:  # FlowDistributor.distribute of the controller's own valve models
        distribute(c, kinds, valves, out[0], out[1], pa, pb, out)


@njit(**JIT)
def control(c, kinds, valves, s, t, ry, rv, ra, rj, y, v, a, pa, pb, out):
    """``step`` of the five built-in controllers; the command goes to ``out``."""
    kind = int(c[C_CTRL])
    k = C_K
    if kind == CTRL_PVA:
        u = (c[k] * (ry - y) - c[k + 1] * v - c[k + 2] * a + c[k + 3] * rv + c[k + 4] * ra)
        u = u + c[k + 5] if u >= 0.0 else u - c[k + 5]
        umax = c[k + 6]
        if u >= 0.0:
            wv = umax if u > umax else u
            out[0] = wv
            out[3] = wv
            out[1] = 0.0
            out[2] = 0.0
        else:
            wv = -u
            wv = umax if wv > umax else wv
            out[0] = 0.0
            out[3] = 0.0
            out[1] = wv
            out[2] = wv
        return
    if kind == CTRL_CLIPPED_SINE:
        sv = c[k] * math.sin(c[k + 1] * t)
        umax = c[k + 3]
        extend = py_min(py_max(c[k + 2] + sv, 0.0), umax)
        retract = py_min(py_max(c[k + 2] - sv, 0.0), umax)
        out[0] = extend
        out[3] = extend
        out[1] = retract
        out[2] = retract
        return
    if kind == CTRL_VALVE_STEP:
        out[0] = out[1] = out[2] = out[3] = 0.0
        if t >= c[k + 2]:
            out[int(c[k]) - 1] = c[k + 1]
        return
    m = c[K_MASS]
    area_a = c[K_AREA_A]
    area_b = c[K_AREA_B]
    force_offset = c[K_FORCE_OFFSET]
    f_ext = pa * area_a - pb * area_b - force_offset
    if kind == CTRL_INVERSE_DYNAMICS:
        lam, ks, lam_a, lam_b = c[K_G1], c[K_G2], c[K_G3], c[K_G4]
        e = ry - y
        ed = rv - v
        edd = ra - a
        sl = ed + lam * e
        f_hat = friction_feedforward(c, s, rv, ra, f_ext)
        force = m * (ra + lam * ed) + ks * sl + f_hat + force_offset
        force_rate = m * (rj + lam * edd) + ks * (edd + lam * ed) + s[S_FF_DERIV]
        ga, gb = c[K_GA], c[K_GB]
        pa_d = c[K_PA0] + ga * force
        pb_d = c[K_PB0] - gb * force
        dpa = ga * force_rate
        dpb = -gb * force_rate
        inv_krt = c[K_INV_KRT]
        va = area_a * y + c[K_DEAD_A]
        vb = c[K_AB_L_VB0] - area_b * y
        flow_a = c[K_AA_RT] * v * pa + va * inv_krt * (dpa + lam_a * (pa_d - pa))
        flow_b = -c[K_AB_RT] * v * pb + vb * inv_krt * (dpb + lam_b * (pb_d - pb))
        distribute(c, kinds, valves, flow_a, flow_b, pa, pb, out)
        return
    # backstepping
    k1, k2, k3, k4, g12 = c[K_G1], c[K_G2], c[K_G3], c[K_G4], c[K_G5]
    z1 = ry - y
    z1d = rv - v
    z1dd = ra - a
    z2 = k1 * z1 + z1d
    z2d = k1 * z1d + z1dd
    beta = ra + k1 * z1d + g12 * z1 + k2 * z2
    beta_d = rj + k1 * z1dd + g12 * z1d + k2 * z2d
    f_hat = friction_feedforward(c, s, rv, ra, f_ext)
    force = m * beta + f_hat + force_offset
    force_rate = m * beta_d + s[S_FF_DERIV]
    ga, gb = c[K_GA], c[K_GB]
    pa_d = c[K_PA0] + ga * force
    pb_d = c[K_PB0] - gb * force
    dpa = ga * force_rate
    dpb = -gb * force_rate
    inv_krt = c[K_INV_KRT]
    va = area_a * y + c[K_DEAD_A]
    vb = c[K_AB_L_VB0] - area_b * y
    cross_a, cross_b = c[K_G6], c[K_G6 + 1]
    flow_a = va * inv_krt * (k3 * (pa_d - pa) + cross_a * z2 + dpa) + c[K_AA_RT] * v * pa
    flow_b = vb * inv_krt * (k4 * (pb_d - pb) - cross_b * z2 + dpb) - c[K_AB_RT] * v * pb
    distribute(c, kinds, valves, flow_a, flow_b, pa, pb, out)


# --- sensor chain ------------------------------------------------------------------------------


@njit(**JIT)
def sos_update(sos, state, nsec, x):
    """StreamingSos.update"""
    for i in range(nsec):
        b0, b1, b2, a1, a2 = sos[i, 0], sos[i, 1], sos[i, 2], sos[i, 4], sos[i, 5]
        y = b0 * x + state[i, 0]
        state[i, 0] = b1 * x - a1 * y + state[i, 1]
        state[i, 1] = b2 * x - a2 * y
        x = y
    return x


# --- the loop ----------------------------------------------------------------------------------


@intrinsic
def _cycle_counter(typingctx):
    """The CPU's cycle counter (``llvm.readcyclecounter``), or 0 where there is none to read."""

    def codegen(context, builder, signature, args):
        if not CYCLE_COUNTER:
            return context.get_constant(types.int64, 0)
        counter = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), []),
                                                 "llvm.readcyclecounter")
        return builder.call(counter, [])

    return types.int64(), codegen


cycles = cast(Callable[[], int], _cycle_counter)  # as compiled code calls it: no typing context


@njit(cache=True, nogil=True)
def read_cycles():
    """:func:`cycles` from Python: a calibration point against ``time.perf_counter_ns``."""
    return cycles()


@njit(**JIT)
def run_ticks(c, kinds, valves, sos, zi, fstate, noise, s, held, log, k_start, k_end, custom, timed):
    """Ticks ``k_start`` to ``k_end`` of executor.run_loop on a virtual clock: read (SimBackend.read),
    estimate (SensorChain.update), reference, control, guard and clamp, write (Plant.advance),
    record into column ``k`` of ``log`` (one row per logged quantity, in recorder.COLUMNS order). Returns (ticks recorded, stop code); the state stays in ``s``.
    ``custom`` is a third-party controller's compiled step with its parameters and state (see :func:`compiled_control`).

    ``timed``: the read, compute and write rows get each tick's cycle counts at the plain loop's
    timer points (before the read, after it, after the clamps, after the write), which the caller
    turns into microseconds; otherwise NaN."""
    out = np.empty(4)
    third_party = c[C_CTRL] >= CTRL_COMPILED_VOLTAGES  # a compiled step (``custom``) instead of the built-in laws
    period = c[C_PERIOD]
    u1max, u2max, u3max, u4max = c[C_UMAX1], c[C_UMAX2], c[C_UMAX3], c[C_UMAX4]
    y_min, y_max, p_max = c[C_YMIN], c[C_YMAX], c[C_PMAX]
    y_low, y_high, p_low, p_high = c[C_PY_LOW], c[C_PY_HIGH], c[C_PP_LOW], c[C_PP_HIGH]
    rail, rail_ticks = c[C_RAIL], c[C_RAIL_TICKS]
    sensors = int(c[C_SENSORS])
    nsec = int(c[C_NSEC])
    lsb = c[C_LSB]
    ticks = 0
    for k in range(k_start, k_end):
        t = k * period
        if timed:
            c0 = cycles()
        # read
        ty, tv, tpa, tpb = s[S_Y], s[S_V], s[S_PA], s[S_PB]
        y_v = (ty - c[C_BY_OFF]) / c[C_BY_GAIN]
        pa_v = (tpa - c[C_BPA_OFF]) / c[C_BPA_GAIN]
        pb_v = (tpb - c[C_BPB_OFF]) / c[C_BPB_GAIN]
        if sensors == SENSORS_FULL:
            r = int(s[S_READS])
            s[S_PHASE0] += c[C_STEP0]
            y_v += c[C_TONE0] * math.sin(s[S_PHASE0]) + noise[r, 0]
            if lsb:
                y_v = round(y_v / lsb) * lsb
            s[S_PHASE1] += c[C_STEP1]
            pa_v += c[C_TONE1] * math.sin(s[S_PHASE1]) + noise[r, 1]
            if lsb:
                pa_v = round(pa_v / lsb) * lsb
            s[S_PHASE2] += c[C_STEP2]
            pb_v += c[C_TONE2] * math.sin(s[S_PHASE2]) + noise[r, 2]
            if lsb:
                pb_v = round(pb_v / lsb) * lsb
            s[S_READS] = r + 1
        if timed:
            c1 = cycles()
        # estimate
        if sensors == SENSORS_IDEAL:
            ey, ev, ea, epa, epb = ty, tv, plant_accel(c, kinds, valves, held, s), tpa, tpb
        else:
            ey = c[C_CY_GAIN] * y_v + c[C_CY_OFF]
            epa = c[C_CPA_GAIN] * pa_v + c[C_CPA_OFF]
            epb = c[C_CPB_GAIN] * pb_v + c[C_CPB_OFF]
            if s[S_STARTED] == 0.0:
                s[S_VEL_PREV] = ey
                s[S_VEL_VALUE] = 0.0
                s[S_ACC_PREV] = 0.0
                s[S_ACC_VALUE] = 0.0
                if sensors == SENSORS_FULL:
                    for i in range(nsec):
                        fstate[0, i, 0] = zi[i, 0] * ey
                        fstate[0, i, 1] = zi[i, 1] * ey
                        fstate[1, i, 0] = zi[i, 0] * epa
                        fstate[1, i, 1] = zi[i, 1] * epa
                        fstate[2, i, 0] = zi[i, 0] * epb
                        fstate[2, i, 1] = zi[i, 1] * epb
                s[S_STARTED] = 1.0
            if sensors == SENSORS_FULL:
                ey = sos_update(sos, fstate[0], nsec, ey)
                epa = sos_update(sos, fstate[1], nsec, epa)
                epb = sos_update(sos, fstate[2], nsec, epb)
            alpha = c[C_OBS_ALPHA]
            inv_dt = c[C_OBS_INV_DT]
            ev = alpha * s[S_VEL_VALUE] + (1.0 - alpha) * (ey - s[S_VEL_PREV]) * inv_dt
            s[S_VEL_PREV] = ey
            s[S_VEL_VALUE] = ev
            ea = alpha * s[S_ACC_VALUE] + (1.0 - alpha) * (ev - s[S_ACC_PREV]) * inv_dt
            s[S_ACC_PREV] = ev
            s[S_ACC_VALUE] = ea
        ry, rv, ra, rj = reference(c, t)
        if third_party:
            compiled_control(c, kinds, valves, s, t, ry, rv, ra, rj, ey, ev, ea, epa, epb, out, custom)
        else:
            control(c, kinds, valves, s, t, ry, rv, ra, rj, ey, ev, ea, epa, epb, out)
        u1, u2, u3, u4 = out[0], out[1], out[2], out[3]
        stop = RUNNING
        if not (math.isfinite(u1) and math.isfinite(u2) and math.isfinite(u3) and math.isfinite(u4)):
            stop = STOP_STEP_RAISED if s[S_STEP_RAISED] != 0.0 else STOP_COMMAND
        elif not (math.isfinite(ey) and math.isfinite(ev) and math.isfinite(ea) and math.isfinite(epa)
                  and math.isfinite(epb)):
            stop = STOP_ESTIMATE
        elif ey < y_low or ey > y_high:
            stop = STOP_IMPLAUSIBLE_Y
        elif epa < p_low or epa > p_high or epb < p_low or epb > p_high:
            stop = STOP_IMPLAUSIBLE_P
        elif ey < y_min or ey > y_max:
            stop = STOP_POSITION
        elif epa > p_max or epb > p_max:
            stop = STOP_PRESSURE
        else:
            if -rail < pa_v < rail and -rail < pb_v < rail and -rail < y_v < rail:
                s[S_PINNED] = 0.0
            else:
                s[S_PINNED] += 1.0
                if s[S_PINNED] >= rail_ticks:
                    stop = STOP_RAIL
        log[0, k], log[1, k], log[2, k], log[3, k] = t, ry, rv, ra
        log[4, k], log[5, k], log[6, k], log[7, k], log[8, k] = ey, ev, ea, epa, epb
        log[13, k], log[14, k], log[15, k], log[16, k] = ty, tv, tpa, tpb
        log[17, k], log[18, k], log[19, k] = y_v, pa_v, pb_v
        log[23, k] = 0.0  # a virtual clock is never late
        ticks += 1
        if stop != RUNNING:
            log[9, k] = log[10, k] = log[11, k] = log[12, k] = math.nan
            if timed:  # the plain loop records no write on its stop tick
                log[20, k], log[21, k], log[22, k] = float(c1 - c0), float(cycles() - c1), 0.0
            else:
                log[20, k] = log[21, k] = log[22, k] = math.nan
            return ticks, stop
        s[S_U1] = 0.0 if u1 < 0.0 else u1max if u1 > u1max else u1
        s[S_U2] = 0.0 if u2 < 0.0 else u2max if u2 > u2max else u2
        s[S_U3] = 0.0 if u3 < 0.0 else u3max if u3 > u3max else u3
        s[S_U4] = 0.0 if u4 < 0.0 else u4max if u4 > u4max else u4
        if timed:
            c2 = cycles()
        if c[C_RIG] != 0.0:
            rig_tick(c, kinds, valves, held, s)
        else:
            advance(c, kinds, valves, held, s)
        if timed:
            c3 = cycles()
            log[20, k], log[21, k], log[22, k] = float(c1 - c0), float(c2 - c1), float(c3 - c2)
        else:
            log[20, k] = log[21, k] = log[22, k] = math.nan
        log[9, k], log[10, k], log[11, k], log[12, k] = s[S_U1], s[S_U2], s[S_U3], s[S_U4]
    return ticks, RUNNING


@njit(**JIT)
def count_overruns(compute_us, start, end, limit_us, overruns, consecutive, worst):
    """Budget.check over ticks ``start`` to ``end`` of the compute row: (overruns, consecutive, worst streak)."""
    for k in range(start, end):
        if compute_us[k] <= limit_us:
            consecutive = 0
        else:
            overruns += 1
            consecutive += 1
            if consecutive > worst:
                worst = consecutive
    return overruns, consecutive, worst


@njit(cache=True, error_model="numpy", parallel=True)
def run_batch(c, kinds, valves, sos, zi, fstate, noise, s, held, log, n_ticks, ticks_out, stop_out, custom):
    """Many runs of one configuration shape at once (scenario ``i`` in row ``i`` of every array),
    spread over the cores; each runs :func:`run_ticks` from tick 0 to ``n_ticks[i]``. ``custom``:
    one compiled step for every run, its parameters and state in row ``i``."""
    step, params, state = custom
    for i in prange(c.shape[0]):
        ticks, stop = run_ticks(c[i], kinds[i], valves[i], sos[i], zi[i], fstate[i], noise[i], s[i], held[i], log[i],
                                0, n_ticks[i], (step, params[i], state[i]), False)  # a batch keeps no per-tick timing
        ticks_out[i] = ticks
        stop_out[i] = stop


def warm_up() -> None:
    """Compile (or load from the cache) :func:`run_ticks` for the argument types every run uses."""
    from pneumo_cli.fast.layout import CONFIG_WIDTH, HELD_WIDTH, STATE_WIDTH, VALVE_WIDTH
    from pneumo_cli.fast.steps import no_controller

    run_ticks(np.zeros(CONFIG_WIDTH), np.zeros(8, dtype=np.int64), np.zeros((8, VALVE_WIDTH)), np.zeros((1, 6)),
              np.zeros((1, 2)), np.zeros((3, 1, 2)), np.zeros((0, 3)), np.zeros(STATE_WIDTH),
              np.zeros((4, HELD_WIDTH)), np.zeros((24, 0)), 0, 0, no_controller(), True)
    read_cycles()
    count_overruns(np.zeros(1), 0, 1, 1.0, 0, 0, 0)
