"""What the commands that run batches share (``scorpio batch``, ``scorpio tune``): the
executor options, their check, and the progress bar."""

from __future__ import annotations

from typing import Annotated

import typer

from scorpio.errors import ConfigError

Workers = Annotated[int | None, typer.Option(
    "--workers", help="local worker processes (default: the core count)")]
Scheduler = Annotated[str | None, typer.Option(
    "--scheduler", help="address of a Dask scheduler")]
DaskLocal = Annotated[int | None, typer.Option(
    "--dask-local", help="start a Dask LocalCluster with N workers")]
Lockstep = Annotated[bool, typer.Option(
    "--lockstep/--no-lockstep",
    help="step the runs that share a timeline together in blocks (default; the results "
         "are the same); --no-lockstep runs them one at a time")]


def check_positive(**options: int | None) -> None:
    """Refuse a count option below 1 (``workers=0`` → ``error: --workers: ...``)."""
    for name, v in options.items():
        if v is not None and v < 1:
            raise ConfigError(f"--{name.replace('_', '-')}: expected a positive number, "
                              f"got {v}")


def progress_bar(title: str, *columns):
    """A rich progress bar on stderr: title, bar, done/total, ``columns``, elapsed, ETA."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn(title), BarColumn(), MofNCompleteColumn(), *columns,
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                    console=Console(stderr=True))


def run_with_bar(bar, call, interrupted: str, stderr: bool = False):
    """``call()`` with ``bar`` stopped afterwards; Ctrl-C prints ``interrupted`` (how to
    resume; on stdout, or stderr with ``stderr``: under ``--json`` stdout holds the JSON
    document alone) and exits 130 (:func:`~scorpio.pipeline.cli._common.on_interrupt`)."""
    from scorpio.pipeline.cli._common import on_interrupt

    try:
        with on_interrupt(interrupted, progress=bar, stderr=stderr):
            return call()
    finally:
        bar.stop()
