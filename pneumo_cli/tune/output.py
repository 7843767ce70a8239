"""What a tuning run leaves behind: ``tune.json``, the before/after table ``cases.csv``, the
convergence plot, the start-vs-tuned overlay of the worst case, and the tuned gains as a small
overlay profile (``extends: <base>`` plus the new gain set) — never written over the input."""

from __future__ import annotations

import csv
import math
import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pneumo_cli.errors import PneumoError
from pneumo_cli.metrics import CRITERION
from pneumo_cli.tune.evaluation import Evaluation
from pneumo_cli.tune.objective import PENALTY_MM, CaseScore
from pneumo_cli.tune.plan import TunePlan
from pneumo_cli.units import format_number

CONVERGENCE = "convergence.svg"
OVERLAY = "worst-case.svg"
CASES_CSV = "cases.csv"


@dataclass
class TuneResult:
    folder: str
    profile: str
    controller: str
    start_set: str | None
    objective: str
    method: str
    seed: int
    budget: int
    workers: int
    sensors: str | None
    valve_model: str | None
    duration_s: float | None
    cases: list[str]
    ranges: dict[str, dict]
    start: Evaluation
    best: Evaluation
    evaluations: int
    simulations: int
    stopped: str                  # "budget", "converged", "interrupted (Ctrl-C)" or "terminated (SIGTERM)"
    seconds: float
    history_path: str
    history: list[Evaluation] = field(default_factory=list)
    start_runs: list[CaseScore] = field(default_factory=list)
    tuned_runs: list[CaseScore] = field(default_factory=list)
    infeasible: list[str] = field(default_factory=list)
    saved_as: str | None = None
    profile_path: str | None = None
    plots: list[str] = field(default_factory=list)
    resumed_runs: int = 0
    signal: str | None = None     # "SIGINT" / "SIGTERM" when the run was stopped by one
    notes: list[str] = field(default_factory=list)
    plant: str = ""               # the plant the candidates ran on (a rig-grade twin, or the model)
    penalty_mm: float = PENALTY_MM
    criterion: str = CRITERION

    @property
    def start_cost(self) -> float:
        return self.start.cost

    @property
    def tuned_cost(self) -> float:
        return self.best.cost

    @property
    def tuned_gains(self) -> dict[str, float]:
        return dict(self.best.gains)

    @property
    def improved(self) -> bool:
        return self.best.cost < self.start.cost

    def as_dict(self, history: bool = False) -> dict:
        data = {
            "folder": self.folder, "profile": self.profile, "controller": self.controller,
            "start_set": self.start_set, "objective": self.objective, "method": self.method, "seed": self.seed,
            "budget": self.budget, "workers": self.workers, "sensors": self.sensors, "plant": self.plant,
            "valve_model": self.valve_model,
            "duration_s": self.duration_s, "cases": list(self.cases), "bounds": self.ranges,
            "start_gains": dict(self.start.gains), "tuned_gains": self.tuned_gains,
            "start_cost_mm": self.start_cost, "tuned_cost_mm": self.tuned_cost, "improved": self.improved,
            "start_rmse_mm": self.start.rmse(), "tuned_rmse_mm": self.best.rmse(),
            "start": self.start.as_dict(), "tuned": self.best.as_dict(),
            "infeasible": list(self.infeasible),
            "evaluations": self.evaluations, "simulations": self.simulations, "stopped": self.stopped,
            "resumed_runs": self.resumed_runs, "seconds": self.seconds, "history": self.history_path,
            "start_runs": [c.as_dict() for c in self.start_runs], "tuned_runs": [c.as_dict() for c in self.tuned_runs],
            "saved_as": self.saved_as, "profile_path": self.profile_path, "plots": list(self.plots),
            "notes": list(self.notes), "penalty_mm": self.penalty_mm, "status_criterion": self.criterion,
        }
        if history:
            data["evaluated"] = [e.as_dict() for e in self.history]
        return data


def _write_in_folder(path: Path, text: str) -> Path:
    """A file of the tuning folder (claimed by this tuning): replaced all or nothing, a symlink
    there never followed."""
    from pneumo_cli import runfolder

    return runfolder.write_output(path, text, "--out", inside=True)


def write_json(result: TuneResult) -> Path:
    from pneumo_cli import runfolder

    # strict JSON: a NaN or infinite number becomes null, never the bare word NaN
    return _write_in_folder(Path(result.folder) / "tune.json", runfolder.strict_json(result.as_dict()) + "\n")


# --------------------------------------------------------------------------------------------
# The before/after table


def _mm(x: float | None) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.6g}"


def case_rows(result: TuneResult) -> list[dict[str, Any]]:
    """One row per case: RMSE and max |e| after the rise (mm) and status, start and tuned."""
    rows = []
    for a, b in zip(result.start.cases, result.best.cases):
        change = None if not a.rmse_mm or b.rmse_mm is None else 100.0 * (b.rmse_mm / a.rmse_mm - 1.0)
        rows.append({
            "case": a.key, "start_rmse_mm": a.rmse_mm, "tuned_rmse_mm": b.rmse_mm, "rmse_change_percent": change,
            "start_max_error_mm": a.max_error_mm, "tuned_max_error_mm": b.max_error_mm,
            "start_status": a.status, "tuned_status": b.status,
            "infeasible": a.key in result.infeasible,
        })
    return rows


def write_cases(result: TuneResult) -> Path:
    path = Path(result.folder) / CASES_CSV
    rows = case_rows(result)
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(list(rows[0]) if rows else ["case"])
    for row in rows:
        writer.writerow([_mm(v) if isinstance(v, float) or v is None else v for v in row.values()])
    return _write_in_folder(path, text.getvalue())


# --------------------------------------------------------------------------------------------
# Plots


def plot_convergence(result: TuneResult) -> Path:
    """Cost per evaluation (decade scale) and the best so far; penalised candidates marked."""
    from pneumo_cli import svgplot

    index = np.array([e.index for e in result.history], dtype=float)
    costs = np.array([e.cost for e in result.history], dtype=float)
    penalised = np.array([e.penalised for e in result.history], dtype=bool)
    unit = "× the start" if result.objective.endswith("-ratio") else "mm"
    traces = []
    if not penalised.all():
        traces.append(svgplot.Trace(np.where(penalised, np.nan, costs), "candidate", svgplot.COLOURS[0], style="dots"))
    if penalised.any():
        traces.append(svgplot.Trace(np.where(penalised, costs, np.nan), "penalised (an unstable case)", svgplot.COLOURS[3],
                                    style="crosses"))
    traces.append(svgplot.Trace(np.minimum.accumulate(costs) if costs.size else costs, "best so far", "#000000", style="step"))
    panel = svgplot.Panel(f"cost ({result.objective} RMSE) [{unit}]", traces, log_y=True)
    title = f"{result.controller} · {result.method.split(' ')[0]} · seed {result.seed}"
    return svgplot.write_figure(Path(result.folder) / CONVERGENCE, [panel], index, title, "evaluation")


def worst_case(result: TuneResult) -> int:
    """The case whose tuned RMSE is largest among the feasible ones (else among all)."""
    feasible = [i for i, c in enumerate(result.tuned_runs) if c.key not in result.infeasible] or list(range(len(result.tuned_runs)))
    return max(feasible, key=lambda i: (result.tuned_runs[i].status != "ok", result.tuned_runs[i].rmse_mm or 0.0))


def plot_overlay(result: TuneResult) -> Path | None:
    """Reference, start and tuned positions and errors of the worst case."""
    from pneumo_cli import svgplot
    from pneumo_cli.recorder import read_csv

    if not result.tuned_runs:
        return None
    i = worst_case(result)
    a, b = result.start_runs[i], result.tuned_runs[i]
    if not (a.folder and b.folder and (Path(a.folder) / "log.csv").is_file() and (Path(b.folder) / "log.csv").is_file()):
        return None
    logs = [read_csv(Path(f) / "log.csv") for f in (a.folder, b.folder)]
    positions = [svgplot.Trace(logs[0]["y_ref"] * 1e3, "desired", svgplot.REFERENCE_GREY, dashed=True, x=logs[0]["t"])]
    errors = []
    for log, label, colour, score in ((logs[0], "start", svgplot.COLOURS[1], a), (logs[1], "tuned", svgplot.COLOURS[0], b)):
        y = log["y_true"] if "y_true" in log and np.all(np.isfinite(log["y_true"][:1])) else log["y"]
        rmse = "—" if score.rmse_mm is None else format_number(score.rmse_mm, 4)
        positions.append(svgplot.Trace(y * 1e3, f"{label} (RMSE {rmse} mm)", colour, x=log["t"]))
        errors.append(svgplot.Trace((log["y_ref"] - y) * 1e3, label, colour, x=log["t"]))
    panels = [svgplot.Panel("position [mm]", positions), svgplot.Panel("tracking error [mm]", errors, zero_line=True)]
    return svgplot.write_figure(Path(result.folder) / OVERLAY, panels, logs[0]["t"],
                                f"worst case {a.key}: start vs tuned gains", "time [s]")


# --------------------------------------------------------------------------------------------
# The overlay profile


def _unit_texts(plan: TunePlan) -> dict[str, str]:
    """The unit each gain of the start set is written in by the base profile (e.g. ``1/s``), if any."""
    from pneumo_cli import units
    from pneumo_cli.profiles import loader

    try:
        data, _ = loader.read_profile(plan.profile, loader.SYSTEMS)
    except PneumoError:
        return {}
    entry = ((data.get("controllers") or {}).get(plan.controller) or {})
    gains = (entry.get("gains") or {}).get(plan.start_set or entry.get("gain_set") or "") or {}
    out = {}
    for name, raw in gains.items() if isinstance(gains, dict) else ():
        if isinstance(raw, str):
            number, _, unit = raw.strip().partition(" ")
            try:
                float(number)
                units.parse_unit(unit)
            except (ValueError, units.UnitError):
                continue
            if unit.strip():
                out[name] = unit.strip()
    return out


def _in_unit(value: float, unit: str | None) -> Any:
    from pneumo_cli import units

    if not unit:
        return float(value)
    scale, _ = units.parse_unit(unit)
    return f"{value / scale:.6g} {unit}"


def _base_reference(plan: TunePlan, path: Path) -> str:
    """How the overlay names its base: the shipped name, or the base's path relative to the overlay."""
    ref = plan.profile
    if not (ref.endswith((".yaml", ".yml")) or "/" in ref or "\\" in ref or Path(ref).is_dir()):
        return ref
    base = Path(ref).resolve()
    from pneumo_cli.runfolder import is_stream

    if is_stream(path):  # a device has no folder to be relative to
        return str(base)
    try:
        return os.path.relpath(base, path.resolve().parent)
    except ValueError:  # another drive (Windows)
        return str(base)


def overlay_text(plan: TunePlan, gains: Mapping[str, float], name: str, path: Path, note: str = "") -> str:
    """A profile that extends the tuned profile with ``controllers.<ctrl>.gains.<name>``."""
    import yaml

    units_of = _unit_texts(plan)
    body = {
        "extends": _base_reference(plan, path),
        "controllers": {plan.controller: {"gains": {name: {k: _in_unit(v, units_of.get(k)) for k, v in gains.items()}}}},
    }
    header = [f"# {plan.system_name} with the gain set controllers.{plan.controller}.gains.{name}, written by `pneumo tune gains`."]
    if note:
        header.append(f"# {note}")
    header.append(f"# Use it with: pneumo sim --profile {path} --ctrl {plan.controller} --gains {name}")
    return "\n".join(header) + "\n" + yaml.safe_dump(body, sort_keys=False, allow_unicode=True)


def write_profile(plan: TunePlan, gains: Mapping[str, float], name: str, path: Path, note: str = "", overwrite: bool = False) -> Path:
    """Write the overlay all or nothing (:func:`pneumo_cli.runfolder.write_output`), after checking
    that it loads with ``--gains name`` to the same gains; an existing file only with ``overwrite``."""
    from pneumo_cli import build, runfolder
    from pneumo_cli.profiles import loader

    path = Path(path)
    text = overlay_text(plan, gains, name, path, note)

    def reads_back(written: Path) -> None:
        system, source = loader.load_system(str(written))
        build.check_system(system, source)
        choice = build.choose_controller(system, plan.controller, name, None, None, source)
        loaded = {k: float(v) for k, v in choice.gains_dump.items()}
        if any(not math.isclose(loaded[k], float(v), rel_tol=1e-5) for k, v in gains.items()):
            raise PneumoError(f"--write {path}: the written gains did not read back ({loaded} vs {dict(gains)})")

    return runfolder.write_output(path, text, "--write", overwrite=overwrite, check=reads_back, create_parents=True)
