"""Overlay plots in the style of Fig. 5.2.1: one figure per controller and trajectory, each
scenario's position and tracking error over time on shared axes (the first repetition of each).

Drawn with matplotlib's object API on its Agg canvas, so the caller's pyplot backend is untouched.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pneumo_cli.study.plan import slugify


def _position(log: dict) -> np.ndarray:
    return log["y_true"] if log["y_true"].size and np.all(np.isfinite(log["y_true"])) else log["y"]


def _true_or_measured(log: dict, name: str) -> np.ndarray:
    truth = log.get(f"{name}_true")
    return truth if truth is not None and truth.size and np.all(np.isfinite(truth)) else log[name]


#: Signals an overlay can draw: name -> (axis label, values from a log in display units).
SIGNALS = {
    "y": ("position [mm]", lambda log: _position(log) * 1e3),
    "e": ("tracking error [mm]", lambda log: (log["y_ref"] - _position(log)) * 1e3),
    "v": ("velocity [mm/s]", lambda log: _true_or_measured(log, "v") * 1e3),
    "pa": ("$P_a$ [MPa]", lambda log: _true_or_measured(log, "pa") * 1e-6),
    "pb": ("$P_b$ [MPa]", lambda log: _true_or_measured(log, "pb") * 1e-6),
    **{f"u{i}": (f"$u_{i}$ [V]", (lambda i: lambda log: log[f"u{i}"])(i)) for i in range(1, 5)},  # noqa: B023 - i is bound by the inner call
}
DEFAULT_SIGNALS = ("y", "e")


def check_signals(signals) -> list[str]:
    unknown = [s for s in signals if s not in SIGNALS]
    if unknown:
        from pneumo_cli.errors import PneumoError

        raise PneumoError(f"--signal {', '.join(unknown)}: unknown; expected any of {', '.join(SIGNALS)}")
    return list(signals)


def overlay(runs: list[tuple[str, dict]], path: Path, title: str, signals=DEFAULT_SIGNALS,
            table: tuple[list[str], list[list[str]]] | None = None, option: str = "", overwrite: bool = True) -> Path:
    """Write one PNG overlaying ``runs`` ((label, log) pairs), one panel per signal (the desired
    position drawn once on the position panel), and optionally a metrics table under them;
    through the one writer (:func:`pneumo_cli.plots.save_figure`)."""
    from pneumo_cli.plots import save_figure

    fig = overlay_figure(runs, title, signals, table)
    return save_figure(fig, path, option, 110, overwrite=overwrite)


def overlay_figure(runs: list[tuple[str, dict]], title: str, signals=DEFAULT_SIGNALS,
                   table: tuple[list[str], list[list[str]]] | None = None):
    """The :func:`overlay` figure (a matplotlib ``Figure`` on its own Agg canvas; no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    signals = check_signals(signals)
    extra = 0.35 * (len(table[1]) + 1) if table else 0.0
    fig = Figure(figsize=(9, 2.4 * len(signals) + 0.8 + extra), layout="constrained")
    FigureCanvasAgg(fig)
    heights = [3.0] * len(signals) + ([max(1.0, 1.2 * extra)] if table else [])
    axes = fig.subplots(len(heights), 1, gridspec_kw={"height_ratios": heights}, squeeze=False)[:, 0]
    panels = axes[: len(signals)]
    for ax in panels[1:]:
        ax.sharex(panels[0])
    for n, (label, log) in enumerate(runs):
        for ax, signal in zip(panels, signals):
            if signal == "y" and n == 0:
                ax.plot(log["t"], log["y_ref"] * 1e3, "--", color="0.3", lw=1.0, label="desired")
            ax.plot(log["t"], SIGNALS[signal][1](log), color=f"C{n % 10}", lw=1.0, label=label)
    for ax, signal in zip(panels, signals):
        ax.set_ylabel(SIGNALS[signal][0])
        if signal == "e":
            ax.axhline(0.0, color="0.6", lw=0.6)
    panels[-1].set_xlabel("time [s]")
    panels[0].legend(loc="best", fontsize=8)
    panels[0].set_title(title, fontsize=10)
    if table:
        ax = axes[-1]
        ax.axis("off")
        header, body = table
        drawn = ax.table(cellText=body, colLabels=header, loc="center", cellLoc="left")
        drawn.auto_set_font_size(False)
        drawn.set_fontsize(8)
        for (row, col), cell in drawn.get_celld().items():
            if row > 0 and col == 0:
                cell.get_text().set_color(f"C{(row - 1) % 10}")
    return fig


def overlay_plots(rows: list[dict], folder: Path) -> list[Path]:
    """One overlay per (controller, gain set, sensors, trajectory position) with more than one scenario."""
    from pneumo_cli.recorder import read_csv

    groups: dict[tuple, dict[str, dict]] = {}
    for row in rows:
        if not row.get("folder") or not (Path(row["folder"]) / "log.csv").is_file():
            continue
        group = groups.setdefault((row["controller"], row.get("gain_set"), row["sensors"], row["trajectory_index"]), {})
        if row["scenario"] not in group or row["repetition"] < group[row["scenario"]]["repetition"]:
            group[row["scenario"]] = row
    written = []
    for (controller, gain_set, sensors, index), by_scenario in groups.items():
        if len(by_scenario) < 2 or len(by_scenario) > 12:
            continue  # one line is no comparison; a random study's hundreds are no figure
        runs = [(f"{name} (RMSE {r['rmse_mm']:.3g} mm)" if r["rmse_mm"] is not None else name,
                 read_csv(Path(r["folder"]) / "log.csv")) for name, r in by_scenario.items()]
        trajectories = sorted({str(r["trajectory"]) for r in by_scenario.values()})
        title = f"{controller} · {' / '.join(trajectories)} · {gain_set or 'default'} gains · sensors {sensors}"
        name = slugify(f"overlay-{controller}-traj{index}-{gain_set or 'default'}-{sensors}")
        written.append(overlay(runs, folder / f"{name}.png", title))
    return written
