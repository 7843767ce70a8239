"""Pieces shared by the model-based controllers of thesis 4.3 (inverse dynamics) and 4.4 (backstepping).

* :class:`FrictionFeedforward` — the friction estimate F̂f of eq. 4.3.17, driven by the *desired*
  velocity (feedforward friction compensation), with the velocity threshold ``v_th`` and the two
  stationary branches on F_ext = F_p − F_l − P0·A_rod (the force currently applied, from the
  measured pressures; docs/design.md, decisions). Also its time derivative dF̂f/dt for 4.3.30 / 4.4.22.
* :class:`PressureSplit` and its strategies — the "second objective" of step (2) of 4.3.1: a
  desired driven force F_pd is split into two desired chamber pressures satisfying 4.3.18
  (P_ad·A_a − P_bd·A_b = F_pd) plus one more constraint. ``mid-range`` is 4.3.19–4.3.21 (and
  4.4.18–4.4.20); ``mean-pressure`` holds (P_ad + P_bd)/2 at a chosen mean pressure, a simple
  stiffness choice (the pneumatic spring stiffens with the mean pressure). Another strategy is one
  more small subclass registered in :data:`PRESSURE_SPLITS`.
* :class:`FlowDistributor` — the distribution 4.3.32–4.3.35 of the two desired chamber flows over
  the four 2-way valves and the back-solve (3.4.3) of each valve's voltage with its model's
  ``voltage_for``, written into one reused :class:`~pneumo_cli.interfaces.ValveCommand`.
* :class:`RateEstimator` — a cheap backward-difference differentiator (optionally behind a
  first-order low-pass) for the parts of dF̂f/dt that have no closed form.
* :class:`ModelBasedSettings` — the settings block both nonlinear controllers share.

Everything here is stepped at 1 kHz with Python floats: constants are copied into attributes in
``__init__``, the step methods allocate nothing but the float results.
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal

from pydantic import Field, field_validator, model_validator

from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import FrictionModelBase, ValveCommand
from pneumo_cli.physics import PlantConstants
from pneumo_cli.profiles.quantities import Frequency, Pressure, Velocity
from pneumo_cli.profiles.schema import Strict
from pneumo_cli.signals import VelocityObserver

class SettingsError(PneumoError, ValueError):
    """A controller setting that only the built controller can check (it needs the system's numbers)."""


# ----------------------------------------------------------------------------------------------
# Friction feedforward, 4.3.17
# ----------------------------------------------------------------------------------------------

#: Values of the ``friction_rate`` setting: how dF̂f/dt (the friction term of 4.3.30 and 4.4.22) is
#: obtained. See :class:`FrictionFeedforward`.
FRICTION_RATES = ("numeric", "sliding", "off")


class RateEstimator(VelocityObserver):
    """The backward difference ``(x[k] − x[k−1])/dt``, optionally low-passed at ``cutoff_Hz``
    (``α = exp(−2π·fc·dt)``; ``fc = 0``: the raw difference): the differentiator of
    :class:`~pneumo_cli.signals.VelocityObserver`, parameterised by a cut-off frequency.
    :meth:`reset` forgets everything; the first update after it gives a zero rate."""

    __slots__ = ()

    def __init__(self, dt: float, cutoff_Hz: float = 0.0):
        super().__init__(2.0 * math.pi * cutoff_Hz, dt)

    def reset(self, x: float = 0.0) -> None:
        super().reset(x)
        self.primed = False

    @property
    def rate(self) -> float:
        return self.value


class FrictionFeedforward:
    """The friction estimate F̂f of eq. 4.3.17 and its derivative.

    Sliding branch, |v_d| > v_th: the identified sliding friction (3.5.1) at the desired velocity,
    ``friction.steady_force(v_d)`` = [Fc + (Fs − Fc)·exp(−(v_d/vs)²)]·sgn(v_d) + Fv·v_d.
    Stationary branches, |v_d| ≤ v_th: F̂f = F_ext while |F_ext| < Fs, else Fs·sgn(F_ext), with
    F_ext = F_p − F_l − P0·A_rod the currently applied force from the measured pressures.

    The derivative dF̂f/dt (``friction_rate`` setting):

    * ``numeric`` (default): on the sliding branch the chain rule, analytic:
      dF̂f/dt = (∂F/∂v)(v_d)·a_d (closed form for a Stribeck curve, else a central difference of
      ``steady_force``); on the stationary branches, where F̂f follows the measured F_ext, a
      backward difference of F̂f (optionally low-passed, ``friction_rate_cutoff``) — the "numerical
      differentiation" 4.3.1 says is adequate for this range. The jump of F̂f at a change of branch
      is a step, whose derivative (a Dirac) the discrete loop cannot feed forward: the difference
      restarts there instead, so no one-tick spike reaches the valves.
    * ``sliding``: the analytic sliding-branch term only; zero on the stationary branches.
    * ``off``: dF̂f/dt = 0.
    """

    __slots__ = (
        "steady_force", "steady_slope", "v_th", "fs", "offset", "area_a", "area_b", "mode", "rate", "branch",
        "derivative",
    )

    def __init__(self, friction, constants: PlantConstants, velocity_threshold: float, dt: float,
                 mode: str = "numeric", cutoff_Hz: float = 0.0):
        if mode not in FRICTION_RATES:
            raise ValueError(f"friction_rate must be one of {', '.join(FRICTION_RATES)}, got {mode!r}")
        self.steady_force = friction.steady_force
        self.v_th = float(velocity_threshold)
        self.fs = float(friction.breakaway_force)
        # F_ext = pa·Aa − pb·Ab − (P0·A_rod + F_l)
        self.offset = constants.atmosphere * constants.area_rod + constants.load_force
        self.area_a = constants.area_a
        self.area_b = constants.area_b
        self.mode = mode
        self.rate = RateEstimator(dt, cutoff_Hz)
        self.branch = 0  # 0 stationary, ±1 sliding in that direction
        self.derivative = 0.0
        # A Stribeck curve (3.5.1) has a closed-form slope; the default is a central difference.
        self.steady_slope = FrictionModelBase.member(friction, "steady_slope")

    def reset(self) -> None:
        self.rate.reset()
        self.branch = 0
        self.derivative = 0.0

    def external_force(self, pa: float, pb: float) -> float:
        return pa * self.area_a - pb * self.area_b - self.offset

    def slope(self, v: float) -> float:
        """∂F/∂v of the sliding friction at ``v`` ≠ 0 (the model's ``steady_slope``)."""
        return self.steady_slope(v)

    def estimate(self, v_d: float, f_ext: float) -> float:
        """**real-time** F̂f of 4.3.17 alone (no derivative state is touched)."""
        if v_d > self.v_th or v_d < -self.v_th:
            return self.steady_force(v_d)
        fs = self.fs
        if f_ext >= fs:
            return fs
        if f_ext <= -fs:
            return -fs
        return f_ext

    def update(self, v_d: float, a_d: float, f_ext: float) -> float:
        """**real-time** F̂f at this tick; its derivative dF̂f/dt is left in ``self.derivative``.
        Keeps the differentiator's state (call once per tick)."""
        v_th = self.v_th
        if v_d > v_th or v_d < -v_th:
            ff = self.steady_force(v_d)
            branch = 1 if v_d > 0.0 else -1
            self.derivative = 0.0 if self.mode == "off" else self.steady_slope(v_d) * a_d
            if self.branch != branch:
                self.branch = branch
                self.rate.restart()
            return ff
        fs = self.fs
        ff = fs if f_ext >= fs else -fs if f_ext <= -fs else f_ext
        if self.branch != 0:
            self.branch = 0
            self.rate.restart()
        self.derivative = self.rate.update(ff) if self.mode == "numeric" else 0.0
        return ff


# ----------------------------------------------------------------------------------------------
# The second objective: desired chamber pressures from a desired force
# ----------------------------------------------------------------------------------------------


class PressureSplit:
    """Split a desired driven force F into desired chamber pressures (P_ad, P_bd) with
    P_ad·A_a − P_bd·A_b = F (4.3.18), and the force rate dF/dt into (dP_ad/dt, dP_bd/dt).

    A strategy implements :meth:`desired`, which writes ``pa``, ``pb``, ``dpa``, ``dpb`` (Pa, Pa/s)
    into its own attributes (no allocation in the loop). ``y`` and ``v`` (the estimated position
    and velocity) are passed for strategies whose constraint depends on the state, e.g. a
    position-dependent stiffness.
    """

    __slots__ = ("pa", "pb", "dpa", "dpb")
    name: ClassVar[str] = ""

    def __init__(self, constants: PlantConstants, settings) -> None:
        self.pa = self.pb = self.dpa = self.dpb = 0.0

    def desired(self, force: float, force_rate: float, y: float, v: float) -> None:  # pragma: no cover
        raise NotImplementedError


class LinearSplit(PressureSplit):
    """A constraint linear in the pressures, c_a·P_a + c_b·P_b = k, with 4.3.18: then
    P_ad = pa0 + ga·F, P_bd = pb0 − gb·F and the rates follow with the same gains."""

    __slots__ = ("pa0", "pb0", "ga", "gb")

    def __init__(self, constants: PlantConstants, settings) -> None:
        super().__init__(constants, settings)
        self.pa0 = self.pb0 = self.ga = self.gb = 0.0

    def desired(self, force: float, force_rate: float, y: float, v: float) -> None:
        ga, gb = self.ga, self.gb
        self.pa = self.pa0 + ga * force
        self.pb = self.pb0 - gb * force
        self.dpa = ga * force_rate
        self.dpb = -gb * force_rate


class MidRangeSplit(LinearSplit):
    """4.3.19: P_s − P_ad = P_bd − P_0, the pressures move symmetrically about the middle of the
    supply range, which gives the same maximum force in both directions. Solving with 4.3.18 gives
    4.3.20–4.3.21 (and 4.4.19–4.4.20 for backstepping); the rates are ±dF/dt/(A_a + A_b) (4.3.31)."""

    __slots__ = ()
    name = "mid-range"

    def __init__(self, constants: PlantConstants, settings) -> None:
        super().__init__(constants, settings)
        total = constants.area_a + constants.area_b
        sum_p = constants.supply + constants.atmosphere
        self.pa0 = constants.area_b * sum_p / total
        self.pb0 = constants.area_a * sum_p / total
        self.ga = self.gb = 1.0 / total


class MeanPressureSplit(LinearSplit):
    """(P_ad + P_bd)/2 = P_m, a chosen mean chamber pressure (setting ``mean_pressure``): a higher
    mean pressure stiffens the air springs (K ≈ κ·(P_a·A_a²/V_a + P_b·A_b²/V_b)) at the cost of
    force range in one direction. With 4.3.18: P_ad = (F + 2·P_m·A_b)/(A_a + A_b),
    P_bd = (2·P_m·A_a − F)/(A_a + A_b). ``mid-range`` is the case P_m = (P_s + P_0)/2."""

    __slots__ = ("mean",)
    name = "mean-pressure"

    def __init__(self, constants: PlantConstants, settings) -> None:
        super().__init__(constants, settings)
        mean = getattr(settings, "mean_pressure_Pa", None)
        if mean is None:
            raise SettingsError("pressure_split 'mean-pressure' needs the setting mean_pressure")
        if not constants.atmosphere < mean < constants.supply:
            raise SettingsError(
                f"controller setting mean_pressure: {mean:g} Pa must lie between the atmospheric ({constants.atmosphere:g} Pa) "
                f"and the supply pressure ({constants.supply:g} Pa)"
            )
        self.mean = float(mean)
        total = constants.area_a + constants.area_b
        self.pa0 = 2.0 * mean * constants.area_b / total
        self.pb0 = 2.0 * mean * constants.area_a / total
        self.ga = self.gb = 1.0 / total


#: ``pressure_split`` setting value → strategy class.
PRESSURE_SPLITS: dict[str, type[PressureSplit]] = {
    MidRangeSplit.name: MidRangeSplit,
    MeanPressureSplit.name: MeanPressureSplit,
}


def make_split(constants: PlantConstants, settings) -> PressureSplit:
    name = settings.pressure_split
    try:
        cls = PRESSURE_SPLITS[name]
    except KeyError:
        raise SettingsError(f"unknown pressure_split {name!r}; expected one of {', '.join(PRESSURE_SPLITS)}") from None
    return cls(constants, settings)


# ----------------------------------------------------------------------------------------------
# Flow distribution 4.3.32–4.3.35 and the back-solve of 3.4.3
# ----------------------------------------------------------------------------------------------


class FlowDistributor:
    """Desired chamber flows → four valve voltages.

    Chamber A: ṁ_ad > 0 charges through V1 (ṁ_1d = ṁ_ad, ṁ_2d = 0), else V2 exhausts
    (ṁ_1d = 0, ṁ_2d = −ṁ_ad) (4.3.32–4.3.33); chamber B likewise with V3/V4 (4.3.34–4.3.35).
    Each valve's voltage is its model's back-solve ``voltage_for(ṁ_id, P)`` at its chamber's
    pressure. A valve that should pass no flow gets the model's voltage for a zero flow (the dead
    zone for the identified valves: "set to the dead zone voltage for better dynamic performance",
    3.4.3), computed once here since that rule does not depend on the pressure. The voltages are
    clamped to [0, max voltage] of each valve.
    """

    __slots__ = ("_vf1", "_vf2", "_vf3", "_vf4", "closed1", "closed2", "closed3", "closed4",
                 "umax1", "umax2", "umax3", "umax4", "command")

    def __init__(self, valves, mid_pressure: float):
        if len(valves) != 4:
            raise ValueError(f"expected four valve models (V1..V4), got {len(valves)}")
        v1, v2, v3, v4 = valves
        self._vf1, self._vf2, self._vf3, self._vf4 = v1.voltage_for, v2.voltage_for, v3.voltage_for, v4.voltage_for
        umax = [float(v.max_voltage) for v in valves]
        self.umax1, self.umax2, self.umax3, self.umax4 = umax
        closed = [min(max(float(v.voltage_for(0.0, mid_pressure)), 0.0), u) for v, u in zip(valves, umax)]
        self.closed1, self.closed2, self.closed3, self.closed4 = closed
        self.command = ValveCommand(*closed)

    def distribute(self, flow_a: float, flow_b: float, pa: float, pb: float) -> ValveCommand:
        """**real-time** The reused command for desired chamber flows ``flow_a``, ``flow_b`` (kg/s)."""
        cmd = self.command
        if flow_a > 0.0:
            u = self._vf1(flow_a, pa)
            cmd.u1 = 0.0 if u < 0.0 else self.umax1 if u > self.umax1 else u
            cmd.u2 = self.closed2
        else:
            cmd.u1 = self.closed1
            u = self._vf2(-flow_a, pa)
            cmd.u2 = 0.0 if u < 0.0 else self.umax2 if u > self.umax2 else u
        if flow_b > 0.0:
            u = self._vf3(flow_b, pb)
            cmd.u3 = 0.0 if u < 0.0 else self.umax3 if u > self.umax3 else u
            cmd.u4 = self.closed4
        else:
            cmd.u3 = self.closed3
            u = self._vf4(-flow_b, pb)
            cmd.u4 = 0.0 if u < 0.0 else self.umax4 if u > self.umax4 else u
        return cmd


# ----------------------------------------------------------------------------------------------
# Settings shared by inverse dynamics and backstepping
# ----------------------------------------------------------------------------------------------


class ModelBasedSettings(Strict):
    """Settings of the model-based controllers (4.3, 4.4)."""

    velocity_threshold_m_per_s: Velocity = Field(
        1e-3, alias="velocity_threshold", ge=0,
        description="v_th of 4.3.17: below it the desired motion counts as stationary (1 mm/s by default)",
    )
    pressure_split: str = Field(
        "mid-range", alias="pressure_split",
        description="the second objective of 4.3.1 step (2): " + ", ".join(PRESSURE_SPLITS),
    )
    mean_pressure_Pa: Pressure | None = Field(
        None, alias="mean_pressure", gt=0, description="P_m of the mean-pressure split (absolute)",
    )
    friction_rate: Literal["numeric", "sliding", "off"] = Field(
        "numeric", alias="friction_rate",
        description="dF̂f/dt of 4.3.30/4.4.22: numeric (analytic sliding + numeric stationary), sliding, off",
    )
    friction_rate_cutoff_Hz: Frequency = Field(
        0.0, alias="friction_rate_cutoff", ge=0,
        description="low-pass on the numeric friction derivative; 0 = plain backward difference",
    )

    @field_validator("pressure_split")
    @classmethod
    def _known_split(cls, value: str) -> str:
        if value not in PRESSURE_SPLITS:
            raise ValueError(f"unknown pressure split {value!r}; expected one of {', '.join(PRESSURE_SPLITS)}")
        return value

    @model_validator(mode="after")
    def _mean_pressure_given(self):
        if self.pressure_split == MeanPressureSplit.name and self.mean_pressure_Pa is None:
            raise ValueError("pressure_split 'mean-pressure' needs mean_pressure (e.g. 0.4 MPa)")
        return self


class MisoController:
    """What the two model-based MISO controllers (4.3 and 4.4) share: the plant's constants in
    the forms their laws use, the friction feedforward, the pressure split, the flow distribution
    over the four valves, and the last tick's desired pressures and chamber flows (diagnostics)."""

    def _init_miso(self, system, settings, valves, friction, dt) -> PlantConstants:
        c = PlantConstants(system)
        self.constants = c
        self.mass = c.mass
        self.force_offset = c.load_force + c.atmosphere * c.area_rod  # F_l + P0·A_rod
        self.area_a, self.area_b = c.area_a, c.area_b
        self.aa_rt = c.area_a / c.rt      # A_a/RT
        self.ab_rt = c.area_b / c.rt
        self.inv_krt = 1.0 / c.krt        # 1/(κRT)
        self.dead_a = c.dead_a
        self.ab_l_vb0 = c.area_b * c.stroke + c.dead_b  # V_b = A_b·(L − y) + V_b0 = this − A_b·y
        self.friction = FrictionFeedforward(
            friction, c, settings.velocity_threshold_m_per_s, dt,
            settings.friction_rate, settings.friction_rate_cutoff_Hz,
        )
        self.split = make_split(c, settings)
        self.distributor = FlowDistributor(valves, 0.5 * (c.supply + c.atmosphere))
        self.pa_d = self.pb_d = 0.0
        self.flow_a = self.flow_b = 0.0
        return c

    def reset(self) -> None:
        self.friction.reset()
        self.pa_d = self.pb_d = 0.0
        self.flow_a = self.flow_b = 0.0
