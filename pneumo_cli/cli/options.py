"""Options shared by every running command (sim, run, tune, report), defined once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pneumo_cli.profiles.loader import parse_assignment

ProfileOpt = Annotated[str, typer.Option("--profile", "-p", help="A shipped system profile by name (e.g. 3sd-t) or a YAML file by path.")]
CtrlOpt = Annotated[Optional[str], typer.Option("--ctrl", "-c", help="Controller plugin (see `pneumo plugins list`).")]
TrajOpt = Annotated[Optional[str], typer.Option("--traj", "-t", help="A shipped trajectory by name (e.g. sine-1hz) or a YAML file by path.")]
GainsOpt = Annotated[Optional[str], typer.Option("--gains", help="A named gain set of the profile (simulation, experiment, retuned, ...).")]
GainOpt = Annotated[Optional[list[str]], typer.Option("--gain", help="One gain, K=V; repeatable. Applied over the gain set.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", "-s", help="Any profile value, dotted KEY=VALUE (e.g. load.orientation=vertical, trajectory.frequency=2Hz); repeatable.")]
DurationOpt = Annotated[Optional[float], typer.Option("--duration", help="Run length in seconds (default: the trajectory's).")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Run folder (default: a new timestamped folder under runs/).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the metrics as JSON on stdout (nothing else).")]
SensorsOpt = Annotated[Optional[str], typer.Option("--sensors", help="Measurement: ideal (true states), observer (exact y, P; observer v, a), full (noise, low-pass, observer).")]
ValveModelOpt = Annotated[Optional[str], typer.Option("--valve-model", help="Valve model of both the plant and the controller's inverse (e.g. ideal).")]
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots", help="Write PNG plots into the run folder.")]


def assignments(values: list[str] | None, option: str) -> list[tuple[str, object]]:
    return [parse_assignment(v, option) for v in (values or [])]
BackendOpt = Annotated[Optional[str], typer.Option("--backend", "-b", help="Backend plugin (default: the profile's backend.name, e.g. sim or nidaqmx).")]
