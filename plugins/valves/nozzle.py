"""The nozzle (orifice) formula for the valve mass flow, thesis eq. 3.4.1.

The thesis prints the unchoked branch with a stray inner square root; this is the standard
isentropic nozzle formula, which is continuous with the choked branch at the critical ratio
``r_c = (2/(K+1))^(K/(K-1))``::

    m = A(u)·Pu·√( 2K/(R·T·(K−1)) · [r^(2/K) − r^((K+1)/K)] )    r = Pd/Pu > r_c  (unchoked)
    m = A(u)·Pu·√( K/(R·T) · (2/(K+1))^((K+1)/(K−1)) )           r ≤ r_c         (choked)

Charging: Pu = Ps, Pd = P; exhausting: Pu = P, Pd = P0; no flow when Pu ≤ Pd. The orifice
area opens as ``A(u) = area_max·((u − dz)/(umax − dz))^exponent`` above the dead zone dz and
saturates at the maximum voltage umax. Capped at max_flow. The flow is A(u) times a function of
the pressures, so the back-solve is closed-form.
"""

from __future__ import annotations

import math
from typing import ClassVar

from pydantic import Field

from pneumo_cli.profiles.quantities import Area, MassFlow, Number
from pneumo_cli.profiles.schema import GasProfile, Strict, ValveProfile
from pneumo_plugins.valves.opening import OpeningValve


class NozzleValve(OpeningValve):
    """Isentropic nozzle formula for the valve flow, thesis eq. 3.4.1 (standard form).

    m = A(u)·Pu·ψ(Pd/Pu): choked below the critical pressure ratio (2/(K+1))^(K/(K-1)), the
    subsonic branch above it; charging from Pu = Ps into Pd = P, exhausting from Pu = P into
    Pd = P0. A(u) = area_max·((u − dz)/(umax − dz))^exponent above the dead zone dz; no flow when
    Pu ≤ Pd; capped at max_flow (the block's, else the valve's). Back-solve in closed form.
    """

    api_version: ClassVar[int] = 1

    class Params(Strict):
        area_max_m2: Area = Field(alias="area_max", gt=0, description="equivalent orifice area at the maximum voltage")
        exponent: Number = Field(1.0, alias="exponent", gt=0, le=10, description="shape of A(u); 1 is linear")
        max_flow_kg_per_s: MassFlow | None = Field(
            None, alias="max_flow", gt=0, description="cap on the flow; defaults to the valve's max_flow"
        )

    def __init__(self, valve: ValveProfile, params: "NozzleValve.Params", gas: GasProfile, charging: bool):
        self._init_opening(valve, gas, charging, params.exponent, params.max_flow_kg_per_s)
        self.area_max = self.scale = float(params.area_max_m2)
        k = float(gas.heat_capacity_ratio)
        rt = float(gas.gas_constant_J_per_kgK) * float(gas.temperature_K)
        self._inv_k = 1.0 / k
        self.critical_ratio = (2.0 / (k + 1.0)) ** (k / (k - 1.0))
        self._choked = math.sqrt(k / rt * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0)))
        self._subsonic = 2.0 * k / (rt * (k - 1.0))

    def pressure_factor(self, p: float) -> float:
        """Pu·ψ(Pd/Pu) (kg/(s·m²)): the flow per unit orifice area at chamber pressure ``p``."""
        pu, pd = self._upstream_downstream(p)
        if pu <= pd:
            return 0.0
        r = pd / pu
        if r <= self.critical_ratio:
            return pu * self._choked
        y = r**self._inv_k  # r^(1/K): r^(2/K) = y², r^((K+1)/K) = r·y, and y ≥ r
        return pu * math.sqrt(self._subsonic * y * (y - r))
