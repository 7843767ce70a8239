"""`pneumo profiles list|show|validate`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pneumo_cli import build
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import handled, console, styled
from pneumo_cli.cli import completion
from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles import loader

app = typer.Typer(help="List, show and validate profiles (systems and trajectories).", no_args_is_help=True)


JsonOpt = Annotated[bool, typer.Option("--json", help="Print the list as JSON on stdout (nothing else).")]


@app.command("list")
@handled
def list_profiles(as_json: JsonOpt = False) -> None:
    """List the system and trajectory profiles a name can refer to: those on $PNEUMO_PROFILE_PATH,
    in the user folder (~/.config/pneumo/profiles), then the shipped ones; the first of a name wins."""
    rows = []
    for kind in (loader.SYSTEMS, loader.TRAJECTORIES):
        for name, origin in loader.available(kind).items():
            try:
                data, _ = loader.read_yaml(name, kind)
                description = str(data.get("description", ""))
            except ProfileError as err:
                description = f"unreadable: {err}"
            rows.append({"kind": {loader.SYSTEMS: "system", loader.TRAJECTORIES: "trajectory"}[kind], "name": name, "origin": origin, "description": description})
    if as_json:
        print(json.dumps(rows))
        return
    table = Table(title="profiles", title_justify="left")
    table.add_column("kind")
    table.add_column("name", style="bold")
    table.add_column("from")
    table.add_column("description")
    for row in rows:
        table.add_row(*(row[key] for key in ("kind", "name", "origin", "description")))
    console.print(table)


def _is_trajectory(ref: str) -> bool:
    if ref in loader.available(loader.TRAJECTORIES):
        return True
    if ref in loader.available(loader.SYSTEMS):
        return False
    data, _ = loader.read_yaml(ref, loader.SYSTEMS)
    return "kind" in data


def resolve(ref: str, sets: list[tuple[str, object]], default_controller: bool = False) -> dict:
    if _is_trajectory(ref):
        profile, source = loader.load_trajectory(ref, sets)
        return _trajectory_dump(profile, source)
    system, source = loader.load_system(ref, sets)
    build.check_system(system, source)
    if default_controller:
        build.check_default_controller(system, source)
    return build.normalized(system, source)


def _trajectory_dump(profile, source) -> dict:
    from pneumo_cli import registry

    cls = registry.load("trajectories", profile.kind)
    params = loader.validate(cls.Params, profile.params, source)
    return {"name": profile.name, "description": profile.description, "kind": profile.kind, **loader.dump(params)}


@app.command("show")
@handled
def show(
    name: Annotated[str, typer.Argument(help="A profile name or a YAML path.", autocompletion=completion.any_profile)],
    set_: opt.SetOpt = None,
) -> None:
    """Print the resolved profile as YAML (SI units); `--profile` loads it back to the same result."""
    print(loader.to_yaml(resolve(name, opt.assignments(set_, "--set"))), end="")


@app.command("validate")
@handled
def validate(
    names: Annotated[list[str], typer.Argument(help="Profile names or YAML paths.", autocompletion=completion.any_profile)],
    set_: opt.SetOpt = None,
) -> None:
    """Validate profiles: every key, every plugin block, and the default controller with its
    default gain set (it must build). All problems of a file are listed on its error line,
    separated by `;`; exits non-zero at the first bad file."""
    from pneumo_cli.units import describe_pressure

    for name in names:
        data = resolve(name, opt.assignments(set_, "--set"), default_controller=True)
        console.print(styled("ok", "green"), name)
        if "gas" in data:  # a system profile: the pressures a gauge reads one way and the model the other
            atmosphere = float(data["gas"]["atmospheric_pressure"])
            limit = data.get("loop", {}).get("pressure_limit")
            text = f"  supply {describe_pressure(float(data['gas']['supply_pressure']), atmosphere)}"
            text += f"; pressure limit {describe_pressure(float(limit), atmosphere)}" if limit is not None else "; no pressure limit"
            console.print(text, markup=False, highlight=False, soft_wrap=True)


@app.command("path")
@handled
def path() -> None:
    """Print where profile names are looked up, in order: $PNEUMO_PROFILE_PATH, the user folder,
    and where the shipped profiles are installed (last line)."""
    for folder in loader.search_dirs():
        print(folder)
    print(Path(str(loader.shipped_dir(loader.SYSTEMS))).parent)
