"""The `pneumo` command."""

from __future__ import annotations

import typer

from pneumo_cli import __version__
from pneumo_cli.cli import (
    identify_cmd, log_cmd, log_compare_cmd, plugins_cmd, profiles_cmd, report_cmd, running, study_cmd, tune_cmd, validate_cmd,
)

app = typer.Typer(
    name="pneumo",
    help="Model, simulate, identify, tune and run miniature servo-pneumatic actuators.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,  # --install-completion / --show-completion; names complete dynamically (cli/completion.py)
    rich_markup_mode="markdown",  # docstring paragraphs re-flow to the terminal's width
)
app.command("sim")(running.sim)
app.command("run")(running.run)
app.add_typer(profiles_cmd.app, name="profiles")
app.add_typer(plugins_cmd.app, name="plugins")
app.add_typer(log_cmd.app, name="log")
log_cmd.app.command("compare")(log_compare_cmd.compare)
log_cmd.app.command("list")(log_compare_cmd.list_runs)
app.add_typer(report_cmd.app, name="report")
app.add_typer(tune_cmd.app, name="tune")
app.command("study")(study_cmd.study)
app.add_typer(identify_cmd.app, name="identify")
calibrate = typer.Typer(help="Sensor calibration (3.2.2).", no_args_is_help=True)
calibrate.command("sensors")(identify_cmd.sensors)
app.add_typer(calibrate, name="calibrate")
app.command("validate")(validate_cmd.validate)


def _version(value: bool) -> None:
    if value:
        print(f"pneumo {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
    verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="More detail on stderr (-v: where plugins load from and the cause of an error)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No notes, progress bars or live view on stderr (warnings and errors still)."),
) -> None:
    """Model, simulate, identify, tune and run miniature servo-pneumatic actuators."""
    from pneumo_cli.cli import context

    context.set_verbosity(-1 if quiet else verbose)
    if verbose and not quiet:
        import logging

        logging.basicConfig(level=logging.DEBUG, format="%(name)s: %(message)s")
        logging.getLogger("matplotlib").setLevel(logging.WARNING)


PATH_OPTIONS = ("--out", "-o", "--write", "-w")


def main(argv: list[str] | None = None) -> None:
    """The ``pneumo`` entry point: usage errors as one line with exit 2 (click's standalone mode
    would print a framed box of six lines), every other failure as the commands report it."""
    import sys

    from typer.main import get_command

    from pneumo_cli.cli.context import configure_terminal, debugging, fail
    from pneumo_cli.exitcodes import ExitCode

    configure_terminal()
    args = sys.argv[1:] if argv is None else list(argv)
    for option, value in zip(args, args[1:]):
        # click turns '' into Path('.'): catch the empty path while it is still visible as typed.
        if option in PATH_OPTIONS and not value.strip():
            fail(f"{option} {value!r}: expected a path", ExitCode.BAD_INPUT)
    for arg in args:
        name, eq, value = arg.partition("=")
        if eq and name in PATH_OPTIONS and not value.strip():
            fail(f"{name} {value!r}: expected a path", ExitCode.BAD_INPUT)
    try:  # typer >= 0.25 carries its own copy of click
        from typer._click.exceptions import ClickException, NoArgsIsHelpError
        from typer.exceptions import Abort
    except ImportError:  # an older typer, on click itself
        from click.exceptions import Abort, ClickException, NoArgsIsHelpError  # type: ignore[assignment]
    command = get_command(app)
    try:
        code = command.main(args=args, prog_name="pneumo", standalone_mode=False)
    except NoArgsIsHelpError as exc:
        exc.ctx.get_help()  # typer prints the rich help itself
        sys.exit(int(ExitCode.USAGE))
    except ClickException as exc:
        ctx = getattr(exc, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        fail(f"{exc.format_message()}{hint}", getattr(exc, "exit_code", ExitCode.USAGE))
    except Abort:
        sys.exit(int(ExitCode.SIGINT))
    except KeyboardInterrupt:
        sys.exit(int(ExitCode.SIGINT))
    except RecursionError:
        if debugging():
            raise
        fail("input nested too deeply (recursion limit reached)")
    sys.exit(code if isinstance(code, int) else 0)
