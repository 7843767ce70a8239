"""An NI-DAQmx board: three analog inputs (two pressures, the LVDT) and four analog outputs (valves).

Another board is another backend plugin, not a change to the core: this file is the whole of the
NI-specific code. ``nidaqmx`` (the NI Python API) is imported when the backend is built, so pneumo
installs and runs without it (``pip install 'pneumo[nidaqmx]'`` adds it).
"""

from __future__ import annotations

import warnings
from typing import Literal

from pydantic import Field

from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import RawSample, ValveCommand
from pneumo_cli.profiles.quantities import Time, Voltage
from pneumo_cli.profiles.schema import Strict, SystemProfile

_MISSING = "backend nidaqmx: the nidaqmx package is not installed; pip install 'pneumo[nidaqmx]'"

# Profile spelling -> nidaqmx.constants.TerminalConfiguration member (older nidaqmx releases spell
# the differential ones DIFFERENTIAL / PSEUDODIFFERENTIAL).
_TERMINALS = {
    "default": ("DEFAULT",),
    "rse": ("RSE",),
    "nrse": ("NRSE",),
    "diff": ("DIFF", "DIFFERENTIAL"),
    "pseudo_diff": ("PSEUDO_DIFF", "PSEUDODIFFERENTIAL"),
}

VALVE_MIN_V = 0.0
VALVE_MAX_V = 5.0


def _one_line(exc: BaseException) -> str:
    """The first non-empty line of a driver message (DAQmx messages run over several lines)."""
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


class NidaqmxBackend:
    """NI-DAQmx board: pressures A and B and the LVDT on three analog inputs, the four valves
    (V1..V4, 0-5 V) on four analog outputs.

    Channels are named by ``backend.nidaqmx.*``: a short name ("ai0") is taken on ``device``, a full
    one ("Dev2/ai5") as given. ``timing``: ``hardware`` runs both tasks hardware-timed single point
    at the loop rate, the outputs on the input task's sample clock: ``read`` then blocks until the
    next sample clock edge, so the DAQ paces the loop (``realtime_clock`` is True) and a tick that
    misses its edge is a DAQmx error, i.e. a safe stop. ``software`` uses on-demand reads and
    writes and the pneumo real-time clock paces the loop. ``auto`` (the default) tries hardware
    timing and falls back to software timing on a device that refuses it.
    Every command is clamped to [0, 5] V (NaN gives 0 V) before it is written; ``safe`` and
    ``close`` drive the profile's ``loop.safe_state``.
    """

    api_version = 1
    realtime_clock = False  # per instance: True once hardware timing is set up (see __init__)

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
        except ImportError:
            raise PneumoError(_MISSING) from None
        self._nidaqmx = nidaqmx
        self._constants = nidaqmx.constants
        errors = nidaqmx.errors
        self._Error = getattr(errors, "Error", errors.DaqError)  # base of DaqError and DaqNotFoundError
        self.system = system
        self.settings = settings
        self.rate = system.loop.rate_Hz
        self.device = settings.device
        self.inputs = [self._physical(settings.pressure_a), self._physical(settings.pressure_b), self._physical(settings.position)]
        self.outputs = [self._physical(name) for name in (settings.v1, settings.v2, settings.v3, settings.v4)]
        self.input_device = self.inputs[0].split("/", 1)[0] if "/" in self.inputs[0] else self.device
        self.safe_voltages = [0.0, 5.0, 0.0, 5.0] if system.loop.safe_state == "vent" else [0.0, 0.0, 0.0, 0.0]
        self._timeout = settings.timeout_s
        self._ai = None
        self._ao = None
        self._out = [0.0, 0.0, 0.0, 0.0]
        self._raw = RawSample(truth=None)
        self.close_errors: list[str] = []
        # Decide the timing now, so the loop's clock is known before open(): set the tasks up, let
        # the driver verify and reserve them, and release them again.
        self.hardware = self._probe()
        self.realtime_clock = self.hardware
        self.timing_mode = "hardware" if self.hardware else "software"

    # -- set-up -------------------------------------------------------------------------------

    def _physical(self, name: str) -> str:
        return name if "/" in name else f"{self.settings.device}/{name}"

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
            ao = self._nidaqmx.Task()
            for channel in self.outputs:
                ao.ao_channels.add_ao_voltage_chan(channel, min_val=VALVE_MIN_V, max_val=VALVE_MAX_V)
        except self._Error as exc:
            _close_quietly(ao, ai)
            raise PneumoError(f"backend nidaqmx: device {self.device}: {_one_line(exc)}") from None
        return ai, ao

    def _hardware_timing(self, ai, ao) -> None:
        """Hardware-timed single point at the loop rate; the outputs update on the inputs' clock."""
        single_point = self._constants.AcquisitionType.HW_TIMED_SINGLE_POINT
        ai.timing.cfg_samp_clk_timing(self.rate, sample_mode=single_point)
        ao.timing.cfg_samp_clk_timing(self.rate, source=f"/{self.input_device}/ai/SampleClock", sample_mode=single_point)

    def _commit(self, *tasks) -> None:
        commit = self._constants.TaskMode.TASK_COMMIT
        for task in tasks:
            task.control(commit)

    def _probe(self) -> bool:
        """True when hardware timing is set up (``timing`` auto or hardware), False for software."""
        mode = self.settings.timing
        if mode != "software":
            ai, ao = self._create()
            try:
                self._hardware_timing(ai, ao)
                self._commit(ai, ao)
                return True
            except self._Error as exc:
                if mode == "hardware":
                    raise PneumoError(
                        f"backend nidaqmx: device {self.device} refuses hardware-timed single point at "
                        f"{self.rate:g} Hz ({_one_line(exc)}); use backend.nidaqmx.timing=software"
                    ) from None
            finally:
                _close_quietly(ao, ai)
        ai, ao = self._create()
        try:
            self._commit(ai, ao)
        except self._Error as exc:
            raise PneumoError(f"backend nidaqmx: device {self.device}: {_one_line(exc)}") from None
        finally:
            _close_quietly(ao, ai)
        return False

    # -- the Backend interface -----------------------------------------------------------------

    def open(self) -> None:
        """Create and start both tasks, the valves in the safe state.

        Hardware timing: the first (safe) sample is written before the tasks start; the output task
        starts first so that it is armed when the input task starts the shared sample clock.
        """
        ai, ao = self._create()
        try:
            if self.hardware:
                self._hardware_timing(ai, ao)
                ao.write(list(self.safe_voltages), auto_start=False, timeout=self._timeout)
                ao.start()
                ai.start()
            else:
                ai.start()
                ao.start()
                ao.write(list(self.safe_voltages), timeout=self._timeout)
        except self._Error as exc:
            _close_quietly(ao, ai)
            raise PneumoError(f"backend nidaqmx: device {self.device}: cannot start: {_one_line(exc)}") from None
        self._ai, self._ao = ai, ao

    def read(self) -> RawSample:
        """**real-time** One sample of the three inputs. With hardware timing this blocks until the
        next sample clock edge (that wait is the loop's pacing); a sample clock missed since the last
        read is a DAQmx error, which the loop turns into a safe stop."""
        try:
            pa_V, pb_V, y_V = self._ai.read(timeout=self._timeout)
        except self._Error as exc:
            raise PneumoError(f"nidaqmx read: {_one_line(exc)}") from None
        raw = self._raw
        raw.pa_V, raw.pb_V, raw.y_V = pa_V, pb_V, y_V
        return raw

    def write(self, command: ValveCommand) -> None:
        """**real-time** The four valve voltages, each clamped to [0, 5] V (NaN → 0 V, valve closed).
        With hardware timing they are output on the next sample clock edge."""
        out = self._out
        u = command.u1
        out[0] = u if 0.0 <= u <= 5.0 else (5.0 if u > 5.0 else 0.0)
        u = command.u2
        out[1] = u if 0.0 <= u <= 5.0 else (5.0 if u > 5.0 else 0.0)
        u = command.u3
        out[2] = u if 0.0 <= u <= 5.0 else (5.0 if u > 5.0 else 0.0)
        u = command.u4
        out[3] = u if 0.0 <= u <= 5.0 else (5.0 if u > 5.0 else 0.0)
        try:
            self._ao.write(out, timeout=self._timeout)
        except self._Error as exc:
            raise PneumoError(f"nidaqmx write: {_one_line(exc)}") from None

    def safe(self) -> None:
        """Write the profile's safe state (vent: V1, V3 at 0 V and V2, V4 at 5 V; hold: all 0 V)."""
        if self._ao is None:
            return
        self._ao.write(list(self.safe_voltages), timeout=self._timeout)

    def close(self) -> None:
        """Safe state, then stop and close both tasks; every step is tried even if one fails.

        With hardware timing the safe sample only leaves the board on the next sample clock edge,
        so one more input read waits for that edge before the tasks stop. (Most boards hold an
        output's last value once its task has stopped.) Failures are collected in ``close_errors``
        and reported as a warning, never raised: close runs in the executor's ``finally``.
        """
        ai, ao = self._ai, self._ao
        self._ai = self._ao = None
        if ai is None and ao is None:
            return
        errors: list[str] = []
        if ao is not None:
            try:
                ao.write(list(self.safe_voltages), timeout=self._timeout)
                if self.hardware and ai is not None:
                    ai.read(timeout=self._timeout)
            except Exception as exc:
                errors.append(f"safe state: {_one_line(exc)}")
        for label, task in (("output task", ao), ("input task", ai)):
            if task is None:
                continue
            for step in ("stop", "close"):
                try:
                    getattr(task, step)()
                except Exception as exc:
                    errors.append(f"{label} {step}: {_one_line(exc)}")
        self.close_errors = errors
        if errors:
            warnings.warn(f"backend nidaqmx: device {self.device}: " + "; ".join(errors), RuntimeWarning, stacklevel=2)

    @property
    def channel_map(self) -> dict[str, str]:
        """Signal → physical channel, as configured."""
        names = ("pressure_a", "pressure_b", "position", "v1", "v2", "v3", "v4")
        return dict(zip(names, self.inputs + self.outputs))


def _close_quietly(*tasks) -> None:
    for task in tasks:
        if task is None:
            continue
        try:
            task.close()
        except Exception:
            pass

