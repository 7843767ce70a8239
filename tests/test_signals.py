"""The sensor chain: calibration (3.2.1–3.2.2), streaming low-pass (3.2.3), observer (4.2.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from pneumo_cli.interfaces import RawSample
from pneumo_cli.profiles.loader import load_system
from pneumo_cli.signals import Calibration, SensorChain, StreamingSos, VelocityObserver


def test_calibration_matches_the_thesis_and_inverts(system):
    cal = Calibration(system.sensors, system.gas.atmospheric_pressure_Pa)
    # 3.2.1: P_a = -0.3352 u + 0.7771 (MPa, gauge) + P0; Table 3.2.1: 2.334 V at 0 gauge.
    assert cal.pressure_a(2.334) - system.gas.atmospheric_pressure_Pa == pytest.approx(-0.3352e6 * 2.334 + 0.7771e6)
    assert cal.pressure_a(2.334) - 101325 == pytest.approx(0.0, abs=6e3)  # the fit's residual at 0 gauge
    assert cal.position(1.0) == pytest.approx(-0.00575 + 0.0209)  # 3.2.2
    for p in (1.2e5, 3e5, 6.4e5):
        assert cal.pressure_b(cal.volts_pressure_b(p)) == pytest.approx(p)
    assert cal.position(cal.volts_position(0.0127)) == pytest.approx(0.0127)


def test_streaming_butterworth_equals_scipy():
    sos = signal.butter(4, 200, fs=1000, output="sos")
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.normal(size=2000))
    expected = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])[0]
    f = StreamingSos.butterworth_lowpass(4, 200, 1000)
    f.reset(float(x[0]))
    got = np.array([f.update(float(v)) for v in x])
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-9)


def test_lowpass_rejects_the_measured_noise_tones():
    f = StreamingSos.butterworth_lowpass(4, 200, 1000)
    t = np.arange(4000) / 1000
    for freq, max_gain in ((270.0, 0.45), (380.0, 0.1)):
        f.reset(0.0)
        out = np.array([f.update(math.sin(2 * math.pi * freq * ti)) for ti in t])
        assert np.max(np.abs(out[1000:])) < max_gain
    f.reset(1.0)
    assert all(f.update(1.0) == pytest.approx(1.0) for _ in range(50))  # unity DC gain, no start-up bump


def test_cutoff_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="below half the loop rate"):
        StreamingSos.butterworth_lowpass(4, 600, 1000)


def test_observer_is_a_filtered_differentiator():
    """4.2.4: v̂/y = s/(s/Kv + 1): a ramp's slope after a few 1/Kv, and the first-order lag of a sine."""
    dt, kv = 1e-3, 200.0
    obs = VelocityObserver(kv, dt)
    obs.reset(0.002)
    assert obs.update(0.002) == pytest.approx(0.0)
    for k in range(1, 200):
        v = obs.update(0.002 + 0.005 * k * dt)
    assert v == pytest.approx(0.005, rel=1e-6)
    # A 5 Hz sine: amplitude ratio of the low-pass part 1/sqrt(1 + (w/Kv)^2) (to the discretisation).
    w = 2 * math.pi * 5
    obs.reset(0.0)
    out = [obs.update(math.sin(w * k * dt)) for k in range(3000)]
    assert max(out[1000:]) == pytest.approx(w / math.sqrt(1 + (w / kv) ** 2), rel=0.02)


def test_full_chain_noise_matches_the_conditioned_levels(tmp_path):
    """The sim's raw volts carry the noise of 3.2.3; after the chain it is about ±1.5 kPa and ±0.02 mm."""
    system, _ = load_system("3sd-t", [("sensors.mode", "full")])
    from pneumo_cli.build import backend_settings

    cls, settings = backend_settings(system)
    backend = cls(system, settings, start_position=0.0127)
    backend.open()
    chain = SensorChain(system.sensors, system.gas.atmospheric_pressure_Pa, system.loop.rate_Hz)
    ys, pas = [], []
    from pneumo_cli.interfaces import ValveCommand

    for _ in range(3000):
        est = chain.update(backend.read())
        ys.append(est.y - backend.plant.y)
        pas.append(est.pa - backend.plant.pa)
        backend.write(ValveCommand())
    ys, pas = np.array(ys[500:]), np.array(pas[500:])
    assert 0.2e-3 * 0.02 < np.max(np.abs(ys)) < 2.5 * 0.02e-3
    assert 0.3e3 < np.max(np.abs(pas)) < 2.5 * 1.5e3
    assert abs(np.mean(pas)) < 300  # unbiased beyond quantization


def test_ideal_mode_needs_a_simulator(system):
    system_ideal, _ = load_system("3sd-t", [("sensors.mode", "ideal")])
    chain = SensorChain(system_ideal.sensors, 101325.0, 1000.0)
    with pytest.raises(ValueError, match="true state"):
        chain.update(RawSample(1.0, 1.0, 1.0, None))
