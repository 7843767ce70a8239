"""The plant: chamber pressures (3.3.10–3.3.13), motion (3.3.18–3.3.19), friction, end stops.

Integrated with a fixed sub-step inside each loop period, the valve command held (zero-order hold).
Friction stick/slip (docs/design.md, "Decisions"): the sliding direction is a mode held through a sub-step (never
``sign(v)`` inside an integration step); after each sub-step a velocity that reaches zero or reverses
sticks if |F_ext| ≤ Fs and reverses otherwise; a sliding piston slower than the stick velocity with
|F_ext| ≤ Fs sticks. End stops at 0 and L are inelastic and hold while F_ext pushes into them.
A dynamic friction model (LuGre) carries its bristle state instead of a mode.
"""

from __future__ import annotations

import math
from typing import Sequence, cast

from pneumo_cli.interfaces import DynamicFriction, FrictionModel, FrictionModelBase, StaticFriction, ValveModel, ValveModelBase
from pneumo_cli.physics import PlantConstants

STUCK = 0


# One integration sub-step of the state (y, v, pa, pb, z) under the friction mode held through it.
# Each takes the rates function, the state, the mode, the four held valve flows, the step h and
# whether the friction is dynamic, and returns the new state; the end stops and stick/slip are
# applied after it by Plant.advance.


def _heun_step(rates, y, v, pa, pb, z, mode, q1, q2, q3, q4, h, dynamic):
    dy1, dv1, dpa1, dpb1, dz1 = rates(y, v, pa, pb, z, mode, q1, q2, q3, q4)
    dy2, dv2, dpa2, dpb2, dz2 = rates(y + h * dy1, v + h * dv1, pa + h * dpa1, pb + h * dpb1, z + h * dz1, mode, q1, q2, q3, q4)
    h2 = 0.5 * h
    return (y + h2 * (dy1 + dy2), v + h2 * (dv1 + dv2), pa + h2 * (dpa1 + dpa2), pb + h2 * (dpb1 + dpb2),
            z + h2 * (dz1 + dz2))


def _rk4_step(rates, y, v, pa, pb, z, mode, q1, q2, q3, q4, h, dynamic):
    h2 = 0.5 * h
    dy1, dv1, dpa1, dpb1, dz1 = rates(y, v, pa, pb, z, mode, q1, q2, q3, q4)
    dy2, dv2, dpa2, dpb2, dz2 = rates(y + h2 * dy1, v + h2 * dv1, pa + h2 * dpa1, pb + h2 * dpb1, z + h2 * dz1, mode, q1, q2, q3, q4)
    dy3, dv3, dpa3, dpb3, dz3 = rates(y + h2 * dy2, v + h2 * dv2, pa + h2 * dpa2, pb + h2 * dpb2, z + h2 * dz2, mode, q1, q2, q3, q4)
    dy4, dv4, dpa4, dpb4, dz4 = rates(y + h * dy3, v + h * dv3, pa + h * dpa3, pb + h * dpb3, z + h * dz3, mode, q1, q2, q3, q4)
    h6 = h / 6.0
    return (
        y + h6 * (dy1 + 2.0 * (dy2 + dy3) + dy4),
        v + h6 * (dv1 + 2.0 * (dv2 + dv3) + dv4),
        pa + h6 * (dpa1 + 2.0 * (dpa2 + dpa3) + dpa4),
        pb + h6 * (dpb1 + 2.0 * (dpb2 + dpb3) + dpb4),
        z + h6 * (dz1 + 2.0 * (dz2 + dz3) + dz4),
    )


def _euler_step(rates, y, v, pa, pb, z, mode, q1, q2, q3, q4, h, dynamic):
    """Semi-implicit Euler: velocity first, position from the new velocity."""
    dy1, dv1, dpa1, dpb1, dz1 = rates(y, v, pa, pb, z, mode, q1, q2, q3, q4)
    v += h * dv1
    return y + h * (v if (dynamic or mode != STUCK) else 0.0), v, pa + h * dpa1, pb + h * dpb1, z + h * dz1


#: The ``integrator`` setting → its sub-step (rk2 is Heun's method).
STEPPERS = {"rk4": _rk4_step, "rk2": _heun_step, "euler": _euler_step}
INTEGRATORS = tuple(STEPPERS)


class Plant:
    """State: position ``y`` (m), velocity ``v`` (m/s), pressures ``pa``, ``pb`` (Pa, absolute),
    friction mode (0 stuck, ±1 sliding direction) or bristle deflection ``z`` (m)."""

    def __init__(
        self,
        constants: PlantConstants,
        valves: Sequence[ValveModel],
        friction: FrictionModel,
        substep_s: float = 1e-4,
        integrator: str = "rk4",
    ):
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
        if substep_s <= 0:
            raise ValueError("substep must be positive")
        self.constants = constants
        self.valves = list(valves)
        self.friction = friction
        self.substep = substep_s
        self.integrator = integrator
        self._step = STEPPERS[integrator]  # chosen once: no string compare inside the sub-step loop
        self.dynamic = bool(friction.dynamic)
        self._heun_static = integrator == "rk2" and not self.dynamic
        self.breakaway = friction.breakaway_force
        self.stick_velocity = FrictionModelBase.member(friction, "stick_velocity")
        self._rates = self._make_rates()
        self.generic_only = False  # True forces the generic integrator (tests compare the two)
        self._flow_at = [_flow_at(valve) for valve in self.valves]
        self.y = self.v = self.z = 0.0
        self.pa = self.pb = constants.atmosphere
        self.mode = STUCK
        self._held = (0.0, 0.0, 0.0, 0.0)
        self._q = (None, None, None, None)
        self.time = 0.0
        # A static model that is a Stribeck curve lets the Heun fast path inline its formula.
        self._stribeck = None if self.dynamic else FrictionModelBase.member(friction, "stribeck_terms")()

    def reset(self, y: float, pa: float, pb: float, v: float = 0.0) -> None:
        c = self.constants
        self.y = min(max(y, 0.0), c.stroke)
        self.v = v
        self.pa = pa
        self.pb = pb
        self.z = 0.0
        if self.dynamic:
            self.mode = 1  # free: LuGre itself sticks through its bristle state
        else:
            self.mode = STUCK if v == 0.0 else (1 if v > 0 else -1)
        self.time = 0.0

    @property
    def accel(self) -> float:
        """Acceleration (m/s²) at the current state under the last command."""
        return self._rates(self.y, self.v, self.pa, self.pb, self.z, self.mode, *self._q)[1]

    def valve_flows(self) -> tuple[float, float, float, float]:
        """The four valves' mass flows (kg/s) at the current pressures under the last command."""
        u1, u2, u3, u4 = self._held
        v = self.valves
        return (v[0].flow(u1, self.pa), v[1].flow(u2, self.pa), v[2].flow(u3, self.pb), v[3].flow(u4, self.pb))

    def external_force(self) -> float:
        return self.constants.external_force(self.pa, self.pb)

    def _make_rates(self):
        c = self.constants
        area_a, area_b, area_rod = c.area_a, c.area_b, c.area_rod
        stroke, dead_a, dead_b = c.stroke, c.dead_a, c.dead_b
        krt = c.krt
        kappa_aa, kappa_ab = c.kappa * area_a, c.kappa * area_b
        p0_rod = c.atmosphere * area_rod
        load = c.load_force
        inv_mass = 1.0 / c.mass
        friction = self.friction
        if self.dynamic:
            dynamic_friction = cast(DynamicFriction, friction)
            bristle_rate = dynamic_friction.bristle_rate
            bristle_force = dynamic_friction.force

            def rates(y, v, pa, pb, z, mode, q1, q2, q3, q4):
                va = area_a * y + dead_a
                vb = area_b * (stroke - y) + dead_b
                ma = (q1(pa) if q1 else 0.0) - (q2(pa) if q2 else 0.0)  # 3.3.12 (None: valve shut)
                mb = (q3(pb) if q3 else 0.0) - (q4(pb) if q4 else 0.0)  # 3.3.13
                dpa = (krt * ma - kappa_aa * pa * v) / va  # 3.3.10
                dpb = (krt * mb + kappa_ab * pb * v) / vb  # 3.3.11
                if mode == STUCK:  # held against an end stop: the bristles do not move either
                    return 0.0, 0.0, dpa, dpb, 0.0
                dz = bristle_rate(z, v)
                force = pa * area_a - pb * area_b - p0_rod - load - bristle_force(z, dz, v)
                return v, force * inv_mass, dpa, dpb, dz  # 3.3.18

        else:
            sliding_force = cast(StaticFriction, friction).sliding_force

            def rates(y, v, pa, pb, z, mode, q1, q2, q3, q4):
                va = area_a * y + dead_a
                vb = area_b * (stroke - y) + dead_b
                ma = (q1(pa) if q1 else 0.0) - (q2(pa) if q2 else 0.0)  # 3.3.12 (None: valve shut)
                mb = (q3(pb) if q3 else 0.0) - (q4(pb) if q4 else 0.0)  # 3.3.13
                dpa = (krt * ma - kappa_aa * pa * v) / va  # 3.3.10
                dpb = (krt * mb + kappa_ab * pb * v) / vb  # 3.3.11
                if mode == STUCK:
                    return 0.0, 0.0, dpa, dpb, 0.0
                force = pa * area_a - pb * area_b - p0_rod - load - sliding_force(v, mode)
                return v, force * inv_mass, dpa, dpb, 0.0  # 3.3.18

        return rates

    def advance(self, u1: float, u2: float, u3: float, u4: float, duration: float) -> None:
        """Integrate over ``duration`` seconds with the valve voltages held."""
        steps = max(1, int(round(duration / self.substep)))
        h = duration / steps
        rates = self._rates
        c = self.constants
        stroke = c.stroke
        area_a, area_b = c.area_a, c.area_b
        dead_a, dead_b, kappa = c.dead_a, c.dead_b, c.kappa
        offset = c.atmosphere * c.area_rod + c.load_force
        breakaway = self.breakaway
        stick_velocity = self.stick_velocity
        dynamic = self.dynamic
        step = self._step
        # Each valve's flow as a function of its chamber pressure, at the held voltage.
        q1, q2, q3, q4 = self._q = tuple(flow_at(u) for flow_at, u in zip(self._flow_at, (u1, u2, u3, u4)))
        self._held = (u1, u2, u3, u4)
        if self._heun_static and not self.generic_only:
            self._advance_heun_static(q1, q2, q3, q4, steps, h)
            self.time += duration
            return
        y, v, pa, pb, z, mode = self.y, self.v, self.pa, self.pb, self.z, self.mode
        for _ in range(steps):
            if mode == STUCK:
                f_ext = pa * area_a - pb * area_b - offset
                if dynamic:  # only the end stops pin a dynamic-friction piston; it leaves when pulled away
                    if (y <= 0.0 and f_ext > 0.0) or (y >= stroke and f_ext < 0.0) or 0.0 < y < stroke:
                        mode = 1
                elif f_ext > breakaway and y < stroke:
                    mode = 1
                elif f_ext < -breakaway and y > 0.0:
                    mode = -1
            y, v, pa, pb, z = step(rates, y, v, pa, pb, z, mode, q1, q2, q3, q4, h, dynamic)
            # End stops: inelastic. The overshoot of the last sub-step is taken back adiabatically
            # (P·V^K kept), so the stop conserves what the closed chambers conserve.
            if y < 0.0 or y > stroke:
                clamped = 0.0 if y < 0.0 else stroke
                pa *= ((area_a * y + dead_a) / (area_a * clamped + dead_a)) ** kappa
                pb *= ((area_b * (stroke - y) + dead_b) / (area_b * (stroke - clamped) + dead_b)) ** kappa
                y = clamped
            if y <= 0.0:
                if v < 0.0:
                    v = 0.0
                    mode = STUCK
            elif y >= stroke:
                if v > 0.0:
                    v = 0.0
                    mode = STUCK
            if not dynamic and mode != STUCK:
                reversed_ = v * mode <= 0.0
                if reversed_ or -stick_velocity < v < stick_velocity:
                    f_ext = pa * area_a - pb * area_b - offset
                    if -breakaway <= f_ext <= breakaway:
                        mode = STUCK
                        v = 0.0
                    elif reversed_:
                        mode = 1 if f_ext > 0.0 else -1
                        v = 0.0
        self.y, self.v, self.pa, self.pb, self.z, self.mode = y, v, pa, pb, z, mode
        self.time += duration

    def _advance_heun_static(self, q1, q2, q3, q4, steps: int, h: float) -> None:
        """The default case (Heun, static friction) with the rates inlined: the same arithmetic as
        the generic path, without two function calls and two tuples per sub-step (this loop is most
        of a simulation's time). Checked against the generic path by the tests."""
        c = self.constants
        area_a, area_b, stroke = c.area_a, c.area_b, c.stroke
        dead_a, dead_b, kappa = c.dead_a, c.dead_b, c.kappa
        krt, kaa, kab = c.krt, c.kappa * area_a, c.kappa * area_b
        p0_rod, load = c.atmosphere * c.area_rod, c.load_force
        offset = p0_rod + load
        inv_mass = 1.0 / c.mass
        breakaway, stick_velocity = self.breakaway, self.stick_velocity
        stribeck = self._stribeck
        if stribeck is not None:
            fc, excess, inv_vs, fv = stribeck
        sliding_force = cast(StaticFriction, self.friction).sliding_force  # only static models come here
        exp = math.exp
        h2 = 0.5 * h
        y, v, pa, pb, mode = self.y, self.v, self.pa, self.pb, self.mode
        for _ in range(steps):
            if mode == STUCK:
                f_ext = pa * area_a - pb * area_b - offset
                if f_ext > breakaway and y < stroke:
                    mode = 1
                elif f_ext < -breakaway and y > 0.0:
                    mode = -1
            va = area_a * y + dead_a
            vb = area_b * (stroke - y) + dead_b
            ma = (q1(pa) if q1 else 0.0) - (q2(pa) if q2 else 0.0)  # 3.3.12
            mb = (q3(pb) if q3 else 0.0) - (q4(pb) if q4 else 0.0)  # 3.3.13
            dpa1 = (krt * ma - kaa * pa * v) / va  # 3.3.10
            dpb1 = (krt * mb + kab * pb * v) / vb  # 3.3.11
            if mode == STUCK:
                pae, pbe = pa + h * dpa1, pb + h * dpb1
                ma = (q1(pae) if q1 else 0.0) - (q2(pae) if q2 else 0.0)
                mb = (q3(pbe) if q3 else 0.0) - (q4(pbe) if q4 else 0.0)
                pa += h2 * (dpa1 + (krt * ma - kaa * pae * v) / va)
                pb += h2 * (dpb1 + (krt * mb + kab * pbe * v) / vb)
            else:
                if stribeck is not None:
                    x = v * inv_vs
                    fr = mode * (fc + excess * exp(-x * x)) + fv * v  # 3.5.1, sliding
                else:
                    fr = sliding_force(v, mode)
                dv1 = (pa * area_a - pb * area_b - p0_rod - load - fr) * inv_mass  # 3.3.18
                ye, ve, pae, pbe = y + h * v, v + h * dv1, pa + h * dpa1, pb + h * dpb1
                va = area_a * ye + dead_a
                vb = area_b * (stroke - ye) + dead_b
                ma = (q1(pae) if q1 else 0.0) - (q2(pae) if q2 else 0.0)
                mb = (q3(pbe) if q3 else 0.0) - (q4(pbe) if q4 else 0.0)
                if stribeck is not None:
                    x = ve * inv_vs
                    fr = mode * (fc + excess * exp(-x * x)) + fv * ve
                else:
                    fr = sliding_force(ve, mode)
                dv2 = (pae * area_a - pbe * area_b - p0_rod - load - fr) * inv_mass
                y += h2 * (v + ve)
                v += h2 * (dv1 + dv2)
                pa += h2 * (dpa1 + (krt * ma - kaa * pae * ve) / va)
                pb += h2 * (dpb1 + (krt * mb + kab * pbe * ve) / vb)
            if y < 0.0 or y > stroke:  # end stops, as in the generic path
                clamped = 0.0 if y < 0.0 else stroke
                pa *= ((area_a * y + dead_a) / (area_a * clamped + dead_a)) ** kappa
                pb *= ((area_b * (stroke - y) + dead_b) / (area_b * (stroke - clamped) + dead_b)) ** kappa
                y = clamped
            if y <= 0.0:
                if v < 0.0:
                    v = 0.0
                    mode = STUCK
            elif y >= stroke:
                if v > 0.0:
                    v = 0.0
                    mode = STUCK
            if mode != STUCK:
                reversed_ = v * mode <= 0.0
                if reversed_ or -stick_velocity < v < stick_velocity:
                    f_ext = pa * area_a - pb * area_b - offset
                    if -breakaway <= f_ext <= breakaway:
                        mode = STUCK
                        v = 0.0
                    elif reversed_:
                        mode = 1 if f_ext > 0.0 else -1
                        v = 0.0
        self.y, self.v, self.pa, self.pb, self.mode = y, v, pa, pb, mode


def _flow_at(valve):
    """``u -> (p -> flow)``: the valve's ``flow_at`` (which may answer ``None`` for a shut valve),
    by default a partial of ``flow`` (:class:`~pneumo_cli.interfaces.ValveModelBase`)."""
    return ValveModelBase.member(valve, "flow_at")
