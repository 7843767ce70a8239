"""Tune a controller's gains in simulation: ``pneumo tune gains`` as a function.

The thesis tuned its gains by hand, "maximizing the controller gains and thus reducing the tracking
errors, without causing system instability" (chapter 4), and recommends tuning for the smallest
payload, since a lighter load is what destabilised both controllers (5.2.1). This module does the
same search automatically:

* **Objective.** Every candidate gain set is simulated on each trajectory × payload variant (a
  payload is a ``load.moving_mass`` override; note that the model-based controllers read the same
  value, so each variant is a correctly-modelled payload). The cost is the mean (or, with
  ``objective="max"``, the worst) RMSE in mm over those runs, the RMSE of the run's metrics (every
  loop sample, the rise included).
* **Stability.** A run that :func:`pneumo_cli.report.classify` labels oscillating/diverged (its
  criterion, :data:`pneumo_cli.report.CRITERION`, includes every safe stop), or that fails, makes
  the whole candidate *penalised*: its cost is ``PENALTY_MM · (1 + fraction of failed runs)`` plus
  the aggregate of its RMSEs clipped to the stroke. Any penalised cost is above any stable one (a
  stable RMSE cannot exceed the stroke), so the optimiser stays in the stable region, and among
  unstable points it still prefers the less unstable.
* **Search space.** Each gain is searched in log space between its bounds: ``--bound K=LO:HI``, or
  by default a factor :data:`DEFAULT_SPAN` either side of the start value, either way within the
  limits of the controller's ``Gains`` model (gt/ge/lt/le). ``LO = HI`` fixes a gain; a bound with
  ``LO = 0`` (allowed by a ``ge=0`` gain) is searched linearly; a gain that is 0 in the start set
  and has no bound is not tuned. Gains are rounded to :data:`SIGNIFICANT_DIGITS` significant digits
  before they are simulated, so what is written into a profile reproduces the cost exactly.
* **Optimiser.** Nelder–Mead (``scipy.optimize.minimize``) on the unit cube of those coordinates,
  starting from the start set with a simplex of one step per gain (×2 for the default span), then
  restarted from the best point with a seeded random rotation of the simplex (halving its size
  after a restart that found nothing better) until the budget is spent or the simplex is small.
  Why not differential evolution: the cost falls steeply as gains grow until a stability cliff, a
  landscape a local simplex follows well, and with a budget of 100–300 evaluations a population
  method gets only a few generations. On backstepping, step-20mm (1.5 s, sensors=observer), all
  gains halved (cost 0.0230 mm), within the default ±10× window: this search reached 0.0033 mm
  after 60 evaluations and 0.0031 mm after 150 (300: no further gain); differential evolution
  (20 individuals, Sobol initialisation including the start) 0.0038 mm after 288, Powell 0.0035 mm
  after 126. The runs of one candidate (trajectories × payloads), and the vertices of every
  new simplex, run in parallel in at most :data:`MAX_WORKERS` processes.
* **Budget.** ``budget`` counts distinct candidate gain sets, the start set included; each costs
  one simulation per trajectory × payload. Evaluations are cached (a revisited point is free).
* **Outputs** (in ``out``): ``history.csv`` — every evaluated point (gains, cost, penalised, each
  run's RMSE and status), appended as the search goes; ``tune.json`` — the result; ``start/`` and
  ``tuned/`` — a run folder per case for the start and the tuned gains. Optionally a copy of the
  profile with the tuned gains as a new named gain set (``save_name``, ``write_path``).

Deterministic: the simulations are (observer and ideal sensors are exact; the full chain's noise is
seeded by the profile), the optimiser is, and the restarts draw from ``numpy.random.default_rng(seed)``;
results do not depend on ``workers``.

Not done here (it would need a core change): the thesis's two-stage order (4.4.3: k3, k4 first on
the pressure errors, then k1, k2) — the tick log has no desired pressures to score the pressure
loops on, so all gains are tuned together on the position RMSE.
"""

from __future__ import annotations

import concurrent.futures as futures
import copy
import csv
import json
import math
import multiprocessing
import os
import re
import signal
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from pneumo_cli.errors import PneumoError
from pneumo_cli.report import CRITERION, MAX_WORKERS, classify

#: Cost floor of a candidate with any oscillating/diverged/failed run (mm; above any stable RMSE).
PENALTY_MM = 1000.0
#: Default search window: this factor either side of the start value.
DEFAULT_SPAN = 10.0
#: Gains are rounded to this many significant digits before they are simulated.
SIGNIFICANT_DIGITS = 6
#: The first simplex's step on the unit cube (×2 in a gain for the default ±10× window).
INITIAL_STEP = 0.15
#: Restarts stop when their simplex step would fall below this.
MIN_STEP = 0.01
#: Nelder–Mead's convergence tolerances (unit-cube coordinates; mm).
XATOL = 1e-3
FATOL = 1e-7
DEFAULT_BUDGET = 150
OBJECTIVES = ("mean", "max")
METHOD = "nelder-mead (log-gain unit cube, seeded restarts)"
OPEN_LOOP = "open-loop"
#: A gain at most this close to a bound (unit-cube coordinate) is reported as at the bound.
EDGE = 1e-3

_SET_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


# --------------------------------------------------------------------------------------------
# What is tuned


@dataclass(frozen=True)
class GainRange:
    """The search range of one gain (SI values), and where it came from."""

    name: str
    lo: float
    hi: float
    log: bool
    source: str

    @property
    def fixed(self) -> bool:
        return self.lo == self.hi

    def value(self, u: float) -> float:
        """The gain at unit coordinate ``u`` (0 = lo, 1 = hi), rounded."""
        u = min(1.0, max(0.0, float(u)))
        if self.fixed:
            return self.lo
        if self.log:
            g = math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        else:
            g = self.lo + u * (self.hi - self.lo)
        return min(self.hi, max(self.lo, _round(g)))

    def unit(self, g: float) -> float:
        if self.fixed:
            return 0.0
        g = min(self.hi, max(self.lo, g))
        if self.log:
            return (math.log(g) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (g - self.lo) / (self.hi - self.lo)

    def as_dict(self) -> dict:
        return {"lo": self.lo, "hi": self.hi, "scale": "fixed" if self.fixed else ("log" if self.log else "linear"),
                "source": self.source}


@dataclass(frozen=True)
class TuneCase:
    """One simulation per candidate: a trajectory, optionally with a payload."""

    trajectory: str              # as given (shipped name or path)
    name: str                    # the trajectory profile's name
    payload_kg: float | None     # None: the profile's moving mass

    @property
    def key(self) -> str:
        return self.name if self.payload_kg is None else f"{self.name}@{self.payload_kg:g}kg"


@dataclass
class CaseScore:
    key: str
    rmse_mm: float | None
    status: str                  # "ok", "oscillating/diverged" or "error"
    reason: str
    stop_reason: str | None = None
    seconds: float = 0.0
    folder: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class Evaluation:
    """One candidate gain set: its cost and each run's RMSE."""

    index: int
    gains: dict[str, float]
    cost: float
    penalised: bool
    cases: list[CaseScore]

    def rmse(self) -> dict[str, float | None]:
        return {c.key: c.rmse_mm for c in self.cases}

    def as_dict(self) -> dict:
        return {"index": self.index, "gains": dict(self.gains), "cost_mm": self.cost, "penalised": self.penalised,
                "cases": [asdict(c) for c in self.cases]}


@dataclass
class TunePlan:
    """Everything a tuning run needs, resolved and validated; creates no file."""

    profile: str
    profile_source: str
    system_name: str
    controller: str
    start_set: str | None
    start_gains: dict[str, float]
    ranges: list[GainRange]
    cases: list[TuneCase]
    objective: str
    budget: int
    seed: int
    workers: int
    sensors: str | None
    valve_model: str | None
    sets: list[tuple[str, Any]]
    duration_s: float | None
    stroke_m: float
    existing_sets: list[str]
    save_name: str | None = None
    write_path: Path | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def free(self) -> list[GainRange]:
        return [r for r in self.ranges if not r.fixed]

    def gains_at(self, u: Sequence[float]) -> dict[str, float]:
        """The full gain set at unit coordinates ``u`` of the free gains."""
        values = iter(u)
        return {r.name: (r.lo if r.fixed else r.value(next(values))) for r in self.ranges}

    def unit_of(self, gains: Mapping[str, float]) -> list[float]:
        return [r.unit(gains[r.name]) for r in self.free]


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
    stopped: str                  # "budget" or "converged"
    seconds: float
    history_path: str
    history: list[Evaluation] = field(default_factory=list)
    start_runs: list[CaseScore] = field(default_factory=list)
    tuned_runs: list[CaseScore] = field(default_factory=list)
    saved_as: str | None = None
    profile_path: str | None = None
    notes: list[str] = field(default_factory=list)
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
            "budget": self.budget, "workers": self.workers, "sensors": self.sensors, "valve_model": self.valve_model,
            "duration_s": self.duration_s, "cases": list(self.cases), "bounds": self.ranges,
            "start_gains": dict(self.start.gains), "tuned_gains": self.tuned_gains,
            "start_cost_mm": self.start_cost, "tuned_cost_mm": self.tuned_cost, "improved": self.improved,
            "start_rmse_mm": self.start.rmse(), "tuned_rmse_mm": self.best.rmse(),
            "start": self.start.as_dict(), "tuned": self.best.as_dict(),
            "evaluations": self.evaluations, "simulations": self.simulations, "stopped": self.stopped,
            "seconds": self.seconds, "history": self.history_path,
            "start_runs": [asdict(c) for c in self.start_runs], "tuned_runs": [asdict(c) for c in self.tuned_runs],
            "saved_as": self.saved_as, "profile_path": self.profile_path, "notes": list(self.notes),
            "penalty_mm": self.penalty_mm, "status_criterion": self.criterion,
        }
        if history:
            data["evaluated"] = [e.as_dict() for e in self.history]
        return data


# --------------------------------------------------------------------------------------------
# Input


def _round(x: float) -> float:
    return float(f"{x:.{SIGNIFICANT_DIGITS}g}")


def parse_bound(text: str) -> tuple[str, str, str]:
    """``K=LO:HI`` → (gain name, LO text, HI text); the values are checked against the gain later."""
    name, sep, rest = str(text).partition("=")
    lo, colon, hi = rest.partition(":")
    name, lo, hi = name.strip(), lo.strip(), hi.strip()
    if not sep or not colon or not name or not lo or not hi or ":" in hi:
        raise PneumoError(f"--bound {text}: expected K=LO:HI, e.g. k1=10:200")
    return name, lo, hi


def parse_payload(value: Any) -> float:
    """A payload in kg (a number, or a string with a mass unit such as ``1106 g``)."""
    from pneumo_cli import units

    try:
        kg = units.parse_quantity(value, units.MASS)
    except units.UnitError as exc:
        raise PneumoError(f"--payload {value}: {exc}") from None
    if not (kg > 0 and math.isfinite(kg)):
        raise PneumoError(f"--payload {value}: must be a positive mass (kg)")
    return kg


def _model_limits(info) -> tuple[float, bool, float, bool]:
    """(lower, lower inclusive, upper, upper inclusive) of a pydantic field's gt/ge/lt/le."""
    lo, lo_incl, hi, hi_incl = -math.inf, True, math.inf, True
    for m in info.metadata:
        if getattr(m, "gt", None) is not None:
            lo, lo_incl = float(m.gt), False
        if getattr(m, "ge", None) is not None:
            lo, lo_incl = float(m.ge), True
        if getattr(m, "lt", None) is not None:
            hi, hi_incl = float(m.lt), False
        if getattr(m, "le", None) is not None:
            hi, hi_incl = float(m.le), True
    return lo, lo_incl, hi, hi_incl


def _limits_text(limits) -> str:
    lo, lo_incl, hi, hi_incl = limits
    parts = []
    if lo > -math.inf:
        parts.append(f"{'≥' if lo_incl else '>'} {lo:g}")
    if hi < math.inf:
        parts.append(f"{'≤' if hi_incl else '<'} {hi:g}")
    return " and ".join(parts) or "any value"


def _gain_value(gains_cls, start: dict[str, float], name: str, raw: Any, what: str) -> float:
    """``raw`` (number or quantity text) as the SI value of gain ``name``, checked by the Gains model."""
    from pydantic import ValidationError

    from pneumo_cli.profiles.loader import format_validation_error

    try:
        model = gains_cls.model_validate({**start, name: raw})
    except ValidationError as exc:
        _, message = format_validation_error(exc)
        raise PneumoError(f"{what}: {message}") from None
    field_name = next(n for n, f in gains_cls.model_fields.items() if (f.alias or n) == name)
    return float(getattr(model, field_name))


def _ranges(gains_cls, start: dict[str, float], bounds: Mapping[str, tuple[Any, Any]], texts: Mapping[str, str], controller: str):
    fields = {(f.alias or n): f for n, f in gains_cls.model_fields.items()}
    for name in bounds:
        if name not in fields:
            raise PneumoError(f"--bound {texts[name]}: unknown gain {name!r}; {controller}'s gains: {', '.join(fields)}")
    ranges: list[GainRange] = []
    notes: list[str] = []
    for name, info in fields.items():
        limits = _model_limits(info)
        m_lo, m_lo_incl, m_hi, m_hi_incl = limits
        if name in bounds:
            what = f"--bound {texts[name]}"
            raw_lo, raw_hi = bounds[name]
            lo = _gain_value(gains_cls, start, name, raw_lo, f"{what}: LO")
            hi = _gain_value(gains_cls, start, name, raw_hi, f"{what}: HI")
            if lo > hi:
                raise PneumoError(f"{what}: LO must not exceed HI")
            source = "--bound" if lo < hi else "--bound (fixed)"
            ranges.append(GainRange(name, lo, hi, lo > 0, source))
            s = start.get(name)
            if s is not None and not (lo <= s <= hi):
                notes.append(f"the start value {name}={s:g} lies outside --bound {lo:g}:{hi:g}; the search starts from the nearest bound")
            continue
        s = float(start[name])
        if s <= 0:
            ranges.append(GainRange(name, s, s, False, "fixed (not positive in the start set; give --bound to tune it)"))
            continue
        lo, hi = _round(s / DEFAULT_SPAN), _round(s * DEFAULT_SPAN)
        if lo < m_lo or (lo == m_lo and not m_lo_incl):
            lo = m_lo if m_lo_incl else math.nextafter(m_lo, math.inf)
        if hi > m_hi or (hi == m_hi and not m_hi_incl):
            hi = m_hi if m_hi_incl else math.nextafter(m_hi, -math.inf)
        ranges.append(GainRange(name, lo, hi, lo > 0, f"default: start ÷/× {DEFAULT_SPAN:g}, model limit {_limits_text(limits)}"))
    return ranges, notes


def _cases(trajectories: Sequence[str], payloads: Sequence[float | None]) -> list[tuple[str, float | None]]:
    seen_t, seen_p = set(), set()
    for t in trajectories:
        if t in seen_t:
            raise PneumoError(f"--traj {t}: given twice")
        seen_t.add(t)
    for p in payloads:
        if p in seen_p:
            raise PneumoError(f"--payload {p:g}: given twice")
        seen_p.add(p)
    return [(t, p) for t in trajectories for p in payloads]


def _request(plan_like: dict, trajectory: str, payload: float | None, gains: Mapping[str, Any], out, plots: bool):
    from pneumo_cli.session import RunRequest

    sets = list(plan_like["sets"])
    if payload is not None:
        sets.append(("load.moving_mass", payload))
    return RunRequest(
        profile=plan_like["profile"], ctrl=plan_like["controller"], traj=trajectory, gains=plan_like["start_set"],
        gain=list(gains.items()), set=sets, duration=plan_like["duration_s"], out=out,
        sensors=plan_like["sensors"], valve_model=plan_like["valve_model"], plots=plots, open_loop_default=False,
    )


def plan_tuning(
    profile: str = "3sd-t",
    ctrl: str | None = None,
    trajectories: Sequence[str] | None = None,
    start_gain_set: str | None = None,
    bounds: Mapping[str, tuple[Any, Any]] | Iterable[str] | None = None,
    objective: str = "mean",
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    workers: int = MAX_WORKERS,
    payloads: Sequence[Any] | None = None,
    sensors: str | None = None,
    valve_model: str | None = None,
    *,
    start_gains: Mapping[str, Any] | None = None,
    sets: Sequence[tuple[str, Any]] | None = None,
    duration: float | None = None,
    save_name: str | None = None,
    write_path: Path | str | None = None,
) -> TunePlan:
    """Resolve and validate a tuning request (profiles, plugins, gains, bounds, outputs); no file is made."""
    from pneumo_cli import build
    from pneumo_cli.profiles import loader
    from pneumo_cli.session import prepare

    if objective not in OBJECTIVES:
        raise PneumoError(f"--objective {objective}: expected one of {', '.join(OBJECTIVES)}")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise PneumoError(f"--budget {budget}: must be a positive whole number of evaluations")
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS:
        raise PneumoError(f"--workers {workers}: must be 1..{MAX_WORKERS}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise PneumoError(f"--seed {seed}: must be a whole number ≥ 0")
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise PneumoError(f"--duration {duration}: must be a positive number of seconds")
    # Bounds: "K=LO:HI" strings or a mapping name -> (lo, hi).
    bound_map: dict[str, tuple[Any, Any]] = {}
    bound_text: dict[str, str] = {}
    if bounds:
        items = bounds.items() if isinstance(bounds, Mapping) else None
        if items is None:
            for text in bounds:
                name, lo, hi = parse_bound(text)
                if name in bound_map:
                    raise PneumoError(f"--bound {text}: {name} is bounded twice")
                bound_map[name] = (lo, hi)
                bound_text[name] = str(text)
        else:
            for name, pair in items:
                try:
                    lo, hi = pair
                except (TypeError, ValueError):
                    raise PneumoError(f"bound {name}: expected a pair (LO, HI)") from None
                bound_map[name] = (lo, hi)
                bound_text[name] = f"{name}={lo}:{hi}"
    payload_list: list[float | None] = [parse_payload(p) for p in (payloads or [])] or [None]

    # The system as the runs will see it (also checks --sensors, --valve-model and --set).
    system_sets = [(k, v) for k, v in (sets or []) if not str(k).startswith("trajectory.")]
    if sensors:
        system_sets.append(("sensors.mode", sensors))
    if valve_model:
        system_sets.append(("valves.model", valve_model))
    system, source = loader.load_system(profile, system_sets)
    previous = loader.run_settings(profile) or {}
    controller = ctrl or previous.get("controller") or system.controller
    if controller == OPEN_LOOP:
        raise PneumoError("--ctrl open-loop: has no tracking error to tune; choose a closed-loop controller")
    traj_list = list(trajectories or []) or [profile if previous else system.trajectory]
    overrides = {k: v for k, v in (start_gains or {}).items()}
    gain_set = start_gain_set
    if previous and controller == previous.get("controller") and not start_gain_set:
        overrides = {**previous.get("gains", {}), **overrides}
        gain_set = previous.get("gain_set")
    choice = build.choose_controller(system, controller, gain_set, overrides, None, source)
    start = {k: float(v) for k, v in choice.gains_dump.items()}
    if not start:
        raise PneumoError(f"--ctrl {controller}: has no gains to tune")
    ranges, notes = _ranges(choice.cls.Gains, start, bound_map, bound_text, controller)
    if not any(not r.fixed for r in ranges):
        raise PneumoError("--bound: every gain is fixed; nothing to tune")

    # Outputs: a valid new gain-set name and a writable profile path.
    write = Path(write_path) if write_path is not None else None
    if write is not None and save_name is None:
        save_name = "tuned"
    existing = sorted(system.controllers[controller].gains) if controller in system.controllers else []
    if save_name is not None:
        if not _SET_NAME.match(save_name):
            raise PneumoError(f"--save {save_name!r}: a gain-set name is letters, digits, '_', '-', '.'")
        if save_name in existing:
            raise PneumoError(f"--save {save_name}: {source} already has a gain set {save_name!r} for {controller}; choose a new name")
        if write is not None:
            if write.suffix not in (".yaml", ".yml"):
                raise PneumoError(f"--write {write}: must be a .yaml or .yml file")
            if write.is_dir():
                raise PneumoError(f"--write {write}: is a folder")
            src_path = Path(source)
            if src_path.is_file() and write.exists() and write.resolve() == src_path.resolve():
                raise PneumoError(f"--write {write}: would overwrite the source profile; write to a new file")

    plan = TunePlan(
        profile=profile, profile_source=source, system_name=system.name, controller=controller,
        start_set=choice.gain_set, start_gains=start, ranges=ranges, cases=[], objective=objective, budget=budget,
        seed=seed, workers=workers, sensors=sensors, valve_model=valve_model, sets=list(sets or []),
        duration_s=duration, stroke_m=system.cylinder.stroke_m, existing_sets=existing,
        save_name=save_name, write_path=write, notes=notes,
    )
    # Prepare every case once with the start gains: checks trajectories, payloads, overrides, duration.
    cases: list[TuneCase] = []
    for traj, payload in _cases(traj_list, payload_list):
        prepared = prepare(_request(_spec_base(plan), traj, payload, start, None, False))
        if prepared.choice.name == OPEN_LOOP:  # a run folder of an open-loop run
            raise PneumoError("--ctrl: open-loop has no tracking error to tune; choose a closed-loop controller")
        cases.append(TuneCase(traj, prepared.trajectory_profile.name, payload))
    keys = [c.key for c in cases]
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:
        raise PneumoError(f"--traj: two trajectories are both named {dupes[0]!r}")
    plan.cases = cases
    if payload_list != [None]:
        plan.notes.append("payloads override load.moving_mass, which both the plant and the model-based controllers read")
    return plan


# --------------------------------------------------------------------------------------------
# Running the cases


def _spec_base(plan: TunePlan) -> dict:
    return {
        "profile": plan.profile, "controller": plan.controller, "start_set": plan.start_set, "sets": plan.sets,
        "duration_s": plan.duration_s, "sensors": plan.sensors, "valve_model": plan.valve_model,
        "stroke_m": plan.stroke_m,
    }


def run_case(spec: dict) -> dict:
    """Simulate one case with one gain set (top level, so a worker process can run it).

    ``spec["out"]`` keeps the run folder there; without it the run goes to a temporary folder that
    is removed afterwards.
    """
    from pneumo_cli.session import simulate

    start = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="pneumo-tune-") as scratch:
            out = Path(spec["out"]) if spec.get("out") else Path(scratch) / "run"
            request = _request(spec, spec["trajectory"], spec["payload_kg"], spec["gains"], out, spec.get("plots", False))
            outcome = simulate(request)
            m = outcome.metrics
            log = outcome.result.recorder.as_arrays()
            status, reason = classify(log, outcome.prepared.trajectory.rise_end_s, spec["stroke_m"], m["stop_reason"])
            rmse = m["rmse_mm"]
            if rmse is None or not math.isfinite(rmse):
                status, reason = "oscillating/diverged", reason if status != "ok" else "no finite RMSE"
            return {"rmse_mm": rmse, "status": status, "reason": reason, "stop_reason": m["stop_reason"],
                    "seconds": time.perf_counter() - start, "folder": str(out) if spec.get("out") else None}
    except Exception as exc:  # one failed run penalises its candidate, it does not sink the search
        return {"rmse_mm": None, "status": "error", "reason": f"{type(exc).__name__}: {exc}", "stop_reason": None,
                "seconds": time.perf_counter() - start, "folder": None}


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Exhausted(Exception):
    """The evaluation budget is spent."""


def score(plan: TunePlan, results: Sequence[dict]) -> tuple[float, bool]:
    """(cost, penalised) of one candidate from its runs' results (see the module docstring)."""
    stroke_mm = plan.stroke_m * 1e3
    clipped = []
    bad = 0
    for r in results:
        rmse = r["rmse_mm"]
        if r["status"] != "ok":
            bad += 1
        clipped.append(stroke_mm if rmse is None or not math.isfinite(rmse) else min(float(rmse), stroke_mm))
    agg = max(clipped) if plan.objective == "max" else sum(clipped) / len(clipped)
    if bad:
        return PENALTY_MM * (1.0 + bad / len(results)) + agg, True
    return agg, False


class Evaluator:
    """Simulates candidate gain sets (cached, in at most two processes) and logs each to the history."""

    def __init__(self, plan: TunePlan, history_path: Path | None = None,
                 on_evaluation: Callable[[Evaluation, Evaluation, int, int], None] | None = None):
        self.plan = plan
        self.cache: dict[tuple, Evaluation] = {}
        self.history: list[Evaluation] = []
        self.best: Evaluation | None = None
        self.simulations = 0
        self.on_evaluation = on_evaluation
        self._pool: futures.ProcessPoolExecutor | None = None
        self._history_path = history_path
        self._file = None
        self._writer = None
        self._names = [r.name for r in plan.ranges]

    def start(self) -> None:
        """Start the worker processes now (forked where the platform can, as the report does, so a
        script without a ``__main__`` guard works), before a caller starts any thread of its own."""
        if self.plan.workers > 1 and self._pool is None:
            methods = multiprocessing.get_all_start_methods()
            context = multiprocessing.get_context("fork" if "fork" in methods else None)
            self._pool = futures.ProcessPoolExecutor(
                max_workers=self.plan.workers, mp_context=context, initializer=_ignore_sigint,
            )
            for f in [self._pool.submit(int) for _ in range(self.plan.workers)]:
                f.result()

    def _map(self, specs: list[dict]) -> list[dict]:
        if self._pool is None or len(specs) <= 1:
            return [run_case(s) for s in specs]
        return list(self._pool.map(run_case, specs))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def remaining(self) -> int:
        return self.plan.budget - len(self.history)

    def key(self, gains: Mapping[str, float]) -> tuple:
        return tuple(float(gains[n]) for n in self._names)

    def specs(self, gains: Mapping[str, float], out_root: Path | None = None, plots: bool = False) -> list[dict]:
        base = _spec_base(self.plan)
        specs = []
        for case in self.plan.cases:
            spec = {**base, "trajectory": case.trajectory, "payload_kg": case.payload_kg, "gains": dict(gains), "plots": plots}
            if out_root is not None:
                spec["out"] = str(out_root / case.key)
            specs.append(spec)
        return specs

    def scores(self, results: Sequence[dict]) -> list[CaseScore]:
        return [CaseScore(case.key, r["rmse_mm"], r["status"], r["reason"], r["stop_reason"], r["seconds"], r["folder"])
                for case, r in zip(self.plan.cases, results)]

    def evaluate_many(self, candidates: Sequence[Mapping[str, float]], force: bool = False) -> list[Evaluation | None]:
        """Evaluate candidates (cached ones are free); the uncached beyond the budget give None,
        unless ``force``."""
        todo: list[tuple] = []
        order: list[tuple] = []
        for gains in candidates:
            key = self.key(gains)
            order.append(key)
            if key in self.cache or key in (k for k, _ in todo):
                continue
            if not force and len(todo) >= self.remaining:
                continue
            todo.append((key, dict(gains)))
        if todo:
            specs = [s for _, gains in todo for s in self.specs(gains)]
            results = self._map(specs)
            self.simulations += len(specs)
            n = len(self.plan.cases)
            for i, (key, gains) in enumerate(todo):
                chunk = results[i * n:(i + 1) * n]
                cost, penalised = score(self.plan, chunk)
                ev = Evaluation(len(self.history), gains, cost, penalised, self.scores(chunk))
                self.cache[key] = ev
                self.history.append(ev)
                if self.best is None or ev.cost < self.best.cost:
                    self.best = ev
                self._log(ev)
                if self.on_evaluation is not None:
                    self.on_evaluation(ev, self.best, len(self.history), self.plan.budget)
        return [self.cache.get(k) for k in order]

    def cost(self, gains: Mapping[str, float]) -> float:
        ev = self.evaluate_many([gains])[0]
        if ev is None:
            raise _Exhausted()
        return ev.cost

    def _log(self, ev: Evaluation) -> None:
        if self._history_path is None:
            return
        if self._writer is None:
            self._file = open(self._history_path, "w", encoding="utf-8", newline="")
            self._writer = csv.writer(self._file)
            header = ["eval", "cost_mm", "penalised", *self._names]
            for case in self.plan.cases:
                header += [f"rmse_mm[{case.key}]", f"status[{case.key}]"]
            self._writer.writerow(header)
        row: list[Any] = [ev.index, repr(ev.cost), int(ev.penalised), *(repr(ev.gains[n]) for n in self._names)]
        for c in ev.cases:
            row += ["" if c.rmse_mm is None else repr(c.rmse_mm), c.status]
        self._writer.writerow(row)
        self._file.flush()


# --------------------------------------------------------------------------------------------
# The search


def _simplex(center, step: float, directions) -> list[list[float]]:
    """``center`` plus one vertex per direction, each kept inside the unit cube (flipped, then clipped)."""
    import numpy as np

    c = np.asarray(center, dtype=float)
    vertices = [c.copy()]
    for d in np.asarray(directions, dtype=float).T:
        v = c + step * d
        if np.any(v < 0.0) or np.any(v > 1.0):
            v = c - step * d
        vertices.append(np.clip(v, 0.0, 1.0))
    return [list(map(float, v)) for v in vertices]


def _rotation(rng, n: int):
    import numpy as np

    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    return q * np.sign(np.diag(r))


def search(plan: TunePlan, evaluator: Evaluator) -> str:
    """Nelder–Mead with seeded restarts until the budget is spent; returns why it stopped."""
    import numpy as np
    from scipy import optimize

    rng = np.random.default_rng(plan.seed)
    n = len(plan.free)
    center = plan.unit_of(plan.start_gains)
    step = INITIAL_STEP
    directions = np.eye(n)
    last_best = math.inf
    restart = 0
    while evaluator.remaining > 0:
        simplex = _simplex(center, step, directions)
        # The simplex's vertices in parallel; Nelder–Mead then finds them cached.
        evaluator.evaluate_many([plan.gains_at(v) for v in simplex])
        if evaluator.remaining <= 0:
            break
        try:
            optimize.minimize(
                lambda u: evaluator.cost(plan.gains_at(u)), np.asarray(center), method="Nelder-Mead",
                bounds=[(0.0, 1.0)] * n,
                options={"initial_simplex": np.asarray(simplex), "maxfev": 10 ** 9, "maxiter": 10 ** 9,
                         "xatol": XATOL, "fatol": FATOL},
            )
        except _Exhausted:
            break
        best = evaluator.best
        if restart > 0 and not best.cost < last_best * (1.0 - 1e-9):
            step *= 0.5
        if step < MIN_STEP:
            return "converged"
        last_best = best.cost
        center = plan.unit_of(best.gains)
        directions = _rotation(rng, n)
        restart += 1
    return "budget"


# --------------------------------------------------------------------------------------------
# The profile copy


def profile_copy(plan: TunePlan, gains: Mapping[str, float], name: str, note: str = "") -> str:
    """The source profile's YAML with ``controllers.<ctrl>.gains.<name>`` added (SI values)."""
    from pneumo_cli.profiles import loader

    ref = plan.profile
    path = Path(ref)
    data, _ = loader.read_yaml(str(path / "profile.yaml") if path.is_dir() else ref, loader.SYSTEMS)
    if loader.is_run_file(data):
        data = data["system"]
    data = copy.deepcopy(data)
    controllers = data.setdefault("controllers", {}) or {}
    data["controllers"] = controllers
    entry = controllers.get(plan.controller) or {}
    controllers[plan.controller] = entry
    sets = entry.get("gains") or {}
    if not sets:
        entry["gain_set"] = name
    sets[name] = {k: float(v) for k, v in gains.items()}
    entry["gains"] = sets
    header = f"# {plan.system_name} with gain set controllers.{plan.controller}.gains.{name} written by `pneumo tune gains`"
    if note:
        header += f"\n# {note}"
    return header + "\n" + loader.to_yaml(data)


def write_profile(plan: TunePlan, gains: Mapping[str, float], name: str, path: Path, note: str = "") -> Path:
    """Write the profile copy atomically, after checking that it loads with ``--gains name``."""
    from pneumo_cli import build
    from pneumo_cli.profiles import loader

    text = profile_copy(plan, gains, name, note)
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.parent)
    except OSError as exc:
        raise PneumoError(f"--write {path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        system, source = loader.load_system(tmp)
        build.check_system(system, source)
        build.choose_controller(system, plan.controller, name, None, None, source)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# --------------------------------------------------------------------------------------------
# Entry point


def default_folder(plan: TunePlan, root: Path = Path("runs")) -> Path:
    from pneumo_cli.session import fresh_folder

    return fresh_folder(root, "tune-", f"-{plan.system_name}-{plan.controller}")


def _edge_notes(plan: TunePlan, gains: Mapping[str, float]) -> list[str]:
    notes = []
    for r in plan.free:
        u = r.unit(gains[r.name])
        if u <= EDGE or u >= 1 - EDGE:
            side = "lower" if u <= EDGE else "upper"
            notes.append(f"{r.name} ended at its {side} bound {r.lo if side == 'lower' else r.hi:g} ({r.source}); "
                         f"a wider --bound {r.name}=LO:HI may find more")
    return notes


def tune_gains(
    profile: str = "3sd-t",
    ctrl: str | None = None,
    trajectories: Sequence[str] | None = None,
    start_gain_set: str | None = None,
    bounds: Mapping[str, tuple[Any, Any]] | Iterable[str] | None = None,
    objective: str = "mean",
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    workers: int = MAX_WORKERS,
    payloads: Sequence[Any] | None = None,
    sensors: str | None = None,
    valve_model: str | None = None,
    out: Path | str | None = None,
    *,
    start_gains: Mapping[str, Any] | None = None,
    sets: Sequence[tuple[str, Any]] | None = None,
    duration: float | None = None,
    save_name: str | None = None,
    write_path: Path | str | None = None,
    plots: bool = False,
    on_evaluation: Callable[[Evaluation, Evaluation, int, int], None] | None = None,
    plan: TunePlan | None = None,
) -> TuneResult:
    """Optimise ``ctrl``'s gains in simulation (see the module docstring); returns the result.

    ``bounds``: ``"K=LO:HI"`` strings or ``{K: (LO, HI)}``; ``payloads``: kg (each a
    ``load.moving_mass`` variant of every trajectory); ``start_gains``: overrides of the start set;
    ``sets``: ``--set`` overrides for every run. With ``save_name`` (and ``write_path``, default
    ``out/<profile>-<name>.yaml``) the tuned gains are written into a copy of the profile as
    ``controllers.<ctrl>.gains.<save_name>``. Bad input raises :class:`PneumoError` before any
    file is made. ``on_evaluation(evaluation, best, done, budget)`` follows the progress. Given a
    ``plan`` (from :func:`plan_tuning`), the inputs it resolved are taken from it and not repeated.
    """
    if plan is None:
        plan = plan_tuning(
            profile, ctrl, trajectories, start_gain_set, bounds, objective, budget, seed, workers, payloads,
            sensors, valve_model, start_gains=start_gains, sets=sets, duration=duration,
            save_name=save_name, write_path=write_path,
        )
    folder = Path(out) if out is not None else default_folder(plan)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PneumoError(f"--out {folder}: cannot create the folder: {exc.strerror or exc}") from None
    history_path = folder / "history.csv"
    began = time.perf_counter()
    with Evaluator(plan, history_path, on_evaluation) as ev:
        start = ev.evaluate_many([plan.start_gains])[0]
        if all(c.status == "error" for c in start.cases):
            raise PneumoError(f"the start gains could not be simulated: {start.cases[0].reason}")
        stopped = search(plan, ev)
        best = ev.best
        # Keep a run folder per case for the start and the tuned gains (same runs, same numbers).
        final = ev._map(ev.specs(start.gains, folder / "start", plots) + ev.specs(best.gains, folder / "tuned", plots))
        ev.simulations += len(final)
        n = len(plan.cases)
        start_runs, tuned_runs = ev.scores(final[:n]), ev.scores(final[n:])
        history, simulations = list(ev.history), ev.simulations
    notes = list(plan.notes)
    if start.penalised:
        notes.append("the start gains are penalised (a run oscillates, diverges or failed): the search began in the unstable region")
    if best.index == start.index:
        notes.append("no evaluated candidate beat the start gains: the tuned gains are the start gains")
    else:
        notes += _edge_notes(plan, best.gains)
    for label, ev_, runs in (("start", start, start_runs), ("tuned", best, tuned_runs)):
        for a, b in zip(ev_.cases, runs):
            if a.rmse_mm != b.rmse_mm:
                notes.append(f"the {label} run {b.key} did not repeat its RMSE ({a.rmse_mm} vs {b.rmse_mm} mm)")
    result = TuneResult(
        folder=str(folder), profile=plan.profile_source, controller=plan.controller, start_set=plan.start_set,
        objective=plan.objective, method=METHOD, seed=plan.seed, budget=plan.budget, workers=plan.workers,
        sensors=plan.sensors, valve_model=plan.valve_model, duration_s=plan.duration_s,
        cases=[c.key for c in plan.cases], ranges={r.name: r.as_dict() for r in plan.ranges},
        start=start, best=best, evaluations=len(history), simulations=simulations, stopped=stopped,
        seconds=time.perf_counter() - began, history_path=str(history_path), history=history,
        start_runs=start_runs, tuned_runs=tuned_runs, notes=notes,
    )
    if plan.save_name is not None:
        path = plan.write_path or folder / f"{plan.system_name}-{plan.save_name}.yaml"
        what = f"{plan.objective} RMSE {best.cost:.6g} mm over {', '.join(result.cases)}"
        conditions = [f"sensors={plan.sensors}" if plan.sensors else "", f"valve model={plan.valve_model}" if plan.valve_model else "",
                      f"duration={plan.duration_s:g} s" if plan.duration_s else "",
                      *(f"--set {k}={v}" for k, v in plan.sets)]
        conditions = [c for c in conditions if c]
        note = what + (f" ({', '.join(conditions)})" if conditions else "")
        result.profile_path = str(write_profile(plan, best.gains, plan.save_name, path, note))
        result.saved_as = plan.save_name
    (folder / "tune.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n", encoding="utf-8")
    return result
