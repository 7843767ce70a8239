"""Tune a controller's gains in simulation: ``pneumo tune gains`` as a function.

The thesis tuned its gains by hand, "maximizing the controller gains and thus reducing the tracking
errors, without causing system instability" (chapter 4), and found that a plant lighter than the
controller's model destabilised both nonlinear controllers (5.2.1). This package does that search
automatically, over plant variants the controller does not know about:

* :mod:`~pneumo_cli.tune.plan` — the typed :class:`TuneRequest`, the gains' search ranges (log
  coordinates between ``--bound`` limits or ÷/× :data:`DEFAULT_SPAN` of the start value, inside the
  Gains model's limits) and the cases: every trajectory on every plant variant (``--payload``,
  ``--vary``: plant-only, through ``backend.sim.plant``; ``--known-payload``: the controller too).
* :mod:`~pneumo_cli.tune.objective` — the cost: mean (or max) RMSE of the stable cases plus a
  penalty per unstable case graded by its distance from the stability criterion (no plateaus);
  cases that no candidate stabilises are set aside and named.
* :mod:`~pneumo_cli.tune.search` — Nelder–Mead with seeded restarts (local, fast) or CMA-ES (global).
* :mod:`~pneumo_cli.tune.evaluation` — candidates through the batch engine (every core by
  default), cached, checkpointed (``--resume``) and logged to ``history.csv``.
* :mod:`~pneumo_cli.tune.output` — ``tune.json``, ``cases.csv``, the convergence and worst-case
  plots, and the tuned gains as an overlay profile (``extends:`` the base).

Deterministic for a seed: the simulations are (observer and ideal sensors are exact; the full
chain's noise is seeded by the profile), the optimisers are, and results do not depend on the
executor or its number of workers.

Not done here (it would need a core change): the thesis's two-stage order (4.4.3: k3, k4 first on
the pressure errors, then k1, k2) — the tick log has no desired pressures to score the pressure
loops on, so all gains are tuned together on the position error.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from pneumo_cli.errors import PneumoError
from pneumo_cli.executor import Terminated
from pneumo_cli.tune.evaluation import CHECKPOINT, HISTORY, Evaluation, Evaluator, spec_for
from pneumo_cli.tune.objective import PENALTY_MM, CaseScore, case_cost, distance, total_cost
from pneumo_cli.tune.output import TuneResult, case_rows, overlay_text, write_profile
from pneumo_cli.tune.plan import (
    DEFAULT_BUDGET, DEFAULT_SPAN, METHODS, OBJECTIVES, GainRange, TuneCase, TunePlan, TuneRequest, Variant,
    parse_bound, parse_payload, parse_vary, plan_tuning,
)
from pneumo_cli.tune.search import METHOD_TEXT, search

__all__ = [
    "CaseScore", "DEFAULT_BUDGET", "DEFAULT_SPAN", "Evaluation", "Evaluator", "GainRange", "METHODS", "OBJECTIVES",
    "PENALTY_MM", "TuneCase", "TunePlan", "TuneRequest", "TuneResult", "Variant", "case_cost", "case_rows",
    "default_folder", "distance", "overlay_text", "parse_bound", "parse_payload", "parse_vary", "plan_tuning",
    "search", "spec_for", "total_cost", "tune_gains", "write_profile",
]

#: A gain at most this close to a bound (unit-cube coordinate) is reported as at the bound.
EDGE = 1e-3


def default_folder(plan: TunePlan, root: Path = Path("runs")) -> Path:
    from pneumo_cli.session import fresh_folder

    return fresh_folder(root, "tune-", f"-{plan.system_name}-{plan.controller}")


def _edge_notes(plan: TunePlan, gains) -> list[str]:
    notes = []
    for r in plan.free:
        u = r.unit(gains[r.name])
        if u <= EDGE or u >= 1 - EDGE:
            side = "lower" if u <= EDGE else "upper"
            notes.append(f"{r.name} ended at its {side} bound {r.lo if side == 'lower' else r.hi:g} ({r.source}); "
                         f"a wider --bound {r.name}=LO:HI may find more")
    return notes


def output_folder(plan: TunePlan) -> Path:
    """Where the run writes (checked, not created): ``--out``, or a new folder under ``runs/``."""
    request = plan.request
    if request.resume and request.out is None:
        raise PneumoError("--resume: give the --out folder of the stopped run")
    folder = Path(request.out) if request.out is not None else default_folder(plan)
    if request.resume and not (folder / CHECKPOINT).is_file():
        raise PneumoError(f"--resume: {folder / CHECKPOINT} not found; nothing to resume in that folder")
    if not request.resume and (folder / CHECKPOINT).is_file():
        raise PneumoError(f"--out {folder}: holds a tuning run already; add --resume to continue it, or choose a new folder")
    if folder.exists() and not folder.is_dir():
        raise PneumoError(f"--out {folder}: is a file, not a folder")
    return folder


def tune_gains(
    request: TuneRequest | TunePlan,
    *,
    executor=None,
    on_run: Callable[[int], None] | None = None,
    on_evaluation: Callable[[Evaluation, Evaluation], None] | None = None,
) -> TuneResult:
    """Optimise a controller's gains in simulation (see the package docstring); returns the result.

    ``request`` is a :class:`TuneRequest` or the :class:`TunePlan` made from one. ``executor``: a
    :mod:`pneumo_cli.batch` executor (default: made from ``request.executor``, every core), closed
    at the end. ``on_run(runs done)`` and ``on_evaluation(evaluation, best)`` follow the progress.
    Bad input raises :class:`PneumoError` before any file is made. Ctrl-C or SIGTERM stops the
    search: the best so far is still written (``tune.json``, the profile) and the result says so
    in ``stopped`` and ``signal``; nothing is written when the start set itself was not finished.
    """
    from pneumo_cli.batch import make_executor

    plan = request if isinstance(request, TunePlan) else plan_tuning(request)
    request = plan.request
    folder = output_folder(plan)
    own = executor is None
    if own:
        executor = make_executor(request.executor)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if own:
            executor.close()
        raise PneumoError(f"--out {folder}: cannot create the folder: {exc.strerror or exc}") from None
    began = time.perf_counter()
    signal_name = None
    start = None
    stopped = "budget"
    start_runs: list[CaseScore] = []
    tuned_runs: list[CaseScore] = []
    ev = Evaluator(plan, executor, folder, on_run, on_evaluation)
    try:
        ev.open(resume=request.resume)
        start = ev.evaluate_many([plan.start_gains], force=True)[0]
        assert start is not None  # forced: evaluated whatever the budget
        if all(c.status == "error" for c in start.cases):
            raise PneumoError(f"the start gains could not be simulated: {start.cases[0].reason}")
        stopped = search(plan, ev)
        # A run folder per case for the start and the tuned gains (the same runs: the same numbers).
        cases = list(plan.cases)
        specs = [spec_for(plan, c, start.gains, f"start/{c.key}", str(folder / "start" / c.key), request.plots) for c in cases]
        specs += [spec_for(plan, c, ev.incumbent.gains, f"tuned/{c.key}", str(folder / "tuned" / c.key), request.plots) for c in cases]
        final = ev.run(specs, cases + cases, [None] * len(specs))
        start_runs, tuned_runs = final[:len(cases)], final[len(cases):]
    except KeyboardInterrupt:
        signal_name, stopped = "SIGINT", "interrupted (Ctrl-C)"
    except Terminated:
        signal_name, stopped = "SIGTERM", "terminated (SIGTERM)"
    finally:
        ev.close()
        if own:
            executor.close(cancel=signal_name is not None)
    if start is None:  # stopped before the start set was scored: nothing to report
        raise KeyboardInterrupt if signal_name == "SIGINT" else Terminated()
    return _finish(plan, ev, folder, start, stopped, signal_name, start_runs, tuned_runs, time.perf_counter() - began,
                   getattr(executor, "workers", 1))


def _finish(plan, ev, folder, start, stopped, signal_name, start_runs, tuned_runs, seconds, workers) -> TuneResult:
    from pneumo_cli.tune import output

    request = plan.request
    best = ev.best
    infeasible = ev.never_stable()
    notes = list(plan.notes)
    if infeasible:
        notes.append(f"no stable gains within the bounds for {', '.join(infeasible)}"
                     + (": left out of the cost after the first evaluations, the other cases were optimised" if ev.excluded else ""))
    if start.penalised:
        notes.append("the start gains are penalised (a case oscillates, diverges or failed): the search began in the unstable region")
    if best.index == start.index:
        notes.append("no evaluated candidate beat the start gains: the tuned gains are the start gains")
    else:
        notes += _edge_notes(plan, best.gains)
    for label, evaluation, runs in (("start", start, start_runs), ("tuned", best, tuned_runs)):
        for a, b in zip(evaluation.cases, runs):
            if a.rmse_mm != b.rmse_mm:
                notes.append(f"the {label} run {b.key} did not repeat its RMSE ({a.rmse_mm} vs {b.rmse_mm} mm)")
    if signal_name:
        notes.append(f"stopped by {signal_name}: the best of {len(ev.history)} evaluations is kept; "
                     f"continue with --resume --out {folder}")
    result = TuneResult(
        folder=str(folder), profile=plan.profile_source, controller=plan.controller, start_set=plan.start_set,
        objective=request.objective, method=METHOD_TEXT[request.method], seed=request.seed, budget=request.budget,
        workers=workers, sensors=request.sensors or plan.sensors, valve_model=request.valve_model, plant=plan.plant, duration_s=request.duration,
        cases=[c.key for c in plan.cases], ranges={r.name: r.as_dict() for r in plan.ranges},
        start=start, best=best, evaluations=len(ev.history), simulations=ev.simulations, stopped=stopped,
        seconds=seconds, history_path=str(folder / HISTORY), history=list(ev.history),
        start_runs=start_runs, tuned_runs=tuned_runs, infeasible=infeasible, resumed_runs=ev.resumed_runs,
        signal=signal_name, notes=notes,
    )
    if plan.save_name is not None:
        path = plan.write_path or folder / f"{plan.system_name}-{plan.save_name}.yaml"
        unit = "× the start gains'" if request.objective.endswith("-ratio") else "mm"
        what = f"{request.objective} RMSE {best.cost:.6g} {unit} over {', '.join(result.cases)}"
        conditions = [f"sensors={request.sensors}" if request.sensors else "",
                      f"valve model={request.valve_model}" if request.valve_model else "",
                      f"duration={request.duration:g} s" if request.duration else "",
                      *(f"--set {k}={v}" for k, v in request.sets)]
        conditions = [c for c in conditions if c]
        note = what + (f" ({', '.join(conditions)})" if conditions else "")
        result.profile_path = str(write_profile(plan, best.gains, plan.save_name, path, note, overwrite=request.overwrite))
        result.saved_as = plan.save_name
    output.write_cases(result)
    if not signal_name:
        result.plots = [str(p) for p in (output.plot_convergence(result), output.plot_overlay(result)) if p is not None]
    output.write_json(result)
    return result
