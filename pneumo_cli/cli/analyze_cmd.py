"""`pneumo analyze …`: analyses of the loop that are not simulations (``linear``: margins with python-control)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, handled, info

app = typer.Typer(help="Analyse the closed loop without simulating it (linear: poles and margins).", no_args_is_help=True)

AtOpt = Annotated[Optional[str], typer.Option("--at", help="Operating point: the reference at this time of the trajectory (e.g. 0.5 s; default: halfway through its rise).")]
PositionOpt = Annotated[Optional[str], typer.Option("--position", help="Operating point: this position (e.g. 12.7 mm), with --velocity (default 0), the reference held there.")]
VelocityOpt = Annotated[Optional[str], typer.Option("--velocity", help="Operating point: this velocity (e.g. 20 mm/s), with --position.")]
StictionOpt = Annotated[str, typer.Option("--stiction", help="At v = 0: sliding (friction slope at v -> 0+, the viscous coefficient) or stuck (the piston held).")]
LatencyOpt = Annotated[int, typer.Option("--latency", help="Extra I/O latency in ticks, on top of the backend's (backend.sim.rig.latency_ticks).")]
ValveLagOpt = Annotated[Optional[str], typer.Option("--valve-lag", help="A first-order valve lag (e.g. 5 ms), in place of the backend's valve dynamics.")]
VaryOpt = Annotated[Optional[list[str]], typer.Option("--vary", help="Plant-only variants of one profile value, KEY=V1,V2,… as for pneumo tune (e.g. load.moving_mass=1.106,1.532,2.326); repeatable: all combinations.")]
PlotOpt = Annotated[Optional[Path], typer.Option("--plot", help="Write the position loop's Bode and Nyquist figures (PNG or SVG, matplotlib).")]


def _quantity(text: str | None, dim, option: str) -> float | None:
    from pneumo_cli import units
    from pneumo_cli.errors import PneumoError

    if text is None:
        return None
    try:
        return units.parse_quantity(text, dim)
    except units.UnitError as exc:
        raise PneumoError(f"{option} {text}: {exc}") from None


def _fmt(x: float, digits: int = 3) -> str:
    from pneumo_cli.units import format_number

    if x != x:
        return "—"
    return format_number(x, digits) if abs(x) != float("inf") else ("∞" if x > 0 else "-∞")


@app.command("linear")
@handled
def linear(
    profile: opt.ProfileOpt = "3sd-t",
    ctrl: opt.CtrlOpt = None,
    traj: opt.TrajOpt = None,
    gains: opt.GainsOpt = None,
    gain: opt.GainOpt = None,
    set_: opt.SetOpt = None,
    sensors: opt.SensorsOpt = None,
    at: AtOpt = None,
    position: PositionOpt = None,
    velocity: VelocityOpt = None,
    stiction: StictionOpt = "sliding",
    latency: LatencyOpt = 0,
    valve_lag: ValveLagOpt = None,
    vary: VaryOpt = None,
    plot: PlotOpt = None,
    as_json: opt.JsonOpt = False,
) -> None:
    """Linearise the sampled closed loop at an operating point and print its poles and margins.

    The plant, valves, sensor chain and controller of the run `pneumo sim` would build are
    linearised numerically at the loop's sample time into python-control state-space blocks; the
    loop is broken at the position measurement (and at each pressure measurement) for the gain,
    phase and delay margins, the crossover and the sensitivity peak. --vary gives one variant per
    value (plant-only, as in `pneumo tune`). Needs python-control: pip install 'pneumo[analysis]'.
    See docs/analysis.md.
    """
    from pneumo_cli import linear as lin
    from pneumo_cli import runfolder, units

    lin.require_control()
    if plot is not None:
        runfolder.check_file_option(plot, "--plot", create_parents=True)
    request = lin.LinearRequest(
        profile=profile, ctrl=ctrl, traj=traj, gains=gains, gain=opt.assignments(gain, "--gain"),
        set=opt.assignments(set_, "--set"), sensors=sensors, at_s=_quantity(at, units.TIME, "--at"),
        position_m=_quantity(position, units.LENGTH, "--position"), velocity_m_per_s=_quantity(velocity, units.VELOCITY, "--velocity"),
        stiction=stiction, extra_latency_ticks=latency, valve_lag_s=_quantity(valve_lag, units.TIME, "--valve-lag"), vary=list(vary or []),
    )
    if request.velocity_m_per_s is not None and request.position_m is None:
        from pneumo_cli.errors import PneumoError

        raise PneumoError("--velocity: give --position too (an operating point is a position and a velocity)")
    results = lin.analyze(request)
    if as_json:
        print(runfolder.strict_json({"variants": [r.as_dict() for r in results]}, indent=None))
    else:
        _print(results)
    if plot is not None:
        lin.plot(results, plot)
        if not as_json:
            info(f"wrote {plot}")


def _print(results) -> None:
    first = results[0].model.operating_point
    keys = ", ".join(results[0].set) if len(results[0].set) == 1 else "variant"
    table = Table(title=f"linear analysis, {keys} (plant only) at t = {_fmt(first.t_s)} s, y = {_fmt(first.y_m * 1e3)} mm, v = {_fmt(first.v_m_per_s * 1e3)} mm/s "
                        "(position loop broken at the position measurement)", title_justify="left")
    for column in ("variant", "stable", "GM dB", "PM °", "DM ms", "fc Hz", "f180 Hz", "|S|max", "max |z|", "at Hz"):
        table.add_column(column, justify="left" if column == "variant" else "right")
    for r in results:
        m = r.margins["position"]
        label = (str(next(iter(r.set.values()))) if len(r.set) == 1 else ", ".join(f"{k.split('.')[-1]}={v}" for k, v in r.set.items())) or "nominal"
        table.add_row(label, ("marginal" if r.marginal else "yes") if r.stable else "NO", _fmt(m.gain_margin_db), _fmt(m.phase_margin_deg), _fmt(m.delay_margin_s * 1e3),
                      _fmt(m.crossover_hz), _fmt(m.phase_crossover_hz), _fmt(m.sensitivity_peak), f"{r.spectral_radius:.4f}",
                      _fmt(r.least_stable_pole_hz))
    console.print(table)
    info("GM, PM, DM: gain, phase and delay margins (negative: unstable); fc: gain crossover; f180: phase crossover; "
         "|S|max: sensitivity peak; max |z|: the least stable closed-loop pole, at that frequency")
    for name in ("pressure_a", "pressure_b"):
        parts = []
        for r in results:
            m = r.margins[name]
            note = f" (L has {m.open_loop_unstable} unstable pole(s))" if m.open_loop_unstable else ""
            parts.append(f"{_fmt(m.gain_margin_db)} dB / {_fmt(m.phase_margin_deg)}° / {_fmt(m.delay_margin_s * 1e3)} ms{note}")
        info(f"{name} loop (gain / phase / delay margin): " + "; ".join(parts))
    if first.note:
        info(first.note)
