"""What several command modules of the CLI share: the Ctrl-C handling of a long command,
and the ``--json`` summary of every command that prints one.

Typer (click) turns a KeyboardInterrupt inside a command into "Aborted!" and exit 1, so
the commands that can be interrupted catch it themselves, through :func:`on_interrupt`:
one message and exit status 130 (:data:`scorpio.errors.EXIT_INTERRUPTED`).

``--json`` (:data:`Json`, :func:`print_json`): the command prints one JSON document on
stdout instead of its human summary; numbers are in SI units (rad, not the degrees of the
tables), NaN and infinities are ``null``, paths are strings. Errors, warnings and
progress still go to stderr, and the exit status is the same as without ``--json``.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from typing import Annotated, Any

import typer

from scorpio.errors import EXIT_INTERRUPTED

#: the help of every command's --force (the output policy, docs/cli.md)
FORCE_HELP = ("Replace an --out directory that another scorpio command wrote (never one "
              "that scorpio did not write).")


#: the ``--json`` option of every command that prints a summary
Json = Annotated[bool, typer.Option(
    "--json", help="print the summary as one JSON document (SI units, NaN as null)")]


def print_json(obj: Any) -> None:
    """Print ``obj`` as one JSON document on stdout (numpy values, NaN and paths
    converted by :func:`scorpio.pipeline.output.to_jsonable`, as in the files the commands
    write; ``allow_nan`` off, so a value that slipped through is an error here, not
    invalid JSON there)."""
    from scorpio.pipeline.output import to_jsonable

    print(json.dumps(to_jsonable(obj), indent=2, allow_nan=False))


@contextlib.contextmanager
def on_interrupt(message: str = "interrupted", *, progress: Any = None,
                 stderr: bool = True) -> Iterator[None]:
    """On Ctrl-C inside the block: stop ``progress`` (a rich display), print ``message``
    (to stderr, or stdout with ``stderr=False``) and exit with status 130.

    Parameters
    ----------
    message : str
        One line: what was kept and how to go on (``--resume``).
    progress : rich.progress.Progress, optional
        A live display to stop first, so that the message is not drawn over.
    stderr : bool
        Where the message goes.
    """
    try:
        yield
    except KeyboardInterrupt:
        if progress is not None:
            progress.stop()
        print(message, file=sys.stderr if stderr else sys.stdout)
        raise typer.Exit(EXIT_INTERRUPTED) from None
