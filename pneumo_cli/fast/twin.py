"""Which plugins have a compiled twin, and their numbers in the kernel's array layouts.

A plugin has a twin when it is exactly one of the built-in classes below (a subclass may change
the law, so it does not inherit the twin), or when it offers ``fast_twin()`` returning
``(law, parameters)``: the name of one of the compiled laws (:data:`VALVE_LAWS`,
:data:`FRICTION_LAWS`, :data:`TRAJECTORY_LAWS`) and its parameters in that law's order (see
docs/fast-path.md). Anything else runs on the plain Python path; :func:`build` says why.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from pneumo_cli.fast import layout as L

VALVE_LAWS = {"bipolynomial": L.BIPOLYNOMIAL, "sectional": L.SECTIONAL, "nozzle": L.NOZZLE, "iso6358": L.ISO6358,
              "ideal": L.IDEAL}
FRICTION_LAWS = ("stribeck", "lugre")
TRAJECTORY_LAWS = {"step": L.TRAJ_STEP, "ramp": L.TRAJ_RAMP, "sine": L.TRAJ_SINE, "hold": L.TRAJ_HOLD}


class NoTwin(Exception):
    """This run has a plugin (or a setting) the compiled kernel does not model."""


@dataclass
class Twin:
    """Everything the kernel needs for one run: configuration, initial state, noise."""

    config: np.ndarray
    kinds: np.ndarray
    valves: np.ndarray
    sos: np.ndarray
    zi: np.ndarray
    filter_state: np.ndarray
    noise: np.ndarray
    state: np.ndarray
    held: np.ndarray
    n_ticks: int
    #: The kernel's third-party controller argument: (compiled step, its parameters, its state);
    #: an uncalled step and empty arrays for a built-in controller.
    controller: tuple = ()


# --- plugins -----------------------------------------------------------------------------------


def _common(valve, row):
    row[L.V_DZ] = valve.dead_zone
    row[L.V_UMAX] = valve.max_voltage
    row[L.V_CAP] = valve.max_flow
    row[L.V_PS] = valve._ps
    row[L.V_P0] = valve._p0
    row[L.V_CHARGING] = 1.0 if valve.charging else 0.0


def _bipolynomial(valve):
    row = np.zeros(L.VALVE_WIDTH)
    _common(valve, row)
    row[6:15] = (valve._a, valve._b, valve._c, valve._d, valve._e, valve._f, valve._g, valve._h, valve._i)
    return "bipolynomial", row


def _sectional(valve):
    row = np.zeros(L.VALVE_WIDTH)
    _common(valve, row)
    row[L.S_PF1], row[L.S_PF0] = valve._pf1, valve._pf0
    row[L.S_L3], row[L.S_L2], row[L.S_L1], row[L.S_L0] = valve._l3, valve._l2, valve._l1, valve._l0
    row[L.S_H1], row[L.S_H0] = valve._h1, valve._h0
    row[L.S_BREAK], row[L.S_U1TOP] = valve.breakpoint, valve._u1_top
    return "sectional", row


def _opening(valve, row):
    _common(valve, row)
    row[L.O_SPAN], row[L.O_INV_SPAN] = valve._span, valve._inv_span
    row[L.O_EXP], row[L.O_LINEAR], row[L.O_INV_EXP] = valve._exponent, 1.0 if valve._linear else 0.0, valve._inv_exponent
    row[L.O_SCALE] = valve.scale


def _nozzle(valve):
    row = np.zeros(L.VALVE_WIDTH)
    _opening(valve, row)
    row[L.N_INV_K], row[L.N_CRIT], row[L.N_CHOKED], row[L.N_SUBSONIC] = (
        valve._inv_k, valve.critical_ratio, valve._choked, valve._subsonic)
    return "nozzle", row


def _iso6358(valve):
    row = np.zeros(L.VALVE_WIDTH)
    _opening(valve, row)
    row[L.I_GAIN], row[L.I_B], row[L.I_INV_1MB], row[L.I_LAM], row[L.I_LAM_SLOPE] = (
        valve._gain, valve._b, valve._inv_1mb, valve.laminar_ratio, valve._lam_slope)
    return "iso6358", row


def _ideal(valve):
    row = np.zeros(L.VALVE_WIDTH)
    _common(valve, row)
    row[L.D_GAIN], row[L.D_INV_GAIN] = valve.gain, valve._inv_gain
    return "ideal", row


def _builtin_valves():
    from pneumo_plugins.valves.bipolynomial import BipolynomialValve
    from pneumo_plugins.valves.ideal import IdealValve
    from pneumo_plugins.valves.iso6358 import Iso6358Valve
    from pneumo_plugins.valves.nozzle import NozzleValve
    from pneumo_plugins.valves.sectional import SectionalValve

    return {BipolynomialValve: _bipolynomial, SectionalValve: _sectional, NozzleValve: _nozzle,
            Iso6358Valve: _iso6358, IdealValve: _ideal}


def valve_twin(valve) -> tuple[int, np.ndarray]:
    extract = _builtin_valves().get(type(valve))
    if extract is not None:
        law, row = extract(valve)
    else:
        offered = getattr(valve, "fast_twin", None)
        if not callable(offered):
            raise NoTwin(f"valve model {type(valve).__name__} has no compiled twin")
        law, params = offered()
        if law not in VALVE_LAWS:
            raise NoTwin(f"valve model {type(valve).__name__}: unknown compiled law {law!r}")
        row = np.zeros(L.VALVE_WIDTH)
        row[: len(params)] = params
    return VALVE_LAWS[law], row


def friction_twin(friction) -> tuple[str, tuple[float, ...]]:
    """(law, (Fc, Fs − Fc, 1/vs, Fv, Fs, stick velocity, σ0, σ1))."""
    from pneumo_plugins.friction import LuGreFriction, StribeckFriction

    if type(friction) is StribeckFriction:
        return "stribeck", (friction.coulomb, friction.excess, friction.inv_vs, friction.viscous,
                            friction.breakaway_force, friction.stick_velocity, 0.0, 0.0)
    if type(friction) is LuGreFriction:
        return "lugre", (friction.coulomb, friction.excess, friction.inv_vs, friction.viscous,
                         friction.breakaway_force, friction.stick_velocity, friction.sigma0, friction.sigma1)
    offered = getattr(friction, "fast_twin", None)
    if not callable(offered):
        raise NoTwin(f"friction model {type(friction).__name__} has no compiled twin")
    law, params = offered()
    if law not in FRICTION_LAWS:
        raise NoTwin(f"friction model {type(friction).__name__}: unknown compiled law {law!r}")
    return law, tuple(float(x) for x in params)


def trajectory_twin(trajectory) -> tuple[int, tuple[float, ...]]:
    from pneumo_plugins.trajectories import CycloidStep, Hold, Ramp, Sine

    kind = type(trajectory)
    if kind is CycloidStep:
        return L.TRAJ_STEP, (trajectory.start, trajectory.height, trajectory.rise)
    if kind is Ramp:
        return L.TRAJ_RAMP, (trajectory.start, trajectory.speed)
    if kind is Sine:
        return L.TRAJ_SINE, (trajectory.centre, trajectory.amplitude, trajectory.omega, trajectory.half_period)
    if kind is Hold:
        return L.TRAJ_HOLD, (trajectory.position,)
    offered = getattr(trajectory, "fast_twin", None)
    if not callable(offered):
        raise NoTwin(f"trajectory {kind.__name__} has no compiled twin")
    law, params = offered()
    if law not in TRAJECTORY_LAWS:
        raise NoTwin(f"trajectory {kind.__name__}: unknown compiled law {law!r}")
    return TRAJECTORY_LAWS[law], tuple(float(x) for x in params)


def _miso(controller, c) -> None:
    from pneumo_plugins.controllers.common import LinearSplit

    k = L
    c[k.K_MASS], c[k.K_FORCE_OFFSET] = controller.mass, controller.force_offset
    c[k.K_AREA_A], c[k.K_AREA_B] = controller.area_a, controller.area_b
    c[k.K_AA_RT], c[k.K_AB_RT], c[k.K_INV_KRT] = controller.aa_rt, controller.ab_rt, controller.inv_krt
    c[k.K_DEAD_A], c[k.K_AB_L_VB0] = controller.dead_a, controller.ab_l_vb0
    ff = controller.friction
    curve = getattr(ff.steady_force, "__self__", None)
    law, params = friction_twin(curve)
    slope_of = getattr(ff.steady_slope, "__self__", None)
    if slope_of is not curve or getattr(type(curve), "steady_slope", None) is not _builtin_slope(curve):
        raise NoTwin("the controller's friction slope is not its Stribeck curve's")
    c[k.K_VTH], c[k.K_FS], c[k.K_FF_OFFSET] = ff.v_th, ff.fs, ff.offset
    c[k.K_FC], c[k.K_EXCESS], c[k.K_INV_VS], c[k.K_FV] = params[0], params[1], params[2], params[3]
    c[k.K_RATE_MODE] = {"numeric": k.RATE_NUMERIC, "sliding": k.RATE_SLIDING, "off": k.RATE_OFF}[ff.mode]
    c[k.K_RATE_INV_DT], c[k.K_RATE_ALPHA], c[k.K_RATE_BETA] = ff.rate.inv_dt, ff.rate.alpha, ff.rate.beta
    split = controller.split
    if not isinstance(split, LinearSplit) or type(split).desired is not LinearSplit.desired:
        raise NoTwin(f"pressure split {type(split).__name__} has no compiled twin")
    c[k.K_PA0], c[k.K_PB0], c[k.K_GA], c[k.K_GB] = split.pa0, split.pb0, split.ga, split.gb


def _distributor(d, c, kinds, valves) -> None:
    """A FlowDistributor: its closed and maximum voltages, and its four valve models (rows 4..7)."""
    from pneumo_plugins.controllers.common import FlowDistributor

    if type(d) is not FlowDistributor:
        raise NoTwin(f"flow distributor {type(d).__name__} has no compiled twin")
    k = L
    c[k.K_CLOSED1], c[k.K_CLOSED2], c[k.K_CLOSED3], c[k.K_CLOSED4] = d.closed1, d.closed2, d.closed3, d.closed4
    c[k.K_UMAX1], c[k.K_UMAX2], c[k.K_UMAX3], c[k.K_UMAX4] = d.umax1, d.umax2, d.umax3, d.umax4
    for j, fn in enumerate((d._vf1, d._vf2, d._vf3, d._vf4)):
        kinds[4 + j], valves[4 + j] = valve_twin(fn.__self__)


def _builtin_slope(curve):
    from pneumo_plugins.friction import LuGreFriction, StribeckFriction

    return {StribeckFriction: StribeckFriction.steady_slope, LuGreFriction: LuGreFriction.steady_slope}.get(
        type(curve), getattr(type(curve), "steady_slope", None))


def controller_twin(controller, c, kinds, valves) -> tuple:
    """Fill the controller's part of the configuration (and its valve rows 4..7); returns the
    kernel's third-party controller argument (see :class:`Twin`)."""
    from pneumo_cli.fast.steps import no_controller
    from pneumo_plugins.controllers.backstepping import BacksteppingController
    from pneumo_plugins.controllers.inverse_dynamics import InverseDynamicsController
    from pneumo_plugins.controllers.open_loop import ClippedSineOpenLoop, ValveStepOpenLoop
    from pneumo_plugins.controllers.pva import PvaController

    kind = type(controller)
    k = L.C_K
    if kind is PvaController:
        c[L.C_CTRL] = L.CTRL_PVA
        c[k:k + 7] = (controller.kp, controller.kv, controller.ka, controller.kvff, controller.kaff, controller.dzc,
                      controller.umax)
    elif kind is ClippedSineOpenLoop:
        c[L.C_CTRL] = L.CTRL_CLIPPED_SINE
        c[k:k + 4] = (controller.amplitude, controller.omega, controller.offset, controller.umax)
    elif kind is ValveStepOpenLoop:
        c[L.C_CTRL] = L.CTRL_VALVE_STEP
        c[k:k + 3] = (controller.valve, controller.voltage, controller.step_at)
    elif kind is InverseDynamicsController or kind is BacksteppingController:
        _miso(controller, c)
        _distributor(controller.distributor, c, kinds, valves)
        if kind is InverseDynamicsController:
            c[L.C_CTRL] = L.CTRL_INVERSE_DYNAMICS
            c[L.K_G1], c[L.K_G2], c[L.K_G3], c[L.K_G4] = controller.lam, controller.ks, controller.lam_a, controller.lam_b
        else:
            c[L.C_CTRL] = L.CTRL_BACKSTEPPING
            c[L.K_G1], c[L.K_G2], c[L.K_G3], c[L.K_G4] = controller.k1, controller.k2, controller.k3, controller.k4
            c[L.K_G5], c[L.K_G6], c[L.K_G6 + 1] = controller.g12, controller.cross_a, controller.cross_b
    else:
        return third_party_controller(controller, c, kinds, valves)
    return no_controller()


def _owner(cls: type, name: str) -> type | None:
    """The class of ``cls``'s MRO that defines ``name``."""
    return next((klass for klass in cls.__mro__ if name in vars(klass)), None)


def third_party_controller(controller, c, kinds, valves) -> tuple:
    """(compiled step, parameters, state) of a controller offering ``fast_step`` (ControllerBase)."""
    from pneumo_cli.fast.steps import CompiledStep, StepError
    from pneumo_cli.interfaces import ControllerBase

    kind = type(controller)
    name = kind.__name__
    offered = ControllerBase.member(controller, "fast_step")
    if offered is None:
        raise NoTwin(f"controller {name} has no compiled twin")
    step = getattr(offered, "__func__", offered)  # a numba function read from an instance comes bound to it
    step_owner, law_owner = _owner(kind, "fast_step"), _owner(kind, "step")
    if step_owner is not None and law_owner is not None and not issubclass(step_owner, law_owner):
        raise NoTwin(f"controller {name} overrides step() of {step_owner.__name__} but not its fast_step")
    output = ControllerBase.member(controller, "fast_output")
    if output == "voltages":
        c[L.C_CTRL] = L.CTRL_COMPILED_VOLTAGES
    elif output == "flows":
        c[L.C_CTRL] = L.CTRL_COMPILED_FLOWS
        _distributor(getattr(controller, "distributor", None), c, kinds, valves)
    else:
        raise NoTwin(f"controller {name}: fast_output must be 'voltages' or 'flows', not {output!r}")
    try:
        compiled = CompiledStep(step)
    except StepError as exc:
        raise NoTwin(f"controller {name}: fast_step {exc}") from None
    params, state = ControllerBase.member(controller, "fast_parameters")()
    try:
        params = np.array(params, dtype=float).reshape(-1)
        state = np.array(state, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise NoTwin(f"controller {name}: fast_parameters() must give two sequences of numbers ({exc})") from None
    return compiled, params, state


def simulator_twin(backend) -> None:
    """The kernel is the simulator backend's plant: a backend has a twin when it is the simulator,
    or a subclass of it that reads and writes as the simulator does (``read``, ``write`` and the
    plant's class untouched). Such a subclass may build or open itself differently: the kernel
    starts from the state ``open()`` left."""
    from pneumo_cli.plant import Plant
    from pneumo_plugins.backends.sim import SimBackend, _SensorNoise

    kind = type(backend)
    name = kind.__name__
    if not issubclass(kind, SimBackend):
        raise NoTwin(f"backend {name} is not the simulator")
    for method in ("read", "write"):
        if getattr(kind, method) is not getattr(SimBackend, method):
            raise NoTwin(f"backend {name} overrides the simulator's {method}()")
    if type(backend.plant) is not Plant:
        raise NoTwin(f"backend {name}: plant {type(backend.plant).__name__} is not the simulator's")
    if backend._noise is not None and type(backend._noise) is not _SensorNoise:
        raise NoTwin(f"backend {name}: sensor noise {type(backend._noise).__name__} is not the simulator's")


def controller_state(controller, c, state) -> None:
    """A built-in model-based controller's own state (its friction feedforward's branch and rate
    estimate) into ``state``; ``c`` is the configuration :func:`controller_twin` filled."""
    ff = controller.friction if _model_based(c) else None
    if ff is not None:
        state[L.S_FF_BRANCH], state[L.S_FF_DERIV] = ff.branch, ff.derivative
        state[L.S_RATE_PREV], state[L.S_RATE_RATE], state[L.S_RATE_PRIMED] = ff.rate.previous, ff.rate.rate, ff.rate.primed


# --- the whole run -----------------------------------------------------------------------------


def build(prepared, n_ticks: int, limits) -> Twin:
    """The twin of a prepared run whose backend has just been opened (the plant reset).
    Raises :class:`NoTwin` naming the first plugin without one."""
    from pneumo_cli.signals import SensorChain

    backend, chain = prepared.backend, prepared.chain
    simulator_twin(backend)
    if type(chain) is not SensorChain:
        raise NoTwin(f"sensor chain {type(chain).__name__} has no compiled twin")
    plant = backend.plant
    c = np.zeros(L.CONFIG_WIDTH)
    kinds = np.zeros(8, dtype=np.int64)
    valves = np.zeros((8, L.VALVE_WIDTH))
    k = plant.constants
    c[L.C_AREA_A], c[L.C_AREA_B], c[L.C_AREA_ROD], c[L.C_STROKE] = k.area_a, k.area_b, k.area_rod, k.stroke
    c[L.C_DEAD_A], c[L.C_DEAD_B], c[L.C_KAPPA], c[L.C_KRT] = k.dead_a, k.dead_b, k.kappa, k.krt
    c[L.C_P0ROD], c[L.C_LOAD], c[L.C_INV_MASS] = k.atmosphere * k.area_rod, k.load_force, 1.0 / k.mass
    law, f = friction_twin(plant.friction)
    if (law == "lugre") != plant.dynamic:
        raise NoTwin("the plant's friction mode does not match its model")
    c[L.C_FC], c[L.C_EXCESS], c[L.C_INV_VS], c[L.C_FV] = f[0], f[1], f[2], f[3]
    c[L.C_SIGMA0], c[L.C_SIGMA1] = f[6], f[7]
    if (plant.breakaway, plant.stick_velocity) != (f[4], f[5]):
        raise NoTwin("the plant's breakaway force or stick velocity is not its friction model's")
    c[L.C_BREAKAWAY], c[L.C_STICK_V], c[L.C_DYNAMIC] = plant.breakaway, plant.stick_velocity, 1.0 if plant.dynamic else 0.0
    c[L.C_INTEGRATOR] = {"rk4": L.INTEGRATOR_RK4, "rk2": L.INTEGRATOR_RK2, "euler": L.INTEGRATOR_EULER}[plant.integrator]
    if plant.generic_only and plant.integrator == "rk2":
        c[L.C_INTEGRATOR] = L.INTEGRATOR_RK2_GENERIC
    period = backend.period
    steps = max(1, int(round(period / plant.substep)))
    c[L.C_STEPS], c[L.C_H] = steps, period / steps
    for j, valve in enumerate(plant.valves):
        kinds[j], valves[j] = valve_twin(valve)
    cal = backend.calibration
    c[L.C_BY_OFF], c[L.C_BY_GAIN] = cal.y_offset, cal.y_gain
    c[L.C_BPA_OFF], c[L.C_BPA_GAIN] = cal.pa_offset, cal.pa_gain
    c[L.C_BPB_OFF], c[L.C_BPB_GAIN] = cal.pb_offset, cal.pb_gain
    mode = chain.mode
    if backend.ideal_sensors != (mode == "ideal") or backend.noisy != (mode == "full"):
        raise NoTwin("the backend's sensor mode is not the chain's")
    c[L.C_SENSORS] = {"ideal": L.SENSORS_IDEAL, "observer": L.SENSORS_OBSERVER, "full": L.SENSORS_FULL}[mode]
    cc = chain.calibration
    c[L.C_CY_GAIN], c[L.C_CY_OFF] = cc.y_gain, cc.y_offset
    c[L.C_CPA_GAIN], c[L.C_CPA_OFF], c[L.C_CPB_GAIN], c[L.C_CPB_OFF] = cc.pa_gain, cc.pa_offset, cc.pb_gain, cc.pb_offset
    if (chain.velocity.alpha, chain.velocity.inv_dt) != (chain.acceleration.alpha, chain.acceleration.inv_dt):
        raise NoTwin("the two observers differ")
    c[L.C_OBS_ALPHA], c[L.C_OBS_INV_DT] = chain.velocity.alpha, chain.velocity.inv_dt
    if chain.filters is not None:
        first = chain.filters[0]
        if any(f.sections != first.sections or f._zi_unit != first._zi_unit for f in chain.filters):
            raise NoTwin("the three low-pass filters differ")
        sos = np.array(first.sections, dtype=float)
        zi = np.array(first._zi_unit, dtype=float)
    else:
        sos = np.zeros((1, 6))
        zi = np.zeros((1, 2))
    c[L.C_NSEC] = sos.shape[0] if chain.filters is not None else 0
    noise = np.zeros((0, 3))
    if backend._noise is not None:
        source = backend._noise
        c[L.C_TONE0], c[L.C_TONE1], c[L.C_TONE2] = source.tone_V
        c[L.C_STEP0], c[L.C_STEP1], c[L.C_STEP2] = source.step
        c[L.C_LSB] = source.lsb
        # The noise does not depend on the state: draw it here, in the plain path's order.
        draws = random.Random()
        draws.setstate(source.rng.getstate())  # a copy: the backend's own draws are advanced after the run
        gauss = draws.gauss
        w0, w1, w2 = source.white_V
        noise = np.array([(gauss(0.0, w0), gauss(0.0, w1), gauss(0.0, w2)) for _ in range(n_ticks)], dtype=float).reshape(-1, 3)
    c[L.C_PERIOD] = period
    c[L.C_UMAX], c[L.C_YMIN], c[L.C_YMAX], c[L.C_PMAX] = limits.umax, limits.y_min, limits.y_max, limits.pressure_max
    umax_each = getattr(limits, "umax_each", None) or (limits.umax,) * 4
    c[L.C_UMAX1], c[L.C_UMAX2], c[L.C_UMAX3], c[L.C_UMAX4] = umax_each
    c[L.C_PY_LOW], c[L.C_PY_HIGH] = getattr(limits, "plausible_y", (-math.inf, math.inf))
    c[L.C_PP_LOW], c[L.C_PP_HIGH] = getattr(limits, "plausible_p", (-math.inf, math.inf))
    c[L.C_RAIL], c[L.C_RAIL_TICKS] = getattr(limits, "rail_V", math.inf), getattr(limits, "rail_ticks", 5)
    traj_kind, traj = trajectory_twin(prepared.trajectory)
    c[L.C_TRAJ] = traj_kind
    c[L.C_T0:L.C_T0 + len(traj)] = traj
    custom = controller_twin(prepared.controller, c, kinds, valves)
    state = np.zeros(L.STATE_WIDTH)
    state[L.S_Y], state[L.S_V], state[L.S_PA], state[L.S_PB], state[L.S_Z] = plant.y, plant.v, plant.pa, plant.pb, plant.z
    state[L.S_MODE] = plant.mode
    held = backend.command
    state[L.S_U1], state[L.S_U2], state[L.S_U3], state[L.S_U4] = held.u1, held.u2, held.u3, held.u4
    if backend._noise is not None:
        state[L.S_PHASE0], state[L.S_PHASE1], state[L.S_PHASE2] = backend._noise.phase
    rig_twin(backend, c, state)
    filter_state = np.zeros((3, sos.shape[0], 2))
    chain_state(chain, state, filter_state)
    controller_state(prepared.controller, c, state)
    if not all(math.isfinite(x) or x in (math.inf, -math.inf) for x in c):
        raise NoTwin("a plugin parameter is not a number")
    return Twin(c, kinds, valves, sos, zi, filter_state, noise, state,
                np.zeros((4, L.HELD_WIDTH)), n_ticks, custom)


def chain_state(chain, state, filter_state) -> None:
    """A settled sensor chain's observers and filters (``sensors.settle``) into the kernel's state;
    nothing for a chain that the first sample will start."""
    if chain.mode == "ideal" or not chain.started:
        return
    state[L.S_STARTED] = 1.0
    state[L.S_VEL_PREV], state[L.S_VEL_VALUE] = chain.velocity.previous, chain.velocity.value
    state[L.S_ACC_PREV], state[L.S_ACC_VALUE] = chain.acceleration.previous, chain.acceleration.value
    if chain.filters is not None:
        for rows, f in zip(filter_state, chain.filters):
            rows[:, :] = np.array(f.state, dtype=float)


def rig_twin(backend, c, state) -> None:
    """The simulator's rig effects (its public ``rig_parameters`` and ``rig_state``, see
    pneumo_cli/rig.py) into the configuration and the state; nothing when it has none."""
    p = backend.rig_parameters
    if p is None:
        return
    rig_state = backend.rig_state
    if len(rig_state.queue) != L.RIG_QUEUE_WIDTH:
        raise NoTwin(f"the rig's command queue holds {len(rig_state.queue)} voltages, the kernel {L.RIG_QUEUE_WIDTH}")
    c[L.C_RIG] = 1.0
    c[L.C_RIG_LATENCY], c[L.C_RIG_LSB], c[L.C_RIG_ORDER] = p.latency_ticks, p.dac_lsb, p.lag_order
    c[L.C_RIG_LAG:L.C_RIG_LAG + 6] = p.lag
    c[L.C_RIG_RATE], c[L.C_RIG_LEAK_A], c[L.C_RIG_LEAK_B], c[L.C_RIG_LEAK_AB] = p.rate_step, p.leak_a, p.leak_b, p.leak_ab
    c[L.C_RIG_PER_SUBSTEP] = 1.0 if p.per_substep else 0.0
    c[L.C_RIG_P0] = backend.constants.atmosphere
    if (int(c[L.C_STEPS]), c[L.C_H]) != (p.substeps, p.substep_s):
        raise NoTwin("the rig's sub-step is not the plant's")
    state[L.S_RIG_UE:L.S_RIG_UE + 4] = rig_state.ue
    state[L.S_RIG_UED:L.S_RIG_UED + 4] = rig_state.ued
    state[L.S_RIG_QUEUE:L.S_RIG_QUEUE + L.RIG_QUEUE_WIDTH] = rig_state.queue


def _model_based(c) -> bool:
    """A built-in model-based controller, whose friction feedforward the kernel carries."""
    return c[L.C_CTRL] in (L.CTRL_INVERSE_DYNAMICS, L.CTRL_BACKSTEPPING)


def write_back(prepared, twin: Twin) -> None:
    """Leave the plain objects as the plain path would: the plant's state, the held command, the
    noise phases, the observers and the controller's friction differentiator."""
    s = twin.state
    plant = prepared.backend.plant
    plant.y, plant.v, plant.pa, plant.pb, plant.z = s[L.S_Y], s[L.S_V], s[L.S_PA], s[L.S_PB], s[L.S_Z]
    plant.mode = int(s[L.S_MODE])
    held = prepared.backend.command
    held.u1, held.u2, held.u3, held.u4 = s[L.S_U1], s[L.S_U2], s[L.S_U3], s[L.S_U4]
    if twin.config[L.C_RIG] != 0.0:
        rig_state = prepared.backend.rig_state
        rig_state.ue[:] = [float(x) for x in s[L.S_RIG_UE:L.S_RIG_UE + 4]]
        rig_state.ued[:] = [float(x) for x in s[L.S_RIG_UED:L.S_RIG_UED + 4]]
        rig_state.queue[:] = [float(x) for x in s[L.S_RIG_QUEUE:L.S_RIG_QUEUE + L.RIG_QUEUE_WIDTH]]
    noise = prepared.backend._noise
    if noise is not None:
        noise.phase[:] = [s[L.S_PHASE0], s[L.S_PHASE1], s[L.S_PHASE2]]
        gauss = noise.rng.gauss
        w0, w1, w2 = noise.white_V
        for _ in range(int(s[L.S_READS])):  # the draws the plain path would have made
            gauss(0.0, w0), gauss(0.0, w1), gauss(0.0, w2)
    chain = prepared.chain
    if chain.mode != "ideal" and s[L.S_STARTED]:
        chain._started = True
        chain.velocity.previous, chain.velocity.value = s[L.S_VEL_PREV], s[L.S_VEL_VALUE]
        chain.acceleration.previous, chain.acceleration.value = s[L.S_ACC_PREV], s[L.S_ACC_VALUE]
        if chain.filters is not None:
            for f, rows in zip(chain.filters, twin.filter_state):
                f.state = [[float(a), float(b)] for a, b in rows]
    ff = prepared.controller.friction if _model_based(twin.config) else None
    if ff is not None and hasattr(ff, "rate"):
        ff.branch, ff.derivative = int(s[L.S_FF_BRANCH]), float(s[L.S_FF_DERIV])
        ff.rate.previous, ff.rate.value, ff.rate.primed = float(s[L.S_RATE_PREV]), float(s[L.S_RATE_RATE]), bool(s[L.S_RATE_PRIMED])
