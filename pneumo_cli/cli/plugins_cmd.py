"""`pneumo plugins list`."""

from __future__ import annotations

import typer
from rich.table import Table

from pneumo_cli import registry
from pneumo_cli.cli.context import handled, console

app = typer.Typer(help="Installed plugins.", no_args_is_help=True)


def summary(cls) -> str:
    doc = (cls.__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""


@app.command("list")
@handled
def list_plugins() -> None:
    """Every plugin of every kind: name, providing distribution, and its help or its load error."""
    table = Table(title="plugins", title_justify="left")
    table.add_column("kind")
    table.add_column("name", style="bold")
    table.add_column("distribution")
    table.add_column("status")
    for kind in registry.KINDS:
        for plugin in registry.find(kind):
            cls, error = registry.try_load(kind, plugin.name)
            status = f"[red]{error}[/]" if error else summary(cls)
            table.add_row(registry.group(kind), plugin.name, f"{plugin.distribution} {plugin.version}", status)
    console.print(table)
