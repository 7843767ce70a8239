"""Physics shared by the plant, the controllers and the plugins: geometry, gas constants, chamber
dynamics and the Stribeck friction law.

Equation numbers are the thesis's (chapter 3). All values are SI floats, copied out of the profile
once so the 1 kHz loop never touches pydantic objects.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence, TypeVar

from pneumo_cli.profiles.schema import SystemProfile

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import ArrayLike, NDArray

# A float in the loop, a numpy array of samples in identification: the same arithmetic for both.
FloatOrArray = TypeVar("FloatOrArray", float, "NDArray[np.float64]")


def stribeck_friction(v: float, direction: float, coulomb: float, excess: float, inv_vs: float, viscous: float) -> float:
    """The sliding friction of 3.5.1, the one home of the Stribeck law:
    ``direction·[Fc + (Fs − Fc)·exp(−(v/vs)²)] + Fv·v`` with ``excess`` = Fs − Fc, ``inv_vs`` = 1/vs.

    ``direction`` is the sliding direction (±1; 0 gives the viscous term alone, which at v = 0
    is 0). With ``direction = 1, viscous = 0`` it is the curve's magnitude g(v) that LuGre's
    bristle dynamics use. The plant's inlined Heun path (``Plant._advance_heun_static``) repeats
    this expression term for term; ``tests/test_plant.py`` pins the two together.
    """
    x = v * inv_vs
    return direction * (coulomb + excess * math.exp(-x * x)) + viscous * v


def stribeck_friction_array(v: ArrayLike, coulomb: float, static: float, viscous: float, stribeck_velocity: float) -> NDArray[np.float64]:
    """:func:`stribeck_friction` on the sign of ``v``, for numpy arrays of velocities (fitting,
    plots): the same law in the form identification needs; ``tests/test_contracts.py`` checks the
    two agree."""
    import numpy as np

    v = np.asarray(v, dtype=float)
    return np.sign(v) * (coulomb + (static - coulomb) * _stribeck_decay(v, stribeck_velocity)) + viscous * v


def stribeck_regressors(v: ArrayLike, stribeck_velocity: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """For a given vs, :func:`stribeck_friction_array` is linear in (Fc, Fs − Fc, Fv): its three
    regressors ``sgn(v)``, ``sgn(v)·exp(−(v/vs)²)`` and ``v`` (the law's Jacobian in those
    parameters), so that ``F = Fc·r0 + (Fs − Fc)·r1 + Fv·r2``. Identification's linear start
    solves for the three on a grid of vs (``tests/test_physics_shared.py`` pins the identity)."""
    import numpy as np

    v = np.asarray(v, dtype=float)
    sign = np.sign(v)
    return sign, sign * _stribeck_decay(v, stribeck_velocity), v


def _stribeck_decay(v: NDArray[np.float64], stribeck_velocity: float) -> NDArray[np.float64]:
    """exp(−(v/vs)²) of 3.5.1 on an array, written as :func:`stribeck_friction` writes it (x = v·(1/vs))."""
    import numpy as np

    x = v * (1.0 / stribeck_velocity)
    return np.exp(-x * x)


def stribeck_slope(v: float, excess: float, inv_vs: float, viscous: float) -> float:
    """∂/∂v of :func:`stribeck_friction` on the branch of the sign of ``v`` ≠ 0."""
    x = v * inv_vs
    e = excess * math.exp(-x * x) * 2.0 * x * inv_vs
    return viscous - e if v > 0.0 else viscous + e


def bipolynomial(coefficients: Sequence[float], u: FloatOrArray, p: FloatOrArray) -> FloatOrArray:
    """The valve flow surface of 3.4.9 as it stands (no dead zone, no clipping), the one home of
    the bipolynomial: ``m = C0(P) + C1(P)·u + C2(P)·u²`` with ``C0 = a + b·P + c·P²``,
    ``C1 = d + e·P + f·P²``, ``C2 = g + h·P + i·P²``. Floats or numpy arrays alike.

    The bipolynomial valve plugin evaluates exactly this arithmetic, with its physical limits
    between the steps (``tests/test_valves.py`` pins the two together).
    """
    a, b, c, d, e, f, g, h, i = coefficients
    c2 = g + (h + i * p) * p
    c1 = d + (e + f * p) * p
    return a + (b + c * p) * p + (c1 + c2 * u) * u


class PlantConstants:
    """The numbers of 3.3.8–3.3.19 for one system."""

    __slots__ = (
        "area_a", "area_b", "area_rod", "stroke", "dead_a", "dead_b", "mass", "load_force",
        "supply", "atmosphere", "temperature", "gas_constant", "kappa", "krt", "rt",
    )

    def __init__(self, system: SystemProfile):
        cyl, gas = system.cylinder, system.gas
        self.area_a = cyl.area_a_m2
        self.area_b = cyl.area_b_m2
        self.area_rod = cyl.area_rod_m2
        self.stroke = cyl.stroke_m
        self.dead_a = cyl.dead_volume_a_m3
        self.dead_b = cyl.dead_volume_b_m3
        self.mass = system.load.moving_mass_kg
        self.load_force = system.load.load_force_N
        self.supply = gas.supply_pressure_Pa
        self.atmosphere = gas.atmospheric_pressure_Pa
        self.temperature = gas.temperature_K
        self.gas_constant = gas.gas_constant_J_per_kgK
        self.kappa = gas.heat_capacity_ratio
        self.rt = self.gas_constant * self.temperature
        self.krt = self.kappa * self.rt

    def volume_a(self, y: float) -> float:
        """3.3.8"""
        return self.area_a * y + self.dead_a

    def volume_b(self, y: float) -> float:
        """3.3.9"""
        return self.area_b * (self.stroke - y) + self.dead_b

    def external_force(self, pa: FloatOrArray, pb: FloatOrArray) -> FloatOrArray:
        """F_ext of 3.5.1 / 4.3.17: every force on the piston but friction (3.3.18–3.3.19); floats
        in the loop, arrays of samples in identification's force balance 3.5.3."""
        return pa * self.area_a - pb * self.area_b - self.atmosphere * self.area_rod - self.load_force

    def held_chamber_flow(self, volume: float, pressure_rate: FloatOrArray) -> FloatOrArray:
        """3.4.2: the net mass flow into a chamber held at ``volume`` (the piston fixed), from its
        pressure rate: 3.3.10 at zero velocity solved for the flow, ṁ = V/(K·R·T)·dP/dt. (The
        plant integrates 3.3.10 inline; ``tests/test_physics_shared.py`` pins the two together.)"""
        return volume / self.krt * pressure_rate

    def mid_range_pressures(self, force: float) -> tuple[float, float]:
        """P_a, P_b on the mid-range line 4.3.19 that give the driving force F_p = ``force`` (4.3.20–4.3.21)."""
        total = self.area_a + self.area_b
        sum_p = self.supply + self.atmosphere
        return (self.area_b * sum_p + force) / total, (self.area_a * sum_p - force) / total

    def balanced_pressures(self) -> tuple[float, float]:
        """Mid-range pressures with zero net force (F_ext = 0): the simulator's default initial state."""
        return self.mid_range_pressures(self.atmosphere * self.area_rod + self.load_force)
