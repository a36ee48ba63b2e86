"""Write a run as an MCAP file: JSON messages with JSON-schema schemas, one channel per stream.

Channels (``docs/logs.md``): ``/imu``, ``/encoders``, ``/compass``, ``/actuation``,
``/controller`` (every ``ctl_*`` column, without the prefix), ``/scenario``, ``/truth``
(one message per 5 ms row each) and ``/events`` (one per run event). A metadata record
``scorpio.run`` holds the run metadata. Foxglove conventions: message encoding
``json``, schema encoding ``jsonschema``, each schema an ``object`` with typed
``properties``; log_time = publish_time = start epoch + run time, ns.

Why the container is assembled here rather than with ``mcap.writer.Writer``:
``Writer.add_message`` costs ~4-5 µs per message in Python even with prebuilt bytes,
and ``json.dumps`` another ~6 µs; at 7 messages per 5 ms step that alone is several
times the whole closed loop's budget. So the per-row messages are serialised for a
whole column set at once with numpy (fixed-width JSON numbers, see
:func:`format_floats`), their MCAP Message records and Message Index records are laid
out as numpy byte matrices, and every other record (header, schemas, channels,
metadata, chunks, chunk indexes, statistics, summary offsets, footer) is written with
the ``mcap`` library's own record classes. The result reads back with
``mcap.reader.make_reader`` (indexed and streaming), CRCs included.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from scorpio.pipeline.logs.writers import DEFAULT_START_EPOCH
from scorpio.pipeline.output import atomic_path

#: Significant digits of every JSON float (relative error <= 1e-14, see format_floats).
FLOAT_DIGITS = 15
#: Width of a formatted float: sign, d, '.', 14 digits, 'e', sign, 3 digits, 2 spaces.
FLOAT_WIDTH = 24
#: Target uncompressed chunk size, bytes.
CHUNK_SIZE = 1 << 20
#: Rows serialised at a time (bounds the writer's memory to ~30 MB for any run length).
BLOCK_ROWS = 16384

#: Streams: topic, schema name, description, timeseries columns (in message order).
STREAMS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("/imu", "scorpio.Imu", "MPU-6500 IMU sample (specific force m/s2, rates rad/s)",
     ("acc_x", "acc_z", "gyro_y", "gyro_z")),
    ("/encoders", "scorpio.Encoders", "Wheel encoder counts relative to the body",
     ("enc_left", "enc_right")),
    ("/compass", "scorpio.Compass", "Magnetic compass heading, rad", ("heading",)),
    ("/actuation", "scorpio.Actuation", "Current set-points to the drivers, A",
     ("i_ref_left", "i_ref_right")),
    ("/controller", "scorpio.Controller", "Controller telemetry (ctl_* columns)", ()),
    ("/scenario", "scorpio.Scenario", "Scenario inputs applied during the step",
     ("F_push", "payload_mass", "payload_x", "payload_z", "support", "v_target",
      "yaw_rate_target")),
    ("/truth", "scorpio.Truth", "Plant truth (never seen by the controller)",
     ("x", "v", "theta", "omega", "yaw", "yaw_rate", "i_left", "i_right", "u_left",
      "u_right", "theta_eq", "fallen")),
)

_EVENT_NUMBERS = ("peak", "duration", "height", "mass", "x", "z", "v_target", "yaw_rate_target")

_MSG_HEADER = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"),
     ("pub", "<u8")]
)  # MCAP Message record prefix, 31 bytes, packed


def _digit_table(width: int) -> np.ndarray:
    """ASCII digits of 0 .. 10**width - 1, zero-padded, as a (10**width, width) table."""
    v = np.arange(10**width)
    out = np.empty((10**width, width), np.uint8)
    for j in range(width - 1, -1, -1):
        out[:, j] = 48 + v % 10
        v = v // 10
    return out


_POW10 = np.array([float(f"1e{k}") for k in range(-330, 331)])  # correctly rounded
_D4U = _digit_table(4).view("<u4").ravel()  # "0000".."9999" as little-endian words
_D2U = _digit_table(2).view("<u2").ravel().astype(np.uint32)
_SP = 0x20


def _float_words(x: np.ndarray) -> list[np.ndarray]:
    """The six little-endian 32-bit words of :func:`format_floats`, one array each."""
    x = np.asarray(x, dtype=np.float64)
    a = np.abs(x)
    finite = np.isfinite(x)
    nz = finite & (a > 0)
    safe = np.where(nz, a, 1.0)
    e = np.floor(np.log10(safe)).astype(np.int64)
    top = 10**FLOAT_DIGITS
    for _ in range(3):  # log10 can be off by one next to powers of ten
        k = (FLOAT_DIGITS - 1) - e
        if k.max(initial=0) <= 300:
            m = np.rint(safe * _POW10[k + 330])
        else:  # subnormals need two factors
            k1 = np.minimum(k, 300)
            m = np.rint(safe * _POW10[k1 + 330] * _POW10[k - k1 + 330])
        hi, lo = m >= top, m < top // 10
        if not (hi.any() or lo.any()):
            break
        e = e + hi - lo
    m = np.where(nz, np.minimum(m, top - 1), 0).astype(np.int64)
    e = np.where(nz, e, 0)
    # m = d0 . dA g1 g2 g3 dB (1 + 1 + 4 + 4 + 4 + 1 = 15 digits)
    d0, rest = np.divmod(m, 10**14)
    da, rest = np.divmod(rest, 10**13)
    hi12, db = np.divmod(rest, 10)
    g1, rest = np.divmod(hi12, 10**8)
    g2, g3 = np.divmod(rest, 10**4)
    x0, x12 = np.divmod(np.abs(e), 100)
    sign = np.where(np.signbit(x), ord("-"), _SP).astype(np.uint32)
    esign = np.where(e < 0, ord("-"), ord("+")).astype(np.uint32)
    words = [
        sign | ((48 + d0.astype(np.uint32)) << 8) | (ord(".") << 16)
        | ((48 + da.astype(np.uint32)) << 24),
        _D4U[g1],
        _D4U[g2],
        _D4U[g3],
        (48 + db.astype(np.uint32)) | (ord("e") << 8) | (esign << 16)
        | ((48 + x0.astype(np.uint32)) << 24),
        _D2U[x12] | np.uint32((_SP << 16) | (_SP << 24)),
    ]
    if not finite.all():
        bad = ~finite
        null = np.frombuffer(b"null".ljust(FLOAT_WIDTH), "<u4")
        for w, c in zip(words, null, strict=True):
            w[bad] = c
    return words


def format_floats(x: np.ndarray) -> np.ndarray:
    """Format floats as fixed-width JSON numbers, vectorised.

    Each value becomes 24 ASCII bytes ``±d.ddddddddddddddde±ddd`` followed by two
    spaces (a leading space instead of ``+``; JSON allows the spaces and leading zeros
    in the exponent), i.e. 15 significant digits; the relative error is <= 1e-14
    (rounding to 15 digits plus ~2 ulp from the power-of-ten scaling). Non-finite
    values become ``null`` padded with spaces (JSON has no NaN). The bytes are built as
    six little-endian 32-bit words per value, so every step is a contiguous numpy
    operation on a whole column.

    Parameters
    ----------
    x : numpy.ndarray
        float64 values, shape (n,).

    Returns
    -------
    numpy.ndarray
        uint8, shape (n, 24).
    """
    return np.stack(_float_words(x), axis=1).astype("<u4").view(np.uint8)


def format_ints(v: np.ndarray, width: int | None = None) -> np.ndarray:
    """Format integers as right-aligned JSON numbers of the column's width, vectorised.

    Parameters
    ----------
    v : numpy.ndarray
        int64 values, shape (n,).
    width : int, optional
        Output width, a multiple of 4; by default :func:`int_width` of ``v``.

    Returns
    -------
    numpy.ndarray
        uint8, shape (n, width).
    """
    v = np.asarray(v, dtype=np.int64)
    a = np.abs(v)
    w = int_width(v) if width is None else width
    digits = w - 1
    out = np.full((len(v), w), ord(" "), np.uint8)
    ndig = np.ones(len(v), np.int64)
    q = a.copy()
    for j in range(w - 1, 0, -1):
        d = q % 10
        q //= 10
        col = np.where((j == w - 1) | (a >= 10 ** (w - 1 - j)), 48 + d, ord(" "))
        out[:, j] = col
    for p in range(1, digits):
        ndig += a >= 10**p
    neg = np.flatnonzero(v < 0)
    out[neg, w - 1 - ndig[neg]] = ord("-")
    return out


def int_width(v: np.ndarray) -> int:
    """Bytes for the widest of ``v``: sign + digits, rounded up to whole 32-bit words."""
    digits = len(str(int(np.abs(np.asarray(v, dtype=np.int64)).max()))) if len(v) else 1
    return -(-(digits + 1) // 4) * 4


def format_bools(b: np.ndarray) -> np.ndarray:
    """Format booleans as ``true`` / ``false`` padded to 8 bytes, vectorised."""
    b = np.asarray(b, dtype=bool)
    out = np.empty((len(b), 8), np.uint8)
    out[:] = np.frombuffer(b"false   ", np.uint8)
    out[b] = np.frombuffer(b"true    ", np.uint8)
    return out


@dataclass
class _Field:
    key: str
    column: str
    kind: str  # "number" | "integer" | "boolean"


def _fields(ts: pd.DataFrame, columns: Sequence[str]) -> list[_Field]:
    out = [_Field("t", "t", "number")] if "t" in ts.columns else []
    for c in columns:
        if c not in ts.columns:
            continue  # a column this run lacks is left out of the schema and messages
        key = c[4:] if c.startswith("ctl_") else c
        dt = ts[c].dtype
        if pd.api.types.is_bool_dtype(dt):
            kind = "boolean"
        elif pd.api.types.is_integer_dtype(dt):
            kind = "integer"
        else:
            kind = "number"
        out.append(_Field(key, c, kind))
    return out


def _schema(name: str, description: str, fields: Sequence[_Field]) -> bytes:
    props: dict[str, Any] = {}
    for f in fields:
        props[f.key] = {"type": f.kind}
        if f.key == "t":
            props[f.key]["description"] = "run time, s"
    return json.dumps(
        {"title": name, "description": description, "type": "object", "properties": props},
        separators=(",", ":"),
    ).encode()


def _segments(ts: pd.DataFrame, fields: Sequence[_Field], int_widths: Mapping[str, int]
              ) -> list[Any]:
    """One stream's JSON object as segments: constant bytes, formatted (n, w) byte
    matrices (integers, booleans), or float columns still to be formatted in place."""
    segs: list[Any] = []
    for i, f in enumerate(fields):
        lead = ("{" if i == 0 else ",") + json.dumps(f.key) + ":"
        segs.append(lead.ljust(-(-len(lead) // 4) * 4).encode())
        col = ts[f.column].to_numpy()
        if f.kind == "boolean":
            segs.append(format_bools(col))
        elif f.kind == "integer":
            segs.append(format_ints(col, int_widths[f.column]))
        else:
            segs.append(col.astype(np.float64, copy=False))
    segs.append(b"}   " if fields else b" {} ")
    return segs


def _seg_width(seg: Any) -> int:
    if isinstance(seg, bytes):
        return len(seg)
    return FLOAT_WIDTH if seg.ndim == 1 else seg.shape[1]


def _fill_records(
    words: np.ndarray, offset: int, channel_id: int, log_ns: np.ndarray, segs: Sequence[Any],
    seq0: int,
) -> None:
    """Lay out one channel's MCAP Message records (31-byte prefix + JSON) for all rows.

    ``words`` is the column-major (row words, n) uint32 matrix of the whole step's
    records; this channel's record starts at word ``offset``. Column-major so that
    every write is one contiguous row; the chunk writer transposes it block by block.
    """
    n = words.shape[1]
    w = 1 + sum(_seg_width(s) for s in segs)  # payload: one space + the segments
    hdr = np.zeros((n, 8), "<u4")
    hb = hdr.view(np.uint8)
    hb[:, :11] = np.frombuffer(struct.pack("<BQH", Opcode.MESSAGE, 2 + 4 + 8 + 8 + w,
                                           channel_id), np.uint8)
    var = np.empty((n, 5), "<u4")  # sequence, log_time, publish_time
    var[:, 0] = np.arange(seq0, seq0 + n, dtype=np.uint64) & 0xFFFFFFFF
    var[:, 1:3] = log_ns.astype("<u8").view("<u4").reshape(n, 2)
    var[:, 3:5] = var[:, 1:3]
    hb[:, 11:31] = var.view(np.uint8)
    hb[:, 31] = _SP  # the payload's first byte, so that the segments start word-aligned
    pos = offset
    words[pos : pos + 8] = hdr.T
    pos += 8
    for seg in segs:
        nw = _seg_width(seg) // 4
        if isinstance(seg, bytes):
            words[pos : pos + nw] = np.frombuffer(seg, "<u4")[:, None]
        elif seg.ndim == 1:
            for j, col in enumerate(_float_words(seg)):
                words[pos + j] = col
        else:
            words[pos : pos + nw] = seg.view("<u4").T
        pos += nw


def _message_index(channel_id: int, times: np.ndarray, offsets: np.ndarray) -> bytes:
    rec = np.empty((len(times), 2), "<u8")
    rec[:, 0] = times
    rec[:, 1] = offsets
    body = rec.tobytes()
    return struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id,
                       len(body)) + body


def _compressor(name: str) -> Callable[[Any], bytes]:
    if name == "zstd":
        import zstandard

        c = zstandard.ZstdCompressor(level=1)
        return c.compress
    if name == "lz4":
        import lz4.frame

        return lambda b: lz4.frame.compress(b, compression_level=0)
    if name == "":
        return lambda b: b
    raise ValueError(f"unknown MCAP compression {name!r} (zstd, lz4 or '')")


def _event_json(ev: Mapping[str, Any]) -> bytes:
    def clean(v: Any) -> Any:
        if isinstance(v, (np.generic,)):
            v = v.item()
        if isinstance(v, float) and not np.isfinite(v):
            return None
        return v

    return json.dumps({k: clean(v) for k, v in ev.items()}, separators=(",", ":"),
                      default=str).encode()


#: run.json keys that hold wall-clock measurements: kept out of the log, so that identical
#: runs give byte-identical ``log.mcap`` files (they stay in run.json)
WALL_TIME_KEYS = frozenset({"sim_wall_time_s"})


def _meta_strings(meta: Mapping[str, Any]) -> dict[str, str]:
    out = {}
    for k, v in meta.items():
        if k in WALL_TIME_KEYS:
            continue
        out[str(k)] = v if isinstance(v, str) else json.dumps(v, default=str)
    return out


# ------------------------------------------------------------------ schemas and channels


@dataclass
class _Layout:
    """The file's schemas and channels and the byte layout of one step's records.

    ``schemas`` / ``channels`` hold one entry per stream of :data:`STREAMS` (ids 1..7)
    and the ``/events`` channel last (id :attr:`ev_sid`); ``fields`` the JSON fields of
    each per-step stream; a step's records are laid out stream after stream,
    ``row_w`` bytes in all, stream ``k`` starting at byte ``col_off[k]``.
    """

    schemas: list[Schema]
    channels: list[Channel]
    fields: list[list[_Field]]
    int_widths: dict[str, int]
    row_w: int
    col_off: np.ndarray
    ev_sid: int


def _event_schema(sid: int) -> Schema:
    props: dict[str, Any] = {"t": {"type": "number", "description": "onset, run time, s"},
                             "kind": {"type": "string"}}
    props.update({k: {"type": "number"} for k in _EVENT_NUMBERS})
    return Schema(id=sid, name="scorpio.Event", encoding="jsonschema",
                  data=json.dumps({"title": "scorpio.Event", "type": "object",
                                   "description": "Scenario event (docs/interfaces.md)",
                                   "properties": props}).encode())


def _layout(ts: pd.DataFrame) -> _Layout:
    """Schemas, channels and record layout of ``ts``'s streams (a column the run lacks is
    left out; ``/controller`` takes every ``ctl_*`` column)."""
    ctl = tuple(c for c in ts.columns if str(c).startswith("ctl_"))
    schemas: list[Schema] = []
    channels: list[Channel] = []
    stream_fields: list[list[_Field]] = []
    for sid, (topic, sname, desc, cols) in enumerate(STREAMS, start=1):
        fields = _fields(ts, ctl if topic == "/controller" else cols)
        schemas.append(Schema(id=sid, name=sname, encoding="jsonschema",
                              data=_schema(sname, desc, fields)))
        channels.append(Channel(id=sid, topic=topic, message_encoding="json", schema_id=sid,
                                metadata={}))
        stream_fields.append(fields)
    ev_sid = len(STREAMS) + 1
    schemas.append(_event_schema(ev_sid))
    channels.append(Channel(id=ev_sid, topic="/events", message_encoding="json",
                            schema_id=ev_sid, metadata={}))
    int_widths = {f.column: int_width(ts[f.column].to_numpy())
                  for fs in stream_fields for f in fs if f.kind == "integer"}
    widths = [_MSG_HEADER.itemsize + 1 + sum(_seg_width(s) for s in
                                             _segments(ts.iloc[:0], fs, int_widths))
              for fs in stream_fields]  # prefix 31 + payload (a space + the segments)
    col_off = np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(np.int64)
    return _Layout(schemas, channels, stream_fields, int_widths, sum(widths), col_off, ev_sid)


# ------------------------------------------------------------------ per-step messages


def _step_records(ts: pd.DataFrame, lay: _Layout, log_ns: np.ndarray, a: int, b: int
                  ) -> np.ndarray:
    """Records of rows a..b as a column-major (row words, b - a) uint32 matrix: column k
    holds every per-step channel's record of step a + k, so its transpose in C order is
    the time-ordered message stream."""
    words = np.empty((lay.row_w // 4, b - a), "<u4")
    blk = ts.iloc[a:b]
    for k, fields in enumerate(lay.fields):
        _fill_records(words, int(lay.col_off[k]) // 4, k + 1, log_ns[a:b],
                      _segments(blk, fields, lay.int_widths), seq0=a)
    return words


# ------------------------------------------------------------------ events


@dataclass
class _Events:
    """The ``/events`` messages in time order: their Message records, log times (ns), and
    the row after which each is inserted into the per-step stream."""

    records: list[bytes]
    times: list[int]
    rows: np.ndarray


def _events(events: Sequence[Mapping[str, Any]], t: np.ndarray, epoch_ns: int,
            ev_sid: int) -> _Events:
    ev_list = sorted(events, key=lambda e: float(e.get("t", 0.0)))
    times = [int(epoch_ns + round(float(e.get("t", 0.0)) * 1e9)) for e in ev_list]
    rows = np.searchsorted(t, [float(e.get("t", 0.0)) for e in ev_list], side="right")
    records = []
    for seq, (e, lt) in enumerate(zip(ev_list, times, strict=True)):
        data = _event_json(e)
        records.append(struct.pack("<BQHIQQ", Opcode.MESSAGE, 22 + len(data), ev_sid, seq,
                                   lt, lt) + data)
    return _Events(records, times, rows)


def _chunk_events(ev: _Events, a: int, b: int, first: bool, last: bool) -> list[int]:
    """Indices of the events written in the chunk of rows a..b.

    An event goes into the chunk of the row it follows. The first chunk also takes the
    events at or before its first row, and the last chunk every event after the run's
    last row: a run that ended early (a fall, an error, Ctrl-C) keeps the events it did
    not reach, and a run with no rows at all is one chunk of events only.
    """
    return [j for j, r in enumerate(ev.rows)
            if (a < r <= b) or (first and r <= a) or (last and r > b)]


def _interleave(rows: np.ndarray, a: int, b: int, sel: Sequence[int], ev: _Events,
                row_w: int) -> tuple[bytes, np.ndarray, list[int]]:
    """The chunk's data: the step records of rows a..b with the selected events inserted
    after their rows. Returns (data, bytes of events before each row, each event's
    offset in the data)."""
    pieces: list[bytes] = []
    shift = np.zeros(b - a, np.int64)  # bytes of events before each row
    offsets: list[int] = []
    pos, done = a, 0
    for j in sel:
        r = int(min(max(ev.rows[j], a), b))
        pieces.append(rows[pos - a : r - a])
        done += (r - pos) * row_w
        shift[r - a:] += len(ev.records[j])
        offsets.append(done)
        pieces.append(ev.records[j])
        done += len(ev.records[j])
        pos = r
    pieces.append(rows[pos - a : b - a])
    data = b"".join(pieces) if sel else rows.reshape(-1)
    return data, shift, offsets


# ------------------------------------------------------------------ chunks


def _write_chunk(f: Any, rb: RecordBuilder, data: Any, compression: str,
                 compress: Callable[[Any], bytes], times: list[int]) -> tuple[Chunk, int, int]:
    """Write one Chunk record of ``data``; returns (chunk, its offset, its record length)."""
    compressed = compress(data)
    chunk = Chunk(compression=compression, data=compressed,
                  message_start_time=min(times), message_end_time=max(times),
                  uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data))
    start = f.tell()
    chunk.write(rb)
    rec = rb.end()
    f.write(rec)
    return chunk, start, len(rec)


def _write_message_indexes(f: Any, lay: _Layout, log_ns: np.ndarray, base: np.ndarray,
                           ev_times: list[int], ev_offsets: list[int], stats: Statistics
                           ) -> tuple[dict[int, int], int]:
    """Write the Message Index records after a chunk: per-step channels, then ``/events``
    if the chunk holds any; counts the messages in ``stats``. Returns (offset of each
    channel's index, total length)."""
    mi_start = f.tell()
    offsets: dict[int, int] = {}
    parts = []
    pos = mi_start
    n = len(base)
    for k, ch in enumerate(lay.channels[:-1]):
        rec = _message_index(ch.id, log_ns, base + lay.col_off[k])
        offsets[ch.id] = pos
        parts.append(rec)
        pos += len(rec)
        stats.channel_message_counts[ch.id] = stats.channel_message_counts.get(ch.id, 0) + n
    if ev_times:
        rec = _message_index(lay.ev_sid, np.array(ev_times, np.uint64),
                             np.array(ev_offsets, np.int64))
        offsets[lay.ev_sid] = pos
        parts.append(rec)
        pos += len(rec)
        stats.channel_message_counts[lay.ev_sid] = (
            stats.channel_message_counts.get(lay.ev_sid, 0) + len(ev_times))
    f.write(b"".join(parts))
    return offsets, pos - mi_start


def _write_data(f: Any, rb: RecordBuilder, ts: pd.DataFrame, lay: _Layout, ev: _Events,
                log_ns: np.ndarray, compression: str, compress: Callable[[Any], bytes],
                chunk_size: int, stats: Statistics) -> list[ChunkIndex]:
    """Write the chunks of the data section (with their message indexes); returns their
    Chunk Index records and fills ``stats``."""
    n, row_w = len(ts), lay.row_w
    rows_per_chunk = max(1, chunk_size // max(row_w, 1))
    # rows are laid out in blocks of whole chunks (~16k rows), bounding memory
    block_rows = rows_per_chunk * max(1, BLOCK_ROWS // rows_per_chunk)
    bounds = list(range(0, n, rows_per_chunk)) + [n]
    if n == 0:
        bounds = [0, 0]
    blk_a, blk_b, words = 0, 0, np.zeros((row_w // 4, 0), "<u4")
    chunk_indexes: list[ChunkIndex] = []
    for ci in range(len(bounds) - 1):
        a, b = bounds[ci], bounds[ci + 1]
        if b > blk_b:
            blk_a, blk_b = a, min(n, a + block_rows)
            words = _step_records(ts, lay, log_ns, blk_a, blk_b)
        rows = np.ascontiguousarray(words[:, a - blk_a : b - blk_a].T).view(
            np.uint8).reshape(b - a, row_w)
        sel = _chunk_events(ev, a, b, first=ci == 0, last=ci == len(bounds) - 2)
        data, shift, ev_offsets = _interleave(rows, a, b, sel, ev, row_w)
        if len(data) == 0:
            continue
        times = [int(x) for x in log_ns[a:b][[0, -1]]] if b > a else []
        times += [ev.times[j] for j in sel]
        chunk, start, length = _write_chunk(f, rb, data, compression, compress, times)
        base = (np.arange(b - a, dtype=np.int64) * row_w) + shift
        mi_offsets, mi_length = _write_message_indexes(
            f, lay, log_ns[a:b], base, [ev.times[j] for j in sel], ev_offsets, stats)
        chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time, chunk_start_offset=start,
            chunk_length=length, message_index_offsets=mi_offsets,
            message_index_length=mi_length, compression=compression,
            compressed_size=len(chunk.data), uncompressed_size=len(data)))
        if stats.message_count == 0:
            stats.message_start_time = chunk.message_start_time
        stats.message_start_time = min(stats.message_start_time, chunk.message_start_time)
        stats.message_end_time = max(stats.message_end_time, chunk.message_end_time)
        stats.message_count += (b - a) * len(lay.fields) + len(sel)
        stats.chunk_count += 1
    return chunk_indexes


# ------------------------------------------------------------------ header, metadata, summary


def _write_head(f: Any, rb: RecordBuilder, lay: _Layout, meta: Mapping[str, Any]
                ) -> MetadataIndex:
    """Magic, Header, the schemas and channels, and the ``scorpio.run`` metadata record
    (values that are not strings JSON-encoded); returns the metadata's index record."""
    f.write(MCAP0_MAGIC)
    Header(profile="", library="scorpio-anc mcap_writer").write(rb)
    for s in lay.schemas:
        s.write(rb)
    for c in lay.channels:
        c.write(rb)
    f.write(rb.end())
    offset = f.tell()
    Metadata(name="scorpio.run", metadata=_meta_strings(meta)).write(rb)
    rec = rb.end()
    f.write(rec)
    return MetadataIndex(offset=offset, length=len(rec), name="scorpio.run")


def _write_summary(f: Any, rb: RecordBuilder, lay: _Layout, stats: Statistics,
                   chunk_indexes: Sequence[ChunkIndex], meta_index: MetadataIndex) -> None:
    """Data End, the summary section (schemas, channels, statistics, chunk and metadata
    indexes), its offsets, the Footer (with the summary CRC) and the closing magic."""
    DataEnd(data_section_crc=0).write(rb)
    f.write(rb.end())
    summary_start = f.tell()
    sb = RecordBuilder()
    offsets: list[SummaryOffset] = []

    def group(opcode: Opcode, records: Sequence[Any]) -> None:
        start = sb.count
        for r in records:
            r.write(sb)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                     group_length=sb.count - start))

    group(Opcode.SCHEMA, lay.schemas)
    group(Opcode.CHANNEL, lay.channels)
    group(Opcode.STATISTICS, [stats])
    group(Opcode.CHUNK_INDEX, chunk_indexes)
    group(Opcode.METADATA_INDEX, [meta_index])
    summary_offset_start = summary_start + sb.count
    for o in offsets:
        o.write(sb)
    summary = sb.end()
    crc = zlib.crc32(summary)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                 summary_offset_start), crc)
    f.write(summary)
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
           summary_crc=crc).write(rb)
    f.write(rb.end())
    f.write(MCAP0_MAGIC)


# ------------------------------------------------------------------ the writer


def write_mcap(
    path: Path,
    ts: pd.DataFrame,
    events: Sequence[Mapping[str, Any]],
    meta: Mapping[str, Any],
    *,
    compression: str = "zstd",
    chunk_size: int = CHUNK_SIZE,
) -> int:
    """Write the run's ``log.mcap``.

    The file is laid out as: magic, header, schemas and channels, the run metadata
    (:func:`_write_head`); the data section, chunk by chunk, each the per-step messages
    of its rows with the events inserted in time order and followed by its message
    indexes (:func:`_write_data`); the summary and footer (:func:`_write_summary`).

    Parameters
    ----------
    path : Path
        Output file; written under a temporary name and renamed at the end.
    ts : pandas.DataFrame
        The run timeseries (``docs/interfaces.md``); may end early.
    events : sequence of dict
        The run's events (each with ``t`` and ``kind``).
    meta : Mapping
        Run metadata, stored as the ``scorpio.run`` metadata record (values that are not
        strings are JSON-encoded). ``meta["start_epoch"]`` (Unix s) sets time 0 of the
        log times (default :data:`DEFAULT_START_EPOCH`); ``meta["status"]`` flags an
        incomplete run.
    compression : str
        Chunk compression: ``"zstd"`` (default, level 1), ``"lz4"`` or ``""``.
    chunk_size : int
        Target uncompressed chunk size, bytes.

    Returns
    -------
    int
        Number of messages written.
    """
    path = Path(path)
    compress = _compressor(compression)
    epoch_ns = int(round(float(meta.get("start_epoch", DEFAULT_START_EPOCH)) * 1e9))
    n = len(ts)
    t = ts["t"].to_numpy(np.float64) if "t" in ts.columns else np.arange(n) * 0.005
    log_ns = (np.int64(epoch_ns) + np.rint(t * 1e9).astype(np.int64)).astype(np.uint64)
    lay = _layout(ts)
    ev = _events(events, t, epoch_ns, lay.ev_sid)
    rb = RecordBuilder()
    stats = Statistics(attachment_count=0, channel_count=len(lay.channels),
                       channel_message_counts={}, chunk_count=0, message_count=0,
                       message_end_time=0, message_start_time=0, metadata_count=1,
                       schema_count=len(lay.schemas))
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        meta_index = _write_head(f, rb, lay, meta)
        chunk_indexes = _write_data(f, rb, ts, lay, ev, log_ns, compression, compress,
                                    chunk_size, stats)
        _write_summary(f, rb, lay, stats, chunk_indexes, meta_index)
    return int(stats.message_count)
