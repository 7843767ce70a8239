"""The simulator backend: the plant model of chapter 3 behind the same interface as a DAQ board."""

from __future__ import annotations

import math
import random
from typing import Annotated, Any, Literal

from pydantic import Field

from pneumo_cli.interfaces import Estimate, RawSample, ValveCommand
from pneumo_cli.physics import PlantConstants
from pneumo_cli.plant import INTEGRATORS, Plant
from pneumo_cli.profiles.quantities import Time
from pneumo_cli.profiles.schema import Strict, SystemProfile, plausible
from pneumo_cli.signals import Calibration


class SimBackend:
    """Simulated cylinder, valves and sensors (the plant of 3.3–3.5, integrated with a fixed sub-step).

    ``read`` gives the sensor volts by inverting the calibrations of the true state (plus the noise
    and ADC quantization of 3.2.3 when ``sensors.mode`` is ``full``) and the true state itself;
    ``write`` advances the plant by one loop period with the command held.
    """

    api_version = 1
    realtime_clock = False
    provides_truth = True

    class Settings(Strict):
        substep_s: Annotated[Time, plausible(1e-6, 1e-3, "s", "a plant sub-step")] = Field(1e-4, alias="substep", gt=0, le=1e-3)
        integrator: Literal["rk4", "rk2", "euler"] = Field("rk2", alias="integrator")
        valve_model: str | None = Field(None, alias="valve_model", description="the plant's valve model, if not valves.model")
        plant: dict[str, Any] = Field(
            default_factory=dict, alias="plant",
            description="a partial profile merged into the plant's copy only (model mismatch: the controllers keep the "
                        "profile's values), e.g. {load: {moving_mass: 2.326 kg}}",
        )

    def __init__(self, system: SystemProfile, settings: Settings, start_position: float | None = None):
        from pneumo_cli.build import build_friction, build_valves

        assert settings.integrator in INTEGRATORS
        self.system = system
        plant_system = _plant_profile(system, settings.plant) if settings.plant else system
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

    def open(self) -> None:
        c = self.constants
        init = self.system.initial
        y = init.position_m if init.position_m is not None else (self.start_position or 0.0)
        pa, pb = c.balanced_pressures()
        pa = init.pressure_a_Pa if init.pressure_a_Pa is not None else pa
        pb = init.pressure_b_Pa if init.pressure_b_Pa is not None else pb
        self.plant.reset(y, pa, pb)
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
        self.plant.advance(held.u1, held.u2, held.u3, held.u4, self.period)

    def skip(self, ticks: int) -> None:
        """Ticks the real-time loop missed: the plant runs on through them with the last command
        held, as a real cylinder would (optional backend method, called by the executor)."""
        held = self.command
        self.plant.advance(held.u1, held.u2, held.u3, held.u4, ticks * self.period)

    def safe(self) -> None:
        held = self.command
        held.u1, held.u2, held.u3, held.u4 = self.system.safe_voltages

    def close(self) -> None:
        self.opened = False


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
