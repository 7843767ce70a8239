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
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from pneumo_cli.batch import Executor, Outcome, RunSpec, RunStatus, make_executor, run_batch, run_spec
from pneumo_cli.metrics import CRITERION, DIVERGED_FRACTION, END_STOP_MARGIN_M, classify  # noqa: F401 (re-exported)
from pneumo_cli.units import format_number

#: A case is flagged when ours/thesis (or thesis/ours) exceeds this.
FLAG_FACTOR = 1.5

ID, BS, PVA = "inverse-dynamics", "backstepping", "pva"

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

#: Table 4.5.3, RMSE [mm] measured on the rig (mean of five tests), experiment gains. Ours come
#: from the simulator with sensors=full (noise, low-pass, observer): a simulated rig, not the rig.
TABLE_4_5_3: dict[tuple[str, str], float] = {
    (PVA, "step-20mm"): 0.3091, (PVA, "ramp-5mms"): 0.6744, (PVA, "sine-1hz"): 0.9226,
    (ID, "step-20mm"): 0.0611, (ID, "ramp-5mms"): 0.0716, (ID, "sine-1hz"): 0.1241,
    (BS, "step-20mm"): 0.0737, (BS, "ramp-5mms"): 0.0971, (BS, "sine-1hz"): 0.1359,
}
TRAJECTORIES_4_5_3 = ("step-20mm", "ramp-5mms", "sine-1hz")

#: Tables 5.3.4 and 5.3.5, RMSE [mm] measured on the rigs (mean of five), Table 5.3.3 gains:
#: (system, controller, trajectory index 1-4) -> RMSE, or None where the thesis reports "unstable".
TABLE_5_3: dict[tuple[str, str, int], float | None] = {
    ("sm-6", ID, 1): 0.0449, ("sm-6", ID, 2): 0.0822, ("sm-6", ID, 3): 0.1411, ("sm-6", ID, 4): None,
    ("sm-6", BS, 1): 0.0554, ("sm-6", BS, 2): 0.0678, ("sm-6", BS, 3): 0.1090, ("sm-6", BS, 4): 0.2755,
    ("rm59104", ID, 1): 0.1236, ("rm59104", ID, 2): 0.0561, ("rm59104", ID, 3): 0.5662, ("rm59104", ID, 4): 0.5707,
    ("rm59104", BS, 1): 0.1155, ("rm59104", BS, 2): 0.0974, ("rm59104", BS, 3): 0.4505, ("rm59104", BS, 4): 0.4974,
}
#: The shipped trajectories of Table 5.3.2, per system, in the thesis's order 1-4.
TRAJECTORIES_5_3 = {
    "sm-6": ("sm-6-step-8mm", "sm-6-ramp-1mms", "sm-6-sine-1hz", "sm-6-sine-2hz"),
    "rm59104": ("rm59104-step-15mm", "rm59104-ramp-3mms", "rm59104-sine-1hz", "rm59104-sine-2hz"),
}

TABLES = ("4.4.1", "5.4.2", "4.5.3", "5.3")
#: The simulation tables the thesis gives; 4.5.3 (experiments) runs on request.
DEFAULT_TABLES = ("4.4.1", "5.4.2")
TITLES = {
    "4.4.1": "Table 4.4.1 · RMSE in mm · simulation gains · real (bipolynomial) valves · sensors observer",
    "5.4.2": "Table 5.4.2 · RMSE in mm · retuned gains · 7.5 mm sine · ideal vs real valves · sensors observer",
    "4.5.3": "Table 4.5.3 · RMSE in mm · experiment gains · ours: simulated rig (sensors full) · thesis: the rig",
    "5.3": "Tables 5.3.4–5.3.5 · RMSE in mm · SM-6 and RM59104 · Table 5.3.3 gains · ours: simulated rig (sensors full) · thesis: the rigs",
}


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
class Report:
    folder: str
    profile: str
    sensors: str
    cases: list[CaseResult] = field(default_factory=list)
    flag_factor: float = FLAG_FACTOR
    criterion: str = ""

    def as_dict(self) -> dict:
        return {
            "folder": self.folder,
            "profile": self.profile,
            "sensors": self.sensors,
            "flag_factor": self.flag_factor,
            "status_criterion": self.criterion,
            "cases": [c.as_dict() for c in self.cases],
        }


def cases(tables: Iterable[str] = DEFAULT_TABLES) -> list[Case]:
    """The cases of the chosen tables, in the thesis's row order."""
    out: list[Case] = []
    tables = list(tables)
    unknown = [t for t in tables if t not in TABLES]
    if unknown:
        raise ValueError(f"unknown table {', '.join(unknown)}; expected {', '.join(TABLES)}")
    if "4.4.1" in tables:
        for ctrl in (ID, BS):
            for traj in TRAJECTORIES_4_4_1:
                out.append(Case("4.4.1", ctrl, traj, "simulation", "real", None, TABLE_4_4_1[(ctrl, traj)]))
    if "5.4.2" in tables:
        for ctrl in (ID, BS):
            for valves in ("ideal", "real"):
                for f in FREQUENCIES_5_4_2:
                    out.append(Case("5.4.2", ctrl, "sine-1hz", "retuned", valves, float(f), TABLE_5_4_2[(ctrl, valves, f)]))
    if "4.5.3" in tables:
        for ctrl in (PVA, ID, BS):
            for traj in TRAJECTORIES_4_5_3:
                out.append(Case("4.5.3", ctrl, traj, "experiment", "real", None, TABLE_4_5_3[(ctrl, traj)], "full"))
    if "5.3" in tables:
        for system, trajectories in TRAJECTORIES_5_3.items():
            for ctrl in (ID, BS):
                for index, traj in enumerate(trajectories, start=1):
                    out.append(Case("5.3", ctrl, traj, "experiment", "real", None, TABLE_5_3[(system, ctrl, index)],
                                    "full", system))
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


def default_folder(root: Path = Path("runs")) -> Path:
    from pneumo_cli.session import fresh_folder

    return fresh_folder(root, "report-")


def thesis_report(
    out: Path | None = None,
    tables: Iterable[str] = DEFAULT_TABLES,
    profile: str = "3sd-t",
    workers: int | None = None,
    on_result: Callable[[CaseResult], None] | None = None,
    executor: Executor | str | None = None,
) -> Report:
    """Run the cases of ``tables`` on the batch engine and compare with the thesis.

    ``executor``: an :class:`~pneumo_cli.batch.Executor` or its text (``local:N``, ``serial``,
    ``dask://HOST:PORT``); default: local processes, ``workers`` of them (every core).
    Writes ``report.json`` into the report folder next to the cases' run folders.
    """
    folder = Path(out) if out is not None else default_folder()
    folder.mkdir(parents=True, exist_ok=True)
    todo = cases(tables)
    by_key = {case.key: case for case in todo}
    results: dict[str, CaseResult] = {}

    def finished(outcome: Outcome) -> None:
        res = result_of(by_key[outcome.key], outcome, folder)
        results[outcome.key] = res
        if on_result:
            on_result(res)

    own = executor is None or isinstance(executor, str)
    ex = make_executor(executor, workers) if executor is None or isinstance(executor, str) else executor
    try:
        run_batch([spec_of(case, folder, profile) for case in todo], ex, on_outcome=finished)
    finally:
        if own:
            ex.close()
    sensors = ", ".join(sorted({c.sensors for c in todo}))
    report = Report(str(folder), profile, sensors, [results[c.key] for c in todo], FLAG_FACTOR, CRITERION)
    from pneumo_cli import runfolder

    # through the one writer: all or nothing, strict JSON, a symlink planted in the folder not followed
    runfolder.write_output(folder / "report.json", runfolder.strict_json(report.as_dict()) + "\n", "--out", inside=True)
    return report


def thesis_text(case: Case) -> str:
    return "unstable" if case.thesis_rmse_mm is None else f"{case.thesis_rmse_mm:.4f}"


def format_text(report: Report) -> str:
    """The tables side by side as plain text (ours, thesis, ratio, flag, status)."""
    lines = [
        f"profile {report.profile}, sensors={report.sensors}; RMSE in mm over every sample of the run; "
        f"'!' = ours and the thesis's differ by more than x{report.flag_factor:g}",
        f"status: {report.criterion}",
    ]
    for table in TABLES:
        rows = [r for r in report.cases if r.case.table == table]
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
    flagged = sum(1 for r in report.cases if r.flagged)
    lines += ["", f"{flagged} of {len(report.cases)} cases flagged; run folders and report.json in {report.folder}"]
    return "\n".join(lines)
