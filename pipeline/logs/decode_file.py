"""A CAN log decoded with a DBC into files: one Parquet (or CSV) file per message.

:func:`decode_log` is ``scorpio decode``'s work, for a library caller as for the command
line (which only parses its options and prints the summary): the log is read through the
readers (:func:`scorpio.pipeline.logs.readers.open_log`), decoded in columns by
:class:`~scorpio.pipeline.logs.decode.Decoder` and written with pyarrow, under the
output policy (:mod:`scorpio.pipeline.output`).
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.errors import ConfigError

#: Files larger than this get a progress bar (when stderr is a terminal or forced).
PROGRESS_MIN_BYTES = 4 << 20

#: Output formats of ``scorpio decode``.
DECODE_FORMATS = ("parquet", "csv")


def _parquet_schema(decoder: Any, fid: int, block: Any, names: list[str]) -> Any:
    import pyarrow as pa

    from scorpio.pipeline.logs.decode import key_label

    msg = decoder.by_id[fid].message
    fields = [pa.field("timestamp_ns", pa.int64())]
    for sig in msg.signals:
        if sig.name not in names:
            continue
        col = block.columns[sig.name]
        meta = {"unit": sig.unit or "", "scale": repr(sig.scale), "offset": repr(sig.offset)}
        if sig.choices:
            meta["choices"] = json.dumps({int(k): str(v) for k, v in sig.choices.items()})
        fields.append(pa.field(sig.name, pa.from_numpy_dtype(col.dtype), metadata=meta))
    meta = {"message": msg.name, "frame_id": key_label(fid),
            "is_extended_frame": str(bool(msg.is_extended_frame)).lower()}
    return pa.schema(fields, metadata=meta)


def _signal_selection(db: Any, signals: list[str] | None) -> dict[str, list[str]] | None:
    """``--signals`` (``Signal`` or ``Message.Signal``, repeatable or comma-separated) ->
    message name -> its selected signals; None: every signal."""
    if not signals:
        return None
    wanted = [x.strip() for s in signals for x in s.split(",") if x.strip()]
    out: dict[str, list[str]] = {}
    for w in wanted:
        msg_name, _, sig_name = w.rpartition(".")
        hits = [(m.name, s.name) for m in db.messages for s in m.signals
                if s.name == sig_name and (not msg_name or m.name == msg_name)]
        if not hits:
            raise ConfigError(f"--signals: {w!r} is not a signal of the DBC")
        for m, sname in hits:
            if sname not in out.setdefault(m, []):
                out[m].append(sname)
    return out


def decode_log(log: Path, dbc: Path, out: Path, fmt: str = "parquet",
               signals: list[str] | None = None, start: float | None = None,
               stop: float | None = None, chunk_frames: int = 1 << 16,
               progress: bool | None = None, force: bool = False) -> dict[str, Any]:
    """Decode ``log`` with ``dbc`` into ``out/<message>.parquet`` (or ``.csv``) files.

    Parameters
    ----------
    fmt : str
        ``parquet`` (signal units, scales and value tables in the field metadata) or
        ``csv`` (``timestamp_ns`` and one column per signal).
    signals : list of str, optional
        Only these signals (``Signal`` or ``Message.Signal``); messages without any of
        them are not written.
    start, stop : float, optional
        Only frames from ``start`` to before ``stop``, in s from the log's first frame.
    force : bool
        Let ``out`` replace a directory another scorpio command wrote (the output
        policy, :func:`scorpio.pipeline.output.claim_output`).

    The files are written into a hidden temporary directory beside ``out``
    (:func:`scorpio.pipeline.output.atomic_dir`) that takes ``out``'s place when the log
    has been read to the end (also when the log was damaged: the files then hold what was
    salvaged, and the summary says the log was partial): an earlier output is replaced
    whole (no file of an earlier decode is left beside the new ones), and a failure
    leaves it as it was.

    Returns
    -------
    dict
        Summary: ``read`` (the reader's report), ``decode`` (the decoder's counts),
        ``files`` (message label -> file, rows), ``warning`` (why few frames decoded, or
        None; :func:`~scorpio.pipeline.logs.decode.diagnose`).
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn

    from scorpio.pipeline.logs.decode import Decoder, diagnose, key_label, load_dbc
    from scorpio.pipeline.logs.readers import open_log
    from scorpio.pipeline.output import atomic_dir, claim_output, inside, safe_name

    if fmt not in DECODE_FORMATS:
        raise ConfigError(f"--format: expected one of {', '.join(DECODE_FORMATS)}, got {fmt!r}")
    if start is not None and stop is not None and stop <= start:
        raise ConfigError(f"--stop {stop} must be after --start {start}")
    reader = open_log(log, chunk_frames=chunk_frames)
    db = load_dbc(dbc)
    if reader.kind != "can":
        raise ConfigError(f"{log}: a {reader.format} log has no CAN frames to decode")
    selection = _signal_selection(db, signals)
    claim_output(out, "decode", force=force, inputs=[log, dbc], create=False)
    out = Path(out)
    decoder = Decoder(db, only=None if selection is None else list(selection))
    file_names: dict[int, str] = {}
    taken: set[str] = set()

    def file_of(fid: int, root: Path = out) -> Path:
        # message names come from the DBC (cantools takes them from the attribute
        # SystemMessageLongSymbol when it is there): never a path, unique in `out`
        if fid not in file_names:
            file_names[fid] = safe_name(decoder.label(fid), taken)
        return inside(root, f"{file_names[fid]}.{fmt}")

    writers: dict[int, Any] = {}
    schemas: dict[int, Any] = {}
    rows: dict[int, int] = {}
    size = reader.report.file_size
    show = progress if progress is not None else (size >= PROGRESS_MIN_BYTES
                                                  and sys.stderr.isatty())
    bar = Progress(TextColumn("decoding"), BarColumn(), DownloadColumn(),
                   TimeRemainingColumn(), transient=True, disable=not show)
    t0: int | None = None
    # every file in the temporary directory until the log has been read to the end: on
    # leaving the stack each writer is closed, then the directory takes out's place (or,
    # on an exception, is removed) by output.atomic_dir
    with atomic_dir(out, command="decode") as tmp_dir, contextlib.ExitStack() as stack, \
            reader, bar:
        task = bar.add_task("decode", total=size)
        for chunk in reader:
            if t0 is None:
                t0 = int(chunk.timestamps_ns.min())
            if start is not None or stop is not None:
                rel = chunk.timestamps_ns - t0
                keep = np.ones(len(chunk), bool)
                if start is not None:
                    keep &= rel >= round(start * 1e9)
                if stop is not None:
                    keep &= rel < round(stop * 1e9)
                chunk = chunk.take(keep)
            for fid, blk in decoder.decode_chunk(chunk).items():
                if fid not in writers:
                    msg = decoder.by_id[fid].message
                    names = [s.name for s in msg.signals
                             if selection is None or s.name in selection[msg.name]]
                    schema = schemas[fid] = _parquet_schema(decoder, fid, blk, names)
                    path = file_of(fid, tmp_dir)
                    writers[fid] = (pq.ParquetWriter(path, schema) if fmt == "parquet"
                                    else pacsv.CSVWriter(path, schema))
                    stack.callback(writers[fid].close)
                    rows[fid] = 0
                schema = schemas[fid]
                arrays = [pa.array(blk.timestamps_ns)] + [
                    pa.array(np.ascontiguousarray(blk.columns[name]))
                    for name in schema.names[1:]]
                writers[fid].write_table(pa.Table.from_arrays(arrays, schema=schema))
                rows[fid] += len(blk)
            bar.update(task, completed=reader.position())
    files = {decoder.label(fid): {"file": str(file_of(fid)),
                                  "rows": rows[fid], "frame_id": key_label(fid)}
             for fid in sorted(writers)}
    warning = diagnose(decoder.stats, db) if selection is None else None
    return {"read": reader.report.to_dict(), "decode": decoder.stats.to_dict(),
            "files": files, "warning": warning}


def decode_to_parquet(log: Path, dbc: Path, out: Path, chunk_frames: int = 1 << 16,
                      progress: bool | None = None, force: bool = False) -> dict[str, Any]:
    """Every DBC message of ``log`` into ``out/<message>.parquet`` (:func:`decode_log`)."""
    return decode_log(log, dbc, out, "parquet", chunk_frames=chunk_frames, progress=progress,
                      force=force)
