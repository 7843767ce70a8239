"""The ISO 6358 flow model of a pneumatic component, with a voltage-dependent sonic conductance.

::

    m = C(u)·ρ0·Pu·√(T0/T)·ψ(r),   r = Pd/Pu
    ψ = 1                               r ≤ b              (choked)
    ψ = √(1 − ((r − b)/(1 − b))²)       b < r ≤ r_lam      (subsonic ellipse)
    ψ = ψ(r_lam)·(1 − r)/(1 − r_lam)    r_lam < r < 1      (laminar: linear to 0 at r = 1)

``C(u) = conductance_max·((u − dz)/(umax − dz))^exponent`` above the dead zone dz, saturating at
umax; b the critical pressure ratio; ρ0 = 1.185 kg/m³ and T0 = 293.15 K the ISO 8778 reference
values. The laminar segment removes the ellipse's infinite slope at r = 1, which would make the
flow near equal pressures infinitely stiff; it joins the ellipse continuously at r_lam.
Charging: Pu = Ps, Pd = P; exhausting: Pu = P, Pd = P0; no flow when Pu ≤ Pd. Capped at
max_flow. The flow is C(u) times a function of the pressures, so the back-solve is closed-form.
"""

from __future__ import annotations

import math
from typing import ClassVar

from pydantic import Field, model_validator

from pneumo_cli.profiles.quantities import Density, MassFlow, Number, SonicConductance, Temperature
from pneumo_cli.profiles.schema import GasProfile, Strict, ValveProfile
from pneumo_plugins.valves.opening import OpeningValve


class Iso6358Valve(OpeningValve):
    """ISO 6358 flow model with a voltage-dependent sonic conductance C(u).

    m = C(u)·ρ0·Pu·√(T0/T)·ψ(Pd/Pu): ψ = 1 (choked) up to the critical ratio b, the ISO ellipse
    √(1 − ((r − b)/(1 − b))²) up to laminar_ratio, then a linear fall to 0 at r = 1. Charging
    from Pu = Ps into Pd = P, exhausting from Pu = P into Pd = P0; C(u) =
    conductance_max·((u − dz)/(umax − dz))^exponent above the dead zone dz; ρ0, T0 the ISO 8778
    reference (1.185 kg/m³, 293.15 K); capped at max_flow. Back-solve in closed form.
    """

    api_version: ClassVar[int] = 1

    class Params(Strict):
        conductance_max_m3_per_sPa: SonicConductance = Field(
            alias="conductance_max", gt=0, description="sonic conductance C at the maximum voltage"
        )
        critical_ratio: Number = Field(alias="critical_ratio", gt=0, lt=1, description="b of ISO 6358")
        laminar_ratio: Number = Field(
            0.999, alias="laminar_ratio", gt=0, lt=1, description="pressure ratio where the laminar segment begins"
        )
        exponent: Number = Field(1.0, alias="exponent", gt=0, le=10, description="shape of C(u); 1 is linear")
        reference_density_kg_per_m3: Density = Field(1.185, alias="reference_density", gt=0)
        reference_temperature_K: Temperature = Field(293.15, alias="reference_temperature", gt=0)
        max_flow_kg_per_s: MassFlow | None = Field(
            None, alias="max_flow", gt=0, description="cap on the flow; defaults to the valve's max_flow"
        )

        @model_validator(mode="after")
        def _laminar_above_critical(self):
            if self.laminar_ratio <= self.critical_ratio:
                raise ValueError(
                    f"laminar_ratio ({self.laminar_ratio:g}) must be above critical_ratio ({self.critical_ratio:g})"
                )
            return self

    def __init__(self, valve: ValveProfile, params: "Iso6358Valve.Params", gas: GasProfile, charging: bool):
        self._init_opening(valve, gas, charging, params.exponent, params.max_flow_kg_per_s)
        # C_max·ρ0·√(T0/T): the flow per pascal of upstream pressure, choked, fully open.
        self._gain = (
            float(params.conductance_max_m3_per_sPa)
            * float(params.reference_density_kg_per_m3)
            * math.sqrt(float(params.reference_temperature_K) / float(gas.temperature_K))
        )
        b = float(params.critical_ratio)
        r_lam = float(params.laminar_ratio)
        self.critical_ratio = b
        self.laminar_ratio = r_lam
        self._b = b
        self._inv_1mb = 1.0 / (1.0 - b)
        t = (r_lam - b) * self._inv_1mb
        self._psi_lam = math.sqrt(1.0 - t * t)
        self._lam_slope = self._psi_lam / (1.0 - r_lam)

    def psi(self, r: float) -> float:
        """The flow function ψ(r) of the pressure ratio r = Pd/Pu (1 choked, 0 at r ≥ 1)."""
        if r <= self._b:
            return 1.0
        if r <= self.laminar_ratio:
            t = (r - self._b) * self._inv_1mb
            return math.sqrt(1.0 - t * t)
        if r < 1.0:
            return self._lam_slope * (1.0 - r)
        return 0.0

    def pressure_factor(self, p: float) -> float:
        """ρ0·√(T0/T)·Pu·ψ(Pd/Pu)·C_max (kg/s): the flow fully open at chamber pressure ``p``."""
        pu, pd = self._upstream_downstream(p)
        if pu <= pd:
            return 0.0
        return self._gain * pu * self.psi(pd / pu)
