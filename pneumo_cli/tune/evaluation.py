"""Running candidates: each gain set's cases go through the batch engine, are scored, cached,
checkpointed and logged.

The checkpoint (``checkpoint.jsonl`` in the output folder) holds every finished run, one JSON line
each, after a first line that fingerprints the plan. ``--resume`` fills the run cache from it and
starts the (deterministic) search again: it proposes the same candidates, finds their runs done,
and goes on from where the stopped run was — with the same result as an uninterrupted one.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, TextIO

from pneumo_cli.batch import Outcome, RunSpec, run_batch
from pneumo_cli.errors import PneumoError
from pneumo_cli.runfolder import strict_json
from pneumo_cli.fast.batch import PreparedCache
from pneumo_cli.metrics import RunStatus
from pneumo_cli.tune.objective import ERROR, OK, CaseScore, case_cost, probe_size, total_cost
from pneumo_cli.tune.plan import TuneCase, TunePlan

CHECKPOINT = "checkpoint.jsonl"
HISTORY = "history.csv"


class Exhausted(Exception):
    """The evaluation budget is spent."""


class ObjectiveChanged(Exception):
    """Cases were declared infeasible and left the cost: cached costs changed, a local search restarts."""


class Evaluation:
    """One candidate gain set: its cost and each case's score."""

    __slots__ = ("index", "gains", "cost", "penalised", "cases")

    def __init__(self, index: int, gains: dict[str, float], cost: float, penalised: bool, cases: list[CaseScore]):
        self.index, self.gains, self.cost, self.penalised, self.cases = index, gains, cost, penalised, cases

    def rmse(self) -> dict[str, float | None]:
        return {c.key: c.rmse_mm for c in self.cases}

    def as_dict(self) -> dict:
        return {"index": self.index, "gains": dict(self.gains), "cost_mm": self.cost, "penalised": self.penalised,
                "cases": [c.as_dict() for c in self.cases]}


def spec_for(plan: TunePlan, case: TuneCase, gains: Mapping[str, Any], key: str, out: str | None = None,
             plots: bool = False) -> RunSpec:
    """The batch engine's description of one run of ``case`` with ``gains``."""
    request = plan.request
    return RunSpec(
        key=key, profile=request.profile, ctrl=plan.controller, traj=case.trajectory, gains=plan.start_set,
        gain=tuple((k, v) for k, v in gains.items()), set=tuple(request.sets) + case.variant.known,
        plant=case.variant.plant, sensors=request.sensors, valve_model=request.valve_model,
        duration=request.duration, out=out, plots=plots, seed=case.seed,
    )


def run_request(plan: TunePlan, case: TuneCase, gains: Mapping[str, Any], out, plots: bool):
    """The same run as a :class:`~pneumo_cli.session.RunRequest` (to prepare a case when planning)."""
    from pneumo_cli.session import RunRequest

    spec = spec_for(plan, case, gains, case.key)
    return RunRequest(
        profile=spec.profile, ctrl=spec.ctrl, traj=spec.traj, gains=spec.gains, gain=list(spec.gain),
        set=spec.overrides(), duration=spec.duration, out=out, sensors=spec.sensors, valve_model=spec.valve_model,
        plots=plots, open_loop_default=False,
    )


def score_outcome(case: TuneCase, outcome: Outcome) -> CaseScore:
    m = outcome.metrics
    ticks = m.get("ticks")
    completed = 1.0
    if m.get("stop_reason") and ticks is not None and case.planned_ticks > 0:
        completed = min(1.0, ticks / case.planned_ticks)
    elif outcome.status == ERROR:
        completed = 0.0
    return CaseScore(
        key=case.key, status=outcome.status, reason=outcome.reason, rmse_mm=outcome.rmse_mm,
        max_error_mm=_finite(m.get("max_error_mm")), completed=completed, stop_reason=m.get("stop_reason"),
        seconds=outcome.seconds, folder=outcome.folder,
    )


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def _strict_json(text: str):
    """``json.loads`` refusing the bare words NaN and Infinity."""
    return json.loads(text, parse_constant=_refuse_constant)


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def fingerprint(plan: TunePlan) -> dict:
    """What must match for ``--resume`` to continue a run (the budget may grow)."""
    r = plan.request
    return json.loads(json.dumps({
        "profile": plan.profile_source, "controller": plan.controller, "start_gains": plan.start_gains,
        "ranges": {g.name: g.as_dict() for g in plan.ranges}, "cases": [c.key for c in plan.cases],
        "objective": r.objective, "max_error_weight": r.max_error_weight, "method": r.method, "seed": r.seed,
        "sensors": r.sensors, "valve_model": r.valve_model, "sets": list(r.sets), "duration": r.duration,
    }, default=str))


class Evaluator:
    """Simulates candidate gain sets on an executor (cached) and keeps the history and checkpoint."""

    def __init__(self, plan: TunePlan, executor=None, folder: Path | None = None,
                 on_run: Callable[[int], None] | None = None, on_evaluation: Callable[["Evaluation", "Evaluation"], None] | None = None):
        self.plan = plan
        self.executor = executor
        self.folder = Path(folder) if folder is not None else None
        self.on_run = on_run
        self.on_evaluation = on_evaluation
        self.cache: dict[tuple, Evaluation] = {}
        self.run_cache: dict[tuple, CaseScore] = {}
        self.prepared = PreparedCache()  # the cases' profiles, plants and trajectories, prepared once
        self.history: list[Evaluation] = []
        self.best: Evaluation | None = None
        self.simulations = 0
        self.resumed_runs = 0
        self.runs_done = 0
        self.excluded: list[str] = []
        self._margins = {c.key for c in plan.cases if c.margin}
        self.decided = False
        self.epoch = 0
        self._names = [r.name for r in plan.ranges]
        self._bounds = [c.bound_mm for c in plan.cases]
        self._scales: list[float] | None = None
        self._checkpoint: TextIO | None = None
        self._history_file: TextIO | None = None
        self._history_writer: Any = None  # a csv writer (its type is private to the csv module)

    # -- files ------------------------------------------------------------------------------

    def open(self, resume: bool = False) -> None:
        if self.folder is None:
            return
        path = self.folder / CHECKPOINT
        stamp = fingerprint(self.plan)
        if resume:
            self._load_checkpoint(path, stamp)
            self._checkpoint = open(path, "a", encoding="utf-8")
        else:
            checkpoint = self._checkpoint = open(path, "w", encoding="utf-8")
            checkpoint.write(json.dumps({"plan": stamp}) + "\n")
            checkpoint.flush()
        self._rewrite_history()

    def _load_checkpoint(self, path: Path, stamp: dict) -> None:
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            raise PneumoError(f"--resume: {path} not found or unreadable; nothing to resume in that folder") from None
        lines = text.splitlines()
        try:
            head = _strict_json(lines[0])["plan"]
        except (IndexError, ValueError, KeyError, TypeError):
            raise PneumoError(f"--resume: {path}: line 1: not a tuning checkpoint") from None
        if head != stamp:
            differs = sorted(k for k in stamp if head.get(k) != stamp[k])
            raise PneumoError(f"--resume: {path} was written for a different tuning run ({', '.join(differs)} differ)")
        keys = {c.key for c in self.plan.cases}
        cut_short = not text.endswith("\n")  # only the last line may be cut short, by a kill
        for number, line in enumerate(lines[1:], start=2):
            try:
                gains, score = self._checkpoint_row(line, keys)
            except ValueError as exc:
                if cut_short and number == len(lines):
                    break  # the line being written when the run was killed
                raise PneumoError(f"--resume: {path}: line {number}: {exc}; the checkpoint is damaged or was edited "
                                  "(start a new tuning with another --out)") from None
            self.run_cache[(gains, score.key)] = score
        self.resumed_runs = len(self.run_cache)

    def _checkpoint_row(self, line: str, keys: set[str]) -> tuple[tuple[float, ...], CaseScore]:
        """One finished run of the checkpoint, checked: strict JSON, the plan's cases, gains within
        their bounds, finite numbers; a ValueError says what is wrong."""
        try:
            row = _strict_json(line)
        except ValueError as exc:
            raise ValueError(f"not a JSON record ({exc})") from None
        if not isinstance(row, dict) or set(row) != {"gains", "score"} or not isinstance(row["score"], dict):
            raise ValueError("expected {\"gains\": [...], \"score\": {...}}")
        raw_gains = row["gains"]
        if not isinstance(raw_gains, list) or len(raw_gains) != len(self._names) or not all(
                isinstance(g, (int, float)) and not isinstance(g, bool) for g in raw_gains):
            raise ValueError(f"gains: expected {len(self._names)} numbers ({', '.join(self._names)})")
        gains = tuple(float(g) for g in raw_gains)
        for name, value, bounds in zip(self._names, gains, self.plan.ranges):
            start = self.plan.start_gains.get(name)
            if not (bounds.lo * (1 - 1e-9) <= value <= bounds.hi * (1 + 1e-9)) and not (
                    start is not None and math.isclose(value, float(start), rel_tol=1e-9)):
                raise ValueError(f"gains: {name} = {value:g} is outside its range {bounds.lo:g} to {bounds.hi:g}")
        try:
            score = CaseScore(**row["score"])
            status = RunStatus(score.status)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"score: {exc}") from None
        if score.key not in keys:
            raise ValueError(f"score: case {score.key!r} is not one of this tuning's cases")
        for name in ("rmse_mm", "max_error_mm"):
            value = getattr(score, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0):
                raise ValueError(f"score: {name} = {value!r}; expected a number ≥ 0 or null")
        if isinstance(score.completed, bool) or not isinstance(score.completed, (int, float)) or not 0.0 <= score.completed <= 1.0:
            raise ValueError(f"score: completed = {score.completed!r}; expected a share from 0 to 1")
        if status == RunStatus.OK and score.rmse_mm is None:
            raise ValueError("score: an ok run without an RMSE")
        score.status = status
        return gains, score

    def close(self) -> None:
        for f in (self._checkpoint, self._history_file):
            if f is not None:
                f.close()
        self._checkpoint = self._history_file = self._history_writer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _header(self) -> list[str]:
        header = ["eval", "cost_mm", "penalised", *self._names]
        for case in self.plan.cases:
            header += [f"rmse_mm[{case.key}]", f"status[{case.key}]"]
        return header

    def _row(self, ev: Evaluation) -> list[Any]:
        row: list[Any] = [ev.index, repr(ev.cost), int(ev.penalised), *(repr(ev.gains[n]) for n in self._names)]
        for c in ev.cases:
            row += ["" if c.rmse_mm is None else repr(c.rmse_mm), c.status.value]
        return row

    def _rewrite_history(self) -> None:
        if self.folder is None:
            return
        if self._history_file is not None:
            self._history_file.close()
        history = self._history_file = open(self.folder / HISTORY, "w", encoding="utf-8", newline="")
        writer = self._history_writer = csv.writer(history)
        writer.writerow(self._header())
        for ev in self.history:
            writer.writerow(self._row(ev))
        history.flush()

    def _log(self, ev: Evaluation) -> None:
        if self._history_writer is not None and self._history_file is not None:
            self._history_writer.writerow(self._row(ev))
            self._history_file.flush()

    # -- evaluating -------------------------------------------------------------------------

    @property
    def remaining(self) -> int:
        return self.plan.budget - len(self.history)

    def key(self, gains: Mapping[str, float]) -> tuple:
        return tuple(float(gains[n]) for n in self._names)

    def cost_of(self, cases: Sequence[CaseScore]) -> tuple[float, bool]:
        r = self.plan.request
        if self._scales is None:  # the first evaluation is the start set: the ratio objectives' reference
            self._scales = [self._scale(c, bound) for c, bound in zip(cases, self._bounds)]
        return total_cost(cases, self._bounds, r.objective, r.max_error_weight, self.excluded, self._scales,
                          self._margins)

    def _scale(self, score: CaseScore, bound_mm: float) -> float:
        """A case's reference value for the ratio objectives: the start's, or (unstable start) the
        criterion's bound."""
        if score.ok:
            value = case_cost(score, bound_mm, self.plan.request.max_error_weight)
            if value > 0:
                return value
        return bound_mm if math.isfinite(bound_mm) and bound_mm > 0 else 1.0

    def run(self, specs: list[RunSpec], cases: list[TuneCase], gains_keys: list[tuple | None]) -> list[CaseScore]:
        """Run ``specs`` (each for ``cases[i]``) on the executor; finished runs are checkpointed as
        they come in (``gains_keys[i]`` None: not checkpointed)."""
        by_key = {s.key: i for i, s in enumerate(specs)}
        scores: list[CaseScore | None] = [None] * len(specs)

        def on_outcome(outcome: Outcome) -> None:
            i = by_key[outcome.key]
            score = score_outcome(cases[i], outcome)
            scores[i] = score
            self.simulations += 1
            gains_key = gains_keys[i]
            if gains_key is not None:
                self.run_cache[(gains_key, score.key)] = score
                if self._checkpoint is not None:
                    # strict JSON (a NaN is null): the resume reads it back strictly
                    self._checkpoint.write(strict_json({"gains": list(gains_key), "score": score.as_dict()}, indent=None) + "\n")
                    self._checkpoint.flush()
            self._ran()

        if specs:
            run_batch(specs, self.executor, on_outcome, cache=self.prepared)
        return scores  # type: ignore[return-value]

    def _ran(self, n: int = 1) -> None:
        self.runs_done += n
        if self.on_run is not None:
            self.on_run(self.runs_done)

    def evaluate_many(self, candidates: Sequence[Mapping[str, float]], force: bool = False) -> list[Evaluation | None]:
        """Evaluate candidates (cached ones are free); the uncached beyond the budget give None,
        unless ``force``."""
        todo: list[tuple[tuple, dict]] = []
        order: list[tuple] = []
        for gains in candidates:
            key = self.key(gains)
            order.append(key)
            if key in self.cache or any(k == key for k, _ in todo):
                continue
            if not force and len(todo) >= self.remaining:
                continue
            todo.append((key, {n: float(gains[n]) for n in self._names}))
        if todo:
            specs, cases, keys = [], [], []
            cached = 0
            for t, (key, gains) in enumerate(todo):
                for c, case in enumerate(self.plan.cases):
                    if (key, case.key) in self.run_cache:
                        cached += 1
                        continue
                    specs.append(spec_for(self.plan, case, gains, f"{t}:{c}"))
                    cases.append(case)
                    keys.append(key)
            if cached:
                self._ran(cached)
            # Longest runs first: the workers then finish a batch of unequal runs at about the same time.
            longest = sorted(range(len(specs)), key=lambda i: -cases[i].planned_ticks)
            self.run([specs[i] for i in longest], [cases[i] for i in longest], [keys[i] for i in longest])
            for key, gains in todo:
                scores = [self.run_cache[(key, case.key)] for case in self.plan.cases]
                self._add(Evaluation(len(self.history), gains, *self.cost_of(scores), scores))
        return [self.cache.get(k) for k in order]

    @property
    def incumbent(self) -> Evaluation:
        """The best evaluation so far (the search always evaluates the start set first)."""
        if self.best is None:
            raise RuntimeError("no candidate has been evaluated yet")
        return self.best

    def _add(self, ev: Evaluation) -> None:
        self.cache[self.key(ev.gains)] = ev
        self.history.append(ev)
        if self.best is None or ev.cost < self.best.cost:
            self.best = ev
        self._log(ev)
        if self.on_evaluation is not None:
            self.on_evaluation(ev, self.best)
        if not self.decided and len(self.history) >= probe_size(self.plan.budget, len(self.plan.free)):
            self.decide_infeasible()
        elif self.excluded:
            self._readmit(ev)

    def _readmit(self, ev: Evaluation) -> None:
        """A case set aside as infeasible that this candidate made stable is feasible after all: it
        rejoins the cost (every evaluation rescored), so the best must hold it too."""
        keys = [c.key for c in self.plan.cases]
        stable = {keys[i] for i, score in enumerate(ev.cases) if score.status == OK}
        if not stable & set(self.excluded):
            return
        self.excluded = [k for k in self.excluded if k not in stable]
        for old in self.history:
            old.cost, old.penalised = self.cost_of(old.cases)
        self.best = min(self.history, key=lambda e: (e.cost, e.index))
        self.epoch += 1
        self._rewrite_history()

    def never_stable(self) -> list[str]:
        """The cases that no evaluated candidate made stable."""
        return [c.key for i, c in enumerate(self.plan.cases) if not any(ev.cases[i].status == OK for ev in self.history)]

    def decide_infeasible(self) -> None:
        """Cases no candidate has stabilised leave the cost (unless that is every case)."""
        self.decided = True
        infeasible = self.never_stable()
        if not infeasible or len(infeasible) == len(self.plan.cases):
            return
        self.excluded = infeasible
        for ev in self.history:
            ev.cost, ev.penalised = self.cost_of(ev.cases)
        self.best = min(self.history, key=lambda e: (e.cost, e.index))
        self.epoch += 1
        self._rewrite_history()

    def cost(self, gains: Mapping[str, float]) -> float:
        """The cost of one candidate, for a sequential optimiser (raises :class:`Exhausted`, and
        :class:`ObjectiveChanged` when this evaluation changed the objective)."""
        epoch = self.epoch
        ev = self.evaluate_many([gains])[0]
        if ev is None:
            raise Exhausted()
        if self.epoch != epoch:
            raise ObjectiveChanged()
        return ev.cost
