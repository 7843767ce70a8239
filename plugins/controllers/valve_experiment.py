"""The valve-flow experiment of thesis 3.4.1 as one run: prepare the cylinder, step one valve,
record until the chamber pressure settles. Used by ``pneumo identify valve --backend ...`` so that
the experiment runs on a rig through the same loop (safe state, limits, log) as ``pneumo run``.
"""

from __future__ import annotations

from pydantic import Field

from pneumo_cli.interfaces import ValveCommand
from pneumo_cli.profiles.quantities import Pressure, Time, Voltage
from pneumo_cli.profiles.schema import Strict

# Valve under test -> (valves that drive the piston to the test's end stop, the valve that brings
# the measured chamber to its start pressure): steps (1)-(2) of 3.4.1. Chamber A's valves are
# tested at the extended stop (V1 + V4 extend), chamber B's at the retracted stop (V2 + V3 retract);
# a charging valve starts from P0 (the chamber's exhaust vents it), an exhaust valve from Ps.
_PREPARE = {1: ((1, 4), 2), 2: ((1, 4), 1), 3: ((2, 3), 4), 4: ((2, 3), 3)}


class ValveExperiment:
    """3.4.1 steps (1)–(4) for one valve and one voltage, by time:

    * ``0 ≤ t < extend``: the two valves that push the piston to the test's end stop fully open;
    * from ``extend``: those closed, the measured chamber vented to P0 (charging valve under test)
      or charged to Ps (exhaust valve under test) by its other valve, for at least ``prepare`` and
      until the pressure is within ``start_band`` of it (at most ``prepare_timeout``);
    * then every valve closed but the one under test, at ``voltage``,
      until the measured chamber's pressure stays within ``settle_band`` for ``settle_time`` (then
      all closed: step (4), "stop when P is stable"), or to the end of the run (the timeout).
    """

    api_version = 1

    class Gains(Strict):
        pass

    class Settings(Strict):
        valve: int = Field(1, alias="valve", ge=1, le=4, description="1 charges A, 2 exhausts A, 3 charges B, 4 exhausts B")
        voltage_V: Voltage = Field(5.0, alias="voltage", ge=0, le=5)
        extend_s: Time = Field(0.5, alias="extend", ge=0, description="time to drive the piston to the end stop")
        prepare_s: Time = Field(0.3, alias="prepare", ge=0, description="least time to vent or charge the measured chamber")
        prepare_timeout_s: Time = Field(1.5, alias="prepare_timeout", ge=0, description="most time for it; then the step comes anyway")
        start_band_Pa: Pressure = Field(2e3, alias="start_band", gt=0, description="the start pressure is reached within this")
        settle_band_Pa: Pressure = Field(3e3, alias="settle_band", gt=0)
        settle_time_s: Time = Field(0.3, alias="settle_time", gt=0)

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.valve = settings.valve
        self.voltage = settings.voltage_V
        self.umax = system.valves.v1.max_voltage_V
        push, prepare = _PREPARE[self.valve]
        self.push = push
        self.prepare_valve = prepare
        self.extend_end = settings.extend_s - 1e-12
        self.step_at = settings.extend_s + settings.prepare_s - 1e-12
        self.step_latest = settings.extend_s + settings.prepare_timeout_s - 1e-12
        self.start_band = settings.start_band_Pa
        self.start_pressure = system.gas.supply_pressure_Pa if self.valve in (2, 4) else system.gas.atmospheric_pressure_Pa
        self.band = settings.settle_band_Pa
        self.window = max(1, int(round(settings.settle_time_s / dt)))
        self.chamber_a = self.valve in (1, 2)
        self.command = ValveCommand()
        self.reset()

    def reset(self) -> None:
        self.stepped = False
        self.low = self.high = 0.0
        self.count = 0
        self.settled = False

    def _settling(self, p: float) -> bool:
        # A band that restarts whenever the pressure leaves it: settled once it held `window` ticks.
        if self.count == 0 or p < self.high - self.band or p > self.low + self.band:
            self.low = self.high = p
            self.count = 1
            return False
        self.low = min(self.low, p)
        self.high = max(self.high, p)
        self.count += 1
        return self.count >= self.window

    def step(self, t, reference, estimate) -> ValveCommand:
        cmd = self.command
        cmd.u1 = cmd.u2 = cmd.u3 = cmd.u4 = 0.0
        if t < self.extend_end:
            for v in self.push:
                setattr(cmd, f"u{v}", self.umax)
        elif not self.stepped:
            p = estimate.pa if self.chamber_a else estimate.pb
            ready = t >= self.step_at and abs(p - self.start_pressure) <= self.start_band
            if ready or t >= self.step_latest:
                self.stepped = True
                setattr(cmd, f"u{self.valve}", self.voltage)
            else:
                setattr(cmd, f"u{self.prepare_valve}", self.umax)
        elif not self.settled:
            self.settled = self._settling(estimate.pa if self.chamber_a else estimate.pb)
            if not self.settled:
                setattr(cmd, f"u{self.valve}", self.voltage)
        return cmd
