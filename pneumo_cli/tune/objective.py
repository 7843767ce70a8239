"""The cost of a candidate gain set: its runs' tracking errors, and a graded penalty for instability.

Each case (a trajectory on one plant variant) is classified by the one stability criterion of
:func:`pneumo_cli.metrics.classify`. The cost of a candidate is

    cost = Σ over unstable cases of PENALTY_MM · (1 + ½ · d / (1 + d))
         + the mean (or max) over the stable cases of (RMSE + w · max |e| after the rise)

(or, with the ``-ratio`` objectives, of that value divided by the start set's: every case then
weighs alike, a 3 µm step error as much as a 0.1 mm sine error),

where ``d`` is the case's *distance from the criterion*, ``d = 4 · (1 − share of the run completed
before a safe stop) + ln(1 + max |e| after the rise / the criterion's bound)``. So one more unstable
case always costs more than anything stable can (each unstable case adds at least ``PENALTY_MM``,
at most ``1.5 · PENALTY_MM``, and a stable RMSE is below the stroke), and among candidates with the
same unstable cases the one nearer to stability is cheaper: there is no plateau on which an
optimiser sees no slope. A run that could not be simulated at all (``error``) has no distance and
costs a flat ``1.5 · PENALTY_MM``.

Cases that no candidate has made stable after :func:`probe_size` evaluations are *infeasible*: they
leave the cost (the search goes on for the others) and are named in the result.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable, Sequence

from pneumo_cli.metrics import RunStatus

#: Cost of one unstable case (mm; above any stable RMSE, whose ceiling is the stroke).
PENALTY_MM = 1000.0
#: Weight of the unfinished share of a run that ended in a safe stop, in the distance ``d``.
STOP_WEIGHT = 4.0
OK, UNSTABLE, ERROR = RunStatus.OK, RunStatus.UNSTABLE, RunStatus.ERROR


@dataclass
class CaseScore:
    """What the objective needs of one run (a plain record: it goes into the checkpoint)."""

    key: str
    status: RunStatus
    reason: str
    rmse_mm: float | None = None
    max_error_mm: float | None = None
    completed: float = 1.0       # share of the planned ticks run before any safe stop
    stop_reason: str | None = None
    seconds: float = 0.0
    folder: str | None = None

    def __post_init__(self) -> None:
        self.status = RunStatus(self.status)  # a checkpoint gives it back as its text

    @property
    def ok(self) -> bool:
        return self.status == OK

    def as_dict(self) -> dict:
        return asdict(self)


def distance(score: CaseScore, bound_mm: float) -> float:
    """How far an unstable run is from the stability criterion (0 on its border, growing away from it)."""
    completed = min(1.0, max(0.0, score.completed))
    error = score.max_error_mm if score.max_error_mm is not None else score.rmse_mm
    excess = 0.0
    if error is not None and math.isfinite(error) and bound_mm > 0 and math.isfinite(bound_mm):
        excess = error / bound_mm
    elif error is not None and not math.isfinite(error):
        excess = 1e12
    return STOP_WEIGHT * (1.0 - completed) + math.log1p(excess)


def case_cost(score: CaseScore, bound_mm: float, max_error_weight: float = 0.0) -> float:
    """The stable part of one case's cost (mm), or its unstable penalty."""
    if score.status == ERROR:
        return 1.5 * PENALTY_MM
    if score.status != OK:
        d = distance(score, bound_mm)
        return PENALTY_MM * (1.0 + 0.5 * d / (1.0 + d))
    value = score.rmse_mm if score.rmse_mm is not None else 0.0
    if max_error_weight and score.max_error_mm is not None:
        value += max_error_weight * score.max_error_mm
    return value


def total_cost(scores: Sequence[CaseScore], bounds_mm: Sequence[float], objective: str = "mean",
               max_error_weight: float = 0.0, excluded: Iterable[str] = (),
               scales: Sequence[float] | None = None, penalty_only: Iterable[str] = ()) -> tuple[float, bool]:
    """(cost, penalised) of one candidate over its active cases (see the module docstring).

    ``mean-ratio`` and ``max-ratio`` divide each stable case's value by ``scales`` (the start set's
    value of that case), so that every case weighs alike whatever its size, and the cost is a
    ratio to the start (capped below ``PENALTY_MM / 2`` per case to keep any unstable case dearer).
    """
    excluded = set(excluded)
    penalty = 0.0
    stable: list[float] = []
    penalised = False
    ratio = objective.endswith("-ratio")
    for i, (score, bound) in enumerate(zip(scores, bounds_mm)):
        if score.key in excluded:
            continue
        value = case_cost(score, bound, max_error_weight)
        if score.ok and score.key in penalty_only:
            continue
        if score.ok:
            if ratio:
                scale = scales[i] if scales is not None else 1.0
                value = min(value / scale, 0.499 * PENALTY_MM)
            stable.append(value)
        else:
            penalised = True
            penalty += value
    if not stable:
        return penalty, penalised
    aggregate = max(stable) if objective.startswith("max") else sum(stable) / len(stable)
    return penalty + aggregate, penalised


def probe_size(budget: int, free_gains: int) -> int:
    """Evaluations after which a case that no candidate made stable is declared infeasible: enough
    for the search to have tried to stabilise it, few enough to leave most of the budget."""
    return max(2 * (free_gains + 1), min(25, budget // 5))
