"""The sectional curve fit of the valve mass flow (thesis 3.4.2.1, eqs. 3.4.5–3.4.8).

Charging valve, chamber pressure P::

    m = 0                                   u ≤ dead zone
    m = A11(u) · max(P_f(u) − P, 0)^1.5     dead zone < u ≤ breakpoint    (3.4.5, second line)
    m = A12(u) · √max(Ps − P, 0)            breakpoint < u                (3.4.5, third line)

with ``P_f(u) = c0·u + c1`` (3.4.6), ``A11`` a cubic (3.4.7) and ``A12`` linear (3.4.8) in u.

Exhaust valves: the thesis fits the sectional model for valve 1 only and gives no low-opening
law for exhausting (the mirror ``A11(u)·max(P − P_f,low(u), 0)^1.5`` would need a fitted
``P_f,low`` it does not give). An exhaust valve therefore uses ``A12(u)·√max(P − P0, 0)`` over
the whole open range (dead zone < u), the high-opening law with the pressure roles mirrored.

Made physical as the other models: no flow at or below the dead zone, no charging at P ≥ Ps, no
exhausting at P ≤ P0, never negative (a negative fitted area gives zero), capped at max_flow.

The fit is discontinuous at the breakpoint (for valve 1 at 0.1 MPa the flow drops from
8.7e-5 kg/s just below 3 V to 4.4e-5 kg/s just above), so a flow may come from two voltages.
``voltage_for`` returns the lowest voltage that gives it: region 1 (bisection, a fixed 48 steps:
the flow rises with u there, A11 and P_f both increase on 1.6–3 V) when the flow is at most the
region-1 flow at the breakpoint, else region 2 (closed form: A12 is linear and the pressure term
does not depend on u). A flow between the two sides of the jump gives the breakpoint.
"""

from __future__ import annotations

import math
from typing import Annotated, ClassVar

from pydantic import Field, model_validator

from pneumo_cli.profiles.quantities import MassFlow, Pressure, PressurePerVolt, Voltage
from pneumo_cli.profiles.schema import GasProfile, Strict, ValveProfile
from pneumo_plugins.valves.physical import PhysicalValve

Coefficient = Annotated[float, Field(allow_inf_nan=False)]

_BISECTION_STEPS = 48  # 3.4 V / 2^48 ≈ 1e-14 V


class SectionalValve(PhysicalValve):
    """Sectional curve fit of the valve flow, thesis eqs. 3.4.5–3.4.8.

    Charging: A11(u)·max(P_f(u) − P, 0)^1.5 from the dead zone to the breakpoint, A12(u)·√(Ps − P)
    above it, with P_f(u) = c0·u + c1 (final_pressure), A11 cubic (low_area) and A12 linear
    (high_area), coefficients highest power first, u in V, P in Pa. Exhausting (not fitted in the
    thesis): A12(u)·√(P − P0) over the whole open range. Zero at or below the dead zone, no
    charging at P ≥ Ps, no exhausting at P ≤ P0, never negative, capped at max_flow. The
    back-solve gives the lowest voltage with the flow (bisection below the breakpoint).
    """

    api_version: ClassVar[int] = 1

    class Params(Strict):
        final_pressure: tuple[PressurePerVolt, Pressure] = Field(
            alias="final_pressure", description="[c0 (Pa/V), c1 (Pa)] of P_f(u) = c0·u + c1, eq. 3.4.6"
        )
        low_area: tuple[Coefficient, Coefficient, Coefficient, Coefficient] = Field(
            alias="low_area", description="A11(u) of eq. 3.4.7, cubic, highest power first"
        )
        high_area: tuple[Coefficient, Coefficient] = Field(
            alias="high_area", description="A12(u) of eq. 3.4.8, linear, highest power first"
        )
        breakpoint_V: Voltage = Field(3.0, alias="breakpoint", gt=0, le=10)
        max_flow_kg_per_s: MassFlow | None = Field(
            None, alias="max_flow", gt=0, description="the fit's cap; defaults to the valve's max_flow"
        )

        @model_validator(mode="after")
        def _areas_open_with_voltage(self):
            if self.high_area[0] <= 0:
                raise ValueError(f"high_area slope ({self.high_area[0]:g}) must be positive: the area grows with u")
            if self.final_pressure[0] <= 0:
                raise ValueError(f"final_pressure slope ({self.final_pressure[0]:g} Pa/V) must be positive")
            return self

    def __init__(self, valve: ValveProfile, params: "SectionalValve.Params", gas: GasProfile, charging: bool):
        self._init_physical(valve, gas, charging, params.max_flow_kg_per_s)
        self._pf1, self._pf0 = (float(x) for x in params.final_pressure)
        self._l3, self._l2, self._l1, self._l0 = (float(x) for x in params.low_area)
        self._h1, self._h0 = (float(x) for x in params.high_area)
        self.breakpoint = float(params.breakpoint_V)
        # Top of region 1: the breakpoint, or the maximum voltage if that comes first.
        self._u1_top = min(self.breakpoint, self.max_voltage)

    @staticmethod
    def low_opening_term(u, p, final_pressure: tuple[float, float]):
        """``max(P_f(u) − P, 0)^1.5`` of 3.4.5's second line on numpy arrays, ``P_f(u) = c0·u + c1``
        (3.4.6): what A11(u) multiplies, as :meth:`_low` computes it; identification fits A11 on it."""
        import numpy as np

        c0, c1 = final_pressure
        dp = np.maximum(c0 * np.asarray(u, dtype=float) + c1 - np.asarray(p, dtype=float), 0.0)
        return dp * np.sqrt(dp)

    @staticmethod
    def high_opening_term(p, charging: bool, supply: float, atmosphere: float):
        """``√max(Ps − P, 0)`` (charging, 3.4.5's third line) or ``√max(P − P0, 0)`` (exhausting) on
        numpy arrays: what A12(u) multiplies, as :meth:`flow` computes it; identification fits A12 on it."""
        import numpy as np

        p = np.asarray(p, dtype=float)
        return np.sqrt(np.maximum(supply - p, 0.0) if charging else np.maximum(p - atmosphere, 0.0))

    def _low(self, u: float, p: float) -> float:
        """Region 1 of 3.4.5 (uncapped, ≥ 0)."""
        area = ((self._l3 * u + self._l2) * u + self._l1) * u + self._l0
        if area <= 0.0:
            return 0.0
        dp = self._pf1 * u + self._pf0 - p
        if dp <= 0.0:
            return 0.0
        return area * dp * math.sqrt(dp)

    def flow(self, u: float, p: float) -> float:
        """Mass flow (kg/s, ≥ 0) at voltage ``u`` (V) and chamber pressure ``p`` (Pa)."""
        if u <= self.dead_zone:
            return 0.0
        if u > self.max_voltage:
            u = self.max_voltage
        if self.charging:
            if p >= self._ps:
                return 0.0
            if u <= self.breakpoint:
                m = self._low(u, p)
            else:
                area = self._h1 * u + self._h0
                if area <= 0.0:
                    return 0.0
                m = area * math.sqrt(self._ps - p)
        else:
            if p <= self._p0:
                return 0.0
            area = self._h1 * u + self._h0
            if area <= 0.0:
                return 0.0
            m = area * math.sqrt(p - self._p0)
        cap = self.max_flow
        return cap if m > cap else m

    def voltage_for(self, flow: float, p: float) -> float:
        """The lowest voltage (V) giving mass flow ``flow`` (kg/s) at chamber pressure ``p`` (Pa)."""
        dz = self.dead_zone
        if flow <= 0.0:
            return dz
        umax = self.max_voltage
        if self.charging:
            if p >= self._ps:
                return dz
            if flow >= self.max_flow:
                return umax
            top = self._u1_top
            if top > dz and flow <= self._low(top, p):
                # Region 1: flow(lo) < flow ≤ flow(hi) throughout.
                lo = dz
                hi = top
                for _ in range(_BISECTION_STEPS):
                    mid = 0.5 * (lo + hi)
                    if self._low(mid, p) < flow:
                        lo = mid
                    else:
                        hi = mid
                return 0.5 * (lo + hi)
            if top >= umax:
                return umax  # no region 2 below the maximum voltage, and region 1 falls short
            u = (flow / math.sqrt(self._ps - p) - self._h0) / self._h1
            low = top if top > dz else dz  # between the two sides of the jump: the breakpoint
        else:
            if p <= self._p0:
                return dz
            if flow >= self.max_flow:
                return umax
            u = (flow / math.sqrt(p - self._p0) - self._h0) / self._h1
            low = dz
        if u < low:
            return low
        if u > umax:
            return umax
        return u
