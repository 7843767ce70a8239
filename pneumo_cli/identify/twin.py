"""Identify the rig-grade twin: fit the plant-only effects (pneumo_cli/rig.py) so that the simulator's
closed-loop experiments reproduce a rig's tabulated ones, then predict the rest.

The data are experiment statistics (a YAML, :class:`ExperimentFile`): per cell a system, a controller
and its gains, a trajectory, plant-only or shared changes, the RMSE of the rig's repeats (or their mean
and standard deviation) and whether the rig stayed stable. Each candidate parameter vector runs every
fitted cell once per seed on the batch engine (compiled, every core; the seeds are the same for every
candidate: common random numbers), and is scored by

    J = Σ_ok-cells [ln(sim mean / rig mean)]² + w_sd · Σ_ok-cells [ln((sim sd + s0) / (rig sd + s0))]²
        + Σ_cells (share of the cell's seeds whose status differs from the rig's)²

with the RMSE taken against the measured position (a rig has nothing else). The search is
Nelder–Mead over each parameter's bounded range (a logistic map, so every candidate is inside the
bounds); the standard errors come from the Jacobian of the mean residuals at the optimum
(σ² (JᵀJ)⁻¹, σ² = the residuals' sum of squares over n − p). A cell that is not fitted is predicted
with the fitted values and never moves them.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

from pydantic import Field, model_validator

from pneumo_cli.errors import PneumoError
from pneumo_cli.experiments import StatedChange, SteadyStateCell
from pneumo_cli.profiles.schema import Strict

#: A cell is flagged when ours/rig (or rig/ours) exceeds this.
FLAG_FACTOR = 1.5
#: mm: the floor under both spreads in the sd residual (a rig's sd of 0.002 mm is its resolution).
SD_FLOOR_MM = 0.005
SD_WEIGHT = 0.25

RIG = "backend.sim.rig."


class ExperimentCell(Strict):
    """One tabulated experiment: what ran, and what the rig measured over its repeats."""

    id: str = Field(alias="id")
    table: str = Field("", alias="table", description="the group it belongs to (e.g. a table's number)")
    system: str | None = Field(None, alias="system", description="profile of the system (default: the file's)")
    controller: str = Field(alias="controller")
    gains: str = Field("experiment", alias="gains")
    trajectory: str = Field(alias="trajectory")
    scenario: str = Field("nominal", alias="scenario")
    plant: dict[str, Any] = Field(default_factory=dict, alias="plant", description="plant-only changes, KEY: VALUE")
    set: dict[str, Any] = Field(default_factory=dict, alias="set", description="changes the controller sees too")
    rmse_mm: list[float] | None = Field(None, alias="rmse_mm", description="the repeats' RMSE")
    rmse_mean_mm: float | None = Field(None, alias="rmse_mean_mm", gt=0)
    rmse_sd_mm: float | None = Field(None, alias="rmse_sd_mm", ge=0)
    status: Literal["ok", "unstable"] = Field("ok", alias="status")

    @model_validator(mode="after")
    def _statistics(self):
        if self.rmse_mm is not None:
            if len(self.rmse_mm) < 1 or any(not (x > 0 and math.isfinite(x)) for x in self.rmse_mm):
                raise ValueError("rmse_mm: expected the repeats' RMSE, positive numbers")
        if self.status == "ok" and self.rmse_mm is None and self.rmse_mean_mm is None:
            raise ValueError("a stable cell needs rmse_mm (the repeats) or rmse_mean_mm")
        return self

    @property
    def mean_mm(self) -> float | None:
        if self.rmse_mean_mm is not None:
            return self.rmse_mean_mm
        return statistics.mean(self.rmse_mm) if self.rmse_mm else None

    @property
    def sd_mm(self) -> float | None:
        if self.rmse_sd_mm is not None:
            return self.rmse_sd_mm
        return statistics.stdev(self.rmse_mm) if self.rmse_mm and len(self.rmse_mm) > 1 else None


class ExperimentFile(Strict):
    name: str = Field(alias="name")
    description: str = Field("", alias="description")
    system: str | None = Field(None, alias="system")
    sensors: Literal["ideal", "observer", "full"] = Field("full", alias="sensors")
    experiments: list[ExperimentCell] = Field(alias="experiments", min_length=1)
    # What `pneumo report thesis` also prints (pneumo_cli/experiments.py); a fit does not use them.
    trajectories: dict[str, list[str]] = Field(default_factory=dict, alias="trajectories",
                                               description="each system's trajectories in the tables' order 1-4")
    steady_state: list[SteadyStateCell] = Field(default_factory=list, alias="steady_state")
    stated_changes: list[StatedChange] = Field(default_factory=list, alias="stated_changes")

    @model_validator(mode="after")
    def _unique(self):
        ids = [cell.id for cell in self.experiments]
        twice = sorted({i for i in ids if ids.count(i) > 1})
        if twice:
            raise ValueError(f"experiment ids must be unique: {', '.join(twice)}")
        return self


def load_experiments(ref: str) -> tuple[ExperimentFile, str]:
    """An experiment-statistics file: a path, or a shipped name (``profiles/experiments/NAME.yaml``)."""
    from pneumo_cli.profiles import loader

    data, source = loader.read_yaml(ref, "experiments")
    return loader.validate(ExperimentFile, data, source), source


@dataclass(frozen=True)
class Parameter:
    """One fitted profile value, in SI, searched within [low, high]."""

    key: str
    low: float
    high: float
    start: float

    @property
    def name(self) -> str:
        return self.key[len(RIG):] if self.key.startswith(RIG) else self.key

    def to_unbounded(self, x: float) -> float:
        share = min(max((x - self.low) / (self.high - self.low), 1e-6), 1 - 1e-6)
        return math.log(share / (1 - share))

    def from_unbounded(self, z: float) -> float:
        return self.low + (self.high - self.low) / (1.0 + math.exp(-z))


#: What `identify twin` fits unless told otherwise: the valves' time constant and the plant's friction
#: factor and its run-to-run spread (the latency and the DAC are properties of the I/O, stated in the
#: base profile, not fitted).
DEFAULT_PARAMETERS = (
    Parameter(RIG + "valve_dynamics.time_constant", 0.3e-3, 15e-3, 2e-3),
    Parameter(RIG + "friction.scale", 0.7, 1.5, 1.0),
    Parameter(RIG + "friction.spread", 0.0, 0.3, 0.05),
)


def parse_parameter(text: str) -> Parameter:
    """``KEY=LOW:HIGH[:START]``: KEY under backend.sim.rig (without that prefix), or a whole key that
    starts with ``backend.`` (a plant-only profile value: ``backend.sim.plant.friction.coulomb``)."""
    import re

    from pneumo_cli import units

    def number(part: str) -> float:
        match = re.fullmatch(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*", part)
        if not match:
            raise ValueError(f"{part!r} is not a number with an optional unit")
        return float(match.group(1)) * units.parse_unit(match.group(2))[0]

    key, sep, rest = text.partition("=")
    parts = rest.split(":")
    if not sep or not key.strip() or len(parts) not in (2, 3):
        raise PneumoError(f"--param {text}: expected KEY=LOW:HIGH or KEY=LOW:HIGH:START, e.g. "
                          f"valve_dynamics.time_constant=0.5ms:10ms:2ms")
    key = key.strip()
    if not key.startswith("backend."):  # a plant value is backend.sim.plant.KEY
        key = RIG + key
    try:
        values = [number(p) for p in parts]
    except (units.UnitError, ValueError) as exc:
        raise PneumoError(f"--param {text}: {exc}") from None
    low, high = values[0], values[1]
    start = values[2] if len(values) == 3 else 0.5 * (low + high)
    if not (math.isfinite(low) and math.isfinite(high) and low < high and low <= start <= high):
        raise PneumoError(f"--param {text}: expected LOW < HIGH and START between them")
    return Parameter(key, float(low), float(high), float(start))


@dataclass
class CellResult:
    cell: ExperimentCell
    fitted: bool
    rmse_mm: list[float | None]
    statuses: list[str]

    @property
    def mean_mm(self) -> float | None:
        finite = [x for x in self.rmse_mm if x is not None]
        return statistics.mean(finite) if finite else None

    @property
    def sd_mm(self) -> float | None:
        finite = [x for x in self.rmse_mm if x is not None]
        return statistics.stdev(finite) if len(finite) > 1 else None

    @property
    def status(self) -> str:
        """unstable when most seeds were."""
        unstable = sum(s != "ok" for s in self.statuses)
        return "unstable" if unstable * 2 > len(self.statuses) else "ok"

    @property
    def ratio(self) -> float | None:
        rig, ours = self.cell.mean_mm, self.mean_mm
        return ours / rig if rig and ours and self.cell.status == "ok" else None

    @property
    def flag(self) -> bool:
        if self.status != self.cell.status:
            return True
        r = self.ratio
        return r is not None and not (1 / FLAG_FACTOR <= r <= FLAG_FACTOR)

    @property
    def within_2sd(self) -> bool | None:
        rig, sd, ours = self.cell.mean_mm, self.cell.sd_mm, self.mean_mm
        if self.cell.status != "ok" or rig is None or sd is None or ours is None:
            return None
        return abs(ours - rig) <= 2 * sd

    def to_dict(self) -> dict:
        c = self.cell
        return {"id": c.id, "table": c.table, "system": c.system, "controller": c.controller, "trajectory": c.trajectory,
                "scenario": c.scenario, "fitted": self.fitted, "rig_rmse_mm": c.mean_mm if c.status == "ok" else None,
                "rig_sd_mm": c.sd_mm if c.status == "ok" else None, "rig_status": c.status,
                "rmse_mm": self.mean_mm, "rmse_sd_mm": self.sd_mm, "rmse_seeds_mm": self.rmse_mm,
                "status": self.status, "statuses": self.statuses, "ratio": self.ratio, "flag": self.flag,
                "within_2sd": self.within_2sd}


@dataclass
class TwinFit:
    base: str
    parameters: tuple[Parameter, ...]
    values: dict[str, float]
    standard_errors: dict[str, float | None]
    cost: float
    evaluations: int
    seeds: tuple[int, ...]
    cells: list[CellResult] = field(default_factory=list)
    fit_on: tuple[str, ...] = ()

    def overlay(self, fixed: dict[str, Any] | None = None) -> dict:
        """The fitted values (and the ``fixed`` ones set beside them) as a profile block, nested
        under their keys."""
        block: dict[str, Any] = {}
        merged: dict[str, Any] = {**(fixed or {}), **{k: float(f"{v:.4g}") for k, v in self.values.items()}}
        for key, value in merged.items():
            node = block
            parts = key.split(".")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            node[parts[-1]] = value
        return block

    def to_dict(self) -> dict:
        return {"base": self.base, "fit_on": list(self.fit_on), "seeds": list(self.seeds), "cost": self.cost,
                "evaluations": self.evaluations,
                "parameters": [{"key": p.key, "value": self.values[p.key], "standard_error": self.standard_errors[p.key],
                                "low": p.low, "high": p.high} for p in self.parameters],
                "cells": [c.to_dict() for c in self.cells]}


def cell_specs(cells: Sequence[ExperimentCell], experiments: ExperimentFile, profiles: dict[str, str],
               values: dict[str, float], seeds: Sequence[int], tag: str) -> list:
    """The runs of ``cells`` (one per seed) with the parameter ``values`` set; a cell runs on its
    system's profile, or on the one ``profiles`` maps that system to."""
    from pneumo_cli.batch import RunSpec

    specs = []
    for index, cell in enumerate(cells):
        system = cell.system or experiments.system
        system = profiles.get(system or "", system)
        if system is None:
            raise PneumoError(f"experiment {cell.id}: no system (give the cell's or the file's `system:`, or --profile)")
        shared = tuple(cell.set.items()) + tuple(values.items())
        for seed in seeds:
            specs.append(RunSpec(key=f"{tag}{index}-s{seed}", profile=system, ctrl=cell.controller, traj=cell.trajectory,
                                 gains=cell.gains, set=shared, plant=tuple(cell.plant.items()),
                                 sensors=experiments.sensors, seed=seed))
    return specs


def measured_rmse(outcome) -> float | None:
    """A run's RMSE against the measured position (the rig's), else against the truth."""
    value = outcome.metrics.get("rmse_measured_mm", outcome.metrics.get("rmse_mm"))
    return float(value) if value is not None and math.isfinite(value) else None


def evaluate(cells: Sequence[ExperimentCell], experiments: ExperimentFile, profiles: dict[str, str], values: dict[str, float],
             seeds: Sequence[int], fitted: bool, run: Callable[[list], list], tag: str = "c") -> list[CellResult]:
    specs = cell_specs(cells, experiments, profiles, values, seeds, tag)
    outcomes = run(specs)
    results = []
    for index, cell in enumerate(cells):
        mine = outcomes[index * len(seeds):(index + 1) * len(seeds)]
        for o in mine:
            if o.status.value == "error":
                raise PneumoError(f"experiment {cell.id}: the run could not be made: {o.reason}")
        results.append(CellResult(cell, fitted, [measured_rmse(o) if o.ok else None for o in mine],
                                  ["ok" if o.ok else "unstable" for o in mine]))
    return results


def residuals(results: Sequence[CellResult]) -> tuple[list[float], list[float]]:
    """(the mean residuals, the sd and status residuals) of :data:`J`'s sum (module docstring)."""
    means, others = [], []
    for r in results:
        cell = r.cell
        disagree = sum(s != cell.status for s in r.statuses) / max(1, len(r.statuses))
        others.append(disagree)
        if cell.status == "ok":
            rig, ours = cell.mean_mm, r.mean_mm
            assert rig is not None
            means.append(math.log(ours / rig) if ours else math.log(10.0))
            rig_sd, our_sd = cell.sd_mm, r.sd_mm
            if rig_sd is not None and our_sd is not None:
                others.append(math.sqrt(SD_WEIGHT) * math.log((our_sd + SD_FLOOR_MM) / (rig_sd + SD_FLOOR_MM)))
    return means, others


def fit(experiments: ExperimentFile, fit_on: Sequence[str], profiles: dict[str, str], parameters: Sequence[Parameter],
        seeds: Sequence[int], budget: int, run: Callable[[list], list],
        on_evaluation: Callable[[int, dict[str, float], float], None] | None = None) -> TwinFit:
    """Fit ``parameters`` on the cells whose ``table`` or ``id`` is in ``fit_on``; predict the others."""
    from scipy.optimize import minimize

    chosen = [c for c in experiments.experiments if c.table in fit_on or c.id in fit_on]
    if not chosen:
        tables = sorted({c.table for c in experiments.experiments})
        raise PneumoError(f"--fit-on {','.join(fit_on)}: no experiment of {experiments.name} matches "
                          f"(its tables: {', '.join(tables)})")
    rest = [c for c in experiments.experiments if c not in chosen]
    parameters = tuple(parameters)
    count = [0]
    seen: dict[tuple[float, ...], float] = {}

    def values_of(z) -> dict[str, float]:
        return {p.key: p.from_unbounded(float(zi)) for p, zi in zip(parameters, z)}

    def cost(z) -> float:
        values = values_of(z)
        key = tuple(round(v, 12) for v in values.values())
        if key in seen:
            return seen[key]
        results = evaluate(chosen, experiments, profiles, values, seeds, True, run)
        means, others = residuals(results)
        total = sum(r * r for r in means) + sum(r * r for r in others)
        count[0] += 1
        seen[key] = total
        if on_evaluation is not None:
            on_evaluation(count[0], values, total)
        return total

    z0 = [p.to_unbounded(p.start) for p in parameters]
    simplex = [z0] + [[z + (0.8 if i == j else 0.0) for j, z in enumerate(z0)] for i in range(len(z0))]
    best = minimize(cost, z0, method="Nelder-Mead",
                    options={"maxfev": budget, "initial_simplex": simplex, "xatol": 0.02, "fatol": 1e-3})
    values = values_of(best.x)
    errors = standard_errors(chosen, experiments, profiles, parameters, values, seeds, run)
    cells = evaluate(chosen, experiments, profiles, values, seeds, True, run) + (
        evaluate(rest, experiments, profiles, values, seeds, False, run, tag="p") if rest else [])
    return TwinFit("", parameters, values, errors, float(best.fun), count[0], tuple(seeds), cells, tuple(fit_on))


def standard_errors(cells, experiments, profiles, parameters, values, seeds, run) -> dict[str, float | None]:
    """σ (JᵀJ)^-½ of the mean residuals at ``values`` (central differences, 5 % of each value's range)."""
    import numpy as np

    base_results = evaluate(cells, experiments, profiles, values, seeds, True, run)
    r0, _ = residuals(base_results)
    n, p = len(r0), len(parameters)
    columns = []
    for parameter in parameters:
        step = 0.05 * (parameter.high - parameter.low)
        up = dict(values)
        down = dict(values)
        up[parameter.key] = min(parameter.high, values[parameter.key] + step)
        down[parameter.key] = max(parameter.low, values[parameter.key] - step)
        ru, _ = residuals(evaluate(cells, experiments, profiles, up, seeds, True, run))
        rd, _ = residuals(evaluate(cells, experiments, profiles, down, seeds, True, run))
        width = up[parameter.key] - down[parameter.key]
        columns.append([(a - b) / width for a, b in zip(ru, rd)])
    jac = np.array(columns).T
    if n <= p:
        return {q.key: None for q in parameters}
    sigma2 = float(sum(r * r for r in r0)) / (n - p)
    try:
        cov = sigma2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return {q.key: None for q in parameters}
    return {q.key: (float(math.sqrt(cov[i, i])) if cov[i, i] >= 0 and math.isfinite(cov[i, i]) else None)
            for i, q in enumerate(parameters)}


def write_overlay(path: Path, result: TwinFit, name: str, experiments_source: str, command: str,
                  fixed: dict[str, Any], sensors: str, overwrite: bool = False) -> Path:
    """``extends: <base>`` plus the fitted values, the fit's command and numbers as comments."""
    from pneumo_cli.identify.writing import block_yaml
    from pneumo_cli import runfolder

    lines = [f"# The rig-grade twin fitted by: {command}",
             f"# on {', '.join(result.fit_on)} of {experiments_source} ({len(result.seeds)} seeds a cell, "
             f"{result.evaluations} evaluations, cost {result.cost:.4g}); every other cell is a prediction.",
             "# value ± standard error:"]
    for p in result.parameters:
        se = result.standard_errors[p.key]
        lines.append(f"#   {p.name}: {result.values[p.key]:.4g}" + (f" ± {se:.2g}" if se is not None else " (no standard error)"))
    block = result.overlay(fixed)
    block["sensors"] = {"mode": sensors}
    body = f"extends: {result.base}\nname: {name}\n" + block_yaml(block)
    text = "\n".join(lines) + "\n" + body
    def loads(written: Path) -> None:
        from pneumo_cli.build import check_system
        from pneumo_cli.profiles import loader

        system, source = loader.load_system(str(written))
        check_system(system, source)

    return runfolder.write_output(Path(path), text, "--write", overwrite=overwrite, check=loads, create_parents=True)
