"""The NI-DAQmx backend against NI-DAQmx's documented rules, two ways: the stand-in package
(tests/fake_nidaqmx) and, when the real ``nidaqmx`` package is installed (it installs without the
driver), ``create_autospec`` doubles of its real classes. Both sit on one bench
(tests/fake_nidaqmx/daqmx_bench.py) that enforces the hardware-timed single point rules with the
driver's error codes and is wired to pneumo's simulator."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from pneumo_cli.build import build_backend
from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import ValveCommand
from pneumo_cli.profiles.loader import load_system
from pneumo_cli.recorder import read_csv
from pneumo_cli.session import RunRequest, execute, prepare

FAKE = Path(__file__).parent / "fake_nidaqmx"
VENT = (0.0, 5.0, 0.0, 5.0)
REAL_NIDAQMX = importlib.util.find_spec("nidaqmx") is not None  # the stand-in is only on sys.path inside `daq`


def _forget_nidaqmx() -> None:
    for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.") or n == "daqmx_bench"]:
        del sys.modules[name]


def _forget_nidaqmx_in(monkeypatch) -> None:
    for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.") or n == "daqmx_bench"]:
        monkeypatch.delitem(sys.modules, name)


@pytest.fixture
def daq(monkeypatch):
    """The stand-in package, its bench rebuilt; the real package (if any) comes back afterwards."""
    _forget_nidaqmx_in(monkeypatch)
    monkeypatch.syspath_prepend(str(FAKE))
    import nidaqmx

    assert getattr(nidaqmx, "FAKE", False), "the stand-in nidaqmx was not the one imported"
    nidaqmx.rig.reset()
    yield nidaqmx
    _forget_nidaqmx()


def backend(*sets):
    system, source = load_system("3sd-t", [("backend.name", "nidaqmx"), *sets])
    return build_backend(system, None, None, source)


def run_rig(tmp_path, *sets, ctrl="open-loop", traj=None, duration=0.3, name="run", controller=None):
    """``pneumo run --backend nidaqmx`` as a library call (real-time scheduling off: a test process)."""
    request = RunRequest(profile="3sd-t", ctrl=ctrl, traj=traj, backend="nidaqmx", duration=duration, plots=False,
                         out=tmp_path / name, realtime=True, open_loop_default=False,
                         # a test process on a shared machine misses ticks: warn, by explicit choice
                         set=[("sensors.mode", "observer"), ("loop.realtime.enabled", False),
                              # these tests are about the rate and run limits (max_gap: test_hostile_round2.py)
                              ("loop.missed_ticks.policy", "warn"), ("loop.missed_ticks.max_gap", "1 s"), *sets])
    prepared = prepare(request)
    if controller is not None:
        prepared.controller = controller(prepared.controller)
    return execute(prepared, request.out, realtime=True, plots=False)


def ao_task(bench):
    return [t for t in bench.tasks.values() if t.kind == "ao"]


def assert_hwtsp_order(bench):
    """NI's order, read back from the calls: every hardware-timed output task started before its
    first write, on the inputs' sample clock, started before the input task, one write per edge."""
    starts = [name for name, what, _ in bench.calls if what == "start"]
    hw_ao = [t for t in bench.tasks.values() if t.kind == "ao" and t.hwtsp]
    hw_ai = [t for t in bench.tasks.values() if t.kind == "ai" and t.hwtsp]
    assert hw_ao and hw_ai
    for ao in hw_ao:
        calls = [(what, d) for name, what, d in bench.calls if name == ao.name]
        whats = [what for what, _ in calls]
        assert ao.source == "/Dev1/ai/SampleClock"
        if "write" in whats:
            assert whats.index("start") < whats.index("write")
        edges = [d["edge"] for what, d in calls if what == "write"]
        assert len(edges) == len(set(edges)), "two writes in one sample clock period"
    for ai in hw_ai:
        if ai.name in starts:
            assert starts.index(hw_ao[-1].name) < starts.index(ai.name)


# -- devices and channels ---------------------------------------------------------------------


def test_default_channel_map_three_inputs_four_outputs(daq):
    b = backend()
    b.open()
    ai, ao = daq.rig.open_tasks()
    assert [c["physical"] for c in ai.channels] == ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2"]
    assert [c["physical"] for c in ao.channels] == ["Dev1/ao0", "Dev1/ao1", "Dev1/ao2", "Dev1/ao3"]
    assert [(c["min"], c["max"], c["terminal_config"]) for c in ai.channels] == [(-10.0, 10.0, daq.TerminalConfiguration.DEFAULT)] * 3
    assert [(c["min"], c["max"]) for c in ao.channels] == [(0.0, 5.0)] * 4
    assert b.channel_map == {
        "pressure_a": "Dev1/ai0", "pressure_b": "Dev1/ai1", "position": "Dev1/ai2",
        "v1": "Dev1/ao0", "v2": "Dev1/ao1", "v3": "Dev1/ao2", "v4": "Dev1/ao3",
    }
    b.close()


def test_channel_map_follows_the_profile(daq):
    daq.rig.reset(devices=[daq.DeviceSpec("Dev2", ao_lines=8)],
                  wiring_in={"Dev2/ai0": "pa_V", "Dev2/ai5": "pb_V", "Dev2/ai7": "y_V"},
                  wiring_out={"Dev2/ao0": 0, "Dev2/ao1": 1, "Dev2/ao2": 2, "Dev2/ao7": 3})
    b = backend(("backend.nidaqmx.device", "Dev2"), ("backend.nidaqmx.pressure_b", "ai5"),
                ("backend.nidaqmx.position", "Dev2/ai7"), ("backend.nidaqmx.v4", "ao7"),
                ("backend.nidaqmx.input_range", "5 V"), ("backend.nidaqmx.terminal", "diff"))
    b.open()
    ai, ao = daq.rig.open_tasks()
    diff = daq.TerminalConfiguration.DIFF
    assert [(c["physical"], c["min"], c["max"], c["terminal_config"]) for c in ai.channels] == [
        ("Dev2/ai0", -5.0, 5.0, diff), ("Dev2/ai5", -5.0, 5.0, diff), ("Dev2/ai7", -5.0, 5.0, diff)]
    assert [c["physical"] for c in ao.channels] == ["Dev2/ao0", "Dev2/ao1", "Dev2/ao2", "Dev2/ao7"]
    assert ao.source == "/Dev2/ai/SampleClock"  # the outputs follow the inputs' sample clock
    b.close()


def test_channels_spread_over_independent_devices_are_refused(daq):
    daq.rig.reset(devices=[daq.DeviceSpec("Dev1"), daq.DeviceSpec("Dev2")])
    with pytest.raises(PneumoError) as err:
        backend(("backend.nidaqmx.position", "Dev2/ai0"))
    message = str(err.value)
    assert "\n" not in message and "spread over independent devices" in message
    assert "Dev2: Dev2/ai0" in message and "one device or one CompactDAQ chassis" in message
    assert daq.rig.open_tasks() == []


def test_compactdaq_modules_share_the_chassis_sample_clock(daq):
    daq.rig.reset(devices=[daq.DeviceSpec("cDAQ1Mod1", "C_SERIES_MODULE", chassis="cDAQ1", ao_lines=0),
                           daq.DeviceSpec("cDAQ1Mod2", "C_SERIES_MODULE", chassis="cDAQ1", ai_lines=0),
                           daq.DeviceSpec("cDAQ1", "COMPACT_DAQ_CHASSIS", ai_lines=0, ao_lines=0)],
                  wiring_in={"cDAQ1Mod1/ai0": "pa_V", "cDAQ1Mod1/ai1": "pb_V", "cDAQ1Mod1/ai2": "y_V"},
                  wiring_out={f"cDAQ1Mod2/ao{i}": i for i in range(4)})
    sets = [("backend.nidaqmx.device", "cDAQ1Mod1")] + [(f"backend.nidaqmx.v{i + 1}", f"cDAQ1Mod2/ao{i}") for i in range(4)]
    b = backend(*sets)
    assert b.timing_mode == "hardware" and b.sample_clock == "/cDAQ1/ai/SampleClock"
    b.open()
    assert [t.source for t in daq.rig.open_tasks() if t.kind == "ao"] == ["/cDAQ1/ai/SampleClock"]
    b.close()


def test_a_channel_the_device_lacks_is_named_before_any_task(daq):
    with pytest.raises(PneumoError) as err:
        backend(("backend.nidaqmx.v4", "ao9"))
    assert str(err.value) == ("backend nidaqmx: backend.nidaqmx.v4: Dev1/ao9 is not an analog output of Dev1 "
                              "(its analog outputs: Dev1/ao0 .. Dev1/ao3)")
    assert daq.rig.tasks == {}


def test_bad_settings_name_the_key(daq):
    with pytest.raises(PneumoError, match=r"backend\.nidaqmx\.timing"):
        backend(("backend.nidaqmx.timing", "fast"))
    with pytest.raises(PneumoError, match=r"backend\.nidaqmx\.input_range"):
        backend(("backend.nidaqmx.input_range", "-1 V"))


def test_missing_device_is_one_line_naming_the_device_and_status(daq):
    daq.rig.reset(devices=[daq.DeviceSpec("Dev3")])
    with pytest.raises(PneumoError) as err:
        backend()
    assert str(err.value) == ("backend nidaqmx: backend.nidaqmx.pressure_a: device Dev1: Device identifier is invalid. "
                              "(DAQmx status -200220)")
    assert daq.rig.open_tasks() == []


def test_missing_driver_names_the_remedy_and_blames_no_device(daq):
    daq.rig.reset(driver=False)
    with pytest.raises(PneumoError) as err:
        backend()
    message = str(err.value)
    assert "python -m nidaqmx installdriver" in message and "Dev1" not in message and "\n" not in message


def test_missing_package_is_one_line(monkeypatch):
    _forget_nidaqmx_in(monkeypatch)
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # `import nidaqmx` now raises ImportError
    with pytest.raises(PneumoError) as err:
        backend()
    assert str(err.value) == "backend nidaqmx: the nidaqmx package is not installed; pip install 'pneumo[nidaqmx]'"


def test_missing_device_fails_before_the_run_folder_exists(daq, tmp_path):
    daq.rig.reset(devices=[])
    request = RunRequest(profile="3sd-t", ctrl="open-loop", backend="nidaqmx", duration=0.1, plots=False,
                         out=tmp_path / "run")
    with pytest.raises(PneumoError, match="device Dev1"):
        prepare(request)
    assert not (tmp_path / "run").exists()


def test_ideal_sensors_are_refused_on_hardware(daq):
    with pytest.raises(PneumoError, match="ideal"):
        prepare(RunRequest(profile="3sd-t", ctrl="open-loop", backend="nidaqmx", duration=0.1, sensors="ideal", plots=False))


def test_pneumo_sim_refuses_a_backend_that_drives_hardware(daq):
    with pytest.raises(PneumoError) as err:
        prepare(RunRequest(profile="3sd-t", ctrl="open-loop", backend="nidaqmx", duration=0.1, plots=False,
                           allow_hardware=False))
    assert "backend.name: 'nidaqmx' drives hardware" in str(err.value) and "pneumo run --backend nidaqmx" in str(err.value)
    assert daq.rig.tasks == {}  # refused before the board was touched


# -- timing -----------------------------------------------------------------------------------


def test_hardware_timed_single_point_in_nis_order(daq):
    b = backend()
    assert b.realtime_clock is True and b.timing_mode == "hardware"
    assert type(b).realtime_clock is False  # the class default; the instance knows after set-up
    assert daq.rig.open_tasks() == []  # the set-up probe released the device again
    b.open()
    ai, ao = daq.rig.open_tasks()
    assert ai.hwtsp and ai.rate == 1000.0 and ai.source == ""
    assert ao.hwtsp and ao.rate == 1000.0 and ao.source == "/Dev1/ai/SampleClock"
    assert ai.late_to_warnings is True and ao.idle_zero is True
    ao_calls = [what for name, what, _ in daq.rig.calls if name == ao.name]
    assert ao_calls[-2:] == ["start", "write"]  # started, then the first (safe) sample
    first_write = [d for name, what, d in daq.rig.calls if name == ao.name and what == "write"][0]
    assert first_write["auto_start"] is False and first_write["running"] is True
    starts = [name for name, what, _ in daq.rig.calls if what == "start"]
    assert starts[-2:] == [ao.name, ai.name]  # the outputs are armed before the inputs start the clock
    b.close()
    assert_hwtsp_order(daq.rig)


def test_two_writes_in_one_sample_period_are_what_the_driver_refuses(daq):
    """The bench itself: the rule the backend must keep is real (-200748), as is -200803."""
    b = backend()
    b.open()
    b.wait_for_sample_clock()
    b.write(ValveCommand(1.0, 1.0, 1.0, 1.0))
    with pytest.raises(PneumoError, match=r"\(DAQmx status -200748\)"):
        b.write(ValveCommand(2.0, 2.0, 2.0, 2.0))
    b.close()
    bench = daq.rig.bench
    tid = bench.create_task()
    bench.add_channel(tid, "ao", "Dev1/ao0", 0.0, 5.0)
    bench.cfg_samp_clk_timing(tid, 1000.0, "/Dev1/ai/SampleClock", True)
    with pytest.raises(daq.DaqError) as err:
        bench.write(tid, [1.0], False, 1.0)
    assert err.value.error_code == -200803
    with pytest.raises(daq.DaqError) as err:
        bench.cfg_samp_clk_timing(tid, 1000.0, "/Dev1/SampleClock", True)
    assert err.value.error_code == -200040  # no such terminal
    with pytest.raises(daq.DaqError) as err:
        bench.add_channel(tid, "ao", "Dev1/ao7", 0.0, 5.0)
    assert err.value.error_code == -200170
    bench.close(tid)
    with pytest.raises(daq.DaqError) as err:
        bench.start(tid)
    assert err.value.error_code == -200088


def test_loop_rate_comes_from_the_profile(daq):
    b = backend(("loop.rate", "500 Hz"))
    b.open()
    assert {t.rate for t in daq.rig.open_tasks()} == {500.0}
    b.close()


@pytest.mark.parametrize("spec,code", [({"hwtsp": False}, None), ({"odd_ai_channels": False}, -200820)])
def test_auto_falls_back_to_software_timing_only_where_the_device_cannot(daq, tmp_path, spec, code):
    daq.rig.reset(devices=[daq.DeviceSpec("Dev1", **spec)])
    b = backend()
    assert b.realtime_clock is False and b.timing_mode == "software"
    assert b.fallback_reason and (code is None or f"DAQmx status {code}" in b.fallback_reason)
    assert daq.rig.open_tasks() == []
    daq.rig.reset(devices=[daq.DeviceSpec("Dev1", **spec)])
    outcome = run_rig(tmp_path, duration=0.05)
    assert outcome.ok
    assert outcome.metrics["clock"] == "software" and outcome.metrics["backend"]["timing"] == "software"
    assert outcome.metrics["backend"]["fallback_reason"] == b.fallback_reason
    started = {name for name, what, _ in daq.rig.calls if what == "start"}
    assert started and not any(t.hwtsp for t in daq.rig.tasks.values() if t.name in started)
    assert daq.rig.all_safe(VENT)


@pytest.mark.parametrize("step", ["ai.commit_hwtsp", "ao.commit_hwtsp"])
def test_auto_does_not_fall_back_on_a_set_up_error_it_does_not_list(daq, step):
    """Only the listed statuses (the device cannot do hardware timing) fall back to software
    timing; any other set-up failure of the probe is an error naming its status."""
    daq.rig.reset(fail={step})
    with pytest.raises(PneumoError) as err:
        backend()
    message = str(err.value)
    assert "hardware-timed single point set-up failed" in message and "(DAQmx status -200999)" in message
    assert "\n" not in message and daq.rig.open_tasks() == []
    daq.rig.reset(fail={step})  # the same failure with software timing asked for: never probed, runs
    assert backend(("backend.nidaqmx.timing", "software")).timing_mode == "software"


def test_a_rate_too_fast_for_hwtsp_stops_with_its_status_code(daq):
    daq.rig.reset(devices=[daq.DeviceSpec("Dev1", max_hwtsp_rate=500.0)])
    with pytest.raises(PneumoError) as err:
        backend()
    message = str(err.value)
    assert "loop.rate 1000 Hz is too fast" in message and "(DAQmx status -201410)" in message and "\n" not in message


def test_other_driver_errors_in_set_up_stop_with_their_status_code(daq):
    daq.rig.reset(fail={"ai.start"})
    b = backend()
    with pytest.raises(PneumoError) as err:
        b.open()
    assert "cannot start" in str(err.value) and "(DAQmx status -200999)" in str(err.value)
    assert daq.rig.open_tasks() == []


def test_timing_hardware_on_a_device_that_refuses_it_is_one_line(daq):
    daq.rig.reset(devices=[daq.DeviceSpec("Dev1", odd_ai_channels=False)])
    with pytest.raises(PneumoError) as err:
        backend(("backend.nidaqmx.timing", "hardware"))
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("backend nidaqmx: device Dev1 refuses hardware-timed single point at 1000 Hz")
    assert "(DAQmx status -200820)" in message and "timing=software" in message
    assert daq.rig.open_tasks() == []


def test_timing_software_never_asks_for_hardware_timing(daq):
    b = backend(("backend.nidaqmx.timing", "software"))
    assert b.realtime_clock is False
    b.open()
    assert daq.rig.calls_of("cfg_samp_clk_timing") == []
    b.close()


# -- reads, writes, the safe state ----------------------------------------------------------------


def test_read_returns_the_sensor_volts_in_one_reused_sample(daq):
    b = backend()
    b.open()
    b.wait_for_sample_clock()
    raw = b.read()
    truth = daq.rig.plant.read()
    assert (raw.pa_V, raw.pb_V, raw.y_V) == (truth.pa_V, truth.pb_V, truth.y_V)
    assert type(raw.y_V) is float and raw.truth is None
    b.wait_for_sample_clock()
    assert b.read() is raw
    b.close()


@pytest.mark.parametrize("timing", ["hardware", "software"])
def test_commands_are_clamped_to_each_valves_range(daq, timing):
    b = backend(("backend.nidaqmx.timing", timing), ("valves.v2.max_voltage", "4 V"))
    b.open()
    hw = timing == "hardware"
    if hw:
        b.wait_for_sample_clock()
    b.write(ValveCommand(-1.0, 7.5, 2.5, math.nan))
    if hw:
        b.wait_for_sample_clock()  # an HWTSP sample reaches the terminals on the next edge
    assert daq.rig.valves() == (0.0, 4.0, 2.5, 0.0)
    assert [c["max"] for c in ao_task(daq.rig)[-1].channels] == [5.0, 4.0, 5.0, 5.0]
    b.close()
    assert daq.rig.valves() == (0.0, 4.0, 0.0, 5.0)  # vent, at each valve's max_voltage


def test_hold_safe_state_closes_every_valve(daq):
    b = backend(("loop.safe_state", "hold"))
    b.open()
    b.wait_for_sample_clock()
    b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    b.safe()
    b.close()
    assert daq.rig.valves() == (0.0, 0.0, 0.0, 0.0)


def test_safe_after_a_write_waits_for_the_next_sample_period(daq):
    b = backend()
    b.open()
    b.wait_for_sample_clock()
    b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    edge = daq.rig.edge
    b.safe()
    ao = ao_task(daq.rig)[-1]
    safe_write = [d for name, what, d in daq.rig.calls if name == ao.name and what == "write"][-1]
    assert safe_write["values"] == VENT and safe_write["edge"] == edge + 1
    assert b.close_errors == []
    b.close()
    assert daq.rig.all_safe(VENT) and b.close_errors == []


def test_close_puts_the_safe_sample_out_then_leaves_it_on_demand(daq):
    b = backend()
    b.open()
    b.wait_for_sample_clock()
    b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    mark = len(daq.rig.calls)
    b.close()
    tail = [what for _, what, _ in daq.rig.calls[mark:]]
    # the next period's safe write, the edge that outputs it, the stopped HWTSP task (idling at 0 V),
    # the safe state once more on demand, then both tasks released
    assert tail[:4] == ["wait_for_next_sample_clock", "write", "wait_for_next_sample_clock", "stop"]
    assert tail[-5:] == ["write", "stop", "close", "stop", "close"]
    assert daq.rig.all_safe(VENT) and daq.rig.open_tasks() == []
    assert daq.rig.writes[-2:] == [(0.0, 0.0, 0.0, 0.0), VENT]
    n = len(daq.rig.calls)
    b.close()  # a second close does nothing
    assert len(daq.rig.calls) == n


def test_a_failing_hardware_timed_write_still_gets_the_safe_state_out(daq):
    daq.rig.reset(fail_after={"ao.write": 3})
    b = backend()
    b.open()
    for _ in range(2):
        b.wait_for_sample_clock()
        b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    b.wait_for_sample_clock()
    with pytest.raises(PneumoError, match="DAQmx status -200999"):
        b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    b.safe()
    assert daq.rig.all_safe(VENT)  # stopped, then written on demand
    assert any("hardware-timed safe write" in e for e in b.close_errors)
    with pytest.warns(RuntimeWarning, match="hardware-timed safe write"):
        b.close()
    assert daq.rig.all_safe(VENT) and daq.rig.open_tasks() == []


def test_idle_behaviour_is_left_alone_where_the_device_lacks_it(daq, tmp_path):
    daq.rig.reset(devices=[daq.DeviceSpec("Dev1", idle_behavior=False)])
    outcome = run_rig(tmp_path, duration=0.05)
    assert outcome.ok and outcome.metrics["backend"]["idle_behavior"] == "not supported by the device"
    assert daq.rig.all_safe(VENT)


def test_close_goes_on_when_a_step_fails(daq):
    daq.rig.reset(fail={"ai.stop", "ai.close"})
    b = backend()
    b.open()
    with pytest.warns(RuntimeWarning, match="input task stop"):
        b.close()
    assert daq.rig.all_safe(VENT)
    assert daq.rig.open_tasks() == []
    assert [e.split(":")[0] for e in b.close_errors] == ["input task stop", "input task close"]


# -- whole runs: every kind of stop ends in the safe state ------------------------------------


class Raises:
    """Wraps a controller: raises ``exc`` at tick ``at``."""

    def __init__(self, inner, at, exc):
        self.inner, self.at, self.exc, self.k = inner, at, exc, 0

    def reset(self):
        self.inner.reset()

    def step(self, t, ref, est):
        self.k += 1
        if self.k > self.at:
            raise self.exc
        return self.inner.step(t, ref, est)


@pytest.mark.parametrize("timing", ["hardware", "software"])
def test_a_normal_run_keeps_every_rule_and_ends_safe(daq, tmp_path, timing):
    outcome = run_rig(tmp_path, ("backend.nidaqmx.timing", timing), duration=0.5)
    result = outcome.result
    # software timing is paced by this machine's clock: under load it may miss ticks (counted)
    assert outcome.ok and result.ticks + result.missed_ticks == 500
    m = outcome.metrics
    assert m["clock"] == timing and m["backend"]["timing"] == timing
    log = read_csv(tmp_path / "run" / "log.csv")
    assert len(log["t"]) == result.ticks and np.all(np.isnan(log["y_true"]))  # hardware knows no true state
    assert len(daq.rig.writes) >= result.ticks  # every tick's command reached the terminals
    assert daq.rig.all_safe(VENT) and daq.rig.open_tasks() == []
    if timing == "hardware":
        # (software timing moves the stand-in's plant only on the ticks that ran: a loaded machine
        # may run too few of them to move it, so movement is checked on the board's clock only)
        assert abs(daq.rig.plant.plant.y - daq.rig.initial[0]) > 1e-4
        assert_hwtsp_order(daq.rig)
        assert result.ticks == 500 and m["missed_ticks"] == 0 and daq.rig.edge >= 500


# Faults come early: a software-timed run on a loaded machine may execute few of its 300 ticks.
STOPS = {
    "controller exception": dict(controller=lambda c: Raises(c, 12, ZeroDivisionError("gain / 0"))),
    "Ctrl-C": dict(controller=lambda c: Raises(c, 12, KeyboardInterrupt())),
    "driver read error": dict(bench={"fail_after": {"ai.read": 10}}),
    "hardware write error": dict(bench={"fail_after": {"ao.write": 10}}),
    "LVDT pinned at the rail": dict(bench={"pinned": {"Dev1/ai2": 10.0}}),
}


@pytest.mark.parametrize("timing", ["hardware", "software"])
@pytest.mark.parametrize("stop", list(STOPS))
def test_every_kind_of_stop_reaches_the_safe_state(daq, tmp_path, stop, timing):
    case = STOPS[stop]
    bench = dict(case.get("bench", {}))
    if timing == "software" and "fail_after" in bench and "ao.write" in bench["fail_after"]:
        bench = {"fail_after": {"ao.write_on_demand": 10}}
    daq.rig.reset(**bench)
    outcome = run_rig(tmp_path, ("backend.nidaqmx.timing", timing), duration=0.3, controller=case.get("controller"))
    result = outcome.result
    assert result.stop_reason is not None and result.safe_at_tick == result.ticks
    if stop != "hardware write error" or timing == "hardware":
        assert daq.rig.all_safe(VENT), daq.rig.valves()
    assert daq.rig.open_tasks() == []
    assert len(read_csv(tmp_path / "run" / "log.csv")["t"]) == result.ticks
    if stop == "LVDT pinned at the rail":
        assert "sensor fault" in result.stop_reason and result.ticks <= 5


def test_missed_sample_clocks_are_counted_logged_and_skipped(daq, tmp_path):
    daq.rig.reset(late={51: 3, 121: 1})
    outcome = run_rig(tmp_path, ("loop.missed_ticks.max_rate", 0.05), duration=0.2)
    m = outcome.metrics
    assert outcome.ok and m["missed_ticks"] == 4 and m["longest_missed_run"] == 3
    assert m["worst_lateness_us"] == pytest.approx(3000.0)
    assert outcome.result.ticks == 196
    log = read_csv(tmp_path / "run" / "log.csv")
    gaps = np.round(np.diff(log["t"]) * 1e3).astype(int)
    assert sorted(gaps[gaps != 1]) == [2, 4]  # the loop resumed on the driver's clock, no drift
    assert_hwtsp_order(daq.rig)
    assert daq.rig.all_safe(VENT)


def test_missed_ticks_over_the_limit_abort_under_the_abort_policy(daq, tmp_path):
    daq.rig.reset(late={31: 60})
    outcome = run_rig(tmp_path, ("loop.missed_ticks.policy", "abort"), ("loop.missed_ticks.max_consecutive", 20),
                      duration=0.3)
    result = outcome.result
    assert result.stop_reason.startswith("60 consecutive missed ticks") and result.realtime_limit == result.stop_reason
    assert result.ticks == 30 and daq.rig.all_safe(VENT)


def test_missed_ticks_over_the_limit_under_warn_finish_but_are_flagged(daq, tmp_path):
    daq.rig.reset(late={31: 10})
    outcome = run_rig(tmp_path, ("loop.missed_ticks.max_rate", 0.01), duration=0.3)
    assert outcome.ok and outcome.result.realtime_limit.startswith("missed 10 of 300 ticks")
    assert outcome.metrics["realtime_limit"] == outcome.result.realtime_limit


# -- the real package, through create_autospec ------------------------------------------------

needs_real = pytest.mark.skipif(not REAL_NIDAQMX, reason="the real nidaqmx package is not installed")


class RealPackageDouble:
    """Stand-ins for the real package's classes, made with ``create_autospec`` (so a call the real
    API does not have, or a wrong argument, fails), every call delegated to a bench that raises the
    real ``nidaqmx.errors.DaqError`` with the driver's codes."""

    def __init__(self, monkeypatch, patch_device=True, patch_lib=True, **bench_options):
        from unittest import mock

        import nidaqmx
        import nidaqmx._lib
        import nidaqmx.errors
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers
        import nidaqmx.system
        from nidaqmx.constants import AcquisitionType, AOIdleOutputBehavior, ProductCategory
        from nidaqmx.task import InStream, OutStream, Timing
        from nidaqmx.task.channels import AOChannel
        from nidaqmx.task.collections import AIChannelCollection, AOChannelCollection

        assert not getattr(nidaqmx, "FAKE", False)
        monkeypatch.syspath_prepend(str(FAKE))  # for daqmx_bench only: the real nidaqmx stays imported
        from daqmx_bench import ZERO_VOLTS, Bench

        self.bench = bench = Bench(nidaqmx.errors.DaqError, **bench_options)
        RealTask, RealDevice = nidaqmx.Task, nidaqmx.system.Device
        RealReader = nidaqmx.stream_readers.AnalogMultiChannelReader
        RealWriter = nidaqmx.stream_writers.AnalogMultiChannelWriter

        def task_factory(new_task_name="", *, grpc_options=None):
            task = mock.create_autospec(RealTask, instance=True, spec_set=True)
            tid = bench.create_task(new_task_name)
            task._handle = tid
            timing = mock.create_autospec(Timing, instance=True, spec_set=True)
            timing.cfg_samp_clk_timing.side_effect = (
                lambda rate, source="", active_edge=None, sample_mode=AcquisitionType.FINITE, samps_per_chan=1000:
                bench.cfg_samp_clk_timing(tid, rate, source, sample_mode == AcquisitionType.HW_TIMED_SINGLE_POINT))
            ai = mock.create_autospec(AIChannelCollection, instance=True, spec_set=True)
            ai.add_ai_voltage_chan.side_effect = (
                lambda physical_channel, name_to_assign_to_channel="", terminal_config=None, min_val=-5.0, max_val=5.0,
                units=None, custom_scale_name="":
                bench.add_channel(tid, "ai", physical_channel, min_val, max_val, terminal_config=terminal_config))
            ao = mock.create_autospec(AOChannelCollection, instance=True, spec_set=True)
            ao.add_ao_voltage_chan.side_effect = (
                lambda physical_channel, name_to_assign_to_channel="", min_val=-10.0, max_val=10.0, units=None,
                custom_scale_name="": bench.add_channel(tid, "ao", physical_channel, min_val, max_val))
            channel = mock.create_autospec(AOChannel, instance=True)
            type(channel).ao_idle_output_behavior = mock.PropertyMock(side_effect=lambda *value: bench.set_idle_behavior(
                tid, ZERO_VOLTS if value and value[0] == AOIdleOutputBehavior.ZERO_VOLTS else "other"))
            type(ao).all = mock.PropertyMock(return_value=channel)
            in_stream = mock.create_autospec(InStream, instance=True)
            type(in_stream).total_samp_per_chan_acquired = mock.PropertyMock(side_effect=bench.acquired)
            out_stream = mock.create_autospec(OutStream, instance=True)
            in_stream._task = out_stream._task = task
            for name, value in (("timing", timing), ("ai_channels", ai), ("ao_channels", ao),
                                ("in_stream", in_stream), ("out_stream", out_stream)):
                setattr(type(task), name, mock.PropertyMock(return_value=value))
            task.control.side_effect = lambda action: bench.commit(tid)
            task.start.side_effect = lambda: bench.start(tid)
            task.stop.side_effect = lambda: bench.stop(tid)
            task.close.side_effect = lambda: bench.close(tid)
            return task

        def reader_factory(task_in_stream):
            reader = mock.create_autospec(RealReader, instance=True, spec_set=True)
            tid = task_in_stream._task._handle

            def read_one_sample(data, timeout=10):
                assert isinstance(data, np.ndarray) and data.dtype == np.float64 and data.ndim == 1
                data[:] = bench.read(tid, timeout)

            reader.read_one_sample.side_effect = read_one_sample
            return reader

        def writer_factory(task_out_stream, auto_start=None):
            writer = mock.create_autospec(RealWriter, instance=True, spec_set=True)
            tid = task_out_stream._task._handle
            start = True if auto_start is None else auto_start

            def write_one_sample(data, timeout=10):
                assert isinstance(data, np.ndarray) and data.dtype == np.float64 and data.ndim == 1
                return bench.write(tid, data.tolist(), start, timeout)

            writer.write_one_sample.side_effect = write_one_sample
            return writer

        from nidaqmx.system._collections.physical_channel_collection import (
            AIPhysicalChannelCollection as AIPhysical,
            AOPhysicalChannelCollection as AOPhysical,
        )

        def physical_channels(cls, names):
            collection = mock.create_autospec(cls, instance=True)
            type(collection).channel_names = mock.PropertyMock(return_value=list(names))
            return collection

        def device_factory(name):
            device = mock.create_autospec(RealDevice, instance=True, spec_set=True)
            spec = bench.device(name)
            kind = type(device)
            kind.name = mock.PropertyMock(return_value=name)
            kind.product_category = mock.PropertyMock(return_value=ProductCategory[spec.product_category])
            chassis = mock.create_autospec(RealDevice, instance=True)
            type(chassis).name = mock.PropertyMock(return_value=spec.chassis)
            kind.compact_daq_chassis_device = mock.PropertyMock(return_value=chassis)
            kind.ai_physical_chans = mock.PropertyMock(return_value=physical_channels(AIPhysical, spec.ai_channels))
            kind.ao_physical_chans = mock.PropertyMock(return_value=physical_channels(AOPhysical, spec.ao_channels))
            modes = [AcquisitionType.FINITE, AcquisitionType.CONTINUOUS] + ([AcquisitionType.HW_TIMED_SINGLE_POINT] if spec.hwtsp else [])
            kind.ai_samp_modes = kind.ao_samp_modes = mock.PropertyMock(return_value=modes)
            return device

        class Library:
            """The two DAQmx C functions, with their C signatures; status codes returned as C does."""

            def DAQmxWaitForNextSampleClock(self, task_handle, timeout, is_late):
                try:
                    status, late = bench.wait_for_next_sample_clock(task_handle, timeout.value)
                except nidaqmx.errors.DaqError as exc:
                    return exc.error_code
                is_late._obj.value = int(late)
                return status

            def DAQmxSetRealTimeConvLateErrorsToWarnings(self, task_handle, data):
                bench.set_late_errors_to_warnings(task_handle, bool(data.value))
                return 0

        importer = mock.create_autospec(nidaqmx._lib.DaqLibImporter, instance=True)
        type(importer).windll = mock.PropertyMock(return_value=Library())
        monkeypatch.setattr(nidaqmx, "Task", mock.Mock(side_effect=task_factory))
        monkeypatch.setattr(nidaqmx.stream_readers, "AnalogMultiChannelReader", mock.Mock(side_effect=reader_factory))
        monkeypatch.setattr(nidaqmx.stream_writers, "AnalogMultiChannelWriter", mock.Mock(side_effect=writer_factory))
        if patch_device:
            monkeypatch.setattr(nidaqmx.system, "Device", mock.Mock(side_effect=device_factory))
        if patch_lib:
            monkeypatch.setattr(nidaqmx._lib, "lib_importer", importer)


@pytest.fixture
def real(monkeypatch):
    """The real nidaqmx package (the stand-in kept off the path), its classes replaced by autospecs."""
    _forget_nidaqmx_in(monkeypatch)
    if not REAL_NIDAQMX:
        pytest.skip("the real nidaqmx package is not installed")

    def make(**bench_options):
        return RealPackageDouble(monkeypatch, **bench_options)

    yield make
    _forget_nidaqmx()


@needs_real
def test_real_package_without_its_driver_names_the_remedy(monkeypatch):
    """No double at all: the real package on a machine without NI-DAQmx."""
    _forget_nidaqmx_in(monkeypatch)
    import nidaqmx._lib

    try:
        nidaqmx._lib.lib_importer.windll  # noqa: B018 - the attribute access itself loads the driver (or raises)
    except nidaqmx.errors.DaqNotFoundError:
        pass
    else:
        pytest.skip("an NI-DAQmx driver is installed here")
    with pytest.raises(PneumoError) as err:
        backend()
    assert str(err.value).endswith("install it with: python -m nidaqmx installdriver")
    _forget_nidaqmx()


@needs_real
@pytest.mark.parametrize("timing", ["hardware", "software"])
def test_real_package_a_run_keeps_nis_rules_and_ends_safe(real, tmp_path, timing):
    double = real()
    outcome = run_rig(tmp_path, ("backend.nidaqmx.timing", timing), duration=0.2)
    assert outcome.ok and outcome.result.ticks + outcome.result.missed_ticks == 200
    assert outcome.metrics["backend"]["timing"] == timing
    assert double.bench.all_safe(VENT) and double.bench.open_tasks() == []
    # per tick: one read and one write through the stream reader/writer (plus the clock wait),
    # no other driver traffic
    whats = [what for _, what, _ in double.bench.calls]
    first_read = whats.index("read")
    last_read = len(whats) - 1 - whats[::-1].index("read")
    assert set(whats[first_read:last_read]) <= {"read", "write", "wait_for_next_sample_clock"}
    assert whats.count("read") == outcome.result.ticks
    if timing == "hardware":
        assert_hwtsp_order(double.bench)
        assert outcome.result.ticks == 200 and outcome.metrics["backend"]["idle_behavior"] == "zero volts"


@needs_real
@pytest.mark.parametrize("bench,reason", [
    ({"fail_after": {"ai.read": 40}}, "backend read failed"),
    ({"fail_after": {"ao.write": 40}}, "backend write failed"),
    ({"pinned": {"Dev1/ai1": -10.0}}, "sensor fault"),
    ({"late": {41: 80}}, "80 consecutive missed ticks"),
])
def test_real_package_faults_end_in_the_safe_state(real, tmp_path, bench, reason):
    double = real(**bench)
    outcome = run_rig(tmp_path, ("loop.missed_ticks.policy", "abort"), duration=0.3)
    assert outcome.result.stop_reason.startswith(reason) or reason in outcome.result.stop_reason
    assert double.bench.all_safe(VENT), double.bench.valves()
    assert double.bench.open_tasks() == []
    assert "DAQmx status" in outcome.result.stop_reason or "fault" in reason or "missed" in reason


@needs_real
def test_real_package_missed_clocks_come_from_is_late_and_the_acquired_count(real, tmp_path):
    double = real(late={21: 2})
    outcome = run_rig(tmp_path, ("loop.missed_ticks.max_rate", 0.05), duration=0.1)
    assert outcome.ok and outcome.metrics["missed_ticks"] == 2 and outcome.result.ticks == 98
    assert double.bench.tasks[0].late_to_warnings is False  # the probe's task; the run's input task:
    assert any(t.late_to_warnings for t in double.bench.tasks.values() if t.kind == "ai")


# -- through the CLI ----------------------------------------------------------------------------

CLI_ENV = {"COLUMNS": "120", "TERM": "dumb", "NO_COLOR": "1", "PYTHONIOENCODING": "utf-8"}


def stand_in_command(tmp_path, bench: dict, duration: float = 0.3, *args):
    """`pneumo run` for a subprocess that imports the stand-in, its bench set up from the
    environment; the bench reports its final state to ``tmp_path / "bench.json"``."""
    import json
    import os

    env = {**os.environ, **CLI_ENV, "PNEUMO_FAKE_DAQ": json.dumps(bench),
           "PNEUMO_FAKE_DAQ_REPORT": str(tmp_path / "bench.json"),
           "PYTHONPATH": os.pathsep.join([str(FAKE), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "cli"
    command = [sys.executable, "-m", "pneumo_cli", "run", "--backend", "nidaqmx", "--ctrl", "open-loop", "--duration",
               str(duration), "--out", str(out), "--no-plots", "--set", "loop.realtime.enabled=false",
               "--set", "sensors.mode=observer", "--set", "loop.missed_ticks.policy=warn",
               "--set", "loop.missed_ticks.max_gap=1 s", *args]
    if "--summary" in command:
        command.remove("--summary")
    else:
        command.append("--json")
    return command, env, out


def pneumo_run_with_stand_in(tmp_path, bench: dict, *args):
    import subprocess

    command, env, out = stand_in_command(tmp_path, bench, 0.3, *args)
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=120), out


def bench_report(tmp_path) -> dict:
    import json

    report = json.loads((tmp_path / "bench.json").read_text())
    writes = [(name, d["edge"]) for name, what, d in report["calls"] if what == "write"]
    assert len(writes) == len(set(writes)), "two writes of one task in one sample clock period"
    return report


@pytest.mark.parametrize("bench,code,says", [
    ({}, 0, None),
    ({"fail_after": {"ai.read": 50}}, 3, "backend read failed"),
    ({"late": {"101": 30}}, 4, "missed 30 of 300 ticks"),
])
def test_pneumo_run_exit_codes_with_the_stand_in(tmp_path, bench, code, says):
    import json

    proc, out = pneumo_run_with_stand_in(tmp_path, bench)
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["clock"] == "hardware" and metrics["backend"]["timing"] == "hardware"
    if says is None:
        assert metrics["ticks"] == 300 and not [line for line in proc.stderr.splitlines() if not line.startswith("warning:")]
    else:
        errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and says in errors[0]
    report = bench_report(tmp_path)
    assert tuple(report["valves"]) == VENT and report["open_tasks"] == 0


@pytest.mark.parametrize("sig,code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_during_a_paced_hardware_run_ends_in_the_safe_state(tmp_path, sig, code):
    """The stand-in's sample clock runs in wall time here, so the run lasts as long as it says."""
    import json
    import signal as signals
    import subprocess
    import time

    command, env, out = stand_in_command(tmp_path, {"pace": True}, 20.0)
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    log = out / "log.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (log.is_file() and len(read_csv(log)["t"]) > 300):
        time.sleep(0.05)
    proc.send_signal(getattr(signals, sig))
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["clock"] == "hardware" and metrics["safe_state"]["tick"] == metrics["ticks"] > 300
    assert len(read_csv(log)["t"]) == metrics["ticks"]
    report = bench_report(tmp_path)
    assert tuple(report["valves"]) == VENT and report["open_tasks"] == 0


def test_pneumo_sim_with_a_hardware_backend_is_refused_in_one_line(tmp_path):
    import os
    import subprocess

    proc = subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", "--backend", "nidaqmx", "--duration", "0.1",
                           "--out", str(tmp_path / "sim"), "--no-plots"],
                          capture_output=True, text=True, env={**os.environ, **CLI_ENV}, timeout=120)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "drives hardware" in lines[0] and "pneumo run --backend nidaqmx" in lines[0]
    assert not (tmp_path / "sim").exists()


@needs_real
@pytest.mark.parametrize("timing", ["hardware", "software"])
def test_real_package_through_the_cli(real, tmp_path, timing):
    import json

    from typer.testing import CliRunner

    from pneumo_cli.cli.app import app

    double = real(fail_after={"ai.read": 15})
    out = tmp_path / "cli"
    result = CliRunner().invoke(app, [
        "run", "--backend", "nidaqmx", "--ctrl", "open-loop", "--duration", "0.3", "--out", str(out), "--no-plots",
        "--json", "--set", "loop.realtime.enabled=false", "--set", "sensors.mode=observer",
        "--set", "loop.missed_ticks.policy=warn", "--set", f"backend.nidaqmx.timing={timing}"])
    assert result.exit_code == 3, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["backend"]["timing"] == timing and "DAQmx status -200999" in metrics["stop_reason"]
    assert double.bench.all_safe(VENT) and double.bench.open_tasks() == []
    if timing == "hardware":
        assert_hwtsp_order(double.bench)


def test_the_summary_says_which_timing_ran_and_why(tmp_path):
    proc, out = pneumo_run_with_stand_in(tmp_path, {"devices": [{"name": "Dev1", "odd_ai_channels": False}]}, "--summary")
    assert proc.returncode in (0, 4), proc.stderr  # software timing on a loaded machine may miss ticks (exit 4)
    cells = [line.split("│")[2].strip() for line in proc.stdout.splitlines() if line.count("│") == 3]
    text = " ".join(cells) + " " + proc.stdout  # a long cell wraps over rows of the table
    assert "software clock (board: software, fell back: the device refuses hardware-timed single point" in " ".join(text.split())
    assert "missed (a period or more late)" in text


@pytest.mark.parametrize("timing", ["hardware", "software"])
def test_without_the_real_time_c_functions_the_acquired_count_finds_missed_clocks(daq, tmp_path, timing):
    daq.rig.reset(wfnsc=False, late={51: 3})
    outcome = run_rig(tmp_path, ("backend.nidaqmx.timing", timing), ("loop.missed_ticks.max_rate", 0.05), duration=0.2)
    assert outcome.ok
    if timing == "hardware":
        m = outcome.metrics
        assert m["backend"]["missed_clock_detection"] == "acquired count before each read"
        assert m["missed_ticks"] == 3 and outcome.result.ticks == 197
        assert daq.rig.calls_of("wait_for_next_sample_clock") == []
        assert_hwtsp_order(daq.rig)
    assert daq.rig.all_safe(VENT) and daq.rig.open_tasks() == []


@needs_real
@pytest.mark.parametrize("timing", ["hardware", "software"])
def test_real_package_with_only_the_task_and_streams_doubled(real, tmp_path, timing):
    """The device API and the C library left as they are on a machine without the driver: the
    backend skips the device checks and paces hardware timing by the blocking read."""
    double = real(patch_device=False, patch_lib=False, late={41: 2})
    outcome = run_rig(tmp_path, ("backend.nidaqmx.timing", timing), ("loop.missed_ticks.max_rate", 0.05), duration=0.2)
    assert outcome.ok and outcome.metrics["backend"]["device_checks"] == "unavailable"
    if timing == "hardware":
        assert outcome.metrics["missed_ticks"] == 2 and outcome.result.ticks == 198
        assert_hwtsp_order(double.bench)
    assert double.bench.all_safe(VENT) and double.bench.open_tasks() == []
