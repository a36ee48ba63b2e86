"""``scorpio decode`` (every DBC message of a CAN log into Parquet files) and
``scorpio reanalyze`` (offline attitude filter, CoG identification and batch balance
offset of logs, :mod:`scorpio.pipeline.reanalysis`).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from scorpio.errors import ConfigError, PartialLogError
from scorpio.pipeline.cli._common import FORCE_HELP

#: Files larger than this get a progress bar (when stderr is a terminal or forced).
PROGRESS_MIN_BYTES = 4 << 20


def _parquet_schema(decoder: Any, fid: int, block: Any) -> Any:
    import pyarrow as pa

    from scorpio.pipeline.logs.decode import key_label

    msg = decoder.by_id[fid].message
    fields = [pa.field("timestamp_ns", pa.int64())]
    for sig in msg.signals:
        col = block.columns[sig.name]
        meta = {"unit": sig.unit or "", "scale": repr(sig.scale), "offset": repr(sig.offset)}
        if sig.choices:
            meta["choices"] = json.dumps({int(k): str(v) for k, v in sig.choices.items()})
        fields.append(pa.field(sig.name, pa.from_numpy_dtype(col.dtype), metadata=meta))
    meta = {"message": msg.name, "frame_id": key_label(fid),
            "is_extended_frame": str(bool(msg.is_extended_frame)).lower()}
    return pa.schema(fields, metadata=meta)


def decode_to_parquet(log: Path, dbc: Path, out: Path, chunk_frames: int = 1 << 16,
                      progress: bool | None = None, force: bool = False) -> dict[str, Any]:
    """Decode ``log`` with ``dbc`` into ``out/<message>.parquet`` files.

    Each file is written under a temporary name (``.<name>.partial-PID.parquet``,
    :func:`scorpio.pipeline.output.temporary_name`) and renamed
    when the log has been read to the end (also when the log was damaged: the file then
    holds what was salvaged, and the summary says the log was partial).

    Returns
    -------
    dict
        Summary: ``read`` (the reader's report), ``decode`` (the decoder's counts),
        ``files`` (message label -> file, rows).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn

    from scorpio.pipeline.logs.decode import Decoder, key_label, load_dbc
    from scorpio.pipeline.logs.readers import open_log
    from scorpio.pipeline.output import claim_output, inside, safe_name, temporary_name

    reader = open_log(log, chunk_frames=chunk_frames)
    db = load_dbc(dbc)
    if reader.kind != "can":
        raise ConfigError(f"{log}: a {reader.format} log has no CAN frames to decode")
    claim_output(out, "decode", force=force, inputs=[log, dbc])
    decoder = Decoder(db)
    names: dict[int, str] = {}
    taken: set[str] = set()

    def file_of(fid: int) -> Path:
        # message names come from the DBC (cantools takes them from the attribute
        # SystemMessageLongSymbol when it is there): never a path, unique in `out`
        if fid not in names:
            names[fid] = safe_name(decoder.label(fid), taken)
        return inside(out, f"{names[fid]}.parquet")

    writers: dict[int, Any] = {}
    rows: dict[int, int] = {}
    tmp: dict[int, Path] = {}
    size = reader.report.file_size
    show = progress if progress is not None else (size >= PROGRESS_MIN_BYTES
                                                  and sys.stderr.isatty())
    bar = Progress(TextColumn("decoding"), BarColumn(), DownloadColumn(),
                   TimeRemainingColumn(), transient=True, disable=not show)
    done = False
    try:
        with reader, bar:
            task = bar.add_task("decode", total=size)
            for chunk in reader:
                for fid, blk in decoder.decode_chunk(chunk).items():
                    if fid not in writers:
                        schema = _parquet_schema(decoder, fid, blk)
                        tmp[fid] = temporary_name(file_of(fid))
                        writers[fid] = pq.ParquetWriter(tmp[fid], schema)
                        rows[fid] = 0
                    w = writers[fid]
                    arrays = [pa.array(blk.timestamps_ns)] + [
                        pa.array(np.ascontiguousarray(blk.columns[name]))
                        for name in w.schema.names[1:]]
                    w.write_table(pa.Table.from_arrays(arrays, schema=w.schema))
                    rows[fid] += len(blk)
                bar.update(task, completed=reader.position())
        done = True
    finally:
        for fid, w in writers.items():
            w.close()
            if done:
                os.replace(tmp[fid], file_of(fid))
            else:
                tmp[fid].unlink(missing_ok=True)
    files = {decoder.label(fid): {"file": str(file_of(fid)),
                                  "rows": rows[fid], "frame_id": key_label(fid)}
             for fid in sorted(writers)}
    return {"read": reader.report.to_dict(), "decode": decoder.stats.to_dict(),
            "files": files}


def register(app: typer.Typer) -> None:
    """Add ``scorpio decode`` and ``scorpio reanalyze`` to the ``scorpio`` app."""
    register_reanalyze(app)

    @app.command("decode")
    def decode_cmd(
        log: Annotated[Path, typer.Argument(help="CAN log: .blf .asc .log .csv .trc .mf4")],
        dbc: Annotated[Path, typer.Option("--dbc", help="DBC file")],
        out: Annotated[Path, typer.Option("--out", help="output directory")],
        chunk_frames: Annotated[int, typer.Option(help="frames per chunk", min=1)] = 1 << 16,
        progress: Annotated[bool | None, typer.Option(
            "--progress/--no-progress", help="progress bar (default: long logs, terminal)"
        )] = None,
        json_summary: Annotated[bool, typer.Option(
            "--json", help="print the summary as JSON")] = False,
        force: Annotated[bool, typer.Option("--force", help=FORCE_HELP)] = False,
    ) -> None:
        """Decode every DBC message of a CAN log into Parquet (one file per message).

        Exit status 3 if the log was damaged (what could be read is written).
        """
        summary = decode_to_parquet(log, dbc, out, chunk_frames, progress, force=force)
        rd, dc = summary["read"], summary["decode"]
        if json_summary:
            print(json.dumps(summary, indent=2))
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


def _reanalyze_one(log: Path, out: Path, dbc: Path | None, signal_map: Path | None,
                   overrides: list[str], show: bool) -> dict[str, Any]:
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
                        progress=progress)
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
            "--set", help="override kf.KEY=VALUE or cog.KEY=VALUE (repeatable)")] = None,
        out: Annotated[Path | None, typer.Option(
            "--out", help="output directory (default reanalysis/<log stem>); with several "
                          "logs, one subdirectory per log")] = None,
        progress: Annotated[bool | None, typer.Option(
            "--progress/--no-progress", help="progress bar (default: long logs, terminal)"
        )] = None,
        force: Annotated[bool, typer.Option("--force", help=FORCE_HELP)] = False,
    ) -> None:
        """Re-run the attitude filter and the CoG identification on logs, offline.

        Writes reanalysis.parquet, metrics.json, report.md and figures per log.
        Exit status 2 on bad input, 3 if a log was damaged (what was read is analysed),
        130 on Ctrl-C (nothing half-written under the final names).
        """
        from scorpio.errors import EXIT_PARTIAL, ScorpioError
        from scorpio.pipeline.cli._common import on_interrupt
        from scorpio.pipeline.output import claim_output, inside, safe_name

        worst = 0
        taken: set[str] = set()
        if out is not None and len(logs) > 1:
            # several logs: OUT holds one reanalysis per log
            claim_output(out, "reanalyze", force=force, inputs=logs)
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
            try:
                claim_output(target, "reanalyze", force=force, create=False, inputs=logs)
            except ScorpioError as exc:
                print(f"error: {exc}", file=sys.stderr)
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
                    m = _reanalyze_one(log, target, dbc, signal_map, list(set_ or []), show)
            except ScorpioError as exc:
                print(f"error: {exc}", file=sys.stderr)
                worst = max(worst, exc.exit_code)
                continue
            print(_summary_line(log, target, m))
            if m.get("partial"):
                rd = m["read"]
                print(f"error: {log}: damaged log, read {rd.get('frames_read')} frames up to "
                      f"{rd.get('broke_at')}; what was read is reanalysed in {target}",
                      file=sys.stderr)
                worst = max(worst, EXIT_PARTIAL)
        if worst:
            raise typer.Exit(worst)


def _summary_line(log: Path, target: Path, m: dict[str, Any]) -> str:
    import math

    deg = 180.0 / math.pi
    parts = [f"{log}: {m['choices']['kind']} -> {target}"]
    on = m.get("theta_off_vs_ctl_theta_hat")
    if on and on.get("n"):
        parts.append("theta vs online: " + ("bit-exact" if on["exact"] else
                                            f"max |diff| {on['max_abs']:.2g} rad"))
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
