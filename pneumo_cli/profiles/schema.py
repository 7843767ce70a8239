"""Typed, validated profiles. Attribute names carry SI units; YAML keys are the short aliases.

A bare number in YAML is in SI units; a string may carry a unit ("9.525 mm"). Every model forbids
unknown keys, so a typo is an error rather than a silently ignored setting. Plugin-specific blocks
(a valve model's coefficients, a controller's gains, a backend's settings) are kept as mappings
here and validated against the plugin's own schema when the profile is resolved.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from pneumo_cli.units import describe_pressure
from pneumo_cli.profiles.quantities import (
    Acceleration,
    Damping,
    Force,
    Frequency,
    GasConstant,
    Length,
    LengthPerVolt,
    MarkedPressure,
    Mass,
    MassFlow,
    Number,
    Pressure,
    PressurePerVolt,
    Temperature,
    Time,
    Velocity,
    Voltage,
    Volume,
)


def plausible(low: float, high: float, unit: str, what: str = ""):
    """A broad physical range for a value (SI units): outside it the profile is refused, the range
    in the message. Broad on purpose: it catches a lost unit or a typo (1e-30 kg, 1e12 Pa, 1e-9 K),
    not an unusual but real design."""

    def check(value):
        if value is None:
            return value
        if not (low <= value <= high):
            kind = f" for {what}" if what else ""
            raise ValueError(f"{value:g} {unit} is outside the plausible range{kind}, {low:g} to {high:g} {unit}")
        return value

    return AfterValidator(check)


MASS_RANGE = plausible(1e-3, 1e4, "kg", "a moving mass")
PRESSURE_RANGE = plausible(1e3, 1e8, "Pa", "an absolute pressure")
TEMPERATURE_RANGE = plausible(100.0, 1000.0, "K", "a gas temperature")
RATE_RANGE = plausible(1.0, 1e5, "Hz", "a loop rate")


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=False)


PluginBlocks = dict[str, dict[str, Any]]


class CylinderProfile(Strict):
    model: str = Field("", alias="model", description="manufacturer's model name")
    bore_m: Annotated[Length, plausible(1e-4, 2.0, "m", "a bore")] = Field(alias="bore", gt=0)
    rod_m: Length = Field(alias="rod", ge=0, description="0 for a pair of opposed single-acting cylinders")
    stroke_m: Annotated[Length, plausible(1e-4, 20.0, "m", "a stroke")] = Field(alias="stroke", gt=0)
    dead_volume_a_m3: Annotated[Volume, plausible(1e-12, 1.0, "m^3", "a dead volume")] = Field(alias="dead_volume_a", gt=0)
    dead_volume_b_m3: Annotated[Volume, plausible(1e-12, 1.0, "m^3", "a dead volume")] = Field(alias="dead_volume_b", gt=0)

    @model_validator(mode="after")
    def _rod_inside_bore(self):
        if self.rod_m >= self.bore_m:
            raise ValueError(f"rod ({self.rod_m} m) must be thinner than the bore ({self.bore_m} m)")
        return self

    @property
    def area_a_m2(self) -> float:
        return math.pi * self.bore_m**2 / 4.0

    @property
    def area_rod_m2(self) -> float:
        return math.pi * self.rod_m**2 / 4.0

    @property
    def area_b_m2(self) -> float:
        return self.area_a_m2 - self.area_rod_m2


class LoadProfile(Strict):
    moving_mass_kg: Annotated[Mass, MASS_RANGE] = Field(alias="moving_mass", gt=0)
    orientation: Literal["horizontal", "vertical"] = Field("horizontal", alias="orientation")
    gravity_m_per_s2: Annotated[Acceleration, plausible(0.0, 100.0, "m/s^2", "gravity")] = Field(9.81, alias="gravity", ge=0)

    @property
    def load_force_N(self) -> float:
        """F_l of 3.3.18: zero horizontally, M·g vertically (the rod extends upwards)."""
        return self.moving_mass_kg * self.gravity_m_per_s2 if self.orientation == "vertical" else 0.0


class GasProfile(Strict):
    supply_pressure_Pa: Annotated[MarkedPressure, PRESSURE_RANGE] = Field(alias="supply_pressure", gt=0)
    atmospheric_pressure_Pa: Annotated[Pressure, plausible(1e3, 2e5, "Pa", "the atmospheric pressure")] = Field(101325.0, alias="atmospheric_pressure", gt=0)
    temperature_K: Annotated[Temperature, TEMPERATURE_RANGE] = Field(293.15, alias="temperature", gt=0)
    gas_constant_J_per_kgK: Annotated[GasConstant, plausible(10.0, 1e4, "J/(kg K)", "a specific gas constant")] = Field(287.0, alias="gas_constant", gt=0)
    heat_capacity_ratio: Annotated[Number, plausible(1.0, 1.7, "", "a heat capacity ratio")] = Field(1.4, alias="heat_capacity_ratio", gt=1)

    @model_validator(mode="after")
    def _supply_above_atmosphere(self):
        if self.supply_pressure_Pa <= self.atmospheric_pressure_Pa:
            raise ValueError(
                f"supply_pressure ({self.supply_pressure_Pa:g} Pa) must be above "
                f"atmospheric_pressure ({self.atmospheric_pressure_Pa:g} Pa); pressures are absolute"
            )
        return self


class ValveProfile(Strict):
    """One 2-way valve. Keys other than the common ones are blocks named after a valve model."""

    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=False)

    dead_zone_V: Voltage = Field(alias="dead_zone", ge=0, le=5)
    max_flow_kg_per_s: Annotated[MassFlow, plausible(1e-9, 10.0, "kg/s", "a valve's maximum flow")] = Field(alias="max_flow", gt=0)
    max_voltage_V: Voltage = Field(5.0, alias="max_voltage", gt=0, le=10)
    model: str | None = Field(None, alias="model", description="overrides valves.model for this valve")

    @property
    def model_blocks(self) -> PluginBlocks:
        return dict(self.model_extra or {})

    @model_validator(mode="after")
    def _dead_zone_below_max(self):
        if self.dead_zone_V >= self.max_voltage_V:
            raise ValueError(f"dead_zone ({self.dead_zone_V} V) must be below max_voltage ({self.max_voltage_V} V)")
        for key, block in (self.model_extra or {}).items():
            if not isinstance(block, dict):
                raise ValueError(
                    f"unknown key {key!r}: expected dead_zone, max_flow, max_voltage, or a mapping of a valve model's parameters"
                )
        return self


class ValvesProfile(Strict):
    model: str = Field("bipolynomial", alias="model")
    v1: ValveProfile
    v2: ValveProfile
    v3: ValveProfile
    v4: ValveProfile

    @property
    def as_list(self) -> list[ValveProfile]:
        return [self.v1, self.v2, self.v3, self.v4]


class FrictionProfile(Strict):
    """The Stribeck parameters of 3.5.1; other models read them and add a block of their own."""

    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=False)

    model: str = Field("stribeck", alias="model")
    coulomb_N: Annotated[Force, plausible(0.0, 1e6, "N", "a friction force")] = Field(alias="coulomb", ge=0)
    static_N: Annotated[Force, plausible(0.0, 1e6, "N", "a friction force")] = Field(alias="static", ge=0)
    viscous_N_s_per_m: Annotated[Damping, plausible(0.0, 1e7, "N s/m", "a viscous friction")] = Field(alias="viscous", ge=0)
    stribeck_velocity_m_per_s: Annotated[Velocity, plausible(1e-7, 100.0, "m/s", "a Stribeck velocity")] = Field(alias="stribeck_velocity", gt=0)
    stick_velocity_m_per_s: Velocity = Field(
        1e-6, alias="stick_velocity", gt=0, description="a sliding piston slower than this sticks if it can"
    )

    @model_validator(mode="after")
    def _blocks_are_mappings(self):
        if self.static_N < self.coulomb_N:
            raise ValueError(f"static ({self.static_N} N) must be at least coulomb ({self.coulomb_N} N)")
        for key, block in (self.model_extra or {}).items():
            if not isinstance(block, dict):
                raise ValueError(f"unknown key {key!r}: expected a friction parameter or a mapping of a model's parameters")
        return self

    @property
    def model_blocks(self) -> PluginBlocks:
        return dict(self.model_extra or {})


class LinearCalibration(Strict):
    """physical = gain · volts + offset (3.2.1, 3.2.2)."""

    gain: float = Field(alias="gain")
    offset: float = Field(alias="offset")

    @model_validator(mode="after")
    def _gain_nonzero(self):
        if self.gain == 0:
            raise ValueError("gain must not be zero (the calibration must be invertible)")
        return self


class PressureCalibration(Strict):
    """Gauge pressure = gain · volts + offset; the chain adds the atmospheric pressure (3.2.1)."""

    gain_Pa_per_V: PressurePerVolt = Field(alias="gain")
    offset_Pa: Pressure = Field(alias="offset")

    @model_validator(mode="after")
    def _gain_nonzero(self):
        if self.gain_Pa_per_V == 0:
            raise ValueError("gain must not be zero (the calibration must be invertible)")
        return self


class PositionCalibration(Strict):
    gain_m_per_V: LengthPerVolt = Field(alias="gain")
    offset_m: Length = Field(alias="offset")

    @model_validator(mode="after")
    def _gain_nonzero(self):
        if self.gain_m_per_V == 0:
            raise ValueError("gain must not be zero (the calibration must be invertible)")
        return self


class LowPassProfile(Strict):
    order: int = Field(4, alias="order", ge=1, le=8)
    cutoff_Hz: Frequency = Field(200.0, alias="cutoff", gt=0)


class NoiseProfile(Strict):
    """Sensor noise a simulator adds to its raw volts (3.2.3), and the ADC's quantization."""

    pressure_Pa: Pressure = Field(1.5e3, alias="pressure", ge=0)
    position_m: Length = Field(0.02e-3, alias="position", ge=0)
    pressure_frequency_Hz: Frequency = Field(270.0, alias="pressure_frequency", gt=0)
    position_frequency_Hz: Frequency = Field(380.0, alias="position_frequency", gt=0)
    adc_bits: int = Field(12, alias="adc_bits", ge=0, le=24)
    adc_range_V: Voltage = Field(10.0, alias="adc_range", gt=0)
    seed: int = Field(0, alias="seed", ge=0)  # Random(-n) would draw the noise of Random(n)


class SensorsProfile(Strict):
    mode: Literal["ideal", "observer", "full"] = Field("observer", alias="mode")
    pressure_a: PressureCalibration
    pressure_b: PressureCalibration
    position: PositionCalibration
    lowpass: LowPassProfile = Field(default_factory=LowPassProfile)
    observer_gain_per_s: Frequency = Field(200.0, alias="observer_gain", gt=0)
    noise: NoiseProfile = Field(default_factory=NoiseProfile)
    settle_s: Annotated[Time, plausible(0.0, 60.0, "s", "a settling time")] = Field(
        0.2, alias="settle", ge=0,
        description="the sensor chain runs this long on the resting plant before t = 0 (a loop that has been "
                    "running with the valves shut), so filters and observers start settled")


class OverrunProfile(Strict):
    policy: Literal["warn", "abort"] = Field("warn", alias="policy")
    max_consecutive: int = Field(10, alias="max_consecutive", ge=1)


class MissedTicksProfile(Strict):
    """A paced run's missed ticks (sample clocks it could not keep): abort (the default: safe state
    at once), or warn (an explicit choice: the run goes on); over the limits the run exits 4 either way.
    ``max_gap``: the longest time between two control updates (a period plus the lateness of a
    late tick); on a cylinder a longer blackout with the valves holding a driving command can end
    in the end stop."""

    policy: Literal["warn", "abort"] = Field("abort", alias="policy")
    max_gap_s: Annotated[Time, plausible(1e-4, 10.0, "s", "a control gap")] = Field(
        0.02, alias="max_gap", gt=0, description="longest time without a control update")
    max_rate: float = Field(0.01, alias="max_rate", ge=0, le=1, description="largest fraction of ticks missed")
    max_consecutive: int = Field(50, alias="max_consecutive", ge=1, description="longest run of missed ticks")


class PlausibilityProfile(Strict):
    """Sensor readings no sound sensor gives; always checked, a safe stop when broken."""

    position_tolerance_m: Length = Field(1e-3, alias="position_tolerance", ge=0,
                                         description="how far outside the physical stroke an estimate may lie")
    pressure_tolerance_Pa: Pressure = Field(3e5, alias="pressure_tolerance", ge=0,
                                            description="how far above supply a chamber pressure may lie (a chamber "
                                                        "compressed by the piston rises above supply)")
    vacuum_tolerance_Pa: Pressure = Field(2e4, alias="vacuum_tolerance", ge=0,
                                          description="how far below vacuum (0 Pa absolute) a pressure reading may lie")
    rail_ticks: int = Field(5, alias="rail_ticks", ge=1, description="ticks an input may sit at the ADC rail")


class RealtimeProfile(Strict):
    """The OS scheduling ``pneumo run`` asks for (refused gracefully where not permitted)."""

    enabled: bool = Field(True, alias="enabled")
    priority: int = Field(50, alias="priority", ge=1, le=99, description="SCHED_FIFO priority")
    cpu: int | None = Field(None, alias="cpu", ge=0, description="the CPU to pin the loop to; default the last one")
    lock_memory: bool = Field(True, alias="lock_memory")


class LoopProfile(Strict):
    rate_Hz: Annotated[Frequency, RATE_RANGE] = Field(1000.0, alias="rate", gt=0)
    budget_fraction: float = Field(0.5, alias="budget_fraction", gt=0, le=1)
    overrun: OverrunProfile = Field(default_factory=OverrunProfile)
    missed_ticks: MissedTicksProfile = Field(default_factory=MissedTicksProfile)
    plausibility: PlausibilityProfile = Field(default_factory=PlausibilityProfile)
    realtime: RealtimeProfile = Field(default_factory=RealtimeProfile)
    safe_state: Literal["vent", "hold"] = Field("vent", alias="safe_state")
    stroke_margin_m: Length = Field(
        0.0, alias="stroke_margin", ge=0,
        description="safe stop when the measured position comes closer than this to either end stop; 0 = off",
    )
    pressure_limit_Pa: Annotated[MarkedPressure, PRESSURE_RANGE] | None = Field(None, alias="pressure_limit", gt=0)
    flush_interval_s: Annotated[Time, plausible(1e-3, 60.0, "s", "a flush interval")] = Field(0.1, alias="flush_interval", gt=0)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_Hz


class BackendProfile(Strict):
    """Which backend, and a block of settings per backend name."""

    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=False)

    name: str = Field("sim", alias="name")

    @property
    def blocks(self) -> PluginBlocks:
        return dict(self.model_extra or {})

    @model_validator(mode="after")
    def _blocks_are_mappings(self):
        for key, block in (self.model_extra or {}).items():
            if not isinstance(block, dict):
                raise ValueError(f"unknown key {key!r}: expected name, or a mapping of a backend's settings")
        return self


class ControllerProfile(Strict):
    """A controller's named gain sets and its settings."""

    gain_set: str = Field("experiment", alias="gain_set")
    gains: dict[str, dict[str, Any]] = Field(default_factory=dict, alias="gains")
    settings: dict[str, Any] = Field(default_factory=dict, alias="settings")

    @model_validator(mode="after")
    def _gain_set_exists(self):
        if self.gains and self.gain_set not in self.gains:
            raise ValueError(f"gain_set {self.gain_set!r} is not one of the gain sets: {', '.join(sorted(self.gains))}")
        return self


class InitialState(Strict):
    """Where a simulation starts. Unset values: the reference's start, mid-range pressures (docs/design.md, decisions)."""

    position_m: Length | None = Field(None, alias="position")
    pressure_a_Pa: Annotated[Pressure, PRESSURE_RANGE] | None = Field(None, alias="pressure_a", gt=0)
    pressure_b_Pa: Annotated[Pressure, PRESSURE_RANGE] | None = Field(None, alias="pressure_b", gt=0)


class SystemProfile(Strict):
    name: str = Field(alias="name")
    description: str = Field("", alias="description")
    cylinder: CylinderProfile
    load: LoadProfile
    gas: GasProfile
    valves: ValvesProfile
    friction: FrictionProfile
    sensors: SensorsProfile
    loop: LoopProfile = Field(default_factory=LoopProfile)
    backend: BackendProfile = Field(default_factory=BackendProfile)
    initial: InitialState = Field(default_factory=InitialState)
    controller: str = Field("backstepping", alias="controller", description="the default controller")
    trajectory: str = Field("step-20mm", alias="trajectory", description="the default trajectory")
    controllers: dict[str, ControllerProfile] = Field(default_factory=dict, alias="controllers")

    @model_validator(mode="after")
    def _lowpass_below_nyquist(self):
        cutoff, rate = self.sensors.lowpass.cutoff_Hz, self.loop.rate_Hz
        if cutoff >= 0.5 * rate:
            raise ValueError(
                f"sensors.lowpass.cutoff ({cutoff:g} Hz) must lie below half the loop rate ({0.5 * rate:g} Hz)"
            )
        return self

    @model_validator(mode="after")
    def _margin_inside_the_stroke(self):
        if 2.0 * self.loop.stroke_margin_m >= self.cylinder.stroke_m:
            raise ValueError(
                f"loop.stroke_margin ({self.loop.stroke_margin_m:g} m) leaves no stroke: it must be under half "
                f"the stroke ({self.cylinder.stroke_m:g} m)"
            )
        return self

    @model_validator(mode="after")
    def _pressure_limit_above_supply(self):
        limit = self.loop.pressure_limit_Pa
        if limit is not None and limit < self.gas.supply_pressure_Pa:
            atmosphere = self.gas.atmospheric_pressure_Pa
            raise ValueError(
                f"loop.pressure_limit ({describe_pressure(limit, atmosphere)}) is below the supply pressure "
                f"({describe_pressure(self.gas.supply_pressure_Pa, atmosphere)}); raise it above the supply"
            )
        return self

    @property
    def safe_voltages(self) -> tuple[float, float, float, float]:
        """The valve voltages of ``loop.safe_state``, every backend's one source: ``vent`` closes the
        charging valves (V1, V3) and opens the exhausting ones (V2, V4) fully, at their own maximum
        voltage; ``hold`` closes all four."""
        if self.loop.safe_state == "vent":
            v = self.valves.as_list
            return (0.0, v[1].max_voltage_V, 0.0, v[3].max_voltage_V)
        return (0.0, 0.0, 0.0, 0.0)


class TrajectoryProfile(Strict):
    """A trajectory file: its kind (a trajectory plugin) and that plugin's parameters."""

    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=False)

    name: str = Field("", alias="name")
    description: str = Field("", alias="description")
    kind: str = Field(alias="kind")

    @property
    def params(self) -> dict[str, Any]:
        return dict(self.model_extra or {})
