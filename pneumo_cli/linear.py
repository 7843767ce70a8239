"""Linear analysis of the sampled closed loop (``pneumo analyze linear``), with python-control.

The loop of a prepared run (profiles → plugins, :func:`pneumo_cli.session.prepare`) is linearised
numerically around an operating point, at the loop's sample time, into discrete
``control.StateSpace`` blocks (dt = the loop period) that are wired into the closed loop and into
loop transfer functions broken at the position and at each pressure measurement:

* **plant** — finite differences of one loop period of :meth:`Plant.advance` from a set state
  (y, v, pa, pb) with the operating command held. Its inputs are the four valves' *flows* at the
  operating pressures, w_i = q_i(u_i, p*), not their voltages: a closed valve sits at its
  dead-zone voltage (1.6 V) while its first flow needs ~2.1–2.4 V, so the voltage jumps where the
  flow does not, and only the flow is a signal a linear model can carry. The dependence of each
  valve's flow on its chamber pressure at the held voltage stays in the plant (∂q/∂p);
* **actuator** — the rig's valve lag (first or second order) and its I/O latency (a shift
  register of ``latency_ticks`` delay states per valve). Both act on each valve alone, so on the
  flow channel as they would on its voltage;
* **sensor chain** — from its own coefficients: the Butterworth sections (direct form II
  transposed) and the observer 4.2.3 applied twice, or the true state (``ideal``);
* **controller** — finite differences of ``controller.step`` on deep copies (its own state is
  never touched), each voltage turned into its valve's flow at the operating pressure; its memory
  (filters, backward differences) is realised from the impulse responses by the eigensystem
  realisation algorithm (Ho–Kalman), so only the states that matter appear.

At stiction (v = 0) a stick/slip mode is not a linear element. ``stiction="sliding"`` (the
default) linearises the piston as sliding: the friction enters with its slope at v → 0⁺ (the
Stribeck curve is flat there, so the slope is the viscous coefficient), and the breakaway level is
a constant force balanced at the operating point. ``stiction="stuck"`` holds the piston (y
constant, v = 0): only the pressure dynamics are left.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Sequence

from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import Estimate, Reference, ValveModel, ValveModelBase

if TYPE_CHECKING:  # numpy is imported where it is used (this module is imported by the CLI's listing)
    import numpy as np

    from pneumo_cli.plant import Plant
    from pneumo_cli.session import Prepared

STICTION = ("sliding", "stuck")
#: Where a loop is broken: the measurement the sensor chain reads.
BREAKS = {"position": "y", "pressure_a": "pa", "pressure_b": "pb"}
#: The velocity at which a piston "sliding at stiction" is linearised (m/s): small enough that the
#: Stribeck slope is the viscous one (to 0.01 %), far above the stick velocity and the perturbations.
SLIDE_AT_REST_M_PER_S = 1e-5
#: Finite-difference steps: position (m), velocity (m/s), acceleration (m/s²), pressure (Pa), flow (kg/s).
STEP = {"y": 1e-7, "v": 1e-7, "a": 1e-4, "p": 10.0, "w": 1e-8}
#: A typical size of each controller input (m, m/s, m/s², Pa, Pa, m), to weigh them alike.
TYPICAL = {"y": 1e-3, "v": 1e-2, "a": 1.0, "pa": 1e4, "pb": 1e4, "r": 1e-3}
#: A pole this close to the unit circle (per tick) is on it: an integrator, not a growing mode (a
#: growth of 1e-4 per tick takes 10 s to e-fold, longer than a run).
MARGINAL = 1e-4
#: Controller memory considered: impulse responses of this many ticks (2N for the Hankel matrices).
MEMORY_TICKS = 24

PLANT_STATES = ("y", "v", "pa", "pb")
ESTIMATES = ("ey", "ev", "ea", "epa", "epb")
FLOWS = ("w1", "w2", "w3", "w4")
COMMANDS = ("wc1", "wc2", "wc3", "wc4")


class LinearError(PneumoError):
    """A loop that cannot be linearised as asked (one line for the user)."""


def require_control():
    """The ``control`` module, or a one-line error saying how to install it."""
    try:
        import control
    except ImportError:
        raise LinearError("linear analysis needs python-control: pip install 'pneumo[analysis]' (or pip install control)") from None
    return control


@dataclass
class OperatingPoint:
    """Where the loop is linearised: the reference held at (y, v, a, j) at time ``t_s``, the plant on
    it with its pressures on the mid-range line 4.3.19 giving the force the motion needs."""

    t_s: float
    y_m: float
    v_m_per_s: float
    a_m_per_s2: float
    j_m_per_s3: float
    pa_Pa: float
    pb_Pa: float
    stiction: str
    note: str = ""
    voltages_V: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    flows_kg_per_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass
class Actuator:
    """Plant-only effects between the controller and the valves (the rig-grade twin's)."""

    latency_ticks: int = 0
    order: int = 0  # 0: none; 1: first-order lag (time_constant_s); 2: second order (bandwidth_Hz, damping)
    time_constant_s: float = 0.0
    bandwidth_Hz: float = 0.0
    damping: float = 0.7


@dataclass
class Margins:
    """Margins of one loop transfer function L (negative-feedback convention, closed loop L/(1+L)).

    ``delay_margin_s``: the extra pure delay that brings L to −1 at a gain crossover,
    phase margin / crossover angular frequency (the smallest over the crossovers; negative where the
    phase margin is). For this sampled loop an extra latency of n ticks adds n·T of delay, so the loop
    becomes unstable at the first n with n·T ≥ the delay margin (``delay_margin_ticks``)."""

    gain_margin_db: float
    phase_margin_deg: float
    delay_margin_s: float
    crossover_hz: float
    phase_crossover_hz: float
    sensitivity_peak: float
    delay_margin_ticks: float
    open_loop_unstable: int  # poles of L outside the unit circle: where > 0, read the margins with Nyquist's count

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Pole:
    z: complex
    frequency_hz: float  # of the equivalent s-plane pole s = ln(z)/T (imaginary part / 2π)
    natural_hz: float    # |s| / 2π
    damping: float       # −Re(s)/|s|

    def as_dict(self) -> dict:
        return {"re": self.z.real, "im": self.z.imag, "abs": abs(self.z), "frequency_hz": self.frequency_hz,
                "natural_hz": self.natural_hz, "damping": self.damping}


@dataclass
class LinearModel:
    """The linearised loop. Every block is a discrete ``control.StateSpace`` with named signals:
    plant ``w1..w4 → y, v, pa, pb, a``; actuator ``wc1..wc4 → w1..w4``; sensor chain
    ``y, pa, pb (, v, a) → ey, ev, ea, epa, epb``; controller ``ey..epb, r → wc1..wc4`` (``r``: the
    reference position). ``closed_loop``: ``r → y, v, pa, pb``; ``loops[name]``: L broken at that
    measurement (:data:`BREAKS`)."""

    dt: float
    operating_point: OperatingPoint
    plant: Any
    actuator: Any
    chain: Any
    controller: Any
    closed_loop: Any
    loops: dict[str, Any]
    actuator_settings: Actuator = field(default_factory=Actuator)

    def with_latency(self, extra_ticks: int):
        """The closed loop with ``extra_ticks`` more I/O latency on every valve (the rig's ``latency_ticks``)."""
        ct = require_control()
        act = copy.copy(self.actuator_settings)
        act.latency_ticks += extra_ticks
        block = ct.ss(*linear_actuator(act, self.dt), self.dt, inputs=list(COMMANDS), outputs=list(FLOWS), name="actuator")
        return ct.interconnect([self.plant, block, self.chain, self.controller], inplist=["r"], outlist=list(PLANT_STATES),
                               check_unused=False)


def latency_margin_ticks(model: LinearModel, limit: int = 60) -> int | None:
    """The fewest extra ticks of I/O latency (on all four valves at once) that make the closed loop
    unstable; for a loop unstable already, minus the fewest ticks of its latency (the backend's and
    the extra) whose removal makes it stable; None if neither happens (stable up to ``limit``
    extra ticks, or unstable even without latency). Unlike the delay margin of one loop, this
    delays the pressure loops too, as a rig's latency does."""
    import numpy as np

    def unstable(n: int) -> bool:
        cl = model.closed_loop if n == 0 else model.with_latency(n)
        return bool(cl.nstates) and float(np.max(np.abs(np.linalg.eigvals(np.asarray(cl.A))))) >= 1.0 + MARGINAL

    if unstable(0):
        for n in range(1, model.actuator_settings.latency_ticks + 1):
            if not unstable(-n):
                return -n
        return None
    for n in range(1, limit + 1):
        if unstable(n):
            return n
    return None


@dataclass
class LinearResult:
    """One variant: its settings, the model, the closed-loop poles and each loop's margins."""

    set: dict[str, Any]
    model: LinearModel
    poles: list[Pole]
    margins: dict[str, Margins]
    stable: bool
    #: The predicted oscillation (see _oscillation_hz): the growing mode's frequency if unstable, else
    #: the position loop's phase crossover; NaN if there is none.
    oscillation_hz: float
    #: Frequency of the least stable closed-loop pole (the fastest-growing one if any is unstable).
    least_stable_pole_hz: float
    spectral_radius: float
    latency_margin_ticks: int | None = None  # see latency_margin_ticks()

    @property
    def limiting_loop(self) -> str:
        """The break nearest its stability boundary in delay: the smallest delay margin of a stable
        loop, the one nearest zero of an unstable loop (where the instability is closest to a cure)."""
        finite = {name: m.delay_margin_s for name, m in self.margins.items() if math.isfinite(m.delay_margin_s)}
        if not finite:
            return "position"
        return min(finite, key=lambda name: abs(finite[name]))

    @property
    def marginal(self) -> bool:
        """A closed-loop pole on the unit circle (within MARGINAL): an integrator, neither decaying nor growing."""
        return self.stable and self.spectral_radius > 1.0 - MARGINAL

    @property
    def statespace(self):
        return self.model.closed_loop

    def as_dict(self) -> dict:
        pos = self.margins["position"]
        out: dict[str, Any] = {"set": self.set, **{k: v for k, v in pos.as_dict().items()}}
        out["stable"] = self.stable
        out["marginal"] = self.marginal
        out["oscillation_hz"] = self.oscillation_hz
        out["least_stable_pole_hz"] = self.least_stable_pole_hz
        out["spectral_radius"] = self.spectral_radius
        out["latency_margin_ticks"] = self.latency_margin_ticks
        out["limiting_loop"] = self.limiting_loop
        out["limiting_delay_margin_s"] = self.margins[self.limiting_loop].delay_margin_s
        out["poles"] = [[p.z.real, p.z.imag] for p in self.poles]
        out["poles_s"] = [p.as_dict() for p in self.poles]
        out["loops"] = {name: m.as_dict() for name, m in self.margins.items()}
        op = self.model.operating_point
        out["operating_point"] = {"t_s": op.t_s, "y_m": op.y_m, "v_m_per_s": op.v_m_per_s, "a_m_per_s2": op.a_m_per_s2,
                                  "pa_Pa": op.pa_Pa, "pb_Pa": op.pb_Pa, "stiction": op.stiction, "note": op.note}
        return out


# ------------------------------------------------------------------------------------------------
# The plant


class _FlowOffsetValve:
    """A valve whose flow is the real model's plus a set offset (kg/s): how a flow input enters
    :meth:`Plant.advance` for the finite differences."""

    api_version: ClassVar[int] = 1
    Params: ClassVar[type] = object

    def __init__(self, valve: ValveModel):
        self.valve = valve
        self.offset = 0.0
        self.max_voltage = valve.max_voltage
        self._flow_at = ValveModelBase.member(valve, "flow_at")

    def voltage_for(self, flow: float, p: float) -> float:
        return self.valve.voltage_for(flow - self.offset, p)

    def flow(self, u: float, p: float) -> float:
        return self.valve.flow(u, p) + self.offset

    def flow_at(self, u: float) -> Callable[[float], float]:
        inner = self._flow_at(u)
        if inner is None:
            return lambda p: self.offset
        return lambda p: inner(p) + self.offset


def _plant_copy(plant: Plant, extra_force: float) -> tuple[Plant, list[_FlowOffsetValve]]:
    """A fresh plant with the real one's valves (behind flow offsets), friction, sub-step and
    integrator, carrying ``extra_force`` more load (the constant that balances the operating point)."""
    from pneumo_cli.plant import Plant

    constants = copy.copy(plant.constants)
    constants.load_force = constants.load_force + extra_force
    valves = [_FlowOffsetValve(v) for v in plant.valves]
    return Plant(constants, valves, plant.friction, plant.substep, plant.integrator), valves


def _friction_force(plant: Plant, v: float, direction: int) -> float:
    return float(plant.friction.sliding_force(v, direction))  # type: ignore[attr-defined]


def linear_plant(plant: Plant, op: OperatingPoint, dt: float):
    """``(A, B, C, D)`` of one loop period of the plant at ``op`` (states y, v, pa, pb; inputs the four
    valve flows; outputs y, v, pa, pb and the acceleration the ideal chain reads)."""
    import numpy as np

    if plant.dynamic:
        raise LinearError("linear analysis needs a static friction model (e.g. stribeck): a dynamic one's bristle state has no sliding slope at rest")
    c = plant.constants
    stuck = op.stiction == "stuck"
    v0 = op.v_m_per_s
    direction = 1 if v0 >= 0.0 else -1
    if not stuck and abs(v0) < SLIDE_AT_REST_M_PER_S:
        v0 = direction * SLIDE_AT_REST_M_PER_S
    y0, pa0, pb0 = op.y_m, op.pa_Pa, op.pb_Pa
    if stuck:
        net = 0.0
    else:
        net = c.external_force(pa0, pb0) - _friction_force(plant, v0, direction)
    lin, valves = _plant_copy(plant, net)
    u = op.voltages_V
    x0 = np.array([y0, 0.0 if stuck else v0, pa0, pb0])

    def advance(x, w):
        for valve, offset in zip(valves, w):
            valve.offset = offset
        lin.reset(float(x[0]), float(x[2]), float(x[3]), float(x[1]))
        if not stuck:
            lin.mode = direction
        lin.advance(u[0], u[1], u[2], u[3], dt)
        if lin.mode != (0 if stuck else direction):
            raise LinearError(f"the plant changed its friction mode within one tick at the operating point (y = {y0 * 1e3:.3f} mm, "
                              f"v = {v0 * 1e3:.3g} mm/s): choose another point or --stiction")
        return np.array([lin.y, lin.v, lin.pa, lin.pb])

    steps = [STEP["y"], STEP["v"], STEP["p"], STEP["p"]]
    zero_w = np.zeros(4)
    A = np.zeros((4, 4))
    for i, h in enumerate(steps):
        if stuck and i == 1:
            continue  # a held piston: v stays 0 whatever it was
        dx = np.zeros(4)
        dx[i] = h
        A[:, i] = (advance(x0 + dx, zero_w) - advance(x0 - dx, zero_w)) / (2 * h)
    B = np.zeros((4, 4))
    for i in range(4):
        dw = np.zeros(4)
        dw[i] = STEP["w"]
        B[:, i] = (advance(x0, dw) - advance(x0, -dw)) / (2 * STEP["w"])
    if stuck:
        A[1, :] = 0.0
        B[1, :] = 0.0
        A[0, :] = [1.0, 0.0, 0.0, 0.0]
        B[0, :] = 0.0
    C = np.vstack([np.eye(4), np.zeros((1, 4))])
    if not stuck:  # the ideal chain's acceleration: the force balance 3.3.18 at the state read
        h = STEP["v"]
        slope = (_friction_force(plant, v0 + h, direction) - _friction_force(plant, v0 - h, direction)) / (2 * h)
        C[4, :] = [0.0, -slope / c.mass, c.area_a / c.mass, -c.area_b / c.mass]
    D = np.zeros((5, 4))
    return A, B, C, D


# ------------------------------------------------------------------------------------------------
# The sensor chain, from its coefficients


def _siso_series(blocks):
    """Cascade SISO ``(A, B, C, D)`` blocks (the first applied first)."""
    import numpy as np

    A = np.zeros((0, 0))
    B = np.zeros((0, 1))
    C = np.zeros((1, 0))
    D = np.ones((1, 1))
    for a2, b2, c2, d2 in blocks:
        n1, n2 = A.shape[0], a2.shape[0]
        A = np.block([[A, np.zeros((n1, n2))], [b2 @ C, a2]])
        B = np.vstack([B, b2 @ D])
        C = np.hstack([d2 @ C, c2])
        D = d2 @ D
    return A, B, C, D


def _observer_block(observer):
    """4.2.3 as discretised in :class:`~pneumo_cli.signals.VelocityObserver`: states (x[k−1], v̂[k−1]),
    v̂[k] = α·v̂[k−1] + (β/dt)·(x[k] − x[k−1])."""
    import numpy as np

    alpha, gain = observer.alpha, observer.beta * observer.inv_dt
    return (np.array([[0.0, 0.0], [-gain, alpha]]), np.array([[1.0], [gain]]),
            np.array([[-gain, alpha]]), np.array([[gain]]))


def _section_block(section):
    """One second-order section, direct form II transposed as :class:`~pneumo_cli.signals.StreamingSos`."""
    import numpy as np

    b0, b1, b2, _a0, a1, a2 = section
    return (np.array([[-a1, 1.0], [-a2, 0.0]]), np.array([[b1 - a1 * b0], [b2 - a2 * b0]]),
            np.array([[1.0, 0.0]]), np.array([[b0]]))


def linear_chain(chain) -> tuple[Any, Any, Any, Any, list[str]]:
    """``(A, B, C, D, inputs)`` of the sensor chain: measurements → (ey, ev, ea, epa, epb). The
    calibration is affine and the simulator inverts it exactly, so it adds nothing."""
    import numpy as np
    from scipy.linalg import block_diag

    if chain.mode == "ideal":
        return np.zeros((0, 0)), np.zeros((0, 5)), np.zeros((5, 0)), np.eye(5), ["y", "v", "a", "pa", "pb"]
    filters = chain.filters or [None, None, None]
    lowpass = [[_section_block(s) for s in f.sections] if f is not None else [] for f in filters]
    # y, v and a share one cascade (the position low-pass, then the observer twice): built once,
    # read after the low-pass, after the first observer and after the second.
    stages = [lowpass[0], [_observer_block(chain.velocity)], [_observer_block(chain.acceleration)]]
    A, B, C, D = _siso_series(stages[0])
    rows_C, rows_D = [C], [D]
    for stage in stages[1:]:
        A2, B2, C2, D2 = _siso_series(stage)
        n1, n2 = A.shape[0], A2.shape[0]
        A = np.block([[A, np.zeros((n1, n2))], [B2 @ rows_C[-1], A2]])
        B = np.vstack([B, B2 @ rows_D[-1]])
        rows_C = [np.hstack([c, np.zeros((1, n2))]) for c in rows_C] + [np.hstack([D2 @ rows_C[-1], C2])]
        rows_D = rows_D + [D2 @ rows_D[-1]]
    pa = _siso_series(lowpass[1])
    pb = _siso_series(lowpass[2])
    Af = block_diag(A, pa[0], pb[0])
    Bf = block_diag(B, pa[1], pb[1])
    n_y, n_a = A.shape[0], pa[0].shape[0]
    Cf = np.zeros((5, Af.shape[0]))
    Df = np.zeros((5, 3))
    for row in range(3):
        Cf[row, :n_y], Df[row, 0] = rows_C[row][0], rows_D[row][0, 0]
    Cf[3, n_y:n_y + n_a], Df[3, 1] = pa[2][0], pa[3][0, 0]
    Cf[4, n_y + n_a:], Df[4, 2] = pb[2][0], pb[3][0, 0]
    return Af, Bf, Cf, Df, ["y", "pa", "pb"]


# ------------------------------------------------------------------------------------------------
# The controller, from its impulse responses


def _era(markov: Sequence[Any], tolerance: float = 1e-7):
    """Eigensystem realisation (Ho–Kalman) of the Markov parameters h[0] = D, h[k] = C·A^(k−1)·B."""
    import numpy as np

    D = markov[0]
    p, m = D.shape
    n = (len(markov) - 1) // 2
    if n < 1:
        return np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), D
    H0 = np.block([[markov[1 + i + j] for j in range(n)] for i in range(n)])
    H1 = np.block([[markov[2 + i + j] for j in range(n)] for i in range(n)])
    U, S, Vt = np.linalg.svd(H0)
    scale = max([float(np.max(np.abs(h))) for h in markov] + [1e-300])
    r = int(np.sum(S > tolerance * scale))
    if r == 0:
        return np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), D
    root = np.sqrt(S[:r])
    Ur, Vr = U[:, :r] / root, Vt[:r, :].T / root
    A = Ur.T @ H1 @ Vr
    B = (root[:, None] * Vt[:r, :])[:, :m]
    C = (U[:, :r] * root)[:p, :]
    return A, B, C, D


def _controller_flows(controller, plant: Plant, op: OperatingPoint, estimate: Estimate, reference: Reference):
    command = controller.step(op.t_s, reference, estimate)
    u = command.as_tuple()
    # Each valve's flow at the pressure the controller was given: the back-solve and the flow then
    # undo each other exactly, on either branch of the flow split; the plant corrects for the
    # difference between the true and the estimated pressure (valve_pressure_slopes).
    pressures = (estimate.pa, estimate.pa, estimate.pb, estimate.pb)
    flows = []
    for valve, ui, p in zip(plant.valves, u, pressures):
        ui = min(max(float(ui), 0.0), float(valve.max_voltage))  # the loop clamps every command
        flows.append(float(valve.flow(ui, p)))
    return u, flows


def leak_jacobian(backend, plant: Plant, op: OperatingPoint):
    """The rig's laminar leaks (``backend.rig.leak``) as rates of the pressures: ṗ_a = −κRT·(g_a·(p_a − P0)
    + g_ab·(p_a − p_b))/V_a and likewise for B (3.3.10 with the leak flows), to first order in the tick."""
    import numpy as np

    J = np.zeros((4, 4))
    leak = getattr(getattr(backend, "rig", None), "leak", None)
    if leak is None:
        return J
    g_a, g_b, g_ab = float(leak.a_kg_per_s_Pa), float(leak.b_kg_per_s_Pa), float(leak.across_kg_per_s_Pa)
    c = plant.constants
    ka, kb = c.krt / c.volume_a(op.y_m), c.krt / c.volume_b(op.y_m)
    J[2, 2], J[2, 3] = -ka * (g_a + g_ab), ka * g_ab
    J[3, 3], J[3, 2] = -kb * (g_b + g_ab), kb * g_ab
    return J


def valve_pressure_slopes(plant: Plant, op: OperatingPoint):
    """∂q_i/∂p of each valve (rows) for the chamber pressures pa, pb (columns) at the held voltages."""
    import numpy as np

    h = STEP["p"]
    G = np.zeros((4, 2))
    for i, (valve, u) in enumerate(zip(plant.valves, op.voltages_V)):
        p, col = (op.pa_Pa, 0) if i < 2 else (op.pb_Pa, 1)
        G[i, col] = (valve.flow(u, p + h) - valve.flow(u, p - h)) / (2 * h)
    return G


def linear_controller(controller, plant: Plant, op: OperatingPoint, warmup_ticks: int = 50):
    """``(A, B, C, D, voltages, flows)``: the controller from the estimates and the reference position
    to the four valve flows at the operating pressures, around ``op`` (deep copies only)."""
    import numpy as np

    est = Estimate(op.y_m, op.v_m_per_s, op.a_m_per_s2, op.pa_Pa, op.pb_Pa)
    ref = Reference(op.y_m, op.v_m_per_s, op.a_m_per_s2, op.j_m_per_s3)
    warm = copy.deepcopy(controller)
    warm.reset()
    u = flows = None
    for _ in range(warmup_ticks):
        u, flows = _controller_flows(warm, plant, op, est, ref)
    assert u is not None and flows is not None
    channels = [("y", STEP["y"]), ("v", STEP["v"]), ("a", STEP["a"]), ("pa", STEP["p"]), ("pb", STEP["p"]), ("r", STEP["y"])]
    length = 2 * MEMORY_TICKS + 1
    responses = np.zeros((length, 4, len(channels)))
    coarse = np.zeros((4, len(channels)))  # the first tick again with steps ten times larger

    def impulse(name: str, step: float, ticks: int):
        runs = []
        for sign in (1.0, -1.0):
            ctrl = copy.deepcopy(warm)
            out = []
            for k in range(ticks):
                e = Estimate(est.y, est.v, est.a, est.pa, est.pb)
                r = Reference(ref.y, ref.v, ref.a, ref.j)
                if k == 0:
                    if name == "r":
                        r.y += sign * step
                    else:
                        setattr(e, name, getattr(e, name) + sign * step)
                out.append(_controller_flows(ctrl, plant, op, e, r)[1])
            runs.append(np.array(out))
        return (runs[0] - runs[1]) / (2 * step)

    for j, (name, h) in enumerate(channels):
        responses[:, :, j] = impulse(name, h, length)
        coarse[:, j] = impulse(name, 10 * h, 1)[0]
    # A controller whose command jumps at the operating point (a relay: PVA's dead-zone compensation
    # at u = 0) has no slope there: its differences grow as the step shrinks. Refuse, not guess.
    chamber = lambda m: np.array([m[0] - m[1], m[2] - m[3]]) * np.array([TYPICAL[name] for name, _ in channels])  # noqa: E731
    fine_c, coarse_c = chamber(responses[0]), chamber(coarse)
    size = max(float(np.max(np.abs(coarse_c))), 1e-300)
    if float(np.max(np.abs(fine_c - coarse_c))) > 0.25 * size:
        raise LinearError(f"the controller's command jumps at this operating point (y = {op.y_m * 1e3:.3f} mm, v = {op.v_m_per_s * 1e3:.3g} mm/s): "
                          "no linear model there (e.g. a dead-zone compensation switching sign); choose another point with --at or --position")
    # Realised in scaled inputs (a typical size of each: the channels span fifteen decades in SI), so
    # that the tolerance of the realisation weighs every channel alike.
    scale = np.array([TYPICAL[name] for name, _ in channels])
    A, B, C, D = _era([responses[k] * scale for k in range(length)])
    B, D = B / scale, D / scale
    return A, B, C, D, tuple(float(x) for x in u), tuple(flows)


# ------------------------------------------------------------------------------------------------
# The actuator: latency and valve lag


def _lag_block(act: Actuator, dt: float):
    """One valve's lag as a sampled SISO block whose output is the lag's mean over the tick (what
    the plant integrates), from the exact solution under a held input."""
    import numpy as np
    from scipy.linalg import expm

    if act.order == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
    if act.order == 1:
        if act.time_constant_s <= 0:
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
        Ac, Bc, Cc = np.array([[-1.0 / act.time_constant_s]]), np.array([[1.0 / act.time_constant_s]]), np.array([[1.0]])
    else:
        wn = 2.0 * math.pi * act.bandwidth_Hz
        Ac = np.array([[0.0, 1.0], [-wn * wn, -2.0 * act.damping * wn]])
        Bc, Cc = np.array([[0.0], [wn * wn]]), np.array([[1.0, 0.0]])
    n = Ac.shape[0]
    # d/dt [x; q; u] = [[Ac, 0, Bc], [Cc, 0, 0], [0, 0, 0]] [x; q; u], q the integral of the output.
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n + 1:], M[n:n + 1, :n] = Ac, Bc, Cc
    E = expm(M * dt)
    return E[:n, :n], E[:n, n + 1:], E[n:n + 1, :n] / dt, E[n:n + 1, n + 1:] / dt


def _delay_block(ticks: int):
    import numpy as np

    if ticks <= 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
    A = np.eye(ticks, k=-1)
    B = np.zeros((ticks, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, ticks))
    C[0, -1] = 1.0
    return A, B, C, np.zeros((1, 1))


def linear_actuator(act: Actuator, dt: float):
    from scipy.linalg import block_diag

    A, B, C, D = _siso_series([_delay_block(act.latency_ticks), _lag_block(act, dt)])
    return block_diag(*[A] * 4), block_diag(*[B] * 4), block_diag(*[C] * 4), block_diag(*[D] * 4)


# ------------------------------------------------------------------------------------------------
# Operating point, assembly, margins


def operating_point(prepared: Prepared, at_s: float | None = None, position_m: float | None = None,
                    velocity_m_per_s: float | None = None, stiction: str = "sliding") -> OperatingPoint:
    """The reference at ``at_s`` (default: halfway through the trajectory's rise, where the piston
    slides; a trajectory without a rise: halfway through the run), or at a given position and velocity; the plant on it, its pressures on the mid-range line (4.3.19) with the force
    the reference's motion needs (M·a + sliding friction; none at rest)."""
    if stiction not in STICTION:
        raise LinearError(f"--stiction {stiction}: expected one of {', '.join(STICTION)}")
    plant = prepared.backend.plant  # type: ignore[attr-defined]
    c = plant.constants
    rise = float(getattr(prepared.trajectory, "rise_end_s", 0.0) or 0.0)
    t = (0.5 * rise if rise > 0 else 0.5 * prepared.duration_s) if at_s is None else float(at_s)
    if not (0.0 <= t <= prepared.duration_s) or not math.isfinite(t):
        raise LinearError(f"--at {at_s}: must lie on the run, 0 to {prepared.duration_s:g} s")
    ref = prepared.trajectory.at(t)
    if position_m is None:  # on the trajectory
        y, v, a, j = ref.y, ref.v, ref.a, ref.j
    else:  # held at a position, moving at a constant velocity (0 by default)
        y, v, a, j = float(position_m), float(velocity_m_per_s or 0.0), 0.0, 0.0
    if not 0.0 < y < c.stroke:
        raise LinearError(f"operating position {y * 1e3:.3f} mm: must lie inside the {c.stroke * 1e3:g} mm stroke")
    note = ""
    if stiction == "stuck":
        if v != 0.0:
            raise LinearError("--stiction stuck: a held piston has v = 0; give --velocity 0 or a time at rest")
        force = 0.0
        note = "stuck: the piston is held (y constant, v = 0); only the pressure dynamics remain"
    else:
        direction = 1 if v >= 0.0 else -1
        v_eff = v if abs(v) >= SLIDE_AT_REST_M_PER_S else direction * SLIDE_AT_REST_M_PER_S
        force = c.mass * a + (_friction_force(plant, v_eff, direction) if abs(v) >= SLIDE_AT_REST_M_PER_S else 0.0)
        if abs(v) < SLIDE_AT_REST_M_PER_S:
            note = ("at rest: linearised as sliding (friction slope at v -> 0+, the viscous coefficient); the breakaway "
                    "force is a constant balanced at the operating point")
    total = c.area_a + c.area_b
    sum_p = c.supply + c.atmosphere
    offset = c.atmosphere * c.area_rod + c.load_force
    pa = (force + offset + sum_p * c.area_b) / total  # 4.3.18 with 4.3.19
    pb = sum_p - pa
    return OperatingPoint(t, y, v, a, j, pa, pb, stiction, note)


def actuator_of(prepared: Prepared, extra_latency_ticks: int = 0, valve_lag_s: float | None = None) -> Actuator:
    """The backend's rig-grade effects (``backend.rig``, when the backend has them), plus the extras."""
    act = Actuator()
    rig = getattr(prepared.backend, "rig", None)
    if rig is not None:
        dyn = getattr(rig, "valve_dynamics", None)
        if dyn is not None:
            act.order = int(getattr(dyn, "order", 0) or 0)
            act.time_constant_s = float(getattr(dyn, "time_constant_s", 0.0) or 0.0)
            act.bandwidth_Hz = float(getattr(dyn, "bandwidth_Hz", 0.0) or 0.0)
            act.damping = float(getattr(dyn, "damping", 0.7) or 0.7)
        act.latency_ticks = int(getattr(rig, "latency_ticks", 0) or 0)
    if extra_latency_ticks < 0:
        raise LinearError(f"--latency {extra_latency_ticks}: expected a whole number of ticks >= 0")
    act.latency_ticks += int(extra_latency_ticks)
    if valve_lag_s is not None:
        if not (valve_lag_s >= 0 and math.isfinite(valve_lag_s)):
            raise LinearError(f"--valve-lag {valve_lag_s}: expected a time constant >= 0 s")
        act.order, act.time_constant_s = (1, float(valve_lag_s)) if valve_lag_s > 0 else (0, 0.0)
    return act


def linearize(prepared: Prepared, op: OperatingPoint, actuator: Actuator | None = None) -> LinearModel:
    """The loop of ``prepared`` linearised at ``op``: blocks, closed loop and broken loops."""
    ct = require_control()
    import numpy as np

    from pneumo_cli.interfaces import BackendBase

    plant = getattr(prepared.backend, "plant", None)
    if plant is None or not BackendBase.member(prepared.backend, "provides_truth"):
        raise LinearError(f"linear analysis needs the simulator's plant, not backend {prepared.system.backend.name!r}")
    dt = prepared.system.loop.period_s
    actuator = actuator or Actuator()
    Ak, Bk, Ck, Dk, volts, flows = linear_controller(prepared.controller, plant, op)
    op.voltages_V = volts
    op.flows_kg_per_s = flows
    K = ct.ss(Ak, Bk, Ck, Dk, dt, inputs=[*ESTIMATES, "r"], outputs=list(COMMANDS), name="controller")
    Ap, Bp, Cp, Dp = linear_plant(plant, op, dt)
    Ap = Ap + leak_jacobian(prepared.backend, plant, op) * dt
    # The controller block gives each valve's flow at the estimated pressure; the plant's valves see
    # the true one, whose effect Ap holds: the estimated pressure enters with the opposite slope.
    G = valve_pressure_slopes(plant, op)
    Bp = np.hstack([Bp, -Bp @ G])
    Dp = np.hstack([Dp, np.zeros((Dp.shape[0], 2))])
    P = ct.ss(Ap, Bp, Cp, Dp, dt, inputs=[*FLOWS, "epa", "epb"], outputs=[*PLANT_STATES, "a"], name="plant")
    Aa, Ba, Ca, Da = linear_actuator(actuator, dt)
    act = ct.ss(Aa, Ba, Ca, Da, dt, inputs=list(COMMANDS), outputs=list(FLOWS), name="actuator")
    As, Bs, Cs, Ds, measured = linear_chain(prepared.chain)

    def chain(broken: str | None):
        names = [f"{m}_in" if m == broken else m for m in measured]
        return ct.ss(As, Bs, Cs, Ds, dt, inputs=names, outputs=list(ESTIMATES), name="chain")

    closed = ct.interconnect([P, act, chain(None), K], inplist=["r"], outlist=list(PLANT_STATES), check_unused=False,
                             name="closed_loop")
    loops = {}
    for name, signal in BREAKS.items():
        G = ct.interconnect([P, act, chain(signal), K], inplist=[f"{signal}_in"], outlist=[signal], check_unused=False)
        loops[name] = -G  # the loop closes as (injected) = (returned): L = −G in the negative-feedback convention
    return LinearModel(dt, op, P, act, chain(None), K, closed, loops, actuator)


def poles_of(model: LinearModel) -> list[Pole]:
    import numpy as np

    dt = model.dt
    out = []
    for z in np.linalg.eigvals(np.asarray(model.closed_loop.A)) if model.closed_loop.nstates else []:
        z = complex(z)
        if abs(z) < 1e-12:
            out.append(Pole(z, math.nan, math.inf, 1.0))
            continue
        s = complex(np.log(z)) / dt
        wn = abs(s)
        out.append(Pole(z, abs(s.imag) / (2 * math.pi), wn / (2 * math.pi), -s.real / wn if wn > 0 else 1.0))
    out.sort(key=lambda p: -abs(p.z))
    return out


def margins_of(loop, dt: float, closed_loop_stable: bool) -> Margins:
    """The margins of one broken loop, signed by the closed loop: each is the distance from this loop
    to the nearest stability boundary reachable at this break, positive when the closed loop is
    stable (how much more delay or gain it takes) and negative when it is not (how much less).

    Delay (phase): an extra delay τ turns each gain crossover ω_i by −ω_i·τ; the closed loop changes
    stability when a crossover reaches −1, at τ_i = ((φ_i + 180°) mod 360°)/ω_i, so the delay margin is
    the smallest τ_i (stable) or −min((−(φ_i + 180°)) mod 360°)/ω_i (unstable); the phase margin is
    that delay times its ω. Gain: at each phase crossover a gain factor 1/|L| reaches −1; the margin
    is the smallest such increase (stable) or decrease (unstable), in dB. The loop's own poles
    outside the unit circle (``open_loop_unstable``) do not change these boundaries, only which side
    of them is stable, which the closed loop's poles tell."""
    ct = require_control()
    import warnings

    import numpy as np

    with warnings.catch_warnings():  # python-control says when it falls back to the frequency-data method
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, _wms = ct.stability_margins(loop, returnall=True)
    unstable = int(np.sum(np.abs(np.linalg.eigvals(np.asarray(loop.A))) > 1.0 + 1e-6)) if loop.nstates else 0
    gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (gm, pm, wpc, wgc))
    nyquist = math.pi / dt
    keep = np.isfinite(pm) & (wgc > 0) & (wgc < nyquist)
    pm, wgc = pm[keep], wgc[keep]
    keep = np.isfinite(gm) & (gm > 0) & (wpc > 0) & (wpc < nyquist)
    gm, wpc = gm[keep], wpc[keep]
    sign = 1.0 if closed_loop_stable else -1.0
    if pm.size == 0:
        pmargin, dmargin, wc = sign * math.inf, sign * math.inf, math.nan
    else:
        turn = np.mod(sign * pm, 360.0)  # degrees of extra lag (stable) or lead (unstable) to reach −1
        i = int(np.argmin(np.radians(turn) / wgc))
        pmargin, wc = sign * float(turn[i]), float(wgc[i])
        dmargin = math.radians(pmargin) / wc
    if gm.size == 0:
        gmargin, wp = sign * math.inf, math.nan
    else:
        db = 20 * np.log10(gm)
        side = db > 0 if closed_loop_stable else db < 0
        if np.any(side):
            candidates = np.where(side)[0]
            i = int(candidates[np.argmin(np.abs(db[candidates]))])
            gmargin, wp = float(db[i]), float(wpc[i])
        else:
            gmargin, wp = sign * math.inf, math.nan
    sm_all = np.atleast_1d(np.asarray(sm, dtype=float))
    ms = 1.0 / float(np.min(sm_all)) if sm_all.size and np.min(sm_all) > 0 else math.inf
    return Margins(gmargin, pmargin, dmargin, wc / (2 * math.pi), wp / (2 * math.pi), ms, dmargin / dt, unstable)


def analyze_model(model: LinearModel, settings: dict[str, Any] | None = None) -> LinearResult:
    poles = poles_of(model)
    radius = max((abs(p.z) for p in poles), default=0.0)
    stable = radius < 1.0 + MARGINAL  # a pole on the unit circle (an integrator) is not a growing mode
    worst = poles[0] if poles else None
    pole_hz = worst.frequency_hz if worst is not None else math.nan
    margins = {name: margins_of(loop, model.dt, stable) for name, loop in model.loops.items()}
    return LinearResult(dict(settings or {}), model, poles, margins, stable, _oscillation_hz(stable, margins, pole_hz), pole_hz, radius,
                        latency_margin_ticks(model))


def _oscillation_hz(stable: bool, margins: dict[str, Margins], pole_hz: float) -> float:
    """Where the loop oscillates: unstable, at the frequency of its fastest-growing mode (the
    oscillation then settles somewhat lower as the valves saturate); stable, at the position loop's
    phase crossover, where it would oscillate once its gain margin is used up."""
    return pole_hz if not stable else margins["position"].phase_crossover_hz


@dataclass
class LinearRequest:
    """What ``pneumo analyze linear`` asks for; the run's fields mean what they mean for ``pneumo sim``."""

    profile: str = "3sd-t"
    ctrl: str | None = None
    traj: str | None = None
    gains: str | None = None
    gain: list[tuple[str, Any]] = field(default_factory=list)
    set: list[tuple[str, Any]] = field(default_factory=list)
    sensors: str | None = None
    at_s: float | None = None
    position_m: float | None = None
    velocity_m_per_s: float | None = None
    stiction: str = "sliding"
    extra_latency_ticks: int = 0
    valve_lag_s: float | None = None
    vary: list[Any] = field(default_factory=list)  # KEY=V1,V2,… (plant-only), as pneumo tune --vary


def variant_sets(vary: list[Any]) -> list[tuple[dict[str, Any], list[tuple[str, Any]]]]:
    """Each combination of the ``--vary`` axes: ({KEY: VALUE}, the plant-only ``--set`` pairs)."""
    import itertools

    from pneumo_cli.tune.plan import parse_vary

    axes = []
    seen = set()
    for item in vary:
        key, values = parse_vary(item)
        if key in seen:
            raise LinearError(f"--vary {key}: that plant value is varied twice")
        seen.add(key)
        axes.append([(key, v) for v in values])
    if not axes:
        return [({}, [])]
    return [({k: v for k, v in combo}, [(f"backend.sim.plant.{k}", v) for k, v in combo]) for combo in itertools.product(*axes)]


def analyze(request: LinearRequest) -> list[LinearResult]:
    """Every variant of ``request`` prepared like a ``pneumo sim`` run, linearised and analysed."""
    from pneumo_cli import session

    require_control()
    results = []
    for settings, plant_sets in variant_sets(request.vary):
        run = session.RunRequest(profile=request.profile, ctrl=request.ctrl, traj=request.traj, gains=request.gains,
                                 gain=list(request.gain), set=[*request.set, *plant_sets], sensors=request.sensors,
                                 open_loop_default=False, allow_hardware=False, plots=False, tick_log=False)
        prepared = session.prepare(run)
        op = operating_point(prepared, request.at_s, request.position_m, request.velocity_m_per_s, request.stiction)
        act = actuator_of(prepared, request.extra_latency_ticks, request.valve_lag_s)
        results.append(analyze_model(linearize(prepared, op, act), settings))
    return results


def frequency_data(loop, dt: float, points: int = 800) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies in Hz up to the Nyquist frequency, the loop's complex response there)."""
    import numpy as np

    f = np.logspace(-1, math.log10(0.4999 / dt), points)
    z = np.exp(1j * 2 * math.pi * f * dt)
    resp = np.array([complex(np.squeeze(loop(zi))) for zi in z])
    return f, resp


def plot(results: list[LinearResult], path: Path) -> Path:
    """Bode (magnitude, phase) and Nyquist of the position loop of every variant, into ``path``."""
    import numpy as np

    from pneumo_cli.plots import _figure, save_figure

    fig = _figure(figsize=(11, 7))
    mag = fig.add_subplot(2, 2, 1)
    phase = fig.add_subplot(2, 2, 3, sharex=mag)
    nyq = fig.add_subplot(1, 2, 2)
    for res in results:
        label = ", ".join(f"{k}={v}" for k, v in res.set.items()) or "nominal"
        f, L = frequency_data(res.model.loops["position"], res.model.dt)
        line, = mag.semilogx(f, 20 * np.log10(np.abs(L)), label=label)
        phase.semilogx(f, np.degrees(np.unwrap(np.angle(L))), color=line.get_color())
        nyq.plot(L.real, L.imag, color=line.get_color(), label=label)
        nyq.plot(L.real, -L.imag, ":", color=line.get_color())
    mag.axhline(0, color="k", lw=0.5)
    phase.axhline(-180, color="k", lw=0.5)
    mag.set_ylabel("|L| (dB)")
    phase.set_ylabel("phase of L (deg)")
    phase.set_xlabel("frequency (Hz)")
    mag.set_title("position loop L, broken at the position measurement")
    nyq.plot([-1], [0], "r+", ms=12)
    nyq.add_patch(__import__("matplotlib.patches", fromlist=["Circle"]).Circle((0, 0), 1, fill=False, lw=0.3, ls="--"))
    nyq.set_xlim(-3, 1)
    nyq.set_ylim(-2, 2)
    nyq.set_aspect("equal")
    nyq.grid(True, lw=0.3)
    nyq.set_title("Nyquist of L near -1 (dotted: negative frequencies)")
    nyq.set_xlabel("Re L")
    nyq.set_ylabel("Im L")
    mag.legend(fontsize=8)
    for ax in (mag, phase):
        ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    return save_figure(fig, Path(path))
