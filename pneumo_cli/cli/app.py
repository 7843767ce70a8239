"""The `pneumo` command."""

from __future__ import annotations

import typer

from pneumo_cli import __version__

HELP = "Model, simulate, identify, tune and run miniature servo-pneumatic actuators."


def _sim_and_run(app: typer.Typer, name: str) -> None:
    from pneumo_cli.cli import running

    app.command(name)(running.sim if name == "sim" else running.run)


def _group(module: str):
    def register(app: typer.Typer, name: str) -> None:
        import importlib

        commands = importlib.import_module(f"pneumo_cli.cli.{module}")
        if name == "log":
            from pneumo_cli.cli import log_compare_cmd

            commands.app.command("compare")(log_compare_cmd.compare)
            commands.app.command("list")(log_compare_cmd.list_runs)
        app.add_typer(commands.app, name=name)
    return register


def _single(module: str, function: str):
    def register(app: typer.Typer, name: str) -> None:
        import importlib

        app.command(name)(getattr(importlib.import_module(f"pneumo_cli.cli.{module}"), function))
    return register


def _calibrate(app: typer.Typer, name: str) -> None:
    from pneumo_cli.cli import identify_cmd

    calibrate = typer.Typer(help="Sensor calibration (3.2.2).", no_args_is_help=True)
    calibrate.command("sensors")(identify_cmd.sensors)
    app.add_typer(calibrate, name=name)


#: Each top-level command and how to add it to the app, in the order ``--help`` lists them.
COMMANDS = {
    "sim": _sim_and_run, "run": _sim_and_run, "profiles": _group("profiles_cmd"), "plugins": _group("plugins_cmd"),
    "log": _group("log_cmd"), "report": _group("report_cmd"), "tune": _group("tune_cmd"),
    "study": _single("study_cmd", "study"), "identify": _group("identify_cmd"), "calibrate": _calibrate,
    "validate": _single("validate_cmd", "validate"), "analyze": _group("analyze_cmd"),
}


def build_app(only: str | None = None) -> typer.Typer:
    """The ``pneumo`` app with every command, or with ``only`` that one (a command's modules are
    imported only when it is added: ``pneumo sim`` does not import the tuner or identification)."""
    app = typer.Typer(
        name="pneumo",
        help=HELP,
        no_args_is_help=True,
        pretty_exceptions_enable=False,
        add_completion=True,  # --install-completion / --show-completion; names complete dynamically (cli/completion.py)
        rich_markup_mode="markdown",  # docstring paragraphs re-flow to the terminal's width
    )
    app.callback()(root)
    for name, register in COMMANDS.items():
        if only is None or name == only:
            register(app, name)
    return app


def __getattr__(name: str):
    if name == "app":  # the whole app, for typer's test runner and the docs tools
        return build_app()
    raise AttributeError(name)


def _command_named(args: list[str]) -> str | None:
    """The command a command line runs, when it names one and shell completion is not asking."""
    import os

    if any(key.startswith("_PNEUMO_COMPLETE") or key == "_TYPER_COMPLETE_ARGS" for key in os.environ):
        return None
    first = next((a for a in args if not a.startswith("-")), None)
    return first if first in COMMANDS else None


def _version(value: bool) -> None:
    if value:
        print(f"pneumo {__version__}")
        raise typer.Exit()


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
#: The app's own flags, which a user also types after the command (``pneumo sim ... -q``).
GLOBAL_FLAGS = ("-q", "--quiet", "-v", "-vv", "-vvv", "--verbose")


def hoist_global_flags(args: list[str]) -> list[str]:
    """``args`` with the app's flags moved before the command, where click reads them: no command
    has a ``-q`` or ``-v`` of its own, so wherever one stands it means the app's (up to a ``--``)."""
    end = args.index("--") if "--" in args else len(args)
    flags = [a for a in args[:end] if a in GLOBAL_FLAGS]
    if not flags:
        return args
    return flags + [a for a in args[:end] if a not in GLOBAL_FLAGS] + args[end:]


def main(argv: list[str] | None = None) -> None:
    """The ``pneumo`` entry point: usage errors as one line with exit 2 (click's standalone mode
    would print a framed box of six lines), every other failure as the commands report it."""
    import sys

    from typer.main import get_command

    from pneumo_cli.cli.context import configure_terminal, debugging, fail
    from pneumo_cli.exitcodes import ExitCode

    configure_terminal()
    args = hoist_global_flags(sys.argv[1:] if argv is None else list(argv))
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
    command = get_command(build_app(_command_named(args)))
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
