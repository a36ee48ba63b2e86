"""``scorpio decode`` (every DBC message of a CAN log into Parquet files) and
``scorpio reanalyze`` (offline attitude filter, CoG identification and batch balance
offset of logs, :mod:`scorpio.pipeline.reanalysis`).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from scorpio.errors import ConfigError, PartialLogError
from scorpio.pipeline.cli._common import FORCE_HELP, Json, print_json
from scorpio.pipeline.logs.catalog import CAN_READ_FORMATS

# the library's decode (earlier here; these names keep working from this module)
from scorpio.pipeline.logs.decode_file import (  # noqa: F401 - re-exported
    DECODE_FORMATS,
    PROGRESS_MIN_BYTES,
    _parquet_schema,
    _signal_selection,
    decode_log,
    decode_to_parquet,
)

#: The suffixes of CAN logs the readers take (the one list: logs.catalog).
CAN_READ_SUFFIXES = tuple(f".{f}" for f in CAN_READ_FORMATS)


def register(app: typer.Typer) -> None:
    """Add ``scorpio decode`` and ``scorpio reanalyze`` to the ``scorpio`` app."""
    register_reanalyze(app)

    @app.command("decode")
    def decode_cmd(
        log: Annotated[Path, typer.Argument(help="CAN log: " + " ".join(CAN_READ_SUFFIXES))],
        out: Annotated[Path, typer.Option("--out", help="output directory")],
        dbc: Annotated[Path | None, typer.Option("--dbc", help="DBC file (required)")] = None,
        fmt: Annotated[str, typer.Option(
            "--format", help="output format: " + ", ".join(DECODE_FORMATS))] = "parquet",
        signals: Annotated[list[str] | None, typer.Option(
            "--signals", help="only these signals (NAME or MESSAGE.NAME; repeatable or "
                              "comma-separated)")] = None,
        start: Annotated[float | None, typer.Option(
            "--start", help="from this time, s from the first frame")] = None,
        stop: Annotated[float | None, typer.Option(
            "--stop", help="up to this time, s from the first frame")] = None,
        strict: Annotated[bool, typer.Option(
            "--strict", help="exit 3 when few frames decode (wrong DBC, ID collision)")
        ] = False,
        chunk_frames: Annotated[int, typer.Option(help="frames per chunk", min=1)] = 1 << 16,
        progress: Annotated[bool | None, typer.Option(
            "--progress/--no-progress", help="progress bar (default: long logs, terminal)"
        )] = None,
        json_summary: Json = False,
        force: Annotated[bool, typer.Option("--force", help=FORCE_HELP)] = False,
    ) -> None:
        """Decode the DBC messages of a CAN log into Parquet or CSV (one file per message).

        Warns when nothing or under half of the frames decode, naming the likely cause.
        Exit status 3 if the log was damaged (what could be read is written), or with
        --strict when few frames decode.
        """
        from scorpio.errors import EXIT_PARTIAL

        if dbc is None:
            raise ConfigError(f"{log}: decode needs --dbc FILE (scorpio info {log} lists "
                              "its IDs without one)")
        summary = decode_log(log, dbc, out, fmt, signals, start, stop, chunk_frames, progress,
                             force=force)
        rd, dc = summary["read"], summary["decode"]
        if json_summary:
            print_json(summary)
        else:
            unknown = dc["unknown_ids"]
            print(f"{log}: {rd['frames_read']} frames ({rd['format']}), "
                  f"{len(summary['files'])} messages decoded into {out}, "
                  f"{sum(unknown.values())} frames of {len(unknown)} unknown IDs"
                  + (f" ({', '.join(list(unknown)[:8])}{', ...' if len(unknown) > 8 else ''})"
                     if unknown else ""))
            for label, f in summary["files"].items():
                print(f"  {label} ({f['frame_id']}): {f['rows']} rows")
            short = dc["short_frames"]
            if short:
                print(f"  frames shorter than their message (not decoded): {short}")
        if rd["partial"]:
            raise PartialLogError(
                f"{log}: damaged log, read {rd['frames_read']} frames up to {rd['broke_at']};"
                f" what was read is written to {out}", report=summary["read"])
        if summary["warning"]:
            print(f"{'error' if strict else 'warning'}: {log}: {summary['warning']}",
                  file=sys.stderr)
            if strict:
                raise typer.Exit(EXIT_PARTIAL)


def _reanalyze_one(log: Path, out: Path, dbc: Path | None, signal_map: Path | None,
                   overrides: list[str], show: bool, dt: float | None = None
                   ) -> dict[str, Any]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from scorpio.pipeline.reanalysis import reanalyze, write_outputs

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   transient=True, disable=not show)
    with bar:
        tasks: dict[str, Any] = {}

        def progress(stage: str, n: int) -> None:
            if stage not in tasks:
                label = {"read": f"reading {log.name} (frames)",
                         "replay": "replaying the controller (ticks)"}.get(stage, stage)
                tasks[stage] = bar.add_task(label, total=None)
            bar.advance(tasks[stage], n)

        res = reanalyze(log, dbc=dbc, signal_map=signal_map, overrides=overrides,
                        progress=progress, dt=dt)
        write_outputs(res, out)
    return res.metrics


def register_reanalyze(app: typer.Typer) -> None:
    """Add ``scorpio reanalyze`` to the ``scorpio`` app."""

    @app.command("reanalyze")
    def reanalyze_cmd(
        logs: Annotated[list[Path], typer.Argument(
            help="run directory, timeseries.parquet, log.mcap, a CAN log or a CSV IMU table")],
        dbc: Annotated[Path | None, typer.Option(
            "--dbc", help="DBC of a foreign CAN log (default: data/scorpio.dbc)")] = None,
        signal_map: Annotated[Path | None, typer.Option(
            "--signal-map", help="signal map TOML (default by suffix, data/signal_maps/)")
        ] = None,
        set_: Annotated[list[str] | None, typer.Option(
            "--set", help="override kf.KEY=VALUE, cog.KEY=VALUE, or the signal map: "
                             "map.CHANNEL.KEY=VALUE, map.topic.OLD=NEW, map.KEY=VALUE "
                             "(repeatable)")] = None,
        out: Annotated[Path | None, typer.Option(
            "--out", help="output directory (default reanalysis/<log stem>); with several "
                          "logs, one subdirectory per log")] = None,
        progress: Annotated[bool | None, typer.Option(
            "--progress/--no-progress", help="progress bar (default: long logs, terminal)"
        )] = None,
        force: Annotated[bool, typer.Option("--force", help=FORCE_HELP)] = False,
        dt: Annotated[float | None, typer.Option(
            "--dt", help="grid period, s (default: the log's own rate, the median sample "
                         "interval of its IMU)")] = None,
        strict: Annotated[bool, typer.Option(
            "--strict", help="exit 3 when the axis and sign check finds something (the "
                             "outputs are written)")] = False,
        json_out: Json = False,
    ) -> None:
        """Re-run the attitude filter and the CoG identification on logs, offline.

        Writes reanalysis.parquet, metrics.json, report.md, report.html and figures
        per log, on a grid at the log's own rate (or --dt), and checks the IMU's axes
        and signs (warnings naming the fix for the signal map).
        Exit status 2 on bad input, 3 if a log was damaged (what was read is analysed)
        or, with --strict, if the axis check found something, 130 on Ctrl-C (nothing
        half-written under the final names).
        """
        from scorpio.errors import EXIT_PARTIAL, ScorpioError
        from scorpio.pipeline.cli._common import on_interrupt
        from scorpio.pipeline.output import claim_output, inside, safe_name
        from scorpio.pipeline.reanalysis.source import check_period

        if dt is not None:
            check_period(dt, None, "the log")  # <= 0: one line, before any log is read

        worst = 0
        taken: set[str] = set()
        # --json: one entry per log, in the order given (a failed log too, with its error)
        entries: list[dict[str, Any]] = []
        if out is not None and len(logs) > 1:
            # several logs: OUT holds one reanalysis per log
            claim_output(out, "reanalyze", force=force, inputs=logs, replace=True)
        for log in logs:
            stem = log.resolve().name if log.is_dir() else log.stem
            if stem in ("log", "can", "timeseries") and log.resolve().parent.name:
                stem = f"{log.resolve().parent.name}_{stem}"
            # a log's name is never a path; two logs of one name get _2, _3, ...
            stem = safe_name(stem, taken)
            if out is None:
                target = inside(Path("reanalysis"), stem)
            else:
                target = out if len(logs) == 1 else inside(out, stem)
            entry: dict[str, Any] = {"log": log, "out": target, "status": "error",
                                     "exit_code": 0, "error": None, "metrics": None}
            entries.append(entry)
            try:
                claim_output(target, "reanalyze", force=force, create=False, inputs=logs)
            except ScorpioError as exc:
                print(f"error: {exc}", file=sys.stderr)
                entry.update(exit_code=exc.exit_code, error=str(exc))
                worst = max(worst, exc.exit_code)
                continue
            size = 0
            try:
                size = sum(f.stat().st_size for f in log.iterdir()) if log.is_dir() \
                    else log.stat().st_size
            except OSError:
                pass
            show = progress if progress is not None else (size >= PROGRESS_MIN_BYTES
                                                          and sys.stderr.isatty())
            try:
                with on_interrupt():
                    m = _reanalyze_one(log, target, dbc, signal_map, list(set_ or []), show,
                                       dt)
            except ScorpioError as exc:
                print(f"error: {exc}", file=sys.stderr)
                entry.update(exit_code=exc.exit_code, error=str(exc))
                worst = max(worst, exc.exit_code)
                continue
            entry.update(status="complete", metrics=m)
            if not json_out:
                print(_summary_line(log, target, m))
            if m.get("partial"):
                rd = m["read"]
                print(f"error: {log}: damaged log, read {rd.get('frames_read')} frames up to "
                      f"{rd.get('broke_at')}; what was read is reanalysed in {target}",
                      file=sys.stderr)
                entry.update(status="partial", exit_code=EXIT_PARTIAL)
                worst = max(worst, EXIT_PARTIAL)
            grid = m.get("grid") or {}
            if grid:
                print(f"{log}: grid {grid['period_s'] * 1e3:g} ms ({grid['from']})",
                      file=sys.stderr)
            if (m.get("choices") or {}).get("controller_replay", "").startswith(
                    "not replayed: the grid"):
                print(f"note: {log}: online controller "
                      f"{m['choices']['controller_replay']}", file=sys.stderr)
            # the axis and sign check (pipeline/reanalysis/axes.py): warnings, or with
            # --strict errors and exit 3 (the outputs are written, as for a damaged log)
            axes = m.get("axes") or []
            for a in axes:
                print(f"{'error' if strict else 'warning'}: {log}: {a['message']}",
                      file=sys.stderr)
            if axes and strict:
                entry.update(exit_code=EXIT_PARTIAL)
                worst = max(worst, EXIT_PARTIAL)
            # the Kalman gate's warnings (pipeline/reanalysis/replay.py: rejections), after
            # the axis check's (a wrong sign is often why the gate rejects)
            for w in (m.get("kalman") or {}).get("rejections", {}).get("warnings", ()):
                print(f"warning: {log}: {w}", file=sys.stderr)
        if json_out:
            print_json(entries)
        if worst:
            raise typer.Exit(worst)


def _summary_line(log: Path, target: Path, m: dict[str, Any]) -> str:
    import math

    deg = 180.0 / math.pi
    parts = [f"{log}: {m['choices']['kind']} -> {target}"]
    on = m.get("theta_off_vs_ctl_theta_hat")
    if on and on.get("n"):
        parts.append("theta vs online: " + ("bit-exact" if on["exact"] else
                                            f"max |diff| {on['max_abs'] * deg:.2g} deg"))
    tr = m.get("theta_off_vs_theta")
    if tr and tr.get("n"):
        parts.append(f"vs truth RMS {tr['rms'] * deg:.3g} deg")
    ref = m.get("theta_off_vs_ref_pitch")
    if ref and ref.get("n"):
        parts.append(f"vs device pitch RMS {ref['rms'] * deg:.3g} deg, "
                     f"max {ref['max_abs'] * deg:.3g} deg")
    b = m["batch_offset"]["median"]
    if b == b:
        parts.append(f"batch offset {b * deg:.3g} deg")
    return "; ".join(parts)
