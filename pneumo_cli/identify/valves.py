"""Valve mass flow (thesis 3.4.1) and its bipolynomial surface (3.4.9)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants, bipolynomial
from pneumo_cli.interfaces import ValveModel
from pneumo_cli.profiles.schema import GasProfile, ValveProfile
from pneumo_cli.units import format_number
from pneumo_cli.identify.recordings import Recording, SystemSpec, load_recording, resolve_system, sample_rate, zero_phase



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
    notes: list[str] = field(default_factory=list)  # segments left out, and why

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
        def joined(name: str) -> np.ndarray:
            return np.concatenate([getattr(part, name) for part in parts])

        return cls(joined("u"), joined("p"), joined("flow"), joined("t"), np.concatenate(seg), [note for part in parts for note in part.notes])


def _segments(mask: np.ndarray, u: np.ndarray, tolerance: float = 0.05) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` holds and ``u`` stays constant (within ``tolerance``:
    a recorded, not commanded, voltage carries a few mV of noise; the steps of an experiment are
    a tenth of a volt apart or more)."""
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


@dataclass(frozen=True)
class FlowMeasurement:
    """How :func:`measure_valve_flow` measures one valve's flow (3.4.2) in one recording."""

    valve: int = 1                  # 1 charges A, 2 exhausts A, 3 charges B, 4 exhausts B
    cutoff_Hz: float = 25.0         # the zero-phase low-pass of the pressure (see identify_valve)
    order: int = 6
    dead_zone_V: float = 1.6        # a valve at or below this is closed
    position: float | None = None   # the held piston position, m; default: the median y, else the end stop
    min_samples: int = 20           # a shorter open stretch is no segment
    max_motion_m: float = 0.5e-3    # a segment where the piston moved more is left out


def measure_valve_flow(
    log: dict | Recording,
    constants: PlantConstants,
    measurement: FlowMeasurement | None = None,
    source: str = "recording",
) -> FlowSamples:
    """Mass flow of one valve from the chamber pressure at a fixed piston, eq. 3.4.2:
    ``ṁ = V / (K·R·T) · dP/dt`` with V the chamber volume at the held position (A_a·L + V_a0 at
    the extended stop), dP/dt the central difference of the zero-phase low-passed pressure.

    ``log`` holds columns ``t``, ``pa`` or ``pb`` (Pa, absolute), ``u<valve>`` (V) and
    optionally ``y`` (m) and the partner valve's voltage. Each stretch where the valve is open
    (``u > dead_zone_V``) at a constant voltage and the chamber's other valve is closed is one
    segment, filtered on its own. An exhaust valve's flow is ``−V/(KRT)·dP/dt``.
    """
    m = measurement or FlowMeasurement()
    valve_index, cutoff_Hz, order, dead_zone_V, position = m.valve, m.cutoff_Hz, m.order, m.dead_zone_V, m.position
    if valve_index not in CHAMBER_OF_VALVE:
        raise PneumoError(f"valve: {valve_index!r}; expected 1, 2, 3 or 4")
    chamber = CHAMBER_OF_VALVE[valve_index]
    after = -math.inf
    if isinstance(log, Recording):
        source = log.source
        cols = {"t": log.t, "y": log.y, "pa": log.pa, "pb": log.pb, **{f"u{i}": v for i, v in log.u.items()}}
        note = log.experiment or {}
        if note.get("kind") == "valve" and isinstance(note.get("step_at"), (int, float)):
            after = float(note["step_at"]) - 0.5 * (float(log.t[1] - log.t[0]) if log.t.size > 1 else 0.0)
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
    mask &= t >= after  # a procedure's preparation (drive to the stop, vent) is no measurement
    parts, moved = [], []
    for start, stop in _segments(mask, u):
        if stop - start < m.min_samples:
            continue
        seg_p = p[start:stop]
        if y is not None:
            # Drift between the first and the last fifth, by medians: a raw LVDT signal carries
            # its carrier ripple (3.2.3), which a range (max - min) would count as motion.
            seg_y = np.asarray(y[start:stop], dtype=float)
            fifth = max(1, seg_y.size // 5)
            ends = np.array([np.median(seg_y[:fifth]), np.median(seg_y[-fifth:]), np.median(seg_y)])
            motion = float(np.ptp(ends))
            if motion > m.max_motion_m:
                # Not a measurement (e.g. step (1) of 3.4.1, driving the piston to the stop, in
                # the same file): left out, and an error only if nothing else is left.
                moved.append(
                    f"the piston moved {format_number(motion * 1e3, 3, fixed=True)} mm while valve {valve_index} was at {format_number(u[start], 3)} V "
                    f"(t = {format_number(t[start], 3, fixed=True)}–{format_number(t[stop - 1], 3, fixed=True)} s)"
                )
                continue
            held = float(np.median(seg_y)) if position is None else position
        else:
            held = position if position is not None else (constants.stroke if chamber == "a" else 0.0)
        volume = constants.volume_a(held) if chamber == "a" else constants.volume_b(held)
        smooth = zero_phase(seg_p, cutoff_Hz, rate, order)
        dp = np.gradient(smooth, dt)  # central differences inside, second order at the ends
        flow = constants.held_chamber_flow(volume, dp)  # 3.4.2
        if not CHARGING[valve_index]:
            flow = -flow
        n = stop - start
        parts.append(FlowSamples(np.full(n, float(np.median(u[start:stop]))), smooth, flow, t[start:stop], np.zeros(n, dtype=int)))
    if not parts and moved:
        raise PneumoError(f"{source}: {moved[0]}; expected it held at an end stop (3.4.1)")
    if not parts:
        raise PneumoError(
            f"{source}: valve {valve_index} is never open (above {format_number(dead_zone_V, 6)} V for {m.min_samples} samples) with valve "
            f"{PARTNER[valve_index]} closed; expected a valve {valve_index} step experiment (3.4.1)"
        )
    samples = FlowSamples.concat(parts)
    samples.notes = [f"{source}: left out: {m}" for m in moved]
    return samples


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


def fit_bipolynomial(u: ArrayLike, p: ArrayLike, flow: ArrayLike) -> tuple[list[float], float]:
    """The nine coefficients ``[a, b, c, d, e, f, g, h, i]`` of eq. 3.4.9 (u in V, P in Pa, flow
    in kg/s) by linear least squares, and the RMSE of the fit (eq. 3.4.10, kg/s).

    For conditioning the fit is made in centred, scaled variables (u', P' of order one), then
    expanded back exactly into the powers of u and P the profile uses.
    """
    uv = np.asarray(u, dtype=float).ravel()
    pv = np.asarray(p, dtype=float).ravel()
    m = np.asarray(flow, dtype=float).ravel()
    if not (uv.size == pv.size == m.size):
        raise PneumoError(f"bipolynomial fit: {uv.size} voltages, {pv.size} pressures, {m.size} flows; expected equal numbers")
    if uv.size < 9:
        raise PneumoError(f"bipolynomial fit: {uv.size} samples; expected at least 9 for the 9 coefficients of 3.4.9")
    if np.unique(np.round(uv, 6)).size < 3 or np.unique(np.round(pv, 0)).size < 3:
        raise PneumoError("bipolynomial fit: expected at least 3 different voltages and 3 different pressures (a second-order surface in both)")
    cu, su = float(np.mean(uv)), float(np.ptp(uv)) / 2 or 1.0
    cp, sp = float(np.mean(pv)), float(np.ptp(pv)) / 2 or 1.0
    bu, bp = _power_basis(uv, cu, su), _power_basis(pv, cp, sp)
    # Column j*3+k is u'^j P'^k: the same order as [a..i] (a = u⁰P⁰, b = u⁰P¹, ..., i = u²P²).
    design = np.column_stack([bu[:, j] * bp[:, k] for j in range(3) for k in range(3)])
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0] = 1.0
    scaled, *_ = np.linalg.lstsq(design / norms, m, rcond=None)
    c = (scaled / norms).reshape(3, 3)
    # (x - c)^j / s^j = Σ_a binom(j, a) x^a (-c)^(j-a) / s^j
    def expansion(center: float, scale: float) -> np.ndarray:
        t = np.zeros((3, 3))
        for j in range(3):
            for a in range(j + 1):
                t[j, a] = math.comb(j, a) * (-center) ** (j - a) / scale**j
        return t

    tu, tp = expansion(cu, su), expansion(cp, sp)
    raw = tu.T @ c @ tp  # raw[a, b] = Σ_jk tu[j, a] c[j, k] tp[k, b]
    coefficients = [float(x) for x in raw.ravel()]
    residual = m - bipolynomial(coefficients, uv, pv)
    return coefficients, float(np.sqrt(np.mean(residual**2)))


@dataclass
class ModelFit:
    """One flow model fitted to the mesh and evaluated as the valve model plugin evaluates it
    (dead zone, pressure limits, the cap): the comparison of Tables 3.4.1–3.4.2."""

    name: str                   # "bipolynomial" or "sectional"
    block: dict                 # the profile block (valves.v<N>.<name>)
    rmse: float                 # eq. 3.4.10 over the mesh, kg/s
    max_flow: float             # the model's largest flow over the mesh, kg/s
    max_error: float            # eq. 3.4.11 at the maximum: |model max − measured max| / measured max
    model: ValveModel           # the plugin instance
    complete: bool = True       # False: some keys of the block are placeholders the plugin ignores

    def flow(self, u: ArrayLike, p: ArrayLike) -> np.ndarray:
        return np.array([self.model.flow(float(a), float(b)) for a, b in zip(np.ravel(u), np.ravel(p))])


@dataclass
class ValveIdentification:
    valve: int
    coefficients: list[float]
    rmse: float                 # eq. 3.4.10 of the raw bipolynomial over the mesh, kg/s
    max_flow: float             # the measured maximum flow (Table 3.4.2, "measurement"): the cap, kg/s
    fit_max_flow: float         # the raw bipolynomial's largest value over the mesh, kg/s
    voltages: list[float]
    pressure_range: tuple[float, float]
    mesh: FlowSamples
    samples: FlowSamples
    sources: list[str]
    models: dict[str, ModelFit] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def model_flow(self, u: ArrayLike, p: ArrayLike, name: str = "bipolynomial") -> np.ndarray:
        """The identified model's flow as the plant and the back-solve will use it."""
        return self.models[name].flow(u, p)


def _smoothed_maximum(mesh: FlowSamples) -> float:
    """The measured maximum flow: per segment, the largest of the flows averaged over three
    neighbouring mesh points (a noise spike in the differentiated pressure is no maximum)."""
    best = 0.0
    for seg in np.unique(mesh.segment):
        f = mesh.flow[mesh.segment == seg]
        if f.size >= 3:
            f = np.convolve(f, np.ones(3) / 3.0, mode="valid")
        if f.size:
            best = max(best, float(np.max(f)))
    return best


def _plugin(name: str, block: dict, valve_profile: ValveProfile, gas: GasProfile, charging: bool) -> ValveModel:
    from pneumo_cli import registry

    cls = registry.load("valve_models", name)
    return cls(valve_profile, cls.Params.model_validate(block), gas, charging)


def _evaluate(name: str, block: dict, mesh: FlowSamples, measured_max: float, valve_profile: ValveProfile, gas: GasProfile,
              charging: bool) -> ModelFit:
    model = _plugin(name, block, valve_profile, gas, charging)
    fit = ModelFit(name, block, 0.0, 0.0, 0.0, model)
    flows = fit.flow(mesh.u, mesh.p)
    fit.rmse = float(np.sqrt(np.mean((flows - mesh.flow) ** 2)))
    fit.max_flow = float(np.max(flows))
    fit.max_error = abs(fit.max_flow - measured_max) / measured_max
    return fit


def fit_sectional(mesh: FlowSamples, samples: FlowSamples, charging: bool, supply: float, atmosphere: float,
                  limit_margin: float = 10e3, min_flow: float = 0.0) -> dict:
    """The sectional model of 3.4.2.1 (eqs. 3.4.5–3.4.8), fitted as the thesis does it:

    * charging, low openings (segments whose pressure settles below Ps: the final pressure P_f of
      3.4.6): P_f(u) a line through the settled pressures; per segment the area A11 of
      ``A11·(P_f − P)^1.5`` by least squares (the thesis used a golden-section search; the problem
      is linear in A11), then A11(u) a cubic (3.4.7, lower order with fewer segments);
    * charging, high openings (segments reaching Ps): per segment A12 of ``A12·√(Ps − P)``, then
      A12(u) a line (3.4.8); the breakpoint halfway between the two groups' voltages;
    * exhausting (the thesis fitted valve 1 only; pneumo's sectional plugin uses
      ``A12(u)·√(P − P0)`` over the whole open range): A12 per segment, then a line.

    Returns the profile block (``final_pressure``, ``low_area``, ``high_area``, ``breakpoint``)."""
    voltages = np.array(sorted(set(np.round(mesh.u, 6))))
    low, high, settled = [], [], []
    for u in voltages:
        seg_ids = np.unique(samples.segment[np.isclose(samples.u, u)])
        final = max(float(samples.p[samples.segment == s][-1]) for s in seg_ids) if charging else atmosphere
        if charging and final < supply - 3 * limit_margin:
            low.append(u)
            settled.append(final)
        else:
            high.append(u)
    if len(high) < 2:
        raise PneumoError(f"sectional fit: {len(high)} voltages where the chamber reaches the end pressure; expected at least 2")

    def area(u: float, x: np.ndarray) -> float:
        """The least-squares area of ``flow ≈ area·x`` over the mesh points at voltage ``u``."""
        sel = np.isclose(mesh.u, u)
        return float(np.sum(mesh.flow[sel] * x[sel]) / max(float(np.sum(x[sel] * x[sel])), 1e-300))

    from pneumo_cli import registry

    law = registry.load("valve_models", "sectional")  # the pressure terms of 3.4.5, as the plugin evaluates them
    high_x = law.high_opening_term(mesh.p, charging, supply, atmosphere)
    a12 = [area(u, high_x) for u in high]
    slope, intercept = np.polyfit(high, a12, 1)
    if not slope > 0:
        raise PneumoError(f"sectional fit: the high-opening area A12 falls with the voltage (slope {format_number(slope, 3)}); expected it to grow")
    # The block is profile data, rounded to the 5 digits the shipped profiles give (not display).
    block: dict = {"high_area": [float(f"{slope:.5g}"), float(f"{intercept:.5g}")]}
    if charging and len(low) >= 2:
        pf_slope, pf_intercept = np.polyfit(low, settled, 1)
        if not pf_slope > 0:
            pf_slope, pf_intercept = (supply - atmosphere) / (max(high[0], low[-1] + 0.1) - low[0]), atmosphere
        a11 = [area(u, law.low_opening_term(u, mesh.p, (pf_slope, pf_intercept))) for u in low]
        degree = min(3, len(low) - 1)
        cubic = [0.0] * (3 - degree) + [float(x) for x in np.polyfit(low, a11, degree)]
        block.update({
            "final_pressure": [float(f"{pf_slope:.5g}"), float(f"{pf_intercept:.5g}")],
            "low_area": [float(f"{c:.5g}") for c in cubic],
            "breakpoint": f"{0.5 * (low[-1] + high[0]):.3g} V",
        })
    else:
        # No low-opening law measured (an exhaust valve, or every segment reached Ps): the plugin
        # still wants the region-1 keys, so they get values it never uses (the breakpoint below
        # every measured voltage). The block is then only for evaluating the fit here; it is not
        # written into a profile (ModelFit.complete is False).
        block.update({
            "final_pressure": [float(f"{(supply - atmosphere) / 5.0:.5g}"), float(f"{atmosphere:.5g}")],
            "low_area": [0.0, 0.0, 0.0, 0.0],
            "breakpoint": f"{max(0.01, float(high[0]) - 0.1):.3g} V",
            "complete": False,
        })
    return block


def coverage_warnings(mesh: FlowSamples, charging: bool, supply: float, atmosphere: float, dead_zone: float,
                      max_voltage: float = 5.0) -> list[str]:
    """Where the mesh leaves the working region (dead zone to 5 V, P0 to Ps) uncovered: there the
    valve model extrapolates."""
    out = []
    voltages = np.array(sorted(set(np.round(mesh.u, 4))))
    if voltages.max() < max_voltage - 0.25:
        out.append(f"the highest voltage measured is {format_number(voltages.max(), 3)} V; the model extrapolates up to {format_number(max_voltage, 6)} V")
    if voltages.min() > dead_zone + 0.6:
        out.append(f"the lowest open voltage measured is {format_number(voltages.min(), 3)} V; the model extrapolates down to the {format_number(dead_zone, 6)} V dead zone")
    gaps = np.diff(voltages)
    if gaps.size and gaps.max() > 1.0:
        k = int(np.argmax(gaps))
        out.append(f"no voltage between {format_number(voltages[k], 3)} and {format_number(voltages[k + 1], 3)} V")
    pressures = mesh.p
    if charging and pressures.min() > atmosphere + 50e3:
        out.append(f"the lowest chamber pressure measured is {format_number(pressures.min() / 1e3, 0, fixed=True)} kPa; the largest flows (near P0) are extrapolated")
    if not charging and pressures.max() < supply - 50e3:
        out.append(f"the highest chamber pressure measured is {format_number(pressures.max() / 1e3, 0, fixed=True)} kPa; the largest flows (near Ps) are extrapolated")
    return out


@dataclass(frozen=True)
class ValveRequest:
    """What :func:`identify_valve` identifies from what: the recordings of one valve's experiment and
    the choices of the method (each documented on :func:`identify_valve`)."""

    runs: Sequence[str | Path]      # one recording per voltage: run folders or CSV files
    system: SystemSpec = None       # geometry, gas, dead zone; default: the first run's profile, else 3sd-t
    valve: int = 1
    cutoff_Hz: float = 25.0
    order: int = 6
    pressure_step: float = 10e3     # Pa between the mesh's pressure points (3.4.2.2)
    min_flow_fraction: float = 0.02
    limit_margin: float = 10e3      # Pa
    signals: str = "auto"
    skip_bad_rows: bool = False
    models: tuple[str, ...] = ("bipolynomial", "sectional")


def identify_valve(request: ValveRequest) -> ValveIdentification:
    """Identify one valve's flow (3.4.1–3.4.2) from a valve experiment: a set of recordings, one
    per voltage (steps (1)–(5) of 3.4.1), each holding the piston at an end stop; any of the four
    valves (1 and 3 charge, 2 and 4 exhaust).

    ``request.system`` (a SystemProfile, a profile name or path; default: the first run's own
    profile, else 3sd-t) gives the chamber geometry, the gas constants and the valve's dead zone.

    The flow mesh (3.4.2.2) leaves out pressures within ``limit_margin`` of the pressure the valve
    drives the chamber towards (Ps charging, P0 exhausting: there the flow collapses to zero, which
    the valve models do themselves) and flows below ``min_flow_fraction`` of the largest. The cap
    of each model is the *measured* maximum flow, not the fit's own (the thesis's bipolynomial
    missed valve 2's measured maximum by 13 %, Table 3.4.2). Each model is then evaluated through
    its plugin, as the plant and the back-solve will use it.

    Cut-off: 25 Hz by default. The largest flow sits where a segment starts (the step), and the
    maximum of a differentiated noisy signal is biased upwards, more so at a higher cut-off, while
    a lower one bends the start. On recordings with the sensor noise of 3.2.3 (12-bit ADC, the
    270 Hz tone), of the test suite's independent rig and of pneumo's own plant, all four valves,
    the measured maximum came back within 2.2 % of the truth at 25 Hz (up to 3.4 % at 22 Hz,
    2.7 % at 28 Hz, 4.4 % at 20 Hz).
    """
    valve, limit_margin = request.valve, request.limit_margin
    if valve not in CHAMBER_OF_VALVE:
        raise PneumoError(f"--valve: {valve!r}; expected 1, 2, 3 or 4")
    folders = [Path(f) for f in request.runs]
    if not folders:
        raise PneumoError("valve identification: no runs given; expected one recording per voltage (3.4.1)")
    system = resolve_system(request.system, folders[0])
    constants = PlantConstants(system)
    valve_profile = system.valves.as_list[valve - 1]
    dead_zone = valve_profile.dead_zone_V
    measurement = FlowMeasurement(valve, request.cutoff_Hz, request.order, dead_zone)
    parts, sources, notes = [], [], []
    for folder in folders:
        rec = load_recording(folder, system, request.signals, request.skip_bad_rows)
        flows = measure_valve_flow(rec, constants, measurement)
        parts.append(flows)
        sources.append(rec.source)
        notes += [f"{rec.source}: {note}" for note in rec.notes] + flows.notes
    samples = FlowSamples.concat(parts)
    top = float(np.max(samples.flow)) if samples.flow.size else 0.0
    if not top > 0:
        raise PneumoError(f"{sources[0]}: no positive flow through valve {valve}; expected the chamber pressure to {'rise' if CHARGING[valve] else 'fall'}")
    charging = CHARGING[valve]
    if charging:
        p_min, p_max = -math.inf, constants.supply - limit_margin
    else:
        p_min, p_max = constants.atmosphere + limit_margin, math.inf
    mesh = flow_mesh(samples, request.pressure_step, request.min_flow_fraction * top, p_min, p_max)
    try:
        coefficients, rmse = fit_bipolynomial(mesh.u, mesh.p, mesh.flow)
    except PneumoError as exc:
        if samples.notes:  # most of the data left out because the piston moved: say that
            raise PneumoError(f"{samples.notes[0].replace(': left out: ', ': ', 1)}; expected it held at an end stop (3.4.1)") from None
        raise PneumoError(f"{sources[0]}{' (and more)' if len(sources) > 1 else ''}: {exc}") from None
    fitted = bipolynomial(coefficients, mesh.u, mesh.p)
    measured_max = _smoothed_maximum(mesh)
    result = ValveIdentification(
        valve, coefficients, rmse, measured_max, float(np.max(fitted)),
        sorted(set(float(x) for x in np.round(mesh.u, 4))),
        (float(np.min(mesh.p)), float(np.max(mesh.p))), mesh, samples, sources,
        warnings=coverage_warnings(mesh, charging, constants.supply, constants.atmosphere, dead_zone, valve_profile.max_voltage_V),
        notes=notes,
    )
    cap = f"{measured_max:.4g} kg/s"  # profile data (as writing.valve_block writes it), not display
    gas = system.gas
    if "bipolynomial" in request.models:
        block = {"coefficients": [float(f"{c:.5g}") for c in coefficients], "max_flow": cap}
        result.models["bipolynomial"] = _evaluate("bipolynomial", block, mesh, measured_max, valve_profile, gas, charging)
    if "sectional" in request.models:
        try:
            block = {**fit_sectional(mesh, samples, charging, constants.supply, constants.atmosphere, limit_margin), "max_flow": cap}
            complete = bool(block.pop("complete", True))
            result.models["sectional"] = _evaluate("sectional", block, mesh, measured_max, valve_profile, gas, charging)
            result.models["sectional"].complete = complete
        except (PneumoError, ValueError) as exc:
            result.warnings.append(f"sectional model not fitted: {str(exc).splitlines()[0]}")
    return result


def plot_valve(result: ValveIdentification, path: str | Path, overwrite: bool = True) -> Path:
    """Measured flow mesh (points) and each fitted model's surface (wireframe), as Figs. 3.4.5,
    3.4.9 and 3.4.10, one panel per model."""
    from pneumo_cli.plots import _pyplot, save_figure

    plt = _pyplot()
    path = Path(path)
    names = list(result.models) or ["bipolynomial"]
    fig = plt.figure(figsize=(6 * len(names), 5))
    u = np.linspace(min(result.voltages), max(result.voltages), 25)
    p = np.linspace(*result.pressure_range, 25)
    uu, pp = np.meshgrid(u, p)
    for k, name in enumerate(names, 1):
        ax = fig.add_subplot(1, len(names), k, projection="3d")
        ax.scatter(result.mesh.u, result.mesh.p / 1e6, result.mesh.flow * 1e4, s=4, color="C0", label="measured (3.4.2)")
        if name in result.models:
            fit = result.models[name]
            ax.plot_wireframe(uu, pp / 1e6, fit.flow(uu, pp).reshape(uu.shape) * 1e4, color="C3", linewidth=0.5, label=name)
            ax.set_title(f"valve {result.valve}: {name}, RMSE {format_number(fit.rmse * 1e5, 2, fixed=True)}e-5 kg/s")
        ax.set_xlabel("u [V]")
        ax.set_ylabel("P [MPa]")
        ax.set_zlabel("flow [1e-4 kg/s]")
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, overwrite=overwrite)
