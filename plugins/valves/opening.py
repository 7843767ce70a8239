"""The shape shared by the orifice-type valve models (nozzle 3.4.1, ISO 6358): the flow is an
opening fraction of the voltage times a function of the pressures, so the back-solve is exact."""

from __future__ import annotations

from pneumo_cli.profiles.schema import GasProfile, ValveProfile
from pneumo_plugins.valves.physical import PhysicalValve


class OpeningValve(PhysicalValve):
    """m = scale · x(u) · pressure_factor(p), x(u) = ((u − dz)/(umax − dz))^exponent above the
    dead zone dz, 1 at and above umax; capped at max_flow. Subclasses give ``pressure_factor``
    (0 where the pressures allow no flow) and ``scale``."""

    scale = 1.0

    def _init_opening(self, valve: ValveProfile, gas: GasProfile, charging: bool, exponent: float, cap: float | None):
        self._init_physical(valve, gas, charging, cap)
        self._span = self.max_voltage - self.dead_zone
        self._inv_span = 1.0 / self._span
        self._exponent = float(exponent)
        self._linear = self._exponent == 1.0
        self._inv_exponent = 1.0 / self._exponent

    def pressure_factor(self, p: float) -> float:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def _upstream_downstream(self, p: float) -> tuple[float, float]:
        """Charging: from the supply into the chamber; exhausting: from the chamber to atmosphere."""
        return (self._ps, p) if self.charging else (p, self._p0)

    def flow(self, u: float, p: float) -> float:
        """Mass flow (kg/s, ≥ 0) at voltage ``u`` (V) and chamber pressure ``p`` (Pa)."""
        if u <= self.dead_zone:
            return 0.0
        g = self.pressure_factor(p)
        if g <= 0.0:
            return 0.0
        if u >= self.max_voltage:
            x = 1.0
        else:
            x = (u - self.dead_zone) * self._inv_span
            if not self._linear:
                x = x**self._exponent
        m = self.scale * x * g
        cap = self.max_flow
        return cap if m > cap else m

    def voltage_for(self, flow: float, p: float) -> float:
        """Voltage (V) giving mass flow ``flow`` (kg/s) at chamber pressure ``p`` (Pa)."""
        dz = self.dead_zone
        if flow <= 0.0:
            return dz
        g = self.pressure_factor(p)
        if g <= 0.0:
            return dz  # no flow possible: charging at P ≥ Ps, exhausting at P ≤ P0
        if flow >= self.max_flow:
            return self.max_voltage
        x = flow / (self.scale * g)
        if x >= 1.0:
            return self.max_voltage
        if not self._linear:
            x = x**self._inv_exponent
        return dz + self._span * x
