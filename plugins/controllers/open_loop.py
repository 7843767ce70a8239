"""Open-loop valve signals for the model validation of section 3.6."""

from __future__ import annotations

import math

from pydantic import Field

from pneumo_cli.interfaces import ValveCommand
from pneumo_cli.profiles.quantities import Frequency, Voltage
from pneumo_cli.profiles.schema import Strict


class ClippedSineOpenLoop:
    """Clipped sine voltages on the four valves (section 3.6, Fig. 3.6.1 style), no feedback.

    s = offset + amplitude·sin(2πft); V1 and V4 get clip(s, 0, 5 V) (extend), V2 and V3 get
    clip(2·offset − s, 0, 5 V) (retract), so the piston sweeps the stroke and rests at the stops.
    """

    api_version = 1

    class Gains(Strict):
        pass

    class Settings(Strict):
        amplitude_V: Voltage = Field(5.0, alias="amplitude", ge=0)
        frequency_Hz: Frequency = Field(0.5, alias="frequency", gt=0)
        offset_V: Voltage = Field(0.0, alias="offset")

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.amplitude = settings.amplitude_V
        self.omega = 2.0 * math.pi * settings.frequency_Hz
        self.offset = settings.offset_V
        self.umax = system.valves.v1.max_voltage_V
        self.command = ValveCommand()

    def reset(self) -> None:
        pass

    def step(self, t, reference, estimate) -> ValveCommand:
        s = self.amplitude * math.sin(self.omega * t)
        umax = self.umax
        extend = min(max(self.offset + s, 0.0), umax)
        retract = min(max(self.offset - s, 0.0), umax)
        cmd = self.command
        cmd.u1 = cmd.u4 = extend
        cmd.u2 = cmd.u3 = retract
        return cmd


class ValveStepOpenLoop:
    """One valve stepped to a voltage, the other three closed: the valve-flow experiment of 3.4.1
    (piston held at an end stop, the chamber pressure recorded while one valve fills or empties it).
    """

    api_version = 1

    class Gains(Strict):
        pass

    class Settings(Strict):
        valve: int = Field(1, alias="valve", ge=1, le=4, description="1 charges A, 2 exhausts A, 3 charges B, 4 exhausts B")
        voltage_V: Voltage = Field(5.0, alias="voltage", ge=0, le=5)
        step_at_s: float = Field(0.1, alias="step_at", ge=0, description="time of the step, s")

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.valve = settings.valve
        self.voltage = settings.voltage_V
        self.step_at = settings.step_at_s - 1e-12
        self.command = ValveCommand()

    def reset(self) -> None:
        pass

    def step(self, t, reference, estimate) -> ValveCommand:
        cmd = self.command
        cmd.u1 = cmd.u2 = cmd.u3 = cmd.u4 = 0.0
        if t >= self.step_at:
            setattr(cmd, f"u{self.valve}", self.voltage)
        return cmd
