"""Safety where it acts: every stop reason, on the real simulator backend, leaves the valves in the
profile's safe state — observed in the commands that reached the backend and in what the plant does
next — for both ``vent`` and ``hold``.

The runs go through :func:`pneumo_cli.session.execute` (the loop, limits and budget built from the
profile, as ``pneumo sim`` builds them) with the backend wrapped in :class:`Recording`, which
forwards every call to the real :class:`SimBackend` and remembers what crossed. Faults are injected
at the seam where they happen on a rig: a sensor reading NaN, a driver call raising, a controller
raising or running slow, a signal. The signals themselves are also sent for real to ``pneumo sim``
and ``pneumo run`` in a subprocess (``test_a_real_signal_...``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pneumo_cli.executor import Terminated
from pneumo_cli.interfaces import ValveCommand
from pneumo_cli.recorder import read_csv
from pneumo_cli.session import RunRequest, execute, prepare

MODES = ("vent", "hold")
MID_STROKE = "12.7 mm"


def safe_command(system, mode: str) -> tuple[float, float, float, float]:
    """The profile's safe state: vent = charging valves shut, exhaust valves fully open; hold = all shut."""
    if mode == "hold":
        return (0.0, 0.0, 0.0, 0.0)
    v = system.valves
    return (0.0, v.v2.max_voltage_V, 0.0, v.v4.max_voltage_V)


class Recording:
    """The real SimBackend behind a wrapper that records every command that reached it.

    ``sensor_from``/``channel``/``reading`` make one sensor read ``reading(calibration)`` volts from
    that tick on (NaN: an unplugged sensor; a pressure's volts: a pressure spike);
    ``fail_read_at``/``fail_write_at`` make the driver call raise (a DAQ error)."""

    def __init__(self, inner, sensor_from=None, channel="y_V", reading=None, fail_read_at=None, fail_write_at=None):
        self.inner = inner
        self.realtime_clock = inner.realtime_clock
        self.provides_truth = inner.provides_truth
        self.writes: list[tuple] = []
        self.reads = 0
        self.safe_calls = 0
        self.writes_at_safe: int | None = None
        self.held_at_safe: tuple | None = None
        self.sensor_from, self.channel = sensor_from, channel
        self.reading = None if reading is None else reading(inner.calibration)
        self.fail_read_at, self.fail_write_at = fail_read_at, fail_write_at

    def open(self):
        self.inner.open()

    def read(self):
        k = self.reads
        self.reads += 1
        if k == self.fail_read_at:
            raise OSError("DAQ read timed out")
        raw = self.inner.read()
        if self.sensor_from is not None and k >= self.sensor_from:
            setattr(raw, self.channel, self.reading)
        return raw

    def write(self, command):
        if len(self.writes) == self.fail_write_at:
            raise OSError("DAQ write failed")
        self.writes.append(command.as_tuple())
        self.inner.write(command)

    def skip(self, ticks):
        self.inner.skip(ticks)

    def safe(self):
        self.safe_calls += 1
        self.writes_at_safe = len(self.writes)
        self.inner.safe()
        self.held_at_safe = self.inner.command.as_tuple()

    def close(self):
        self.inner.close()


class Scripted:
    """A controller that sends one fixed command; it can raise, return NaN or run slow from a tick on."""

    def __init__(self, command=(0.0, 0.0, 0.0, 0.0), raise_at=None, exception=ZeroDivisionError, nan_at=None,
                 slow_from=None, slow_s=0.0):
        self.command = ValveCommand(*command)
        self.raise_at, self.exception, self.nan_at = raise_at, exception, nan_at
        self.slow_from, self.slow_s = slow_from, slow_s
        self.k = 0

    def reset(self):
        self.k = 0

    def step(self, t, ref, est):
        k = self.k
        self.k += 1
        if k == self.raise_at:
            raise self.exception("injected")
        if k == self.nan_at:
            return ValveCommand(math.nan, 0.0, 0.0, 0.0)
        if self.slow_from is not None and k >= self.slow_from:
            end = time.perf_counter() + self.slow_s  # compute time really spent: an overrun on any machine
            while time.perf_counter() < end:
                pass
        return self.command


class FailingChain:
    """The real sensor chain until tick ``fail_at``, where it raises (a broken conditioning stage)."""

    def __init__(self, inner, fail_at):
        self.inner, self.fail_at, self.k = inner, fail_at, 0

    def reset(self):
        self.inner.reset()

    def update(self, raw):
        k = self.k
        self.k += 1
        if k == self.fail_at:
            raise ValueError("ADC channel overrange")
        return self.inner.update(raw)


NAN = lambda cal: math.nan  # noqa: E731
EXTEND = (5.0, 0.0, 0.0, 5.0)  # charge A, exhaust B
RETRACT = (0.0, 5.0, 5.0, 0.0)
SHUT = (0.0, 0.0, 0.0, 0.0)
NEUTRAL = (2.0, 2.0, 2.0, 2.0)  # inside the dead zone: no flow, but not the hold state's zeros

# name: (sets, controller kwargs, backend kwargs, chain fail tick, expected reason, writes = ticks - this)
SCENARIOS = {
    "stroke-low-end": ([("loop.stroke_margin", "1 mm")], dict(command=RETRACT), {}, None,
                       "outside the stroke limits [1.000, 24.400] mm", 1),
    "stroke-high-end": ([("loop.stroke_margin", "1 mm")], dict(command=EXTEND), {}, None,
                        "outside the stroke limits [1.000, 24.400] mm", 1),
    "pressure-a": ([("loop.pressure_limit", "0.68 MPaa")], dict(command=NEUTRAL),
                   dict(sensor_from=100, channel="pa_V", reading=lambda cal: cal.volts_pressure_a(0.69e6)), None,
                   "chamber pressure above the limit", 1),
    "pressure-b": ([("loop.pressure_limit", "0.68 MPaa")], dict(command=NEUTRAL),
                   dict(sensor_from=110, channel="pb_V", reading=lambda cal: cal.volts_pressure_b(0.69e6)), None,
                   "chamber pressure above the limit", 1),
    "position-sensor-nan": ([], dict(command=NEUTRAL), dict(sensor_from=120, channel="y_V", reading=NAN), None,
                            "non-finite sensor estimate", 1),
    "pressure-a-sensor-nan": ([], dict(command=NEUTRAL), dict(sensor_from=120, channel="pa_V", reading=NAN), None,
                              "non-finite sensor estimate", 1),
    "pressure-b-sensor-nan": ([], dict(command=NEUTRAL), dict(sensor_from=120, channel="pb_V", reading=NAN), None,
                              "non-finite sensor estimate", 1),
    "position-implausible": ([], dict(command=NEUTRAL),
                             dict(sensor_from=125, channel="y_V", reading=lambda cal: cal.volts_position(30e-3)), None,
                             "sensor fault: position 30.000 mm is outside the physical stroke", 1),
    "pressure-a-below-vacuum": ([], dict(command=NEUTRAL),
                                dict(sensor_from=126, channel="pa_V", reading=lambda cal: cal.volts_pressure_a(-0.05e6)), None,
                                "sensor fault: chamber pressure -50000 Pa is outside the plausible", 1),
    "pressure-b-far-above-supply": ([], dict(command=NEUTRAL),
                                    dict(sensor_from=127, channel="pb_V", reading=lambda cal: cal.volts_pressure_b(1.2e6)), None,
                                    "sensor fault: chamber pressure 1200000 Pa is outside the plausible", 1),
    "sensor-chain-fault": ([], dict(command=NEUTRAL), {}, 130, "sensor chain failed: ValueError: ADC channel overrange", 0),
    "controller-exception": ([], dict(command=NEUTRAL, raise_at=140), {}, None, "controller raised ZeroDivisionError", 1),
    "controller-nan": ([], dict(command=NEUTRAL, nan_at=150), {}, None, "controller gave a non-finite valve command", 1),
    "backend-read-fails": ([], dict(command=NEUTRAL), dict(fail_read_at=160), None, "backend read failed: OSError", 0),
    "backend-write-fails": ([], dict(command=NEUTRAL), dict(fail_write_at=170), None, "backend write failed: OSError", 1),
    # Paced (a virtual clock only reports the budget): the hardware-in-the-loop rehearsal of `pneumo run`.
    "overruns-abort": ([("loop.overrun.policy", "abort"), ("loop.overrun.max_consecutive", 3),
                        ("loop.missed_ticks.policy", "warn")],
                       dict(command=NEUTRAL, slow_from=180, slow_s=0.8e-3), {}, None,
                       "3 consecutive overruns of the 500 us budget", 0),
    "sigint": ([], dict(command=NEUTRAL, raise_at=190, exception=KeyboardInterrupt), {}, None, "interrupted (Ctrl-C)", 0),
    "sigterm": ([], dict(command=NEUTRAL, raise_at=200, exception=Terminated), {}, None, "terminated (SIGTERM)", 0),
}


def run_scenario(tmp_path: Path, name: str, mode: str, duration: float = 0.5):
    sets, ctrl_kwargs, backend_kwargs, chain_fail_at, reason, _ = SCENARIOS[name]
    sets = [("loop.safe_state", mode), ("initial.position", MID_STROKE), *sets]
    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=duration, plots=False,
                         out=tmp_path / f"{name}-{mode}", set=sets)
    prepared = prepare(request)
    prepared.controller = Scripted(**ctrl_kwargs)
    prepared.backend = backend = Recording(prepared.backend, **backend_kwargs)
    if chain_fail_at is not None:
        prepared.chain = FailingChain(prepared.chain, chain_fail_at)
    outcome = execute(prepared, request.out, plots=False, realtime=name in PACED)
    return outcome, backend


PACED = {"overruns-abort"}


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_stop_reason_leaves_the_simulator_in_the_safe_state(tmp_path, name, mode):
    outcome, backend = run_scenario(tmp_path, name, mode)
    system = outcome.prepared.system
    result = outcome.result
    expected_reason, unwritten = SCENARIOS[name][4], SCENARIOS[name][5]
    assert result.stop_reason is not None and expected_reason in result.stop_reason, result.stop_reason
    # The safe state reached the backend once, and nothing was written after it.
    assert backend.safe_calls == 1
    assert backend.writes_at_safe == len(backend.writes)
    assert backend.held_at_safe == safe_command(system, mode)
    assert backend.inner.command.as_tuple() == safe_command(system, mode), "the plant must hold the safe state"
    # The command of the faulty tick never reached the valves; every earlier one did.
    assert len(backend.writes) == result.ticks - unwritten
    assert all(w == backend.writes[0] for w in backend.writes)
    # Every tick up to the stop is in the log on disk, and metrics.json says where the stop was.
    log = read_csv(outcome.folder / "log.csv")
    assert len(log["t"]) == result.ticks
    metrics = json.loads((outcome.folder / "metrics.json").read_text())
    assert metrics["stop_reason"] == result.stop_reason
    assert metrics["safe_state"] == {"tick": result.ticks, "mode": mode}


@pytest.mark.parametrize("end", ["stroke-low-end", "stroke-high-end"])
def test_stroke_limit_stops_on_the_first_tick_past_the_margin(tmp_path, end):
    outcome, _ = run_scenario(tmp_path, end, "vent", duration=2.0)
    log = read_csv(outcome.folder / "log.csv")
    y = log["y"]
    inside = (y >= 1e-3) & (y <= 25.4e-3 - 1e-3)
    assert inside[:-1].all() and not inside[-1], "stopped before, or later than, the first tick outside"
    moving_up = end == "stroke-high-end"
    assert (y[-1] > 24.4e-3) if moving_up else (y[-1] < 1e-3)
    assert len(y) > 20, "the piston travelled from mid-stroke before the stop"


@pytest.mark.parametrize("name,tick", [("pressure-a", 100), ("pressure-b", 110), ("position-sensor-nan", 120),
                                       ("sensor-chain-fault", 130), ("controller-exception", 140),
                                       ("controller-nan", 150), ("backend-read-fails", 160), ("backend-write-fails", 170),
                                       ("sigint", 190), ("sigterm", 200)])
def test_a_fault_stops_the_loop_on_the_tick_it_happens(tmp_path, name, tick):
    """Ticks 0..k-1 ran normally and tick k (the faulty one) is the last: no fault is noticed late."""
    outcome, backend = run_scenario(tmp_path, name, "vent")
    log = read_csv(outcome.folder / "log.csv")
    recorded = 0 if name in ("sensor-chain-fault", "backend-read-fails", "sigint", "sigterm") else 1
    assert outcome.result.ticks == tick + recorded == len(log["t"])
    if name.startswith("pressure-"):
        chamber = log["pa"] if name == "pressure-a" else log["pb"]
        other = log["pb"] if name == "pressure-a" else log["pa"]
        assert chamber[-1] == pytest.approx(0.69e6) and (chamber[:-1] < 0.68e6).all() and (other < 0.68e6).all()


def test_overrun_abort_stops_on_the_nth_consecutive_overrun(tmp_path):
    outcome, backend = run_scenario(tmp_path, "overruns-abort", "hold")
    log = read_csv(outcome.folder / "log.csv")
    ticks = outcome.result.ticks
    # 183 on a quiet machine; a preemption just before tick 180 may count as one of the three.
    assert 181 <= ticks <= 183 and ticks == len(log["t"]) == len(backend.writes)
    assert (log["compute_us"][-3:] > 500).all() and (log["compute_us"][180:] > 500).all()


def chamber_invariants(backend):
    """P·V^κ of each chamber: constant while its valves are shut (adiabatic, 3.3.10–3.3.11)."""
    plant, c = backend.inner.plant, backend.inner.constants
    return plant.pa * c.volume_a(plant.y) ** c.kappa, plant.pb * c.volume_b(plant.y) ** c.kappa


@pytest.mark.parametrize("name", ["pressure-b", "controller-exception", "sigterm"])
def test_after_a_vent_stop_both_chambers_fall_to_atmosphere(tmp_path, name):
    outcome, backend = run_scenario(tmp_path, name, "vent")
    plant, atmosphere = backend.inner.plant, backend.inner.constants.atmosphere
    start = (plant.pa, plant.pb)
    assert min(start) > atmosphere + 50e3, "the test needs charged chambers to vent"
    for _ in range(10):
        backend.skip(100)  # the plant runs on under the safe command, as a rig would after the stop
    excess = (plant.pa - atmosphere, plant.pb - atmosphere)
    assert all(-1e3 < e < 10e3 for e in excess), f"after 1 s of venting, P - P0 = {excess} Pa"


@pytest.mark.parametrize("name", ["pressure-a", "controller-exception", "sigint"])
def test_after_a_hold_stop_both_chambers_stay_sealed(tmp_path, name):
    outcome, backend = run_scenario(tmp_path, name, "hold")
    plant = backend.inner.plant
    before = chamber_invariants(backend)
    masses = (plant.pa, plant.pb)
    backend.skip(1000)
    after = chamber_invariants(backend)
    # No mass in or out: each chamber keeps P·V^κ even if the piston moves.
    assert after[0] == pytest.approx(before[0], rel=1e-6) and after[1] == pytest.approx(before[1], rel=1e-6)
    atmosphere = backend.inner.constants.atmosphere
    assert min(plant.pa, plant.pb) > atmosphere + 50e3 and min(masses) > atmosphere + 50e3


# --- the real signals, to the real commands ---------------------------------------------------

DRIVER = r'''
import json, os, sys
from pathlib import Path
from pneumo_plugins.backends import sim

record = {"safe_calls": 0, "writes": 0, "writes_after_safe": 0}
real_safe, real_write, real_close = sim.SimBackend.safe, sim.SimBackend.write, sim.SimBackend.close

def safe(self):
    real_safe(self)
    record["safe_calls"] += 1
    record["held_at_safe"] = list(self.command.as_tuple())

def write(self, command):
    record["writes"] += 1
    if record["safe_calls"]:
        record["writes_after_safe"] += 1
    real_write(self, command)

def close(self):
    record["held_at_close"] = list(self.command.as_tuple())
    Path(os.environ["PNEUMO_TEST_RECORD"]).write_text(json.dumps(record))
    real_close(self)

sim.SimBackend.safe, sim.SimBackend.write, sim.SimBackend.close = safe, write, close
from pneumo_cli.cli.app import main
sys.argv = ["pneumo", *sys.argv[1:]]
main()
'''


def wait_for_ticks(log: Path, seconds: float, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        if log.is_file():
            data = read_csv(log)  # the file may exist before its header is flushed: no "t" yet
            if len(data.get("t", ())) and data["t"][-1] >= seconds:
                return
        time.sleep(0.02)
    raise AssertionError("the run did not get going")


@pytest.mark.parametrize("command,sig,mode", [
    ("sim", signal.SIGINT, "hold"), ("sim", signal.SIGTERM, "vent"), ("sim", signal.SIGTERM, "hold"),
    ("run", signal.SIGINT, "vent"), ("run", signal.SIGTERM, "hold"), ("run", signal.SIGTERM, "vent"),
], ids=lambda v: getattr(v, "name", v))
def test_a_real_signal_drives_the_backend_to_the_safe_state(tmp_path, command, sig, mode):
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    record_path, out = tmp_path / "record.json", tmp_path / "run"
    duration = "100" if command == "sim" else "20"  # long enough never to finish before the signal
    proc = subprocess.Popen(
        [sys.executable, str(driver), command, "--ctrl", "backstepping", "--traj", "sine-1hz", "--duration", duration,
         "--set", f"loop.safe_state={mode}", "--out", str(out), "--no-plots", "--json",
         "--set", "loop.missed_ticks.policy=warn"],  # a shared machine misses ticks; this test is about signals
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # The plain loop: it is the one that writes each tick's command to the backend, which this test
        # observes (the compiled kernel's signal handling is pinned by tests/test_fast.py).
        env={**os.environ, "PNEUMO_TEST_RECORD": str(record_path), "PNEUMO_FAST": "0"},
        # A shell's background job inherits SIGINT ignored, and Python then never raises
        # KeyboardInterrupt: give the child the default disposition a terminal user has.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        wait_for_ticks(out / "log.csv", 0.3, proc)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, stderr
    assert "Traceback" not in stderr
    record = json.loads(record_path.read_text())
    expected = [0.0, 5.0, 0.0, 5.0] if mode == "vent" else [0.0, 0.0, 0.0, 0.0]
    assert record["safe_calls"] == 1 and record["writes_after_safe"] == 0
    assert record["held_at_safe"] == expected and record["held_at_close"] == expected
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["safe_state"]["mode"] == mode
    log = read_csv(out / "log.csv")
    rows, ticks = len(log["t"]), metrics["ticks"]
    # A signal is an asynchronous exception inside a tick: it may land between the tick's write and
    # its log append (that command is then not in the log), or between the append and the tick
    # count (the log then has one row more than metrics.json counts). Never more than one.
    assert rows <= record["writes"] <= rows + 1, "every command written but the interrupted tick's is logged"
    assert ticks <= rows <= ticks + 1


@pytest.mark.parametrize("max_voltage,expected", [(None, (5.0, 0.0, 5.0, 5.0)), ("4 V", (4.0, 0.0, 4.0, 4.0))])
def test_commands_reach_the_simulator_clamped_to_the_valves_range(tmp_path, max_voltage, expected):
    """Out-of-range commands never reach the valves: each is clamped to [0, the profile's max_voltage]."""
    sets = [("initial.position", MID_STROKE)]
    if max_voltage:
        sets += [(f"valves.v{i}.max_voltage", max_voltage) for i in range(1, 5)]
    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=0.05, plots=False,
                         out=tmp_path / "clamp", set=sets)
    prepared = prepare(request)
    prepared.controller = Scripted(command=(7.0, -2.0, 9.0, 5.5))
    prepared.backend = backend = Recording(prepared.backend)
    outcome = execute(prepared, request.out, plots=False)
    assert outcome.result.stop_reason is None and len(backend.writes) == 50
    assert set(backend.writes) == {expected}
    log = read_csv(outcome.folder / "log.csv")
    assert (log["u1"][-1], log["u2"][-1], log["u3"][-1], log["u4"][-1]) == expected
