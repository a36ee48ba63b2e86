"""The project's own error types and the CLI exit codes they map to.

Every error a user can cause (a bad file, a bad option, a damaged log) is raised as a
subclass of :class:`ScorpioError`; the CLI prints its message on one line and exits
with :attr:`ScorpioError.exit_code`. Anything else is a bug and keeps its traceback.

Exit codes (also in ``docs/cli.md``):

====  =====================================================================
0     success
1     ``scorpio check``: a metric regressed
2     usage or configuration error (bad option, file, key or value)
3     a log was damaged: what could be read was salvaged and reported as partial
4     a run failed (the controller raised, the FMU returned an error status);
      ``scorpio batch``: a run of the batch failed, every output written all the same
130   interrupted (Ctrl-C); what was written is valid and flagged incomplete
====  =====================================================================
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_REGRESSION = 1
EXIT_USAGE = 2
EXIT_PARTIAL = 3
EXIT_RUN_FAILED = 4
EXIT_INTERRUPTED = 130


def one_line(text: str) -> str:
    """``text`` with line breaks escaped (``\\n``), so that a message stays on one line
    even when it quotes a key, value or exception message that holds a newline."""
    return str(text).replace("\r", "\\r").replace("\n", "\\n")


class ScorpioError(Exception):
    """Base of the project's user-facing errors; the message is one line."""

    exit_code = EXIT_USAGE

    def __init__(self, message: object = "", *args: object) -> None:
        super().__init__(one_line(str(message)), *args)


class ConfigError(ScorpioError, ValueError):
    """A configuration file, key or value is wrong (names the file and the key)."""

    exit_code = EXIT_USAGE


class LogFormatError(ScorpioError):
    """A log file cannot be read at all (empty, not a log, unknown suffix)."""

    exit_code = EXIT_USAGE


class PartialLogError(ScorpioError):
    """A log was damaged; what was read before the damage is in ``report``."""

    exit_code = EXIT_PARTIAL

    def __init__(self, message: str, report: object | None = None) -> None:
        super().__init__(message)
        self.report = report


class FMUError(ScorpioError):
    """The plant FMU could not be built, loaded, or returned an error status."""

    exit_code = EXIT_RUN_FAILED


class RunFailed(ScorpioError):
    """A co-simulation run ended with an error (recorded in the run's files)."""

    exit_code = EXIT_RUN_FAILED
