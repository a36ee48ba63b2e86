"""The ``scorpio`` command line (typer).

Each command group lives in the module that owns it and exposes ``register(app)``;
this file only puts them together and turns the project's errors into one-line messages
with the documented exit codes (:mod:`scorpio.errors`).
"""

from __future__ import annotations

import errno
import sys

import typer

from scorpio.errors import (
    EXIT_INTERRUPTED,
    EXIT_RUN_FAILED,
    EXIT_USAGE,
    ScorpioError,
    one_line,
)

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  # plain click help: no "<bool>" type column, no boxes (issue 16)
                  rich_markup_mode=None,
                  help="Scorpio ANC: plant FMU, co-simulation, log reanalysis, metrics.")


def _print_version(value: bool) -> None:
    if value:
        import scorpio

        print(f"scorpio {scorpio.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="print the version and exit"),
) -> None:
    """Scorpio ANC: plant FMU, co-simulation, log reanalysis, metrics."""

_COMMAND_MODULES = (
    "scorpio.pipeline.cli.fmu",            # scorpio fmu build
    "scorpio.pipeline.cli.run",   # scorpio simulate, scorpio scenarios
    "scorpio.pipeline.cli.logs",  # scorpio decode, scorpio reanalyze
    "scorpio.pipeline.cli.info",  # scorpio info
    "scorpio.pipeline.cli.plot",  # scorpio plot
    "scorpio.pipeline.cli.analysis",  # scorpio compare, scorpio paper
    "scorpio.pipeline.cli.batch",  # scorpio batch, scorpio batch status
    "scorpio.pipeline.cli.check",  # scorpio check
    "scorpio.pipeline.cli.identify",  # scorpio identify
    "scorpio.pipeline.cli.tune",  # scorpio tune
)


@app.command()
def version() -> None:
    """Print the package version."""
    import scorpio

    print(scorpio.__version__)


_registered: list[bool] = []


def _register_all() -> None:
    """Import the command modules and add their commands to :data:`app`, once (the entry
    point does it inside its Ctrl-C handling of the imports; ``main`` again is a no-op)."""
    import importlib

    if _registered:
        return
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(app)
    _registered.append(True)


def os_error_line(exc: OSError) -> str:
    """``PATH: what went wrong`` for an OSError, on one line."""
    where = exc.filename if exc.filename is not None else ""
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    what = exc.strerror or str(exc)
    if exc.errno == errno.EROFS:
        what += ": choose an --out on a writable file system"
    elif exc.errno in (errno.EACCES, errno.EPERM):
        what += ": no permission to write there"
    return one_line(f"{where}: {what}" if where else what)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: run the app, print user errors on one line.

    Usage errors (unknown option, missing argument) are typer's: exit status 2.
    The project's own errors (:class:`scorpio.errors.ScorpioError`) print one line
    ``error: ...`` and exit with their documented code. Commands that can be
    interrupted handle Ctrl-C themselves and exit 130.
    """
    try:
        _register_all()
        app(args=argv)
    except ScorpioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(exc.exit_code)
    except OSError as exc:
        # what the commands did not turn into their own message (an unwritable
        # SCORPIO_CACHE, a read-only or full disk, a path through a file): one line
        # naming the path; a full disk is a failed run (4), the rest the user's setup (2)
        print(f"error: {os_error_line(exc)}", file=sys.stderr)
        sys.exit(EXIT_RUN_FAILED if exc.errno in (errno.ENOSPC, errno.EDQUOT) else EXIT_USAGE)
    except MemoryError:
        print("error: out of memory (the input is too large for this machine)",
              file=sys.stderr)
        sys.exit(EXIT_RUN_FAILED)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
