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


def overlay(runs: list[tuple[str, dict]], path: Path, title: str, reference: bool = True) -> Path:
    """Write one PNG overlaying ``runs`` ((label, log) pairs): position with the reference, and error."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6), layout="constrained")
    FigureCanvasAgg(fig)
    ax_y, ax_e = fig.subplots(2, 1, sharex=True)
    drew_reference = False
    for n, (label, log) in enumerate(runs):
        t, y = log["t"], _position(log)
        if reference and not drew_reference:
            ax_y.plot(t, log["y_ref"] * 1e3, "--", color="0.3", lw=1.0, label="desired")
            drew_reference = True
        ax_y.plot(t, y * 1e3, color=f"C{n % 10}", lw=1.0, label=label)
        ax_e.plot(t, (log["y_ref"] - y) * 1e3, color=f"C{n % 10}", lw=0.9, label=label)
    ax_y.set_ylabel("position [mm]")
    ax_e.set_ylabel("tracking error [mm]")
    ax_e.set_xlabel("time [s]")
    ax_e.axhline(0.0, color="0.6", lw=0.6)
    ax_y.legend(loc="best", fontsize=8)
    ax_y.set_title(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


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
