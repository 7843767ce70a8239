"""The identification experiments (thesis 3.4.1, 3.5) run through the run machinery."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence


from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants
from pneumo_cli.identify.valves import CHAMBER_OF_VALVE
from pneumo_cli.session import OPEN_LOOP



DEFAULT_VOLTAGES = (1.8, 2.0, 2.2, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)


def _run(profile: str, sets: list, duration: float, out: Path, ctrl: str | None = OPEN_LOOP, note: dict | None = None,
         sensors: str | None = None, backend: str | None = None, traj: str | None = None) -> Path:
    """One experiment run through the run machinery of ``pneumo run`` (``session.prepare`` and
    ``execute``): the backend's safety, the safe state at the end, every sample logged. On a
    backend other than the simulator the loop is paced in real time."""
    from pneumo_cli.session import RunRequest, execute, prepare

    request = RunRequest(profile=profile, ctrl=ctrl, traj=traj, set=list(sets), duration=duration, out=out, plots=False,
                         sensors=sensors, backend=backend)
    prepared = prepare(request)
    if note:
        prepared.resolved["experiment"] = note
    realtime = (backend or prepared.system.backend.name) != "sim"
    outcome = execute(prepared, out, realtime=realtime, plots=False)
    if outcome.result.stop_reason is not None:
        raise PneumoError(f"{out}: the experiment stopped early: {outcome.result.stop_reason} (the valves are in the safe state; the samples so far are in {out / 'log.csv'})")
    return outcome.folder


def _held_reference(constants: PlantConstants, fraction: float, duration: float) -> list[tuple[str, Any]]:
    """The ``hold`` trajectory at ``fraction`` of the stroke for ``duration`` s: the reference of an
    experiment whose controller ignores it, inside any rig's stroke (the profile's own trajectory
    may be made for a longer one)."""
    return [("trajectory.position", fraction * constants.stroke), ("trajectory.duration", duration)]


@dataclass(frozen=True)
class Experiment:
    """Where and on what an identification experiment runs: one run folder per run under ``out``,
    the ``profile`` with ``sets`` applied, on the simulator unless ``backend`` names another
    (``nidaqmx``: a rig, paced in real time), with ``sensors`` as the runs' sensors.mode."""

    out: str | Path
    profile: str = "3sd-t"
    sets: Sequence[tuple[str, Any]] = ()
    sensors: str | None = None
    backend: str | None = None


@dataclass(frozen=True)
class ValveExperiment(Experiment):
    """The valve experiment of 3.4.1 (:func:`simulate_valve_experiment`); times in s. ``None``
    times are scaled to the rig: :func:`fill_time`."""

    valve: int = 1
    voltages: Sequence[float] = DEFAULT_VOLTAGES
    duration: float | None = None
    extend: float | None = None
    extend_timeout: float | None = None
    prepare: float = 0.3
    prepare_timeout: float | None = None


def fill_time(constants: PlantConstants, max_flows: Sequence[float]) -> float:
    """The time scale of the valve experiment on one rig, s: the larger chamber's mass change from
    P0 to Ps at its largest volume (3.3.8–3.3.9, isothermal) over the smallest of the valves' maximum
    flows. 0.27 s on the 3sd-t; a 32 mm bore, 100 mm stroke on the same valves takes seconds."""
    c = constants
    volume = max(c.volume_a(c.stroke), c.volume_b(0.0))
    mass = (c.supply - c.atmosphere) * volume / c.rt
    flow = min(f for f in max_flows if f > 0) if any(f > 0 for f in max_flows) else 0.0
    return mass / flow if flow > 0 else 0.0


def simulate_valve_experiment(experiment: ValveExperiment) -> list[Path]:
    """The valve experiment of 3.4.1, one run folder per voltage under ``out``, on the simulator
    unless ``backend`` names another (``nidaqmx``: a rig, paced in real time).

    Each run is the ``valve-experiment`` controller through the run loop: the piston driven to the
    test's end stop for at least ``extend`` s and until it stays there (at most ``extend_timeout``;
    chamber A's valves at the extended stop, B's at the retracted one, unless the rig's forces ask
    for the other), then the other chamber held vented (or charged) so that the net force keeps the
    piston at the stop; the measured chamber vented to P0 (charging valve) or charged to Ps (exhaust
    valve) until it gets there (``prepare`` to ``prepare_timeout`` s; steps (1)–(2)); then the valve
    under test at the voltage, its partner closed, until the pressure settles (steps (3)–(4));
    ``duration`` s are left for that. Unset times scale with the rig's :func:`fill_time` τ: ``extend``
    max(0.5 s, τ), ``extend_timeout`` that + τ, ``prepare_timeout`` max(1.5 s, 4τ) (venting ends subsonic, slowly), ``duration``
    max(2 s, 2τ). The reference is a hold at mid-stroke (the controller ignores it). The run's profile.yaml records the earliest step
    time; the identification uses the samples after it.
    """
    from pneumo_cli.profiles import loader

    e = experiment
    valve = e.valve
    if valve not in CHAMBER_OF_VALVE:
        raise PneumoError(f"--valve: {valve!r}; expected 1, 2, 3 or 4")
    system, _ = loader.load_system(e.profile, list(e.sets))
    constants = PlantConstants(system)
    tau = fill_time(constants, [v.max_flow_kg_per_s for v in system.valves.as_list])
    extend = e.extend if e.extend is not None else max(0.5, tau)
    prepare = e.prepare
    extend_timeout = e.extend_timeout if e.extend_timeout is not None else extend + tau
    prepare_timeout = e.prepare_timeout if e.prepare_timeout is not None else max(1.5, 4.0 * tau)
    duration = e.duration if e.duration is not None else max(2.0, 2.0 * tau)
    out = Path(e.out)
    folders = []
    step_at = extend + prepare
    for u in e.voltages:
        folder = out / f"v{valve}-{u:.2f}V"
        note = {"kind": "valve", "valve": valve, "voltage": float(u), "step_at": step_at,
                "description": "3.4.1: piston held at an end stop, one valve stepped, its partner closed"}
        settings = {"valve": valve, "voltage": float(u), "extend": extend, "extend_timeout": extend_timeout,
                    "prepare": prepare, "prepare_timeout": prepare_timeout}
        step = [("controllers.valve-experiment.settings", settings)]
        length = max(extend, extend_timeout) + prepare_timeout + duration
        run_sets = [*e.sets, *step, *_held_reference(constants, 0.5, length)]
        folders.append(_run(e.profile, run_sets, length, folder, "valve-experiment", note, e.sensors, e.backend, "hold"))
    return folders


# Open-loop signals of the friction experiment (3.5: "different input signals to the valves and
# different initial chamber pressures"), for the shipped clipped-sine ``open-loop`` controller:
# (amplitude V, frequency Hz, offset V, start position as a fraction of the stroke, start pressures
# in A and B as fractions of the way from P0 to Ps, or None for the balanced mid-range start). Chosen on the 3sd-t profile
# so that the piston slides in mid-stroke from a few mm/s to about 0.28 m/s (the thesis mapped
# 0–0.4 m/s; this 25.4 mm stroke leaves no room to slide much faster away from the end stops).
CONSTANT_SPEEDS = (0.005, 0.01, 0.02, 0.05, 0.1)  # m/s, the closed-loop runs of 6.3(1)

FRICTION_RUNS = (
    (1.0, 0.5, 2.0, 0.5, None),
    (2.0, 1.0, 1.0, 0.5, (0.3, 0.3)),
    (1.5, 2.0, 2.0, 0.5, None),
    (3.0, 2.0, 1.0, 0.5, (0.5, 0.5)),
    (2.0, 2.0, 2.0, 0.5, None),
)


@dataclass(frozen=True)
class FrictionExperiment(Experiment):
    """The friction experiment of 3.5 and 6.3(1) (:func:`simulate_friction_experiment`): the
    open-loop ``runs`` (see FRICTION_RUNS), each ``duration`` s, then one constant-velocity
    stroke per speed of ``speeds`` (m/s)."""

    runs: Sequence[tuple] = FRICTION_RUNS
    duration: float = 3.0
    speeds: Sequence[float] = CONSTANT_SPEEDS


def simulate_friction_experiment(experiment: FrictionExperiment) -> list[Path]:
    """The friction experiment of 3.5 (on the simulator unless ``backend`` names another): open-loop runs (the clipped-sine
    ``open-loop`` controller) with different valve signals and start pressures, one run folder
    each under ``out``. ``runs``: (amplitude V, frequency Hz, offset V, start position as a
    fraction of the stroke, None or (a, b) start pressures as fractions from P0 to Ps); the
    reference is a hold there (the open-loop controller ignores it)."""
    from pneumo_cli.profiles import loader

    e = experiment
    system, _ = loader.load_system(e.profile, list(e.sets))
    c = PlantConstants(system)
    out = Path(e.out)
    folders = []
    for n, (amplitude, frequency, offset, start, pressures) in enumerate(e.runs, 1):
        run_sets = [
            *e.sets,
            ("controllers.open-loop.settings.amplitude", float(amplitude)),
            ("controllers.open-loop.settings.frequency", float(frequency)),
            ("controllers.open-loop.settings.offset", float(offset)),
            ("initial.position", float(start) * c.stroke),
            *_held_reference(c, float(start), e.duration),
        ]
        if pressures is not None:
            span = c.supply - c.atmosphere
            run_sets += [("initial.pressure_a", c.atmosphere + pressures[0] * span), ("initial.pressure_b", c.atmosphere + pressures[1] * span)]
        note = {"kind": "friction", "amplitude": amplitude, "frequency": frequency, "offset": offset,
                "description": "3.5: open-loop run for the velocity-friction map"}
        folders.append(_run(e.profile, run_sets, e.duration, out / f"friction-{n}", OPEN_LOOP, note, e.sensors, e.backend, "hold"))
    # 6.3(1): closed-loop constant-velocity strokes, data at chosen speeds over the short stroke.
    for n, speed in enumerate(e.speeds, 1):
        travel = 0.8 * c.stroke
        start = 0.1 * c.stroke
        run_sets = [*e.sets, ("trajectory.start", start), ("trajectory.speed", float(speed)), ("trajectory.duration", travel / float(speed))]
        note = {"kind": "friction-constant-velocity", "speed": float(speed),
                "description": "6.3(1): closed-loop constant-velocity run for the velocity-friction map"}
        folders.append(_run(e.profile, run_sets, travel / float(speed), out / f"constant-velocity-{n}", "pva", note, e.sensors, e.backend, "ramp-5mms"))
    return folders
