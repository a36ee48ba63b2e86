"""What several command modules of the CLI share: the Ctrl-C handling of a long command.

Typer (click) turns a KeyboardInterrupt inside a command into "Aborted!" and exit 1, so
the commands that can be interrupted catch it themselves, through :func:`on_interrupt`:
one message and exit status 130 (:data:`scorpio.errors.EXIT_INTERRUPTED`).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import Any

import typer

from scorpio.errors import EXIT_INTERRUPTED

#: the help of every command's --force (the output policy, docs/cli.md)
FORCE_HELP = ("Replace an --out directory that another scorpio command wrote (never one "
              "that scorpio did not write).")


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
