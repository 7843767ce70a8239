"""Valve mass flow (thesis 3.4.1) and its bipolynomial surface (3.4.9)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants
from pneumo_cli.identify.recordings import Recording, load_recording, resolve_system, sample_rate, zero_phase



CHAMBER_OF_VALVE = {1: "a", 2: "a", 3: "b", 4: "b"}
CHARGING = {1: True, 2: False, 3: True, 4: False}
PARTNER = {1: 2, 2: 1, 3: 4, 4: 3}


@dataclass
class FlowSamples:
    """Mass flow measured through one valve: voltage (V), chamber pressure (Pa, absolute),
    flow (kg/s, ≥ 0 when the valve passes air the way it should), time (s), segment number."""

    u: np.ndarray
    p: np.ndarray
    flow: np.ndarray
    t: np.ndarray
    segment: np.ndarray

    @classmethod
    def empty(cls) -> "FlowSamples":
        z = np.zeros(0)
        return cls(z, z, z, z, np.zeros(0, dtype=int))

    @classmethod
    def concat(cls, parts: Iterable["FlowSamples"]) -> "FlowSamples":
        parts = list(parts)
        if not parts:
            return cls.empty()
        seg, offset = [], 0
        for part in parts:
            seg.append(part.segment + offset)
            offset += int(part.segment.max()) + 1 if part.segment.size else 0
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("u", "p", "flow", "t")), np.concatenate(seg))


def _segments(mask: np.ndarray, u: np.ndarray, tolerance: float = 1e-3) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` holds and ``u`` stays constant."""
    out = []
    n = mask.size
    k = 0
    while k < n:
        if not mask[k]:
            k += 1
            continue
        start = k
        while k + 1 < n and mask[k + 1] and abs(u[k + 1] - u[start]) <= tolerance:
            k += 1
        out.append((start, k + 1))
        k += 1
    return out


def measure_valve_flow(
    log: dict | Recording,
    constants: PlantConstants,
    chamber: str | None = None,
    valve_index: int = 1,
    cutoff_Hz: float = 40.0,
    order: int = 6,
    dead_zone_V: float = 1.6,
    position: float | None = None,
    min_samples: int = 20,
    max_motion_m: float = 0.5e-3,
    source: str = "recording",
) -> FlowSamples:
    """Mass flow of one valve from the chamber pressure at a fixed piston, eq. 3.4.2:
    ``ṁ = V / (K·R·T) · dP/dt`` with V the chamber volume at the held position (A_a·L + V_a0 at
    the extended stop), dP/dt the central difference of the zero-phase low-passed pressure.

    ``log`` holds columns ``t``, ``pa`` or ``pb`` (Pa, absolute), ``u<valve_index>`` (V) and
    optionally ``y`` (m) and the partner valve's voltage. Each stretch where the valve is open
    (``u > dead_zone_V``) at a constant voltage and the chamber's other valve is closed is one
    segment, filtered on its own. An exhaust valve's flow is ``−V/(KRT)·dP/dt``.
    """
    if valve_index not in CHAMBER_OF_VALVE:
        raise PneumoError(f"valve: {valve_index!r}; expected 1, 2, 3 or 4")
    own = CHAMBER_OF_VALVE[valve_index]
    chamber = (chamber or own).lower()
    if chamber not in ("a", "b"):
        raise PneumoError(f"chamber: {chamber!r}; expected a or b")
    if chamber != own:
        raise PneumoError(f"chamber {chamber.upper()}: valve {valve_index} is on chamber {own.upper()}")
    if isinstance(log, Recording):
        source = log.source
        cols = {"t": log.t, "y": log.y, "pa": log.pa, "pb": log.pb, **{f"u{i}": v for i, v in log.u.items()}}
    else:
        cols = log
    p_name, u_name, other_name = f"p{chamber}", f"u{valve_index}", f"u{PARTNER[valve_index]}"
    for name in ("t", p_name, u_name):
        if cols.get(name) is None:
            raise PneumoError(f"{source}: no column {name!r}; expected t, {p_name} and {u_name} for a valve {valve_index} experiment")
    t = np.asarray(cols["t"], dtype=float)
    p = np.asarray(cols[p_name], dtype=float)
    u = np.asarray(cols[u_name], dtype=float)
    other = cols.get(other_name)
    y = cols.get("y")
    rate = sample_rate(t, source)
    dt = 1.0 / rate
    mask = u > dead_zone_V
    if other is not None:
        mask &= np.asarray(other, dtype=float) <= dead_zone_V
    mask &= np.isfinite(p)
    parts = []
    for start, stop in _segments(mask, u):
        if stop - start < min_samples:
            continue
        seg_p = p[start:stop]
        if y is not None:
            # Drift between the first and the last fifth, by medians: a raw LVDT signal carries
            # its carrier ripple (3.2.3), which a range (max - min) would count as motion.
            seg_y = np.asarray(y[start:stop], dtype=float)
            fifth = max(1, seg_y.size // 5)
            ends = np.array([np.median(seg_y[:fifth]), np.median(seg_y[-fifth:]), np.median(seg_y)])
            motion = float(np.ptp(ends))
            if motion > max_motion_m:
                raise PneumoError(
                    f"{source}: the piston moved {motion * 1e3:.3f} mm while valve {valve_index} was at {u[start]:.3g} V "
                    f"(t = {t[start]:.3f}–{t[stop - 1]:.3f} s); expected it held at an end stop (3.4.1)"
                )
            held = float(np.median(seg_y)) if position is None else position
        else:
            held = position if position is not None else (constants.stroke if chamber == "a" else 0.0)
        volume = constants.volume_a(held) if chamber == "a" else constants.volume_b(held)
        smooth = zero_phase(seg_p, cutoff_Hz, rate, order)
        dp = np.gradient(smooth, dt)  # central differences inside, second order at the ends
        flow = volume / constants.krt * dp  # 3.4.2
        if not CHARGING[valve_index]:
            flow = -flow
        n = stop - start
        parts.append(FlowSamples(np.full(n, float(np.median(u[start:stop]))), smooth, flow, t[start:stop], np.zeros(n, dtype=int)))
    if not parts:
        raise PneumoError(
            f"{source}: valve {valve_index} is never open (above {dead_zone_V:g} V for {min_samples} samples) with valve "
            f"{PARTNER[valve_index]} closed; expected a valve {valve_index} step experiment (3.4.1)"
        )
    return FlowSamples.concat(parts)


def flow_mesh(
    samples: FlowSamples, pressure_step: float = 10e3, min_flow: float = 0.0,
    p_min: float = -math.inf, p_max: float = math.inf,
) -> FlowSamples:
    """Down-sample each segment at fixed pressure points, ``pressure_step`` apart, by linear
    interpolation (3.4.2.2), keeping only samples with flow above ``min_flow`` and pressures in
    [``p_min``, ``p_max``]."""
    parts = []
    for seg in np.unique(samples.segment):
        sel = (samples.segment == seg) & (samples.flow > min_flow) & (samples.p >= p_min) & (samples.p <= p_max)
        if np.count_nonzero(sel) < 2:
            continue
        p, f = samples.p[sel], samples.flow[sel]
        order = np.argsort(p, kind="stable")
        p, f = p[order], f[order]
        lo = math.ceil(p[0] / pressure_step) * pressure_step
        grid = np.arange(lo, p[-1] + 1e-9 * pressure_step, pressure_step)
        if grid.size == 0:
            continue
        flow = np.interp(grid, p, f)
        u = np.full(grid.size, float(samples.u[sel][0]))
        parts.append(FlowSamples(u, grid, flow, np.full(grid.size, np.nan), np.full(grid.size, int(seg))))
    return FlowSamples.concat(parts)


def _power_basis(x: np.ndarray, center: float, scale: float) -> np.ndarray:
    z = (x - center) / scale
    return np.column_stack([np.ones_like(z), z, z * z])


def fit_bipolynomial(u: Sequence[float], p: Sequence[float], flow: Sequence[float]) -> tuple[list[float], float]:
    """The nine coefficients ``[a, b, c, d, e, f, g, h, i]`` of eq. 3.4.9 (u in V, P in Pa, flow
    in kg/s) by linear least squares, and the RMSE of the fit (eq. 3.4.10, kg/s).

    For conditioning the fit is made in centred, scaled variables (u', P' of order one), then
    expanded back exactly into the powers of u and P the profile uses.
    """
    u = np.asarray(u, dtype=float).ravel()
    p = np.asarray(p, dtype=float).ravel()
    m = np.asarray(flow, dtype=float).ravel()
    if not (u.size == p.size == m.size):
        raise PneumoError(f"bipolynomial fit: {u.size} voltages, {p.size} pressures, {m.size} flows; expected equal numbers")
    if u.size < 9:
        raise PneumoError(f"bipolynomial fit: {u.size} samples; expected at least 9 for the 9 coefficients of 3.4.9")
    if np.unique(np.round(u, 6)).size < 3 or np.unique(np.round(p, 0)).size < 3:
        raise PneumoError("bipolynomial fit: expected at least 3 different voltages and 3 different pressures (a second-order surface in both)")
    cu, su = float(np.mean(u)), float(np.ptp(u)) / 2 or 1.0
    cp, sp = float(np.mean(p)), float(np.ptp(p)) / 2 or 1.0
    bu, bp = _power_basis(u, cu, su), _power_basis(p, cp, sp)
    # Column j*3+k is u'^j P'^k: the same order as [a..i] (a = u⁰P⁰, b = u⁰P¹, ..., i = u²P²).
    design = np.column_stack([bu[:, j] * bp[:, k] for j in range(3) for k in range(3)])
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0] = 1.0
    scaled, *_ = np.linalg.lstsq(design / norms, m, rcond=None)
    c = (scaled / norms).reshape(3, 3)
    # (x - c)^j / s^j = Σ_a binom(j, a) x^a (-c)^(j-a) / s^j
    def expansion(center, scale):
        t = np.zeros((3, 3))
        for j in range(3):
            for a in range(j + 1):
                t[j, a] = math.comb(j, a) * (-center) ** (j - a) / scale**j
        return t

    tu, tp = expansion(cu, su), expansion(cp, sp)
    raw = tu.T @ c @ tp  # raw[a, b] = Σ_jk tu[j, a] c[j, k] tp[k, b]
    coefficients = [float(x) for x in raw.ravel()]
    residual = m - bipolynomial(coefficients, u, p)
    return coefficients, float(np.sqrt(np.mean(residual**2)))


def bipolynomial(coefficients: Sequence[float], u, p):
    """Eq. 3.4.9 as it stands (no dead zone, no clipping): numpy-vectorised."""
    a, b, c, d, e, f, g, h, i = coefficients
    u = np.asarray(u, dtype=float)
    p = np.asarray(p, dtype=float)
    return (a + (b + c * p) * p) + (d + (e + f * p) * p) * u + (g + (h + i * p) * p) * u * u


@dataclass
class ValveIdentification:
    valve: int
    coefficients: list[float]
    rmse: float                 # eq. 3.4.10 over the mesh, kg/s
    max_flow: float             # the largest measured (mesh) flow, kg/s (Table 3.4.2, "measurement")
    fit_max_flow: float         # the fit's largest value over the measured mesh, kg/s (Table 3.4.2)
    voltages: list[float]
    pressure_range: tuple[float, float]
    mesh: FlowSamples
    samples: FlowSamples
    sources: list[str]


def identify_valve(
    run_folders: Sequence[str | Path],
    system=None,
    valve: int = 1,
    cutoff_Hz: float = 40.0,
    order: int = 6,
    pressure_step: float = 10e3,
    min_flow_fraction: float = 0.02,
    limit_margin: float = 10e3,
    signals: str = "auto",
) -> ValveIdentification:
    """Identify one valve's bipolynomial flow surface (3.4.1–3.4.2) from a valve experiment: a set
    of runs, one per voltage (steps (1)–(5) of 3.4.1), each holding the piston at an end stop.

    ``system`` (a SystemProfile, a profile name or path; default: the first run's own profile,
    else 3sd-t) gives the chamber geometry, the gas constants and the valve's dead zone.

    The mesh leaves out pressures within ``limit_margin`` of the pressure the valve drives the
    chamber towards (Ps for a charging valve, P0 for an exhaust valve): there the flow collapses
    to zero (DESIGN: no charging at P ≥ Ps, no exhausting at P ≤ P0), which a second-order surface
    cannot follow, and the zero-phase filter spreads that collapse over the last few kPa.

    On experiments simulated with the shipped 3sd-t profile, valve 1 comes back to 0.1 % of its
    largest flow. Valves 2–4 come back to 9–14 %: their physical model is flat where it reaches
    the max_flow cap of Table 3.4.2 (valve 3 below 0.44 MPa, valves 2 and 4 near Ps) and zero on
    the falling branch, a clipped surface no second-order bipolynomial follows.
    """
    if valve not in CHAMBER_OF_VALVE:
        raise PneumoError(f"--valve: {valve!r}; expected 1, 2, 3 or 4")
    folders = [Path(f) for f in run_folders]
    if not folders:
        raise PneumoError("valve identification: no runs given; expected one run folder per voltage (3.4.1)")
    system = resolve_system(system, folders[0])
    constants = PlantConstants(system)
    dead_zone = system.valves.as_list[valve - 1].dead_zone_V
    parts, sources = [], []
    for folder in folders:
        rec = load_recording(folder, system, signals)
        parts.append(measure_valve_flow(rec, constants, None, valve, cutoff_Hz, order, dead_zone))
        sources.append(rec.source)
    samples = FlowSamples.concat(parts)
    top = float(np.max(samples.flow)) if samples.flow.size else 0.0
    if not top > 0:
        raise PneumoError(f"{sources[0]}: no positive flow through valve {valve}; expected the chamber pressure to {'rise' if CHARGING[valve] else 'fall'}")
    if CHARGING[valve]:
        p_min, p_max = -math.inf, constants.supply - limit_margin
    else:
        p_min, p_max = constants.atmosphere + limit_margin, math.inf
    mesh = flow_mesh(samples, pressure_step, min_flow_fraction * top, p_min, p_max)
    try:
        coefficients, rmse = fit_bipolynomial(mesh.u, mesh.p, mesh.flow)
    except PneumoError as exc:
        raise PneumoError(f"{', '.join(sources)}: {exc}") from None
    fitted = bipolynomial(coefficients, mesh.u, mesh.p)
    return ValveIdentification(
        valve, coefficients, rmse, float(np.max(mesh.flow)), float(np.max(fitted)),
        sorted(set(float(x) for x in np.round(mesh.u, 4))),
        (float(np.min(mesh.p)), float(np.max(mesh.p))), mesh, samples, sources,
    )
