"""Friction (thesis 3.5): the velocity-friction map from the force balance 3.5.3 and its Stribeck fit (3.5.1).

What the thesis leaves open, decided here (each a keyword argument):

* Which samples. 3.5.3 pairs a filtered friction with a filtered velocity. Wherever the true
  friction jumps in time — a piston that sticks, breaks away, or reverses without sticking (the
  friction flips from +F to −F between two samples) — the zero-phase filter spreads the jump over
  about a period of the cut-off, so the pairs there lie on no friction curve. Samples within
  ``event_guard`` cut-off periods of a sample slower than ``min_speed`` *or of a sign change of the
  velocity* are left out, and so are samples within ``stop_guard`` periods of an end stop (an
  impact) and at the record's ends (the filter's edges).
* Binning. |v| in bins 1 mm/s wide below 10 mm/s (the thesis's finer low-speed bins), 10 mm/s
  above; a bin needs ``min_count`` samples (20 by default: 20 ms of sliding at 1 kHz; a sparser bin
  is merged with its faster neighbours, up to 10 mm/s wide) and holds the *median* of its friction samples (a few poisoned samples do not move it), with a standard error
  from the median absolute deviation. Bins are weighted by that error in the fit.
* Initial guess. 3.5.1 is linear in Fc, Fs − Fc and Fv for a given vs: for each vs on a log grid
  over the measured speeds, a non-negative least-squares solve gives the best linear parameters;
  the best vs of the grid starts the nonlinear fit. No single bin sets any parameter.
* Fit. ``scipy.optimize.least_squares`` (3.5's ``lsqnonlin``) with bounds Fc, Fs − Fc, Fv ≥ 0 and
  vs between half the slowest and twice the fastest binned speed; standard errors (±) from the
  covariance ``(JᵀJ)⁻¹·s²``. A result with vs at a bound, no Stribeck hump (Fs − Fc within two
  standard errors of zero: the fit collapsed to a line), a standard error of vs above 25 % of vs,
  or no bin slower than vs is flagged ``degenerate``: the CLI then exits non-zero unless
  ``--force``. (On the test rig's open-loop runs that slam from stop to stop, the error of vs
  followed its standard error; above 25 % the estimate was off by 17–240 %.)
* Cut-off. Default 40 Hz, 4th order. The guards scale with the cut-off period, so a lower cut-off
  (less noise) drops more samples around events rather than keeping spread ones; the CLI repeats
  the fit at ×0.7 and ×1.4 the cut-off and prints the spread, so a user sees how much the choice
  matters on their data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from pneumo_cli.errors import PneumoError
from pneumo_cli.identify.recordings import Recording, SystemSpec, load_recording, resolve_system, sample_rate, zero_phase
from pneumo_cli.physics import PlantConstants, stribeck_friction_array, stribeck_regressors
from pneumo_cli.units import format_number

Stribeck = tuple[float, float, float, float]  # (Fc, Fs, Fv, vs) of 3.5.1, or their standard errors


@dataclass
class FrictionSamples:
    v: np.ndarray        # velocity estimate, m/s
    force: np.ndarray    # friction estimate of 3.5.3, N
    a: np.ndarray        # acceleration estimate, m/s²
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    breakaway_v: np.ndarray = field(default_factory=lambda: np.zeros(0))      # at each breakaway, m/s
    breakaway_force: np.ndarray = field(default_factory=lambda: np.zeros(0))  # friction there, N


@dataclass(frozen=True)
class FrictionSampling:
    """Which samples of a recording :func:`friction_samples` keeps, and how it filters them (the
    module notes say why). ``stop_guard`` and ``event_guard`` are in periods of the cut-off."""

    cutoff_Hz: float = 40.0
    order: int = 4
    stop_margin_m: float = 0.3e-3   # an end stop's neighbourhood
    min_speed: float = 1e-3         # m/s: slower is sticking
    stop_guard: float = 1.5
    event_guard: float = 1.0


def friction_samples(
    log: dict | Recording,
    constants: PlantConstants,
    sampling: FrictionSampling | None = None,
    source: str = "recording",
) -> FrictionSamples:
    """Friction from the force balance 3.5.3, ``F_f = P_a·A_a − P_b·A_b − P0·A_rod − F_l − M·â``,
    on zero-phase-filtered position and pressures (the same filter on each, so the balance holds
    for the filtered signals too), velocity and acceleration by central differences; only samples
    where the piston slides clear of stops, sticking and reversals (see the module notes).
    """
    sampling = sampling or FrictionSampling()
    cutoff_Hz, order, stop_margin_m, min_speed = sampling.cutoff_Hz, sampling.order, sampling.stop_margin_m, sampling.min_speed
    stop_guard, event_guard = sampling.stop_guard, sampling.event_guard
    if isinstance(log, Recording):
        source = log.source
        cols = {"t": log.t, "y": log.y, "pa": log.pa, "pb": log.pb}
    else:
        cols = log
    for name in ("t", "y", "pa", "pb"):
        if cols.get(name) is None:
            raise PneumoError(f"{source}: no column {name!r}; expected t, y, pa and pb for friction identification (3.5)")
    t = np.asarray(cols["t"], dtype=float)
    rate = sample_rate(t, source)
    dt = 1.0 / rate
    if t.size < 4 * (2 * order + 1):
        raise PneumoError(f"{source}: {t.size} samples; expected a longer recording")
    y = np.asarray(cols["y"], dtype=float)
    pa = np.asarray(cols["pa"], dtype=float)
    pb = np.asarray(cols["pb"], dtype=float)
    finite = np.isfinite(y) & np.isfinite(pa) & np.isfinite(pb)
    if not finite.all():
        raise PneumoError(f"{source}: {np.count_nonzero(~finite)} samples of y, pa or pb are not numbers (first at t = {format_number(t[~finite][0], 6)} s); expected measured values throughout")
    yf = zero_phase(y, cutoff_Hz, rate, order)
    paf = zero_phase(pa, cutoff_Hz, rate, order)
    pbf = zero_phase(pb, cutoff_Hz, rate, order)
    v = np.gradient(yf, dt)
    a = np.gradient(v, dt)
    c = constants
    force = c.external_force(paf, pbf) - c.mass * a  # 3.5.3: F_ext less the inertia
    period = rate / cutoff_Hz  # samples per cut-off period
    at_stop = (yf <= stop_margin_m) | (yf >= c.stroke - stop_margin_m)
    sliding = np.abs(v) >= min_speed
    # Where sliding ends: the piston sticks (its acceleration jumps to zero) or reverses between two
    # samples (the friction flips sign). A breakaway is no such jump (at breakaway F_ext = Fs, the
    # acceleration starts from zero), so the samples right after one are kept: the slowest sliding.
    ends = np.zeros_like(sliding)
    ends[:-1] = sliding[:-1] & (~sliding[1:] | (np.signbit(v[:-1]) != np.signbit(v[1:])))
    bad = _dilate(at_stop, int(round(stop_guard * period))) | _dilate(ends, int(round(event_guard * period))) | ~sliding
    edge = int(round(stop_guard * period))
    if edge > 0:
        bad[:edge] = True
        bad[-edge:] = True
    keep = ~bad
    # Breakaways (3.5.1's stiction branch ends): the first sliding sample after a stick longer than
    # the guard, clear of the stops. There F_ext has just reached Fs and the acceleration is still
    # small, so 3.5.3 gives the friction at the slowest sliding speed, one value per event.
    start = np.nonzero(sliding[1:] & ~sliding[:-1])[0] + 1
    guard = max(int(round(event_guard * period)), 1)
    stuck_before = np.array([k >= guard and not sliding[k - guard:k].any() for k in start], dtype=bool)
    breakaway = start[stuck_before] if start.size else start
    breakaway = breakaway[~_dilate(at_stop, int(round(stop_guard * period)))[breakaway]] if breakaway.size else breakaway
    samples = FrictionSamples(v[keep], force[keep], a[keep], t[keep])
    samples.breakaway_v = v[breakaway]
    samples.breakaway_force = force[breakaway]
    return samples


def _dilate(mask: np.ndarray, width: int) -> np.ndarray:
    """``mask`` widened by ``width`` samples on each side."""
    if width <= 0 or not mask.any():
        return mask.copy()
    return np.convolve(mask.astype(float), np.ones(2 * width + 1), mode="same") > 0.5


def velocity_bin_edges(v_max: float = 0.4, fine_below: float = 0.01, fine_step: float = 1e-3, coarse_step: float = 0.01) -> np.ndarray:
    """Bin edges on |v|: ``fine_step`` wide below ``fine_below``, ``coarse_step`` above, up to ``v_max`` (3.5)."""
    fine = np.arange(0.0, fine_below, fine_step)
    coarse = np.arange(fine_below, v_max + 0.5 * coarse_step, coarse_step)
    return np.unique(np.concatenate([fine, coarse]))


@dataclass
class FrictionMap:
    v: np.ndarray       # bin mean velocity (signed), m/s
    force: np.ndarray   # bin median friction, N
    count: np.ndarray
    error: np.ndarray = field(default_factory=lambda: np.zeros(0))  # standard error of each bin's value, N (NaN: unknown)
    kind: list[str] = field(default_factory=list)                   # "bin", or "breakaway" (the median friction at breakaways)

    def __post_init__(self) -> None:
        if self.error.size == 0 and self.v.size:
            self.error = np.full(self.v.size, np.nan)
        if not self.kind:
            self.kind = ["bin"] * self.v.size


def bin_friction(v: np.ndarray, force: np.ndarray, edges: np.ndarray | None = None, min_count: int = 20,
                 breakaway: tuple[np.ndarray, np.ndarray] | None = None, min_events: int = 3,
                 max_merge: float = 0.01) -> FrictionMap:
    """The velocity-friction map over velocity bins, each sign separately (Fig. 3.5.3): per bin the
    mean velocity, the median friction and its standard error (1.2533·1.4826·MAD/√n, the median's
    error for normal scatter). A bin with fewer than ``min_count`` samples is merged with its faster
    neighbours until they hold that many, up to ``max_merge`` wide (the slow bins, which a
    breakaway crosses in a few milliseconds, then still count); a sparser run is left out."""
    edges = velocity_bin_edges() if edges is None else np.asarray(edges, dtype=float)
    out_v, out_f, out_n, out_e = [], [], [], []
    for sign in (-1.0, 1.0):
        speed = sign * v
        index = np.digitize(speed, edges)
        first = 1  # the first bin of a run of neighbours merged until they hold min_count samples
        for k in range(1, edges.size):
            if edges[k] - edges[first - 1] > max_merge + 1e-12:
                first = k  # too wide to be one point of the map: drop the sparse run
            sel = (index >= first) & (index <= k) & (speed > edges[0])
            n = int(np.count_nonzero(sel))
            if n < max(min_count, 2):
                continue
            first = k + 1
            f = force[sel]
            median = float(np.median(f))
            mad = float(np.median(np.abs(f - median)))
            out_v.append(float(np.mean(v[sel])))
            out_f.append(median)
            out_n.append(n)
            out_e.append(1.2533 * 1.4826 * mad / math.sqrt(n))
    kinds = ["bin"] * len(out_v)
    if breakaway is not None:
        bv, bf = (np.asarray(x, dtype=float) for x in breakaway)
        for sign in (-1.0, 1.0):
            sel = np.sign(bv) == sign
            n = int(np.count_nonzero(sel))
            if n < min_events:
                continue
            median = float(np.median(bf[sel]))
            mad = float(np.median(np.abs(bf[sel] - median)))
            out_v.append(float(np.mean(bv[sel])))
            out_f.append(median)
            out_n.append(n)
            out_e.append(1.2533 * 1.4826 * mad / math.sqrt(n))
            kinds.append("breakaway")
    order = np.argsort(out_v)
    return FrictionMap(np.asarray(out_v)[order], np.asarray(out_f)[order], np.asarray(out_n, dtype=int)[order], np.asarray(out_e)[order],
                       [kinds[i] for i in order])


def stribeck(params: Sequence[float], v: ArrayLike) -> np.ndarray:
    """The sliding branch of 3.5.1, [Fc + (Fs − Fc)·exp(−(v/vs)²)]·sgn(v) + Fv·v, with the
    parameters as one vector (Fc, Fs, Fv, vs): :func:`pneumo_cli.physics.stribeck_friction_array`."""
    fc, fs, fv, vs = params
    return stribeck_friction_array(v, fc, fs, fv, vs)


def _weights(fmap: FrictionMap) -> np.ndarray:
    """1/σ per bin, σ the bin's standard error floored at a tenth of the median error (and at
    1 mN), so that one bin of nearly identical samples does not dominate the fit."""
    error = np.asarray(fmap.error, dtype=float)
    if not np.all(np.isfinite(error)):
        return np.ones(fmap.v.size)
    floor = max(0.1 * float(np.median(error)), 1e-3)
    return 1.0 / np.maximum(error, floor)


def _speed_bounds(fmap: FrictionMap) -> tuple[float, float]:
    speed = np.abs(fmap.v)
    return max(0.5 * float(speed.min()), 1e-4), 2.0 * float(speed.max())


def _linear_fit(fmap: FrictionMap, vs: float, w: np.ndarray) -> tuple[np.ndarray, float]:
    """For a fixed vs, 3.5.1 is linear in (Fc, Fs − Fc, Fv): a non-negative weighted solve."""
    from scipy.optimize import nnls

    design = np.column_stack(stribeck_regressors(fmap.v, vs)) * w[:, None]
    x, norm = nnls(design, fmap.force * w)
    return x, norm


def initial_guess(fmap: FrictionMap, w: np.ndarray | None = None) -> tuple[float, float, float, float]:
    """The starting point: the best of a log-spaced grid of Stribeck velocities over the measured
    speeds, each with its best non-negative (Fc, Fs − Fc, Fv) by linear least squares. Returns
    (Fc, Fs, Fv, vs). (The thesis read its start off the averaged map by eye: Fc = 3.5 N,
    Fs = 5.6 N, Fv = 6 N·s/m, vs = 0.1 m/s from Fig. 3.5.3.)"""
    w = _weights(fmap) if w is None else w
    lo, hi = _speed_bounds(fmap)
    best_norm, best_x, best_vs = math.inf, np.zeros(3), lo
    for vs in np.geomspace(lo, hi, 60):
        x, norm = _linear_fit(fmap, float(vs), w)
        if norm < best_norm:
            best_norm, best_x, best_vs = norm, x, float(vs)
    fc, dfs, fv = best_x
    return float(fc), float(fc + dfs), float(fv), best_vs


@dataclass
class FrictionIdentification:
    coulomb: float
    static: float
    viscous: float
    stribeck_velocity: float
    rmse: float                    # over the bins, N
    initial: tuple[float, float, float, float]
    map: FrictionMap
    n_samples: int
    sources: list[str]
    success: bool = True
    message: str = ""
    errors: tuple[float, float, float, float] = (math.nan,) * 4   # standard errors of Fc, Fs, Fv, vs
    problems: list[str] = field(default_factory=list)             # why the result is degenerate
    cutoff_Hz: float = math.nan

    def as_tuple(self) -> tuple[float, float, float, float]:
        return self.coulomb, self.static, self.viscous, self.stribeck_velocity

    @property
    def degenerate(self) -> bool:
        return bool(self.problems)


def fit_stribeck(fmap: FrictionMap, initial: Sequence[float] | None = None) -> tuple[Stribeck, float, Any, Stribeck]:
    """Bounded nonlinear least squares (``scipy.optimize.least_squares``, the ``lsqnonlin`` of 3.5)
    of the sliding branch of 3.5.1 on the binned map, both signs jointly, each bin weighted by its
    standard error. Parametrised with Fs = Fc + ΔF, ΔF ≥ 0. Returns (params, rmse, result, errors)
    with ``errors`` the standard errors of (Fc, Fs, Fv, vs) from the covariance."""
    from scipy.optimize import least_squares

    if fmap.v.size < 5:
        raise PneumoError(f"friction fit: {fmap.v.size} velocity bins with data; expected at least 5 (the model has 4 parameters)")
    w = _weights(fmap)
    fc0, fs0, fv0, vs0 = initial if initial is not None else initial_guess(fmap, w)
    lo, hi = _speed_bounds(fmap)
    x0 = np.array([max(fc0, 0.0), max(fs0 - fc0, 0.0), max(fv0, 0.0), min(max(vs0, lo), hi)])
    scale = np.array([max(abs(fc0), 1.0), max(abs(fs0 - fc0), 0.1), max(abs(fv0), 1.0), max(vs0, 1e-3)])

    def residual(x: np.ndarray) -> np.ndarray:
        fc, dfs, fv, vs = x
        return (stribeck((fc, fc + dfs, fv, vs), fmap.v) - fmap.force) * w

    result = least_squares(residual, x0, bounds=([0.0, 0.0, 0.0, lo], [np.inf, np.inf, np.inf, hi]), x_scale=scale)
    fc, dfs, fv, vs = (float(x) for x in result.x)
    params = (fc, fc + dfs, fv, vs)
    unweighted = stribeck(params, fmap.v) - fmap.force
    rmse = float(np.sqrt(np.mean(unweighted**2)))
    dof = max(fmap.v.size - 4, 1)
    s2 = float(np.sum(result.fun**2)) / dof
    errors: Stribeck
    try:
        jac = result.jac
        cov = np.linalg.pinv(jac.T @ jac) * s2
        var = np.diag(cov)
        var_fs = cov[0, 0] + cov[1, 1] + 2 * cov[0, 1]
        sd = [float(math.sqrt(max(x, 0.0))) for x in (var[0], var_fs, var[2], var[3])]
        errors = (sd[0], sd[1], sd[2], sd[3])
        dfs_error = float(math.sqrt(max(cov[1, 1], 0.0)))
    except np.linalg.LinAlgError:
        errors, dfs_error = (math.inf,) * 4, math.inf
    result.dfs_error = dfs_error
    result.bounds_vs = (lo, hi)
    return params, rmse, result, errors


VS_UNCERTAINTY = 0.25  # a standard error of vs above this fraction of vs makes the result degenerate


def _problems(params: Stribeck, errors: Stribeck, result: Any, fmap: FrictionMap) -> list[str]:
    fc, fs, fv, vs = params
    lo, hi = result.bounds_vs
    out = []
    if vs <= lo * 1.001:
        out.append(f"vs = {format_number(vs, 3)} m/s is at its lower bound (half the slowest binned speed): the data do not resolve it")
    if vs >= hi * 0.999:
        out.append(f"vs = {format_number(vs, 3)} m/s is at its upper bound (twice the fastest binned speed): the data do not resolve it")
    if not fs - fc > 2.0 * result.dfs_error:
        out.append(f"Fs − Fc = {format_number(fs - fc, 3)} ± {format_number(result.dfs_error, 2)} N: no Stribeck hump measured, the fit collapsed to a Coulomb + viscous line")
    if errors[3] > VS_UNCERTAINTY * vs and not (vs <= lo * 1.001 or vs >= hi * 0.999):
        out.append(f"vs = {format_number(vs, 3)} ± {format_number(errors[3], 2)} m/s: the data do not pin it down (more sliding below vs would: constant-velocity runs)")
    if not np.any(np.abs(fmap.v) < vs):
        out.append(f"no velocity bin slower than vs = {format_number(vs, 3)} m/s: Fs is an extrapolation")
    if not result.success:
        out.append(f"the fit did not converge: {result.message}")
    return out


@dataclass(frozen=True)
class FrictionRequest:
    """What :func:`identify_friction` identifies from what: recordings where the piston slides and
    the choices of the method (the module notes)."""

    recordings: Sequence[dict | Recording | str | Path]  # dicts of columns, Recordings, run folders or CSV paths
    system: SystemSpec = None                             # for reading paths, and the constants' default
    constants: PlantConstants | None = None               # geometry and mass; default: system's, or the first run's profile
    sampling: FrictionSampling = field(default_factory=FrictionSampling)
    edges: np.ndarray | None = None                       # velocity bin edges; default velocity_bin_edges()
    min_count: int = 20
    signals: str = "auto"
    skip_bad_rows: bool = False

    @property
    def cutoff_Hz(self) -> float:
        return self.sampling.cutoff_Hz

    def at_cutoff(self, cutoff_Hz: float) -> "FrictionRequest":
        """The same request with another cut-off (the CLI's sensitivity check)."""
        return replace(self, sampling=replace(self.sampling, cutoff_Hz=cutoff_Hz))


def identify_friction(request: FrictionRequest) -> FrictionIdentification:
    """Stribeck friction parameters Fc, Fs, Fv, vs (3.5.1) from recordings where the piston slides:
    open-loop runs (3.5) and closed-loop constant-velocity runs (6.3(1)) alike. Friction samples by
    3.5.3 (:func:`friction_samples`), binned (:func:`bin_friction`), fitted from a grid start
    (:func:`initial_guess`, :func:`fit_stribeck`); see the module notes for each choice.

    ``request.recordings``: dicts of columns, :class:`Recording` objects, run folders or CSV paths.
    ``request.constants``: the plant's geometry and mass (default: from ``system``, or the first run's profile).
    """
    logs, system, constants = request.recordings, request.system, request.constants
    if not logs:
        raise PneumoError("friction identification: no recordings given; expected open-loop runs (3.5)")
    recordings: list[dict | Recording] = []
    sources: list[str] = []
    for item in logs:
        if isinstance(item, (str, Path)):
            rec = load_recording(item, system, request.signals, request.skip_bad_rows)
            recordings.append(rec)
            sources.append(rec.source)
        else:
            recordings.append(item)
            sources.append(getattr(item, "source", "recording"))
    if constants is None:
        first = next((r.system for r in recordings if isinstance(r, Recording) and r.system is not None), None)
        constants = PlantConstants(resolve_system(system if system is not None else first))
    vs_, fs_, bv_, bf_ = [], [], [], []
    for recording, src in zip(recordings, sources):
        s = friction_samples(recording, constants, request.sampling, source=src)
        vs_.append(s.v)
        fs_.append(s.force)
        bv_.append(s.breakaway_v)
        bf_.append(s.breakaway_force)
    v = np.concatenate(vs_)
    force = np.concatenate(fs_)
    fmap = bin_friction(v, force, request.edges, request.min_count, (np.concatenate(bv_), np.concatenate(bf_)))
    if fmap.v.size < 5:
        raise PneumoError(
            f"{_sources(sources)}: {v.size} sliding samples in {fmap.v.size} velocity bins; expected runs where the piston "
            f"slides in mid-stroke at a range of speeds (at least 5 bins of {request.min_count} samples)"
        )
    initial = initial_guess(fmap)
    params, rmse, result, errors = fit_stribeck(fmap, initial)
    problems = _problems(params, errors, result, fmap)
    fc, fs, fv, vs = params
    return FrictionIdentification(fc, fs, fv, vs, rmse, initial, fmap, int(v.size), sources, bool(result.success), str(result.message),
                                  errors, problems, request.cutoff_Hz)


def _sources(sources: Sequence[str]) -> str:
    return sources[0] if len(sources) == 1 else f"{sources[0]} (and {len(sources) - 1} more)"


def plot_friction(result: FrictionIdentification, path: str | Path, overwrite: bool = True) -> Path:
    """The averaged velocity-friction map and the fitted model, as Fig. 3.5.3 (bins with their
    standard errors, breakaway points marked)."""
    from pneumo_cli.plots import _pyplot, save_figure

    plt = _pyplot()
    path = Path(path)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    fmap = result.map
    kind = np.array(fmap.kind)
    bins = kind == "bin"
    ax.errorbar(fmap.v[bins], fmap.force[bins], yerr=fmap.error[bins], fmt="o", ms=3, color="C0", label="binned map (median)")
    if (~bins).any():
        ax.plot(fmap.v[~bins], fmap.force[~bins], "s", color="C2", label="breakaways")
    speed = max(float(np.max(np.abs(fmap.v))), 1e-3)
    v = np.concatenate([np.linspace(-speed, -1e-5, 200), np.linspace(1e-5, speed, 200)])
    fc, fs, fv, vs = result.as_tuple()
    ax.plot(v, stribeck(result.as_tuple(), v), color="C3",
            label=f"fit: Fc {format_number(fc, 3)} N, Fs {format_number(fs, 3)} N, Fv {format_number(fv, 3)} N·s/m, vs {format_number(vs, 3)} m/s")
    ax.set_xlabel("velocity [m/s]")
    ax.set_ylabel("friction [N]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, overwrite=overwrite)
