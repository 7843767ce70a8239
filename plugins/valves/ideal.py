"""An ideal valve: the study of thesis 5.4, where "the desired chamber flow can be obtained without
limitation and errors".

The flow is linear in the voltage with no dead zone, ``m = k·u`` with
``k = capacity_factor·max_flow/max_voltage``, so at the default capacity factor of 100 the valve
passes a hundred times the real valve's maximum flow at full voltage: in practice without limit.
Only the two physical pressure limits remain (no charging at P ≥ Ps, no exhausting at P ≤ P0)
and the flow is never negative. The voltage saturates at the maximum voltage like every valve
model's, so the flow and the back-solve agree over [0, max voltage].
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from pneumo_cli.profiles.quantities import Number
from pneumo_cli.profiles.schema import GasProfile, Strict, ValveProfile
from pneumo_plugins.valves.physical import PhysicalValve


class IdealValve(PhysicalValve):
    """Ideal linear valve of the thesis 5.4 study: the desired flow without limitation or error.

    m = k·u, k = capacity_factor·max_flow/max_voltage, no dead zone, keeping only the pressure
    limits (no charging at P ≥ Ps, no exhausting at P ≤ P0) and m ≥ 0. Back-solve u = m/k,
    clamped to [0, max voltage]. Needs no block in the profile.
    """

    api_version: ClassVar[int] = 1

    class Params(Strict):
        capacity_factor: Number = Field(
            100.0, alias="capacity_factor", gt=0, description="full-voltage flow as a multiple of the valve's max_flow"
        )

    def __init__(self, valve: ValveProfile, params: "IdealValve.Params", gas: GasProfile, charging: bool):
        self._init_physical(valve, gas, charging)
        self.dead_zone = 0.0
        self.gain = float(params.capacity_factor) * float(valve.max_flow_kg_per_s) / self.max_voltage
        self._inv_gain = 1.0 / self.gain
        self.max_flow = self.gain * self.max_voltage

    def flow(self, u: float, p: float) -> float:
        """Mass flow (kg/s, ≥ 0) at voltage ``u`` (V) and chamber pressure ``p`` (Pa)."""
        if u <= 0.0:
            return 0.0
        if self.charging:
            if p >= self._ps:
                return 0.0
        elif p <= self._p0:
            return 0.0
        if u > self.max_voltage:
            u = self.max_voltage
        return self.gain * u

    def voltage_for(self, flow: float, p: float) -> float:
        """Voltage (V) giving mass flow ``flow`` (kg/s) at chamber pressure ``p`` (Pa)."""
        if flow <= 0.0:
            return 0.0
        if self.charging:
            if p >= self._ps:
                return 0.0
        elif p <= self._p0:
            return 0.0
        u = flow * self._inv_gain
        return self.max_voltage if u > self.max_voltage else u
