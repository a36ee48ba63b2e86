"""``scorpio info``: what a log holds (format, duration, IDs or topics, rates), no DBC
needed (:mod:`scorpio.pipeline.logs.info`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from scorpio.pipeline.cli._common import Json, print_json


def register(app: typer.Typer) -> None:
    """Add ``scorpio info`` to the app."""

    @app.command("info")
    def info_cmd(
        log: Annotated[Path, typer.Argument(
            help="any log: CAN log, MCAP, ROS 2 bag (file or directory), CSV table")],
        dbc: Annotated[Path | None, typer.Option(
            "--dbc", help="DBC: name each ID's message and signals, list unknown IDs")] = None,
        signal_map: Annotated[Path | None, typer.Option(
            "--signal-map", help="signal map (file or shipped name): read the log as it "
                                 "says (a table under any suffix) and list its channels")
        ] = None,
        json_out: Json = False,
    ) -> None:
        """List a log's IDs (count, rate, DLC, first/last time) or topics (type, count, rate).

        Exit status 3 if the log was damaged (what could be read is listed).
        """
        from scorpio.errors import EXIT_PARTIAL
        from scorpio.pipeline.logs.info import format_info, log_info

        info = log_info(log, dbc, signal_map=signal_map)
        if json_out:
            print_json(info)
        else:
            print(format_info(info))
        if info["read"]["partial"]:
            raise typer.Exit(EXIT_PARTIAL)
