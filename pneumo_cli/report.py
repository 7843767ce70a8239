"""Reproduce the thesis's simulation tables and compare our RMSE with the published numbers.

* Table 4.4.1 — RMSE of the two nonlinear controllers (inverse dynamics, backstepping) on the four
  trajectories of Table 4.3.1 (step-20mm, ramp-5mms, sine-1hz, sine-2hz) with the ``simulation``
  gains (4.3.2, 4.4.2) and the identified (bipolynomial) valves.
* Table 5.4.2 — the ``retuned`` gains of Table 5.4.1 on a 7.5 mm sine at 1, 2, 3 and 4 Hz (the
  sine-1hz trajectory with ``trajectory.frequency`` overridden), with ideal valves (the desired
  chamber flow delivered without limit, 5.4) and with the real (bipolynomial) valve models.

Every run uses ``sensors=observer`` (exact position and pressures, velocity and acceleration from
the observer 4.2.3; the thesis's simulations had exact measurements). The cases run on the batch
engine (every core by default, or any executor); each leaves its own run folder under the report
folder.

Each case gets a ratio ours/thesis and is *flagged* when the two differ by more than a factor
:data:`FLAG_FACTOR`. Each run also gets a *status* by a stated criterion (:func:`classify`), so that
an unstable run reads "oscillating/diverged" and not just as a big number.

The rig's experiments (Tables 4.5.1, 4.5.2, 4.5.3, 5.2.1-5.2.4, 5.3.4, 5.3.5; the shipped data of
:mod:`pneumo_cli.experiments`) are :class:`Experiment` cases: every cell the rig ran, the unstable
ones included, :data:`REPEATS` seeds each on the system's rig-grade twin, compared against the
measured position as the rig's numbers are (``rmse_measured_mm``), with both statuses; see
docs/thesis-tables.md for the JSON they give.
"""

from __future__ import annotations

import math
import re
import shlex
import statistics
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from pneumo_cli import experiments
from pneumo_cli.errors import PneumoError
from pneumo_cli.batch import Executor, Outcome, RunSpec, RunStatus, make_executor, run_batch, run_spec
from pneumo_cli.metrics import CRITERION, DIVERGED_FRACTION, END_STOP_MARGIN_M, classify  # noqa: F401 (re-exported)
from pneumo_cli.units import format_number

#: A case is flagged when ours/thesis (or thesis/ours) exceeds this.
FLAG_FACTOR = 1.5

ID, BS, PVA = "inverse-dynamics", "backstepping", "pva"
#: Short controller names in the printed tables.
SHORT = {ID: "ID", BS: "BS", PVA: "PVA"}

#: Table 4.4.1, RMSE [mm], simulation gains, real valves.
TABLE_4_4_1: dict[tuple[str, str], float] = {
    (ID, "step-20mm"): 0.0074, (ID, "ramp-5mms"): 0.0242, (ID, "sine-1hz"): 0.0324, (ID, "sine-2hz"): 0.0640,
    (BS, "step-20mm"): 0.0079, (BS, "ramp-5mms"): 0.0244, (BS, "sine-1hz"): 0.0343, (BS, "sine-2hz"): 0.0664,
}
TRAJECTORIES_4_4_1 = ("step-20mm", "ramp-5mms", "sine-1hz", "sine-2hz")

#: Table 5.4.2, RMSE [mm], retuned gains, 7.5 mm sine: (controller, valves, frequency Hz) → RMSE.
TABLE_5_4_2: dict[tuple[str, str, int], float] = {
    (ID, "ideal", 1): 0.0230, (ID, "ideal", 2): 0.0809, (ID, "ideal", 3): 0.1715, (ID, "ideal", 4): 0.2846,
    (ID, "real", 1): 0.0252, (ID, "real", 2): 13.5043, (ID, "real", 3): 14.2260, (ID, "real", 4): 17.4753,
    (BS, "ideal", 1): 0.0203, (BS, "ideal", 2): 0.0737, (BS, "ideal", 3): 0.1573, (BS, "ideal", 4): 0.2643,
    (BS, "real", 1): 15.6954, (BS, "real", 2): 16.0479, (BS, "real", 3): 16.8710, (BS, "real", 4): 22.4924,
}
FREQUENCIES_5_4_2 = (1, 2, 3, 4)
#: The valve models behind the table's two columns.
VALVE_MODELS = {"ideal": "ideal", "real": "bipolynomial"}

#: The shipped rig experiments (Tables 4.5.1-4.5.3, 5.2.1-5.2.4, 5.3.4-5.3.5): pneumo_cli/experiments.py.
EXPERIMENTS = experiments.load()

#: Table 4.5.3, RMSE [mm] measured on the rig (mean of five tests), experiment gains.
TABLE_4_5_3: dict[tuple[str, str], float] = {
    (ctrl, EXPERIMENTS.trajectory("3sd-t", i)): cell.mean
    for ctrl in (PVA, ID, BS) for i in (1, 2, 3)
    if (cell := EXPERIMENTS.rmse("3sd-t", "nominal", ctrl, i)) is not None and cell.mean is not None
}
TRAJECTORIES_4_5_3 = ("step-20mm", "ramp-5mms", "sine-1hz")

#: Tables 5.3.4 and 5.3.5, RMSE [mm] measured on the rigs (mean of five), Table 5.3.3 gains:
#: (system, controller, trajectory index 1-4) -> RMSE, or None where the thesis reports "unstable".
TABLE_5_3: dict[tuple[str, str, int], float | None] = {
    (c.system, c.controller, c.trajectory): c.mean for c in EXPERIMENTS.rmse_mm if c.table in ("5.3.4", "5.3.5")
}
#: The shipped trajectories of Table 5.3.2, per system, in the thesis's order 1-4.
TRAJECTORIES_5_3 = {system: tuple(EXPERIMENTS.trajectories[system]) for system in ("sm-6", "rm59104")}

#: The simulation tables (one run per cell, sensors observer) and the experiment tables (the
#: rig's five tests against five seeds, sensors full, on the system's rig-grade twin).
SIMULATION_TABLES = ("4.4.1", "5.4.2")
EXPERIMENT_TABLES = ("4.5.1", "4.5.2", "4.5.3", "5.2", "5.3")
TABLES = SIMULATION_TABLES + EXPERIMENT_TABLES
#: The simulation tables the thesis gives; the experiment tables run on request.
DEFAULT_TABLES = SIMULATION_TABLES
TITLES = {
    "4.4.1": "Table 4.4.1 · RMSE in mm · simulation gains · real (bipolynomial) valves · sensors observer",
    "5.4.2": "Table 5.4.2 · RMSE in mm · retuned gains · 7.5 mm sine · ideal vs real valves · sensors observer",
    "4.5.1": "Table 4.5.1 · steady-state error of the step, ± mm · experiment gains · per test (rig) and per seed (ours, measured)",
    "4.5.2": "Table 4.5.2 · RMSE in mm · 3SD-T · experiment gains · rig: five tests",
    "4.5.3": "Table 4.5.3 · RMSE in mm · 3SD-T · PVA and the nonlinear controllers · experiment gains",
    "5.2": "Tables 5.2.1–5.2.4 · RMSE in mm · 3SD-T · payload (plant only) and vertical mounting · experiment gains",
    "5.3": "Tables 5.3.4–5.3.5 · RMSE in mm · SM-6 and RM59104 · Table 5.3.3 gains",
}
#: The thesis's five repeats of every experiment: five sensor-noise seeds (RunSpec.seed).
REPEATS = 5
#: The experiments' sensor mode: noise, ADC, low-pass and observer, as on a rig.
EXPERIMENT_SENSORS = "full"
#: A rig-grade twin of system S is the profile ``S`` + this suffix (an ``extends:`` overlay).
RIG_SUFFIX = "-rig"
#: Ours lies within the rig's spread when |ours − rig mean| ≤ this many of the rig's sd.
SPREAD_SDS = 2.0


@dataclass
class Case:
    """One simulation of one table cell."""

    table: str
    controller: str
    trajectory: str
    gains: str
    valves: str                 # "real" or "ideal"
    frequency_Hz: float | None  # the sine's frequency override (Table 5.4.2)
    thesis_rmse_mm: float | None  # None: the thesis reports the case unstable
    sensors: str = "observer"
    profile: str | None = None  # None: the report's profile

    @property
    def key(self) -> str:
        freq = f"-{self.frequency_Hz:g}hz" if self.frequency_Hz is not None else ""
        system = f"-{self.profile}" if self.profile else ""
        return f"t{self.table.replace('.', '')}{system}-{self.controller}-{self.trajectory}{freq}-{self.valves}"

    @property
    def label(self) -> str:
        if self.frequency_Hz is not None:
            return f"{self.frequency_Hz:g} Hz {self.valves}"
        return self.trajectory


@dataclass
class CaseResult:
    case: Case
    folder: str
    rmse_mm: float | None
    max_error_mm: float | None
    sse_mm: float | None
    ratio: float | None
    flagged: bool
    status: str
    reason: str
    stop_reason: str | None
    seconds: float
    error: str | None = None

    def as_dict(self) -> dict:
        data = asdict(self)
        data["case"] = {**asdict(self.case), "key": self.case.key}
        return data


@dataclass
class Experiment:
    """One experimental cell of the thesis: what the rig ran (system, scenario, controller,
    trajectory) and what its five tests measured. Ours: the same, once per noise seed, on the
    system's rig-grade twin (or the profile chosen), ``sensors full``, the ``experiment`` gains."""

    table: str                  # the report's table: 4.5.1, 4.5.2, 4.5.3, 5.2, 5.3
    source: str                 # the thesis's table the rig's numbers come from (e.g. 5.2.1)
    system: str
    scenario: str               # nominal, payload 2.326 kg, payload 1.106 kg, vertical
    controller: str
    trajectory: str
    trajectory_index: int       # 1-4: Table 4.3.1 (3SD-T), Table 5.3.2 (SM-6, RM59104)
    quantity: str               # "rmse" (Tables 4.5.2-5.3.5) or "sse" (Table 4.5.1)
    thesis_status: str          # "ok" | "unstable"
    thesis_rmse_mm: float | None  # the rig's mean RMSE; None where unstable (and in Table 4.5.1)
    thesis_sd_mm: float | None
    thesis_tests_mm: list[float] | None
    thesis_sse_mm: float | None = None             # Table 4.5.1: the stated range, ± mm
    thesis_sse_tests_mm: list[float] | None = None
    gains: str = "experiment"
    sensors: str = EXPERIMENT_SENSORS
    plant: tuple[tuple[str, Any], ...] = ()
    set: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        return f"t{self.table.replace('.', '')}-{self.system}-{_slug(self.scenario)}-{self.controller}-{self.trajectory}"

    @property
    def label(self) -> str:
        where = self.scenario if self.table == "5.2" else None  # 5.3: the trajectories name their system
        return f"{where} · {self.trajectory_index} {self.trajectory}" if where else f"{self.trajectory_index} {self.trajectory}"

    @property
    def run_cell(self) -> tuple:
        """What the runs depend on: cases of different tables with the same cell share their runs."""
        return (self.system, self.scenario, self.controller, self.trajectory, self.gains, self.sensors)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")


@dataclass
class SeedRun:
    """One repeat of an experimental cell: the run of one noise seed."""

    seed: int
    key: str
    status: str
    reason: str
    rmse_mm: float | None
    rmse_measured_mm: float | None
    max_error_mm: float | None
    max_error_measured_mm: float | None
    sse_mm: float | None
    sse_measured_mm: float | None
    stop_reason: str | None
    folder: str | None
    command: str                # the `pneumo sim` command that repeats the run
    seconds: float


@dataclass
class ExperimentResult:
    """Our five seeds against the rig's five tests: mean ± sd (over the repeats that stayed stable,
    over every repeat where none did), the ratio against the measurement, the flags, both statuses."""

    case: Experiment
    profile: str
    runs: list[SeedRun]
    statuses: list[str]
    status: str                 # ok; oscillating/diverged when any repeat is; error when one could not run
    stable_runs: int
    rmse_mm: float | None       # against the truth
    rmse_sd_mm: float | None
    rmse_measured_mm: float | None  # against the logged measurement, as the rig's
    rmse_measured_sd_mm: float | None
    sse_mm: float | None
    sse_measured_mm: float | None
    sse_measured_range_mm: float | None  # the worst repeat's: what Table 4.5.1's range is
    ratio: float | None         # ours (measured) / the rig's
    within_factor: bool | None  # ratio within [1/1.5, 1.5]
    within_2sd: bool | None     # |ours − the rig's mean| ≤ 2 sd of the rig's tests
    status_agrees: bool
    flagged: bool
    flag: str | None            # why it is flagged, None when it is not
    seconds: float
    error: str | None = None

    @property
    def reason(self) -> str:
        reasons = [f"seed {r.seed}: {r.reason}" for r in self.runs if r.status != RunStatus.OK.value]
        return "; ".join(reasons) if reasons else (self.runs[0].reason if self.runs else "")

    def as_dict(self) -> dict:
        data = asdict(self)
        data["case"] = {**asdict(self.case), "key": self.case.key, "profile": self.profile,
                        "seeds": [r.seed for r in self.runs], "plant": dict(self.case.plant), "set": dict(self.case.set)}
        data["reason"] = self.reason
        return data


@dataclass
class Report:
    folder: str
    profile: str
    sensors: str
    cases: list[Any] = field(default_factory=list)  # CaseResult (simulation tables), ExperimentResult
    flag_factor: float = FLAG_FACTOR
    criterion: str = ""
    profiles: dict[str, str] = field(default_factory=dict)  # the experiment tables' profile per system
    repeats: int = REPEATS
    notes: list[str] = field(default_factory=list)
    changes: list[dict] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        data = {
            "folder": self.folder,
            "profile": self.profile,
            "sensors": self.sensors,
            "flag_factor": self.flag_factor,
            "status_criterion": self.criterion,
            "cases": [c.as_dict() for c in self.cases],
        }
        if self.profiles:
            data.update({"profiles": self.profiles, "repeats": self.repeats, "spread_sds": SPREAD_SDS,
                         "notes": self.notes, "changes": self.changes, "summary": self.summary})
        return data


def check_tables(tables: Iterable[str]) -> list[str]:
    tables = list(tables)
    unknown = [t for t in tables if t not in TABLES]
    if unknown:
        raise ValueError(f"unknown table {', '.join(unknown)}; expected {', '.join(TABLES)}")
    return tables


def cases(tables: Iterable[str] = DEFAULT_TABLES) -> list[Case | Experiment]:
    """The cases of the chosen tables, in the thesis's row order."""
    tables = check_tables(tables)
    out: list[Case | Experiment] = []
    if "4.4.1" in tables:
        for ctrl in (ID, BS):
            for traj in TRAJECTORIES_4_4_1:
                out.append(Case("4.4.1", ctrl, traj, "simulation", "real", None, TABLE_4_4_1[(ctrl, traj)]))
    if "5.4.2" in tables:
        for ctrl in (ID, BS):
            for valves in ("ideal", "real"):
                for f in FREQUENCIES_5_4_2:
                    out.append(Case("5.4.2", ctrl, "sine-1hz", "retuned", valves, float(f), TABLE_5_4_2[(ctrl, valves, f)]))
    out.extend(experiment_cases(tables))
    return out


def _experiment(table: str, cell: experiments.RmseCell, source: str | None = None) -> Experiment:
    return Experiment(
        table=table, source=source or cell.table, system=cell.system, scenario=cell.scenario,
        controller=cell.controller, trajectory=cell.trajectory_name,
        trajectory_index=cell.trajectory, quantity="rmse", thesis_status=cell.status, thesis_rmse_mm=cell.mean,
        thesis_sd_mm=cell.sd, thesis_tests_mm=list(cell.tests) if cell.tests else None, gains=cell.gains,
        sensors=EXPERIMENTS.sensors, plant=cell.plant, set=cell.set,
    )


def experiment_cases(tables: Iterable[str]) -> list[Experiment]:
    """The experimental cells of the chosen tables (4.5.1, 4.5.2, 4.5.3, 5.2, 5.3), in the thesis's order.

    Table 5.2 holds the nominal rows Tables 5.2.2 and 5.2.4 print (Table 4.5.2's means) beside the
    changed payloads and the vertical mounting, so that the change against nominal is ours too."""
    tables = check_tables(tables)
    data = EXPERIMENTS
    out: list[Experiment] = []
    if "4.5.1" in tables:
        for sse in data.sse_mm:
            # the runs are those of the same step in Table 4.5.2 (its gains and changes)
            step = data.rmse(sse.system, sse.scenario, sse.controller, sse.trajectory)
            out.append(Experiment(
                table="4.5.1", source=sse.table, system=sse.system, scenario=sse.scenario, controller=sse.controller,
                trajectory=sse.trajectory_name, trajectory_index=sse.trajectory,
                quantity="sse", thesis_status="ok", thesis_rmse_mm=None, thesis_sd_mm=None, thesis_tests_mm=None,
                thesis_sse_mm=sse.range, thesis_sse_tests_mm=list(sse.tests), gains=step.gains if step else "experiment",
                sensors=data.sensors, plant=step.plant if step else (), set=step.set if step else (),
            ))
    if "4.5.2" in tables:
        out += [_experiment("4.5.2", c) for c in data.rmse_mm if c.table == "4.5.2"]
    if "4.5.3" in tables:
        for ctrl in (PVA, ID, BS):
            for index in (1, 2, 3):  # Table 4.5.3 prints Table 4.5.2's means beside PVA's
                cell = data.rmse("3sd-t", "nominal", ctrl, index)
                if cell is not None:
                    out.append(_experiment("4.5.3", cell, "4.5.3"))
    if "5.2" in tables:
        changed = [c for c in data.rmse_mm if c.table in ("5.2.1", "5.2.2", "5.2.3")]
        indices = sorted({c.trajectory for c in changed})
        for ctrl in (ID, BS):
            for index in indices:
                nominal = data.rmse("3sd-t", "nominal", ctrl, index)
                if nominal is not None:
                    out.append(_experiment("5.2", nominal, "5.2.2"))
        out += [_experiment("5.2", c) for c in changed]
    if "5.3" in tables:
        out += [_experiment("5.3", c) for c in data.rmse_mm if c.table in ("5.3.4", "5.3.5")]
    return out


def ratio(ours: float | None, thesis: float | None) -> float | None:
    if ours is None or thesis is None or not math.isfinite(ours) or thesis <= 0:
        return None
    return ours / thesis


def is_flagged(r: float | None, factor: float = FLAG_FACTOR) -> bool:
    """More than ``factor`` apart either way (a missing number is flagged too)."""
    return r is None or r > factor or r < 1.0 / factor


def spec_of(case: Case, root: str | Path, profile: str = "3sd-t", sensors: str = "observer") -> RunSpec:
    """The batch engine's run of one case, into ``root/<case key>``."""
    sets: tuple[tuple[str, object], ...] = ()
    if case.frequency_Hz is not None:
        sets = (("trajectory.frequency", f"{case.frequency_Hz:g} Hz"),)
    return RunSpec(
        key=case.key, profile=case.profile or profile, ctrl=case.controller, traj=case.trajectory, gains=case.gains,
        set=sets, sensors=case.sensors or sensors, valve_model=VALVE_MODELS[case.valves],
        out=str(Path(root) / case.key), plots=False,
    )


def result_of(case: Case, outcome: Outcome, root: str | Path) -> CaseResult:
    """A case's line of the table from its run's outcome."""
    folder = outcome.folder or str(Path(root) / case.key)
    if outcome.status == RunStatus.ERROR:
        return CaseResult(case, folder, None, None, None, None, True, RunStatus.ERROR.value, outcome.reason, None,
                          outcome.seconds, outcome.reason)
    m = outcome.metrics
    r = ratio(m["rmse_mm"], case.thesis_rmse_mm)
    status = outcome.status.value
    # Where the thesis reports "unstable", a disagreement is our run being stable.
    flagged = (status == RunStatus.OK.value) if case.thesis_rmse_mm is None else is_flagged(r)
    return CaseResult(
        case, folder, m["rmse_mm"], m["max_error_mm"], m["sse_mm"], r, flagged, status, outcome.reason,
        m["stop_reason"], outcome.seconds,
    )


def run_case(case: Case, root: str, profile: str = "3sd-t", sensors: str = "observer") -> CaseResult:
    """Simulate one case into ``root/<case key>`` in this process."""
    return result_of(case, run_spec(spec_of(case, root, profile, sensors)), root)


# ---------------------------------------------------------------------------------------------
# The experiments: five seeds per cell on the rig-grade twin.


def experiment_profile(system: str, chosen: Mapping[str, str] | None = None) -> tuple[str, str | None]:
    """(profile, note) the cells of ``system`` run on: the one chosen for it, else its rig-grade
    twin ``<system>-rig``, else (with a note saying so) the model profile itself."""
    if chosen and system in chosen:
        return chosen[system], None
    from pneumo_cli.profiles import loader

    twin = system + RIG_SUFFIX
    if twin in loader.available(loader.SYSTEMS):
        return twin, None
    return system, f"no rig-grade profile {twin}: the {system} cells ran on the model profile {system}"


def _run_key(case: Experiment, profile: str, seed: int) -> str:
    return f"x-{_slug(profile)}-{_slug(case.scenario)}-{case.controller}-{case.trajectory}-seed{seed}"


def experiment_spec(case: Experiment, profile: str, seed: int, root: str | Path | None = None) -> RunSpec:
    """One repeat of an experimental cell; ``root``: keep its run folder there (else none is written,
    and the batch takes its compiled path)."""
    key = _run_key(case, profile, seed)
    return RunSpec(
        key=key, profile=profile, ctrl=case.controller, traj=case.trajectory, gains=case.gains, set=case.set,
        plant=case.plant, sensors=case.sensors, seed=seed, out=None if root is None else str(Path(root) / key),
        plots=False,
    )


def command_of(spec: RunSpec) -> str:
    """The ``pneumo sim`` command that repeats a run."""
    parts = ["pneumo", "sim", "--profile", spec.profile]
    for option, value in (("--ctrl", spec.ctrl), ("--traj", spec.traj), ("--gains", spec.gains), ("--sensors", spec.sensors)):
        if value:
            parts += [option, str(value)]
    for key, value in spec.overrides():
        parts += ["--set", f"{key}={value}"]
    return shlex.join(parts)


def _mean_sd(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else None)


def _finite(values) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(v)]


def experiment_result(case: Experiment, profile: str, runs: list[tuple[RunSpec, Outcome]]) -> ExperimentResult:
    """A cell's line from its repeats' outcomes."""
    seeds = []
    for spec, outcome in runs:
        m = outcome.metrics
        seeds.append(SeedRun(
            seed=int(spec.seed or 0), key=spec.key, status=outcome.status.value, reason=outcome.reason,
            rmse_mm=outcome.rmse_mm, rmse_measured_mm=outcome.rmse_measured_mm,
            max_error_mm=outcome.metric("max_error_mm"), max_error_measured_mm=outcome.metric("max_error_measured_mm"),
            sse_mm=outcome.sse_mm, sse_measured_mm=outcome.sse_measured_mm, stop_reason=m.get("stop_reason"),
            folder=outcome.folder, command=command_of(spec), seconds=outcome.seconds,
        ))
    statuses = [r.status for r in seeds]
    errors = [r for r in seeds if r.status == RunStatus.ERROR.value]
    stable = [r for r in seeds if r.status == RunStatus.OK.value]
    if errors:
        status = RunStatus.ERROR.value
    elif len(stable) < len(seeds):
        status = RunStatus.UNSTABLE.value
    else:
        status = RunStatus.OK.value
    pool = stable or [r for r in seeds if r.status != RunStatus.ERROR.value]
    rmse, rmse_sd = _mean_sd(_finite(r.rmse_mm for r in pool))
    measured, measured_sd = _mean_sd(_finite(r.rmse_measured_mm for r in pool))
    sse, _ = _mean_sd(_finite(r.sse_mm for r in pool))
    sse_measured_all = _finite(r.sse_measured_mm for r in pool)
    sse_measured, _ = _mean_sd(sse_measured_all)
    sse_range = max(sse_measured_all) if sse_measured_all else None
    thesis_ok = case.thesis_status == "ok"
    ours_ok = status == RunStatus.OK.value
    r = None
    if thesis_ok and stable:
        r = ratio(sse_range, case.thesis_sse_mm) if case.quantity == "sse" else ratio(measured, case.thesis_rmse_mm)
    within_factor = None if r is None else not is_flagged(r)
    within_2sd = None
    if case.quantity == "rmse" and thesis_ok and stable and measured is not None and case.thesis_sd_mm is not None \
            and case.thesis_rmse_mm is not None:
        within_2sd = abs(measured - case.thesis_rmse_mm) <= SPREAD_SDS * case.thesis_sd_mm
    agrees = thesis_ok == ours_ok and not errors
    reasons = []
    if not agrees:
        ours = status if not errors else f"error ({errors[0].reason})"
        unstable = len(seeds) - len(stable) - len(errors)
        reasons.append(f"status: rig {case.thesis_status}, ours {ours} ({unstable} of {len(seeds)} repeats unstable)")
    if within_factor is False and r is not None:
        reasons.append(f"ratio {r:.3g} outside x{FLAG_FACTOR:g}")
    return ExperimentResult(
        case=case, profile=profile, runs=seeds, statuses=statuses, status=status, stable_runs=len(stable),
        rmse_mm=rmse, rmse_sd_mm=rmse_sd, rmse_measured_mm=measured, rmse_measured_sd_mm=measured_sd,
        sse_mm=sse, sse_measured_mm=sse_measured, sse_measured_range_mm=sse_range, ratio=r,
        within_factor=within_factor, within_2sd=within_2sd, status_agrees=agrees, flagged=bool(reasons),
        flag="; ".join(reasons) or None, seconds=sum(run.seconds for run in seeds),
        error=errors[0].reason if errors else None,
    )


def _change(values: list[float | None], nominal: list[float | None]) -> float | None:
    if any(v is None for v in values + nominal) or not nominal:
        return None
    total = sum(v for v in nominal if v is not None)
    return 100.0 * (sum(v for v in values if v is not None) / total - 1.0) if total > 0 else None


def experiment_changes(results: list[ExperimentResult]) -> list[dict]:
    """Table 5.2's changes against nominal, as the thesis reads them (the RMSE averaged over the
    trajectories, 5.2.1-5.2.2): ours against the measurement and the truth, the rig's from its
    tables' means, and the change the text states."""
    rows = [r for r in results if r.case.table == "5.2"]
    nominal = {(r.case.controller, r.case.trajectory_index): r for r in rows if r.case.scenario == "nominal"}
    out = []
    for scenario in dict.fromkeys(r.case.scenario for r in rows if r.case.scenario != "nominal"):
        for ctrl in dict.fromkeys(r.case.controller for r in rows):
            members = sorted((r for r in rows if r.case.scenario == scenario and r.case.controller == ctrl),
                             key=lambda r: r.case.trajectory_index)
            refs = [nominal.get((ctrl, r.case.trajectory_index)) for r in members]
            if not members or any(ref is None for ref in refs):
                continue
            references = [ref for ref in refs if ref is not None]
            stated = EXPERIMENTS.stated_change(scenario, ctrl)
            stable = all(r.status == RunStatus.OK.value for r in members)
            out.append({
                "scenario": scenario, "controller": ctrl, "trajectories": [r.case.trajectory_index for r in members],
                "ours_pct": _change([r.rmse_measured_mm for r in members], [n.rmse_measured_mm for n in references]) if stable else None,
                "ours_truth_pct": _change([r.rmse_mm for r in members], [n.rmse_mm for n in references]) if stable else None,
                "thesis_pct": _change([r.case.thesis_rmse_mm for r in members], [n.case.thesis_rmse_mm for n in references]),
                "stated_pct": stated.percent if stated else None,
                "status": "ok" if stable else "unstable",  # the thesis's words, to compare with its status
                "thesis_status": "ok" if all(r.case.thesis_status == "ok" for r in members) else "unstable",
            })
    return out


def experiment_summary(results: list[ExperimentResult]) -> dict:
    """Counts over the distinct cells (a cell two tables print counts once): statuses matched, the
    rig's stable cells within x1.5 and within its mean ± 2 sd, and every status disagreement."""
    seen: dict[tuple, ExperimentResult] = {}
    for r in results:
        seen.setdefault((r.case.quantity, *r.case.run_cell), r)
    cells = list(seen.values())
    rmse = [r for r in cells if r.case.quantity == "rmse"]
    stable_rig = [r for r in rmse if r.case.thesis_status == "ok"]
    sse = [r for r in cells if r.case.quantity == "sse"]
    return {
        "cells": len(rmse),
        "status_matched": sum(1 for r in rmse if r.status_agrees),
        "rig_stable": len(stable_rig),
        "within_factor": sum(1 for r in stable_rig if r.within_factor),
        "within_2sd": sum(1 for r in stable_rig if r.within_2sd),
        "sse_cells": len(sse),
        "sse_within_factor": sum(1 for r in sse if r.within_factor),
        "status_disagreements": [f"{r.case.key}: {r.flag}" for r in cells if not r.status_agrees],
    }


def default_folder(root: Path = Path("runs")) -> Path:
    from pneumo_cli.session import fresh_folder

    return fresh_folder(root, "report-")


def thesis_report(
    out: Path | None = None,
    tables: Iterable[str] = DEFAULT_TABLES,
    profile: str | None = None,
    workers: int | None = None,
    on_result: Callable[[Any], None] | None = None,
    executor: Executor | str | None = None,
    profiles: Mapping[str, str] | None = None,
    repeats: int = REPEATS,
    keep_runs: bool = False,
) -> Report:
    """Run the cases of ``tables`` on the batch engine and compare with the thesis.

    ``profile``: the simulation tables' profile (default ``3sd-t``) and, when given, the 3SD-T
    experiments'; ``profiles``: an experiment profile per system (``{"sm-6": "my-sm-6"}``); the
    experiments default to each system's rig-grade twin ``<system>-rig`` (the model profile where
    there is none, with a note). ``repeats``: seeds per experimental cell (the thesis's five tests).
    ``keep_runs``: keep every experiment run's folder (slower: the compiled batch writes none).
    ``executor``: an :class:`~pneumo_cli.batch.Executor` or its text (``local:N``, ``serial``,
    ``dask://HOST:PORT``); default: local processes, ``workers`` of them (every core).
    Writes ``report.json`` into the report folder next to the kept run folders.
    """
    todo = cases(tables)
    simulation = [c for c in todo if isinstance(c, Case)]
    experimental = [c for c in todo if isinstance(c, Experiment)]
    sim_profile = profile or "3sd-t"
    chosen = dict(profiles or {})
    if profile is not None:
        chosen.setdefault("3sd-t", profile)
    used: dict[str, str] = {}
    notes: list[str] = []
    for system in dict.fromkeys(c.system for c in experimental):
        used[system], note = experiment_profile(system, chosen)
        if note:
            notes.append(note)
    if profile is not None and not simulation and "3sd-t" not in used:
        raise PneumoError(f"--profile {profile}: a bare profile is the 3SD-T's and the simulation tables', and these "
                          f"tables have neither; give SYSTEM=NAME ({', '.join(f'{k}=...' for k in used)})")
    unknown = sorted(set(chosen) - set(used) - {"3sd-t"})
    if unknown:
        raise PneumoError(f"--profile {unknown[0]}=...: no table asked for runs the {unknown[0]} system; "
                          f"systems of these tables: {', '.join(used) or 'none'}")
    from pneumo_cli.profiles import loader

    for name in dict.fromkeys([*used.values(), *([sim_profile] if simulation else [])]):
        loader.load_system(name)  # a bad profile is one line now, not an error in every run
    folder = Path(out) if out is not None else default_folder()
    folder.mkdir(parents=True, exist_ok=True)
    by_key = {case.key: case for case in simulation}
    specs = [spec_of(case, folder, sim_profile) for case in simulation]
    runs_of: dict[str, list[RunSpec]] = {}
    spec_by_key: dict[str, RunSpec] = {}
    for case in experimental:
        mine = [experiment_spec(case, used[case.system], seed, folder / "runs" if keep_runs else None)
                for seed in range(repeats)]
        runs_of[case.key] = mine
        for spec in mine:
            if spec.key not in spec_by_key:
                spec_by_key[spec.key] = spec
                specs.append(spec)
    waiting = {case.key: {s.key for s in runs_of[case.key]} for case in experimental}
    outcomes: dict[str, Outcome] = {}
    results: dict[str, Any] = {}

    def finished(outcome: Outcome) -> None:
        if outcome.key in by_key:
            res: Any = result_of(by_key[outcome.key], outcome, folder)
            results[outcome.key] = res
            if on_result:
                on_result(res)
            return
        outcomes[outcome.key] = outcome
        for case in experimental:
            pending = waiting.get(case.key)
            if pending and outcome.key in pending:
                pending.discard(outcome.key)
                if not pending:
                    res = experiment_result(case, used[case.system], [(s, outcomes[s.key]) for s in runs_of[case.key]])
                    results[case.key] = res
                    if on_result:
                        on_result(res)

    own = executor is None or isinstance(executor, str)
    ex = make_executor(executor, workers) if executor is None or isinstance(executor, str) else executor
    try:
        run_batch(specs, ex, on_outcome=finished)
    finally:
        if own:
            ex.close()
    sensors = ", ".join(sorted({c.sensors for c in todo}))
    ordered = [results[c.key] for c in todo]
    done = [r for r in ordered if isinstance(r, ExperimentResult)]
    report = Report(str(folder), sim_profile, sensors, ordered, FLAG_FACTOR, CRITERION, used, repeats, notes,
                    experiment_changes(done), experiment_summary(done) if done else {})
    from pneumo_cli import runfolder

    # through the one writer: all or nothing, a symlink planted in the folder not followed
    runfolder.write_output(folder / "report.json", runfolder.strict_json(report.as_dict(), indent=2) + "\n", "--out", inside=True)
    return report


def thesis_text(case: Case | Experiment) -> str:
    if isinstance(case, Experiment):
        if case.thesis_status == "unstable":
            return "unstable"
        if case.quantity == "sse":
            return f"±{case.thesis_sse_mm:.2f}"
        sd = f" ± {case.thesis_sd_mm:.4f}" if case.thesis_sd_mm is not None else ""
        return f"{case.thesis_rmse_mm:.4f}{sd}"
    return "unstable" if case.thesis_rmse_mm is None else f"{case.thesis_rmse_mm:.4f}"


def _ours_text(mean: float | None, sd: float | None) -> str:
    return format_number(mean, 4, fixed=True) + (f" ± {sd:.4f}" if sd is not None else "")


def _status_text(r: ExperimentResult) -> str:
    if r.status == RunStatus.OK.value:
        return "ok"
    if r.status == RunStatus.ERROR.value:
        return "error"
    return f"unstable ({len(r.runs) - r.stable_runs} of {len(r.runs)})"


def _flag_text(r: ExperimentResult) -> str:
    marks = []
    if not r.status_agrees:
        marks.append("STATUS")
    if r.within_factor is False:
        marks.append("!")
    return " ".join(marks)


#: A block of the experiment tables: (title, header, rows, per-row flagged).
Block = tuple[str, list[str], list[list[str]], list[bool]]


def experiment_blocks(report: Report) -> list[Block]:
    """The experiment tables as text cells, shared by :func:`format_text` and the CLI's tables."""
    out: list[Block] = []
    for table in EXPERIMENT_TABLES:
        rows = [r for r in report.cases if isinstance(r, ExperimentResult) and r.case.table == table]
        if not rows:
            continue
        if table == "4.5.1":
            header = ["ctrl", "case", "rig tests ± mm", "rig", "ours per seed ± mm (measured)", "ours", "ratio",
                      "rig status", "ours status", "flag"]
            body = [[SHORT.get(r.case.controller, r.case.controller), r.case.label,
                     " ".join(f"{v:.2f}" for v in r.case.thesis_sse_tests_mm or []), thesis_text(r.case),
                     " ".join(format_number(s.sse_measured_mm, 3, fixed=True) for s in r.runs),
                     format_number(r.sse_measured_range_mm, 3, fixed=True), _ratio_text(r.ratio),
                     r.case.thesis_status, _status_text(r), _flag_text(r)] for r in rows]
        else:
            header = ["ctrl", "case", "rig mm (mean ± sd)", "ours measured", "ours true", "ratio", "±2sd",
                      "rig status", "ours status", "flag"]
            body = [[SHORT.get(r.case.controller, r.case.controller), r.case.label, thesis_text(r.case),
                     _ours_text(r.rmse_measured_mm, r.rmse_measured_sd_mm), _ours_text(r.rmse_mm, r.rmse_sd_mm),
                     _ratio_text(r.ratio), {True: "in", False: "out", None: "—"}[r.within_2sd],
                     r.case.thesis_status, _status_text(r), _flag_text(r)] for r in rows]
        profiles = ", ".join(sorted({r.profile for r in rows}))
        out.append((f"{TITLES[table]} · ours: {profiles}, sensors {rows[0].case.sensors}, "
                    f"{len(rows[0].runs)} seeds", header, body, [r.flagged for r in rows]))
    if report.changes:
        header = ["scenario", "ctrl", "trajectories", "ours measured", "ours true", "rig tables", "rig stated",
                  "rig status", "ours status"]
        body = [[c["scenario"], SHORT.get(c["controller"], c["controller"]), ", ".join(map(str, c["trajectories"])),
                 _pct(c["ours_pct"]), _pct(c["ours_truth_pct"]), _pct(c["thesis_pct"]), _pct(c["stated_pct"]),
                 c["thesis_status"], c["status"]] for c in report.changes]
        out.append(("Tables 5.2.2 and 5.2.4 · change of the RMSE averaged over the trajectories, against nominal",
                    header, body, [c["status"] != c["thesis_status"] for c in report.changes]))
    return out


def _ratio_text(r: float | None) -> str:
    return "—" if r is None else f"{r:.3g}"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{value:+.0f} %"


def summary_lines(report: Report) -> list[str]:
    """What the experiment tables add up to, and every status disagreement, loudly."""
    s = report.summary
    if not s:
        return []
    lines = [
        f"experiments: {s['status_matched']} of {s['cells']} distinct cells match the rig's status; "
        f"{s['within_factor']} of the rig's {s['rig_stable']} stable cells within x{report.flag_factor:g} of its mean RMSE, "
        f"{s['within_2sd']} within its mean ± {SPREAD_SDS:g} sd"
        + (f"; steady-state error within x{report.flag_factor:g} of the rig's range: {s['sse_within_factor']} of {s['sse_cells']}"
           if s["sse_cells"] else ""),
        "ours measured: RMSE against the logged measurement (the rig's kind); ours true: against the true position; "
        "ratio = ours measured / the rig's; '!' outside the factor; STATUS: ours and the rig's disagree",
    ]
    if s["status_disagreements"]:
        lines.append(f"STATUS DISAGREES WITH THE RIG in {len(s['status_disagreements'])} cell(s):")
        lines += [f"  {d}" for d in s["status_disagreements"]]
    return lines + report.notes


def format_text(report: Report) -> str:
    """The tables side by side as plain text (ours, thesis, ratio, flag, status)."""
    lines = [
        f"profile {report.profile}, sensors={report.sensors}; RMSE in mm over every sample of the run; "
        f"'!' = ours and the thesis's differ by more than x{report.flag_factor:g}",
        f"status: {report.criterion}",
    ]
    for table in SIMULATION_TABLES:
        rows = [r for r in report.cases if isinstance(r, CaseResult) and r.case.table == table]
        if not rows:
            continue
        title = TITLES[table]
        lines += ["", title,
                  f"{'controller':18s} {'case':24s} {'ours':>9s} {'thesis':>9s} {'ratio':>7s}  {'':1s} status"]
        for r in rows:
            flag = "!" if r.flagged else " "
            ratio_text = "—" if r.ratio is None else f"{r.ratio:.3g}"
            status = r.status if r.status == "ok" else f"{r.status} ({r.reason})"
            lines.append(
                f"{r.case.controller:18s} {r.case.label:24s} {format_number(r.rmse_mm, 4, fixed=True):>9s} {thesis_text(r.case):>9s} "
                f"{ratio_text:>7s}  {flag} {status}"
            )
    for title, header, body, _ in experiment_blocks(report):
        widths = [max(len(h), *(len(row[i]) for row in body)) for i, h in enumerate(header)]
        lines += ["", title, "  ".join(h.ljust(w) for h, w in zip(header, widths))]
        lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in body]
    extra = summary_lines(report)
    if extra:
        lines += [""] + extra
    flagged = sum(1 for r in report.cases if r.flagged)
    lines += ["", f"{flagged} of {len(report.cases)} cases flagged; run folders and report.json in {report.folder}"]
    return "\n".join(lines)
