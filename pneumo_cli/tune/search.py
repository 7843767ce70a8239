"""The optimisers, on the unit cube of the free gains' (log) coordinates.

* ``nelder-mead`` — the fast local search: :func:`scipy.optimize.minimize` from the start set with
  a simplex of one step per gain (×2 in a gain for the default ±10× window), restarted from the
  best point with a seeded random rotation of the simplex (its step halved after a restart that
  found nothing better) until the budget is spent or the simplex is small. Each new simplex's
  vertices run in parallel; the steps of the simplex are one candidate at a time (its cases in
  parallel).
* ``cma`` — CMA-ES (the ``cma`` package), a global, population-based search: each generation's
  candidates × cases run in parallel, which keeps every core busy. Seeded (``seed + 1``: the
  package treats 0 as "draw a seed"), bounded to the cube, restarted from the best point with a
  fresh seed when it stops before the budget is spent.

Both are deterministic for a seed, whatever the executor, and never return worse than the start
(the start set is the first evaluation and the result is the best evaluated).
"""

from __future__ import annotations

import math

from pneumo_cli.tune.evaluation import Evaluator, Exhausted, ObjectiveChanged
from pneumo_cli.tune.plan import TunePlan

#: The first simplex's step on the unit cube (×2 in a gain for the default ±10× window).
INITIAL_STEP = 0.15
#: Restarts stop when their simplex step would fall below this.
MIN_STEP = 0.01
#: Nelder–Mead's convergence tolerances (unit-cube coordinates; mm).
XATOL = 1e-3
FATOL = 1e-7
#: CMA-ES's initial step size on the unit cube.
CMA_SIGMA = 0.2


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


def nelder_mead(plan: TunePlan, evaluator: Evaluator) -> str:
    """Nelder–Mead with seeded restarts until the budget is spent; returns why it stopped."""
    import numpy as np
    from scipy import optimize

    rng = np.random.default_rng(plan.seed)
    n = len(plan.free)
    center = plan.unit_of(evaluator.incumbent.gains)
    step = INITIAL_STEP
    directions = np.eye(n)
    last_best = math.inf
    restart = 0
    while evaluator.remaining > 0:
        simplex = _simplex(center, step, directions)
        epoch = evaluator.epoch
        # The simplex's vertices in parallel; Nelder–Mead then finds them cached.
        evaluator.evaluate_many([plan.gains_at(v) for v in simplex])
        if evaluator.remaining <= 0:
            break
        changed = evaluator.epoch != epoch
        if not changed:
            try:
                optimize.minimize(
                    lambda u: evaluator.cost(plan.gains_at(u)), np.asarray(center), method="Nelder-Mead",
                    bounds=[(0.0, 1.0)] * n,
                    options={"initial_simplex": np.asarray(simplex), "maxfev": 10 ** 9, "maxiter": 10 ** 9,
                             "xatol": XATOL, "fatol": FATOL},
                )
            except Exhausted:
                break
            except ObjectiveChanged:
                changed = True
        best = evaluator.incumbent
        if changed:
            step, last_best = INITIAL_STEP, math.inf   # a new objective: a fresh simplex from its best point
        else:
            if restart > 0 and not best.cost < last_best * (1.0 - 1e-9):
                step *= 0.5
            if step < MIN_STEP:
                return "converged"
            last_best = best.cost
        center = plan.unit_of(best.gains)
        directions = _rotation(rng, n)
        restart += 1
    return "budget"


def cma_es(plan: TunePlan, evaluator: Evaluator) -> str:
    """CMA-ES generations (each in parallel) until the budget is spent; returns why it stopped."""
    import cma
    import numpy as np

    n = len(plan.free)
    restart = 0
    x0 = plan.unit_of(evaluator.incumbent.gains)
    sigma = CMA_SIGMA
    while evaluator.remaining > 0:
        options = {"bounds": [0.0, 1.0], "seed": plan.seed * 1000 + restart + 1, "verbose": -9,
                   "verb_log": 0, "verb_disp": 0, "maxfevals": 10 ** 9, "tolx": 1e-4, "tolfun": 1e-9}
        if n == 1:
            x0 = list(x0) + [0.5]   # the package needs two dimensions; the second is ignored
        es = cma.CMAEvolutionStrategy(list(x0), sigma, options)
        while not es.stop():
            xs = es.ask()
            candidates = [plan.gains_at(np.clip(x, 0.0, 1.0)[:n]) for x in xs]
            evaluated = [e for e in evaluator.evaluate_many(candidates) if e is not None]
            if len(evaluated) < len(candidates):
                return "budget"
            es.tell(xs, [e.cost for e in evaluated])
            if evaluator.remaining <= 0:
                return "budget"
        restart += 1
        x0 = plan.unit_of(evaluator.incumbent.gains)
        sigma = max(CMA_SIGMA / 2 ** restart, 0.02)
    return "budget"


SEARCHES = {"nelder-mead": nelder_mead, "cma": cma_es}
METHOD_TEXT = {
    "nelder-mead": "nelder-mead (log-gain unit cube, seeded restarts)",
    "cma": "cma-es (log-gain unit cube, seeded, restarts from the best)",
}


def search(plan: TunePlan, evaluator: Evaluator) -> str:
    return SEARCHES[plan.request.method](plan, evaluator)
