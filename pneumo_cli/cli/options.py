"""Options shared by every running command (sim, run, tune, report), defined once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pneumo_cli.cli import completion
from pneumo_cli.profiles.loader import parse_assignment

ProfileOpt = Annotated[str, typer.Option("--profile", "-p", help="A shipped system profile by name (e.g. 3sd-t) or a YAML file by path.", autocompletion=completion.profiles)]
CtrlOpt = Annotated[Optional[str], typer.Option("--ctrl", "-c", help="Controller plugin (see `pneumo plugins list`).", autocompletion=completion.controllers)]
TrajOpt = Annotated[Optional[str], typer.Option("--traj", "-t", help="A shipped trajectory by name (e.g. sine-1hz) or a YAML file by path.", autocompletion=completion.trajectories)]
GainsOpt = Annotated[Optional[str], typer.Option("--gains", help="A named gain set of the profile (simulation, experiment, retuned, ...).", autocompletion=completion.gain_sets)]
GainOpt = Annotated[Optional[list[str]], typer.Option("--gain", help="One gain, K=V; repeatable. Applied over the gain set.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", "-s", help="Any profile value, dotted KEY=VALUE (e.g. load.orientation=vertical, trajectory.frequency=2Hz); repeatable.")]
DurationOpt = Annotated[Optional[float], typer.Option("--duration", help="Run length in seconds (default: the trajectory's).")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Run folder (default: a new timestamped folder under runs/).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the metrics as JSON on stdout (nothing else).")]
SensorsOpt = Annotated[Optional[str], typer.Option("--sensors", help="Measurement: ideal (true states), observer (exact y, P; observer v, a), full (noise, low-pass, observer).")]
ValveModelOpt = Annotated[Optional[str], typer.Option("--valve-model", help="Valve model of both the plant and the controller's inverse (e.g. ideal).")]
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots", help="Draw the overview figure (overview.svg) into the run folder; pneumo log plot RUN draws PNGs.")]


EXAMPLES = {"--gain": "--gain k1=30", "--set": "--set load.orientation=vertical", "--bound": "--bound k1=10:100"}
ReplaceOpt = Annotated[bool, typer.Option("--overwrite", help="Replace an existing output file (--write, --plot, --out, --html); without it an existing file is refused. A device or pipe is written through, never replaced.")]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Reuse an existing run folder (--out): empty it first. Without it, a non-empty folder is refused.")]


def assignments(values: list[str] | None, option: str) -> list[tuple[str, object]]:
    """``KEY=VALUE`` options parsed, each error naming the option as typed and its own example."""
    from pneumo_cli.errors import ProfileError

    pairs = []
    for text in values or []:
        key, sep, _ = text.partition("=")
        if not sep or not key.strip():
            example = EXAMPLES.get(option, f"{option} KEY=VALUE")
            noun = "NAME=VALUE" if option == "--gain" else "KEY=VALUE"
            raise ProfileError(f"{option} {text}", "", f"expected {noun}, e.g. {example}")
        if any(not part for part in key.strip().split(".")):
            raise ProfileError(f"{option} {text}", "", f"{key.strip()!r} is not a key; expected dotted names, e.g. {EXAMPLES.get(option, option + ' KEY=VALUE')}")
        try:
            pairs.append(parse_assignment(text, option))
        except RecursionError:
            raise ProfileError(f"{option} {key.strip()}=...", "", "the value is nested too deeply") from None
    return pairs
BackendOpt = Annotated[Optional[str], typer.Option("--backend", "-b", help="Backend plugin (default: the profile's backend.name, e.g. sim or nidaqmx).")]
