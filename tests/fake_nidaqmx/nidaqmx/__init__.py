"""A stand-in for the ``nidaqmx`` package, for tests only: put ``tests/fake_nidaqmx`` first on
``sys.path`` and ``import nidaqmx`` finds this.

It offers the part of the API the pneumo backend uses, with the real names and signatures:
``Task`` (``ai_channels``, ``ao_channels``, ``timing.cfg_samp_clk_timing``, ``control``, ``start``,
``stop``, ``close``, ``in_stream``, ``out_stream``), ``stream_readers.AnalogMultiChannelReader``,
``stream_writers.AnalogMultiChannelWriter``, ``system.Device`` and the library loader
``_lib.lib_importer`` (for the DAQmx real-time C functions the Python API does not wrap). Every
call goes to one :class:`daqmx_bench.Bench`, which enforces NI-DAQmx's documented rules with the
driver's error codes and is wired to pneumo's simulator; ``rig.reset(...)`` rebuilds it.

A ``pneumo`` subprocess gets its bench from the environment: ``PNEUMO_FAKE_DAQ`` holds the
bench's options as JSON (``{"late": {"101": 30}, "pace": true}``), and ``PNEUMO_FAKE_DAQ_REPORT``
names a file the bench writes its final state to at exit (valves, open tasks, calls).
"""

from __future__ import annotations

import atexit
import json
import os
import sys

from nidaqmx import constants, errors
from nidaqmx.constants import AcquisitionType, AOIdleOutputBehavior, Edge, TaskMode, TerminalConfiguration, VoltageUnits
from nidaqmx.errors import DaqError, DaqNotFoundError

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from daqmx_bench import ZERO_VOLTS, Bench, DeviceSpec  # noqa: E402

sys.path.pop(0)

FAKE = True
_MISSING_DRIVER = ("Could not find an installation of NI-DAQmx. Please ensure that NI-DAQmx is installed on this "
                   "machine or contact National Instruments for support.")


class Rig:
    """The bench behind the stand-in; attribute access goes to the current :class:`Bench`."""

    def reset(self, driver: bool = True, **options) -> "Rig":
        self.__dict__["driver"] = driver  # False: no NI-DAQmx driver (Task() raises DaqNotFoundError)
        self.__dict__["bench"] = Bench(DaqError, **options)
        return self

    def __getattr__(self, name):
        if name == "bench":
            # A subprocess (``pneumo run`` under test) sets its bench up from PNEUMO_FAKE_DAQ (JSON).
            options = json.loads(os.environ.get("PNEUMO_FAKE_DAQ", "{}"))
            if "devices" in options:
                options["devices"] = [DeviceSpec(**spec) for spec in options["devices"]]
            if "late" in options:
                options["late"] = {int(edge): n for edge, n in options["late"].items()}
            self.reset(**options)
            report = os.environ.get("PNEUMO_FAKE_DAQ_REPORT")
            if report:
                atexit.register(_report, report)
            return self.__dict__["bench"]
        return getattr(self.bench, name)

    def __setattr__(self, name, value):
        setattr(self.bench, name, value)


rig = Rig()


def _report(path: str) -> None:
    """What the bench ended with, for a test that ran ``pneumo`` in a subprocess."""
    bench = rig.__dict__.get("bench")
    if bench is None:
        return
    with open(path, "w", encoding="utf-8") as handle:
        json.dump({"valves": list(bench.valves()), "open_tasks": len(bench.open_tasks()), "edge": bench.edge,
                   "calls": [[name, what, {k: v for k, v in d.items() if k in ("edge", "values", "running")}]
                             for name, what, d in bench.calls]}, handle, default=list)


def _bench() -> Bench:
    return rig.bench


_bench_of = _bench


class _Channel:
    """One channel, as ``add_*_voltage_chan`` returns it."""

    def __init__(self, task: "Task"):
        self._task = task

    @property
    def ao_idle_output_behavior(self):
        return AOIdleOutputBehavior.ZERO_VOLTS if _bench().task(self._task._handle).idle_zero else AOIdleOutputBehavior.MAINTAIN_EXISTING_VALUE

    @ao_idle_output_behavior.setter
    def ao_idle_output_behavior(self, value):
        _bench().set_idle_behavior(self._task._handle, ZERO_VOLTS if value is AOIdleOutputBehavior.ZERO_VOLTS else value.name)


class _AIChannels:
    def __init__(self, task: "Task"):
        self._task = task

    def add_ai_voltage_chan(self, physical_channel, name_to_assign_to_channel="",
                            terminal_config=TerminalConfiguration.DEFAULT, min_val=-5.0, max_val=5.0,
                            units=VoltageUnits.VOLTS, custom_scale_name=""):
        _bench().add_channel(self._task._handle, "ai", physical_channel, min_val, max_val, terminal_config=terminal_config)
        return _Channel(self._task)


class _AOChannels:
    def __init__(self, task: "Task"):
        self._task = task

    def add_ao_voltage_chan(self, physical_channel, name_to_assign_to_channel="", min_val=-10.0, max_val=10.0,
                            units=VoltageUnits.VOLTS, custom_scale_name=""):
        _bench().add_channel(self._task._handle, "ao", physical_channel, min_val, max_val)
        return _Channel(self._task)

    @property
    def all(self):
        return _Channel(self._task)


class _Timing:
    def __init__(self, task: "Task"):
        self._task = task

    def cfg_samp_clk_timing(self, rate, source="", active_edge=Edge.RISING,
                            sample_mode=AcquisitionType.FINITE, samps_per_chan=1000):
        _bench().cfg_samp_clk_timing(self._task._handle, rate, source, sample_mode is AcquisitionType.HW_TIMED_SINGLE_POINT)

    @property
    def samp_quant_samp_mode(self):
        task = _bench().tasks[self._task._handle]
        return AcquisitionType.HW_TIMED_SINGLE_POINT if task.hwtsp else None

    @property
    def samp_clk_rate(self):
        return _bench().tasks[self._task._handle].rate

    @property
    def samp_clk_src(self):
        return _bench().tasks[self._task._handle].source


class _Stream:
    def __init__(self, task: "Task"):
        self._task = task

    @property
    def total_samp_per_chan_acquired(self) -> int:
        return _bench().acquired()


class Task:
    """Stands in for ``nidaqmx.Task``; ``_handle`` is the bench's task id."""

    def __init__(self, new_task_name=""):
        if not rig.__dict__.get("driver", True):
            raise DaqNotFoundError(_MISSING_DRIVER)
        self._handle = _bench().create_task(new_task_name)
        self.ai_channels = _AIChannels(self)
        self.ao_channels = _AOChannels(self)
        self.timing = _Timing(self)
        self.in_stream = _Stream(self)
        self.out_stream = _Stream(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def name(self) -> str:
        return _bench().tasks[self._handle].name

    @property
    def channel_names(self) -> list[str]:
        return [channel["physical"] for channel in _bench().tasks[self._handle].channels]

    def control(self, action):
        if action in (TaskMode.TASK_VERIFY, TaskMode.TASK_COMMIT, TaskMode.TASK_RESERVE):
            _bench().commit(self._handle)
        elif action is TaskMode.TASK_START:
            _bench().start(self._handle)
        elif action in (TaskMode.TASK_STOP, TaskMode.TASK_ABORT):
            _bench().stop(self._handle)

    def start(self):
        _bench().start(self._handle)

    def stop(self):
        _bench().stop(self._handle)

    def close(self):
        _bench().close(self._handle)

    def read(self, number_of_samples_per_channel=-1, timeout=10.0):
        values = _bench().read(self._handle, timeout)
        return values if len(values) > 1 else values[0]

    def write(self, data, auto_start=True, timeout=10.0):
        values = data if isinstance(data, (list, tuple)) else [data]
        return _bench().write(self._handle, values, auto_start, timeout)


__all__ = ["AcquisitionType", "DaqError", "DaqNotFoundError", "DeviceSpec", "Edge", "Task", "TaskMode",
           "TerminalConfiguration", "VoltageUnits", "constants", "errors", "rig"]
