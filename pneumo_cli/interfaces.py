"""The plugin contracts and the small value types that cross the 1 kHz loop.

This module is the whole contract between pneumo and a plugin; ``docs/design.md`` explains it.
For each plugin kind:

* a ``Protocol`` (:class:`ValveModel`, :class:`FrictionModel` with its :class:`StaticFriction`
  and :class:`DynamicFriction` variants, :class:`Controller`, :class:`Backend`,
  :class:`Trajectory`) lists the members a plugin **must** have. ``ClassVar`` members are
  checked on the class when the registry loads it, the other data members on the instance when
  it is built, methods by name and by how many positional arguments they take;
* a base class (:class:`ValveModelBase`, :class:`FrictionModelBase`, :class:`ControllerBase`,
  :class:`BackendBase`, :class:`TrajectoryBase`) holds the **optional** members with their
  defaults. A plugin may inherit from it, or define none of them: the core reads every optional
  member through ``<Base>.member(plugin, name)``, which falls back to the default.

The registry derives every check from these declarations (:data:`CONTRACTS`, :func:`contract_for`);
there is no second table. Methods marked **real-time** are called once per tick inside the loop:
they must not allocate more than a few small objects, must use Python floats (never numpy
scalars) and must do no I/O. Each plugin kind has an interface version; the registry refuses a
plugin built for another one.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, ClassVar, Protocol, Sequence, runtime_checkable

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
    Optional members: :class:`ValveModelBase`.
    """

    api_version: ClassVar[int]
    Params: ClassVar[type[BaseModel]]
    #: V: the highest voltage the valve takes; the controllers clamp their commands to it.
    max_voltage: float

    def flow(self, u: float, p: float) -> float:
        """**real-time** Mass flow (kg/s, ≥ 0) at voltage ``u`` (V) and chamber pressure ``p`` (Pa)."""
        ...

    def voltage_for(self, flow: float, p: float) -> float:
        """**real-time** Voltage (V) that gives mass flow ``flow`` (kg/s) at chamber pressure ``p`` (Pa)."""
        ...


@runtime_checkable
class FrictionModel(Protocol):
    """Friction between piston and cylinder: what every friction model has.

    Built as ``cls(friction, params)``: the profile's
    :class:`~pneumo_cli.profiles.schema.FrictionProfile` and an instance of ``cls.Params``.
    A *static* model (``dynamic = False``) satisfies :class:`StaticFriction`: it gives the sliding
    friction and the plant handles stick/slip with ``breakaway_force``; a *dynamic* model
    (``dynamic = True``) satisfies :class:`DynamicFriction`: it carries an internal state the
    plant integrates. Optional members: :class:`FrictionModelBase`.
    """

    api_version: ClassVar[int]
    Params: ClassVar[type[BaseModel]]
    dynamic: ClassVar[bool]
    #: N: the static friction Fs; a stuck piston stays stuck while |F_ext| ≤ this (3.5.1).
    breakaway_force: float

    def steady_force(self, v: float) -> float:
        """**real-time** Friction (N) opposing steady sliding at velocity ``v`` (0 at v = 0); the
        controllers' friction feedforward (4.3.17)."""
        ...


@runtime_checkable
class StaticFriction(FrictionModel, Protocol):
    """A friction model without state (``dynamic = False``)."""

    def sliding_force(self, v: float, direction: float) -> float:
        """**real-time** Friction (N) while sliding in ``direction`` (±1) at velocity ``v``; valid
        at v = 0 at the instant of breakaway. The plant's equation of motion (3.3.18)."""
        ...


@runtime_checkable
class DynamicFriction(FrictionModel, Protocol):
    """A friction model with an internal state z (``dynamic = True``), e.g. LuGre."""

    def bristle_rate(self, z: float, v: float) -> float:
        """**real-time** dz/dt at state ``z`` and velocity ``v``."""
        ...

    def force(self, z: float, dz: float, v: float) -> float:
        """**real-time** Friction (N) at state ``z``, its rate ``dz`` and velocity ``v``."""
        ...


@runtime_checkable
class Controller(Protocol):
    """A position controller.

    Built as ``cls(system, gains, settings, valves, friction, dt)``: the resolved system profile,
    an instance of ``cls.Gains``, an instance of ``cls.Settings``, the four valve models (the
    controller's own copy of the plant's, for back-solving), the friction model and the loop
    period in seconds. Named gain sets live in the profiles, not in the class.
    Optional members: :class:`ControllerBase`.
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

    Built as ``cls(system, settings, start_position=y0)``: the resolved system profile, an
    instance of ``cls.Settings`` and the reference's position at t = 0 (m, or None). ``write``
    on a simulator advances the plant by one loop period with the command held.
    ``realtime_clock`` True means the backend paces the loop (its ``read`` or its
    ``wait_for_sample_clock`` blocks until the next hardware sample). Optional members
    (``provides_truth``, ``drives_hardware``, ``wait_for_sample_clock``, ``input_range_V``,
    ``fallback_reason``, ``run_info``, ``skip``): :class:`BackendBase`.
    """

    api_version: ClassVar[int]
    Settings: ClassVar[type[BaseModel]]
    realtime_clock: bool

    def open(self) -> None:
        """Connect and put the system in its initial state; called once before the first tick."""
        ...

    def read(self) -> RawSample:
        """**real-time** One sample of the three sensors."""
        ...

    def write(self, command: ValveCommand) -> None:
        """**real-time** Apply the four valve voltages."""
        ...

    def safe(self) -> None:
        """Drive the valves to the profile's safe state."""
        ...

    def close(self) -> None:
        """Release the hardware; called once, also after a fault."""
        ...


@runtime_checkable
class Trajectory(Protocol):
    """A reference motion, given analytically. Built as ``cls(params)``.

    ``duration_s`` is the default run length, ``rise_end_s`` the end of the initial rise (errors
    before it are excluded from the maximum error), ``ends_at_rest`` whether a steady-state error
    is meaningful. Optional members: :class:`TrajectoryBase`.
    """

    api_version: ClassVar[int]
    Params: ClassVar[type[BaseModel]]
    duration_s: float
    rise_end_s: float
    ends_at_rest: bool

    def at(self, t: float) -> Reference:
        """**real-time** The desired motion at time ``t`` (s)."""
        ...

# ----------------------------------------------------------------------------------------------
# Optional members and their defaults
# ----------------------------------------------------------------------------------------------


class _Defaults:
    """Base of the classes holding a kind's optional members. A plugin may inherit from one; the
    core asks :meth:`member` instead of probing the plugin with ``getattr``."""

    @classmethod
    def optional_members(cls) -> tuple[str, ...]:
        """The optional members this base declares (its public attributes, methods included)."""
        seen: list[str] = []
        for klass in reversed(cls.__mro__):
            if klass in (object, _Defaults):
                continue
            for name in vars(klass):
                if not name.startswith("_") and name not in ("member", "optional_members") and name not in seen:
                    seen.append(name)
        return tuple(seen)

    @classmethod
    def member(cls, plugin: object, name: str) -> Any:
        """``plugin.name`` if the plugin defines it, else this base's default (a method bound to
        ``plugin``). Only declared optional members can be asked for."""
        if name not in cls.optional_members():
            raise AttributeError(f"{name!r} is not an optional member declared by {cls.__name__}")
        try:
            return getattr(plugin, name)
        except AttributeError:
            default = getattr(cls, name)
            return partial(default, plugin) if callable(default) else default


class ValveModelBase(_Defaults):
    """Optional members of a valve model."""

    def flow_at(self, u: float) -> Callable[[float], float] | None:
        """``p -> flow(u, p)`` with the voltage held, for the plant's integrator (which evaluates it
        a few dozen times per tick at one voltage). A model may specialise it (fold the voltage
        into its coefficients once) and may answer ``None`` for a valve shut at every pressure."""
        return partial(self.flow, u)  # type: ignore[attr-defined]


class FrictionModelBase(_Defaults):
    """Optional members of a friction model."""

    #: m/s: a sliding piston slower than this, with |F_ext| ≤ breakaway_force, sticks (static models).
    stick_velocity: float = 1e-6

    def steady_slope(self, v: float) -> float:
        """∂F/∂v of ``steady_force`` at ``v`` ≠ 0, for the derivative of the friction
        feedforward (4.3.30, 4.4.22). Default: a central difference with a 1e-6 m/s step."""
        h = 1e-6
        force = self.steady_force  # type: ignore[attr-defined]
        return (force(v + h) - force(v - h)) / (2.0 * h)

    def stribeck_terms(self) -> tuple[float, float, float, float] | None:
        """``(Fc, Fs − Fc, 1/vs, Fv)`` if ``sliding_force`` is exactly the Stribeck curve of 3.5.1
        (:func:`pneumo_cli.physics.stribeck_friction`), so that the plant may inline it; else None."""
        return None


class ControllerBase(_Defaults):
    """Optional members of a controller: its compiled twin for the fast path (docs/fast-path.md).

    A controller that sets ``fast_step`` runs in the compiled kernel whenever the rest of the run
    has twins too; without it the run takes the plain Python loop."""

    #: A numba ``@njit`` function, the compiled twin of ``step``, as a class attribute:
    #: ``fast_step(params, state, t, y_d, v_d, a_d, j_d, y, v, a, pa, pb, out) -> None``.
    #: ``params`` and ``state`` are the float64 arrays of :meth:`fast_parameters` (``state`` is the
    #: step's own, kept from tick to tick), ``t`` the time, then the reference and the estimate as
    #: ``step`` sees them, and ``out`` a float64 array of four: the valve voltages u1..u4, or (with
    #: ``fast_output = "flows"``) the desired chamber flows in ``out[0]``, ``out[1]``. It is counted
    #: only on the class that defines ``step`` or a subclass of it: a subclass that overrides
    #: ``step`` alone runs plain.
    fast_step: ClassVar[Callable[..., None] | None] = None
    #: ``"voltages"``: ``fast_step`` writes u1..u4. ``"flows"``: it writes the desired chamber flows
    #: ṁ_a, ṁ_b (kg/s) and the kernel turns them into voltages as the controller's ``distributor``
    #: (a ``pneumo_plugins.controllers.common.FlowDistributor``) does (4.3.32–4.3.35, 3.4.3).
    fast_output: ClassVar[str] = "voltages"

    def fast_parameters(self) -> tuple[Sequence[float], Sequence[float]]:
        """``(params, state)``: the numbers ``fast_step`` reads and its state's initial values,
        asked for after ``reset()``. Default: none of either."""
        return (), ()


class BackendBase(_Defaults):
    """Optional members of a backend (capabilities: absent means the default here)."""

    #: True if ``read`` fills ``RawSample.truth`` (a simulator); the ``ideal`` sensor mode needs it.
    provides_truth: bool = False
    #: True on the class of a backend that moves a real plant: only ``pneumo run`` may use it,
    #: ``pneumo sim`` refuses it.
    drives_hardware: bool = False
    #: With ``realtime_clock`` True: a method that blocks until the board's next sample clock and
    #: returns how many clocks passed unseen (0 when on time); the loop counts those as missed.
    wait_for_sample_clock: Callable[[], int] | None = None
    #: V: the inputs' ADC rail; an input pinned there for several ticks is a sensor fault.
    input_range_V: float | None = None
    #: Why the backend runs differently from what its settings asked (e.g. software timing on a
    #: board that refused hardware timing), for the run's metrics; None when it does not.
    fallback_reason: str | None = None
    #: A dict for ``metrics.json`` ``backend`` (the timing that ran, and why); None: just the name.
    run_info: dict | None = None
    #: True when ``read`` may be called before t = 0 with the plant at rest and no time passing (a
    #: simulator): the session then settles the sensor chain on it (``sensors.settle``).
    settles_at_rest: bool = False

    def skip(self, ticks: int) -> None:
        """The real-time loop missed ``ticks`` ticks: a simulator advances its plant through them
        with the last command held. Default: nothing (on hardware, time passes by itself)."""


class TrajectoryBase(_Defaults):
    """Optional members of a trajectory (none yet)."""


#: The contract of each plugin kind: the Protocol its classes must satisfy and the base class
#: holding its optional members. The registry checks against exactly this.
CONTRACTS: dict[str, tuple[type, type[_Defaults]]] = {
    "controllers": (Controller, ControllerBase),
    "valve_models": (ValveModel, ValveModelBase),
    "friction_models": (FrictionModel, FrictionModelBase),
    "backends": (Backend, BackendBase),
    "trajectories": (Trajectory, TrajectoryBase),
}


def contract_for(kind: str, cls: object) -> type:
    """The Protocol a plugin class of ``kind`` must satisfy: for a friction model the static or
    dynamic variant, chosen by its ``dynamic`` flag."""
    if kind == "friction_models":
        return DynamicFriction if getattr(cls, "dynamic", False) is True else StaticFriction
    return CONTRACTS[kind][0]
