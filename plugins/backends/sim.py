"""The simulator backend: the plant model of chapter 3 behind the same interface as a DAQ board."""

from __future__ import annotations

import math
import random
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from pneumo_cli import rig as laws
from pneumo_cli.interfaces import Estimate, RawSample, ValveCommand
from pneumo_cli.physics import PlantConstants
from pneumo_cli.plant import INTEGRATORS, Plant
from pneumo_cli.profiles.quantities import Frequency, LeakConductance, Number, Time, Voltage, VoltPerSecond
from pneumo_cli.profiles.schema import Strict, SystemProfile, plausible
from pneumo_cli.rig import RigParameters
from pneumo_cli.signals import Calibration


class ValveDynamics(Strict):
    """Each valve's effective opening follows its voltage (order 0: at once, as the model has it)."""

    order: int = Field(0, alias="order", ge=0, le=2, description="0 none, 1 first-order lag, 2 second-order")
    time_constant_s: Annotated[Time, plausible(0.0, 1.0, "s", "a valve time constant")] = Field(
        0.0, alias="time_constant", ge=0, description="first order: tau of tau*du_e/dt = u - u_e")
    bandwidth_Hz: Annotated[Frequency, plausible(0.0, 1e5, "Hz", "a valve bandwidth")] = Field(
        0.0, alias="bandwidth", ge=0, description="second order: natural frequency")
    damping: Number = Field(0.7, alias="damping", gt=0, le=10, description="second order: damping ratio")
    rate_limit_V_per_s: VoltPerSecond | None = Field(None, alias="rate_limit", gt=0, description="slew rate limit")

    @model_validator(mode="after")
    def _complete(self):
        if self.order == 1 and self.time_constant_s <= 0:
            raise ValueError("order 1 needs time_constant > 0")
        if self.order == 2 and self.bandwidth_Hz <= 0:
            raise ValueError("order 2 needs bandwidth > 0")
        return self


class Dac(Strict):
    bits: int = Field(0, alias="bits", ge=0, le=24, description="0: no output quantisation")
    range_V: Voltage = Field(10.0, alias="range", gt=0, description="the output span the levels cover")


class Leak(Strict):
    """Laminar leak conductances (mass flow per pressure difference)."""

    a_kg_per_s_Pa: LeakConductance = Field(0.0, alias="a", ge=0, description="chamber A to the atmosphere")
    b_kg_per_s_Pa: LeakConductance = Field(0.0, alias="b", ge=0, description="chamber B to the atmosphere")
    across_kg_per_s_Pa: LeakConductance = Field(0.0, alias="across", ge=0, description="across the piston seal")


class RigFriction(Strict):
    scale: Number = Field(1.0, alias="scale", gt=0, le=10, description="the plant's Coulomb, static and viscous "
                          "friction over the profile's")
    spread: Number = Field(0.0, alias="spread", ge=0, le=1, description="run-to-run relative standard deviation of "
                           "that factor, drawn from sensors.noise.seed")


class RigEffects(Strict):
    """Plant-only effects of a real bench that the controllers' model does not know (docs/rig-twin.md);
    every one off by default."""

    valve_dynamics: ValveDynamics = Field(default_factory=ValveDynamics, alias="valve_dynamics")
    latency_ticks: int = Field(0, alias="latency_ticks", ge=0, le=laws.MAX_LATENCY_TICKS,
                               description="a command computed at tick k acts from tick k + latency_ticks")
    dac: Dac = Field(default_factory=Dac, alias="dac")
    leak: Leak = Field(default_factory=Leak, alias="leak")
    friction: RigFriction = Field(default_factory=RigFriction, alias="friction")


class SimBackend:
    """Simulated cylinder, valves and sensors (the plant of 3.3–3.5, integrated with a fixed sub-step).

    ``read`` gives the sensor volts by inverting the calibrations of the true state (plus the noise
    and ADC quantization of 3.2.3 when ``sensors.mode`` is ``full``) and the true state itself;
    ``write`` advances the plant by one loop period with the command held.
    """

    api_version = 1
    realtime_clock = False
    provides_truth = True
    settles_at_rest = True

    class Settings(Strict):
        substep_s: Annotated[Time, plausible(1e-6, 1e-3, "s", "a plant sub-step")] = Field(1e-4, alias="substep", gt=0, le=1e-3)
        integrator: Literal["rk4", "rk2", "euler"] = Field("rk2", alias="integrator")
        valve_model: str | None = Field(None, alias="valve_model", description="the plant's valve model, if not valves.model")
        plant: dict[str, Any] = Field(
            default_factory=dict, alias="plant",
            description="a partial profile merged into the plant's copy only (model mismatch: the controllers keep the "
                        "profile's values), e.g. {load: {moving_mass: 2.326 kg}}",
        )
        rig: RigEffects = Field(default_factory=RigEffects, alias="rig",
                                description="plant-only effects of a real bench: valve dynamics, I/O latency, DAC, leaks, "
                                            "friction scale and spread")

    def __init__(self, system: SystemProfile, settings: Settings, start_position: float | None = None):
        from pneumo_cli.build import build_friction, build_valves

        assert settings.integrator in INTEGRATORS
        self.system = system
        self.rig = settings.rig
        plant_system = _plant_profile(system, settings.plant) if settings.plant else system
        self.friction_factor = _friction_factor(system, settings.rig.friction)
        if self.friction_factor != 1.0:
            plant_system = _scaled_friction(plant_system, self.friction_factor)
        self.plant_system = plant_system
        self.constants = PlantConstants(plant_system)
        self.period = system.loop.period_s
        self.plant = Plant(
            self.constants,
            build_valves(plant_system, settings.valve_model),
            build_friction(plant_system),
            settings.substep_s,
            settings.integrator,
        )
        self.calibration = Calibration(system.sensors, self.constants.atmosphere)
        self.start_position = start_position
        self.noisy = system.sensors.mode == "full"
        self.ideal_sensors = system.sensors.mode == "ideal"
        self._noise = _SensorNoise(system, self.period) if self.noisy else None
        self._truth = Estimate(a=math.nan)
        self._raw = RawSample(truth=self._truth)
        self.command = ValveCommand()
        self.opened = False
        self.rig_parameters = _rig_parameters(settings.rig, self.period, settings.substep_s)
        self.rig_state = laws.RigState.fresh()

    def open(self) -> None:
        c = self.constants
        init = self.system.initial
        y = init.position_m if init.position_m is not None else (self.start_position or 0.0)
        pa, pb = c.balanced_pressures()
        pa = init.pressure_a_Pa if init.pressure_a_Pa is not None else pa
        pb = init.pressure_b_Pa if init.pressure_b_Pa is not None else pb
        self.plant.reset(y, pa, pb)
        held = self.command
        self.rig_state = laws.RigState.fresh((held.u1, held.u2, held.u3, held.u4))
        self.opened = True

    def read(self) -> RawSample:
        plant, truth, raw, cal = self.plant, self._truth, self._raw, self.calibration
        truth.y, truth.v, truth.pa, truth.pb = plant.y, plant.v, plant.pa, plant.pb
        if self.ideal_sensors:  # only the ideal chain reads the true acceleration (one more rates call)
            truth.a = plant.accel
        y_V = (plant.y - cal.y_offset) / cal.y_gain
        pa_V = (plant.pa - cal.pa_offset) / cal.pa_gain
        pb_V = (plant.pb - cal.pb_offset) / cal.pb_gain
        if self._noise is not None:
            y_V, pa_V, pb_V = self._noise.apply(y_V, pa_V, pb_V)
        raw.y_V, raw.pa_V, raw.pb_V = y_V, pa_V, pb_V
        return raw

    def write(self, command: ValveCommand) -> None:
        held = self.command
        held.u1, held.u2, held.u3, held.u4 = command.u1, command.u2, command.u3, command.u4
        if self.rig_parameters is None:
            self.plant.advance(held.u1, held.u2, held.u3, held.u4, self.period)
        else:
            self._rig_tick(held.u1, held.u2, held.u3, held.u4)

    def skip(self, ticks: int) -> None:
        """Ticks the real-time loop missed: the plant runs on through them with the last command
        held, as a real cylinder would (optional backend method, called by the executor)."""
        held = self.command
        if self.rig_parameters is None:
            self.plant.advance(held.u1, held.u2, held.u3, held.u4, ticks * self.period)
        else:
            for _ in range(ticks):
                self._rig_tick(held.u1, held.u2, held.u3, held.u4)

    def _rig_tick(self, u1: float, u2: float, u3: float, u4: float) -> None:
        """One loop period of the rig-grade plant: the command through the latency queue and the
        DAC, then, sub-step by sub-step, the valves' opening dynamics, the chambers and the leaks
        (pneumo_cli/rig.py; the compiled kernel composes the same functions in the same order)."""
        p, state, plant = self.rig_parameters, self.rig_state, self.plant
        assert p is not None
        u1, u2, u3, u4 = laws.delay(state.queue, p.latency_ticks, u1, u2, u3, u4)
        lsb = p.dac_lsb
        u1, u2, u3, u4 = laws.quantise(u1, lsb), laws.quantise(u2, lsb), laws.quantise(u3, lsb), laws.quantise(u4, lsb)
        if not p.per_substep:
            plant.advance(u1, u2, u3, u4, self.period)
            return
        ue, ued = state.ue, state.ued
        order, k, rate_step, h = p.lag_order, p.lag, p.rate_step, p.substep_s
        leaky = p.leaky
        c = self.constants
        for _ in range(p.substeps):
            if order:
                ue[0], ued[0] = laws.lag_step(order, k, rate_step, u1, ue[0], ued[0])
                ue[1], ued[1] = laws.lag_step(order, k, rate_step, u2, ue[1], ued[1])
                ue[2], ued[2] = laws.lag_step(order, k, rate_step, u3, ue[2], ued[2])
                ue[3], ued[3] = laws.lag_step(order, k, rate_step, u4, ue[3], ued[3])
            else:
                ue[0], ue[1], ue[2], ue[3] = u1, u2, u3, u4
            plant.advance(ue[0], ue[1], ue[2], ue[3], h)
            if leaky:
                y = plant.y
                plant.pa, plant.pb = laws.leak_step(plant.pa, plant.pb, c.area_a * y + c.dead_a,
                                                    c.area_b * (c.stroke - y) + c.dead_b, c.atmosphere, c.krt,
                                                    p.leak_a, p.leak_b, p.leak_ab, h)

    def safe(self) -> None:
        held = self.command
        held.u1, held.u2, held.u3, held.u4 = self.system.safe_voltages

    def close(self) -> None:
        self.opened = False


def _rig_parameters(rig: RigEffects, period: float, substep: float) -> RigParameters | None:
    """The rig block as the numbers both paths use; None when every effect is off (the model's plant)."""
    dyn, leak = rig.valve_dynamics, rig.leak
    if (dyn.order == 0 and rig.latency_ticks == 0 and rig.dac.bits == 0 and leak.a_kg_per_s_Pa == 0
            and leak.b_kg_per_s_Pa == 0 and leak.across_kg_per_s_Pa == 0):
        return None
    steps = max(1, int(round(period / substep)))
    h = period / steps
    lag = laws.lag_constants(dyn.order, dyn.time_constant_s, dyn.bandwidth_Hz, dyn.damping, h) if dyn.order else (0.0,) * 6
    rate = dyn.rate_limit_V_per_s
    return RigParameters(
        latency_ticks=rig.latency_ticks,
        dac_lsb=rig.dac.range_V / 2**rig.dac.bits if rig.dac.bits else 0.0,
        lag_order=dyn.order, lag=lag, rate_step=rate * h if rate is not None else 0.0,
        leak_a=leak.a_kg_per_s_Pa, leak_b=leak.b_kg_per_s_Pa, leak_ab=leak.across_kg_per_s_Pa,
        substeps=steps, substep_s=h,
    )


def _friction_factor(system: SystemProfile, friction: RigFriction) -> float:
    """The rig's factor on the plant's Coulomb, static and viscous friction: ``scale`` times, for a
    ``spread`` > 0, 1 + spread·N(0, 1) drawn once per run from its own stream of
    ``sensors.noise.seed`` (repeats with other seeds spread as a rig's repeats do; a seed repeats
    its run)."""
    factor = friction.scale
    if friction.spread > 0:
        draw = random.Random(f"rig-friction:{system.sensors.noise.seed}").gauss(0.0, 1.0)
        factor *= max(0.2, 1.0 + friction.spread * draw)
    return factor


def _scaled_friction(system: SystemProfile, factor: float) -> SystemProfile:
    f = system.friction
    return _plant_profile(system, {"friction": {"coulomb": f.coulomb_N * factor, "static": f.static_N * factor,
                                                "viscous": f.viscous_N_s_per_m * factor}})


def _merge(base: dict, extra: dict) -> dict:
    merged = dict(base)
    for key, value in extra.items():
        merged[key] = _merge(merged[key], value) if isinstance(value, dict) and isinstance(merged.get(key), dict) else value
    return merged


def _plant_profile(system: SystemProfile, overrides: dict[str, Any]) -> SystemProfile:
    """The system the plant simulates: the profile with ``backend.sim.plant`` merged in."""
    from pneumo_cli.profiles.loader import dump, validate

    return validate(SystemProfile, _merge(dump(system), overrides), f"{system.name}.yaml", "backend.sim.plant")


class _SensorNoise:
    """Sensor noise of 3.2.3 in volts: a tone near the measured frequency (270 Hz pressure, 380 Hz
    LVDT) plus white noise, sized so that after the profile's low-pass the peaks match the measured
    ±1.5 kPa and ±0.02 mm; then ADC quantization."""

    def __init__(self, system: SystemProfile, period: float):
        from scipy import signal

        sensors = system.sensors
        noise = sensors.noise
        rate = 1.0 / period
        lp = sensors.lowpass
        b, a = signal.butter(lp.order, min(lp.cutoff_Hz, 0.49 * rate), fs=rate)

        def gain_at(freq: float) -> float:
            freq = min(freq, 0.49 * rate)
            _, h = signal.freqz(b, a, worN=[freq], fs=rate)
            return max(float(abs(h[0])), 1e-3)

        self.rng = random.Random(noise.seed)
        cal = Calibration(sensors, system.gas.atmospheric_pressure_Pa)
        # Half of each budget to the tone, half to the white part (whose filtered peak is ~3σ·0.6).
        pressure_tone = 0.5 * noise.pressure_Pa / gain_at(noise.pressure_frequency_Hz)
        position_tone = 0.5 * noise.position_m / gain_at(noise.position_frequency_Hz)
        self.tone_V = (
            position_tone / abs(cal.y_gain),
            pressure_tone / abs(cal.pa_gain),
            pressure_tone / abs(cal.pb_gain),
        )
        self.white_V = (
            noise.position_m / 6.0 / abs(cal.y_gain),
            noise.pressure_Pa / 6.0 / abs(cal.pa_gain),
            noise.pressure_Pa / 6.0 / abs(cal.pb_gain),
        )
        self.step = (
            2.0 * math.pi * noise.position_frequency_Hz * period,
            2.0 * math.pi * noise.pressure_frequency_Hz * period,
            2.0 * math.pi * noise.pressure_frequency_Hz * period,
        )
        self.phase = [self.rng.uniform(0, 2 * math.pi) for _ in range(3)]
        self.lsb = noise.adc_range_V / (2**noise.adc_bits) if noise.adc_bits > 0 else 0.0

    def apply(self, y_V: float, pa_V: float, pb_V: float) -> tuple[float, float, float]:
        out = []
        gauss = self.rng.gauss
        lsb = self.lsb
        for i, x in enumerate((y_V, pa_V, pb_V)):
            self.phase[i] += self.step[i]  # a steady tone: its level after the low-pass is then exact
            x += self.tone_V[i] * math.sin(self.phase[i]) + gauss(0.0, self.white_V[i])
            if lsb:
                x = round(x / lsb) * lsb
            out.append(x)
        return out[0], out[1], out[2]
