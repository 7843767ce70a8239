"""Console output shared by every command: rich tables on stdout, one-line errors on stderr."""

from __future__ import annotations

import sys

from rich.console import Console

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)


def info(message: str) -> None:
    err_console.print(message)


def fail(message: str, code: int = 1):
    """Print ``error: message`` on one line and exit with ``code``."""
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True, markup=True, emoji=False)
    sys.exit(code)


def handled(func):
    """Wrap a command: domain errors become one line and exit 1; Ctrl-C exits 130."""
    import functools

    from pneumo_cli.errors import PneumoError

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except PneumoError as err:
            fail(str(err))
        except KeyboardInterrupt:
            err_console.print("interrupted: valves driven to the safe state, log kept")
            sys.exit(130)

    return wrapper
