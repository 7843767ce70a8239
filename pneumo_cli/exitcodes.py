"""The process exit codes of every ``pneumo`` command, in one place (the README lists them)."""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    DONE = 0
    BAD_INPUT = 1  # a profile, option or input file was refused before anything ran
    USAGE = 2  # the command line itself could not be parsed (unknown option, missing argument)
    SAFE_STOP = 3  # the run started and ended in the safe state: a limit, a sensor or driver fault, a controller error
    REALTIME_LIMIT = 4  # the run broke its real-time limits (missed-tick or overrun policy)
    SIGINT = 130  # Ctrl-C: the valves went to the safe state and every tick so far is kept
    SIGTERM = 143
