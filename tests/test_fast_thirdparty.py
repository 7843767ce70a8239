"""A third-party controller's compiled twin (``fast_step``, docs/fast-path.md): written here the
way a plugin author would, once in Python and once as a numba step, installed through a
``*.dist-info`` folder as pip would, and checked against its own plain Python run tick by tick,
on the single-run kernel, through ``pneumo sim`` and through the batch kernel. A step that does
not fit the contract sends the run down the plain path with one line saying why."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("numba")

from pneumo_cli import fast, registry  # noqa: E402
from pneumo_cli.recorder import COLUMNS  # noqa: E402
from pneumo_cli.session import RunRequest, execute, prepare  # noqa: E402
from fast_compare import TIMING, assert_same_log  # noqa: E402


PLUGIN_MODULE = '''
"""Controllers with compiled twins, written from pneumo_cli.interfaces and docs/fast-path.md."""

import math

from numba import njit
from pydantic import BaseModel

from pneumo_cli.interfaces import ValveCommand
from pneumo_plugins.controllers.common import FlowDistributor


@njit(cache=True)
def pid_step(params, state, t, yd, vd, ad, jd, y, v, a, pa, pb, out):
    kp, ki, kd, kff, dt, limit, umax, nan_at = (params[0], params[1], params[2], params[3], params[4], params[5],
                                                  params[6], params[7])
    e = yd - y
    integral = state[0] + ki * e * dt
    if integral > limit:
        integral = limit
    elif integral < -limit:
        integral = -limit
    state[0] = integral
    u = kp * e + integral + kd * (vd - v) + kff * vd
    if t >= nan_at:
        u = math.nan
    if u >= 0.0:
        w = umax if u > umax else u
        out[0] = w
        out[3] = w
        out[1] = 0.0
        out[2] = 0.0
    else:
        w = -u
        w = umax if w > umax else w
        out[0] = 0.0
        out[3] = 0.0
        out[1] = w
        out[2] = w


class Pid:
    """PID on the position error with velocity feedforward, the four valves as one 4-way valve.
    Its own voltage limit (umax) may exceed the valves': the loop's clamp is then what holds."""

    api_version = 1

    class Gains(BaseModel):
        kp: float = 400.0
        ki: float = 300.0
        kd: float = 8.0
        kff: float = 20.0
        limit: float = 1.0
        umax: float = 9.0
        nan_at: float = 1.0e9

    class Settings(BaseModel):
        pass

    fast_step = pid_step

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.gains = gains
        self.dt = dt
        self.command = ValveCommand()
        self.integral = 0.0

    def reset(self):
        self.integral = 0.0

    def fast_parameters(self):
        g = self.gains
        return (g.kp, g.ki, g.kd, g.kff, self.dt, g.limit, g.umax, g.nan_at), (self.integral,)

    def step(self, t, reference, estimate):
        g = self.gains
        e = reference.y - estimate.y
        integral = self.integral + g.ki * e * self.dt
        if integral > g.limit:
            integral = g.limit
        elif integral < -g.limit:
            integral = -g.limit
        self.integral = integral
        u = g.kp * e + integral + g.kd * (reference.v - estimate.v) + g.kff * reference.v
        if t >= g.nan_at:
            u = math.nan
        cmd = self.command
        if u >= 0.0:
            w = g.umax if u > g.umax else u
            cmd.u1 = cmd.u4 = w
            cmd.u2 = cmd.u3 = 0.0
        else:
            w = -u
            w = g.umax if w > g.umax else w
            cmd.u1 = cmd.u4 = 0.0
            cmd.u2 = cmd.u3 = w
        return cmd


@njit
def pressure_step(params, state, t, yd, vd, ad, jd, y, v, a, pa, pb, out):
    mid, gain, kp, kv = params[0], params[1], params[2], params[3]
    swing = kp * (yd - y) + kv * (vd - v)
    out[0] = gain * (mid + swing - pa)
    out[1] = gain * (mid - swing - pb)


class PressureFlow:
    """Chamber pressures pushed apart by the position error; the two desired chamber flows
    go through the four valve models' back-solve (the distribution of 4.3.32-4.3.35)."""

    api_version = 1

    class Gains(BaseModel):
        gain: float = 2.0e-8
        kp: float = 1.0e7
        kv: float = 1.0e5

    class Settings(BaseModel):
        pass

    fast_step = pressure_step
    fast_output = "flows"

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.mid = 0.5 * (system.gas.supply_pressure_Pa + system.gas.atmospheric_pressure_Pa)
        self.gains = gains
        self.distributor = FlowDistributor(valves, self.mid)

    def reset(self):
        pass

    def fast_parameters(self):
        return (self.mid, self.gains.gain, self.gains.kp, self.gains.kv), ()

    def step(self, t, reference, estimate):
        g = self.gains
        swing = g.kp * (reference.y - estimate.y) + g.kv * (reference.v - estimate.v)
        flow_a = g.gain * (self.mid + swing - estimate.pa)
        flow_b = g.gain * (self.mid - swing - estimate.pb)
        return self.distributor.distribute(flow_a, flow_b, estimate.pa, estimate.pb)


@njit
def short_step(params, state, t, out):
    out[0] = 0.0


class WrongSignature(Pid):
    """Its step takes four arguments, not the contract's thirteen."""

    fast_step = short_step


@njit
def untyped_step(params, state, t, yd, vd, ad, jd, y, v, a, pa, pb, out):
    out[0] = "five volts"


class TypingError(Pid):
    """Its step writes a string into the float array."""

    fast_step = untyped_step


def python_step(params, state, t, yd, vd, ad, jd, y, v, a, pa, pb, out):
    out[0] = 0.0


class NotCompiled(Pid):
    """Its step is a plain Python function."""

    fast_step = python_step


@njit
def giving_up_step(params, state, t, yd, vd, ad, jd, y, v, a, pa, pb, out):
    if t >= params[0]:
        raise ValueError("the step gave up")
    out[0] = 2.0
    out[1] = 0.0
    out[2] = 0.0
    out[3] = 2.0


class GivesUp:
    """Fills A and empties B at 2 V, and raises from t = at."""

    api_version = 1

    class Gains(BaseModel):
        at: float = 0.2

    class Settings(BaseModel):
        pass

    fast_step = giving_up_step

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.at = gains.at
        self.command = ValveCommand(2.0, 0.0, 0.0, 2.0)

    def reset(self):
        pass

    def fast_parameters(self):
        return (self.at,), ()

    def step(self, t, reference, estimate):
        if t >= self.at:
            raise ValueError("the step gave up")
        return self.command


class Retuned(Pid):
    """Overrides step() and keeps the parent's fast_step: the twin no longer matches."""

    def step(self, t, reference, estimate):
        return super().step(t, reference, estimate)
'''

ENTRY_POINTS = """
[pneumo.controllers]
tp-pid = tp_controllers:Pid
tp-pressure-flow = tp_controllers:PressureFlow
tp-wrong-signature = tp_controllers:WrongSignature
tp-typing-error = tp_controllers:TypingError
tp-not-compiled = tp_controllers:NotCompiled
tp-retuned = tp_controllers:Retuned
tp-gives-up = tp_controllers:GivesUp
"""


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("site")
    (root / "tp_controllers.py").write_text(textwrap.dedent(PLUGIN_MODULE))
    info = root / "tp_controllers-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tp-controllers\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    return root


@pytest.fixture
def installed(site, monkeypatch):
    monkeypatch.syspath_prepend(str(site))
    registry.clear_cache()
    fast.load_kernel()
    yield site
    sys.modules.pop("tp_controllers", None)
    registry.clear_cache()


def _run(tmp_path, monkeypatch, name, compiled, **request):
    monkeypatch.setenv("PNEUMO_FAST", "always" if compiled else "0")
    request.setdefault("plots", False)
    outcome = execute(prepare(RunRequest(profile="3sd-t", **request)), tmp_path / f"{name}-{compiled}", plots=False)
    return outcome


def _assert_same_log(plain: dict, compiled: dict) -> None:
    assert len(plain["t"]) > 0
    assert_same_log(plain, compiled)


@pytest.mark.parametrize("ctrl, traj, sets", [
    ("tp-pid", "step-20mm", []),
    ("tp-pid", "sine-1hz", [("sensors.mode", "full")]),
    ("tp-pressure-flow", "sine-1hz", []),
    ("tp-pressure-flow", "step-20mm", [("valves.model", "nozzle")]),
])
def test_a_third_party_controller_runs_compiled_and_equals_its_plain_run(installed, tmp_path, monkeypatch, ctrl, traj,
                                                                         sets):
    plain = _run(tmp_path, monkeypatch, ctrl, False, ctrl=ctrl, traj=traj, duration=1.5, set=sets)
    compiled = _run(tmp_path, monkeypatch, ctrl, True, ctrl=ctrl, traj=traj, duration=1.5, set=sets)
    assert plain.metrics["path"] == "python" and compiled.metrics["path"] == "compiled", compiled.metrics.get("plain_reason")
    assert compiled.result.stop_reason == plain.result.stop_reason is None
    _assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())
    for key in ("rmse_mm", "max_error_mm", "sse_mm", "ticks"):
        assert plain.metrics[key] == compiled.metrics[key], key
    log = compiled.result.recorder.as_arrays()
    assert np.ptp(log["y_true"]) > 2e-3, "the controller must move the piston for the comparison to mean something"
    assert plain.metrics["rmse_mm"] < 5.0


def test_the_loops_clamp_and_its_stop_guard_apply_to_a_compiled_step(installed, tmp_path, monkeypatch):
    """The step asks for up to 9 V: the loop clamps to the valves' 5 V on both paths. From t = 0.3 s
    it gives NaN: both paths stop at the same tick, vented."""
    request = dict(ctrl="tp-pid", traj="step-20mm", duration=1.0, gain=[("nan_at", 0.3), ("kp", 20000.0)])
    plain = _run(tmp_path, monkeypatch, "nan", False, **request)
    compiled = _run(tmp_path, monkeypatch, "nan", True, **request)
    assert compiled.metrics["path"] == "compiled", compiled.metrics.get("plain_reason")
    assert compiled.result.stop_reason == plain.result.stop_reason == "controller gave a non-finite valve command"
    assert compiled.result.safe_at_tick == plain.result.safe_at_tick == 301
    _assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())
    u1 = compiled.result.recorder.as_arrays()["u1"]
    assert np.nanmax(u1) == 5.0 and (u1 == 5.0).sum() > 10  # clamped: the step asked for more at the step's start
    held = compiled.prepared.backend.command
    assert (held.u1, held.u2, held.u3, held.u4) == (0.0, 5.0, 0.0, 5.0)


def test_a_compiled_step_that_raises_stops_the_run_at_the_plain_paths_tick(installed, tmp_path, monkeypatch, capfd):
    """numba keeps no exception message through the kernel's call, so the reason says where it
    was; nothing is printed, and the stop is the plain path's: the same tick, vented."""
    request = dict(ctrl="tp-gives-up", traj="step-20mm", duration=1.0)
    plain = _run(tmp_path, monkeypatch, "raise", False, **request)
    compiled = _run(tmp_path, monkeypatch, "raise", True, **request)
    assert compiled.metrics["path"] == "compiled", compiled.metrics.get("plain_reason")
    assert plain.result.stop_reason == "controller raised ValueError: the step gave up"
    assert compiled.result.stop_reason == "controller raised an exception in its compiled fast_step"
    assert compiled.result.ticks == plain.result.ticks == compiled.result.safe_at_tick == plain.result.safe_at_tick
    assert 150 < compiled.result.ticks < 300
    _assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())
    held = compiled.prepared.backend.command
    assert (held.u1, held.u2, held.u3, held.u4) == (0.0, 5.0, 0.0, 5.0)
    printed = capfd.readouterr()
    assert "Traceback" not in printed.err and "Exception ignored" not in printed.err, printed.err


@pytest.mark.parametrize("ctrl, says", [
    ("tp-wrong-signature", "fast_step does not compile as step(params, state, t, y_d"),
    ("tp-typing-error", "fast_step does not compile"),
    ("tp-not-compiled", "fast_step is not a numba @njit function"),
    ("tp-retuned", "Retuned overrides step() of Pid but not its fast_step"),
])
def test_a_step_that_does_not_fit_the_contract_runs_plain_and_says_why(installed, tmp_path, monkeypatch, ctrl, says):
    outcome = _run(tmp_path, monkeypatch, ctrl, True, ctrl=ctrl, traj="step-20mm", duration=0.3)
    assert outcome.metrics["path"] == "python"
    reason = outcome.metrics["plain_reason"]
    assert says in reason and "\n" not in reason and "Traceback" not in reason, reason
    assert outcome.result.stop_reason is None and outcome.result.ticks == 300


def test_a_subclass_of_a_builtin_controller_does_not_inherit_its_twin(tmp_path, monkeypatch):
    from pneumo_plugins.controllers.backstepping import BacksteppingController

    class MyBackstepping(BacksteppingController):
        pass

    monkeypatch.setenv("PNEUMO_FAST", "always")
    prepared = prepare(RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", gains="simulation",
                                  duration=0.2, plots=False))
    prepared.controller.__class__ = MyBackstepping
    outcome = execute(prepared, tmp_path / "sub", plots=False)
    assert outcome.metrics["path"] == "python"
    assert outcome.metrics["plain_reason"] == "controller MyBackstepping has no compiled twin"


def test_a_simulator_subclass_runs_compiled_unless_it_changes_read_or_write(tmp_path, monkeypatch):
    from pneumo_plugins.backends.sim import SimBackend

    class StartsHalfway(SimBackend):  # built and opened differently: the kernel starts from open()'s state
        def open(self):
            super().open()
            self.plant.y = 0.5 * self.plant.constants.stroke

    class Leaky(SimBackend):
        def write(self, command):
            super().write(command)
            self.plant.pa *= 0.999

    def run(kind, compiled):
        monkeypatch.setenv("PNEUMO_FAST", "always" if compiled else "0")
        prepared = prepare(RunRequest(profile="3sd-t", ctrl="pva", traj="step-20mm", duration=0.5, plots=False))
        prepared.backend.__class__ = kind
        return execute(prepared, tmp_path / f"{kind.__name__}-{compiled}", plots=False)

    plain, compiled = run(StartsHalfway, False), run(StartsHalfway, True)
    assert compiled.metrics["path"] == "compiled", compiled.metrics.get("plain_reason")
    assert compiled.result.recorder.as_arrays()["y_true"][0] == pytest.approx(0.5 * 25.4e-3)
    _assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())
    leaky = run(Leaky, True)
    assert leaky.metrics["path"] == "python" and leaky.metrics["plain_reason"] == "backend Leaky overrides the simulator's write()"


def test_third_party_steps_run_in_the_batch_kernel(installed, monkeypatch):
    """run_batch gives the compiled batch kernel one step per call: a group mixing two third-party
    controllers and built-in ones is split, and every outcome equals run_spec's on the plain path."""
    from pneumo_cli.batch import RunSpec, SerialExecutor, run_batch, run_spec

    specs = [
        RunSpec(key="pid-a", ctrl="tp-pid", traj="step-20mm", duration=0.8),
        RunSpec(key="flow", ctrl="tp-pressure-flow", traj="sine-1hz", duration=0.8),
        RunSpec(key="pva", ctrl="pva", traj="step-20mm", duration=0.6),
        RunSpec(key="pid-b", ctrl="tp-pid", traj="sine-2hz", duration=0.7, gain=(("kp", 250.0),)),
        RunSpec(key="pid-nan", ctrl="tp-pid", traj="step-20mm", duration=0.8, gain=(("nan_at", 0.25),)),
        RunSpec(key="wrong", ctrl="tp-wrong-signature", traj="step-20mm", duration=0.3),
    ]
    monkeypatch.setenv("PNEUMO_FAST", "always")
    compiled = run_batch(specs, SerialExecutor())
    assert [o.metrics.get("path") for o in compiled] == ["compiled-batch"] * 5 + ["python"]
    monkeypatch.setenv("PNEUMO_FAST", "0")
    for spec, got in zip(specs, compiled):
        plain = run_spec(spec)
        assert (got.status, got.reason) == (plain.status, plain.reason), spec.key
        for key in ("rmse_mm", "max_error_mm", "sse_mm", "ticks", "stop_reason"):
            assert got.metrics[key] == plain.metrics[key], (spec.key, key)
    assert compiled[4].metrics["stop_reason"] == "controller gave a non-finite valve command"
    assert compiled[0].metrics["rmse_mm"] != compiled[3].metrics["rmse_mm"]


def _sim(site, out, compiled, *args):
    env = {**os.environ, "PNEUMO_FAST": "always" if compiled else "0",
           "PYTHONPATH": os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)}
    ran = subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", *args, "--no-plots", "--json", "--out", str(out)],
                         capture_output=True, text=True, env=env, timeout=300)
    assert ran.returncode == 0, ran.stderr
    assert "Traceback" not in ran.stderr
    with open(out / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return json.loads((out / "metrics.json").read_text()), rows, ran.stderr


def test_pneumo_sim_runs_a_registered_third_party_controller_compiled(site, tmp_path):
    args = ("--ctrl", "tp-pid", "--traj", "sine-1hz", "--duration", "1")
    compiled, fast_rows, _ = _sim(site, tmp_path / "fast", True, *args)
    plain, plain_rows, _ = _sim(site, tmp_path / "plain", False, *args)
    assert compiled["path"] == "compiled" and "plain_reason" not in compiled
    assert plain["path"] == "python" and plain["plain_reason"] == "PNEUMO_FAST=0"
    assert compiled["rmse_mm"] == plain["rmse_mm"] and compiled["ticks"] == plain["ticks"] == 1000
    for a, b in zip(plain_rows, fast_rows, strict=True):
        assert [a[c] for c in COLUMNS if c not in TIMING] == [b[c] for c in COLUMNS if c not in TIMING]
    wrong, _, stderr = _sim(site, tmp_path / "wrong", True, "--ctrl", "tp-typing-error", "--duration", "0.2")
    assert wrong["path"] == "python" and "fast_step does not compile" in wrong["plain_reason"]
