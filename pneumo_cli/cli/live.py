"""The live panel of ``pneumo run``: redrawn a few times per second by rich's own thread, reading
the latest values the loop appended; the loop does no work for it."""

from __future__ import annotations

import contextlib

from rich.live import Live
from rich.table import Table


def _latest(recorder, name: str) -> float:
    return recorder.latest(name)


def panel(recorder, budget, n_ticks: int, stats=None) -> Table:
    table = Table(title="pneumo run", show_header=False, title_justify="left", min_width=48)
    table.add_column("what", style="bold")
    table.add_column("value", justify="right")
    y_ref, y = _latest(recorder, "y_ref"), _latest(recorder, "y")
    table.add_row("time", f"{_latest(recorder, 't'):7.3f} s   ({recorder.count}/{n_ticks} ticks)")
    table.add_row("reference / position", f"{y_ref * 1e3:8.3f} / {y * 1e3:8.3f} mm")
    table.add_row("error", f"{(y_ref - y) * 1e3:+8.4f} mm")
    table.add_row("P_a / P_b", f"{_latest(recorder, 'pa') * 1e-6:6.4f} / {_latest(recorder, 'pb') * 1e-6:6.4f} MPa")
    table.add_row("u1 u2 u3 u4", " ".join(f"{_latest(recorder, f'u{i}'):4.2f}" for i in range(1, 5)) + " V")
    table.add_row("compute", f"{_latest(recorder, 'compute_us'):7.1f} µs  (budget {budget.limit_s * 1e6:.0f})")
    table.add_row("overruns", str(budget.overruns))
    if stats is not None:
        table.add_row("missed ticks", f"{stats.missed}  (worst lateness {stats.worst_late_s * 1e3:.2f} ms)")
    return table


def live_view(console):
    """A ``monitor`` for :func:`pneumo_cli.session.execute`."""

    def monitor(recorder, budget, n_ticks, stats=None):
        if not console.is_terminal:
            return contextlib.nullcontext()
        return Live(get_renderable=lambda: panel(recorder, budget, n_ticks, stats), console=console,
                    refresh_per_second=4, transient=True)

    return monitor
