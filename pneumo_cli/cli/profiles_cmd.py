"""`pneumo profiles list|show|validate`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pneumo_cli import build
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import handled, console
from pneumo_cli.profiles import loader

app = typer.Typer(help="List, show and validate profiles (systems and trajectories).", no_args_is_help=True)


@app.command("list")
@handled
def list_profiles() -> None:
    """List the shipped system and trajectory profiles."""
    table = Table(title="shipped profiles", title_justify="left")
    table.add_column("kind")
    table.add_column("name", style="bold")
    table.add_column("description")
    for kind in (loader.SYSTEMS, loader.TRAJECTORIES):
        for name in loader.shipped_names(kind):
            data, _ = loader.read_yaml(name, kind)
            table.add_row(kind[:-1], name, str(data.get("description", "")))
    console.print(table)


def _is_trajectory(ref: str) -> bool:
    if ref in loader.shipped_names(loader.TRAJECTORIES):
        return True
    if ref in loader.shipped_names(loader.SYSTEMS):
        return False
    data, _ = loader.read_yaml(ref, loader.SYSTEMS)
    return "kind" in data


def resolve(ref: str, sets: list[tuple[str, object]]) -> dict:
    if _is_trajectory(ref):
        profile, source = loader.load_trajectory(ref, sets)
        return _trajectory_dump(profile, source)
    system, source = loader.load_system(ref, sets)
    build.check_system(system, source)
    return build.normalized(system, source)


def _trajectory_dump(profile, source) -> dict:
    from pneumo_cli import registry

    cls = registry.load("trajectories", profile.kind)
    params = loader.validate(cls.Params, profile.params, source)
    return {"name": profile.name, "description": profile.description, "kind": profile.kind, **loader.dump(params)}


@app.command("show")
@handled
def show(
    name: Annotated[str, typer.Argument(help="A shipped profile name or a YAML path.")],
    set_: opt.SetOpt = None,
) -> None:
    """Print the resolved profile as YAML (SI units); `--profile` loads it back to the same result."""
    print(loader.to_yaml(resolve(name, opt.assignments(set_, "--set"))), end="")


@app.command("validate")
@handled
def validate(
    names: Annotated[list[str], typer.Argument(help="Shipped profile names or YAML paths.")],
    set_: opt.SetOpt = None,
) -> None:
    """Validate profiles, plugin blocks included; exits non-zero at the first bad one."""
    for name in names:
        resolve(name, opt.assignments(set_, "--set"))
        console.print(f"[green]ok[/] {name}")


@app.command("path")
@handled
def path() -> None:
    """Print where the shipped profiles are installed."""
    print(Path(str(loader.shipped_dir(loader.SYSTEMS))).parent)
