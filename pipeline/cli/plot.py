"""``scorpio plot``: decoded signals of a log over time, one axis per unit
(:mod:`scorpio.pipeline.logs.plot`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from scorpio.pipeline.cli._common import Json, print_json


def register(app: typer.Typer) -> None:
    """Add ``scorpio plot`` to the app."""

    @app.command("plot")
    def plot_cmd(
        log: Annotated[Path, typer.Argument(help="any log the readers take")],
        signals: Annotated[list[str], typer.Argument(
            help="DBC signals (NAME or MESSAGE.NAME), canonical channels with "
                 "--signal-map, or fields of a table log (FIELD or TOPIC:FIELD)")],
        out: Annotated[Path, typer.Option("--out", help="the figure (.png, .svg, .pdf)")],
        dbc: Annotated[Path | None, typer.Option("--dbc", help="DBC of a CAN log")] = None,
        signal_map: Annotated[Path | None, typer.Option(
            "--signal-map", help="signal map (file or shipped name): plot canonical channels")
        ] = None,
        start: Annotated[float | None, typer.Option(
            "--start", help="from this time, s from the first sample")] = None,
        stop: Annotated[float | None, typer.Option(
            "--stop", help="up to this time, s from the first sample")] = None,
        json_out: Json = False,
    ) -> None:
        """Plot decoded signals over time with their units, one axis per unit."""
        from scorpio.errors import ConfigError
        from scorpio.pipeline.logs.plot import log_signals, plot_signals
        from scorpio.pipeline.output import claim_file

        if start is not None and stop is not None and stop <= start:
            raise ConfigError(f"--stop {stop} must be after --start {start}")
        # the output policy before reading the log: never a file scorpio did not write
        inputs = (log, dbc, signal_map)
        claim_file(out, "plot", inputs=inputs)
        series = log_signals(log, list(signals), dbc=dbc, signal_map=signal_map)
        plot_signals(series, out, start, stop, title=log.name, inputs=inputs)
        if json_out:
            print_json({"figure": out, "signals": {n: {"samples": len(s[0])}
                                                   for n, s in series.items()}})
            return
        print(f"{out}: {', '.join(f'{n} ({len(s[0])} samples)' for n, s in series.items())}")
