"""``scorpio decode``: decode every DBC message of a CAN log into Parquet files.

(``scorpio reanalyze`` is added here by the reanalysis work, on top of
:func:`scorpio.pipeline.signal_map.load_channels` and :func:`scorpio.pipeline.align.align`.)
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

#: Files larger than this get a progress bar (when stderr is a terminal or forced).
PROGRESS_MIN_BYTES = 4 << 20


def _parquet_schema(decoder: Any, fid: int, block: Any) -> Any:
    import pyarrow as pa

    from scorpio.pipeline.decode import key_label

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
                      progress: bool | None = None) -> dict[str, Any]:
    """Decode ``log`` with ``dbc`` into ``out/<message>.parquet`` files.

    Each file is written under a temporary name (``.<name>.parquet.partial``) and renamed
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

    from scorpio.pipeline.decode import Decoder, key_label, load_dbc
    from scorpio.pipeline.io import open_log

    reader = open_log(log, chunk_frames=chunk_frames)
    db = load_dbc(dbc)
    if reader.kind != "can":
        raise ConfigError(f"{log}: a {reader.format} log has no CAN frames to decode")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the output directory ({exc.strerror})") \
            from None
    decoder = Decoder(db)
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
                        tmp[fid] = out / f".{decoder.label(fid)}.parquet.partial"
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
                os.replace(tmp[fid], out / f"{decoder.label(fid)}.parquet")
            else:
                tmp[fid].unlink(missing_ok=True)
    files = {decoder.label(fid): {"file": str(out / f"{decoder.label(fid)}.parquet"),
                                  "rows": rows[fid], "frame_id": key_label(fid)}
             for fid in sorted(writers)}
    return {"read": reader.report.to_dict(), "decode": decoder.stats.to_dict(),
            "files": files}


def register(app: typer.Typer) -> None:
    """Add ``scorpio decode`` to the ``scorpio`` app."""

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
    ) -> None:
        """Decode every DBC message of a CAN log into Parquet (one file per message).

        Exit status 3 if the log was damaged (what could be read is written).
        """
        summary = decode_to_parquet(log, dbc, out, chunk_frames, progress)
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
