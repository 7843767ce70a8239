"""An NI-DAQmx board: three analog inputs (two pressures, the LVDT) and four analog outputs (valves).

Another board is another backend plugin, not a change to the core: this file is the whole of the
NI-specific code. ``nidaqmx`` (the NI Python API) is imported when the backend is built, so pneumo
installs and runs without it (``pip install 'pneumo[nidaqmx]'`` adds it).

Hardware-timed single point (HWTSP) follows NI-DAQmx's documented control-loop pattern: both tasks
at the loop rate, the outputs on the inputs' sample clock; the output task is started before its
first write (an HWTSP output has no buffer, so a write before start is refused); one write per
sample clock; each tick waits for the next sample clock with DAQmx Wait For Next Sample Clock,
whose ``isLate`` reports a missed clock. The Python API does not wrap that function nor the
real-time property that turns late errors into warnings, so both are called through the package's
own library loader (``nidaqmx._lib.lib_importer``), and the number of clocks missed is read from the
input stream's acquired-sample count (only on a late tick).
"""

from __future__ import annotations

import ctypes
import warnings
from typing import TYPE_CHECKING, Callable, Literal, Protocol

from pydantic import Field

from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import RawSample, ValveCommand
from pneumo_cli.profiles.quantities import Time, Voltage
from pneumo_cli.profiles.schema import Strict, SystemProfile

_MISSING = "backend nidaqmx: the nidaqmx package is not installed; pip install 'pneumo[nidaqmx]'"
_NOT_OPEN = "backend nidaqmx: the input task is not running (the backend is not open, or closed)"
_NO_DRIVER = ("backend nidaqmx: the NI-DAQmx driver is not installed (the nidaqmx Python package is); "
              "install it with: python -m nidaqmx installdriver")

# Profile spelling -> nidaqmx.constants.TerminalConfiguration member (older nidaqmx releases spell
# the differential ones DIFFERENTIAL / PSEUDODIFFERENTIAL).
_TERMINALS = {
    "default": ("DEFAULT",),
    "rse": ("RSE",),
    "nrse": ("NRSE",),
    "diff": ("DIFF", "DIFFERENTIAL"),
    "pseudo_diff": ("PSEUDO_DIFF", "PSEUDODIFFERENTIAL"),
}

# DAQmx status codes that mean "this device cannot run these channels hardware-timed single point":
# the only ones on which timing ``auto`` falls back to software timing.
HWTSP_UNSUPPORTED = {
    -200077: "the device does not offer hardware-timed single point",
    -200820: "the device refuses hardware-timed single point with an odd number of input channels",
}
RATE_TOO_FAST_FOR_HWTSP = -201410
PROPERTY_NOT_SUPPORTED = (-200452, -200197)
LATE_WARNING = 209802  # Wait For Next Sample Clock was late (a warning once late errors are warnings)

_SIGNALS = ("pressure_a", "pressure_b", "position", "v1", "v2", "v3", "v4")

if TYPE_CHECKING:
    import numpy as np


# The few members of the nidaqmx API this backend uses (the package ships no type information).
class _InStream(Protocol):
    total_samp_per_chan_acquired: int


class _Task(Protocol):
    _handle: object  # the DAQmx task handle the C functions take
    in_stream: _InStream

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class _SampleReader(Protocol):
    def read_one_sample(self, data: np.ndarray, timeout: float) -> None: ...


class _SampleWriter(Protocol):
    def write_one_sample(self, data: np.ndarray, timeout: float) -> None: ...


#: DAQmxWaitForNextSampleClock(task handle, timeout, byref(isLate)) -> DAQmx status
_WaitForNextSampleClock = Callable[[object, ctypes.c_double, object], int]


def _one_line(exc: BaseException) -> str:
    """The first non-empty line of a driver message (DAQmx messages run over several lines),
    with the DAQmx status code when the error carries one."""
    text = type(exc).__name__
    for line in str(exc).splitlines():
        if line.strip():
            text = line.strip()
            break
    code = getattr(exc, "error_code", None)
    return f"{text} (DAQmx status {code})" if code is not None else text


class NidaqmxBackend:
    """NI-DAQmx board: pressures A and B and the LVDT on three analog inputs, the four valves
    (V1..V4) on four analog outputs.

    Channels are named by ``backend.nidaqmx.*``: a short name ("ai0") is taken on ``device``, a full
    one ("Dev2/ai5") as given; all seven must be on one device or one CompactDAQ chassis.
    ``timing``: ``hardware`` runs both tasks hardware-timed single point at the loop rate and the
    DAQ's sample clock paces the loop (``realtime_clock`` is True); ``software`` uses on-demand
    reads and writes paced by pneumo's real-time clock; ``auto`` (the default) uses hardware timing
    and falls back to software timing only where the device cannot do it (``fallback_reason``).
    Every command is clamped to [0, the valve's max_voltage] (NaN gives 0 V); ``safe`` and
    ``close`` drive the profile's ``loop.safe_state``.
    """

    api_version = 1
    realtime_clock = False  # per instance: True once hardware timing is set up (see __init__)
    drives_hardware = True
    provides_truth = False
    # Set by open(); read and write run only between open() and close().
    _reader: _SampleReader
    _writer: _SampleWriter

    class Settings(Strict):
        device: str = Field("Dev1", alias="device", min_length=1, max_length=64, pattern=r"^[^/\s]+$")
        pressure_a: str = Field("ai0", alias="pressure_a", min_length=1, max_length=128, description="chamber A pressure input")
        pressure_b: str = Field("ai1", alias="pressure_b", min_length=1, max_length=128, description="chamber B pressure input")
        position: str = Field("ai2", alias="position", min_length=1, max_length=128, description="LVDT input")
        v1: str = Field("ao0", alias="v1", min_length=1, max_length=128, description="valve 1 (charges A) output")
        v2: str = Field("ao1", alias="v2", min_length=1, max_length=128, description="valve 2 (exhausts A) output")
        v3: str = Field("ao2", alias="v3", min_length=1, max_length=128, description="valve 3 (charges B) output")
        v4: str = Field("ao3", alias="v4", min_length=1, max_length=128, description="valve 4 (exhausts B) output")
        input_range_V: Voltage = Field(10.0, alias="input_range", gt=0, le=60, description="inputs read +-this")
        terminal: Literal["default", "rse", "nrse", "diff", "pseudo_diff"] = Field("default", alias="terminal")
        timing: Literal["auto", "hardware", "software"] = Field("auto", alias="timing")
        timeout_s: Time = Field(1.0, alias="timeout", gt=0, le=60, description="longest wait of one read or write")

    def __init__(self, system: SystemProfile, settings: Settings, start_position: float | None = None):
        try:
            import nidaqmx
            import nidaqmx.constants
            import nidaqmx.errors
            import nidaqmx.stream_readers
            import nidaqmx.stream_writers
            import nidaqmx.system
        except ImportError:
            raise PneumoError(_MISSING) from None
        import numpy as np

        self._nidaqmx = nidaqmx
        self._constants = nidaqmx.constants
        errors = nidaqmx.errors
        self._Error = getattr(errors, "Error", errors.DaqError)  # base of DaqError and DaqNotFoundError
        self._NotFound = getattr(errors, "DaqNotFoundError", ())
        self._Unavailable = tuple(getattr(errors, name) for name in ("DaqNotFoundError", "DaqFunctionNotSupportedError")
                                  if hasattr(errors, name))
        self._DaqError = errors.DaqError
        self.system = system
        self.settings = settings
        self.rate = system.loop.rate_Hz
        self.device = settings.device
        self.inputs = [self._physical(settings.pressure_a), self._physical(settings.pressure_b), self._physical(settings.position)]
        self.outputs = [self._physical(name) for name in (settings.v1, settings.v2, settings.v3, settings.v4)]
        self.input_device = self.inputs[0].split("/", 1)[0]
        self.input_range_V = settings.input_range_V  # the ADC rail: the loop treats a pinned input as a sensor fault
        self.max_voltages = [valve.max_voltage_V for valve in system.valves.as_list]
        self.safe_voltages = list(system.safe_voltages)
        self._timeout = settings.timeout_s
        self._ai: _Task | None = None
        self._ao: _Task | None = None
        self._in = np.zeros(3)
        self._out = np.zeros(4)
        self._safe_out = np.array(self.safe_voltages, dtype=float)
        self._raw = RawSample(truth=None)
        self._edges = 0  # sample clocks waited for (hardware timing)
        self._write_edge = -1  # the sample clock period of the last write
        self._wait: _WaitForNextSampleClock | None = None
        self._is_late = ctypes.c_uint(0)  # its arguments, made once: the call runs every tick
        self._is_late_ref = ctypes.byref(self._is_late)
        self._timeout_c = ctypes.c_double(settings.timeout_s)
        self._on_demand = False  # True once the outputs fell back to an on-demand task
        self.close_errors: list[str] = []
        self.idle_behavior = "not set"
        self.fallback_reason: str | None = None
        self.sample_clock = ""
        self.device_checks = "not done"
        self.missed_clock_detection = "software clock"
        self._check_devices()
        # Decide the timing now, so the loop's clock is known before open(): set the tasks up, let
        # the driver verify and reserve them, and release them again.
        self.hardware = self._probe()
        self.realtime_clock = self.hardware
        self.timing_mode = "hardware" if self.hardware else "software"

    # -- set-up -------------------------------------------------------------------------------

    def _physical(self, name: str) -> str:
        return name if "/" in name else f"{self.settings.device}/{name}"

    def _driver_error(self, exc: BaseException, what: str = "") -> PneumoError:
        if self._NotFound and isinstance(exc, self._NotFound):
            return PneumoError(_NO_DRIVER)
        where = f"device {self.device}: {what}" if what else f"device {self.device}: "
        return PneumoError(f"backend nidaqmx: {where}{_one_line(exc)}")

    def _check_devices(self) -> None:
        """Every channel exists on its device, and all are on one device or one CompactDAQ chassis;
        the sample clock terminal is that device's (the chassis's on CompactDAQ). Also decides
        whether the devices offer HWTSP at all (``self._hwtsp_offered``)."""
        Device = self._nidaqmx.system.Device
        single_point = self._constants.AcquisitionType.HW_TIMED_SINGLE_POINT
        category = self._constants.ProductCategory
        groups: dict[str, list] = {}  # device or chassis (lower case) -> [its name, its channels]
        self._hwtsp_offered = True
        for signal, channel in zip(_SIGNALS, self.inputs + self.outputs):
            name = channel.split("/", 1)[0]
            kind = "ai" if signal.startswith("p") else "ao"
            try:
                device = Device(name)
                known = (device.ai_physical_chans if kind == "ai" else device.ao_physical_chans).channel_names
                modes = device.ai_samp_modes if kind == "ai" else device.ao_samp_modes
                cdaq = device.product_category == category.C_SERIES_MODULE
                group = device.compact_daq_chassis_device.name if cdaq else name
            except self._Unavailable:
                # The device API cannot be reached (no driver: creating a task will say so, with the
                # remedy); the tasks' own set-up still checks the channels, without these lines.
                self.device_checks = "unavailable"
                self.sample_clock = f"/{self.input_device}/ai/SampleClock"
                return
            except self._Error as exc:
                raise PneumoError(f"backend nidaqmx: backend.nidaqmx.{signal}: device {name}: {_one_line(exc)}") from None
            # (a device that cannot list its channels or modes leaves the check to the task set-up)
            if isinstance(known, (list, tuple)) and channel.lower() not in [str(c).lower() for c in known]:
                kind_name = "analog input" if kind == "ai" else "analog output"
                first_last = f"{known[0]} .. {known[-1]}" if known else "none"
                raise PneumoError(f"backend nidaqmx: backend.nidaqmx.{signal}: {channel} is not an {kind_name} of "
                                  f"{name} (its {kind_name}s: {first_last})")
            if isinstance(modes, (list, tuple)) and single_point not in modes:
                self._hwtsp_offered = False
            groups.setdefault(group.lower(), [group, []])[1].append(channel)  # DAQmx names ignore case
        if len(groups) > 1:
            spread = "; ".join(f"{group}: {', '.join(chans)}" for group, chans in groups.values())
            raise PneumoError(f"backend nidaqmx: the channels are spread over independent devices ({spread}); all "
                              "inputs and outputs must be on one device or one CompactDAQ chassis")
        cdaq_chassis = self._chassis_of(Device, self.input_device)
        self.sample_clock = f"/{cdaq_chassis or self.input_device}/ai/SampleClock"
        self.device_checks = "done"

    def _chassis_of(self, Device, name: str) -> str | None:
        """The CompactDAQ chassis of a module, spelled as the driver spells it; None for a plain device."""
        device = Device(name)
        if device.product_category == self._constants.ProductCategory.C_SERIES_MODULE:
            return device.compact_daq_chassis_device.name
        return None

    def _terminal(self):
        enum = self._constants.TerminalConfiguration
        for member in _TERMINALS[self.settings.terminal]:
            if hasattr(enum, member):
                return getattr(enum, member)
        raise PneumoError(f"backend nidaqmx: terminal {self.settings.terminal!r} is not known to this nidaqmx version")

    def _create(self):
        """Both tasks with their channels (on-demand timing). Raises PneumoError naming the device."""
        ai = ao = None
        try:
            ai = self._nidaqmx.Task()
            rng = self.settings.input_range_V
            terminal = self._terminal()
            for channel in self.inputs:
                ai.ai_channels.add_ai_voltage_chan(channel, terminal_config=terminal, min_val=-rng, max_val=rng)
            ao = self._output_task()
        except self._Error as exc:
            _close_quietly(ao, ai)
            raise self._driver_error(exc) from None
        return ai, ao

    def _output_task(self):
        ao = self._nidaqmx.Task()
        try:
            for channel, vmax in zip(self.outputs, self.max_voltages):
                ao.ao_channels.add_ao_voltage_chan(channel, min_val=0.0, max_val=vmax)
        except BaseException:
            _close_quietly(ao)
            raise
        return ao

    def _hardware_timing(self, ai, ao) -> None:
        """HWTSP at the loop rate; the outputs update on the inputs' sample clock."""
        single_point = self._constants.AcquisitionType.HW_TIMED_SINGLE_POINT
        ai.timing.cfg_samp_clk_timing(self.rate, sample_mode=single_point)
        ao.timing.cfg_samp_clk_timing(self.rate, source=self.sample_clock, sample_mode=single_point)

    def _commit(self, *tasks) -> None:
        commit = self._constants.TaskMode.TASK_COMMIT
        for task in tasks:
            task.control(commit)

    def _probe(self) -> bool:
        """True when hardware timing is set up (``timing`` auto or hardware), False for software."""
        mode = self.settings.timing
        if mode != "software":
            if not self._hwtsp_offered:
                reason = "the device does not list hardware-timed single point among its sample modes"
                if mode == "hardware":
                    raise PneumoError(f"backend nidaqmx: device {self.device}: {reason}; use backend.nidaqmx.timing=software")
                self.fallback_reason = reason
            else:
                ai, ao = self._create()
                try:
                    self._hardware_timing(ai, ao)
                    self._commit(ai, ao)
                    return True
                except self._Error as exc:
                    code = getattr(exc, "error_code", None)
                    if code == RATE_TOO_FAST_FOR_HWTSP:
                        raise PneumoError(
                            f"backend nidaqmx: device {self.device}: loop.rate {self.rate:g} Hz is too fast for "
                            f"hardware-timed single point ({_one_line(exc)}); lower loop.rate or use "
                            "backend.nidaqmx.timing=software") from None
                    if code not in HWTSP_UNSUPPORTED:
                        raise self._driver_error(exc, "hardware-timed single point set-up failed: ") from None
                    if mode == "hardware":
                        raise PneumoError(
                            f"backend nidaqmx: device {self.device} refuses hardware-timed single point at "
                            f"{self.rate:g} Hz ({_one_line(exc)}); use backend.nidaqmx.timing=software") from None
                    self.fallback_reason = f"{HWTSP_UNSUPPORTED[code]} ({_one_line(exc)})"
                finally:
                    _close_quietly(ao, ai)
        ai, ao = self._create()
        try:
            self._commit(ai, ao)
        except self._Error as exc:
            raise self._driver_error(exc) from None
        finally:
            _close_quietly(ao, ai)
        return False

    def _realtime_calls(self, ai: _Task) -> _WaitForNextSampleClock:
        """DAQmxWaitForNextSampleClock, after turning late errors of the input task into warnings."""
        from nidaqmx._lib import lib_importer

        library = lib_importer.windll
        status = int(library.DAQmxSetRealTimeConvLateErrorsToWarnings(ai._handle, ctypes.c_uint(1)))
        if status < 0:
            raise self._DaqError("DAQmx Set Real Time Convert Late Errors To Warnings failed.", status)
        wait = library.DAQmxWaitForNextSampleClock
        return wait

    def _set_idle_behavior(self, ao) -> None:
        """Outputs at 0 V (every valve closed) whenever the task is not generating, where the device
        allows it: a stopped task then cannot hold a driving command."""
        zero = self._constants.AOIdleOutputBehavior.ZERO_VOLTS
        try:
            ao.ao_channels.all.ao_idle_output_behavior = zero
            self.idle_behavior = "zero volts"
        except self._Error as exc:
            if getattr(exc, "error_code", None) not in PROPERTY_NOT_SUPPORTED:
                raise
            self.idle_behavior = "not supported by the device"

    # -- the Backend interface -----------------------------------------------------------------

    def open(self) -> None:
        """Create and start both tasks, then write the safe state.

        Hardware timing: the output task starts first (armed on the inputs' sample clock, which the
        input task's start sets going); the safe sample is its first write and leaves on the first edge.
        """
        readers, writers = self._nidaqmx.stream_readers, self._nidaqmx.stream_writers
        warning = getattr(self._nidaqmx.errors, "DaqWarning", None)
        if warning is not None:  # late HWTSP writes and waits are warnings the loop counts as missed ticks
            warnings.filterwarnings("ignore", message=r"\s*Warning 20980[12] occurred", category=warning)
        ai, ao = self._create()
        try:
            if self.hardware:
                self._hardware_timing(ai, ao)
                self._set_idle_behavior(ao)
                self._ai = ai
                try:
                    self._wait = self._realtime_calls(ai)
                    self.missed_clock_detection = "DAQmxWaitForNextSampleClock isLate + acquired count"
                except self._Unavailable:
                    # No DAQmx real-time C functions: the blocking HWTSP read paces the loop, and
                    # the acquired-sample count, read before it, tells how many clocks went by.
                    self._wait = None
                    self.missed_clock_detection = "acquired count before each read"
                reader = readers.AnalogMultiChannelReader(ai.in_stream)
                writer = writers.AnalogMultiChannelWriter(ao.out_stream, auto_start=False)
                ao.start()
                ai.start()
            else:
                reader = readers.AnalogMultiChannelReader(ai.in_stream)
                writer = writers.AnalogMultiChannelWriter(ao.out_stream, auto_start=True)
                ai.start()
                ao.start()
            # The buffers match the channels added above (3 in, 4 out) and never change shape:
            # checking them on every tick would cost a driver call each (bench/bench_daq.py).
            reader.verify_array_shape = writer.verify_array_shape = False
            writer.write_one_sample(self._safe_out, timeout=self._timeout)
        except self._Error as exc:
            self._ai = None
            _close_quietly(ao, ai)
            raise self._driver_error(exc, "cannot start: ") from None
        except BaseException:
            self._ai = None
            _close_quietly(ao, ai)
            raise
        self._ai, self._ao, self._reader, self._writer = ai, ao, reader, writer
        self._edges, self._write_edge, self._on_demand = 0, 0, False
        self.close_errors = []

    def wait_for_sample_clock(self) -> int:
        """**real-time** Hardware timing: block until the next sample clock edge; the number of edges
        that passed unseen since the previous wait (0 on time)."""
        if self._wait is None:
            return self._missed_by_count()
        ai = self._ai
        if ai is None:
            raise PneumoError(_NOT_OPEN)
        is_late = self._is_late
        is_late.value = 0
        status = int(self._wait(ai._handle, self._timeout_c, self._is_late_ref))
        if status < 0:
            raise PneumoError(f"nidaqmx wait for the sample clock: DAQmx status {status}")
        self._edges += 1
        if not is_late.value and status != LATE_WARNING:
            return 0
        try:
            acquired = int(ai.in_stream.total_samp_per_chan_acquired)
            missed = max(1, acquired - self._edges)
        except self._Error:
            missed = 1  # isLate says at least one clock was missed
        self._edges += missed
        return missed

    def _next_edge(self) -> None:
        """Block until the next sample clock edge (outside the loop: the safe state's way out)."""
        if self._wait is not None:
            self.wait_for_sample_clock()
        else:  # an HWTSP read returns only once a new sample is in
            self._reader.read_one_sample(self._in, timeout=self._timeout)
            self._edges += 1

    def _missed_by_count(self) -> int:
        """**real-time** Without Wait For Next Sample Clock: samples acquired beyond the one this tick
        is about to read were clocks missed; the read then returns the newest sample at once."""
        ai = self._ai
        if ai is None:
            raise PneumoError(_NOT_OPEN)
        try:
            acquired = ai.in_stream.total_samp_per_chan_acquired
        except self._Error:
            acquired = None
        if type(acquired) is not int or acquired <= self._edges + 1:
            self._edges += 1
            return 0
        missed = acquired - self._edges - 1
        self._edges = acquired
        return missed

    def read(self) -> RawSample:
        """**real-time** One sample of the three inputs, one driver call (hardware timing: the sample
        of the edge just waited for)."""
        try:
            self._reader.read_one_sample(self._in, timeout=self._timeout)
        except self._Error as exc:
            raise PneumoError(f"nidaqmx read: {_one_line(exc)}") from None
        raw = self._raw
        raw.pa_V, raw.pb_V, raw.y_V = self._in.tolist()
        return raw

    def write(self, command: ValveCommand) -> None:
        """**real-time** The four valve voltages, each clamped to [0, the valve's max_voltage]
        (NaN → 0 V, valve closed), one driver call. Hardware timing: output on the next edge."""
        out = self._out
        vmax = self.max_voltages
        u = command.u1
        out[0] = u if 0.0 <= u <= vmax[0] else (vmax[0] if u > vmax[0] else 0.0)
        u = command.u2
        out[1] = u if 0.0 <= u <= vmax[1] else (vmax[1] if u > vmax[1] else 0.0)
        u = command.u3
        out[2] = u if 0.0 <= u <= vmax[2] else (vmax[2] if u > vmax[2] else 0.0)
        u = command.u4
        out[3] = u if 0.0 <= u <= vmax[3] else (vmax[3] if u > vmax[3] else 0.0)
        try:
            self._writer.write_one_sample(out, timeout=self._timeout)
        except self._Error as exc:
            raise PneumoError(f"nidaqmx write: {_one_line(exc)}") from None
        self._write_edge = self._edges

    def safe(self) -> None:
        """Write the profile's safe state (vent: V1, V3 at 0 V and V2, V4 at their max_voltage;
        hold: all 0 V). Under hardware timing it goes in the next sample period (one write per
        sample clock); if that fails, the output task is stopped and the safe state written on demand."""
        if self._ao is None:
            return
        if not self.hardware or self._on_demand:
            self._writer.write_one_sample(self._safe_out, timeout=self._timeout)
            return
        try:
            if self._write_edge == self._edges:
                self._next_edge()
            self._writer.write_one_sample(self._safe_out, timeout=self._timeout)
            self._write_edge = self._edges
        except Exception as exc:
            self.close_errors.append(f"hardware-timed safe write: {_one_line(exc)}")
            self._safe_on_demand()

    def _safe_on_demand(self) -> None:
        """Stop and close the hardware-timed output task, and write the safe state through a fresh
        on-demand task (kept until close: boards hold an output's last value once it is cleared)."""
        ao, self._ao = self._ao, None
        self._on_demand = True
        for step in ("stop", "close"):
            try:
                getattr(ao, step)()
            except Exception as exc:
                self.close_errors.append(f"output task {step}: {_one_line(exc)}")
        try:
            fresh = self._output_task()
            writer = self._nidaqmx.stream_writers.AnalogMultiChannelWriter(fresh.out_stream, auto_start=True)
            self._ao, self._writer = fresh, writer
            writer.write_one_sample(self._safe_out, timeout=self._timeout)
        except Exception as exc:
            self.close_errors.append(f"safe state on demand: {_one_line(exc)}")

    def close(self) -> None:
        """Safe state, then stop and close both tasks; every step is tried even if one fails.

        Hardware timing: the safe sample is written in the next sample period and one more edge is
        waited for, so it has left the board before the output task stops; that task is then
        replaced by an on-demand one that writes the safe state once more (a stopped HWTSP task
        idles at 0 V where the device allows it, which would undo a vent state). Failures are
        collected in ``close_errors`` and reported as one warning, never raised: close runs in a
        ``finally``.
        """
        if self._ai is None and self._ao is None:
            return
        errors = self.close_errors
        if self._ao is not None:
            try:
                self.safe()
                if self.hardware and not self._on_demand:
                    self._next_edge()  # the edge that puts the safe sample out
            except Exception as exc:
                errors.append(f"safe state: {_one_line(exc)}")
            if self.hardware and not self._on_demand:
                self._safe_on_demand()
        ai, ao = self._ai, self._ao
        self._ai = self._ao = None
        for label, task in (("output task", ao), ("input task", ai)):
            if task is None:
                continue
            for step in ("stop", "close"):
                try:
                    getattr(task, step)()
                except Exception as exc:
                    errors.append(f"{label} {step}: {_one_line(exc)}")
        if errors:
            warnings.warn(f"backend nidaqmx: device {self.device}: " + "; ".join(errors), RuntimeWarning, stacklevel=2)

    @property
    def channel_map(self) -> dict[str, str]:
        """Signal → physical channel, as configured."""
        return dict(zip(_SIGNALS, self.inputs + self.outputs))

    @property
    def run_info(self) -> dict:
        """What the run folder records about the board: the timing that ran and why."""
        return {"timing": self.timing_mode, "timing_requested": self.settings.timing, "fallback_reason": self.fallback_reason,
                "sample_clock": self.sample_clock if self.hardware else None, "idle_behavior": self.idle_behavior,
                "missed_clock_detection": self.missed_clock_detection, "device_checks": self.device_checks,
                "safe_voltages": list(self.safe_voltages), "channels": self.channel_map}


def _close_quietly(*tasks) -> None:
    for task in tasks:
        if task is None:
            continue
        try:
            task.close()
        except Exception:
            pass

