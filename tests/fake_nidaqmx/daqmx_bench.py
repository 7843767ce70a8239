"""A bench that behaves like NI-DAQmx where pneumo depends on it: devices, tasks, a sample clock,
and the driver's documented rules for hardware-timed single point (HWTSP) work, with its error codes.

Two test harnesses sit on it: the stand-in package (``tests/fake_nidaqmx/nidaqmx``) and the
``create_autospec`` doubles of the real ``nidaqmx`` classes (``tests/test_nidaqmx.py``). The bench
takes the error class to raise (``DaqError(message, error_code)``) so that both raise the kind of
error the backend meets on a real driver.

Rules enforced (NI-DAQmx error codes):

- a physical channel must exist on a present device (-200220 invalid device, -200170 no such channel);
- HWTSP only on devices that support it (-200077); not above the device's HWTSP rate (-201410);
  an odd number of AI channels where the device refuses it (-200820);
- the AO sample clock source must be a terminal that exists: ``/<device>/ai/SampleClock``, or the
  chassis's on CompactDAQ (-200040);
- an HWTSP output task may not be written before it is started with ``auto_start`` False (-200803);
- one write per sample clock period on an HWTSP output task (-200748);
- a wait for the next sample clock that finds clocks missed since the previous wait is an error
  (-209802), or a warning (+209802, ``is_late`` set) once late errors are converted to warnings;
- a closed task is invalid (-200088); a failed step can be injected (-200999, a stand-in code).

Time is the sample clock: each edge of a started HWTSP input task moves the plant (pneumo's own
simulator) one loop period under the voltages at the output terminals; an HWTSP write reaches the
terminals at the next edge, an on-demand write at once (and, with no clock running, also moves
the plant one period, as one software-timed tick does). ``late`` injects missed edges.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

INVALID_DEVICE_ID = -200220
PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
INVALID_TASK = -200088
INVALID_ATTRIBUTE_VALUE = -200077
ATTRIBUTE_NOT_SUPPORTED = -200452
WRITE_BEFORE_START_HWTSP = -200803
MULTIPLE_WRITES_BETWEEN_SAMP_CLKS = -200748
HWTSP_ODD_NUM_CHANS_IN_AI_TASK = -200820
RATE_TOO_FAST_FOR_HWTSP = -201410
INVALID_ROUTING_SOURCE_TERMINAL_NAME = -200040
WAIT_MISSED_SAMP_CLK = -209802
WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK = -209801
STAND_IN_FAILURE = -200999

ZERO_VOLTS = "ZERO_VOLTS"


@dataclass(eq=False)
class DeviceSpec:
    """What one device can do, as ``nidaqmx.system.Device`` would report it."""

    name: str
    product_category: str = "X_SERIES_DAQ"
    chassis: str | None = None  # a C Series module's CompactDAQ chassis
    ai_lines: int = 16
    ao_lines: int = 4
    hwtsp: bool = True
    max_hwtsp_rate: float = 100e3
    odd_ai_channels: bool = True  # False: HWTSP refuses an odd AI channel count (-200820)
    idle_behavior: bool = True  # the AO channels support ao_idle_output_behavior

    @property
    def ai_channels(self) -> list[str]:
        return [f"{self.name}/ai{i}" for i in range(self.ai_lines)]

    @property
    def ao_channels(self) -> list[str]:
        return [f"{self.name}/ao{i}" for i in range(self.ao_lines)]

    @property
    def clock_terminal(self) -> str:
        return f"/{self.chassis or self.name}/ai/SampleClock"


@dataclass
class BenchTask:
    tid: int
    name: str
    kind: str | None = None
    channels: list[dict] = field(default_factory=list)
    hwtsp: bool = False
    rate: float | None = None
    source: str = ""
    state: str = "created"  # created, committed, running, stopped
    closed: bool = False
    late_to_warnings: bool = False
    idle_zero: bool = False
    last_write_edge: int | None = None
    pending: list[float] | None = None  # an HWTSP write waiting for its edge
    sample_fresh: bool = False  # the sample of the last edge has not been read yet


class Bench:
    """Devices, tasks and the wiring to the plant. ``DaqError`` is the error class to raise."""

    def __init__(self, DaqError, profile: str = "3sd-t", overrides=(), devices=None, start_position=None,
                 wiring_in=None, wiring_out=None, fail=(), late=None, fail_after=None, pinned=None, pace=False,
                 wfnsc=True):
        from pneumo_cli.build import build_backend
        from pneumo_cli.interfaces import ValveCommand
        from pneumo_cli.profiles.loader import load_system

        self.DaqError = DaqError
        self.system, source = load_system(profile, list(overrides))
        self.period = self.system.loop.period_s
        self.plant = build_backend(self.system, start_position, "sim", source)
        self.plant.open()
        self.initial = (self.plant.plant.y, self.plant.plant.pa, self.plant.plant.pb)
        specs = devices if devices is not None else [DeviceSpec("Dev1")]
        self.devices = {spec.name: spec for spec in specs}
        self.wiring_in = dict(wiring_in or {"Dev1/ai0": "pa_V", "Dev1/ai1": "pb_V", "Dev1/ai2": "y_V"})
        self.wiring_out = dict(wiring_out or {"Dev1/ao0": 0, "Dev1/ao1": 1, "Dev1/ao2": 2, "Dev1/ao3": 3})
        self.fail = set(fail)
        self.fail_after = dict(fail_after or {})  # "ai.read" -> the edge from which that step fails
        self.pinned = dict(pinned or {})  # input terminal -> volts it reads (a disconnected or shorted sensor)
        self.late = dict(late or {})  # edge number -> extra edges that pass unseen before it is waited for
        self.tasks: dict[int, BenchTask] = {}
        self.calls: list[tuple[str, str, dict]] = []
        self.terminals: dict[str, float] = {}  # output terminal -> volts now
        self.writes: list[tuple[float, ...]] = []  # the valve voltages each time the terminals changed
        self.edge = 0
        self.missed_edges = 0
        self.wfnsc = wfnsc  # False: the driver library lacks the real-time C functions
        self.pace = pace  # True: the sample clock runs in wall time, and a slow program misses edges for real
        self._clock_origin = None
        self.held = ValveCommand()
        self._ValveCommand = ValveCommand

    # -- bookkeeping ---------------------------------------------------------------------------

    def log(self, task: BenchTask, what: str, **detail) -> None:
        self.calls.append((task.name, what, detail))

    def calls_of(self, what: str) -> list[tuple[str, str, dict]]:
        return [call for call in self.calls if call[1] == what]

    def open_tasks(self) -> list[BenchTask]:
        return [task for task in self.tasks.values() if not task.closed]

    def error(self, message: str, code: int, task: BenchTask | None = None):
        return self.DaqError(message, code, task.name if task else "")

    def task(self, tid: int) -> BenchTask:
        task = self.tasks[tid]
        if task.closed:
            raise self.error("Task specified is invalid or does not exist.", INVALID_TASK, task)
        return task

    def _maybe_fail(self, task: BenchTask, step: str) -> None:
        key = f"{task.kind}.{step}"
        if key in self.fail or (key in self.fail_after and self.edge >= self.fail_after[key]):
            raise self.error(f"Stand-in failure of {task.kind}.{step}.", STAND_IN_FAILURE, task)

    def valves(self) -> tuple[float, float, float, float]:
        return (self.held.u1, self.held.u2, self.held.u3, self.held.u4)

    # -- devices -------------------------------------------------------------------------------

    def device(self, name: str) -> DeviceSpec:
        spec = self.devices.get(name)
        if spec is None:
            known = ", ".join(sorted(self.devices)) or "none"
            raise self.error(f"Device identifier is invalid.\n\nDevice Specified: {name}\nSuggested Device(s): {known}",
                             INVALID_DEVICE_ID)
        return spec

    # -- task set-up ---------------------------------------------------------------------------

    def create_task(self, name: str = "") -> int:
        tid = len(self.tasks)
        task = BenchTask(tid, name or f"_unnamedTask<{tid}>")
        self.tasks[tid] = task
        self.log(task, "create")
        return tid

    def add_channel(self, tid: int, kind: str, physical: str, min_val: float, max_val: float, **detail) -> int:
        task = self.task(tid)
        device, _, line = physical.partition("/")
        spec = self.device(device)
        if physical not in (spec.ai_channels if kind == "ai" else spec.ao_channels):
            raise self.error(f"Physical channel specified does not exist on this device.\n\nPhysical Channel Name: {line}",
                             PHYSICAL_CHAN_DOES_NOT_EXIST, task)
        if task.kind not in (None, kind):
            raise self.error("Cannot mix analog input and output channels in one task (stand-in).", STAND_IN_FAILURE, task)
        if not min_val < max_val:
            raise self.error("Minimum is not below maximum (stand-in).", STAND_IN_FAILURE, task)
        task.kind = kind
        task.channels.append({"physical": physical, "min": float(min_val), "max": float(max_val), **detail})
        self.log(task, f"add_{kind}_voltage_chan", physical_channel=physical, min_val=min_val, max_val=max_val, **detail)
        return len(task.channels) - 1

    def set_idle_behavior(self, tid: int, value: str) -> None:
        task = self.task(tid)
        for channel in task.channels:
            if not self.device(channel["physical"].split("/")[0]).idle_behavior:
                raise self.error("Specified property is not supported by the device or is not applicable to the task.\n\n"
                                 "Property: DAQmx_AO_IdleOutputBehavior", ATTRIBUTE_NOT_SUPPORTED, task)
        task.idle_zero = value == ZERO_VOLTS
        self.log(task, "ao_idle_output_behavior", value=value)

    def cfg_samp_clk_timing(self, tid: int, rate: float, source: str, hwtsp: bool) -> None:
        task = self.task(tid)
        if task.state == "running":
            raise self.error("Cannot set property when a hardware-timed single point task is running.", -200994, task)
        self.log(task, "cfg_samp_clk_timing", rate=rate, source=source, hwtsp=hwtsp)
        devices = {self.device(c["physical"].split("/")[0]) for c in task.channels}
        if hwtsp:
            for spec in devices:
                if not spec.hwtsp:
                    raise self.error(
                        "Requested value is not a supported value for this property. The property value may be "
                        "invalid because it conflicts with another property.\n\nProperty: DAQmx_SampQuant_SampMode\n"
                        "Requested Value: DAQmx_Val_HWTimedSinglePoint", INVALID_ATTRIBUTE_VALUE, task)
        if source:
            terminals = {spec.clock_terminal for spec in self.devices.values()}
            if source not in terminals:
                raise self.error(f"Source terminal to be routed could not be found on the device.\n\nSource Terminal: {source}",
                                 INVALID_ROUTING_SOURCE_TERMINAL_NAME, task)
        task.hwtsp, task.rate, task.source = hwtsp, float(rate), source
        task.state = "created"

    def _verify(self, task: BenchTask) -> None:
        if not task.hwtsp:
            return
        for spec in {self.device(c["physical"].split("/")[0]) for c in task.channels}:
            if task.rate > spec.max_hwtsp_rate:
                raise self.error("The sample clock rate is too fast for hardware-timed single point.",
                                 RATE_TOO_FAST_FOR_HWTSP, task)
            if task.kind == "ai" and len(task.channels) % 2 and not spec.odd_ai_channels:
                raise self.error("Hardware-timed single point is not supported with an odd number of channels in an "
                                 "analog input task on this device.", HWTSP_ODD_NUM_CHANS_IN_AI_TASK, task)

    def commit(self, tid: int) -> None:
        task = self.task(tid)
        self.log(task, "control", action="commit")
        self._maybe_fail(task, "commit_hwtsp" if task.hwtsp else "commit")
        self._verify(task)
        if task.state != "running":
            task.state = "committed"

    def start(self, tid: int) -> None:
        task = self.task(tid)
        self._maybe_fail(task, "start")
        self._verify(task)
        task.state = "running"
        task.last_write_edge = None
        self.log(task, "start")

    def stop(self, tid: int) -> None:
        task = self.task(tid)
        self._maybe_fail(task, "stop")
        was_running = task.state == "running"
        task.state = "stopped"
        task.pending = None
        self.log(task, "stop")
        if was_running and task.kind == "ao" and task.idle_zero:
            self._to_terminals(task, [0.0] * len(task.channels))

    def close(self, tid: int) -> None:
        task = self.tasks[tid]
        if task.closed:
            return
        if task.state == "running":
            self.stop_quietly(task)
        task.closed = True
        self.log(task, "close")
        self._maybe_fail(task, "close")

    def stop_quietly(self, task: BenchTask) -> None:
        task.state = "stopped"
        task.pending = None
        if task.kind == "ao" and task.idle_zero:
            self._to_terminals(task, [0.0] * len(task.channels))

    def set_late_errors_to_warnings(self, tid: int, on: bool) -> None:
        task = self.task(tid)
        task.late_to_warnings = bool(on)
        self.log(task, "conv_late_errors_to_warnings", on=bool(on))

    # -- the clock, reads and writes -------------------------------------------------------------

    def _clock_task(self) -> BenchTask | None:
        for task in self.tasks.values():
            if not task.closed and task.kind == "ai" and task.hwtsp and task.state == "running":
                return task
        return None

    def _edge(self) -> None:
        """One sample clock edge: pending HWTSP writes reach the terminals, the plant moves one period."""
        self.edge += 1
        for task in self.tasks.values():
            if task.pending is not None and task.state == "running":
                self._to_terminals(task, task.pending, move=False)
                task.pending = None
        self.plant.write(self.held)
        clock = self._clock_task()
        if clock is not None:
            clock.sample_fresh = True

    def _to_terminals(self, task: BenchTask, values: list[float], move: bool = False) -> None:
        held = list(self.valves())
        for channel, value in zip(task.channels, values):
            self.terminals[channel["physical"]] = value
            index = self.wiring_out.get(channel["physical"])
            if index is not None:
                held[index] = value
        self.held.u1, self.held.u2, self.held.u3, self.held.u4 = held
        self.writes.append(tuple(held))
        if move:  # a software-timed tick: one loop period passes, counted like an edge
            self.edge += 1
            self.plant.write(self.held)

    def wait_for_next_sample_clock(self, tid: int, timeout: float) -> tuple[int, bool]:
        """(status, is_late): status 0, or +209802 (a warning) when late errors are warnings; raises -209802."""
        task = self.task(tid)
        if not (task.hwtsp and task.state == "running"):
            raise self.error("Wait For Next Sample Clock needs a running hardware-timed single point task (stand-in).",
                             STAND_IN_FAILURE, task)
        self.log(task, "wait_for_next_sample_clock", timeout=timeout)
        extra = self.late.pop(self.edge + 1, 0)
        if self.pace:
            now = time.perf_counter()
            if self._clock_origin is None:
                self._clock_origin = now - self.edge * self.period
            due = self._clock_origin + (self.edge + 1) * self.period
            if now >= due + self.period:  # edges went by while the program was busy
                extra = max(extra, int((now - due) / self.period))
            elif now < due:
                time.sleep(due - now)
        for _ in range(extra):
            self._edge()
        self.missed_edges += extra
        self._edge()
        if not extra:
            return 0, False
        if not task.late_to_warnings:
            raise self.error("DAQmx Wait for Next Sample Clock detected one or more missed sample clocks since the last "
                             "call to Wait for Next Sample Clock which indicates that your program is not keeping up "
                             "with the sample clock.", WAIT_MISSED_SAMP_CLK, task)
        return -WAIT_MISSED_SAMP_CLK, True

    def acquired(self) -> int:
        """The input stream's acquired-sample count (samples per channel since start). A program
        that reads it late finds the edges that went by meanwhile (``late``) already counted."""
        extra = self.late.pop(self.edge + 1, 0)
        if extra:
            for _ in range(extra + 1):
                self._edge()
            self.missed_edges += extra
        return self.edge

    def read(self, tid: int, timeout: float) -> list[float]:
        task = self.task(tid)
        if task.kind != "ai":
            raise self.error("Read failed, because there are no channels in this task from which data can be read.",
                             STAND_IN_FAILURE, task)
        self._maybe_fail(task, "read")
        if task.hwtsp:
            if task.state != "running":
                raise self.error("Read of a hardware-timed single point task that is not running (stand-in).",
                                 STAND_IN_FAILURE, task)
            if not task.sample_fresh:  # a read that finds no new sample waits for the next edge
                self._edge()
            task.sample_fresh = False
        raw = self.plant.read()
        values = []
        for channel in task.channels:
            name = self.wiring_in.get(channel["physical"])
            volts = getattr(raw, name) if name else 0.0
            volts = self.pinned.get(channel["physical"], volts)
            values.append(min(max(volts, channel["min"]), channel["max"]))
        self.log(task, "read", timeout=timeout, values=tuple(values), edge=self.edge)
        return values

    def write(self, tid: int, values, auto_start: bool, timeout: float) -> int:
        task = self.task(tid)
        if task.kind != "ao":
            raise self.error("Write failed, because there are no output channels in this task.", STAND_IN_FAILURE, task)
        values = [float(v) for v in values]
        if len(values) != len(task.channels):
            raise self.error(
                "Write cannot be performed, because the number of channels in the data does not match the number of "
                f"channels in the task.\n\nNumber of Channels in Task: {len(task.channels)}\n"
                f"Number of Channels in Data: {len(values)}", STAND_IN_FAILURE, task)
        for channel, value in zip(task.channels, values):
            if not channel["min"] <= value <= channel["max"]:  # also refuses NaN
                raise self.error(f"Requested value is outside the range of the channel (stand-in).\n\n"
                                 f"Channel: {channel['physical']}\nValue: {value!r}", STAND_IN_FAILURE, task)
        self._maybe_fail(task, "write" if task.hwtsp else "write_on_demand")
        running = task.state == "running"
        self.log(task, "write", values=tuple(values), auto_start=auto_start, running=running, timeout=timeout, edge=self.edge)
        if task.hwtsp:
            if not running:
                if not auto_start:
                    raise self.error(
                        "Write cannot be performed when the task is not started, the sample timing type is something "
                        "other than On Demand, and the output buffer size is zero.\n\nCall DAQmx Start before DAQmx "
                        "Write, set auto start to true on DAQmx Write, or modify the sample timing type.",
                        WRITE_BEFORE_START_HWTSP, task)
                self.start(tid)
            if task.last_write_edge == self.edge:
                raise self.error(
                    "DAQmx Write did not complete before the arrival of the next sample clock, or more than one write "
                    "was attempted between sample clocks (multiple writes between sample clocks).",
                    MULTIPLE_WRITES_BETWEEN_SAMP_CLKS, task)
            task.last_write_edge = self.edge
            task.pending = values
            if self._clock_task() is None:
                # no clock runs yet: the value goes out on the first edge
                pass
            return 1
        self._to_terminals(task, values, move=self._clock_task() is None)
        return 1

    # -- what the tests look at ----------------------------------------------------------------

    def all_safe(self, safe: tuple[float, float, float, float]) -> bool:
        return all(math.isclose(a, b) for a, b in zip(self.valves(), safe))
