"""What a log holds, without decoding it: ``scorpio info`` (like ``cantools dump`` for a
log, or asammdf's channel list).

:func:`log_info` reads any log :func:`~scorpio.pipeline.logs.readers.open_log` reads and
returns its format, duration, frame count and, per CAN ID, the count, rate, DLCs and first
and last time (vectorised per chunk: one stable sort by ID); per topic of an MCAP or a
ROS 2 bag, the message type, count, rate and fields. With a DBC, each ID gets its
message and signal names, and the IDs the DBC does not know and the DBC messages the log
does not carry are listed. No DBC is needed. With a signal map, the file is read as the map
describes it (a ``csv`` map: a table under any suffix, headerless, whitespace-separated)
and each mapped channel is listed (samples, rate, range in its canonical unit); a file no
reader classifies gets the one line that says how to read it (:data:`HOW_TO_READ`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from scorpio.errors import LogFormatError
from scorpio.pipeline.logs.readers.base import DEFAULT_CHUNK_FRAMES, CanChunk

#: What a file no reader classifies (an unknown suffix, a ``.csv`` without a header or a
#: time column) is told: it may well be a table a signal map reads.
HOW_TO_READ = ('to read it as a table, give a signal map with source = "csv" and '
               'columns = [...] (scorpio info FILE --signal-map MAP): see '
               'docs/logs_reading.md, "Headerless tables"')


def can_keys(chunk: CanChunk) -> np.ndarray:
    """The cantools message key of every frame (bit 31 set for extended IDs), int64.

    Vectorised :func:`~scorpio.pipeline.logs.decode.message_key`.
    """
    aid = chunk.arbitration_id.astype(np.int64)
    ext = chunk.is_extended | (aid > 0x7FF)
    return aid | (ext.astype(np.int64) << 31)


def _rate(count: int, first: int, last: int) -> float:
    """Mean rate in Hz: (count - 1) intervals over the span (NaN for one frame)."""
    return (count - 1) / ((last - first) / 1e9) if count > 1 and last > first else float("nan")


def _open(path: str | Path, signal_map: Any, chunk_frames: int) -> Any:
    """The reader of ``path``: by the map (:func:`~scorpio.pipeline.logs.signal_map.
    open_mapped`) or by its suffix; a file no reader classifies is refused with
    :data:`HOW_TO_READ` added to its one line."""
    if signal_map is not None:
        from scorpio.pipeline.logs.signal_map import open_mapped

        return open_mapped(path, signal_map, chunk_frames)
    try:
        from scorpio.pipeline.logs.readers.formats import open_log

        return open_log(path, chunk_frames=chunk_frames)
    except LogFormatError as exc:
        msg = str(exc)
        p = Path(path)
        from scorpio.pipeline.logs.readers.formats import READERS

        unclassified = (p.is_file() and (p.suffix.lower() not in READERS
                                         or "no time column" in msg))
        if not unclassified:
            raise
        raise LogFormatError(f"{msg.rstrip('.')}; {HOW_TO_READ}") from None


def _mapped_channels(path: str | Path, smap: Any, chunk_frames: int,
                     dbc: str | Path | None = None) -> list[dict]:
    """Each channel of ``smap`` read from ``path``: samples, mean rate, first and last
    time (s from the log's first sample of any channel), min and max in its canonical
    unit (a CAN log's map needs ``dbc``, one line otherwise)."""
    from scorpio.pipeline.logs.signal_map import CANONICAL, load_channels

    data = load_channels(path, smap, dbc=dbc, chunk_frames=chunk_frames)
    starts = [int(t.min()) for t, _ in data.channels.values() if t.size]
    t0 = min(starts) if starts else 0
    rows = []
    for name, spec in smap.channels.items():
        t, v = data.channels.get(name, (np.zeros(0, np.int64), np.zeros(0)))
        row: dict[str, Any] = {
            "channel": name, "unit": CANONICAL.get(name, spec.unit or "1"),
            "from": (f"expr {spec.expr.text}" if spec.expr is not None
                     else f"{spec.source}:{spec.field}" if spec.source else spec.field),
            "count": int(t.size)}
        if t.size:
            row.update(rate_hz=_rate(int(t.size), int(t.min()), int(t.max())),
                       first_s=(int(t.min()) - t0) / 1e9, last_s=(int(t.max()) - t0) / 1e9,
                       min=float(np.min(v)), max=float(np.max(v)))
        rows.append(row)
    return rows


def log_info(path: str | Path, dbc: str | Path | None = None,
             chunk_frames: int = DEFAULT_CHUNK_FRAMES,
             signal_map: str | Path | None = None) -> dict[str, Any]:
    """Summarise a log: format, duration, frames, and per CAN ID or per topic.

    Parameters
    ----------
    path : path
        Any readable log (CAN formats, MCAP, ROS 2 bag, CSV table).
    dbc : path, optional
        A DBC: names the message and signals of each ID and lists unknown IDs.
    signal_map : path, optional
        A signal map (file or shipped name): the file is read as it describes it and
        ``channels`` lists each mapped channel (a CAN log's map needs ``dbc``).

    Returns
    -------
    dict
        ``path``, ``format``, ``kind`` (``can`` / ``table``), ``frames``, ``start_ns``,
        ``end_ns``, ``duration_s``; CAN: ``ids`` (list of dicts ``id``, ``count``,
        ``rate_hz``, ``dlc`` (list of the DLCs seen), ``first_s``, ``last_s``
        (from the log's first frame), and with a DBC ``message``, ``signals``) and,
        with a DBC, ``unknown_ids`` and ``dbc_messages_absent``; tables: ``topics``
        (``topic``, ``type``, ``count``, ``rate_hz``, ``first_s``, ``last_s``,
        ``fields``); ``read``: the reader's report; with a map, ``signal_map`` and
        ``channels`` (``channel``, ``unit``, ``from``, ``count``, ``rate_hz``,
        ``first_s``, ``last_s``, ``min``, ``max``).
    """
    from scorpio.pipeline.logs.decode import key_label, load_dbc

    db = load_dbc(dbc) if dbc is not None else None
    smap = None
    if signal_map is not None:
        from scorpio.pipeline.logs.signal_map import load_signal_map

        smap = load_signal_map(signal_map)
    reader = _open(path, smap, chunk_frames)
    per: dict[Any, list] = {}  # key -> [count, first, last, set of DLCs] / topic -> ...
    fields: dict[str, list[str]] = {}
    t_min, t_max = None, None
    with reader:
        for chunk in reader:
            if isinstance(chunk, CanChunk):
                keys = can_keys(chunk)
                order = np.argsort(keys, kind="stable")
                k_sorted = keys[order]
                starts = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
                ts = chunk.timestamps_ns[order]
                firsts = np.minimum.reduceat(ts, starts)
                lasts = np.maximum.reduceat(ts, starts)
                counts = np.diff(np.r_[starts, len(keys)])
                dlcs = chunk.dlc[order]
                for j, s in enumerate(starts):
                    key = int(k_sorted[s])
                    e = s + int(counts[j])
                    entry = per.setdefault(key, [0, int(firsts[j]), int(lasts[j]), set()])
                    entry[0] += int(counts[j])
                    entry[1] = min(entry[1], int(firsts[j]))
                    entry[2] = max(entry[2], int(lasts[j]))
                    entry[3].update(np.unique(dlcs[s:e]).tolist())
                lo, hi = int(chunk.timestamps_ns.min()), int(chunk.timestamps_ns.max())
            else:
                entry = per.setdefault(chunk.topic, [0, None, None, set()])
                entry[0] += len(chunk)
                lo, hi = int(chunk.timestamp_ns.min()), int(chunk.timestamp_ns.max())
                entry[1] = lo if entry[1] is None else min(entry[1], lo)
                entry[2] = hi if entry[2] is None else max(entry[2], hi)
                cols = fields.setdefault(chunk.topic, [])
                cols.extend(c for c in chunk.columns if c not in cols)
            t_min = lo if t_min is None else min(t_min, lo)
            t_max = hi if t_max is None else max(t_max, hi)
    rep = reader.report
    t0 = t_min or 0
    out: dict[str, Any] = {
        "path": str(path), "format": rep.format, "kind": reader.kind,
        "frames": rep.frames_read, "start_ns": t_min, "end_ns": t_max,
        "duration_s": (t_max - t_min) / 1e9 if t_min is not None else 0.0,
    }
    if reader.kind == "can":
        known = {}
        if db is not None:
            from scorpio.pipeline.logs.decode import message_key

            known = {message_key(m.frame_id, m.is_extended_frame): m for m in db.messages}
        ids = []
        for key in sorted(per):
            count, first, last, dl = per[key]
            row = {"id": key_label(key), "count": count, "rate_hz": _rate(count, first, last),
                   "dlc": sorted(int(d) for d in dl), "first_s": (first - t0) / 1e9,
                   "last_s": (last - t0) / 1e9}
            if db is not None:
                m = known.get(key)
                row["message"] = m.name if m is not None else None
                row["signals"] = [s.name for s in m.signals] if m is not None else []
            ids.append(row)
        out["ids"] = ids
        if db is not None:
            out["dbc"] = str(dbc)
            out["unknown_ids"] = [r["id"] for r in ids if r["message"] is None]
            out["dbc_messages_absent"] = sorted(m.name for k, m in known.items()
                                                if k not in per)
    else:
        types = getattr(reader, "topics", None) or getattr(reader, "topic_types", {}) or {}
        out["topics"] = [
            {"topic": topic, "type": (types.get(topic, {}).get("type")
                                      if isinstance(types.get(topic), dict)
                                      else types.get(topic)),
             "count": per[topic][0], "rate_hz": _rate(*per[topic][:3]),
             "first_s": (per[topic][1] - t0) / 1e9, "last_s": (per[topic][2] - t0) / 1e9,
             "fields": fields.get(topic, [])}
            for topic in sorted(per)]
    out["read"] = rep.to_dict()
    if smap is not None:
        out["signal_map"] = smap.path
        out["channels"] = _mapped_channels(path, smap, chunk_frames, dbc)
    return out


def format_info(info: dict[str, Any], max_signals: int = 6) -> str:
    """The summary of :func:`log_info` as lines for a terminal (times in s, rates in Hz)."""
    lines = [f"{info['path']}: {info['format']}, {info['frames']} "
             f"{'frames' if info['kind'] == 'can' else 'messages'}, "
             f"{info['duration_s']:.3f} s"]
    if info["read"].get("partial"):
        lines[0] += f"; PARTIAL, broke at {info['read']['broke_at']}"
    if info["kind"] == "can":
        dbc = "dbc" in info
        lines[0] += f", {len(info['ids'])} IDs"
        lines.append(f"  {'ID':<12} {'count':>9} {'rate Hz':>9} {'DLC':<7} {'first s':>9} "
                     f"{'last s':>9}" + ("  message (signals)" if dbc else ""))
        for r in info["ids"]:
            line = (f"  {r['id']:<12} {r['count']:>9} {r['rate_hz']:>9.2f} "
                    f"{','.join(map(str, r['dlc'])):<7} {r['first_s']:>9.3f} "
                    f"{r['last_s']:>9.3f}")
            if dbc:
                if r["message"] is None:
                    line += "  (not in the DBC)"
                else:
                    sig = r["signals"]
                    more = f", ... {len(sig) - max_signals} more" \
                        if len(sig) > max_signals else ""
                    line += f"  {r['message']} ({', '.join(sig[:max_signals])}{more})"
            lines.append(line)
        if dbc:
            unk = info["unknown_ids"]
            lines.append(f"IDs not in the DBC: {len(unk)}" + (f" ({', '.join(unk)})"
                                                              if unk else ""))
            absent = info["dbc_messages_absent"]
            if absent:
                lines.append(f"DBC messages not in the log: {', '.join(absent)}")
    else:
        lines.append(f"  {'topic':<24} {'type':<28} {'count':>8} {'rate Hz':>9} "
                     f"{'first s':>9} {'last s':>9}  fields")
        for r in info["topics"]:
            f = r["fields"]
            more = f", ... {len(f) - max_signals} more" if len(f) > max_signals else ""
            lines.append(f"  {r['topic']:<24} {str(r['type'] or '-'):<28} {r['count']:>8} "
                         f"{r['rate_hz']:>9.2f} {r['first_s']:>9.3f} {r['last_s']:>9.3f}  "
                         f"{', '.join(f[:max_signals])}{more}")
    if "channels" in info:
        lines.append(f"channels of the signal map {info['signal_map']}:")
        lines.append(f"  {'channel':<16} {'unit':<7} {'count':>8} {'rate Hz':>9} "
                     f"{'min':>11} {'max':>11}  from")
        for r in info["channels"]:
            if r["count"]:
                lines.append(f"  {r['channel']:<16} {r['unit']:<7} {r['count']:>8} "
                             f"{r['rate_hz']:>9.2f} {r['min']:>11.5g} {r['max']:>11.5g}  "
                             f"{r['from']}")
            else:
                lines.append(f"  {r['channel']:<16} {r['unit']:<7} {0:>8} {'-':>9} "
                             f"{'-':>11} {'-':>11}  {r['from']} (not in the log)")
    return "\n".join(lines)
