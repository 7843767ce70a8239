"""Friction (thesis 3.5): the velocity-friction map from the force balance 3.5.3 and its Stribeck fit (3.5.1)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants
from pneumo_cli.identify.recordings import Recording, load_recording, resolve_system, sample_rate, zero_phase




@dataclass
class FrictionSamples:
    v: np.ndarray        # velocity estimate, m/s
    force: np.ndarray    # friction estimate of 3.5.3, N
    a: np.ndarray        # acceleration estimate, m/s²


def friction_samples(
    log: dict | Recording,
    constants: PlantConstants,
    cutoff_Hz: float = 40.0,
    order: int = 4,
    stop_margin_m: float = 0.2e-3,
    min_speed: float = 1e-3,
    stop_guard_s: float | None = None,
    stick_guard_s: float | None = None,
    source: str = "recording",
) -> FrictionSamples:
    """Friction from the force balance 3.5.3, ``F_f = P_a·A_a − P_b·A_b − P0·A_rod − F_l − M·â``,
    on zero-phase-filtered position and pressures (the same filter on each, so the balance holds
    for the filtered signals too), velocity and acceleration by central differences.

    Left out: samples within ``stop_margin_m`` of an end stop and within ``stop_guard_s`` of one
    (default three periods of the cut-off: the filter spreads an impact's force over about that),
    samples slower than ``min_speed`` (stuck: 3.5.1's other branches) and within
    ``stick_guard_s`` of one (default one and a half periods: a piston that stops and sticks
    changes its acceleration at once, which the filter spreads too), and the first and last ``stop_guard_s`` of
    the record (the filter's ends).
    """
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
    yf = zero_phase(y, cutoff_Hz, rate, order)
    paf = zero_phase(np.asarray(cols["pa"], dtype=float), cutoff_Hz, rate, order)
    pbf = zero_phase(np.asarray(cols["pb"], dtype=float), cutoff_Hz, rate, order)
    v = np.gradient(yf, dt)
    a = np.gradient(v, dt)
    c = constants
    force = paf * c.area_a - pbf * c.area_b - c.atmosphere * c.area_rod - c.load_force - c.mass * a  # 3.5.3
    stop_guard = 3.0 / cutoff_Hz if stop_guard_s is None else stop_guard_s
    stick_guard = 1.5 / cutoff_Hz if stick_guard_s is None else stick_guard_s
    at_stop = (yf <= stop_margin_m) | (yf >= c.stroke - stop_margin_m)
    stuck = np.abs(v) < min_speed
    bad = _dilate(at_stop, int(round(stop_guard * rate))) | _dilate(stuck, int(round(stick_guard * rate))) | ~np.isfinite(force)
    edge = int(round(stop_guard * rate))
    if edge > 0:
        bad[:edge] = True
        bad[-edge:] = True
    keep = ~bad
    return FrictionSamples(v[keep], force[keep], a[keep])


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
    force: np.ndarray   # bin mean friction, N
    count: np.ndarray


def bin_friction(v: np.ndarray, force: np.ndarray, edges: np.ndarray | None = None, min_count: int = 5) -> FrictionMap:
    """Average the velocity-friction map over velocity bins, each sign separately (Fig. 3.5.3)."""
    edges = velocity_bin_edges() if edges is None else np.asarray(edges, dtype=float)
    out_v, out_f, out_n = [], [], []
    for sign in (-1.0, 1.0):
        speed = sign * v
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (speed > lo) & (speed <= hi)
            n = int(np.count_nonzero(sel))
            if n >= min_count:
                out_v.append(float(np.mean(v[sel])))
                out_f.append(float(np.mean(force[sel])))
                out_n.append(n)
    order = np.argsort(out_v)
    return FrictionMap(np.asarray(out_v)[order], np.asarray(out_f)[order], np.asarray(out_n, dtype=int)[order])


def stribeck(params: Sequence[float], v):
    """The sliding branch of 3.5.1: [Fc + (Fs − Fc)·exp(−(v/vs)²)]·sgn(v) + Fv·v."""
    fc, fs, fv, vs = params
    v = np.asarray(v, dtype=float)
    return (fc + (fs - fc) * np.exp(-((v / vs) ** 2))) * np.sign(v) + fv * v


def initial_guess(fmap: FrictionMap, fine_below: float = 0.01) -> tuple[float, float, float, float]:
    """The starting point the thesis reads off the averaged map (3.5: Fc = 3.5 N, Fs = 5.6 N,
    Fv = 6 N·s/m, vs = 0.1 m/s from Fig. 3.5.3), as a rule on the odd-folded map |v| → sgn(v)·F:

    * Fv and Fc: a straight line through the upper third of the speeds (slope, intercept);
    * Fs: the mean friction of the low-speed bins (below ``fine_below``), at least Fc;
    * vs: the speed where the friction above the line has fallen to 1/e of Fs − Fc.
    """
    speed = np.abs(fmap.v)
    folded = np.sign(fmap.v) * fmap.force
    order = np.argsort(speed)
    speed, folded = speed[order], folded[order]
    top = speed >= speed.max() * 2.0 / 3.0
    if np.count_nonzero(top) >= 2 and np.ptp(speed[top]) > 0:
        fv, fc = np.polyfit(speed[top], folded[top], 1)
    else:
        fv, fc = 0.0, float(np.min(folded))
    fv = max(float(fv), 0.0)
    fc = float(np.clip(fc, 0.0, np.max(folded)))
    low = speed < fine_below
    fs = float(np.mean(folded[low])) if np.any(low) else float(folded[0])
    fs = max(fs, fc)
    excess = folded - (fc + fv * speed)
    target = (fs - fc) / math.e
    below = np.nonzero(excess <= target)[0]
    vs = float(speed[below[0]]) if below.size and fs > fc else float(np.median(speed))
    vs = max(vs, 1e-3)
    return fc, fs, fv, vs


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

    def as_tuple(self) -> tuple[float, float, float, float]:
        return self.coulomb, self.static, self.viscous, self.stribeck_velocity


def fit_stribeck(fmap: FrictionMap, initial: Sequence[float] | None = None):
    """Nonlinear least squares (``scipy.optimize.least_squares``, the ``lsqnonlin`` of 3.5) of the
    sliding branch of 3.5.1 on the binned map, both signs jointly. Parametrised with
    Fs = Fc + ΔF, ΔF ≥ 0, so the result always satisfies Fs ≥ Fc. Returns (params, rmse, result)."""
    from scipy.optimize import least_squares

    if fmap.v.size < 5:
        raise PneumoError(f"friction fit: {fmap.v.size} velocity bins with data; expected at least 5 (the model has 4 parameters)")
    fc0, fs0, fv0, vs0 = initial if initial is not None else initial_guess(fmap)
    x0 = np.array([max(fc0, 0.0), max(fs0 - fc0, 0.0), max(fv0, 0.0), max(vs0, 1e-3)])
    scale = np.array([max(abs(fc0), 1.0), max(abs(fs0 - fc0), 0.1), max(abs(fv0), 1.0), max(vs0, 1e-2)])

    def residual(x):
        fc, dfs, fv, vs = x
        return stribeck((fc, fc + dfs, fv, vs), fmap.v) - fmap.force

    result = least_squares(residual, x0, bounds=([0.0, 0.0, 0.0, 1e-4], [np.inf, np.inf, np.inf, 10.0]), x_scale=scale)
    fc, dfs, fv, vs = (float(x) for x in result.x)
    rmse = float(np.sqrt(np.mean(result.fun**2)))
    return (fc, fc + dfs, fv, vs), rmse, result


def identify_friction(
    logs: Sequence[dict | Recording | str | Path],
    constants: PlantConstants | None = None,
    cutoff_Hz: float = 40.0,
    order: int = 4,
    stop_margin_m: float = 0.2e-3,
    min_speed: float = 1e-3,
    stop_guard_s: float | None = None,
    stick_guard_s: float | None = None,
    edges: np.ndarray | None = None,
    min_count: int = 5,
    system=None,
    signals: str = "auto",
) -> FrictionIdentification:
    """Stribeck friction parameters Fc, Fs, Fv, vs (3.5.1) from open-loop recordings (3.5):
    friction samples by 3.5.3 (:func:`friction_samples`), averaged in velocity bins
    (:func:`bin_friction`), then fitted from the thesis's initial-guess rule (:func:`initial_guess`).

    ``logs``: recordings (dicts of columns or :class:`Recording`) or run folders / CSV paths.
    ``constants``: the plant's geometry and mass (default: from ``system``, or the first run's profile).
    """
    if not logs:
        raise PneumoError("friction identification: no recordings given; expected open-loop runs (3.5)")
    recordings, sources = [], []
    for item in logs:
        if isinstance(item, (str, Path)):
            rec = load_recording(item, system, signals)
            recordings.append(rec)
            sources.append(rec.source)
        else:
            recordings.append(item)
            sources.append(getattr(item, "source", "recording"))
    if constants is None:
        first = next((r.system for r in recordings if isinstance(r, Recording) and r.system is not None), None)
        constants = PlantConstants(resolve_system(system if system is not None else first))
    vs_, fs_ = [], []
    for rec, src in zip(recordings, sources):
        s = friction_samples(rec, constants, cutoff_Hz, order, stop_margin_m, min_speed, stop_guard_s, stick_guard_s, source=src)
        vs_.append(s.v)
        fs_.append(s.force)
    v = np.concatenate(vs_)
    force = np.concatenate(fs_)
    fmap = bin_friction(v, force, edges, min_count)
    if fmap.v.size < 5:
        raise PneumoError(
            f"{', '.join(sources)}: {v.size} sliding samples in {fmap.v.size} velocity bins; expected runs where the piston "
            f"slides in mid-stroke at a range of speeds (at least 5 bins of {min_count} samples)"
        )
    initial = initial_guess(fmap)
    params, rmse, result = fit_stribeck(fmap, initial)
    return FrictionIdentification(*params, rmse, initial, fmap, int(v.size), sources, bool(result.success), str(result.message))
