"""Console output shared by every command: rich tables on stdout, one-line errors on stderr.

Every failure a user can cause ends in one line ``error: ...`` on stderr and an exit code of
:class:`pneumo_cli.exitcodes.ExitCode`; never a traceback (``PNEUMO_DEBUG=1`` shows one for a bug).
"""

from __future__ import annotations

import codecs
import csv
import os
import sys

from rich.console import Console
from rich.text import Text

from pneumo_cli.exitcodes import ExitCode

# Markup off on every console: what a user wrote (a profile or gain-set name, a --set value, a
# file's contents) is printed as text wherever it lands, a table cell, a title or a message;
# ``name: "[/]"`` neither raises nor restyles. Styling is given as :class:`rich.text.Text`
# (:func:`styled`), never parsed out of a string.
console = Console(highlight=False, markup=False, emoji=False)
err_console = Console(stderr=True, highlight=False, markup=False, emoji=False)  # notes and progress: silenced by -q
_alerts = Console(stderr=True, highlight=False, markup=False, emoji=False)  # warnings and errors: always shown


def styled(text: str, style: str) -> Text:
    """``text`` (taken literally) in ``style``: the one way to style output."""
    return Text(text, style=style)

# What an ASCII-only terminal shows for the few non-ASCII characters pneumo prints.
ASCII = {
    "µ": "u", "—": "-", "–": "-", "·": "|", "…": "...", "→": "->", "←": "<-", "×": "x", "÷": "/",
    "²": "^2", "³": "^3", "≤": "<=", "≥": ">=", "±": "+/-", "°": "deg", "Ω": "Ohm", "−": "-",
    "━": "-", "─": "-", "█": "#", "▏": "|", "╸": "-", "╺": "-", "✓": "ok", "✗": "x", "’": "'",
    "‘": "'", "“": '"', "”": '"', "≈": "~", "∞": "inf", "√": "sqrt", "Δ": "d",
}


def _ascii_fallback(err: UnicodeError):
    if not isinstance(err, UnicodeEncodeError):
        raise err
    text = err.object[err.start:err.end]
    return "".join(ASCII.get(c, "?") for c in text), err.end


codecs.register_error("pneumo-ascii", _ascii_fallback)


def configure_terminal() -> None:
    """On a terminal whose encoding cannot show some character (``PYTHONIOENCODING=ascii``, a
    Latin-1 locale), print a readable ASCII stand-in instead of failing with UnicodeEncodeError."""
    for stream in (sys.stdout, sys.stderr):
        encoding = (getattr(stream, "encoding", None) or "").lower().replace("-", "")
        if encoding.startswith("utf"):
            continue
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="pneumo-ascii")
            except (ValueError, OSError):
                pass


#: -1 quiet (errors only), 0 normal, 1+ verbose; set once by the root command's -q / -v.
verbosity = 0


def set_verbosity(level: int) -> None:
    global verbosity
    verbosity = level
    err_console.quiet = level < 0


def info(message: str) -> None:
    """A note on stderr; silent under -q."""
    if verbosity >= 0:
        err_console.print(message)


def debug(message: str) -> None:
    """Detail on stderr under -v."""
    if verbosity > 0:
        err_console.print(styled(message, "dim"))


def warn(message: str) -> None:
    """``warning: message`` on stderr, also under -q."""
    _alerts.print(Text.assemble(styled("warning:", "yellow"), " ", message), soft_wrap=True)


def fail(message: str, code: int = ExitCode.BAD_INPUT):
    """Print ``error: message`` on one line and exit with ``code``."""
    one_line = " ".join(str(message).split())
    _alerts.print(Text.assemble(styled("error:", "bold red"), " ", one_line), soft_wrap=True)
    sys.exit(int(code))


def debugging() -> bool:
    return os.environ.get("PNEUMO_DEBUG", "") not in ("", "0")


def handled(func):
    """Wrap a command: domain errors become one line and exit 1; Ctrl-C exits 130; anything
    unexpected (a bug) one line too, with exit 1 (``PNEUMO_DEBUG=1`` re-raises it)."""
    import functools

    from pneumo_cli.errors import PneumoError
    from pneumo_cli.executor import Terminated

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except PneumoError as err:
            if verbosity > 0 and err.__cause__ is not None:
                import traceback

                err_console.print("".join(traceback.format_exception(err.__cause__)).rstrip())
            fail(str(err))
        except KeyboardInterrupt:
            _alerts.print("interrupted: valves driven to the safe state, log kept")
            sys.exit(int(ExitCode.SIGINT))
        except Terminated:
            _alerts.print("terminated (SIGTERM): valves driven to the safe state, log kept")
            sys.exit(int(ExitCode.SIGTERM))
        except RecursionError:
            if debugging():
                raise
            fail("input nested too deeply (recursion limit reached)")
        except MemoryError:
            fail("out of memory")
        except BrokenPipeError:
            _quiet_broken_pipe()
        except csv.Error as exc:  # the csv module's own errors name no file; they are still bad input
            fail(f"malformed CSV input: {exc}")
        except OSError as exc:
            if debugging():
                raise
            where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
            fail(f"{where}{exc.strerror or exc}")
        except Exception as exc:
            if debugging():
                raise
            fail(f"internal error, a bug in pneumo: {type(exc).__name__}: {exc} (PNEUMO_DEBUG=1 shows the traceback)")

    return wrapper


def _quiet_broken_pipe() -> None:
    """The reader of stdout went away (``pneumo ... | head``): stop without a traceback."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    sys.exit(int(ExitCode.BAD_INPUT))
