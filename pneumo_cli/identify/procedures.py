"""The identification experiments (thesis 3.4.1, 3.5) run through the run machinery."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence


from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants
from pneumo_cli.identify.valves import CHAMBER_OF_VALVE, CHARGING



DEFAULT_VOLTAGES = (1.8, 2.0, 2.2, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)


def _run(profile: str, sets: list, duration: float, out: Path, ctrl: str = "open-loop", note: dict | None = None, sensors: str | None = None) -> Path:
    from pneumo_cli.session import RunRequest, execute, prepare

    request = RunRequest(profile=profile, ctrl=ctrl, set=list(sets), duration=duration, out=out, plots=False, sensors=sensors)
    prepared = prepare(request)
    if note:
        prepared.resolved["experiment"] = note
    outcome = execute(prepared, out, plots=False)
    if outcome.result.stop_reason is not None:
        raise PneumoError(f"{out}: the simulated experiment stopped early: {outcome.result.stop_reason}")
    return outcome.folder


def simulate_valve_experiment(
    out: str | Path,
    valve: int = 1,
    voltages: Sequence[float] = DEFAULT_VOLTAGES,
    profile: str = "3sd-t",
    duration: float = 2.0,
    step_at: float = 0.1,
    sets: Sequence[tuple[str, Any]] = (),
    sensors: str | None = None,
) -> list[Path]:
    """The valve experiment of 3.4.1 on the simulator, one run folder per voltage under ``out``.

    The piston is held at an end stop by the chamber pressures: valves 1 and 2 (chamber A) at the
    extended stop y = L, valves 3 and 4 (chamber B) at the retracted stop y = 0 (the force pushes
    into the stop throughout). The measured chamber starts at P0 for a charging valve and at Ps for
    an exhaust valve, the other chamber at P0 (steps (1)–(2)); the valve under test is stepped to
    each voltage at ``step_at`` with the other three closed, for ``duration`` seconds (steps (3)–(5)).
    """
    from pneumo_cli.profiles import loader

    if valve not in CHAMBER_OF_VALVE:
        raise PneumoError(f"--valve: {valve!r}; expected 1, 2, 3 or 4")
    system, _ = loader.load_system(profile, list(sets))
    c = PlantConstants(system)
    chamber = CHAMBER_OF_VALVE[valve]
    start = c.supply if not CHARGING[valve] else c.atmosphere
    held = c.stroke if chamber == "a" else 0.0
    pa, pb = (start, c.atmosphere) if chamber == "a" else (c.atmosphere, start)
    base = [*sets, ("initial.position", held), ("initial.pressure_a", pa), ("initial.pressure_b", pb)]
    out = Path(out)
    folders = []
    for u in voltages:
        folder = out / f"v{valve}-{u:.2f}V"
        note = {"kind": "valve", "valve": valve, "voltage": float(u), "step_at": step_at,
                "description": "3.4.1: piston held at an end stop, one valve stepped, the others closed"}
        step = [("controllers.valve-step.settings", {"valve": valve, "voltage": float(u), "step_at": step_at})]
        folders.append(_run(profile, [*base, *step], duration, folder, "valve-step", note, sensors))
    return folders


# Open-loop signals of the friction experiment (3.5: "different input signals to the valves and
# different initial chamber pressures"), for the shipped clipped-sine ``open-loop`` controller:
# (amplitude V, frequency Hz, offset V, start position mm, start pressures in A and B as fractions
# of the way from P0 to Ps, or None for the balanced mid-range start). Chosen on the 3sd-t profile
# so that the piston slides in mid-stroke from a few mm/s to about 0.28 m/s (the thesis mapped
# 0–0.4 m/s; this 25.4 mm stroke leaves no room to slide much faster away from the end stops).
FRICTION_RUNS = (
    (1.0, 0.5, 2.0, 12.7, None),
    (2.0, 1.0, 1.0, 12.7, (0.3, 0.3)),
    (1.5, 2.0, 2.0, 12.7, None),
    (3.0, 2.0, 1.0, 12.7, (0.5, 0.5)),
    (2.0, 2.0, 2.0, 12.7, None),
)


def simulate_friction_experiment(
    out: str | Path,
    profile: str = "3sd-t",
    runs: Sequence[tuple] = FRICTION_RUNS,
    duration: float = 3.0,
    sets: Sequence[tuple[str, Any]] = (),
    sensors: str | None = None,
) -> list[Path]:
    """The friction experiment of 3.5 on the simulator: open-loop runs (the clipped-sine
    ``open-loop`` controller) with different valve signals and start pressures, one run folder
    each under ``out``. ``runs``: (amplitude V, frequency Hz, offset V, start position mm,
    None or (a, b) start pressures as fractions from P0 to Ps)."""
    from pneumo_cli.profiles import loader

    system, _ = loader.load_system(profile, list(sets))
    c = PlantConstants(system)
    out = Path(out)
    folders = []
    for n, (amplitude, frequency, offset, start_mm, pressures) in enumerate(runs, 1):
        run_sets = [
            *sets,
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
        folders.append(_run(profile, run_sets, duration, out / f"friction-{n}", None, note, sensors))
    return folders
