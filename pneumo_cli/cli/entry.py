"""The ``pneumo`` console script: ``pneumo --version`` answers before the command-line machinery
is imported (typer, click and rich cost most of a bare start-up); everything else goes to
:func:`pneumo_cli.cli.app.main`."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else list(argv)
    if args == ["--version"]:
        from pneumo_cli import __version__

        print(f"pneumo {__version__}")
        return
    from pneumo_cli.cli.app import main as app_main  # deferred: the whole CLI, only when a command runs

    app_main(args)
