"""The plugin contracts and the small value types that cross the 1 kHz loop.

Methods marked **real-time** are called once per tick inside the loop: they must not allocate more
than a few small objects, must use Python floats (never numpy scalars) and must do no I/O.
Each plugin kind has an interface version; the registry refuses a plugin built for another one.
"""

from __future__ import annotations

from typing import ClassVar, Protocol, runtime_checkable

from pydantic import BaseModel

API_VERSIONS: dict[str, int] = {
    "controllers": 1,
    "valve_models": 1,
    "friction_models": 1,
    "backends": 1,
    "trajectories": 1,
}


class Reference:
    """Desired motion at one instant: position (m), velocity (m/s), acceleration (m/s²), jerk (m/s³)."""

    __slots__ = ("y", "v", "a", "j")

    def __init__(self, y: float = 0.0, v: float = 0.0, a: float = 0.0, j: float = 0.0):
        self.y = y
        self.v = v
        self.a = a
        self.j = j


class Estimate:
    """What the controller knows of the plant at one tick (SI units, absolute pressures).

    The sensor chain owns one instance and updates it in place every tick.
    """

    __slots__ = ("y", "v", "a", "pa", "pb")

    def __init__(self, y: float = 0.0, v: float = 0.0, a: float = 0.0, pa: float = 0.0, pb: float = 0.0):
        self.y = y
        self.v = v
        self.a = a
        self.pa = pa
        self.pb = pb


class RawSample:
    """One read of the backend: sensor voltages, and the true state where the backend knows it.

    ``truth`` is an :class:`Estimate` on a simulator and ``None`` on hardware.
    """

    __slots__ = ("pa_V", "pb_V", "y_V", "truth")

    def __init__(self, pa_V: float = 0.0, pb_V: float = 0.0, y_V: float = 0.0, truth: Estimate | None = None):
        self.pa_V = pa_V
        self.pb_V = pb_V
        self.y_V = y_V
        self.truth = truth


class ValveCommand:
    """Voltages of the four valves: u1 charges A, u2 exhausts A, u3 charges B, u4 exhausts B."""

    __slots__ = ("u1", "u2", "u3", "u4")

    def __init__(self, u1: float = 0.0, u2: float = 0.0, u3: float = 0.0, u4: float = 0.0):
        self.u1 = u1
        self.u2 = u2
        self.u3 = u3
        self.u4 = u4

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.u1, self.u2, self.u3, self.u4)


class NoParams(BaseModel):
    """For plugins that take no parameters."""

    model_config = {"extra": "forbid", "frozen": True}


@runtime_checkable
class ValveModel(Protocol):
    """Mass flow of one 2-way valve.

    Built as ``cls(valve, params, gas, charging)``: ``valve`` the profile's
    :class:`~pneumo_cli.profiles.schema.ValveProfile`, ``params`` an instance of ``cls.Params``,
    ``gas`` the :class:`~pneumo_cli.profiles.schema.GasProfile`, ``charging`` True for a valve that
    fills its chamber from the supply (V1, V3) and False for one that exhausts it (V2, V4).
    """

    api_version: ClassVar[int]
    Params: ClassVar[type[BaseModel]]

    def flow(self, u: float, p: float) -> float:
        """**real-time** Mass flow (kg/s, ≥ 0) at voltage ``u`` (V) and chamber pressure ``p`` (Pa)."""
        ...

    def voltage_for(self, flow: float, p: float) -> float:
        """**real-time** Voltage (V) that gives mass flow ``flow`` (kg/s) at chamber pressure ``p`` (Pa)."""
        ...


@runtime_checkable
class FrictionModel(Protocol):
    """Friction between piston and cylinder.

    Built as ``cls(friction, params)``. A *static* model (``dynamic = False``) gives the sliding
    friction and lets the plant handle stick/slip with ``breakaway_force``; a *dynamic* model
    (``dynamic = True``) carries an internal state the plant integrates.
    """

    api_version: ClassVar[int]
    Params: ClassVar[type[BaseModel]]
    dynamic: ClassVar[bool]
    breakaway_force: float

    def steady_force(self, v: float) -> float:
        """**real-time** Friction (N) opposing steady sliding at velocity ``v`` ≠ 0 (sign of ``v``)."""
        ...


@runtime_checkable
class Controller(Protocol):
    """A position controller.

    Built as ``cls(system, gains, settings, valves, friction, dt)``: the resolved system profile,
    an instance of ``cls.Gains``, an instance of ``cls.Settings``, the four valve models (the
    controller's own copy of the plant's, for back-solving), the friction model and the loop
    period in seconds. ``cls.gain_sets`` is not needed: named sets live in the profiles.
    """

    api_version: ClassVar[int]
    Gains: ClassVar[type[BaseModel]]
    Settings: ClassVar[type[BaseModel]]

    def reset(self) -> None:
        """Forget all internal state (filters, previous values)."""
        ...

    def step(self, t: float, reference: Reference, estimate: Estimate) -> ValveCommand:
        """**real-time** The valve voltages for this tick."""
        ...


@runtime_checkable
class Backend(Protocol):
    """Where the loop reads sensors and writes valve voltages.

    Built as ``cls(system, settings, initial_position)``. ``write`` on a simulator advances the
    plant by one loop period with the command held.
    """

    api_version: ClassVar[int]
    Settings: ClassVar[type[BaseModel]]
    realtime_clock: ClassVar[bool]

    def open(self) -> None: ...

    def read(self) -> RawSample:
        """**real-time**"""
        ...

    def write(self, command: ValveCommand) -> None:
        """**real-time**"""
        ...

    def safe(self) -> None:
        """Drive the valves to the profile's safe state."""
        ...

    def close(self) -> None: ...

    # Optional: ``skip(ticks)`` — the real-time loop missed ``ticks`` ticks; a simulator advances
    # its plant through them with the last command held (hardware needs nothing: time passes).
    # Optional capabilities the core reads with getattr (absent means False / None):
    # ``drives_hardware`` — a real plant: ``pneumo sim`` refuses the backend, only ``pneumo run`` uses it.
    # ``provides_truth`` — ``read`` fills ``RawSample.truth`` (a simulator); needed by sensors.mode ideal.
    # ``wait_for_sample_clock()`` — with ``realtime_clock`` True: block until the board's next sample
    #   clock and return how many clocks passed unseen (0 on time); the loop counts those as missed.
    # ``input_range_V`` — the ADC rail: an input pinned there for several ticks is a sensor fault.
    # ``run_info`` — a dict for metrics.json ``backend`` (the timing that ran, and why).


@runtime_checkable
class Trajectory(Protocol):
    """A reference motion, given analytically. Built as ``cls(params)``.

    ``duration_s`` is the default run length, ``rise_end_s`` the end of the initial rise (errors
    before it are excluded from the maximum error), ``ends_at_rest`` whether a steady-state error
    is meaningful.
    """

    api_version: ClassVar[int]
    Params: ClassVar[type[BaseModel]]
    duration_s: float
    rise_end_s: float
    ends_at_rest: bool

    def at(self, t: float) -> Reference:
        """**real-time**"""
        ...
