"""The exit codes of every ``hinf-cosim`` command, defined once."""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """What a command's exit status means (the same for every subcommand)."""

    OK = 0  #: success
    FAILED = 1  #: infeasible, not certified, a solver or an FMU failed (the log is kept)
    BAD_INPUT = 2  #: bad input: one line on stderr names the entry and what was expected
    TERMINATED = 143  #: stopped by SIGTERM (128 + 15)
    INTERRUPTED = 130  #: stopped by Ctrl-C (128 + SIGINT)
