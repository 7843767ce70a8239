"""Reference trajectories of Table 4.3.1, given analytically (position, velocity, acceleration, jerk)."""

from __future__ import annotations

import math

from pydantic import Field

from pneumo_cli.interfaces import Reference
from pneumo_cli.profiles.quantities import Frequency, Length, Time, Velocity
from pneumo_cli.profiles.schema import Strict

TWO_PI = 2.0 * math.pi


def cycloid(t: float, rise_time: float, height: float) -> tuple[float, float, float, float]:
    """Displacement, velocity, acceleration and jerk of a cycloidal rise of ``height`` over ``rise_time``."""
    tau = t / rise_time
    w = TWO_PI / rise_time
    s, c = math.sin(w * t), math.cos(w * t)
    return (
        height * (tau - s / TWO_PI),
        height / rise_time * (1.0 - c),
        height / rise_time * w * s,
        height / rise_time * w * w * c,
    )


class CycloidStep:
    """Point to point: a cycloidal rise of ``height`` over ``rise_time`` from ``start``, then a hold."""

    api_version = 1

    class Params(Strict):
        start_m: Length = Field(alias="start", ge=0)
        height_m: Length = Field(alias="height")
        rise_time_s: Time = Field(1.0, alias="rise_time", gt=0)
        duration_s: Time = Field(3.0, alias="duration", gt=0)

    def __init__(self, params: Params):
        self.start = params.start_m
        self.height = params.height_m
        self.rise = params.rise_time_s
        self.duration_s = params.duration_s
        self.rise_end_s = params.rise_time_s
        self.ends_at_rest = True

    def at(self, t: float) -> Reference:
        if t <= 0.0:
            return Reference(self.start)
        if t >= self.rise:
            return Reference(self.start + self.height)
        y, v, a, j = cycloid(t, self.rise, self.height)
        return Reference(self.start + y, v, a, j)


class Ramp:
    """A ramp at constant ``speed`` from ``start`` (the velocity steps at t = 0, as in the thesis)."""

    api_version = 1

    class Params(Strict):
        start_m: Length = Field(alias="start", ge=0)
        speed_m_per_s: Velocity = Field(alias="speed")
        duration_s: Time = Field(4.0, alias="duration", gt=0)

    def __init__(self, params: Params):
        self.start = params.start_m
        self.speed = params.speed_m_per_s
        self.duration_s = params.duration_s
        self.rise_end_s = 0.0
        self.ends_at_rest = False

    def at(self, t: float) -> Reference:
        if t < 0.0:
            return Reference(self.start)
        return Reference(self.start + self.speed * t, self.speed)


class Sine:
    """A sine about ``centre``: starts at rest at its trough, rises by 2A along a cycloid over the first
    half period, then follows y = centre − A·cos(2πft)."""

    api_version = 1

    class Params(Strict):
        centre_m: Length = Field(alias="centre", ge=0)
        amplitude_m: Length = Field(alias="amplitude", gt=0)
        frequency_Hz: Frequency = Field(alias="frequency", gt=0)
        duration_s: Time = Field(5.0, alias="duration", gt=0)

    def __init__(self, params: Params):
        self.centre = params.centre_m
        self.amplitude = params.amplitude_m
        self.omega = TWO_PI * params.frequency_Hz
        self.half_period = 0.5 / params.frequency_Hz
        self.duration_s = params.duration_s
        self.rise_end_s = self.half_period
        self.ends_at_rest = False

    def at(self, t: float) -> Reference:
        trough = self.centre - self.amplitude
        if t <= 0.0:
            return Reference(trough)
        if t < self.half_period:
            y, v, a, j = cycloid(t, self.half_period, 2.0 * self.amplitude)
            return Reference(trough + y, v, a, j)
        w = self.omega
        s, c = math.sin(w * t), math.cos(w * t)
        amp = self.amplitude
        return Reference(self.centre - amp * c, amp * w * s, amp * w * w * c, -amp * w * w * w * s)


class Hold:
    """Hold one position (for pressure and friction experiments)."""

    api_version = 1

    class Params(Strict):
        position_m: Length = Field(alias="position", ge=0)
        duration_s: Time = Field(2.0, alias="duration", gt=0)

    def __init__(self, params: Params):
        self.position = params.position_m
        self.duration_s = params.duration_s
        self.rise_end_s = 0.0
        self.ends_at_rest = True

    def at(self, t: float) -> Reference:
        return Reference(self.position)
