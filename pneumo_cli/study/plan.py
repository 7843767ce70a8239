"""From a study definition to the list of runs: scenarios (explicit × grid × random draws) ×
controllers × gain sets × trajectories × sensor modes × repetitions."""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import Any

from pneumo_cli.batch import RunSpec
from pneumo_cli.study.model import RandomParameter, StudyDefinition, TrajectoryEntry

#: The keys of a row, in the order of rows.csv (varied parameters follow as ``param:KEY``).
ROW_KEYS = (
    "scenario", "controller", "gain_set", "trajectory", "trajectory_index", "sensors", "seed", "repetition",
    "rmse_mm", "max_error_mm", "sse_mm", "rmse_measured_mm", "max_error_measured_mm", "sse_measured_mm",
    "status", "reason", "mean_force_N", "profile", "valve_model", "stroke_mm", "seconds", "key", "folder",
)


@dataclass(frozen=True)
class ResolvedScenario:
    """A scenario with every choice made: the profile values for both, for the plant only, and
    the dimensions it runs over."""

    index: int
    name: str
    profile: str
    set: tuple[tuple[str, Any], ...]
    plant: tuple[tuple[str, Any], ...]
    valve_model: str | None
    controllers: tuple[str, ...]
    gain_sets: tuple[str | None, ...]
    trajectories: tuple[TrajectoryEntry, ...]
    parameters: tuple[tuple[str, Any], ...] = ()  # the grid / random values, for the rows

    @property
    def slug(self) -> str:
        return f"s{self.index:03d}-{slugify(self.name)}"


@dataclass(frozen=True)
class PlannedRun:
    scenario: ResolvedScenario
    controller: str
    gain_set: str | None
    trajectory: TrajectoryEntry
    trajectory_index: int
    sensors: str
    repetition: int
    seed: int
    spec: RunSpec

    @property
    def cell(self) -> tuple:
        """The table cell the run belongs to (repetitions share it)."""
        return (self.scenario.name, self.controller, self.gain_set, self.trajectory.name, self.sensors)


@dataclass
class Plan:
    definition: StudyDefinition
    scenarios: list[ResolvedScenario]
    runs: list[PlannedRun] = field(default_factory=list)


def slugify(text: str) -> str:
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", str(text)).strip("-")
    return slug[:60] or "x"


def _value_text(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def draw(parameter: RandomParameter, rng) -> Any:
    """One seeded draw; a number with a unit becomes the text ``"1.234 kg"`` the profiles parse."""
    if parameter.choice is not None:
        return parameter.choice[int(rng.integers(len(parameter.choice)))]
    if parameter.uniform is not None:
        x = float(rng.uniform(*parameter.uniform))
    elif parameter.normal is not None:
        x = float(rng.normal(*parameter.normal))
    else:  # RandomParameter's validator requires one of choice, uniform, normal
        raise ValueError("a random parameter needs uniform, normal or choice")
    x = float(f"{x:.6g}")  # the value printed in the rows is the value run
    return f"{x:.6g} {parameter.unit}" if parameter.unit else x


def _variants(definition: StudyDefinition) -> list[tuple[str, list, list, list]]:
    """(name suffix, both-sets, plant-sets, parameters) of every grid combination × random draw."""
    grid_axes = list(definition.grid.items())
    combos = list(itertools.product(*[[(key, v, axis.applies) for v in axis.values] for key, axis in grid_axes])) or [()]
    draws: list[list[tuple[str, Any, str]]] = [[]]
    if definition.random is not None:
        import numpy as np

        rng = np.random.default_rng(definition.random.seed)
        draws = []
        for _ in range(definition.random.samples):
            draws.append([(key, draw(p, rng), p.applies) for key, p in definition.random.parameters.items()])
    variants = []
    for n, (combo, sample) in enumerate(itertools.product(combos, draws)):
        chosen = list(combo) + list(sample)
        both = [(k, v) for k, v, applies in chosen if applies == "both"]
        plant = [(k, v) for k, v, applies in chosen if applies == "plant"]
        if definition.random is not None:
            suffix = f"draw {n % len(draws) + 1}"
            if combo:
                suffix = ", ".join(f"{k}={_value_text(v)}" for k, v, _ in combo) + f", {suffix}"
        else:
            suffix = ", ".join(f"{k}={_value_text(v)}" for k, v, _ in combo)
        variants.append((suffix, both, plant, [(k, v) for k, v, _ in chosen]))
    return variants


def scenarios(definition: StudyDefinition) -> list[ResolvedScenario]:
    out: list[ResolvedScenario] = []
    variants = _variants(definition)
    single_base = len(definition.scenarios) == 1 and definition.scenarios[0].name == "nominal"
    for base in definition.scenarios:
        trajectories = base.trajectories or definition.trajectories
        for suffix, both, plant, parameters in variants:
            if suffix and single_base:
                name = suffix
            else:
                name = f"{base.name} · {suffix}" if suffix else base.name
            out.append(ResolvedScenario(
                index=len(out) + 1,
                name=name,
                profile=base.profile or definition.profile,
                set=tuple({**definition.set, **base.set, **dict(both)}.items()),
                plant=tuple({**definition.plant, **base.plant, **dict(plant)}.items()),
                valve_model=base.valve_model or definition.valve_model,
                controllers=tuple(base.controllers or definition.controllers),
                gain_sets=tuple(base.gain_sets or definition.gain_sets),
                trajectories=tuple(trajectories) if trajectories else (),
                parameters=tuple(parameters),
            ))
    return out


def plan(definition: StudyDefinition, run_root: str | None, duration: float | None = None,
         repetitions: int | None = None) -> Plan:
    """Every run of the study, each a :class:`RunSpec` whose run folder is ``run_root/<key>``
    (``run_root=None``: temporary folders, nothing kept)."""
    resolved = scenarios(definition)
    runs: list[PlannedRun] = []
    duration = duration if duration is not None else definition.duration
    reps = repetitions if repetitions is not None else definition.repetitions
    for sc in resolved:
        trajectories = sc.trajectories or (TrajectoryEntry(profile=""),)  # "": the profile's own
        for ctrl in sc.controllers:
            for gain_set in sc.gain_sets:
                for t_index, traj in enumerate(trajectories, start=1):
                    for sensors in definition.sensors:
                        for rep in range(reps):
                            seed = definition.seed + rep
                            key = "--".join((sc.slug, ctrl, gain_set or "default", slugify(traj.name or "default"),
                                             sensors, f"seed{seed}"))
                            spec = RunSpec(
                                key=key, profile=sc.profile, ctrl=ctrl, traj=traj.profile or None, gains=gain_set,
                                set=sc.set + tuple((f"trajectory.{k}", v) for k, v in traj.set.items()),
                                plant=sc.plant, sensors=sensors, valve_model=sc.valve_model, duration=duration,
                                seed=seed, out=None if run_root is None else f"{run_root}/{key}", plots=False,
                            )
                            runs.append(PlannedRun(sc, ctrl, gain_set, traj, t_index, sensors, rep + 1, seed, spec))
    keys = [r.spec.key for r in runs]
    assert len(set(keys)) == len(keys), "run keys must be unique"
    return Plan(definition, resolved, runs)
