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


def _figure(**kwargs):
    """A figure on the Agg canvas, without pyplot (no GUI backend lookup, no global figure list)."""
    return _AggFigures.figure(**kwargs)


def save_figure(fig, path: Path | str, option: str = "--plot", dpi: int = 110, overwrite: bool = True, inside: bool = False) -> Path:
    """Write ``fig`` to ``path`` through the one writer (:func:`pneumo_cli.runfolder.write_output`:
    all or nothing, an existing file only with ``overwrite``, its folder made if needed); the
    format follows the suffix (PNG by default)."""
    import io

    from pneumo_cli import runfolder

    path = Path(path)
    runfolder.check_output(path, option, overwrite, inside)
    image = io.BytesIO()
    fig.savefig(image, dpi=dpi, format=path.suffix.lstrip(".").lower() if path.suffix and not runfolder.is_stream(path) else "png")
    return runfolder.write_output(path, image.getvalue(), option, overwrite=overwrite, inside=inside, create_parents=True)


def plot_run(log: dict, folder: Path, title: str = "", reference: bool = True, panels: bool = False) -> list[Path]:
    """Write ``overview.png`` (stacked panels) and, with ``panels``, one PNG per panel; returns the
    paths. ``reference=False`` (an open-loop run) drops the desired position and the error panel.
    ``pneumo sim`` draws the overview alone (one figure is most of the plotting time saved);
    ``pneumo log plot`` draws the panels too."""
    t = log["t"]
    y = log["y_true"] if np.all(np.isfinite(log["y_true"])) else log["y"]
    pa = log["pa_true"] if np.all(np.isfinite(log["pa_true"])) else log["pa"]
    pb = log["pb_true"] if np.all(np.isfinite(log["pb_true"])) else log["pb"]
    drawers = {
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
        del drawers["error"]
        drawers["position"] = lambda ax: (ax.plot(t, y * 1e3, color="C0"), ax.set_ylabel("position [mm]"))
    paths = []
    fig = _figure(figsize=(7.5, 9.0))
    axes = fig.subplots(len(drawers), 1, sharex=True)
    for ax, draw in zip(axes, drawers.values()):
        draw(ax)
        ax.grid(True, lw=0.4, alpha=0.6)
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    # Fixed margins: tight_layout would draw the figure twice to measure it.
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.06, top=0.95 if title else 0.98, hspace=0.12)
    # The folder's own file names: replaced, but a symlink planted there is never followed.
    paths.append(save_figure(fig, folder / "overview.png", "", 110, inside=True))
    for name, draw in (drawers.items() if panels else ()):
        fig = _figure(figsize=(6.5, 2.8))
        ax = fig.subplots()
        draw(ax)
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.set_xlabel("time [s]")
        fig.tight_layout()
        paths.append(save_figure(fig, folder / f"{name}.png", "", 100, inside=True))
    return paths
