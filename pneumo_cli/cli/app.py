"""The `pneumo` command."""

from __future__ import annotations

import typer

from pneumo_cli import __version__
from pneumo_cli.cli import identify_cmd, log_cmd, plugins_cmd, profiles_cmd, report_cmd, running, tune_cmd

app = typer.Typer(
    name="pneumo",
    help="Model, simulate, identify, tune and run miniature servo-pneumatic actuators.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode="markdown",  # docstring paragraphs re-flow to the terminal's width
)
app.command("sim")(running.sim)
app.command("run")(running.run)
app.add_typer(profiles_cmd.app, name="profiles")
app.add_typer(plugins_cmd.app, name="plugins")
app.add_typer(log_cmd.app, name="log")
app.add_typer(report_cmd.app, name="report")
app.add_typer(tune_cmd.app, name="tune")
app.add_typer(identify_cmd.app, name="identify")
calibrate = typer.Typer(help="Sensor calibration (3.2.2).", no_args_is_help=True)
calibrate.command("sensors")(identify_cmd.sensors)
app.add_typer(calibrate, name="calibrate")


def _version(value: bool) -> None:
    if value:
        print(f"pneumo {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Model, simulate, identify, tune and run miniature servo-pneumatic actuators."""


def main() -> None:
    app(prog_name="pneumo")
