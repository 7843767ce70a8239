"""A stand-in for the ``nidaqmx`` package, for tests only: put ``tests/fake_nidaqmx`` first on
``sys.path`` and ``import nidaqmx`` finds this.

It offers the part of the API the pneumo backend uses (``Task`` with ``ai_channels``,
``ao_channels``, ``timing``, ``read``, ``write``, ``control``, ``start``, ``stop``, ``close``)
with the real signatures, records every call in ``rig.calls``, and is wired to a plant: pneumo's
own simulator (``SimBackend`` on the 3sd-t profile). Each output write advances the plant one loop
period with the written voltages held; each input read returns the simulator's sensor volts
(the inverted calibrations), clipped to the channel's range like an ADC.

``rig.reset(...)`` rebuilds the bench and sets what it does: which devices exist, whether
hardware-timed single point is refused (when the timing is configured, or when the task is
committed/started), whether the NI-DAQmx driver is installed, and which task steps fail (``"ao.stop"``, ``"ai.close"``, ...). Error codes
are those of NI-DAQmx where known (-200220 invalid device, -200077 unsupported property value,
-200088 invalid task, -200170 no such physical channel); -200999 is a stand-in.
"""

from __future__ import annotations

import warnings

from nidaqmx import constants, errors
from nidaqmx.constants import AcquisitionType, Edge, TaskMode, TerminalConfiguration, VoltageUnits
from nidaqmx.errors import DaqError, DaqNotFoundError

FAKE = True
_UNSET = object()


class Rig:
    """The bench behind the stand-in: devices, wiring, the plant, and the record of calls."""

    def __init__(self):
        self.reset()

    def reset(
        self,
        profile: str = "3sd-t",
        overrides=(),
        devices=("Dev1",),
        refuse_hw_timing: str | None = None,
        fail=(),
        start_position: float | None = None,
        inputs: dict | None = None,
        outputs: dict | None = None,
        driver: bool = True,
    ) -> "Rig":
        from pneumo_cli.build import build_backend
        from pneumo_cli.interfaces import ValveCommand
        from pneumo_cli.profiles.loader import load_system

        assert refuse_hw_timing in (None, "cfg", "commit")
        self.system, source = load_system(profile, list(overrides))
        self.plant = build_backend(self.system, start_position, "sim", source)
        self.plant.open()
        self.start = (self.plant.plant.y, self.plant.plant.pa, self.plant.plant.pb)
        self.devices = set(devices)
        self.refuse_hw_timing = refuse_hw_timing
        self.fail = set(fail)
        self.driver = driver  # False: no NI-DAQmx driver installed (Task() raises DaqNotFoundError)
        # physical channel -> RawSample attribute (inputs) or valve index (outputs)
        self.inputs = dict(inputs or {"Dev1/ai0": "pa_V", "Dev1/ai1": "pb_V", "Dev1/ai2": "y_V"})
        self.outputs = dict(outputs or {"Dev1/ao0": 0, "Dev1/ao1": 1, "Dev1/ao2": 2, "Dev1/ao3": 3})
        self.calls: list[tuple[str, str, dict]] = []
        self.tasks: list[Task] = []
        self.writes: list[tuple[float, float, float, float]] = []
        self.reads = 0
        self.held = ValveCommand()
        self._count = 0
        return self

    def log(self, task: "Task", what: str, **detail) -> None:
        self.calls.append((task.name, what, detail))

    def calls_of(self, what: str) -> list[tuple[str, str, dict]]:
        return [call for call in self.calls if call[1] == what]

    def open_tasks(self) -> list["Task"]:
        return [task for task in self.tasks if not task.closed]

    def apply(self, task: "Task", values: list[float]) -> None:
        held = [self.held.u1, self.held.u2, self.held.u3, self.held.u4]
        for channel, value in zip(task.channels, values):
            index = self.outputs.get(channel["physical"])
            if index is not None:
                held[index] = value
        self.held.u1, self.held.u2, self.held.u3, self.held.u4 = held
        self.writes.append(tuple(held))
        self.plant.write(self.held)

    def sample(self, task: "Task") -> list[float]:
        raw = self.plant.read()
        out = []
        for channel in task.channels:
            name = self.inputs.get(channel["physical"])
            volts = getattr(raw, name) if name else 0.0
            out.append(min(max(volts, channel["min"]), channel["max"]))
        self.reads += 1
        return out


rig = Rig.__new__(Rig)  # built on first use (the plant needs the pneumo profiles)


def _rig() -> Rig:
    if not hasattr(rig, "calls"):
        rig.reset()
    return rig


class _Channels:
    kind = ""

    def __init__(self, task: "Task"):
        self._task = task

    def _add(self, physical_channel, min_val, max_val, **detail):
        task = self._task
        task._check()
        bench = _rig()
        device, _, line = physical_channel.partition("/")
        if device not in bench.devices:
            known = ", ".join(sorted(bench.devices)) or "none"
            raise DaqError(
                f"Device identifier is invalid.\n\nDevice Specified: {device}\nSuggested Device(s): {known}",
                -200220, task.name,
            )
        if not line.startswith(self.kind):
            raise DaqError(
                f"Physical channel specified does not exist on this device.\n\nPhysical Channel Name: {line}",
                -200170, task.name,
            )
        if task.kind not in (None, self.kind):
            raise DaqError("Cannot mix analog input and output channels in one task (stand-in).", -200999, task.name)
        if not min_val < max_val:
            raise DaqError("Minimum is not below maximum (stand-in).", -200999, task.name)
        task.kind = self.kind
        task.channels.append({"physical": physical_channel, "min": float(min_val), "max": float(max_val), **detail})
        bench.log(task, f"add_{self.kind}_voltage_chan", physical_channel=physical_channel, min_val=min_val, max_val=max_val, **detail)


class _AIChannels(_Channels):
    kind = "ai"

    def add_ai_voltage_chan(self, physical_channel, name_to_assign_to_channel="",
                            terminal_config=TerminalConfiguration.DEFAULT, min_val=-5.0, max_val=5.0,
                            units=VoltageUnits.VOLTS, custom_scale_name=""):
        self._add(physical_channel, min_val, max_val, terminal_config=terminal_config)


class _AOChannels(_Channels):
    kind = "ao"

    def add_ao_voltage_chan(self, physical_channel, name_to_assign_to_channel="", min_val=-10.0, max_val=10.0,
                            units=VoltageUnits.VOLTS, custom_scale_name=""):
        self._add(physical_channel, min_val, max_val)


class _Timing:
    def __init__(self, task: "Task"):
        self._task = task
        self.samp_clk_rate = None
        self.samp_clk_src = ""
        self.samp_quant_samp_mode = None

    def cfg_samp_clk_timing(self, rate, source="", active_edge=Edge.RISING,
                            sample_mode=AcquisitionType.FINITE, samps_per_chan=1000):
        task = self._task
        task._check()
        bench = _rig()
        bench.log(task, "cfg_samp_clk_timing", rate=rate, source=source, sample_mode=sample_mode)
        if sample_mode is AcquisitionType.HW_TIMED_SINGLE_POINT and bench.refuse_hw_timing == "cfg":
            raise _refusal(task)
        self.samp_clk_rate, self.samp_clk_src, self.samp_quant_samp_mode = rate, source, sample_mode


def _refusal(task: "Task") -> DaqError:
    return DaqError(
        "Requested value is not a supported value for this property. The property value may be "
        "invalid because it conflicts with another property.\n\nProperty: DAQmx_SampQuant_SampMode\n"
        "Requested Value: DAQmx_Val_HWTimedSinglePoint\nPossible Values: DAQmx_Val_FiniteSamps, DAQmx_Val_ContSamps",
        -200077, task.name,
    )


class Task:
    """Stands in for ``nidaqmx.Task``."""

    def __init__(self, new_task_name=""):
        bench = _rig()
        if not bench.driver:
            raise DaqNotFoundError("Could not find an installation of NI-DAQmx (stand-in message).")
        bench._count += 1
        self.name = new_task_name or f"_unnamedTask<{bench._count - 1}>"
        self.kind: str | None = None
        self.channels: list[dict] = []
        self.running = False
        self.closed = False
        self.ai_channels = _AIChannels(self)
        self.ao_channels = _AOChannels(self)
        self.timing = _Timing(self)
        bench.tasks.append(self)
        bench.log(self, "create")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if not self.closed:
            self.close()

    @property
    def channel_names(self) -> list[str]:
        return [channel["physical"] for channel in self.channels]

    @property
    def hardware_timed(self) -> bool:
        return self.timing.samp_quant_samp_mode is AcquisitionType.HW_TIMED_SINGLE_POINT

    def _check(self) -> None:
        if self.closed:
            raise DaqError("Task specified is invalid or does not exist.", -200088, self.name)

    def _step(self, step: str) -> None:
        if f"{self.kind}.{step}" in _rig().fail:
            raise DaqError(f"Stand-in failure of {self.kind}.{step}.", -200999, self.name)

    def _verify(self) -> None:
        if self.hardware_timed and _rig().refuse_hw_timing == "commit":
            raise _refusal(self)

    def control(self, action):
        self._check()
        _rig().log(self, "control", action=action)
        if action in (TaskMode.TASK_VERIFY, TaskMode.TASK_COMMIT, TaskMode.TASK_RESERVE, TaskMode.TASK_START):
            self._verify()

    def start(self):
        self._check()
        self._step("start")
        self._verify()
        self.running = True
        _rig().log(self, "start")

    def stop(self):
        self._check()
        self._step("stop")
        self.running = False
        _rig().log(self, "stop")

    def close(self):
        if self.closed:
            warnings.warn(f'Attempted to close NI-DAQmx task of name "{self.name}" but task was already closed.')
            return
        self.closed = True  # DAQmx clears the task even when it reports an error
        self.running = False
        _rig().log(self, "close")
        self._step("close")

    def read(self, number_of_samples_per_channel=_UNSET, timeout=10.0):
        self._check()
        if self.kind != "ai":
            raise DaqError("Read failed, because there are no channels in this task from which data can be read.",
                           -200999, self.name)
        bench = _rig()
        values = bench.sample(self)
        bench.log(self, "read", timeout=timeout, values=tuple(values))
        if number_of_samples_per_channel is not _UNSET:
            return [[v] for v in values] if len(values) > 1 else values
        return values if len(values) > 1 else values[0]

    def write(self, data, auto_start=_UNSET, timeout=10.0):
        self._check()
        if self.kind != "ao":
            raise DaqError("Write failed, because there are no output channels in this task.", -200999, self.name)
        values = [float(v) for v in (data if isinstance(data, (list, tuple)) else [data])]
        if len(values) != len(self.channels):
            raise DaqError(
                f"Write cannot be performed, because the number of channels in the data does not match the number "
                f"of channels in the task.\n\nNumber of Channels in Task: {len(self.channels)}\n"
                f"Number of Channels in Data: {len(values)}", -200999, self.name,
            )
        for channel, value in zip(self.channels, values):
            if not channel["min"] <= value <= channel["max"]:  # also refuses NaN
                raise DaqError(
                    f"Requested value is outside the range of the channel (stand-in).\n\n"
                    f"Channel: {channel['physical']}\nValue: {value!r}", -200999, self.name,
                )
        bench = _rig()
        bench.log(self, "write", values=tuple(values), auto_start=auto_start, running=self.running, timeout=timeout)
        bench.apply(self, values)
        return 1


__all__ = ["AcquisitionType", "DaqError", "DaqNotFoundError", "Edge", "Task", "TaskMode", "TerminalConfiguration",
           "VoltageUnits", "constants", "errors", "rig"]
