"""The NI-DAQmx backend against a stand-in ``nidaqmx`` (tests/fake_nidaqmx) wired to the simulator."""

from __future__ import annotations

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


def _forget_nidaqmx() -> None:
    for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.")]:
        del sys.modules[name]


def _forget_nidaqmx_in(monkeypatch) -> None:
    for name in [n for n in sys.modules if n == "nidaqmx" or n.startswith("nidaqmx.")]:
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


def channel_calls(rig, kind):
    return [(d["physical_channel"], d["min_val"], d["max_val"], d.get("terminal_config")) for _, what, d in rig.calls
            if what == f"add_{kind}_voltage_chan"]


def task_calls(rig, task):
    return [what for name, what, _ in rig.calls if name == task.name]


# -- the channel map --------------------------------------------------------------------------


def test_default_channel_map_three_inputs_four_outputs(daq):
    b = backend()
    b.open()
    ai, ao = daq.rig.open_tasks()
    assert ai.channel_names == ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2"]
    assert ao.channel_names == ["Dev1/ao0", "Dev1/ao1", "Dev1/ao2", "Dev1/ao3"]
    assert [(c["min"], c["max"], c["terminal_config"]) for c in ai.channels] == [(-10.0, 10.0, daq.TerminalConfiguration.DEFAULT)] * 3
    assert [(c["min"], c["max"]) for c in ao.channels] == [(0.0, 5.0)] * 4
    assert b.channel_map == {
        "pressure_a": "Dev1/ai0", "pressure_b": "Dev1/ai1", "position": "Dev1/ai2",
        "v1": "Dev1/ao0", "v2": "Dev1/ao1", "v3": "Dev1/ao2", "v4": "Dev1/ao3",
    }
    b.close()


def test_channel_map_follows_the_profile(daq):
    daq.rig.reset(devices=("Dev1", "Dev2"))
    b = backend(
        ("backend.nidaqmx.device", "Dev2"),
        ("backend.nidaqmx.pressure_b", "ai5"),
        ("backend.nidaqmx.position", "Dev1/ai7"),  # a full name is taken as given
        ("backend.nidaqmx.v4", "ao7"),
        ("backend.nidaqmx.input_range", "5 V"),
        ("backend.nidaqmx.terminal", "diff"),
    )
    b.open()
    ai, ao = daq.rig.open_tasks()
    diff = daq.TerminalConfiguration.DIFF
    assert [(c["physical"], c["min"], c["max"], c["terminal_config"]) for c in ai.channels] == [
        ("Dev2/ai0", -5.0, 5.0, diff), ("Dev2/ai5", -5.0, 5.0, diff), ("Dev1/ai7", -5.0, 5.0, diff),
    ]
    assert ao.channel_names == ["Dev2/ao0", "Dev2/ao1", "Dev2/ao2", "Dev2/ao7"]
    # the outputs follow the inputs' sample clock, on the inputs' device
    ao_timing = [d for name, what, d in daq.rig.calls if name == ao.name and what == "cfg_samp_clk_timing"]
    assert ao_timing[-1]["source"] == "/Dev2/ai/SampleClock"
    b.close()


def test_bad_settings_name_the_key(daq):
    with pytest.raises(PneumoError, match=r"backend\.nidaqmx\.timing"):
        backend(("backend.nidaqmx.timing", "fast"))
    with pytest.raises(PneumoError, match=r"backend\.nidaqmx\.input_range"):
        backend(("backend.nidaqmx.input_range", "-1 V"))


# -- timing -----------------------------------------------------------------------------------


def test_hardware_timed_single_point_at_the_loop_rate_when_supported(daq):
    b = backend()
    assert b.realtime_clock is True and b.timing_mode == "hardware"
    assert type(b).realtime_clock is False  # the class default; the instance knows after set-up
    assert daq.rig.open_tasks() == []  # the set-up probe released the device again
    b.open()
    ai, ao = daq.rig.open_tasks()
    single_point = daq.AcquisitionType.HW_TIMED_SINGLE_POINT
    assert ai.timing.samp_quant_samp_mode is single_point and ai.timing.samp_clk_rate == 1000.0
    assert ai.timing.samp_clk_src == ""
    assert ao.timing.samp_quant_samp_mode is single_point and ao.timing.samp_clk_rate == 1000.0
    assert ao.timing.samp_clk_src == "/Dev1/ai/SampleClock"
    # the first (safe) sample is written before the output task starts, the output task is armed
    # before the input task starts the clock
    assert task_calls(daq.rig, ao)[-2:] == ["write", "start"]
    first_write = [d for name, what, d in daq.rig.calls if name == ao.name and what == "write"][0]
    assert first_write["auto_start"] is False and first_write["running"] is False
    starts = [name for name, what, _ in daq.rig.calls if what == "start"]
    assert starts[-2:] == [ao.name, ai.name]
    b.close()


def test_loop_rate_comes_from_the_profile(daq):
    b = backend(("loop.rate", "500 Hz"))
    b.open()
    ai, ao = daq.rig.open_tasks()
    assert ai.timing.samp_clk_rate == 500.0 and ao.timing.samp_clk_rate == 500.0
    b.close()


@pytest.mark.parametrize("refused_at", ["cfg", "commit"])
def test_software_timing_fallback_when_the_device_refuses(daq, refused_at):
    daq.rig.reset(refuse_hw_timing=refused_at)
    b = backend()
    assert b.realtime_clock is False and b.timing_mode == "software"
    assert daq.rig.open_tasks() == []
    n_before = len(daq.rig.calls)
    b.open()
    ai, ao = daq.rig.open_tasks()
    assert ai.timing.samp_quant_samp_mode is None and ao.timing.samp_quant_samp_mode is None  # on demand
    assert all(what != "cfg_samp_clk_timing" for _, what, _ in daq.rig.calls[n_before:])
    b.write(ValveCommand(1.0, 2.0, 3.0, 4.0))
    assert daq.rig.writes[-1] == (1.0, 2.0, 3.0, 4.0)
    b.close()


def test_timing_hardware_on_a_device_that_refuses_it_is_one_line(daq):
    daq.rig.reset(refuse_hw_timing="cfg")
    with pytest.raises(PneumoError) as err:
        backend(("backend.nidaqmx.timing", "hardware"))
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("backend nidaqmx: device Dev1 refuses hardware-timed single point at 1000 Hz")
    assert "Requested value is not a supported value" in message
    assert daq.rig.open_tasks() == []


def test_timing_software_never_asks_for_hardware_timing(daq):
    b = backend(("backend.nidaqmx.timing", "software"))
    assert b.realtime_clock is False
    b.open()
    assert daq.rig.calls_of("cfg_samp_clk_timing") == []
    b.close()


# -- missing pieces -----------------------------------------------------------------------------


def test_missing_device_is_one_line_naming_the_device(daq):
    daq.rig.reset(devices=("Dev3",))
    with pytest.raises(PneumoError) as err:
        backend()
    assert str(err.value) == "backend nidaqmx: device Dev1: Device identifier is invalid."
    assert daq.rig.open_tasks() == []


def test_missing_driver_is_one_line(daq):
    daq.rig.reset(driver=False)
    with pytest.raises(PneumoError) as err:
        backend()
    assert str(err.value).startswith("backend nidaqmx: device Dev1: Could not find an installation of NI-DAQmx")
    assert "\n" not in str(err.value)


def test_missing_device_fails_before_the_run_folder_exists(daq, tmp_path):
    daq.rig.reset(devices=())
    request = RunRequest(profile="3sd-t", ctrl="open-loop", backend="nidaqmx", duration=0.1, plots=False,
                         out=tmp_path / "run")
    with pytest.raises(PneumoError, match="device Dev1"):
        prepare(request)
    assert not (tmp_path / "run").exists()


def test_missing_package_is_one_line(monkeypatch):
    _forget_nidaqmx_in(monkeypatch)
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # `import nidaqmx` now raises ImportError
    with pytest.raises(PneumoError) as err:
        backend()
    assert str(err.value) == "backend nidaqmx: the nidaqmx package is not installed; pip install 'pneumo[nidaqmx]'"


def test_ideal_sensors_are_refused_on_hardware(daq):
    with pytest.raises(PneumoError, match="ideal"):
        prepare(RunRequest(profile="3sd-t", ctrl="open-loop", backend="nidaqmx", duration=0.1, sensors="ideal", plots=False))


# -- reads, writes, the safe state ----------------------------------------------------------------


def test_read_returns_the_sensor_volts_in_one_reused_sample(daq):
    b = backend()
    b.open()
    raw = b.read()
    truth = daq.rig.plant.read()
    assert (raw.pa_V, raw.pb_V, raw.y_V) == (truth.pa_V, truth.pb_V, truth.y_V)
    assert raw.truth is None
    assert b.read() is raw
    b.close()


@pytest.mark.parametrize("timing", ["hardware", "software"])
def test_commands_are_clamped_to_0_5_volts(daq, timing):
    if timing == "software":
        daq.rig.reset(refuse_hw_timing="cfg")
    b = backend()
    b.open()
    b.write(ValveCommand(-1.0, 7.5, 2.5, math.nan))
    assert daq.rig.writes[-1] == (0.0, 5.0, 2.5, 0.0)
    b.write(ValveCommand(5.0, 0.0, -math.inf, math.inf))
    assert daq.rig.writes[-1] == (5.0, 0.0, 0.0, 5.0)
    b.close()


def test_each_write_advances_the_plant_one_period(daq):
    b = backend()
    b.open()
    n = len(daq.rig.writes)
    for _ in range(3):
        b.write(ValveCommand(5.0, 0.0, 0.0, 5.0))
    assert len(daq.rig.writes) == n + 3
    assert daq.rig.plant.plant.pa > daq.rig.start[1]  # chamber A charging
    b.close()


def test_safe_writes_the_vent_state(daq):
    b = backend()
    b.open()
    b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    b.safe()
    assert daq.rig.writes[-1] == (0.0, 5.0, 0.0, 5.0)
    b.close()


def test_close_writes_the_safe_state_then_stops_and_closes_both_tasks(daq):
    b = backend()
    b.open()
    ai, ao = daq.rig.open_tasks()
    b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    mark = len(daq.rig.calls)
    b.close()
    assert daq.rig.writes[-1] == (0.0, 5.0, 0.0, 5.0)
    tail = [(name, what) for name, what, _ in daq.rig.calls[mark:]]
    assert tail == [
        (ao.name, "write"),
        (ai.name, "read"),  # hardware timing: wait for the edge that puts the safe sample out
        (ao.name, "stop"), (ao.name, "close"),
        (ai.name, "stop"), (ai.name, "close"),
    ]
    assert daq.rig.open_tasks() == []
    b.close()  # a second close does nothing
    assert len(daq.rig.calls) == mark + len(tail)


def test_hold_safe_state_closes_every_valve(daq):
    b = backend(("loop.safe_state", "hold"))
    b.open()
    b.write(ValveCommand(3.0, 3.0, 3.0, 3.0))
    b.safe()
    assert daq.rig.writes[-1] == (0.0, 0.0, 0.0, 0.0)
    b.close()
    assert daq.rig.writes[-1] == (0.0, 0.0, 0.0, 0.0)


def test_close_goes_on_when_a_step_fails(daq):
    daq.rig.reset(fail={"ao.stop", "ai.close"})
    b = backend()
    b.open()
    with pytest.warns(RuntimeWarning, match="output task stop"):
        b.close()
    assert daq.rig.writes[-1] == (0.0, 5.0, 0.0, 5.0)
    assert daq.rig.open_tasks() == []
    assert [e.split(":")[0] for e in b.close_errors] == ["output task stop", "input task close"]


def test_a_failed_start_releases_the_tasks(daq):
    b = backend()
    daq.rig.fail = {"ai.start"}
    with pytest.raises(PneumoError, match="cannot start"):
        b.open()
    assert daq.rig.open_tasks() == []


# -- the whole loop ---------------------------------------------------------------------------


def test_closed_loop_run_through_the_executor(daq, tmp_path):
    request = RunRequest(profile="3sd-t", ctrl="open-loop", backend="nidaqmx", duration=0.5, plots=False,
                         out=tmp_path / "run", set=[("sensors.mode", "observer")])
    prepared = prepare(request)
    assert prepared.backend.realtime_clock is True
    outcome = execute(prepared, request.out, realtime=False, plots=False)
    assert outcome.result.stop_reason is None
    assert outcome.result.ticks == 500
    log = read_csv(tmp_path / "run" / "log.csv")
    assert len(log["t"]) == 500
    assert np.all(np.isnan(log["y_true"]))  # hardware knows no true state
    # the estimates are the stand-in plant's, read through its sensors
    assert log["y"].max() - log["y"].min() > 1e-3
    assert abs(daq.rig.plant.plant.y - daq.rig.start[0]) > 1e-3
    # every command reached the outputs, framed by the safe state at open and at close
    writes = np.array(daq.rig.writes)
    assert len(writes) == 1 + 500 + 1
    assert tuple(writes[0]) == (0.0, 5.0, 0.0, 5.0) and tuple(writes[-1]) == (0.0, 5.0, 0.0, 5.0)
    recorded = outcome.result.recorder.as_arrays()  # the CSV keeps 12 significant digits
    assert np.array_equal(writes[1:-1], np.column_stack([recorded[u] for u in ("u1", "u2", "u3", "u4")]))
    assert np.allclose(writes[1:-1], np.column_stack([log[u] for u in ("u1", "u2", "u3", "u4")]), rtol=1e-11, atol=1e-12)
    assert daq.rig.open_tasks() == []
