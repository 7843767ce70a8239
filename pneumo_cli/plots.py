"""Plots of a run in the style of the thesis's figures (position, error, pressures, valve voltages)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class _AggFigures:
    """The pyplot calls pneumo's plots use (figure, subplots, close), on matplotlib's object API with its Agg canvas: drawing a
    run's plots never switches (or needs) the caller's pyplot backend."""

    @staticmethod
    def figure(figsize=None, **kwargs):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=figsize, **kwargs)
        FigureCanvasAgg(fig)
        return fig

    @staticmethod
    def subplots(nrows: int = 1, ncols: int = 1, figsize=None, **kwargs):
        fig = _AggFigures.figure(figsize=figsize)
        return fig, fig.subplots(nrows, ncols, **kwargs)

    @staticmethod
    def close(fig) -> None:
        pass  # a Figure not made by pyplot is freed with its last reference


def _pyplot():
    return _AggFigures


def plot_run(log: dict, folder: Path, title: str = "", reference: bool = True) -> list[Path]:
    """Write ``overview.png`` (stacked panels) and one PNG per panel; returns the paths.
    ``reference=False`` (an open-loop run) drops the desired position and the error panel."""
    plt = _pyplot()
    t = log["t"]
    y = log["y_true"] if np.all(np.isfinite(log["y_true"])) else log["y"]
    pa = log["pa_true"] if np.all(np.isfinite(log["pa_true"])) else log["pa"]
    pb = log["pb_true"] if np.all(np.isfinite(log["pb_true"])) else log["pb"]
    panels = {
        "position": lambda ax: (
            ax.plot(t, log["y_ref"] * 1e3, "--", color="0.4", label="desired"),
            ax.plot(t, y * 1e3, color="C0", label="actual"),
            ax.set_ylabel("position [mm]"),
            ax.legend(loc="best", fontsize=8),
        ),
        "error": lambda ax: (
            ax.plot(t, (log["y_ref"] - y) * 1e3, color="C3"),
            ax.axhline(0.0, color="0.6", lw=0.8),
            ax.set_ylabel("tracking error [mm]"),
        ),
        "pressures": lambda ax: (
            ax.plot(t, pa * 1e-6, color="C0", label="$P_a$"),
            ax.plot(t, pb * 1e-6, color="C1", label="$P_b$"),
            ax.set_ylabel("pressure [MPa]"),
            ax.legend(loc="best", fontsize=8),
        ),
        "valves": lambda ax: (
            [ax.plot(t, log[f"u{i}"], lw=0.9, label=f"$u_{i}$") for i in range(1, 5)],
            ax.set_ylabel("valve voltage [V]"),
            ax.set_ylim(-0.2, 5.2),
            ax.legend(loc="best", fontsize=8, ncol=4),
        ),
    }
    if not reference:
        del panels["error"]
        panels["position"] = lambda ax: (ax.plot(t, y * 1e3, color="C0"), ax.set_ylabel("position [mm]"))
    paths = []
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 9.0), sharex=True)
    for ax, draw in zip(axes, panels.values()):
        draw(ax)
        ax.grid(True, lw=0.4, alpha=0.6)
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = folder / "overview.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)
    for name, draw in panels.items():
        fig, ax = plt.subplots(figsize=(6.5, 2.8))
        draw(ax)
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.set_xlabel("time [s]")
        fig.tight_layout()
        path = folder / f"{name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths
