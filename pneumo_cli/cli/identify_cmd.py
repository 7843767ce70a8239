"""`pneumo identify sensors|valve|friction`: identify the plant from recordings (thesis chapter 3).

Thin commands over :mod:`pneumo_cli.identify`: each prints the identified values next to the
profile's current ones (a rich table, or ``--json``) and can write them as a profile overlay
(``--write PATH``: ``extends: <the profile>`` plus the identified keys) that loads as it stands.
The recording format is in ``docs/identification.md``.
"""

from __future__ import annotations

import datetime as _dt
import math
import sys
from pathlib import Path
from typing import Annotated, Any, Iterable, Iterator, Optional, Sequence

import typer
from rich.table import Table

from pneumo_cli import runfolder
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, handled, info
from pneumo_cli.errors import PneumoError
from pneumo_cli.profiles.schema import SystemProfile
from pneumo_cli.identify.text import signed_number
from pneumo_cli.units import format_number

app = typer.Typer(
    help="Identify the plant from recordings: sensor calibration (3.2.2), valve flow (3.4), friction (3.5).",
    no_args_is_help=True,
)

ProfileOpt = Annotated[
    Optional[str],
    typer.Option("--profile", "-p", help="System profile to compare with (and for the geometry): a shipped name or a YAML path. Default: the first run's own profile, else 3sd-t."),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout (nothing else).")]
WriteOpt = Annotated[Optional[Path], typer.Option("--write", "-w", help="Write a profile overlay to this file: 'extends: PROFILE' plus the identified values (never over the input).")]
RunsArg = Annotated[Optional[list[Path]], typer.Argument(help="Recordings: run folders, or CSV files with units in the header (t [s], u1..u4 [V], y [mm], pa_abs/pa_gauge [kPa] or raw pa [V]); see docs/identification.md.", show_default=False)]
SkipOpt = Annotated[bool, typer.Option("--skip-bad-rows", help="Skip malformed rows of a recording (and say how many) instead of refusing the file.")]
BackendOpt = Annotated[Optional[str], typer.Option("--backend", help="Run the experiment on this backend (sim, nidaqmx, ...) through the run loop, then identify from it.")]
PlotOpt = Annotated[Optional[Path], typer.Option("--plot", help="Write a plot (PNG) of the measured data and the fit.")]
CutoffOpt = Annotated[Optional[float], typer.Option("--cutoff", help="Cut-off of the zero-phase Butterworth low-pass, Hz (default 25 for valves, 40 for friction; see docs/identification.md).")]
SignalsOpt = Annotated[str, typer.Option("--signals", help="auto, raw (sensor volts through the run's calibration), estimate (the loop's y, pa, pb) or true (a simulator's true state).")]
SimulateOpt = Annotated[bool, typer.Option("--simulate", help="First run the experiment on the simulator (a demo; the runs go to --out), then identify from it.")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="With --simulate or --backend: folder for the experiment's runs (default: a new folder under runs/).")]
SensorsOpt = Annotated[Optional[str], typer.Option("--sensors", help="With --simulate or --backend: sensors.mode of the runs (ideal, observer, full: with noise).")]


def _system(profile: str | None, first_run: Path | None = None) -> SystemProfile:
    from pneumo_cli import identify

    return identify.resolve_system(profile, first_run)


def _emit(as_json: bool, payload: dict, table: Table) -> None:
    if as_json:
        print(runfolder.strict_json(payload, indent=None))  # NaN and inf as null: strict JSON
    else:
        console.print(table)


def _write(write: Path | None, base: str, block: dict, comment: str, as_json: bool, inputs: Sequence[str | Path] = (),
           overwrite: bool = False) -> None:
    if write is None:
        return
    from pneumo_cli import identify

    path, name = identify.write_overlay(write, base, block, comment, inputs, overwrite=overwrite)
    if not as_json:
        info(f"wrote {path} (extends {base}; named {name})")


def _base(profile: str | None, runs: Sequence[Path]) -> str:
    """The profile the overlay extends: --profile, else the first run folder's own profile, else 3sd-t."""
    if profile:
        return profile
    first = Path(runs[0]) if runs else None
    if first is not None:
        folder = first if first.is_dir() else first.parent
        if (folder / "profile.yaml").is_file():
            return str(folder / "profile.yaml")
    return "3sd-t"


def _warn(lines: Iterable[str], as_json: bool) -> None:
    if not as_json:
        for line in lines:
            info(f"warning: {line}")


def _stamp_folder(kind: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{stamp}-identify-{kind}"
    folder, n = base, 1
    while folder.exists():
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    return folder


def _check_outputs(out: Path | None, write: Path | None, overwrite: bool = False, plot: Path | None = None,
                   table: Path | None = None) -> None:
    """--out, --write, --plot (and a measured table) are checked before any work starts."""
    from pneumo_cli import runfolder

    runfolder.check_folder_option(out, "--out", overwrite=None)
    runfolder.check_file_option(write, "--write", overwrite=overwrite, create_parents=True)
    runfolder.check_file_option(plot, "--plot", overwrite=overwrite, create_parents=True)
    runfolder.check_file_option(table, "TABLE", overwrite=overwrite, create_parents=True)


def _runs_or_simulate(runs: list[Path] | None, simulate: bool, what: str) -> list[Path]:
    if simulate and runs:
        raise PneumoError(f"identify {what}: give run folders or --simulate, not both")
    if not simulate and not runs:
        raise PneumoError(f"identify {what}: no runs given; expected run folders of a {what} experiment (or --simulate for a demo)")
    return list(runs or [])


def _stdin_is_terminal() -> bool:
    stdin = sys.stdin
    try:
        return stdin is not None and not stdin.closed and stdin.isatty()
    except (OSError, ValueError):
        return False


def _measure_table(table_path: Path | None, profile: str, backend_name: str, quantity: str, readings: int, overwrite: bool = False) -> Path:
    """Prompt for reference points on stdin, average the backend's raw readings at each, write the table."""
    from pneumo_cli import identify, units
    from pneumo_cli.build import build_backend, check_system
    from pneumo_cli.profiles import loader

    if quantity not in ("pressure", "position"):
        raise PneumoError(f"--quantity: {quantity!r}; expected pressure or position")
    if not _stdin_is_terminal():  # each reading waits for someone to set the reference: no script can
        raise PneumoError(f"calibrate sensors --backend {backend_name}: asks for each reference on a terminal, and stdin is "
                          "not one (closed, a file or a pipe); run it in a terminal, or write the table yourself "
                          "and give it: pneumo calibrate sensors TABLE.csv")
    dim, example = (units.PRESSURE, "0.2 MPa") if quantity == "pressure" else (units.LENGTH, "5 mm")
    system, source = loader.load_system(profile, [("backend.name", backend_name)])
    check_system(system, source)
    device = build_backend(system, None, None, source)
    target = table_path or _stamp_folder("calibration") / f"{quantity}.csv"

    def ask() -> Iterator[float]:
        n = 0
        while True:
            text = typer.prompt(f"reference {n + 1} ({'gauge pressure' if quantity == 'pressure' else 'position'}, e.g. {example}; empty to finish)",
                                default="", show_default=False, err=True).strip()
            if not text:
                return
            try:
                value = units.parse_quantity(text, dim)
            except units.UnitError as exc:
                info(f"not read: {exc}; try again")
                continue
            n += 1
            yield value

    device.open()
    try:
        references, means = identify.read_sensor_points(device, ask(), quantity, readings)
    finally:
        device.close()
    return identify.write_calibration_table(target, quantity, references, means,
                                            f"measured with pneumo calibrate sensors --backend {backend_name}: the mean of {readings} readings per point",
                                            overwrite=overwrite)


# --------------------------------------------------------------------------------------------


@app.command("sensors")
@handled
def sensors(
    table_path: Annotated[Optional[Path], typer.Argument(metavar="TABLE", help="Calibration table (CSV): a reference column with a unit, e.g. 'gauge_pressure [MPa]', and one column per sensor in volts, e.g. 'pa [V]'. With --backend: where to write the measured table.", show_default=False)] = None,
    profile: Annotated[str, typer.Option("--profile", "-p", help="System profile to compare with: a shipped name or a YAML path.")] = "3sd-t",
    backend: Annotated[Optional[str], typer.Option("--backend", help="Measure the table on this backend (sim, nidaqmx, ...): for each reference point you set, the mean of --readings raw readings.")] = None,
    quantity: Annotated[str, typer.Option("--quantity", help="With --backend: pressure (both chamber sensors against a gauge pressure) or position (the LVDT against gauge blocks).")] = "pressure",
    readings: Annotated[int, typer.Option("--readings", help="With --backend: readings averaged per point (3.2.2: 1000).")] = 1000,
    as_json: JsonOpt = False,
    write: WriteOpt = None,
    overwrite: opt.ReplaceOpt = False,
) -> None:
    """Fit sensor calibrations (3.2.2): one straight line per sensor column, by least squares.

    Pressure offsets are gauge (the profile adds the atmospheric pressure, as eq. 3.2.1 does). With
    --backend the table is measured first, interactively: set each reference (a tank's gauge
    pressure, a gauge block), type its value with a unit (e.g. '0.2 MPa', '5 mm'), an empty line ends.
    """
    from pneumo_cli import identify

    _check_outputs(None, write, overwrite, table=table_path if backend is not None else None)
    if backend is not None:
        table_path = _measure_table(table_path, profile, backend, quantity, readings, overwrite)
    elif table_path is None:
        raise PneumoError("calibrate sensors: no table given; expected a calibration table (CSV), or --backend to measure one")
    system = _system(profile)
    cal = identify.calibrate_sensors(table_path, rail_V=identify.adc_rail_V(system.sensors.noise))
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
    payload: dict[str, Any] = {"source": cal.source, "reference": cal.reference, "quantity": cal.quantity, "unit": unit, "profile": system.name, "sensors": []}
    rows: dict[str, list[str]] = {f"gain {unit}/V": [], f"offset {unit}": [], "R²": [], f"max residual {unit}": [], "points": []}
    for s in cal.sensors:
        gain_p, offset_p = current.get(s.key, (None, None))
        rows[f"gain {unit}/V"] += [format_number(s.gain / scale, 5), format_number(None if gain_p is None else gain_p / scale, 5)]
        rows[f"offset {unit}"] += [format_number(s.offset / scale, 5), format_number(None if offset_p is None else offset_p / scale, 5)]
        rows["R²"] += [format_number(s.r2, 6, fixed=True), ""]
        rows[f"max residual {unit}"] += [format_number(s.max_residual / scale, 3), ""]
        rows["points"] += [str(s.n), ""]
        payload["sensors"].append({
            "column": s.column, "key": s.key, "gain_SI_per_V": s.gain, "offset_SI": s.offset, "r2": s.r2,
            "max_residual_SI": s.max_residual, "rms_residual_SI": s.rms_residual, "n": s.n,
            "profile_gain_SI_per_V": gain_p, "profile_offset_SI": offset_p,
        })
    for name, cells in rows.items():
        table.add_row(name, *cells)
    points = Table(title="residual per point (reference − fit)", title_justify="left")
    points.add_column("line", justify="right")
    points.add_column(f"reference {unit}", justify="right")
    for s in cal.sensors:
        points.add_column(f"{s.column} {unit}", justify="right")
    for k, (line, ref) in enumerate(zip(cal.lines, cal.reference_values)):
        cells = ["pinned" if math.isnan(s.residuals[k]) else signed_number(s.residuals[k] / scale, 3) for s in cal.sensors]
        points.add_row(str(line), format_number(ref / scale, 4), *cells)
    for s, entry in zip(cal.sensors, payload["sensors"]):
        entry["residuals_SI"] = s.residuals
        entry["flags"] = s.flags
    payload["lines"] = cal.lines
    _emit(as_json, payload, table)
    if not as_json:
        console.print(points)
    _warn([f"{s.column}: {flag}" for s in cal.sensors for flag in s.flags], as_json)
    what = ("3.2.1: pressure lines, gauge offsets (the sensor chain adds P0)" if cal.quantity == "pressure"
            else "3.2.2: position lines, offsets in metres")
    _write(write, profile, identify.calibration_block(cal), f"pneumo calibrate sensors {table_path}\n{what}", as_json, [table_path],
           overwrite)


# --------------------------------------------------------------------------------------------


@app.command("valve")
@handled
def valve(
    runs: RunsArg = None,
    valve_index: Annotated[int, typer.Option("--valve", help="Which valve: 1 charges A, 2 exhausts A, 3 charges B, 4 exhausts B.")] = 1,
    profile: ProfileOpt = None,
    cutoff: CutoffOpt = None,
    pressure_step: Annotated[str, typer.Option("--pressure-step", help="Spacing of the pressure points the flow is interpolated at (3.4.2.2).")] = "10 kPa",
    signals: SignalsOpt = "auto",
    simulate: SimulateOpt = False,
    backend: BackendOpt = None,
    voltages: Annotated[Optional[str], typer.Option("--voltages", help="With --simulate/--backend: the step voltages, comma-separated (default 1.8,2,2.2,2.5,3,3.5,4,4.5,5).")] = None,
    out: OutOpt = None,
    sensors_mode: SensorsOpt = None,
    skip_bad_rows: SkipOpt = False,
    plot: PlotOpt = None,
    overwrite: opt.ReplaceOpt = False,
    as_json: JsonOpt = False,
    write: WriteOpt = None,
) -> None:
    """Identify a valve's flow (3.4.1–3.4.2): bipolynomial (3.4.9) and sectional (3.4.5–3.4.8) fits.

    The experiment is one recording per voltage with the piston held at an end stop: the valve
    stepped to the voltage, the chamber's other valve closed. The flow is eq. 3.4.2 (chamber volume
    over K·R·T times the derivative of the zero-phase-filtered pressure), interpolated at fixed
    pressure points. Each model is capped at the measured maximum flow and evaluated as the valve
    model plugin evaluates it; the table compares them as Tables 3.4.1–3.4.2 do.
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
    _check_outputs(out, write, overwrite, plot)
    folders = _runs_or_simulate(runs, simulate or backend is not None, "valve")
    if simulate or backend is not None:
        volts: tuple[float, ...] = identify.DEFAULT_VOLTAGES
        if voltages:
            try:
                volts = tuple(float(v) for v in voltages.split(",") if v.strip())
            except ValueError:
                raise PneumoError(f"--voltages: {voltages!r}; expected comma-separated numbers of volts, e.g. 2,3,4,5") from None
        target = out or _stamp_folder(f"valve{valve_index}")
        experiment = identify.ValveExperiment(target, profile or "3sd-t", sensors=sensors_mode, backend=backend, valve=valve_index, voltages=volts)
        folders = identify.simulate_valve_experiment(experiment)
        if not as_json:
            info(f"ran {len(folders)} runs in {target}")
    system = _system(profile, folders[0])
    result = identify.identify_valve(identify.ValveRequest(folders, system, valve_index, cutoff_Hz=cutoff or 25.0, pressure_step=step,
                                                           signals=signals, skip_bad_rows=skip_bad_rows))
    valve_profile = system.valves.as_list[valve_index - 1]
    table = Table(title=f"valve {valve_index} · {len(folders)} recordings · Tables 3.4.1–3.4.2", title_justify="left")
    table.add_column("", style="bold")
    table.add_column("measurement", justify="right")
    for name in result.models:
        table.add_column(name, justify="right")
    table.add_column(f"profile {system.name}", justify="right")
    models = list(result.models.values())
    table.add_row("RMSE (3.4.10) 1e-5 kg/s", "", *[format_number(m.rmse * 1e5, 3) for m in models], "")
    table.add_row("max flow 1e-4 kg/s", format_number(result.max_flow * 1e4, 4),
                  *[f"{format_number(m.max_flow * 1e4, 4)} ({format_number(100 * m.max_error, 2, '%', fixed=True)})" for m in models],
                  format_number(valve_profile.max_flow_kg_per_s * 1e4, 4))
    table.add_row("voltages", f"{len(result.voltages)}: {format_number(result.voltages[0], 6)}–{format_number(result.voltages[-1], 6)} V", *[""] * len(models), "")
    table.add_row("pressures", f"{format_number(result.pressure_range[0] / 1e6, 3, fixed=True)}–{format_number(result.pressure_range[1] / 1e6, 3, fixed=True)} MPa", *[""] * len(models), "")
    table.add_row("mesh points", str(result.mesh.u.size), *[""] * len(models), "")
    coefficients = Table(title="bipolynomial 3.4.9 (u in V, P in Pa, flow in kg/s)", title_justify="left")
    coefficients.add_column("", style="bold")
    coefficients.add_column("identified", justify="right")
    coefficients.add_column(f"profile {system.name}", justify="right")
    block = valve_profile.model_blocks.get("bipolynomial")
    current = list(block["coefficients"]) if block and "coefficients" in block else None
    for name, value, now in zip("abcdefghi", result.coefficients, current or [None] * 9):
        coefficients.add_row(name, format_number(value, 5), format_number(now, 5))
    payload: dict[str, Any] = {
        "valve": valve_index, "coefficients": result.coefficients, "rmse_kg_per_s": result.rmse,
        "max_flow_kg_per_s": result.max_flow, "fit_max_flow_kg_per_s": result.fit_max_flow,
        "models": {name: {"rmse_kg_per_s": m.rmse, "max_flow_kg_per_s": m.max_flow, "max_error_fraction": m.max_error, "block": m.block, "written": m.complete}
                   for name, m in result.models.items()},
        "voltages_V": result.voltages, "pressure_range_Pa": list(result.pressure_range), "mesh_points": int(result.mesh.u.size),
        "warnings": result.warnings, "notes": result.notes,
        "runs": [str(f) for f in folders], "profile": system.name, "profile_coefficients": current,
        "profile_max_flow_kg_per_s": valve_profile.max_flow_kg_per_s,
    }
    _emit(as_json, payload, table)
    if not as_json:
        console.print(coefficients)
    _warn(result.notes + result.warnings, as_json)
    if plot is not None:
        identify.plot_valve(result, plot, overwrite)
        if not as_json:
            info(f"wrote {plot}")
    _write(write, _base(profile, folders), identify.valve_block(result),
           f"pneumo identify valve --valve {valve_index}: {len(folders)} recordings\n3.4.9: u in V, P in Pa, flow in kg/s; max_flow: the measured maximum", as_json, folders, overwrite)


# --------------------------------------------------------------------------------------------


@app.command("friction")
@handled
def friction(
    runs: RunsArg = None,
    profile: ProfileOpt = None,
    cutoff: CutoffOpt = None,
    signals: SignalsOpt = "auto",
    simulate: SimulateOpt = False,
    backend: BackendOpt = None,
    out: OutOpt = None,
    sensors_mode: SensorsOpt = None,
    skip_bad_rows: SkipOpt = False,
    force: Annotated[bool, typer.Option("--force", help="Accept (exit 0) and write a degenerate result: vs at a bound, no Stribeck hump, Fs extrapolated.")] = False,
    plot: PlotOpt = None,
    overwrite: opt.ReplaceOpt = False,
    as_json: JsonOpt = False,
    write: WriteOpt = None,
) -> None:
    """Identify the Stribeck friction Fc, Fs, Fv, vs (3.5.1) from runs where the piston slides.

    Open-loop runs (3.5) and closed-loop constant-velocity runs (6.3(1)) alike: friction by eq.
    3.5.3 on zero-phase-filtered signals, clear of end stops, sticks and reversals; the median per
    velocity bin (finer below 0.01 m/s) and at breakaways; a bounded weighted least-squares fit with
    standard errors. A degenerate result (vs at a bound or uncertain by more than 25 %, no Stribeck
    hump, vs moved by more than 25 % by the cut-off) exits 1 unless --force. The fit is repeated at
    0.7× and 1.4× the cut-off to show how much it matters.
    """
    from pneumo_cli import identify

    _check_outputs(out, write, overwrite, plot)
    folders = _runs_or_simulate(runs, simulate or backend is not None, "friction")
    if simulate or backend is not None:
        target = out or _stamp_folder("friction")
        folders = identify.simulate_friction_experiment(identify.FrictionExperiment(target, profile or "3sd-t", sensors=sensors_mode, backend=backend))
        if not as_json:
            info(f"ran {len(folders)} runs in {target}")
    system = _system(profile, folders[0])
    from pneumo_cli.physics import PlantConstants

    constants = PlantConstants(system)
    cut = cutoff or 40.0
    recordings = [identify.load_recording(f, system, signals, skip_bad_rows) for f in folders]
    request = identify.FrictionRequest(recordings, system, constants, identify.FrictionSampling(cutoff_Hz=cut))
    result = identify.identify_friction(request)
    spread: dict[float, tuple[float, float, float, float] | None] = {}
    for factor in (0.7, 1.4):
        try:
            spread[cut * factor] = identify.identify_friction(request.at_cutoff(cut * factor)).as_tuple()
        except PneumoError:
            spread[cut * factor] = None
    for c, shifted in spread.items():
        # A result the cut-off moves this much is the filter's, not the data's.
        if shifted is not None and abs(shifted[3] / result.stribeck_velocity - 1.0) > 0.25:
            change = signed_number(100 * (shifted[3] / result.stribeck_velocity - 1), 0, "%", fixed=True)
            result.problems.append(f"vs moves to {format_number(shifted[3], 3)} m/s at a {format_number(c, 3)} Hz cut-off ({change})")
    f = system.friction
    current = (f.coulomb_N, f.static_N, f.viscous_N_s_per_m, f.stribeck_velocity_m_per_s)
    table = Table(title=f"friction · Stribeck 3.5.1 · {len(folders)} runs · cut-off {format_number(cut, 6)} Hz", title_justify="left")
    table.add_column("", style="bold")
    table.add_column("identified ± std. error", justify="right")
    for c in spread:
        table.add_column(f"at {format_number(c, 3)} Hz", justify="right")
    table.add_column(f"profile {system.name}", justify="right")
    names = (("Fc coulomb", "N"), ("Fs static", "N"), ("Fv viscous", "N·s/m"), ("vs stribeck_velocity", "m/s"))
    for k, ((name, unit), value, error, now) in enumerate(zip(names, result.as_tuple(), result.errors, current)):
        others = [("—" if s is None else format_number(s[k], 4)) for s in spread.values()]
        table.add_row(name, f"{format_number(value, 4)} ± {format_number(error, 2, unit)}", *others, format_number(now, 4, unit))
    table.add_row("fit RMSE", format_number(result.rmse, 3, "N"), *[""] * len(spread), "")
    speeds = abs(result.map.v)
    table.add_row("velocity bins", f"{result.map.v.size} ({result.map.kind.count('breakaway')} breakaway)", *[""] * len(spread), "")
    table.add_row("speeds", f"{format_number(speeds.min(), 3)}–{format_number(speeds.max(), 3)} m/s", *[""] * len(spread), "")
    table.add_row("samples", str(result.n_samples), *[""] * len(spread), "")
    notes = [f"{r.source}: {n}" for r in recordings for n in r.notes]
    payload: dict[str, Any] = {
        "coulomb_N": result.coulomb, "static_N": result.static, "viscous_N_s_per_m": result.viscous,
        "stribeck_velocity_m_per_s": result.stribeck_velocity, "rmse_N": result.rmse,
        "standard_errors": dict(zip(("coulomb_N", "static_N", "viscous_N_s_per_m", "stribeck_velocity_m_per_s"), result.errors)),
        "initial_guess": list(result.initial), "bins": int(result.map.v.size), "samples": result.n_samples,
        "converged": result.success, "degenerate": result.degenerate, "problems": result.problems, "cutoff_Hz": cut,
        "cutoff_sensitivity": {f"{c:g}": s for c, s in spread.items()}, "notes": notes,
        "runs": [str(p) for p in folders], "profile": system.name,
        "profile_values": {"coulomb_N": current[0], "static_N": current[1], "viscous_N_s_per_m": current[2], "stribeck_velocity_m_per_s": current[3]},
    }
    _emit(as_json, payload, table)
    _warn(notes, as_json)
    if plot is not None:
        identify.plot_friction(result, plot, overwrite)
        if not as_json:
            info(f"wrote {plot}")
    if result.degenerate and not force:
        raise PneumoError(f"friction fit is degenerate: {'; '.join(result.problems)} (--force accepts it)")
    _write(write, _base(profile, folders), identify.friction_block(result),
           f"pneumo identify friction: {len(folders)} runs\n3.5.1 Stribeck parameters (Fc, Fs, Fv, vs); friction.model and stick_velocity stay the base's", as_json, folders, overwrite)


#: The rig facts `identify twin` sets on every cell unless told otherwise (the I/O, not fitted):
#: a first-order valve lag whose time constant is fitted, one tick of I/O latency, a 12-bit DAC.
TWIN_FIXED = ("backend.sim.rig.valve_dynamics.order=1", "backend.sim.rig.latency_ticks=1",
              "backend.sim.rig.dac.bits=12", "backend.sim.rig.dac.range=10 V")


@app.command("twin")
@handled
def twin(
    experiments: Annotated[str, typer.Argument(help="Experiment statistics: a YAML path, or a shipped name (thesis).", show_default=False)],
    fit_on: Annotated[list[str], typer.Option("--fit-on", help="Fit on these tables (or experiment ids); every other experiment is predicted, never fitted.")],
    profile: Annotated[Optional[str], typer.Option("--profile", "-p", help="Run every experiment on this profile instead of each one's `system:`.")] = None,
    param: Annotated[Optional[list[str]], typer.Option("--param", help="A fitted value KEY=LOW:HIGH[:START] (KEY under backend.sim.rig. may omit that prefix); default: valve_dynamics.time_constant, friction.scale, friction.spread.")] = None,
    fixed: Annotated[Optional[list[str]], typer.Option("--set", help="A rig value set on every experiment, not fitted (KEY=VALUE); default: " + ", ".join(TWIN_FIXED) + ".")] = None,
    seeds: Annotated[int, typer.Option("--seeds", min=1, max=50, help="Repeats of each experiment (noise and friction seeds 0..N-1; the same for every candidate).")] = 5,
    budget: Annotated[int, typer.Option("--budget", min=1, max=10000, help="Most evaluations of the fit's search.")] = 40,
    executor: Annotated[Optional[str], typer.Option("--executor", "-e", help="Where the runs go: local (every core, the default), local:N, serial, or dask://HOST:PORT.")] = None,
    write: WriteOpt = None,
    overwrite: opt.ReplaceOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Fit the rig-grade twin's plant-only effects to a rig's closed-loop experiment statistics, and predict the rest."""
    import sys

    from pneumo_cli.batch import make_executor, run_batch
    from pneumo_cli.identify import twin as twins
    from pneumo_cli.profiles.loader import parse_assignment

    table, source = twins.load_experiments(experiments)
    parameters = tuple(twins.parse_parameter(p) for p in param) if param else twins.DEFAULT_PARAMETERS
    fixed_values = dict(parse_assignment(text) for text in (fixed if fixed is not None else TWIN_FIXED))
    if write is not None:
        runfolder.check_output(write, "--write", overwrite)
    systems = sorted({c.system or table.system or "" for c in table.experiments
                      if c.table in fit_on or c.id in fit_on})
    base = profile or (systems[0] if len(systems) == 1 else None)
    if profile and len(systems) != 1:
        raise PneumoError(f"--profile {profile}: the fitted experiments span several systems ({', '.join(systems)})")
    profiles = {systems[0]: profile} if profile else {}
    pool = make_executor(executor)

    def run(specs):
        fixed_specs = [_with_fixed(s, fixed_values) for s in specs]
        return run_batch(fixed_specs, pool)

    def progress(n, values, cost):
        if not as_json:
            shown = ", ".join(f"{key.rsplit('.', 2)[-2] + '.' + key.rsplit('.', 1)[-1]} {value:.4g}" for key, value in values.items())
            info(f"evaluation {n}: cost {cost:.4g} ({shown})")

    try:
        result = twins.fit(table, fit_on, profiles, parameters, range(seeds), budget, run, progress)
    finally:
        pool.close()
    result.base = base or ""
    payload = result.to_dict()
    payload["fixed"] = fixed_values
    if as_json:
        print(runfolder.strict_json(payload, indent=None))
    else:
        console.print(_twin_table(result, source))
    if write is not None:
        if base is None:
            raise PneumoError("--write: the fitted experiments span several systems; give --profile for the overlay to extend")
        command = "pneumo identify twin " + " ".join(sys.argv[3:]) if len(sys.argv) > 3 else "pneumo identify twin"
        path = twins.write_overlay(write, result, Path(write).stem, source, command, fixed_values, table.sensors, overwrite)
        if not as_json:
            info(f"wrote {path} (extends {base})")


def _with_fixed(spec, fixed: dict):
    import dataclasses

    return dataclasses.replace(spec, set=tuple(fixed.items()) + tuple(spec.set))


def _twin_table(result, source: str) -> Table:
    table = Table(title=f"identify twin · fitted on {', '.join(result.fit_on)} of {source} · {len(result.seeds)} seeds a cell")
    table.add_column("experiment", no_wrap=True)
    for column in ("", "rig RMSE mm", "ours mm", "ratio", "rig / ours", "flag"):
        table.add_column(column, no_wrap=True)
    for cell in result.cells:
        c = cell.cell
        rig = f"{format_number(c.mean_mm)} ± {format_number(c.sd_mm)}" if c.status == "ok" else "unstable"
        ours = f"{format_number(cell.mean_mm)} ± {format_number(cell.sd_mm)}" if cell.mean_mm is not None else "—"
        flag = ("STATUS" if cell.status != c.status else "!" if cell.flag else "") + (" ±2sd" if cell.within_2sd else "")
        table.add_row(c.id, "fit" if cell.fitted else "predicted", rig, ours, format_number(cell.ratio, 3),
                      f"{c.status} / {cell.status}", flag)
    for p in result.parameters:
        se = result.standard_errors[p.key]
        table.caption = (table.caption + "\n" if table.caption else "") + (
            f"{p.name} = {result.values[p.key]:.4g}" + (f" ± {se:.2g}" if se is not None else " (no standard error)"))
    return table
