"""What every shipped valve model shares: the fitted or physical law is *made physical* the same way.

* no flow at or below the dead zone, the voltage saturating at the maximum voltage (3.4.3);
* no charging once the chamber reaches the supply pressure (P ≥ Ps), no exhausting once it
  reaches the atmosphere (P ≤ P0): a 2-way valve cannot pump against its pressure difference;
* the flow never negative and capped at ``max_flow`` (the model block's, else the valve's).
"""

from __future__ import annotations

from pneumo_cli.interfaces import ValveModelBase
from pneumo_cli.profiles.schema import GasProfile, ValveProfile


class PhysicalValve(ValveModelBase):
    """Base of the shipped valve models: the profile's limits copied into floats once.

    ``charging``, ``dead_zone`` (V), ``max_voltage`` (V), ``max_flow`` (kg/s), ``_ps`` and ``_p0``
    (Pa). The models test the limits inline in their real-time methods (one call less per flow
    evaluation); :meth:`blocked` states the pressure rule for everything else.
    """

    charging: bool
    dead_zone: float
    max_voltage: float
    max_flow: float
    _ps: float
    _p0: float

    def _init_physical(self, valve: ValveProfile, gas: GasProfile, charging: bool, cap: float | None = None) -> None:
        self.charging = bool(charging)
        self.dead_zone = float(valve.dead_zone_V)
        self.max_voltage = float(valve.max_voltage_V)
        self.max_flow = float(cap if cap is not None else valve.max_flow_kg_per_s)
        self._ps = float(gas.supply_pressure_Pa)
        self._p0 = float(gas.atmospheric_pressure_Pa)

    def blocked(self, p: float) -> bool:
        """True where the pressures allow no flow: charging at P ≥ Ps, exhausting at P ≤ P0."""
        return p >= self._ps if self.charging else p <= self._p0
