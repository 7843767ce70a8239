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
    """The valve experiment of 3.4.1 (:func:`simulate_valve_experiment`); times in s."""

    valve: int = 1
    voltages: Sequence[float] = DEFAULT_VOLTAGES
    duration: float = 2.0
    extend: float = 0.5
    prepare: float = 0.3
    prepare_timeout: float = 1.5


def simulate_valve_experiment(experiment: ValveExperiment) -> list[Path]:
    """The valve experiment of 3.4.1, one run folder per voltage under ``out``, on the simulator
    unless ``backend`` names another (``nidaqmx``: a rig, paced in real time).

    Each run is the ``valve-experiment`` controller through the run loop: the piston driven to the
    test's end stop for ``extend`` s (valves 1 and 2, chamber A: extended; valves 3 and 4: retracted),
    the measured chamber vented to P0 (charging valve) or charged to Ps (exhaust valve) until it
    gets there (``prepare`` to ``prepare_timeout`` s; steps (1)–(2)); then the valve under test at
    the voltage, the others closed, until the pressure settles (steps (3)–(4)); ``duration`` s are
    left for that. The run's profile.yaml records the earliest step time; the identification uses
    the samples after it.
    """
    e = experiment
    valve, extend, prepare, prepare_timeout = e.valve, e.extend, e.prepare, e.prepare_timeout
    if valve not in CHAMBER_OF_VALVE:
        raise PneumoError(f"--valve: {valve!r}; expected 1, 2, 3 or 4")
    out = Path(e.out)
    folders = []
    step_at = extend + prepare
    for u in e.voltages:
        folder = out / f"v{valve}-{u:.2f}V"
        note = {"kind": "valve", "valve": valve, "voltage": float(u), "step_at": step_at,
                "description": "3.4.1: piston held at an end stop, one valve stepped, the others closed"}
        settings = {"valve": valve, "voltage": float(u), "extend": extend, "prepare": prepare, "prepare_timeout": prepare_timeout}
        step = [("controllers.valve-experiment.settings", settings)]
        folders.append(_run(e.profile, [*e.sets, *step], extend + prepare_timeout + e.duration, folder, "valve-experiment", note, e.sensors, e.backend))
    return folders


# Open-loop signals of the friction experiment (3.5: "different input signals to the valves and
# different initial chamber pressures"), for the shipped clipped-sine ``open-loop`` controller:
# (amplitude V, frequency Hz, offset V, start position mm, start pressures in A and B as fractions
# of the way from P0 to Ps, or None for the balanced mid-range start). Chosen on the 3sd-t profile
# so that the piston slides in mid-stroke from a few mm/s to about 0.28 m/s (the thesis mapped
# 0–0.4 m/s; this 25.4 mm stroke leaves no room to slide much faster away from the end stops).
CONSTANT_SPEEDS = (0.005, 0.01, 0.02, 0.05, 0.1)  # m/s, the closed-loop runs of 6.3(1)

FRICTION_RUNS = (
    (1.0, 0.5, 2.0, 12.7, None),
    (2.0, 1.0, 1.0, 12.7, (0.3, 0.3)),
    (1.5, 2.0, 2.0, 12.7, None),
    (3.0, 2.0, 1.0, 12.7, (0.5, 0.5)),
    (2.0, 2.0, 2.0, 12.7, None),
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
    each under ``out``. ``runs``: (amplitude V, frequency Hz, offset V, start position mm,
    None or (a, b) start pressures as fractions from P0 to Ps)."""
    from pneumo_cli.profiles import loader

    e = experiment
    system, _ = loader.load_system(e.profile, list(e.sets))
    c = PlantConstants(system)
    out = Path(e.out)
    folders = []
    for n, (amplitude, frequency, offset, start_mm, pressures) in enumerate(e.runs, 1):
        run_sets = [
            *e.sets,
            ("controllers.open-loop.settings.amplitude", float(amplitude)),
            ("controllers.open-loop.settings.frequency", float(frequency)),
            ("controllers.open-loop.settings.offset", float(offset)),
            ("initial.position", float(start_mm) * 1e-3),
        ]
        if pressures is not None:
            span = c.supply - c.atmosphere
            run_sets += [("initial.pressure_a", c.atmosphere + pressures[0] * span), ("initial.pressure_b", c.atmosphere + pressures[1] * span)]
        note = {"kind": "friction", "amplitude": amplitude, "frequency": frequency, "offset": offset,
                "description": "3.5: open-loop run for the velocity-friction map"}
        folders.append(_run(e.profile, run_sets, e.duration, out / f"friction-{n}", None, note, e.sensors, e.backend))
    # 6.3(1): closed-loop constant-velocity strokes, data at chosen speeds over the short stroke.
    for n, speed in enumerate(e.speeds, 1):
        travel = 0.8 * c.stroke
        start = 0.1 * c.stroke
        run_sets = [*e.sets, ("trajectory.start", start), ("trajectory.speed", float(speed)), ("trajectory.duration", travel / float(speed))]
        note = {"kind": "friction-constant-velocity", "speed": float(speed),
                "description": "6.3(1): closed-loop constant-velocity run for the velocity-friction map"}
        folders.append(_run(e.profile, run_sets, travel / float(speed), out / f"constant-velocity-{n}", "pva", note, e.sensors, e.backend, "ramp-5mms"))
    return folders
