"""An example third-party pneumo plugin package."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from pneumo_cli.interfaces import Reference, ValveCommand
from pneumo_cli.profiles.quantities import Length, Time, Velocity


class PdController:
    """PD position control on the SISO valve mapping of 4.2.1 (an example plugin)."""

    api_version = 1

    class Gains(BaseModel):
        model_config = ConfigDict(extra="forbid")
        kp: float = Field(350.0, gt=0, description="V/m")
        kd: float = Field(15.0, ge=0, description="V·s/m")
        offset: float = Field(2.5, ge=0, le=5, description="dead-zone offset, V")

    class Settings(BaseModel):
        model_config = ConfigDict(extra="forbid")

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.kp, self.kd, self.offset = gains.kp, gains.kd, gains.offset
        self.command = ValveCommand()

    def reset(self) -> None:
        pass

    def step(self, t, reference, estimate):
        u = self.kp * (reference.y - estimate.y) + self.kd * (reference.v - estimate.v)
        u = u + self.offset if u >= 0 else u - self.offset
        cmd = self.command
        if u >= 0:
            cmd.u1, cmd.u2, cmd.u3, cmd.u4 = u, 0.0, 0.0, u
        else:
            cmd.u1, cmd.u2, cmd.u3, cmd.u4 = 0.0, -u, -u, 0.0
        return cmd


class Trapezoid:
    """A move of ``distance`` at constant ``speed`` with equal acceleration and deceleration ramps."""

    api_version = 1

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        start: Length = Field(ge=0)
        distance: Length
        speed: Velocity = Field(gt=0)
        duration: Time = Field(2.0, gt=0)

    def __init__(self, params):
        self.start = params.start
        self.distance = params.distance
        self.speed = params.speed
        self.duration_s = params.duration
        self.ramp = 0.2 * abs(self.distance) / self.speed
        self.move = abs(self.distance) / self.speed + self.ramp
        self.rise_end_s = self.move
        self.ends_at_rest = True

    def at(self, t: float) -> Reference:
        sign = 1.0 if self.distance >= 0 else -1.0
        vmax, ramp, move = self.speed, self.ramp, self.move
        accel = vmax / ramp
        if t <= 0:
            return Reference(self.start)
        if t < ramp:
            return Reference(self.start + sign * 0.5 * accel * t * t, sign * accel * t, sign * accel)
        if t < move - ramp:
            return Reference(self.start + sign * (0.5 * accel * ramp * ramp + vmax * (t - ramp)), sign * vmax)
        if t < move:
            tr = move - t
            return Reference(self.start + self.distance - sign * 0.5 * accel * tr * tr, sign * accel * tr, -sign * accel)
        return Reference(self.start + self.distance)
