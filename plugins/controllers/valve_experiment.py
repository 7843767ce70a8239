"""The valve-flow experiment of thesis 3.4.1 as one run: prepare the cylinder, step one valve,
record until the chamber pressure settles. Used by ``pneumo identify valve --backend ...`` so that
the experiment runs on a rig through the same loop (safe state, limits, log) as ``pneumo run``.

The piston must stay at its end stop while the measured chamber fills or empties (3.4.2 takes the
chamber volume as fixed). The chamber under test alone cannot hold it there: when it is near P0 it
pushes with no force at all, and a charge left in the other chamber pushes the piston off the stop
(a 16 mm bore lost 6 mm that way). So the other chamber is driven too, for the whole preparation
and test, through its own valve: vented (its exhaust open) or charged (its charging valve open),
whichever, at which stop, keeps the net force into the stop over the whole pressure range of the
test (:func:`hold_plan`). Only the chamber's own pair of valves matters for the measurement
(the partner valve of the one under test stays closed).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import ValveCommand
from pneumo_cli.physics import PlantConstants
from pneumo_cli.profiles.quantities import Length, Pressure, Time, Voltage
from pneumo_cli.profiles.schema import Strict

# Chamber of each valve, and its role: 1 charges A, 2 exhausts A, 3 charges B, 4 exhausts B.
_CHAMBER = {1: "a", 2: "a", 3: "b", 4: "b"}
_CHARGING = {1: True, 2: False, 3: True, 4: False}
_CHARGE_VALVE = {"a": 1, "b": 3}
_EXHAUST_VALVE = {"a": 2, "b": 4}
_OTHER = {"a": "b", "b": "a"}
# The valves that drive the piston to a stop: V1 + V4 extend, V2 + V3 retract.
_DRIVE = {"extended": (1, 4), "retracted": (2, 3)}


def hold_plan(constants: PlantConstants, valve: int, stop: str = "auto", other: str = "auto") -> tuple[str, str, float]:
    """Where the valve experiment holds the piston and how: ``(stop, other, margin_N)``.

    ``stop`` is ``extended`` or ``retracted``, ``other`` is what the other chamber's valves do
    (``vent``: its exhaust open, so it sits at P0; ``charge``: its charging valve open, at Ps), and
    ``margin_N`` the least net force (3.3.18, friction aside) pushing the piston into that stop while
    the measured chamber goes anywhere between P0 and Ps. ``auto`` takes the first plan, in the
    order (the thesis's stop, vented), (the thesis's stop, charged), (the other stop, vented), (the
    other stop, charged), whose margin is not negative, else the largest margin. The thesis's stop
    (chamber A at the extended stop, B at the retracted one) is where the measured chamber is
    largest, so its pressure changes slowest and the flow is measured best.
    """
    chamber = _CHAMBER[valve]
    c = constants
    thesis_order = ("extended", "retracted") if chamber == "a" else ("retracted", "extended")
    stops: tuple[str, ...] = thesis_order if stop == "auto" else (stop,)
    others: tuple[str, ...] = ("vent", "charge") if other == "auto" else (other,)
    plans = []
    for s in stops:
        direction = 1.0 if s == "extended" else -1.0
        for o in others:
            held = c.atmosphere if o == "vent" else c.supply
            # F_ext is linear in the measured pressure: its least value over [P0, Ps] is at an end.
            worst = min(
                direction * (c.external_force(p, held) if chamber == "a" else c.external_force(held, p))
                for p in (c.atmosphere, c.supply)
            )
            plans.append((s, o, worst))
    for plan in plans:
        if plan[2] >= -1e-9:
            return plan
    return max(plans, key=lambda plan: plan[2])


class ValveExperiment:
    """3.4.1 steps (1)–(4) for one valve and one voltage, by time:

    * ``0 ≤ t < extend`` and until the piston has stayed within ``stop_band`` of the test's end stop
      for ``stop_time`` (at most ``extend_timeout``): the two valves that push it there fully open;
    * then the measured chamber vented to P0 (charging valve under test) or charged to Ps (exhaust
      valve under test) by its other valve, for at least ``prepare`` and until the pressure is within
      ``start_band`` of it (at most ``prepare_timeout`` more);
    * then every valve of that chamber closed but the one under test, at ``voltage``, until the
      measured chamber's pressure stays within ``settle_band`` for ``settle_time`` (then closed too:
      step (4), "stop when P is stable"), or to the end of the run (the timeout).

    From the end of the drive to the end of the run the other chamber is held vented or charged
    (``hold``; ``auto``: :func:`hold_plan`), so the net force keeps the piston at the stop. A plan
    whose force would pull the piston off the stop by more than the static friction is refused
    before the run starts.
    """

    api_version = 1

    class Gains(Strict):
        pass

    class Settings(Strict):
        valve: int = Field(1, alias="valve", ge=1, le=4, description="1 charges A, 2 exhausts A, 3 charges B, 4 exhausts B")
        voltage_V: Voltage = Field(5.0, alias="voltage", ge=0, le=5)
        extend_s: Time = Field(0.5, alias="extend", ge=0, description="least time to drive the piston to the end stop")
        extend_timeout_s: Time = Field(3.0, alias="extend_timeout", ge=0, description="most time for it; then the preparation starts anyway")
        stop_band_m: Length = Field(0.3e-3, alias="stop_band", gt=0, description="the piston is at the stop within this")
        stop_time_s: Time = Field(0.05, alias="stop_time", ge=0, description="for this long")
        stop: Literal["auto", "extended", "retracted"] = Field("auto", alias="stop", description="the end stop of the test")
        hold: Literal["auto", "vent", "charge"] = Field("auto", alias="hold", description="the other chamber during the test")
        prepare_s: Time = Field(0.3, alias="prepare", ge=0, description="least time to vent or charge the measured chamber")
        prepare_timeout_s: Time = Field(1.5, alias="prepare_timeout", ge=0, description="most time for it; then the step comes anyway")
        start_band_Pa: Pressure = Field(2e3, alias="start_band", gt=0, description="the start pressure is reached within this")
        settle_band_Pa: Pressure = Field(3e3, alias="settle_band", gt=0)
        settle_time_s: Time = Field(0.3, alias="settle_time", gt=0)

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.valve = settings.valve
        self.voltage = settings.voltage_V
        self.umax = system.valves.v1.max_voltage_V
        constants = PlantConstants(system)
        stop, hold, margin = hold_plan(constants, self.valve, settings.stop, settings.hold)
        static = system.friction.static_N
        if margin < -static:
            raise PneumoError(
                f"valve {self.valve} experiment: no way to hold the piston at an end stop: at the {stop} stop with the other chamber "
                f"{'vented' if hold == 'vent' else 'charged'} the net force pulls it off by up to {-margin:.3g} N, more than the static "
                f"friction {static:.3g} N (a vertical load?); hold it mechanically and record the runs with `pneumo run`"
            )
        self.stop, self.hold = stop, hold
        chamber = _CHAMBER[self.valve]
        self.chamber_a = chamber == "a"
        self.push = _DRIVE[stop]
        # The other valve of the measured chamber brings it to the test's start pressure.
        self.prepare_valve = _EXHAUST_VALVE[chamber] if _CHARGING[self.valve] else _CHARGE_VALVE[chamber]
        self.hold_valve = (_EXHAUST_VALVE if hold == "vent" else _CHARGE_VALVE)[_OTHER[chamber]]
        self.stop_position = constants.stroke if stop == "extended" else 0.0
        self.stop_band = settings.stop_band_m
        self.stop_ticks = max(1, int(round(settings.stop_time_s / dt)))
        self.extend_min = settings.extend_s - 1e-12
        self.extend_latest = settings.extend_timeout_s - 1e-12
        self.prepare_min = settings.prepare_s
        self.prepare_timeout = settings.prepare_timeout_s
        self.start_band = settings.start_band_Pa
        self.start_pressure = system.gas.atmospheric_pressure_Pa if _CHARGING[self.valve] else system.gas.supply_pressure_Pa
        self.band = settings.settle_band_Pa
        self.window = max(1, int(round(settings.settle_time_s / dt)))
        self.command = ValveCommand()
        self.reset()

    def reset(self) -> None:
        self.driven_at = -1.0  # when the drive to the stop ended (< 0: not yet)
        self.at_stop = 0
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
        if self.driven_at < 0.0:
            self.at_stop = self.at_stop + 1 if abs(estimate.y - self.stop_position) <= self.stop_band else 0
            if (t >= self.extend_min and self.at_stop >= self.stop_ticks) or t >= self.extend_latest:
                self.driven_at = t
            else:
                for v in self.push:
                    setattr(cmd, f"u{v}", self.umax)
                return cmd
        setattr(cmd, f"u{self.hold_valve}", self.umax)
        if not self.stepped:
            p = estimate.pa if self.chamber_a else estimate.pb
            since = t - self.driven_at
            ready = since >= self.prepare_min - 1e-12 and abs(p - self.start_pressure) <= self.start_band
            if ready or since >= self.prepare_timeout - 1e-12:
                self.stepped = True
                setattr(cmd, f"u{self.valve}", self.voltage)
            else:
                setattr(cmd, f"u{self.prepare_valve}", self.umax)
        elif not self.settled:
            self.settled = self._settling(estimate.pa if self.chamber_a else estimate.pb)
            if not self.settled:
                setattr(cmd, f"u{self.valve}", self.voltage)
        return cmd
