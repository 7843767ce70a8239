"""From raw volts to an estimate: calibration (3.2.1, 3.2.2) → low-pass (3.2.3) → observer (4.2.3).

Every class here is stepped once per tick with Python floats; filter coefficients are designed
once with scipy and copied out as floats.
"""

from __future__ import annotations

import math

from pneumo_cli.interfaces import Estimate, RawSample
from pneumo_cli.profiles.schema import SensorsProfile


class Calibration:
    """Linear sensor calibrations and their inverses (used by simulators to produce volts)."""

    __slots__ = ("pa_gain", "pa_offset", "pb_gain", "pb_offset", "y_gain", "y_offset")

    def __init__(self, sensors: SensorsProfile, atmosphere_Pa: float):
        self.pa_gain = sensors.pressure_a.gain_Pa_per_V
        self.pa_offset = sensors.pressure_a.offset_Pa + atmosphere_Pa  # 3.2.1 gives gauge pressure
        self.pb_gain = sensors.pressure_b.gain_Pa_per_V
        self.pb_offset = sensors.pressure_b.offset_Pa + atmosphere_Pa
        self.y_gain = sensors.position.gain_m_per_V
        self.y_offset = sensors.position.offset_m

    def pressure_a(self, volts: float) -> float:
        return self.pa_gain * volts + self.pa_offset

    def pressure_b(self, volts: float) -> float:
        return self.pb_gain * volts + self.pb_offset

    def position(self, volts: float) -> float:
        return self.y_gain * volts + self.y_offset

    def volts_pressure_a(self, pa: float) -> float:
        return (pa - self.pa_offset) / self.pa_gain

    def volts_pressure_b(self, pb: float) -> float:
        return (pb - self.pb_offset) / self.pb_gain

    def volts_position(self, y: float) -> float:
        return (y - self.y_offset) / self.y_gain


class VelocityObserver:
    """v̂ = z + Kv·x, ż = −Kv·v̂ (4.2.3): v̂/x = s/(s/Kv + 1) (4.2.4), a differentiator behind a
    first-order low-pass of time constant 1/Kv. The project's one first-order differentiator: the
    controllers' rate estimates (:class:`~pneumo_plugins.controllers.common.RateEstimator`) are
    this class too.

    Discretised as the thesis describes it (4.3.2: "a 31 Hz low-pass filter on the backward
    differenced result"): the backward difference (x[k] − x[k−1])/dt through the exact discrete
    first-order lag, v̂[k] = α·v̂[k−1] + (1 − α)·Δx/dt with α = exp(−Kv·dt) (Kv = 0: the raw
    difference). Unlike a zero-order-hold discretisation of 4.2.3 it has unit gain on a ramp.

    :meth:`reset` starts at rest at a known ``x``; :meth:`restart` forgets the previous sample,
    so the next :meth:`update` sees a zero difference (where the input jumps on purpose).
    """

    __slots__ = ("gain", "alpha", "beta", "inv_dt", "previous", "value", "primed")

    def __init__(self, gain_per_s: float, dt: float):
        self.gain = gain_per_s
        self.alpha = math.exp(-gain_per_s * dt) if gain_per_s > 0.0 else 0.0
        self.beta = 1.0 - self.alpha
        self.inv_dt = 1.0 / dt
        self.previous = 0.0
        self.value = 0.0
        self.primed = False

    def reset(self, x: float = 0.0) -> None:
        """Start at rest at ``x`` (zero derivative)."""
        self.previous = x
        self.value = 0.0
        self.primed = True

    def restart(self) -> None:
        self.primed = False

    def update(self, x: float) -> float:
        """**real-time** The derivative estimate at this sample."""
        if not self.primed:
            self.previous = x
            self.primed = True
        value = self.alpha * self.value + self.beta * (x - self.previous) * self.inv_dt
        self.previous = x
        self.value = value
        return value


class StreamingSos:
    """A digital filter in second-order sections, stepped one sample at a time (direct form II transposed)."""

    __slots__ = ("sections", "state", "_zi_unit")

    def __init__(self, sos):
        from scipy import signal

        self.sections = [tuple(float(c) for c in row) for row in sos]
        zi = signal.sosfilt_zi(sos)
        self._zi_unit = [(float(a), float(b)) for a, b in zi]
        self.state = [[0.0, 0.0] for _ in self.sections]

    @classmethod
    def butterworth_lowpass(cls, order: int, cutoff_Hz: float, rate_Hz: float) -> "StreamingSos":
        from scipy import signal

        if not 0.0 < cutoff_Hz < 0.5 * rate_Hz:
            raise ValueError(f"low-pass cut-off {cutoff_Hz:g} Hz must lie below half the loop rate ({0.5 * rate_Hz:g} Hz)")
        return cls(signal.butter(order, cutoff_Hz, btype="low", fs=rate_Hz, output="sos"))

    def reset(self, x: float) -> None:
        """Steady state for a constant input ``x``."""
        for state, (a, b) in zip(self.state, self._zi_unit):
            state[0] = a * x
            state[1] = b * x

    def update(self, x: float) -> float:
        for (b0, b1, b2, _a0, a1, a2), state in zip(self.sections, self.state):
            y = b0 * x + state[0]
            state[0] = b1 * x - a1 * y + state[1]
            state[1] = b2 * x - a2 * y
            x = y
        return x


class SensorChain:
    """Raw sample → :class:`Estimate`, in one of three modes.

    - ``ideal``: the backend's true state (simulators only);
    - ``observer``: calibrated position and pressures, velocity and acceleration from the observer
      4.2.3 applied twice (the thesis's simulations);
    - ``full``: calibration, 4th-order Butterworth low-pass on each channel, then the observer.
    """

    def __init__(self, sensors: SensorsProfile, atmosphere_Pa: float, rate_Hz: float):
        self.mode = sensors.mode
        self.calibration = Calibration(sensors, atmosphere_Pa)
        dt = 1.0 / rate_Hz
        self.velocity = VelocityObserver(sensors.observer_gain_per_s, dt)
        self.acceleration = VelocityObserver(sensors.observer_gain_per_s, dt)
        self.filters = None
        if self.mode == "full":
            lp = sensors.lowpass
            self.filters = [StreamingSos.butterworth_lowpass(lp.order, lp.cutoff_Hz, rate_Hz) for _ in range(3)]
        self.estimate = Estimate()
        self._started = False

    def reset(self) -> None:
        self._started = False

    @property
    def started(self) -> bool:
        """Whether a sample has set the filters and observers (else the next one does)."""
        return self._started

    def settle(self, read, ticks: int) -> None:
        """Run the chain on ``ticks`` samples of ``read()`` before t = 0, as a loop that has been
        running with the plant at rest does: the filters and observers then start from the
        measurement's settled state, not from one noisy sample."""
        for _ in range(ticks):
            self.update(read())

    def _start(self, y: float, pa: float, pb: float) -> None:
        self.velocity.reset(y)
        self.acceleration.reset(0.0)
        if self.filters is not None:
            for f, x in zip(self.filters, (y, pa, pb)):
                f.reset(x)
        self._started = True

    def update(self, raw: RawSample) -> Estimate:
        """**real-time**"""
        est = self.estimate
        if self.mode == "ideal":
            truth = raw.truth
            if truth is None:
                raise ValueError("sensors.mode 'ideal' needs a backend that knows the true state (a simulator)")
            est.y, est.v, est.a, est.pa, est.pb = truth.y, truth.v, truth.a, truth.pa, truth.pb
            return est
        cal = self.calibration
        y = cal.y_gain * raw.y_V + cal.y_offset
        pa = cal.pa_gain * raw.pa_V + cal.pa_offset
        pb = cal.pb_gain * raw.pb_V + cal.pb_offset
        if not self._started:
            self._start(y, pa, pb)
        filters = self.filters
        if filters is not None:
            y = filters[0].update(y)
            pa = filters[1].update(pa)
            pb = filters[2].update(pb)
        v = self.velocity.update(y)
        est.y, est.v, est.a, est.pa, est.pb = y, v, self.acceleration.update(v), pa, pb
        return est
