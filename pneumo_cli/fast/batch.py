"""Many runs in one compiled call: the batch kernel behind :func:`pneumo_cli.batch.run_batch`.

Each spec is prepared in this process (profiles, plugins, twin), then groups of them run in one
call of :func:`pneumo_cli.fast.kernel.run_batch`, whose ``prange`` spreads the runs over the cores
(numba threads, the GIL released): no worker processes to start, nothing pickled, no run folder
written. A spec the kernel cannot take (a kept folder, plots, a plugin without a twin, a profile
that fails to load) is left to the ordinary executor, so the outcomes are the ones ``run_spec``
would give. Ctrl-C is seen between groups.
"""

from __future__ import annotations

import time
from typing import Any, cast

import numpy as np

#: Ticks per thread in one kernel call (~0.2 s of kernel): calls that short keep Ctrl-C responsive,
#: and long enough that a tuning candidate's few runs go in one call, spread over every core.
TICKS_PER_THREAD = 300_000


def eligible(spec) -> bool:
    return not spec.out and not spec.plots


class PreparedCache:
    """What a caller may keep from one batch to the next (a tuning keeps one for its whole search):
    each spec's gain-less base, prepared once (profile, trajectory, plant, sensor chain, limits and
    their twin), and each gain set's controller, built once.

    A controller is built from the system profile and its gains alone, so the specs of one candidate
    that differ in their trajectory, their plant-only overrides or their duration share one: that is
    what a plant-only variant means (the controller keeps the profile's model)."""

    def __init__(self) -> None:
        self.bases: dict[Any, _Base | None] = {}  # None: the spec's profile is a run folder, not shared
        self.controllers: dict[Any, tuple[Any, Any]] = {}


class _Base:
    """One gain-less spec, prepared and planned: the part of a run that its gains do not change."""

    __slots__ = ("prepared", "twin", "n_ticks", "limits", "budget")

    def __init__(self, prepared, twin, n_ticks, limits, budget):
        self.prepared, self.twin, self.n_ticks, self.limits, self.budget = prepared, twin, n_ticks, limits, budget


def _planned(prepared):
    """(prepared, twin, n_ticks, limits, budget), or None when a plugin has no compiled twin."""
    from pneumo_cli import fast
    from pneumo_cli.session import loop_setup, settle

    n_ticks, budget, limits = loop_setup(prepared)
    prepared.controller.reset()
    prepared.chain.reset()
    prepared.backend.open()
    settle(prepared)
    twin, _ = fast.plan(prepared, n_ticks, limits)
    if twin is None:
        return None
    return prepared, twin, n_ticks, limits, budget


def _prepare(spec, cache: PreparedCache):
    """(prepared, twin, n_ticks, limits, budget) for a spec, or None when the kernel cannot run it."""
    from pneumo_cli.batch import _request
    from pneumo_cli.session import prepare

    try:
        ready = _from_base(spec, cache)
        if ready is not None:
            return ready
        return _planned(prepare(_request(spec, None)))
    except Exception:
        return None  # run_spec reports it, in its own words


def _from_base(spec, cache: PreparedCache):
    """The spec, from the cached base of its gain-less spec with its own controller; None when it has
    no shareable base (its profile is a run folder, whose own gains mix with the spec's)."""
    import dataclasses

    from pneumo_cli.batch import _request
    from pneumo_cli.fast import twin as twins
    from pneumo_cli.profiles import loader
    from pneumo_cli.session import prepare

    try:
        # Where a run's folder goes, and whether it draws, change nothing that is prepared: a kept
        # run (a tuning's start and tuned folders) finds the base its candidates made.
        key = dataclasses.replace(spec, key="", gain=(), gains=None, out=None, plots=False)
        hash(key)
    except TypeError:
        return None
    if key not in cache.bases:
        base = None
        if not loader.run_settings(spec.profile):
            planned = _planned(prepare(_request(dataclasses.replace(key, key=spec.key), None)))
            base = _Base(*planned) if planned is not None else None
        cache.bases[key] = base
    base = cache.bases[key]
    if base is None:
        return None
    choice, controller = _controller(spec, base.prepared, cache)
    twin = base.twin
    config, kinds, valves, state = twin.config.copy(), twin.kinds.copy(), twin.valves.copy(), twin.state.copy()
    custom = twins.controller_twin(controller, config, kinds, valves)
    twins.controller_state(controller, config, state)
    prepared = dataclasses.replace(base.prepared, choice=choice, controller=controller)
    return (prepared, dataclasses.replace(twin, config=config, kinds=kinds, valves=valves, state=state, controller=custom),
            base.n_ticks, base.limits, base.budget)


def _controller(spec, base, cache: PreparedCache):
    """The spec's controller choice and a reset controller, built once per gain set (and profile)."""
    import dataclasses

    from pneumo_cli import build
    from pneumo_cli.batch import _request
    from pneumo_cli.session import OPEN_LOOP

    key = dataclasses.replace(spec, key="", traj=None, plant=(), duration=None, seed=None, out=None, plots=False)
    built = cache.controllers.get(key)
    if built is None:
        request = _request(spec, None)
        system, source = base.system, base.source
        ctrl = request.ctrl or (OPEN_LOOP if request.open_loop_default else system.controller)
        choice = build.choose_controller(system, ctrl, request.gains, dict(request.gain), None, source)
        controller = build.build_controller(system, choice, None, source)
        controller.reset()
        built = cache.controllers[key] = (choice, controller)
    return built


def _stack(twins):
    """Arrays of one group, padded to the group's longest run (padding rows are never read)."""
    n = len(twins)
    longest = max(t.n_ticks for t in twins)
    nsec = max(t.sos.shape[0] for t in twins)
    noise_rows = max(t.noise.shape[0] for t in twins)
    sos = np.zeros((n, nsec, 6))
    zi = np.zeros((n, nsec, 2))
    noise = np.zeros((n, noise_rows, 3))
    filter_state = np.zeros((n, 3, nsec, 2))  # a settled chain's filters (sensors.settle)
    for i, t in enumerate(twins):
        sos[i, : t.sos.shape[0]] = t.sos
        zi[i, : t.zi.shape[0]] = t.zi
        noise[i, : t.noise.shape[0]] = t.noise
        filter_state[i, :, : t.filter_state.shape[1]] = t.filter_state
    return (np.stack([t.config for t in twins]), np.stack([t.kinds for t in twins]), np.stack([t.valves for t in twins]),
            sos, zi, filter_state, noise, np.stack([t.state for t in twins]),
            np.stack([t.held for t in twins]), np.empty((n, 24, longest)), np.array([t.n_ticks for t in twins]))


def _run_group(module, arrays, twins, ticks, stops) -> None:
    """One kernel call per compiled controller step in the group (the kernel takes one step per
    call; built-in controllers share the uncalled one), each with its runs' parameters and state."""
    parts: dict = {}
    for row, twin in enumerate(twins):
        parts.setdefault(id(twin.controller[0].dispatcher), []).append(row)
    for rows in parts.values():
        members = [twins[r].controller for r in rows]
        width = max(len(m[1]) for m in members), max(len(m[2]) for m in members)
        params, state = np.zeros((len(rows), width[0])), np.zeros((len(rows), width[1]))
        for i, (_, p, x) in enumerate(members):
            params[i, : len(p)], state[i, : len(x)] = p, x
        custom = (members[0][0], params, state)
        if len(parts) == 1:
            module.run_batch(*arrays, ticks, stops, custom)
            continue
        index = np.array(rows)
        sub = [a[index] for a in arrays]
        sub_ticks, sub_stops = ticks[index], stops[index]
        module.run_batch(*sub, sub_ticks, sub_stops, custom)
        for whole, part in zip(arrays, sub):
            whole[index] = part
        ticks[index], stops[index] = sub_ticks, sub_stops


def run_specs(specs, threads: int | None = None, on_outcome=None, cache: PreparedCache | None = None) -> dict:
    """Run every eligible spec the kernel can take; ``{index: Outcome}`` for those it ran.

    A pipeline of two: while the kernel runs one group in a helper thread (numba releases the GIL),
    this thread prepares the next, so the Python half of each run overlaps the compiled half."""
    import concurrent.futures

    import numba

    from pneumo_cli import fast

    module = fast.load_kernel()
    most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]  # numba.config sets its names at import
    threads = max(1, min(threads or most, most))
    pending = iter([i for i, spec in enumerate(specs) if eligible(spec)])
    done: dict = {}
    previous_threads = numba.get_num_threads()
    numba.set_num_threads(threads)
    cache = cache if cache is not None else PreparedCache()

    def next_group():
        """The next specs the kernel can take, up to TICKS_PER_THREAD per thread, longest first (the
        threads take runs one at a time, so the longest start first and finish about together)."""
        group: list = []
        ticks = 0
        for index in pending:
            ready = _prepare(specs[index], cache)
            if ready is not None:
                group.append((index, *ready))
                ticks += ready[2]
                if ticks >= TICKS_PER_THREAD * threads:
                    break
        group.sort(key=lambda g: -g[3])
        return group

    def launch(pool, group):
        if not group:
            return None
        arrays = _stack([g[2] for g in group])
        ticks = np.zeros(len(group), dtype=np.int64)
        stops = np.zeros(len(group), dtype=np.int64)
        began = time.perf_counter()

        def work():
            with numba.parallel_chunksize(1):
                _run_group(module, arrays, [g[2] for g in group], ticks, stops)
            return time.perf_counter() - began

        return pool.submit(work), group, arrays, ticks, stops

    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="pneumo-batch") as pool:
            began = time.perf_counter()
            running = launch(pool, next_group())
            while running is not None:
                following = next_group()
                future, group, arrays, ticks, stops = running
                kernel_s = future.result()
                share = (time.perf_counter() - began) / len(group)
                began = time.perf_counter()
                running = launch(pool, following)
                _finish(specs, group, arrays, ticks, stops, kernel_s, share, done, on_outcome)
        # Runs that keep their folder (no plots): here, one after another on the loaded kernel, rather
        # than in worker processes that would each first load it (or run plain).
        from pneumo_cli.batch import run_spec

        for index, spec in enumerate(specs):
            if spec.out and not spec.plots and index not in done and _prepare(spec, cache) is not None:
                outcome = run_spec(spec)
                done[index] = outcome
                if on_outcome is not None:
                    on_outcome(outcome)
    finally:
        numba.set_num_threads(previous_threads)
    return done


def _finish(specs, group, arrays, ticks, stops, kernel_s, share, done, on_outcome) -> None:
    from pneumo_cli import fast
    from pneumo_cli.batch import Outcome, judge
    from pneumo_cli.fast import layout as L
    from pneumo_cli.executor import LoopResult
    from pneumo_cli.fast.logfile import ArrayLog
    from pneumo_cli.recorder import Recorder
    from pneumo_cli.interfaces import BackendBase
    from pneumo_cli.session import summarize

    log = arrays[9]
    for row, (index, prepared, _twin, _n_ticks, limits, budget) in enumerate(group):
        count = int(ticks[row])
        reason = fast.stop_message(int(stops[row]), log[row, :, count - 1] if count else None, limits,
                                   int(arrays[7][row][L.S_PINNED]))
        safe_at = None
        if reason is not None:
            prepared.backend.safe()
            safe_at = count
        recorder = cast("Recorder", ArrayLog(log[row], count, copy=False))  # what callers use of a Recorder after a run
        result = LoopResult(count, reason, 0, 0, budget.limit_s, recorder, 0, None, safe_at, kernel_s / len(group))
        result.extra["path"] = "compiled"
        columns = recorder.as_arrays()
        metrics = summarize(prepared, result, columns)
        metrics["path"] = "compiled-batch"
        metrics["clock"] = "virtual"  # as session.execute adds them
        metrics["backend"] = BackendBase.member(prepared.backend, "run_info") or {"name": prepared.system.backend.name}
        metrics["realtime_policy"] = None
        status, why = judge(prepared, metrics, columns)
        outcome = Outcome(specs[index].key, status, why, metrics, None, share)
        done[index] = outcome
        if on_outcome is not None:
            on_outcome(outcome)
