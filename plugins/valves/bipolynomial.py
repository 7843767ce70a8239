"""The bipolynomial surface fit of the valve mass flow (thesis 3.4.2.2, eq. 3.4.9) and its
back-solve (3.4.3, eqs. 3.4.12–3.4.13), made physical as every shipped valve model is
(:mod:`pneumo_plugins.valves.physical`).

At a fixed chamber pressure P the fit is a parabola in the voltage u::

    m(u, P) = C2(P)·u² + C1(P)·u + C0(P)
    C2 = g + h·P + i·P²,   C1 = d + e·P + f·P²,   C0 = a + b·P + c·P²

Where the back-solve cannot give back the voltage
-------------------------------------------------
``voltage_for(flow(u, P), P) == u`` holds (to round-off, well under 1e-6 V) exactly where
``0 < flow(u, P) < cap``: there ``u`` lies on the rising branch (``dm/du = 2·C2·u + C1 ≥ 0``) and
the "+√" root of 3.4.13 is the rising-branch root (its slope there is ``+√disc ≥ 0``), so it is
``u`` itself. It cannot be inverted, by construction, where the physical flow loses the voltage:

* **zero flow** – at or below the dead zone; on the falling branch ``u < -C1/(2·C2)``; where the
  fit is ≤ 0 above the vertex; charging at ``P ≥ Ps``, exhausting at ``P ≤ P0``. A zero flow
  back-solves to the dead-zone voltage.
* **the cap** – where the fit reaches ``max_flow`` every voltage above gives the cap, which
  back-solves to the maximum voltage. On the shipped 3sd-t profile (mesh 0.1–0.65 MPa,
  1.6–5 V): valve 3 (cap 3.00e-4 kg/s) below 0.437 MPa, from 4.70 V at 0.1 MPa, 4.60 V at
  0.2 MPa (the lowest), 4.87 V at 0.4 MPa; valve 2 (cap 2.56e-4) above 0.600 MPa, from 4.72 V
  at 0.65 MPa; valve 4 (cap 1.62e-4) above 0.579 MPa, from 4.86 V at 0.6 MPa and 4.55 V at
  0.65 MPa. Valve 1's fit stays below its cap (at most 2.458e-4 of 2.46e-4 kg/s).
* **the flat/vertex edge** – where the fit at the vertex ``-C1/(2·C2)`` is positive (valves 2 and
  4 between P0 and 0.116 MPa: at most 2.2e-7 kg/s at 1.708 V for valve 2 and 5.3e-7 kg/s at
  2.498 V for valve 4) the physical flow jumps from 0 to ``m(vertex)`` there, so flows in
  ``(0, m(vertex))`` come from no voltage: they back-solve (negative discriminant) to the vertex.
  Just above the vertex the slope is ~0 and the root is ill-conditioned (δu ≈ √(δm/C2)); with
  float round-off that costs at most 3e-8 V on the shipped profile, so it still inverts.
* **the dead-zone edge** – where the rising fit is already positive at the dead zone (valve 3
  below 0.204 MPa: up to 8.7e-6 kg/s at 0.1 MPa) the flow jumps from 0 to ``m(dz)`` there;
  flows in ``(0, m(dz))`` come from no voltage and back-solve (root below the dead zone,
  clamped) to the dead-zone voltage. Flows the model does give still invert.
* above the maximum voltage the valve is saturated (``u`` is clamped to it).
"""

from __future__ import annotations

import math
from typing import Annotated, ClassVar

from pydantic import Field

from pneumo_cli.profiles.quantities import MassFlow
from pneumo_cli.profiles.schema import GasProfile, Strict, ValveProfile
from pneumo_plugins.valves.physical import PhysicalValve

Coefficient = Annotated[float, Field(allow_inf_nan=False)]


class BipolynomialValve(PhysicalValve):
    """Second-order bipolynomial surface fit of the valve flow, thesis eq. 3.4.9.

    m = a + b·P + c·P² + d·u + e·u·P + f·u·P² + g·u² + h·u²·P + i·u²·P²  (u in V, P the chamber
    pressure in Pa, m in kg/s), made physical: zero at or below the dead zone and on the branch
    where the fit falls with rising voltage, no charging at P ≥ Ps, no exhausting at P ≤ P0, never
    negative, capped at max_flow (the block's, else the valve's). The back-solve is the "+√" root
    of eq. 3.4.13, clamped to [dead zone, max voltage]; a negative discriminant gives the vertex.
    """

    api_version: ClassVar[int] = 1

    class Params(Strict):
        coefficients: tuple[
            Coefficient, Coefficient, Coefficient, Coefficient, Coefficient,
            Coefficient, Coefficient, Coefficient, Coefficient,
        ] = Field(alias="coefficients", description="[a, b, c, d, e, f, g, h, i] of eq. 3.4.9 (V, Pa, kg/s)")
        max_flow_kg_per_s: MassFlow | None = Field(
            None, alias="max_flow", gt=0, description="the fit's cap; defaults to the valve's max_flow"
        )

    def __init__(self, valve: ValveProfile, params: "BipolynomialValve.Params", gas: GasProfile, charging: bool):
        a, b, c, d, e, f, g, h, i = (float(x) for x in params.coefficients)
        self._a, self._b, self._c = a, b, c
        self._d, self._e, self._f = d, e, f
        self._g, self._h, self._i = g, h, i
        self._init_physical(valve, gas, charging, params.max_flow_kg_per_s)

    def flow(self, u: float, p: float) -> float:
        """Mass flow (kg/s, ≥ 0) at voltage ``u`` (V) and chamber pressure ``p`` (Pa)."""
        if u <= self.dead_zone:
            return 0.0
        if self.charging:
            if p >= self._ps:
                return 0.0
        elif p <= self._p0:
            return 0.0
        if u > self.max_voltage:
            u = self.max_voltage
        # pneumo_cli.physics.bipolynomial, step by step, with the branch test between the steps.
        c2 = self._g + (self._h + self._i * p) * p
        c1 = self._d + (self._e + self._f * p) * p
        if 2.0 * c2 * u + c1 < -1e-12 * abs(c1):
            # The falling branch of the parabola (the tolerance keeps the vertex itself, which the
            # back-solve may return, on the rising side despite round-off).
            return 0.0
        m = self._a + (self._b + self._c * p) * p + (c1 + c2 * u) * u
        if m <= 0.0:
            return 0.0
        cap = self.max_flow
        return cap if m > cap else m

    def flow_at(self, u: float):
        """``p -> flow(u, p)`` with ``u`` held: the fit collapsed to a quadratic in P once, for the
        plant's integrator (which evaluates it a few dozen times per tick at one voltage).
        ``None`` when the valve is shut at this voltage (no flow at any pressure)."""
        if u <= self.dead_zone:
            return None
        if u > self.max_voltage:
            u = self.max_voltage
        a, b, c, d, e, f, g, h, i = self._a, self._b, self._c, self._d, self._e, self._f, self._g, self._h, self._i
        m0, m1, m2 = a + (d + g * u) * u, b + (e + h * u) * u, c + (f + i * u) * u  # m(P) at this u
        s0, s1, s2 = d + 2.0 * g * u, e + 2.0 * h * u, f + 2.0 * i * u  # dm/du(P) at this u
        cap, limit, charging = self.max_flow, (self._ps if self.charging else self._p0), self.charging

        def flow(p: float) -> float:
            if (p >= limit) if charging else (p <= limit):
                return 0.0
            if s0 + (s1 + s2 * p) * p < -1e-12 * abs(d + (e + f * p) * p):
                return 0.0
            m = m0 + (m1 + m2 * p) * p
            if m <= 0.0:
                return 0.0
            return cap if m > cap else m

        return flow

    def voltage_for(self, flow: float, p: float) -> float:
        """Voltage (V) giving mass flow ``flow`` (kg/s) at chamber pressure ``p`` (Pa), eq. 3.4.13."""
        dz = self.dead_zone
        if flow <= 0.0:
            return dz
        if self.charging:
            if p >= self._ps:
                return dz
        elif p <= self._p0:
            return dz
        umax = self.max_voltage
        if flow >= self.max_flow:
            return umax
        c2 = self._g + (self._h + self._i * p) * p
        c1 = self._d + (self._e + self._f * p) * p
        c0 = self._a + (self._b + self._c * p) * p - flow
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc < 0.0:
            # No voltage gives this flow: the vertex (c2 ≠ 0 here, since disc < 0 needs c2·c0 > 0)
            # is the nearest, the start of the rising branch (c2 > 0) or the top of the fit (c2 < 0).
            u = -c1 / (2.0 * c2)
        else:
            sq = math.sqrt(disc)
            if c1 >= 0.0:
                # (-c1 + √disc)/(2·c2) rewritten without dividing by c2: exact as c2 → 0 (the
                # linear case u = -c0/c1) and free of cancellation. c1 + √disc > 0 unless
                # c1 = 0 and c2·c0 = 0, where the fit does not depend on u at all.
                den = c1 + sq
                if den <= 0.0:
                    return umax if c0 < 0.0 else dz
                u = -2.0 * c0 / den
            elif c2 > 0.0:
                u = (sq - c1) / (2.0 * c2)  # both terms positive: no cancellation
            else:
                # c1 < 0 and c2 ≤ 0: the fit falls at every positive voltage, so no voltage gives
                # a positive flow; as for a flow above the cap, open fully.
                return umax
        if u < dz:
            return dz
        if u > umax:
            return umax
        return u
