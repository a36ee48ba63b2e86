"""``scorpio decode`` (every DBC message of a CAN log into Parquet files) and
``scorpio reanalyze`` (offline attitude filter, CoG identification and batch balance
offset of logs, :mod:`scorpio.pipeline.reanalysis`).
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from scorpio.errors import ConfigError, PartialLogError
from scorpio.pipeline.cli._common import FORCE_HELP, Json, print_json
from scorpio.pipeline.logs.catalog import CAN_READ_FORMATS

#: Files larger than this get a progress bar (when stderr is a terminal or forced).
PROGRESS_MIN_BYTES = 4 << 20
#: The suffixes of CAN logs the readers take (the one list: logs.catalog).
CAN_READ_SUFFIXES = tuple(f".{f}" for f in CAN_READ_FORMATS)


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
        json_out: Json = False,
    ) -> None:
        """Re-run the attitude filter and the CoG identification on logs, offline.

        Writes reanalysis.parquet, metrics.json, report.md, report.html and figures
        per log.
        Exit status 2 on bad input, 3 if a log was damaged (what was read is analysed),
        130 on Ctrl-C (nothing half-written under the final names).
        """
        from scorpio.errors import EXIT_PARTIAL, ScorpioError
        from scorpio.pipeline.cli._common import on_interrupt
        from scorpio.pipeline.output import claim_output, inside, safe_name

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
                    m = _reanalyze_one(log, target, dbc, signal_map, list(set_ or []), show)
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
            # the Kalman gate's warnings (pipeline/reanalysis/replay.py: rejections)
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
