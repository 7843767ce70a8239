"""An independent synthetic rig: recordings that pneumo's own plant did not make.

Its own, deliberately different, physics (nothing here imports pneumo's plant, valve or friction
models): chambers by 3.3.6 with a fixed sub-step, valves by the nozzle formula 3.4.1 with an
opening that depends on the voltage *and* on the pressure difference across the seal (the spring
plate of 3.4.4: at low voltages a charging valve closes before the chamber reaches the supply),
Stribeck friction 3.5.1 with stick/slip and reversals that do not stick, inelastic end stops.
Sensors as 3.2.3 describes them: white noise, the 270 Hz (pressure) and 380 Hz (LVDT) tones, then
a 12-bit ADC over ±5 V, converted back with the rig's own linear calibration. Truth is known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

KAPPA = 1.4
R_AIR = 287.0
ADC_LSB = 10.0 / 4096  # 12 bits over ±5 V


@dataclass(frozen=True)
class TrueValve:
    """Nozzle flow 3.4.1 through an opening x(u, Δp) = clip(gain·s + dp_gain·Δp/1e5 − closing, 0, 1)^shape,
    s = (u − dead_zone)/(5 V − dead_zone), area = area_max·x; Δp = Ps − P charging, P − P0 exhausting."""

    charging: bool
    area_max: float = 1.6e-7
    gain: float = 1.0
    dp_gain: float = 0.0
    closing: float = 0.0
    shape: float = 1.0
    dead_zone: float = 1.6

    def flow(self, u: float, p: float, ps: float, p0: float, rt: float) -> float:
        if u <= self.dead_zone:
            return 0.0
        up, down = (ps, p) if self.charging else (p, p0)
        if up <= down:
            return 0.0
        s = min(u, 5.0) - self.dead_zone
        s /= 5.0 - self.dead_zone
        x = self.gain * s + self.dp_gain * (up - down) / 1e5 - self.closing
        if x <= 0.0:
            return 0.0
        area = self.area_max * min(x, 1.0) ** self.shape
        ratio = down / up
        critical = (2.0 / (KAPPA + 1.0)) ** (KAPPA / (KAPPA - 1.0))
        if ratio <= critical:
            psi = math.sqrt(KAPPA / rt * (2.0 / (KAPPA + 1.0)) ** ((KAPPA + 1.0) / (KAPPA - 1.0)))
        else:
            psi = math.sqrt(KAPPA / rt * 2.0 / (KAPPA - 1.0) * (ratio ** (2.0 / KAPPA) - ratio ** ((KAPPA + 1.0) / KAPPA)))
        return area * up * psi


@dataclass(frozen=True)
class TrueFriction:
    coulomb: float = 3.15
    static: float = 5.66
    viscous: float = 5.68
    stribeck_velocity: float = 0.098

    def sliding(self, v: float, direction: float) -> float:
        x = v / self.stribeck_velocity
        return direction * (self.coulomb + (self.static - self.coulomb) * math.exp(-x * x)) + self.viscous * v

    def curve(self, v):
        v = np.asarray(v, dtype=float)
        return (self.coulomb + (self.static - self.coulomb) * np.exp(-((v / self.stribeck_velocity) ** 2))) * np.sign(v) + self.viscous * v


def default_valves() -> tuple[TrueValve, ...]:
    return (
        TrueValve(True, area_max=1.45e-7, gain=1.05, dp_gain=0.08, closing=0.20, shape=1.2),
        TrueValve(False, area_max=1.30e-7, gain=1.10, dp_gain=0.05, closing=0.15, shape=1.0),
        TrueValve(True, area_max=1.75e-7, gain=0.95, dp_gain=0.10, closing=0.25, shape=1.1),
        TrueValve(False, area_max=0.95e-7, gain=1.20, dp_gain=0.04, closing=0.18, shape=1.3),
    )


@dataclass(frozen=True)
class Sensors:
    pa_gain: float = -0.3352e6   # Pa/V (gauge)
    pa_offset: float = 0.7771e6  # Pa (gauge)
    pb_gain: float = -0.3352e6
    pb_offset: float = 0.7738e6
    y_gain: float = -0.00575     # m/V
    y_offset: float = 0.0209     # m
    pressure_noise: float = 1.5e3   # Pa, white
    pressure_tone: float = 2.0e3    # Pa, at 270 Hz
    position_noise: float = 0.02e-3  # m, white
    position_tone: float = 0.02e-3   # m, at 380 Hz
    adc: bool = True


@dataclass
class Rig:
    """3sd-t geometry by default (bore, rod, stroke, dead volumes, mass); other valves, friction, seed."""

    bore: float = 9.525e-3
    rod: float = 3.175e-3
    stroke: float = 25.4e-3
    dead_a: float = 5.52e-6
    dead_b: float = 4.81e-6
    mass: float = 1.532
    supply: float = 0.65e6
    atmosphere: float = 101325.0
    temperature: float = 293.15
    valves: tuple[TrueValve, ...] = field(default_factory=default_valves)
    friction: TrueFriction = field(default_factory=TrueFriction)
    sensors: Sensors = field(default_factory=Sensors)
    rate: float = 1000.0
    substeps: int = 10
    seed: int = 1

    def __post_init__(self):
        self.area_a = math.pi * self.bore**2 / 4
        self.area_rod = math.pi * self.rod**2 / 4
        self.area_b = self.area_a - self.area_rod
        self.rt = R_AIR * self.temperature
        self.rng = np.random.default_rng(self.seed)

    def with_(self, **changes) -> "Rig":
        return replace(self, **changes)

    # -- the plant --------------------------------------------------------------------------

    def simulate(self, command, duration: float, y0: float, pa0: float, pb0: float, hold_piston: bool = False):
        """Integrate for ``duration`` s; ``command(t, y, pa, pb) -> (u1, u2, u3, u4)`` is called once
        per sample (zero-order hold, like a 1 kHz loop). Returns the true state per sample."""
        n = int(round(duration * self.rate))
        dt = 1.0 / self.rate
        h = dt / self.substeps
        c_krt = KAPPA * self.rt
        f = self.friction
        fs = f.static
        y, v, pa, pb = y0, 0.0, pa0, pb0
        stuck, direction = True, 0.0
        out = np.empty((n, 9))
        v1, v2, v3, v4 = self.valves
        ps, p0, rt = self.supply, self.atmosphere, self.rt
        aa, ab, ar, L, m = self.area_a, self.area_b, self.area_rod, self.stroke, self.mass
        for k in range(n):
            t = k * dt
            u = command(t, y, pa, pb, v)
            out[k] = (t, y, v, pa, pb, u[0], u[1], u[2], u[3])
            for _ in range(self.substeps):
                va = aa * y + self.dead_a
                vb = ab * (L - y) + self.dead_b
                ma = v1.flow(u[0], pa, ps, p0, rt) - v2.flow(u[1], pa, ps, p0, rt)
                mb = v3.flow(u[2], pb, ps, p0, rt) - v4.flow(u[3], pb, ps, p0, rt)
                dpa = c_krt / va * ma - KAPPA * pa / va * aa * v
                dpb = c_krt / vb * mb + KAPPA * pb / vb * ab * v
                pa += h * dpa
                pb += h * dpb
                if hold_piston:
                    continue
                fext = pa * aa - pb * ab - p0 * ar
                if stuck:
                    at_low, at_high = y <= 0.0, y >= L
                    if abs(fext) <= fs or (at_low and fext < 0) or (at_high and fext > 0):
                        continue
                    stuck, direction = False, (1.0 if fext > 0 else -1.0)
                acc = (fext - f.sliding(v, direction)) / m
                vn = v + h * acc
                if vn * direction <= 0.0:
                    # zero velocity within the sub-step: stick (3.5.1, second branch) or reverse at once
                    vn = 0.0
                    if abs(fext) <= fs:
                        stuck = True
                    else:
                        direction = 1.0 if fext > 0 else -1.0
                y += h * vn
                v = vn
                if y <= 0.0 or y >= L:
                    y = min(max(y, 0.0), L)
                    v, stuck = 0.0, True
        names = ("t", "y", "v", "pa", "pb", "u1", "u2", "u3", "u4")
        return {name: out[:, i].copy() for i, name in enumerate(names)}

    # -- sensors ----------------------------------------------------------------------------

    def measure(self, truth: dict) -> dict:
        """Sensor readings as a lab records them (3.2.3): noise, tones, 12-bit ADC, calibrated back."""
        s = self.sensors
        t = truth["t"]
        n = t.size
        rng = self.rng

        def channel(physical, gain, offset, white, tone, frequency):
            phase = rng.uniform(0, 2 * math.pi)
            noisy = physical + white * rng.standard_normal(n) + tone * np.sin(2 * math.pi * frequency * t + phase)
            volts = (noisy - offset) / gain
            if s.adc:
                volts = np.clip(np.round(volts / ADC_LSB) * ADC_LSB, -5.0, 5.0 - ADC_LSB)
            return volts, gain * volts + offset

        ya_v, y = channel(truth["y"], s.y_gain, s.y_offset, s.position_noise, s.position_tone, 380.0)
        pa_v, pa_g = channel(truth["pa"] - self.atmosphere, s.pa_gain, s.pa_offset, s.pressure_noise, s.pressure_tone, 270.0)
        pb_v, pb_g = channel(truth["pb"] - self.atmosphere, s.pb_gain, s.pb_offset, s.pressure_noise, s.pressure_tone, 270.0)
        return {"t": t, "y": y, "pa": pa_g + self.atmosphere, "pb": pb_g + self.atmosphere,
                "y_V": ya_v, "pa_V": pa_v, "pb_V": pb_v, **{f"u{i}": truth[f"u{i}"] for i in range(1, 5)}}

    # -- experiments ------------------------------------------------------------------------

    def valve_run(self, valve: int, voltage: float, duration: float = 2.0, step_at: float = 0.1) -> dict:
        """3.4.1: the piston at an end stop (A's valves: extended; B's: retracted), the chamber at P0
        (charging) or Ps (exhausting), one valve stepped, the others closed."""
        charging = valve in (1, 3)
        start = self.atmosphere if charging else self.supply
        y = self.stroke if valve in (1, 2) else 0.0
        pa, pb = (start, self.atmosphere) if valve in (1, 2) else (self.atmosphere, start)

        def command(t, *_):
            u = [0.0, 0.0, 0.0, 0.0]
            if t >= step_at - 1e-12:
                u[valve - 1] = voltage
            return u

        return self.measure(self.simulate(command, duration, y, pa, pb, hold_piston=True))

    def open_loop_run(self, amplitude: float, frequency: float, offset: float, duration: float = 3.0,
                      y0: float | None = None, pressures: tuple[float, float] | None = None, shift: float = 0.0) -> dict:
        """3.5/3.6: clipped sines, V1 and V4 on offset + s, V2 and V3 on offset − s; ``shift`` adds a
        bias on the retracting pair (an unbalanced run)."""
        y0 = 0.5 * self.stroke if y0 is None else y0
        if pressures is None:
            pa0 = pb0 = 0.5 * (self.supply + self.atmosphere)
        else:
            pa0, pb0 = (self.atmosphere + x * (self.supply - self.atmosphere) for x in pressures)
        w = 2 * math.pi * frequency

        def command(t, *_):
            s = amplitude * math.sin(w * t)
            e = min(max(offset + s, 0.0), 5.0)
            r = min(max(offset - s + shift, 0.0), 5.0)
            return [e, r, r, e]

        return self.measure(self.simulate(command, duration, y0, pa0, pb0))

    def constant_velocity_run(self, speed: float, y_from: float = 3e-3, y_to: float = 22e-3, kp: float = 300.0,
                              kv: float = 40.0, bias: float = 2.4) -> dict:
        """6.3(1): closed-loop constant-velocity strokes there and back (the rig's own PD controller on
        the ramp around a bias voltage; at low speeds it stick-slips, as a real one does)."""
        travel = y_to - y_from
        leg = travel / speed
        duration = 0.3 + 2 * leg + 0.3
        p_mid = 0.5 * (self.supply + self.atmosphere)

        def reference(t):
            if t < 0.3:
                return y_from, 0.0
            t -= 0.3
            if t < leg:
                return y_from + speed * t, speed
            t -= leg
            if t < leg:
                return y_to - speed * t, -speed
            return y_from, 0.0

        def command(t, y, pa, pb, v):
            y_ref, v_ref = reference(t)
            s = kp * (y_ref - y) + kv * (v_ref - v)
            e_ = min(max(bias + s, 0.0), 5.0)
            r_ = min(max(bias - s, 0.0), 5.0)
            return [e_, r_, r_, e_]

        return self.measure(self.simulate(command, duration, y_from, p_mid, p_mid))

    # -- truth ------------------------------------------------------------------------------

    def true_flow(self, valve: int, u, p) -> np.ndarray:
        law = self.valves[valve - 1]
        return np.array([law.flow(float(a), float(b), self.supply, self.atmosphere, self.rt) for a, b in zip(np.ravel(u), np.ravel(p))])


def write_recording(path: Path, data: dict, style: str = "units") -> Path:
    """A lab's CSV. ``units``: 't [s], u1..u4 [V], y [mm], pa_abs [kPa], pb_abs [kPa]';
    ``gauge``: pressures as 'pa_gauge [bar]'; ``raw``: 'y [V], pa [V], pb [V]' (through a calibration)."""
    t = data["t"]
    cols = [("t [s]", t)] + [(f"u{i} [V]", data[f"u{i}"]) for i in range(1, 5)]
    if style == "units":
        cols += [("y [mm]", data["y"] * 1e3), ("pa_abs [kPa]", data["pa"] / 1e3), ("pb_abs [kPa]", data["pb"] / 1e3)]
    elif style == "gauge":
        p0 = 101325.0
        cols += [("y [m]", data["y"]), ("pa_gauge [bar]", (data["pa"] - p0) / 1e5), ("pb_gauge [bar]", (data["pb"] - p0) / 1e5)]
    elif style == "raw":
        cols += [("y [V]", data["y_V"]), ("pa [V]", data["pa_V"]), ("pb [V]", data["pb_V"])]
    else:
        raise ValueError(style)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = np.column_stack([c for _, c in cols])
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("# synthetic rig recording (tests/synthetic_rig.py)\n")
        handle.write(",".join(h for h, _ in cols) + "\n")
        for row in table:
            handle.write(",".join(f"{x:.9g}" for x in row) + "\n")
    return path
