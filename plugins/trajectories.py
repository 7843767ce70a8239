"""Reference trajectories of Table 4.3.1, given analytically (position, velocity, acceleration, jerk)."""

from __future__ import annotations

import math

from pydantic import Field

from pneumo_cli.errors import PneumoError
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


class Table:
    """A user's own motion: positions at times from a CSV file (``t [s], y [mm]``, any time and
    length units in the headers, ``#`` comments), through a clamped cubic spline, so the velocity
    is zero at both ends and velocity, acceleration and jerk are the spline's derivatives
    (acceleration continuous, jerk piecewise constant). Before the first time the first position
    is held, after the last the last one."""

    api_version = 1

    class Params(Strict):
        file: str = Field(alias="file", min_length=1, description="the CSV table: t [s], y [mm]")
        duration_s: Time | None = Field(None, alias="duration", gt=0, description="default: the table's last time")

    def __init__(self, params: Params):
        from bisect import bisect_right

        times, positions = read_motion_table(params.file)
        from scipy.interpolate import CubicSpline  # deferred: only a table trajectory needs scipy

        spline = CubicSpline(times, positions, bc_type="clamped")
        self.knots = [float(x) for x in times]
        self.coefficients = [tuple(float(c) for c in spline.c[:, k]) for k in range(len(times) - 1)]
        self.first, self.last = float(positions[0]), float(positions[-1])
        self.duration_s = params.duration_s if params.duration_s is not None else float(times[-1])
        self.rise_end_s = 0.0
        self.ends_at_rest = True
        self._find = bisect_right

    def at(self, t: float) -> Reference:
        knots = self.knots
        if t <= knots[0]:
            return Reference(self.first)
        if t >= knots[-1]:
            return Reference(self.last)
        k = self._find(knots, t) - 1
        c3, c2, c1, c0 = self.coefficients[k]
        x = t - knots[k]
        return Reference(((c3 * x + c2) * x + c1) * x + c0, (3.0 * c3 * x + 2.0 * c2) * x + c1, 6.0 * c3 * x + 2.0 * c2, 6.0 * c3)


def read_motion_table(path: str) -> tuple[list[float], list[float]]:
    """Times (s) and positions (m) of a motion table ``t [s], y [mm]``; a bad file is a
    :class:`PneumoError` naming the file and the line."""
    from pneumo_cli import units

    try:
        lines = open(path, encoding="utf-8").read().splitlines()
    except OSError as exc:
        raise PneumoError(f"{path}: cannot read the motion table: {exc.strerror or exc}") from None
    rows = [(n, line) for n, line in enumerate(lines, 1) if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise PneumoError(f"{path}: empty; expected a header 't [s], y [mm]' and rows of numbers")
    header_line, header = rows[0]
    names = [cell.strip() for cell in header.split(",")]
    scales = []
    for want, dim in (("t", units.TIME), ("y", units.LENGTH)):
        found = [cell for cell in names if cell.split("[")[0].strip() == want and "[" in cell and cell.endswith("]")]
        if not found:
            raise PneumoError(f"{path}:{header_line}: no column '{want} [unit]'; expected a header such as 't [s], y [mm]'")
        unit = found[0][found[0].index("[") + 1:-1]
        try:
            scale, got = units.parse_unit(unit)
        except units.UnitError as exc:
            raise PneumoError(f"{path}:{header_line}: {exc}") from None
        if got != dim:
            raise PneumoError(f"{path}:{header_line}: {want} [{unit}] is {units.dimension_name(got)}, expected {units.dimension_name(dim)}")
        scales.append((names.index(found[0]), scale))
    times: list[float] = []
    positions: list[float] = []
    for n, line in rows[1:]:
        cells = line.split(",")
        try:
            t, y = (float(cells[i]) * scale for i, scale in scales)
        except (ValueError, IndexError):
            raise PneumoError(f"{path}:{n}: {line.strip()!r}; expected numbers in the t and y columns") from None
        if not (math.isfinite(t) and math.isfinite(y)):
            raise PneumoError(f"{path}:{n}: {line.strip()!r}; expected finite numbers")
        if times and t <= times[-1]:
            raise PneumoError(f"{path}:{n}: t = {t:g} s does not follow {times[-1]:g} s; expected increasing times")
        times.append(t)
        positions.append(y)
    if len(times) < 2:
        raise PneumoError(f"{path}: {len(times)} rows; expected at least two (t, y) points")
    return times, positions
