"""Friction models: the static Stribeck map of 3.5.1 and the dynamic LuGre model (recommended in 6.3)."""

from __future__ import annotations

from pydantic import Field

from pneumo_cli.interfaces import FrictionModelBase
from pneumo_cli.physics import stribeck_friction, stribeck_slope
from pneumo_cli.profiles.quantities import Damping, Stiffness
from pneumo_cli.profiles.schema import FrictionProfile, Strict


class _StribeckCurve(FrictionModelBase):
    """The sliding friction of 3.5.1 at steady velocity (:func:`~pneumo_cli.physics.stribeck_friction`),
    shared by the static and dynamic models."""

    def _init_curve(self, friction: FrictionProfile) -> None:
        self.coulomb = friction.coulomb_N
        self.excess = friction.static_N - friction.coulomb_N
        self.viscous = friction.viscous_N_s_per_m
        self.inv_vs = 1.0 / friction.stribeck_velocity_m_per_s
        self.breakaway_force = friction.static_N
        self.stick_velocity = friction.stick_velocity_m_per_s

    def steady_force(self, v: float) -> float:
        direction = 1.0 if v > 0.0 else -1.0 if v < 0.0 else 0.0
        return stribeck_friction(v, direction, self.coulomb, self.excess, self.inv_vs, self.viscous)

    def steady_slope(self, v: float) -> float:
        return stribeck_slope(v, self.excess, self.inv_vs, self.viscous)

    def stribeck_terms(self) -> tuple[float, float, float, float]:
        """(Fc, Fs − Fc, 1/vs, Fv): lets the plant inline the sliding friction of 3.5.1."""
        return self.coulomb, self.excess, self.inv_vs, self.viscous


class StribeckFriction(_StribeckCurve):
    """Coulomb + stiction + viscous friction with the Stribeck effect, eq. 3.5.1.

    Sliding: [Fc + (Fs − Fc)·exp(−(v/vs)²)]·sgn(v) + Fv·v. The plant handles sticking: a stuck
    piston stays stuck while |F_ext| ≤ Fs (the 2nd and 3rd branches of 3.5.1).
    """

    api_version = 1
    dynamic = False

    class Params(Strict):
        pass

    def __init__(self, friction: FrictionProfile, params: Params):
        self._init_curve(friction)

    def sliding_force(self, v: float, direction: float) -> float:
        """Friction while sliding in ``direction`` (±1); valid at v = 0 at the instant of breakaway."""
        return stribeck_friction(v, direction, self.coulomb, self.excess, self.inv_vs, self.viscous)


class LuGreFriction(_StribeckCurve):
    """LuGre dynamic friction (Canudas de Wit et al., 1995): bristle deflection z with
    dz/dt = v − σ0·|v|·z / g(v), g(v) = Fc + (Fs − Fc)·exp(−(v/vs)²), and
    F = σ0·z + σ1·dz/dt + Fv·v. Its steady state is the Stribeck curve of 3.5.1.
    """

    api_version = 1
    dynamic = True

    class Params(Strict):
        bristle_stiffness_N_per_m: Stiffness = Field(1.0e5, alias="bristle_stiffness", gt=0)
        bristle_damping_N_s_per_m: Damping = Field(300.0, alias="bristle_damping", ge=0)

    def __init__(self, friction: FrictionProfile, params: Params):
        self._init_curve(friction)
        self.sigma0 = params.bristle_stiffness_N_per_m
        self.sigma1 = params.bristle_damping_N_s_per_m

    def bristle_rate(self, z: float, v: float) -> float:
        """dz/dt."""
        g = stribeck_friction(v, 1.0, self.coulomb, self.excess, self.inv_vs, 0.0)
        return v - self.sigma0 * abs(v) * z / g

    def force(self, z: float, dz: float, v: float) -> float:
        return self.sigma0 * z + self.sigma1 * dz + self.viscous * v
