"""`pneumo identify sensors|valve|friction`: identify the plant from recordings (thesis chapter 3).

Thin commands over :mod:`pneumo_cli.identify`: each prints the identified values next to the
profile's current ones (a rich table, or ``--json``) and can write a YAML block ready to paste
into a profile (``--write PATH``).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from pneumo_cli import runfolder
from pneumo_cli.cli.context import console, handled, info
from pneumo_cli.errors import PneumoError

app = typer.Typer(
    help="Identify the plant from recordings: sensor calibration (3.2.2), valve flow (3.4), friction (3.5).",
    no_args_is_help=True,
)

ProfileOpt = Annotated[
    Optional[str],
    typer.Option("--profile", "-p", help="System profile to compare with (and for the geometry): a shipped name or a YAML path. Default: the first run's own profile, else 3sd-t."),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout (nothing else).")]
WriteOpt = Annotated[Optional[Path], typer.Option("--write", "-w", help="Write the identified values as a YAML profile block to this file.")]
RunsArg = Annotated[Optional[list[Path]], typer.Argument(help="Run folders (or log CSV files) of the experiment.", show_default=False)]
CutoffOpt = Annotated[float, typer.Option("--cutoff", help="Cut-off of the zero-phase Butterworth low-pass, Hz (tune it per data set, as the thesis does).")]
SignalsOpt = Annotated[str, typer.Option("--signals", help="auto, raw (sensor volts through the run's calibration), estimate (the loop's y, pa, pb) or true (a simulator's true state).")]
SimulateOpt = Annotated[bool, typer.Option("--simulate", help="First run the experiment on the simulator (a demo; the runs go to --out), then identify from it.")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="With --simulate: folder for the experiment's runs (default: a new folder under runs/).")]
SensorsOpt = Annotated[Optional[str], typer.Option("--sensors", help="With --simulate: sensors.mode of the simulated runs (ideal, observer, full: with noise).")]


def _g(x: float | None, digits: int = 4, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{digits}g}{unit}"


def _system(profile: str | None, first_run: Path | None = None):
    from pneumo_cli import identify

    return identify.resolve_system(profile, first_run)


def _emit(as_json: bool, payload: dict, table: Table) -> None:
    if as_json:
        print(runfolder.strict_json(payload, indent=None))  # NaN and inf as null: strict JSON
    else:
        console.print(table)


def _write(write: Path | None, block: dict, comment: str, as_json: bool) -> None:
    if write is None:
        return
    from pneumo_cli import identify

    path = identify.write_block(write, block, comment)
    if not as_json:
        info(f"wrote {path}")


def _stamp_folder(kind: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{stamp}-identify-{kind}"
    folder, n = base, 1
    while folder.exists():
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    return folder


def _check_outputs(out: Path | None, write: Path | None) -> None:
    """--out and --write are checked before any work starts."""
    from pneumo_cli import runfolder

    runfolder.check_folder_option(out, "--out", overwrite=None)
    runfolder.check_file_option(write, "--write", create_parents=True)


def _runs_or_simulate(runs: list[Path] | None, simulate: bool, what: str) -> list[Path]:
    if simulate and runs:
        raise PneumoError(f"identify {what}: give run folders or --simulate, not both")
    if not simulate and not runs:
        raise PneumoError(f"identify {what}: no runs given; expected run folders of a {what} experiment (or --simulate for a demo)")
    return list(runs or [])


# --------------------------------------------------------------------------------------------


@app.command("sensors")
@handled
def sensors(
    table_path: Annotated[Path, typer.Argument(metavar="TABLE", help="Calibration table (CSV): a reference column with a unit, e.g. 'gauge_pressure [MPa]', and one column per sensor in volts, e.g. 'pa [V]'.")],
    profile: Annotated[str, typer.Option("--profile", "-p", help="System profile to compare with: a shipped name or a YAML path.")] = "3sd-t",
    as_json: JsonOpt = False,
    write: WriteOpt = None,
) -> None:
    """Fit sensor calibrations (3.2.2): one straight line per sensor column, by least squares.

    Pressure offsets are gauge (the profile adds the atmospheric pressure, as eq. 3.2.1 does).
    """
    from pneumo_cli import identify

    _check_outputs(None, write)
    cal = identify.calibrate_sensors(table_path)
    system = _system(profile)
    unit, scale = cal.display_unit
    current = {}
    for key in ("pressure_a", "pressure_b"):
        c = getattr(system.sensors, key)
        current[key] = (c.gain_Pa_per_V, c.offset_Pa)
    current["position"] = (system.sensors.position.gain_m_per_V, system.sensors.position.offset_m)
    table = Table(title=f"sensor calibration 3.2.2 · {table_path} · {cal.reference}", title_justify="left")
    table.add_column("", style="bold")
    for s in cal.sensors:
        table.add_column(f"{s.column} → {s.key}", justify="right")
        table.add_column("profile", justify="right")
    payload = {"source": cal.source, "reference": cal.reference, "quantity": cal.quantity, "unit": unit, "profile": system.name, "sensors": []}
    rows: dict[str, list[str]] = {f"gain {unit}/V": [], f"offset {unit}": [], "R²": [], f"max residual {unit}": [], "points": []}
    for s in cal.sensors:
        gain_p, offset_p = current.get(s.key, (None, None))
        rows[f"gain {unit}/V"] += [f"{s.gain / scale:.5g}", _g(None if gain_p is None else gain_p / scale, 5)]
        rows[f"offset {unit}"] += [f"{s.offset / scale:.5g}", _g(None if offset_p is None else offset_p / scale, 5)]
        rows["R²"] += [f"{s.r2:.6f}", ""]
        rows[f"max residual {unit}"] += [f"{s.max_residual / scale:.3g}", ""]
        rows["points"] += [str(s.n), ""]
        payload["sensors"].append({
            "column": s.column, "key": s.key, "gain_SI_per_V": s.gain, "offset_SI": s.offset, "r2": s.r2,
            "max_residual_SI": s.max_residual, "rms_residual_SI": s.rms_residual, "n": s.n,
            "profile_gain_SI_per_V": gain_p, "profile_offset_SI": offset_p,
        })
    for name, cells in rows.items():
        table.add_row(name, *cells)
    _emit(as_json, payload, table)
    _write(write, identify.calibration_block(cal), f"pneumo identify sensors {table_path}\n3.2.1: gauge offsets, the profile adds P0", as_json)


# --------------------------------------------------------------------------------------------


@app.command("valve")
@handled
def valve(
    runs: RunsArg = None,
    valve_index: Annotated[int, typer.Option("--valve", help="Which valve: 1 charges A, 2 exhausts A, 3 charges B, 4 exhausts B.")] = 1,
    profile: ProfileOpt = None,
    cutoff: CutoffOpt = 40.0,
    pressure_step: Annotated[str, typer.Option("--pressure-step", help="Spacing of the pressure points the flow is interpolated at (3.4.2.2).")] = "10 kPa",
    signals: SignalsOpt = "auto",
    simulate: SimulateOpt = False,
    voltages: Annotated[Optional[str], typer.Option("--voltages", help="With --simulate: the step voltages, comma-separated (default 1.8,2,2.2,2.5,3,3.5,4,4.5,5).")] = None,
    out: OutOpt = None,
    sensors_mode: SensorsOpt = None,
    as_json: JsonOpt = False,
    write: WriteOpt = None,
) -> None:
    """Identify a valve's bipolynomial flow surface (3.4.1, 3.4.9) from a valve experiment.

    The experiment is one run per voltage with the piston held at an end stop: the valve stepped
    to the voltage, the chamber's other valve closed. The flow is eq. 3.4.2 (chamber volume over
    K·R·T times the derivative of the zero-phase-filtered pressure), interpolated at fixed pressure
    points, then fitted by linear least squares. RMSE is eq. 3.4.10.
    """
    from pneumo_cli import identify, units

    if valve_index not in (1, 2, 3, 4):
        raise PneumoError(f"--valve: {valve_index}; expected 1, 2, 3 or 4")
    try:
        step = units.parse_quantity(pressure_step, units.PRESSURE)
    except units.UnitError as exc:
        raise PneumoError(f"--pressure-step: {exc}") from None
    if not step > 0:
        raise PneumoError(f"--pressure-step: {pressure_step!r}; expected a positive pressure, e.g. 10 kPa")
    _check_outputs(out, write)
    folders = _runs_or_simulate(runs, simulate, "valve")
    if simulate:
        volts = identify.DEFAULT_VOLTAGES
        if voltages:
            try:
                volts = tuple(float(v) for v in voltages.split(",") if v.strip())
            except ValueError:
                raise PneumoError(f"--voltages: {voltages!r}; expected comma-separated numbers of volts, e.g. 2,3,4,5") from None
        target = out or _stamp_folder(f"valve{valve_index}")
        folders = identify.simulate_valve_experiment(target, valve_index, volts, profile or "3sd-t", sensors=sensors_mode)
        if not as_json:
            info(f"simulated {len(folders)} runs in {target}")
    system = _system(profile, folders[0])
    result = identify.identify_valve(folders, system, valve_index, cutoff_Hz=cutoff, pressure_step=step, signals=signals)
    valve_profile = system.valves.as_list[valve_index - 1]
    block = valve_profile.model_blocks.get("bipolynomial")
    current = list(block["coefficients"]) if block and "coefficients" in block else None
    current_cap = None
    if block and "max_flow" in block:
        current_cap = units.parse_quantity(block["max_flow"], units.MASS_FLOW)
    difference = None
    if current is not None:
        import numpy as np

        diff = identify.bipolynomial(result.coefficients, result.mesh.u, result.mesh.p) - identify.bipolynomial(current, result.mesh.u, result.mesh.p)
        difference = float(np.max(np.abs(diff)) / result.max_flow)
    table = Table(title=f"valve {valve_index} · bipolynomial 3.4.9 · {len(folders)} runs", title_justify="left")
    table.add_column("", style="bold")
    table.add_column("identified", justify="right")
    table.add_column(f"profile {system.name}", justify="right")
    for name, value, now in zip("abcdefghi", result.coefficients, current or [None] * 9):
        table.add_row(name, f"{value:.5g}", _g(now, 5))
    table.add_row("RMSE (3.4.10)", f"{result.rmse:.3g} kg/s", "")
    table.add_row("max flow, measured", f"{result.max_flow:.4g} kg/s", _g(valve_profile.max_flow_kg_per_s, 4, " kg/s"))
    table.add_row("max flow, fit", f"{result.fit_max_flow:.4g} kg/s", _g(current_cap, 4, " kg/s"))
    if difference is not None:
        table.add_row("max |fit − profile|", f"{100 * difference:.2f} % of max flow", "")
    table.add_row("mesh", f"{result.mesh.u.size} points", "")
    table.add_row("voltages", f"{len(result.voltages)}: {result.voltages[0]:g}–{result.voltages[-1]:g} V", "")
    table.add_row("pressures", f"{result.pressure_range[0] / 1e6:.3f}–{result.pressure_range[1] / 1e6:.3f} MPa", "")
    payload = {
        "valve": valve_index, "coefficients": result.coefficients, "rmse_kg_per_s": result.rmse,
        "max_flow_kg_per_s": result.max_flow, "fit_max_flow_kg_per_s": result.fit_max_flow,
        "voltages_V": result.voltages, "pressure_range_Pa": list(result.pressure_range), "mesh_points": int(result.mesh.u.size),
        "runs": [str(f) for f in folders], "profile": system.name, "profile_coefficients": current,
        "profile_max_flow_kg_per_s": valve_profile.max_flow_kg_per_s, "max_difference_fraction": difference,
    }
    _emit(as_json, payload, table)
    _write(write, identify.valve_block(result), f"pneumo identify valve --valve {valve_index}: {len(folders)} runs\n3.4.9: u in V, P in Pa, flow in kg/s", as_json)


# --------------------------------------------------------------------------------------------


@app.command("friction")
@handled
def friction(
    runs: RunsArg = None,
    profile: ProfileOpt = None,
    cutoff: CutoffOpt = 40.0,
    signals: SignalsOpt = "auto",
    simulate: SimulateOpt = False,
    out: OutOpt = None,
    sensors_mode: SensorsOpt = None,
    as_json: JsonOpt = False,
    write: WriteOpt = None,
) -> None:
    """Identify the Stribeck friction Fc, Fs, Fv, vs (3.5.1) from open-loop runs (3.5).

    Friction samples by eq. 3.5.3 on zero-phase-filtered signals with central-difference velocity
    and acceleration (sliding, away from the end stops), averaged in velocity bins (finer below
    0.01 m/s), then fitted by nonlinear least squares on both signs of velocity.
    """
    from pneumo_cli import identify

    _check_outputs(out, write)
    folders = _runs_or_simulate(runs, simulate, "friction")
    if simulate:
        target = out or _stamp_folder("friction")
        folders = identify.simulate_friction_experiment(target, profile or "3sd-t", sensors=sensors_mode)
        if not as_json:
            info(f"simulated {len(folders)} runs in {target}")
    system = _system(profile, folders[0])
    from pneumo_cli.physics import PlantConstants

    result = identify.identify_friction(folders, PlantConstants(system), cutoff_Hz=cutoff, system=system, signals=signals)
    f = system.friction
    current = (f.coulomb_N, f.static_N, f.viscous_N_s_per_m, f.stribeck_velocity_m_per_s)
    table = Table(title=f"friction · Stribeck 3.5.1 · {len(folders)} runs", title_justify="left")
    table.add_column("", style="bold")
    table.add_column("identified", justify="right")
    table.add_column("initial guess", justify="right")
    table.add_column(f"profile {system.name}", justify="right")
    names = (("Fc coulomb", "N"), ("Fs static", "N"), ("Fv viscous", "N·s/m"), ("vs stribeck_velocity", "m/s"))
    for (name, unit), value, guess, now in zip(names, result.as_tuple(), result.initial, current):
        table.add_row(name, f"{value:.4g} {unit}", f"{guess:.3g} {unit}", f"{now:.4g} {unit}")
    table.add_row("fit RMSE", f"{result.rmse:.3g} N", "", "")
    speeds = abs(result.map.v)
    table.add_row("velocity bins", str(result.map.v.size), "", "")
    table.add_row("speeds", f"{speeds.min():.3g}–{speeds.max():.3g} m/s", "", "")
    table.add_row("samples", str(result.n_samples), "", "")
    payload = {
        "coulomb_N": result.coulomb, "static_N": result.static, "viscous_N_s_per_m": result.viscous,
        "stribeck_velocity_m_per_s": result.stribeck_velocity, "rmse_N": result.rmse,
        "initial_guess": list(result.initial), "bins": int(result.map.v.size), "samples": result.n_samples,
        "converged": result.success, "runs": [str(p) for p in folders], "profile": system.name,
        "profile_values": {"coulomb_N": current[0], "static_N": current[1], "viscous_N_s_per_m": current[2], "stribeck_velocity_m_per_s": current[3]},
    }
    _emit(as_json, payload, table)
    _write(write, identify.friction_block(result), f"pneumo identify friction: {len(folders)} runs\n3.5.1: keep the profile's model and stick_velocity", as_json)
