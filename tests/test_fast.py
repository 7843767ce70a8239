"""The compiled fast path against the plain Python path: the same run, tick by tick, bit for bit.

Each case runs once on each path from its own freshly prepared setup; every logged column but the
per-tick timings (measured on each path by its own clock) must be equal, NaN where NaN. The cases
cover every built-in controller, trajectory, valve model, friction model, sensor mode and
integrator, sticking, the end stops, the safe stops and the seeded sensor noise.
"""

from __future__ import annotations

import math
import os

import pytest

pytest.importorskip("numba")

from pneumo_cli import fast  # noqa: E402
from pneumo_cli.executor import Budget, Limits, run_loop  # noqa: E402
from pneumo_cli.recorder import COLUMNS, Recorder  # noqa: E402
from pneumo_cli.session import RunRequest, execute, prepare  # noqa: E402
from fast_compare import TIMING, assert_same_log  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel():
    """Compile (or load from the cache) once for the whole session."""
    return fast.load_kernel()


def _run(tmp_path, name, compiled, **request):
    request.setdefault("plots", False)
    previous = os.environ.get("PNEUMO_FAST")
    os.environ["PNEUMO_FAST"] = "1" if compiled else "0"
    try:
        req = RunRequest(**request)
        outcome = execute(prepare(req), tmp_path / f"{name}-{'fast' if compiled else 'plain'}", plots=False)
    finally:
        if previous is None:
            os.environ.pop("PNEUMO_FAST", None)
        else:
            os.environ["PNEUMO_FAST"] = previous
    assert outcome.metrics["path"] == ("compiled" if compiled else "python"), outcome.metrics.get("plain_reason")
    return outcome


CASES = {
    # controller, trajectory, duration, extra sets
    "backstepping-sine-observer": ("backstepping", "sine-1hz", 1.5, []),
    "backstepping-step-ideal": ("backstepping", "step-20mm", 1.5, [("sensors.mode", "ideal")]),
    "backstepping-ramp-full": ("backstepping", "ramp-5mms", 1.0, [("sensors.mode", "full")]),
    "inverse-dynamics-sine2-full-seed7": ("inverse-dynamics", "sine-2hz", 1.0,
                                          [("sensors.mode", "full"), ("sensors.noise.seed", 7)]),
    "inverse-dynamics-step-nozzle": ("inverse-dynamics", "step-20mm", 1.5, [("valves.model", "nozzle")]),
    "backstepping-sine-iso6358-rk4": ("backstepping", "sine-1hz", 1.0,
                                      [("valves.model", "iso6358"), ("backend.sim.integrator", "rk4")]),
    "inverse-dynamics-step-ideal-valves": ("inverse-dynamics", "step-20mm", 1.0, [("valves.model", "ideal")]),
    "backstepping-step-sectional-v1": ("backstepping", "step-20mm", 1.5, [("valves.v1.model", "sectional")]),
    "backstepping-sine-lugre": ("backstepping", "sine-1hz", 1.0, [("friction.model", "lugre")]),
    "backstepping-step-lugre-rk4-ideal": ("backstepping", "step-20mm", 1.0,
                                          [("friction.model", "lugre"), ("backend.sim.integrator", "rk4"),
                                           ("sensors.mode", "ideal")]),
    "pva-step-observer": ("pva", "step-20mm", 2.0, []),
    "pva-sine-euler-full": ("pva", "sine-1hz", 1.0, [("backend.sim.integrator", "euler"), ("sensors.mode", "full")]),
    "pva-hold-lugre-euler": ("pva", "step-20mm", 1.0, [("friction.model", "lugre"), ("backend.sim.integrator", "euler")]),
    "inverse-dynamics-mean-pressure-sliding": ("inverse-dynamics", "sine-1hz", 1.0, [
        ("controllers.inverse-dynamics.settings.pressure_split", "mean-pressure"),
        ("controllers.inverse-dynamics.settings.mean_pressure", "0.45 MPa"),
        ("controllers.inverse-dynamics.settings.friction_rate", "sliding")]),
    "backstepping-friction-rate-off-cutoff": ("backstepping", "step-20mm", 1.0, [
        ("controllers.backstepping.settings.friction_rate", "off")]),
    "inverse-dynamics-rate-cutoff": ("inverse-dynamics", "step-20mm", 1.0, [
        ("controllers.inverse-dynamics.settings.friction_rate_cutoff", "50 Hz")]),
    "open-loop-end-stops": ("open-loop", None, 3.0, []),
    "open-loop-end-stops-lugre-full": ("open-loop", None, 2.5, [("friction.model", "lugre"), ("sensors.mode", "full")]),
    "valve-step": ("valve-step", None, 0.5, [("controllers.valve-step.settings.valve", 3)]),
    "plant-mismatch-valves": ("backstepping", "sine-1hz", 1.0, [("backend.sim.valve_model", "nozzle"),
                                                                ("backend.sim.plant.load.moving_mass", "2.3 kg")]),
    "hold-trajectory-sticks": ("backstepping", "HOLD", 1.0, []),
}

HOLD = "name: hold-10mm\nkind: hold\nposition: 10 mm\nduration: 2 s\n"


def _hold_file(tmp_path):
    path = tmp_path / "hold-10mm.yaml"
    path.write_text(HOLD, encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_run_equals_plain_run_tick_by_tick(tmp_path, case):
    ctrl, traj, duration, sets = CASES[case]
    if traj == "HOLD":
        traj = _hold_file(tmp_path)
    request = dict(profile="3sd-t", ctrl=ctrl, traj=traj, duration=duration, set=sets)
    if ctrl in ("backstepping", "inverse-dynamics"):
        request["gains"] = "simulation"
    plain = _run(tmp_path, case, False, **request)
    compiled = _run(tmp_path, case, True, **request)
    assert plain.result.stop_reason == compiled.result.stop_reason
    assert plain.result.ticks == compiled.result.ticks
    assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())
    for key in ("rmse_mm", "max_error_mm", "sse_mm", "ticks", "stop_reason", "safe_state"):
        assert plain.metrics[key] == compiled.metrics[key], key


def test_the_cases_reach_sticking_and_both_end_stops(tmp_path):
    """The comparisons above mean something only if the runs go through stick/slip and the stops."""
    stroke = 25.4e-3
    sweep = _run(tmp_path, "sweep", True, profile="3sd-t", ctrl="open-loop", duration=3.0).result.recorder.as_arrays()
    assert (sweep["y_true"] == 0.0).any() and (sweep["y_true"] == stroke).any()
    held = _run(tmp_path, "held", True, profile="3sd-t", ctrl="backstepping", traj=_hold_file(tmp_path),
                gains="simulation", duration=1.0)
    log = held.result.recorder.as_arrays()
    stuck = (log["v_true"] == 0.0) & (log["y_true"] > 0.0) & (log["y_true"] < stroke)
    assert stuck[1:].sum() > 10, "the piston must stick mid-stroke at some ticks"


@pytest.mark.parametrize("sets, reason", [
    ([("loop.stroke_margin", "3 mm")], "outside the stroke limits"),
    ([("loop.pressure_limit", "0.651 MPaa"), ("sensors.mode", "full")], "chamber pressure above the limit"),
    ([("loop.plausibility.position_tolerance", "0 mm"), ("sensors.mode", "full")], "sensor fault: position"),
    ([("loop.plausibility.pressure_tolerance", "0 Pa")], "sensor fault: chamber pressure"),
    # chamber B alone over the limit (A well below it): the guard must look at both chambers
    ([("loop.pressure_limit", "0.651 MPaa"), ("initial.pressure_b", "0.66 MPa"), ("initial.pressure_a", "0.2 MPa")],
     "chamber pressure above the limit"),
])
def test_safe_stops_happen_at_the_same_tick_for_the_same_reason(tmp_path, sets, reason):
    request = dict(profile="3sd-t", ctrl="open-loop", duration=3.0, set=sets)
    plain = _run(tmp_path, "stop", False, **request)
    compiled = _run(tmp_path, "stop", True, **request)
    assert reason in plain.result.stop_reason
    assert compiled.result.stop_reason == plain.result.stop_reason
    assert compiled.result.safe_at_tick == plain.result.safe_at_tick < 3000
    assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())
    held = compiled.prepared.backend.command
    assert (held.u1, held.u2, held.u3, held.u4) == (0.0, 5.0, 0.0, 5.0)  # vented, as the plain path leaves it


def _poisoned(compiled: bool, ctrl: str = "backstepping", state: str = "pa"):
    """A run whose plant starts with a NaN chamber pressure: the guards must stop it at once."""
    prepared = prepare(RunRequest(profile="3sd-t", ctrl=ctrl, traj="step-20mm", duration=0.2, plots=False))
    prepared.backend.open()
    setattr(prepared.backend.plant, state, math.nan)
    limits = Limits(pressure_max=0.7e6)
    budget = Budget(0.5e-3)
    n = 200
    if compiled:
        twin, why = fast.plan(prepared, n, limits)
        assert twin is not None, why
        return fast.run(prepared, twin, None, budget, limits)
    return run_loop(prepared.backend, prepared.chain, prepared.controller, prepared.trajectory, Recorder(), 1e-3, n,
                    budget, limits)


@pytest.mark.parametrize("state", ["pa", "pb"])
def test_a_non_finite_estimate_under_open_loop_reaches_the_estimate_guard_on_both_paths(state):
    """Open loop's commands stay finite whatever it reads, so the command check cannot stop the
    run first: the estimate guard must catch a NaN pressure (not only a NaN position)."""
    plain, compiled = _poisoned(False, "open-loop", state), _poisoned(True, "open-loop", state)
    assert plain.stop_reason == "non-finite sensor estimate"
    assert compiled.stop_reason == plain.stop_reason and compiled.ticks == plain.ticks


def test_a_non_finite_state_stops_both_paths_alike():
    plain, compiled = _poisoned(False), _poisoned(True)
    assert plain.stop_reason is not None and "non-finite" in plain.stop_reason
    assert compiled.stop_reason == plain.stop_reason
    assert compiled.ticks == plain.ticks
    assert_same_log(plain.recorder.as_arrays(), compiled.recorder.as_arrays())


def test_ctrl_c_keeps_every_tick_and_vents(tmp_path):
    def interrupt_at_2000(k):
        if k == 2000:
            raise KeyboardInterrupt

    prepared = prepare(RunRequest(profile="3sd-t", ctrl="backstepping", traj="sine-1hz", duration=4.0, plots=False))
    outcome = execute(prepared, tmp_path / "interrupted", plots=False, on_progress=interrupt_at_2000)
    assert outcome.metrics["path"] == "compiled"
    assert outcome.result.interrupted == "SIGINT" and outcome.result.stop_reason == "interrupted (Ctrl-C)"
    assert outcome.result.ticks == 2000
    lines = (tmp_path / "interrupted" / "log.csv").read_text().splitlines()
    assert len(lines) == 2001  # the header and every tick run
    held = prepared.backend.command
    assert (held.u1, held.u2, held.u3, held.u4) == (0.0, 5.0, 0.0, 5.0)


def test_the_compiled_csv_is_the_recorders_format(tmp_path):
    request = dict(profile="3sd-t", ctrl="pva", traj="step-20mm", duration=0.5)
    plain = _run(tmp_path, "csv", False, **request)
    compiled = _run(tmp_path, "csv", True, **request)
    plain_lines = (plain.folder / "log.csv").read_text().splitlines()
    compiled_lines = (compiled.folder / "log.csv").read_text().splitlines()
    assert plain_lines[0] == compiled_lines[0] == ",".join(COLUMNS)
    assert len(plain_lines) == len(compiled_lines) == 501
    width = len(COLUMNS) - len(TIMING)
    for a, b in zip(plain_lines[1:], compiled_lines[1:]):
        assert a.split(",")[:width] == b.split(",")[:width]
    if fast.kernel_times_ticks():  # timed per tick with the cycle counter, like the plain loop with its timer
        assert compiled.metrics["timing_us"]["median"] > 0 and compiled.metrics["read_us"]["max"] > 0
    else:  # not measured per tick, and not made up
        assert compiled.metrics["timing_us"]["median"] is None


def test_a_plugin_without_a_twin_takes_the_plain_path(tmp_path):
    from pneumo_plugins.controllers.pva import PvaController

    class MyPva(PvaController):  # a subclass may change the law: it does not inherit the twin
        pass

    prepared = prepare(RunRequest(profile="3sd-t", ctrl="pva", traj="step-20mm", duration=0.2, plots=False))
    prepared.controller.__class__ = MyPva
    outcome = execute(prepared, tmp_path / "third-party", plots=False)
    assert outcome.metrics["path"] == "python"
    assert "MyPva" in outcome.metrics["plain_reason"]


def test_a_third_party_valve_can_offer_a_twin():
    """``fast_twin()`` names a compiled law and gives its parameters (docs/fast-path.md)."""
    from pneumo_cli.fast import layout as L
    from pneumo_cli.fast.twin import NoTwin, valve_twin

    class LinearValve:
        def fast_twin(self):
            return "ideal", (0.0, 5.0, 1e-3, 0.65e6, 101325.0, 1.0, 2e-4, 5e3)

    kind, row = valve_twin(LinearValve())
    assert kind == L.IDEAL and row[L.D_GAIN] == 2e-4 and row[L.V_CHARGING] == 1.0

    class Mystery:
        pass

    with pytest.raises(NoTwin, match="Mystery"):
        valve_twin(Mystery())


def test_without_numba_every_run_is_plain(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else real(name, *a))
    monkeypatch.setattr(fast, "_numba_installed", fast._numba_installed.__wrapped__)  # ask again, uncached
    assert "numba is not installed" in fast.disabled_reason()
    prepared = prepare(RunRequest(profile="3sd-t", ctrl="pva", traj="step-20mm", duration=0.1, plots=False))
    twin, why = fast.plan(prepared, 100, Limits())
    assert twin is None and "numba" in why


def test_a_read_only_install_caches_under_the_users_folder(monkeypatch, tmp_path):
    from pathlib import Path

    monkeypatch.setenv("NUMBA_CACHE_DIR", "unset-after-the-test")  # so that teardown restores the real value
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    real_write = Path.write_text

    def read_only(self, *args, **kwargs):
        if self.name == ".pneumo-write-test":
            raise PermissionError(13, "Read-only file system")
        return real_write(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", read_only)
    folder = fast._cache_dir()
    assert folder == tmp_path / "pneumo" / "numba" and folder.is_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == str(folder)


def test_the_batch_kernel_gives_run_specs_outcomes(tmp_path, monkeypatch):
    """run_batch hands what it can to the compiled batch kernel (prange over the cores); the
    outcomes equal run_spec's on the plain path, and the rest still goes to the executor."""
    from pneumo_cli.batch import RunSpec, SerialExecutor, run_batch, run_spec

    specs = [
        RunSpec(key="sine-heavy", ctrl="backstepping", traj="sine-1hz", gains="simulation", duration=1.2,
                plant=(("load.moving_mass", "2.3 kg"),)),
        RunSpec(key="step-full", ctrl="inverse-dynamics", traj="step-20mm", gains="simulation", duration=0.8,
                sensors="full", seed=3),
        RunSpec(key="pva-lugre", ctrl="pva", traj="ramp-5mms", duration=1.0, set=(("friction.model", "lugre"),)),
        RunSpec(key="margin-stop", ctrl="open-loop", duration=2.0, set=(("loop.stroke_margin", "3 mm"),)),
        RunSpec(key="kept", ctrl="pva", traj="step-20mm", duration=0.3, out=str(tmp_path / "kept")),
        RunSpec(key="bad", ctrl="pva", traj="no-such-trajectory", duration=0.3),
        # two candidates of one tuning: they share a prepared base, each with its own controller
        RunSpec(key="gain-a", ctrl="backstepping", traj="sine-2hz", gains="simulation", duration=0.8, gain=(("k1", 40.0),)),
        RunSpec(key="gain-b", ctrl="backstepping", traj="sine-2hz", gains="simulation", duration=0.8, gain=(("k1", 90.0),)),
        RunSpec(key="gain-c", ctrl="backstepping", traj="sine-2hz", gains="experiment", duration=0.8),
    ]
    seen = []
    compiled = run_batch(specs, SerialExecutor(), on_outcome=seen.append)
    assert [o.key for o in compiled] == [s.key for s in specs] and sorted(o.key for o in seen) == sorted(s.key for s in specs)
    batched = [i for i in range(len(specs)) if i not in (4, 5)]
    assert [compiled[i].metrics.get("path") for i in batched] == ["compiled-batch"] * len(batched)
    assert compiled[4].metrics["path"] == "compiled" and compiled[4].folder == str(tmp_path / "kept")
    assert compiled[5].status.value == "error" and "no-such-trajectory" in compiled[5].reason
    monkeypatch.setenv("PNEUMO_FAST", "0")
    for spec, got in ((specs[i], compiled[i]) for i in batched):
        plain = run_spec(spec)
        assert plain.metrics["path"] == "python"
        assert (got.status, got.reason) == (plain.status, plain.reason), spec.key
        for key in ("rmse_mm", "max_error_mm", "sse_mm", "ticks", "stop_reason", "safe_state"):
            assert got.metrics[key] == plain.metrics[key], (spec.key, key)
        assert got.metrics["gain_set"] == plain.metrics["gain_set"]
    assert len({compiled[i].metrics["rmse_mm"] for i in (6, 7, 8)}) == 3  # the gains made a difference
    assert compiled[3].stop_reason and "outside the stroke limits" in compiled[3].stop_reason


def test_no_plots_never_imports_matplotlib(tmp_path):
    import subprocess
    import sys

    code = ("import sys\nfrom pneumo_cli.cli.app import main\nsys.argv = ['pneumo', 'sim', '--ctrl', 'pva', '--traj', "
            f"'step-20mm', '--duration', '0.2', '--no-plots', '--json', '--out', {str(tmp_path / 'r')!r}]\n"
            "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "assert 'matplotlib' not in sys.modules\nprint('ok')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr


def test_a_short_run_in_a_fresh_process_stays_plain_until_it_pays(monkeypatch):
    """PNEUMO_FAST=auto: loading the kernel (~0.5 s) is not worth it for one short run; the third
    simulation of a process (or a long run, or PNEUMO_FAST=always) takes the compiled path."""
    monkeypatch.setattr(fast, "_kernel", None)
    monkeypatch.setattr(fast, "_cold_declined", 0)
    monkeypatch.delenv("PNEUMO_FAST", raising=False)

    def plan(n):
        prepared = prepare(RunRequest(profile="3sd-t", ctrl="pva", traj="step-20mm", duration=0.1, plots=False))
        prepared.backend.open()
        return fast.plan(prepared, n, Limits())

    assert plan(fast.COLD_MIN_TICKS)[0] is not None  # long enough to pay for the load
    first, why = plan(100)
    assert first is None and "short run" in why
    assert plan(100)[0] is None
    assert plan(100)[0] is not None  # the third
    monkeypatch.setattr(fast, "_cold_declined", 0)
    monkeypatch.setenv("PNEUMO_FAST", "always")
    assert plan(100)[0] is not None


def test_compiling_says_so_in_one_line(monkeypatch):
    lines = []
    monkeypatch.setattr(fast, "_kernel", None)
    monkeypatch.setattr(fast, "_cached", lambda folder: False)
    assert fast.load_kernel(lines.append) is not None
    assert len(lines) == 1 and "compiling" in lines[0] and "\n" not in lines[0]
    lines.clear()
    fast.load_kernel(lines.append)  # loaded: nothing more to say
    assert lines == []


# Runs drawn at random (hypothesis), not chosen by the author of the kernel: every plugin option,
# perturbed gains, payloads, start positions, seeds and durations.
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

GAIN_NAMES = {"backstepping": ("k1", "k2", "k3", "k4"), "inverse-dynamics": ("lambda", "ks", "lambda_a", "lambda_b"),
              "pva": ("kp", "kv", "ka")}


@st.composite
def random_runs(draw):
    ctrl = draw(st.sampled_from(["backstepping", "inverse-dynamics", "pva", "open-loop"]))
    traj = draw(st.sampled_from(["sine-1hz", "sine-2hz", "step-20mm", "ramp-5mms"]))
    sets = [
        ("sensors.mode", draw(st.sampled_from(["ideal", "observer", "full"]))),
        ("sensors.noise.seed", draw(st.integers(0, 10_000))),
        ("friction.model", draw(st.sampled_from(["stribeck", "lugre"]))),
        ("backend.sim.integrator", draw(st.sampled_from(["rk2", "rk4", "euler"]))),
        ("backend.sim.valve_model", draw(st.sampled_from(["bipolynomial", "nozzle", "iso6358", "ideal"]))),
        ("backend.sim.plant.load.moving_mass", f"{draw(st.floats(0.8, 3.0)):.4f} kg"),
        ("friction.coulomb", f"{draw(st.floats(1.0, 5.0)):.4f} N"),
    ]
    gains = ()
    if ctrl in GAIN_NAMES:
        chosen = "simulation" if ctrl != "pva" else None
        scale = draw(st.floats(0.5, 1.5))
        name = draw(st.sampled_from(GAIN_NAMES[ctrl]))
        gains = (chosen, name, scale)
    return ctrl, traj, sets, gains, draw(st.floats(0.2, 0.8))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(run=random_runs())
def test_random_runs_agree_bit_for_bit(tmp_path_factory, run):
    from pneumo_cli.session import RunRequest, prepare as prep

    ctrl, traj, sets, gains, duration = run
    request = dict(profile="3sd-t", ctrl=ctrl, traj=traj, set=sets, duration=duration)
    if gains:
        chosen, name, scale = gains
        base = prep(RunRequest(profile="3sd-t", ctrl=ctrl, traj=traj, gains=chosen)).choice.gains_dump
        request["gains"] = chosen
        request["gain"] = [(name, float(base[name]) * scale)]
    tmp = tmp_path_factory.mktemp("random")
    plain = _run(tmp, "r", False, **request)
    compiled = _run(tmp, "r", True, **request)
    assert compiled.result.stop_reason == plain.result.stop_reason
    assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())


def test_a_third_party_friction_and_trajectory_can_offer_twins(tmp_path, monkeypatch):
    """A plugin outside the built-ins runs compiled when its fast_twin names a compiled law, and
    gives the plain path's run when its own code computes that law."""
    from pneumo_plugins.friction import StribeckFriction
    from pneumo_plugins.trajectories import Sine

    class MyFriction(StribeckFriction):
        def fast_twin(self):
            return "stribeck", (self.coulomb, self.excess, self.inv_vs, self.viscous, self.breakaway_force,
                                self.stick_velocity, 0.0, 0.0)

    class MySine(Sine):
        def fast_twin(self):
            return "sine", (self.centre, self.amplitude, self.omega, self.half_period)

    def run(compiled):
        monkeypatch.setenv("PNEUMO_FAST", "always" if compiled else "0")
        prepared = prepare(RunRequest(profile="3sd-t", ctrl="backstepping", traj="sine-1hz", gains="simulation",
                                      duration=0.6, plots=False))
        prepared.backend.plant.friction.__class__ = MyFriction
        prepared.controller.friction.steady_force.__self__.__class__ = MyFriction
        prepared.trajectory.__class__ = MySine
        return execute(prepared, tmp_path / f"third-{compiled}", plots=False)

    plain, compiled = run(False), run(True)
    assert compiled.metrics["path"] == "compiled", compiled.metrics.get("plain_reason")
    assert_same_log(plain.result.recorder.as_arrays(), compiled.result.recorder.as_arrays())


def test_ctrl_c_during_a_compiled_batch_reaches_the_caller_after_the_finished_runs():
    from pneumo_cli.batch import RunSpec, SerialExecutor, run_batch

    specs = [RunSpec(key=f"r{i}", ctrl="pva", traj="step-20mm", duration=0.3) for i in range(12)]
    seen = []

    def on_outcome(outcome):
        seen.append(outcome.key)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch(specs, SerialExecutor(), on_outcome=on_outcome)
    assert seen == ["r0", "r1", "r2"]  # the batch stopped there; what had finished was reported
