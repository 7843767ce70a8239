"""Figures as SVG, written without a plotting library: a run's overview and a tuning's two plots.

``pneumo sim`` draws the overview after every run: position (with the desired one), tracking error,
chamber pressures and valve voltages, stacked on one time axis. Importing matplotlib and rasterising
one figure costs about as much as a whole 5 s simulation; this writer costs a few milliseconds, and
the file is vector graphics that any browser or report tool opens. ``pneumo log plot RUN`` still
draws the PNGs with matplotlib (:mod:`pneumo_cli.plots`).

Long traces are reduced to their envelope per pixel column (the first, lowest, highest and last
sample of each column, in time order), so a spike of one tick is still drawn, at any run length.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

WIDTH = 760
PANEL_HEIGHT = 190
LEFT, RIGHT, TOP, GAP, BOTTOM = 64, 14, 30, 16, 44
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")  # the usual tab10 C0..C3
REFERENCE_GREY = "#666666"
FONT = 'font-family="DejaVu Sans, Helvetica, Arial, sans-serif"'


STYLES = ("line", "step", "dots", "crosses")  # step: each value held until the next x (matplotlib's where="post")


class Trace:
    """One series of a panel: ``values`` over the figure's x, or over its own ``x``."""

    __slots__ = ("values", "label", "colour", "dashed", "x", "style")

    def __init__(self, values, label: str, colour: str, dashed: bool = False, x=None, style: str = "line"):
        if style not in STYLES:
            raise ValueError(f"trace style {style!r}: expected one of {', '.join(STYLES)}")
        self.values, self.label, self.colour, self.dashed, self.x, self.style = values, label, colour, dashed, x, style


class Panel:
    """One stacked panel; ``log_y`` draws its values on a decade scale (values ≤ 0 are left out)."""

    __slots__ = ("ylabel", "traces", "limits", "zero_line", "log_y")

    def __init__(self, ylabel: str, traces: list[Trace], limits: tuple[float, float] | None = None, zero_line: bool = False,
                 log_y: bool = False):
        self.ylabel, self.traces, self.limits, self.zero_line, self.log_y = ylabel, traces, limits, zero_line, log_y


def _true_or_measured(log: dict, name: str):
    truth = log.get(f"{name}_true")
    if truth is not None and len(truth) and np.all(np.isfinite(truth)):
        return truth
    return log[name]


def overview_panels(log: dict, reference: bool = True) -> list[Panel]:
    """The panels of the overview (the same as :func:`pneumo_cli.plots.plot_run` draws)."""
    y = _true_or_measured(log, "y")
    pa, pb = _true_or_measured(log, "pa"), _true_or_measured(log, "pb")
    if reference:
        position = Panel("position [mm]", [Trace(log["y_ref"] * 1e3, "desired", REFERENCE_GREY, dashed=True),
                                           Trace(y * 1e3, "actual", COLOURS[0])])
        panels = [position, Panel("tracking error [mm]", [Trace((log["y_ref"] - y) * 1e3, "", COLOURS[3])], zero_line=True)]
    else:
        panels = [Panel("position [mm]", [Trace(y * 1e3, "", COLOURS[0])])]
    panels.append(Panel("pressure [MPa]", [Trace(pa * 1e-6, "Pa", COLOURS[0]), Trace(pb * 1e-6, "Pb", COLOURS[1])]))
    panels.append(Panel("valve voltage [V]", [Trace(log[f"u{i}"], f"u{i}", COLOURS[i - 1]) for i in range(1, 5)],
                        limits=(-0.2, 5.2)))
    return panels


def nice_ticks(low: float, high: float, target: int = 5) -> list[float]:
    """Round tick values (1, 2 or 5 × 10^k apart) covering [low, high], about ``target`` of them."""
    if not (math.isfinite(low) and math.isfinite(high)) or high <= low:
        return [low] if math.isfinite(low) else []
    raw = (high - low) / max(1, target)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    first = math.ceil(low / step - 1e-9)
    ticks = []
    k = first
    while k * step <= high + 1e-9 * step:
        ticks.append(0.0 if abs(k * step) < 1e-12 * step else k * step)
        k += 1
    return ticks


def _decade_ticks(low: float, high: float) -> list[float]:
    """log10 of round values in [10^low, 10^high]: the decades, with 2 and 5 between them when
    fewer than three decades show."""
    decades = range(math.floor(low), math.ceil(high) + 1)
    inside = [float(k) for k in decades if low - 1e-9 <= k <= high + 1e-9]
    if len(inside) >= 3:
        return inside
    ticks = [k + math.log10(m) for k in decades for m in (1.0, 2.0, 5.0)]
    return [t for t in ticks if low - 1e-9 <= t <= high + 1e-9]


def _tick_text(value: float, ticks: list[float]) -> str:
    step = ticks[1] - ticks[0] if len(ticks) > 1 else abs(value) or 1.0
    decimals = max(0, -int(math.floor(math.log10(step) + 1e-9)))
    return f"{value:.{decimals}f}"


def _plotted(panel: Panel, values) -> np.ndarray:
    """A trace's values as the panel draws them (log10 on a decade scale, NaN where undrawable)."""
    values = np.asarray(values, dtype=float)
    if not panel.log_y:
        return values
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(values > 0.0, np.log10(np.where(values > 0.0, values, 1.0)), np.nan)


def _range(panel: Panel) -> tuple[float, float]:
    if panel.limits is not None:
        return panel.limits
    low, high = math.inf, -math.inf
    for trace in panel.traces:
        values = _plotted(panel, trace.values)
        finite = values[np.isfinite(values)]
        if finite.size:
            low, high = min(low, float(finite.min())), max(high, float(finite.max()))
    if not math.isfinite(low):
        return -1.0, 1.0
    if high - low < 1e-12 * max(1.0, abs(high)):
        pad = 0.5 if high == 0.0 else abs(high) * 0.05
        return low - pad, high + pad
    pad = 0.05 * (high - low)
    return low - pad, high + pad


def envelope(t: np.ndarray, values: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """At most four samples per pixel column (first, min, max, last, in time order) of a trace."""
    n = len(values)
    if n <= 4 * columns:
        return t, values
    edges = np.linspace(0, n, columns + 1).astype(np.int64)
    starts = edges[:-1]
    ends = edges[1:] - 1
    clean = np.where(np.isfinite(values), values, np.nan)
    lows = np.fmin.reduceat(clean, starts)
    highs = np.fmax.reduceat(clean, starts)
    # The index of each column's extreme, to keep the four in time order.
    column = np.repeat(np.arange(columns), np.diff(edges))
    low_at = _arg_extreme(clean, column, lows, starts)
    high_at = _arg_extreme(clean, column, highs, starts)
    picks = np.stack([starts, np.minimum(low_at, high_at), np.maximum(low_at, high_at), ends], axis=1).ravel()
    return t[picks], values[picks]


def _arg_extreme(values, column, extremes, starts):
    """For each column, the first index whose value equals the column's extreme (its start when NaN)."""
    hit = values == extremes[column]
    found = np.full(len(starts), -1, dtype=np.int64)
    idx = np.flatnonzero(hit)
    first = np.unique(column[idx], return_index=True)
    found[first[0]] = idx[first[1]]
    return np.where(found < 0, starts, found)


def _polylines(x: np.ndarray, y: np.ndarray) -> list[str]:
    """``points`` attributes, one per finite stretch (a NaN breaks the line)."""
    finite = np.isfinite(x) & np.isfinite(y)
    if not finite.any():
        return []
    breaks = np.flatnonzero(np.diff(finite.astype(np.int8)))
    bounds = np.concatenate(([0], breaks + 1, [len(finite)]))
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if finite[a] and b - a >= 1:
            pairs = np.round(np.column_stack([x[a:b], y[a:b]]).ravel(), 1)  # a tenth of a pixel
            out.append(" ".join(map(str, pairs.tolist())))
    return out


def write_overview(log: dict, path: Path, title: str = "", reference: bool = True) -> Path:
    """Write the overview figure of ``log`` to ``path`` (.svg), all or nothing; returns the path."""
    return write_figure(path, overview_panels(log, reference), log["t"], title, "time [s]")


def render_overview(log: dict, title: str = "", reference: bool = True) -> str:
    """The SVG text of the overview figure."""
    return render_figure(overview_panels(log, reference), log["t"], title, "time [s]")


def write_figure(path: Path, panels: list[Panel], x, title: str = "", x_label: str = "") -> Path:
    """Write a figure of stacked ``panels`` over ``x`` to ``path`` (.svg), all or nothing."""
    from pneumo_cli import runfolder

    runfolder.write_text(Path(path), render_figure(panels, x, title, x_label), inside=True)
    return Path(path)


def _step(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corners of a step line: each value held until the next x."""
    if len(x) < 2:
        return x, y
    return np.repeat(x, 2)[1:], np.repeat(y, 2)[:-1]


def _marks(trace: Trace, xs: np.ndarray, ys: np.ndarray) -> list[str]:
    keep = np.isfinite(xs) & np.isfinite(ys)
    if trace.style == "dots":
        return [f'<circle class="trace" data-label="{escape(trace.label)}" cx="{a:.1f}" cy="{b:.1f}" r="1.8" '
                f'fill="{trace.colour}" stroke="none"/>' for a, b in zip(xs[keep], ys[keep])]
    return [f'<path class="trace" data-label="{escape(trace.label)}" d="M{a - 2.2:.1f} {b - 2.2:.1f}L{a + 2.2:.1f} {b + 2.2:.1f}'
            f'M{a - 2.2:.1f} {b + 2.2:.1f}L{a + 2.2:.1f} {b - 2.2:.1f}" stroke="{trace.colour}" stroke-width="1.1"/>'
            for a, b in zip(xs[keep], ys[keep])]


def _legend_mark(trace: Trace, x: float, y: float) -> str:
    if trace.style == "dots":
        return f'<circle cx="{x + 15:.1f}" cy="{y:.1f}" r="2.2" fill="{trace.colour}"/>'
    if trace.style == "crosses":
        return (f'<path d="M{x + 12.5:.1f} {y - 2.5:.1f}L{x + 17.5:.1f} {y + 2.5:.1f}M{x + 12.5:.1f} {y + 2.5:.1f}'
                f'L{x + 17.5:.1f} {y - 2.5:.1f}" stroke="{trace.colour}" stroke-width="1.2"/>')
    dash = ' stroke-dasharray="5 3"' if trace.dashed else ""
    return f'<line x1="{x + 6:.1f}" y1="{y:.1f}" x2="{x + 24:.1f}" y2="{y:.1f}" stroke="{trace.colour}" stroke-width="1.6"{dash}/>'


def render_figure(panels: list[Panel], x, title: str = "", x_label: str = "") -> str:
    """The SVG text of ``panels`` stacked on one x axis (``x``: the abscissa of every trace that
    has none of its own)."""
    x = np.asarray(x, dtype=float)
    plot_w = WIDTH - LEFT - RIGHT
    height = TOP + len(panels) * PANEL_HEIGHT + (len(panels) - 1) * GAP + BOTTOM
    spans = [np.asarray(tr.x if tr.x is not None else x, dtype=float) for p in panels for tr in p.traces] or [x]
    finite = np.concatenate([a[np.isfinite(a)] for a in spans])
    t0, t1 = (float(finite.min()), float(finite.max())) if finite.size > 1 and finite.max() > finite.min() else (0.0, 1.0)
    x_ticks = nice_ticks(t0, t1, 8)
    x_scale = plot_w / (t1 - t0)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" {FONT} font-size="11">',
             f'<rect width="{WIDTH}" height="{height}" fill="white"/>']
    if title:
        parts.append(f'<text x="{WIDTH / 2:.1f}" y="19" text-anchor="middle" font-size="13">{escape(title)}</text>')
    for p, panel in enumerate(panels):
        top = TOP + p * (PANEL_HEIGHT + GAP)
        low, high = _range(panel)
        y_scale = PANEL_HEIGHT / (high - low)

        def px(values, low=low, y_scale=y_scale, top=top):
            return top + PANEL_HEIGHT - (values - low) * y_scale

        parts.append(f'<g class="panel" data-ylabel="{escape(panel.ylabel)}">')
        parts.append(f'<clipPath id="clip{p}"><rect x="{LEFT}" y="{top}" width="{plot_w}" height="{PANEL_HEIGHT}"/></clipPath>')
        for tick in x_ticks:
            gx = LEFT + (tick - t0) * x_scale
            parts.append(f'<line x1="{gx:.1f}" y1="{top}" x2="{gx:.1f}" y2="{top + PANEL_HEIGHT}" stroke="#dddddd" stroke-width="0.6"/>')
        if panel.log_y:
            y_ticks = _decade_ticks(low, high)
            labels = [f"{10.0 ** k:.3g}" for k in y_ticks]
        else:
            y_ticks = nice_ticks(low, high, 5)
            labels = [_tick_text(tick, y_ticks) for tick in y_ticks]
        for tick, label in zip(y_ticks, labels):
            gy = float(px(tick))
            parts.append(f'<line x1="{LEFT}" y1="{gy:.1f}" x2="{LEFT + plot_w}" y2="{gy:.1f}" stroke="#dddddd" stroke-width="0.6"/>')
            parts.append(f'<text x="{LEFT - 5}" y="{gy + 4:.1f}" text-anchor="end">{label}</text>')
        if panel.zero_line and low < 0.0 < high:
            gy = float(px(0.0))
            parts.append(f'<line x1="{LEFT}" y1="{gy:.1f}" x2="{LEFT + plot_w}" y2="{gy:.1f}" stroke="#999999" stroke-width="0.8"/>')
        parts.append(f'<g clip-path="url(#clip{p})" fill="none" stroke-width="1.2" stroke-linejoin="round">')
        for trace in panel.traces:
            tx = np.asarray(trace.x if trace.x is not None else x, dtype=float)
            values = _plotted(panel, trace.values)
            if trace.style in ("dots", "crosses"):
                parts.extend(_marks(trace, LEFT + (tx - t0) * x_scale, px(values)))
                continue
            tt, vv = _step(tx, values) if trace.style == "step" else envelope(tx, values, plot_w)
            dash = ' stroke-dasharray="5 3"' if trace.dashed else ""
            for points in _polylines(LEFT + (tt - t0) * x_scale, px(vv)):
                parts.append(f'<polyline class="trace" data-label="{escape(trace.label)}" stroke="{trace.colour}"{dash} points="{points}"/>')
        parts.append("</g>")
        parts.append(f'<rect x="{LEFT}" y="{top}" width="{plot_w}" height="{PANEL_HEIGHT}" fill="none" stroke="#333333" stroke-width="0.8"/>')
        mid = top + PANEL_HEIGHT / 2
        parts.append(f'<text transform="translate(16 {mid:.1f}) rotate(-90)" text-anchor="middle">{escape(panel.ylabel)}</text>')
        labelled = [tr for tr in panel.traces if tr.label]
        if labelled:
            widths = [30 + 6.5 * len(tr.label) for tr in labelled]
            lx = LEFT + plot_w - 6 - sum(widths)
            parts.append(f'<rect x="{lx:.1f}" y="{top + 4}" width="{sum(widths):.1f}" height="17" fill="white" '
                         f'fill-opacity="0.85" stroke="#cccccc" stroke-width="0.6"/>')
            for trace, width in zip(labelled, widths):
                parts.append(_legend_mark(trace, lx, top + 12.5))
                parts.append(f'<text x="{lx + 27:.1f}" y="{top + 16.5}">{escape(trace.label)}</text>')
                lx += width
        parts.append("</g>")
    axis_y = TOP + len(panels) * PANEL_HEIGHT + (len(panels) - 1) * GAP
    for tick in x_ticks:
        gx = LEFT + (tick - t0) * x_scale
        parts.append(f'<text x="{gx:.1f}" y="{axis_y + 15}" text-anchor="middle">{_tick_text(tick, x_ticks)}</text>')
    if x_label:
        parts.append(f'<text x="{LEFT + plot_w / 2:.1f}" y="{axis_y + 34}" text-anchor="middle">{escape(x_label)}</text>')
    parts.append("</svg>\n")
    return "\n".join(parts)
