"""MCAP (``.mcap``) read with the ``mcap`` library's sequential stream reader.

The project's own files carry JSON-encoded messages with ``jsonschema`` schemas (one
topic per message kind, written by ``scorpio.pipeline.logs.writers.mcap_writer``). Foreign
files are read too: messages whose channel encoding is not JSON (protobuf, ros2 CDR,
...) are skipped and counted by encoding in ``ReadReport.unknown_encodings``.

Each JSON message becomes a row of its topic's table: numeric and boolean fields
become columns, nested objects are flattened with dots (``imu.acc_x``), lists of
numbers with indices (``q.0``); strings and other values are ignored. Rows are handed
out per topic in :class:`~scorpio.pipeline.logs.readers.base.TableChunk` blocks of at most
``chunk_frames`` rows, so memory stays bounded.

The stream reader (rather than the indexed ``make_reader``) is used because it needs
no summary section: a file cut off mid-write (no footer) still yields every message
before the cut, and the read is reported as partial. Chunk CRCs are validated; a damaged
chunk is skipped and the chunks after it read (``emit_chunks``: the chunks are broken up
here, so the stream goes on past one that fails).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.pipeline.logs.readers.base import DEFAULT_CHUNK_FRAMES, LogReader, TableChunk

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_SIZE_LIMIT = 1 << 28  # a corrupted length must not allocate gigabytes


def flatten(obj: Any, prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """Flatten a decoded JSON message into ``{dotted.name: number or bool}``."""
    if out is None:
        out = {}
    if isinstance(obj, dict):
        items: Any = obj.items()
    elif isinstance(obj, list):
        items = enumerate(obj)
    else:
        return out
    for k, v in items:
        name = f"{prefix}{k}"
        if isinstance(v, (dict, list)):
            flatten(v, name + ".", out)
        elif isinstance(v, (bool, int, float)):
            out[name] = v
    return out


def rows_to_columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Turn a list of flat rows into numpy columns (missing values are NaN)."""
    keys: dict[str, None] = {}
    for r in rows:
        for k in r:
            keys.setdefault(k, None)
    cols: dict[str, np.ndarray] = {}
    n = len(rows)
    for k in keys:
        vals = [r.get(k) for r in rows]
        present = [v for v in vals if v is not None]
        if len(present) == n and all(isinstance(v, bool) for v in present):
            cols[k] = np.array(vals, dtype=bool)
        elif len(present) == n and all(isinstance(v, int) and not isinstance(v, bool)
                                       for v in present):
            try:
                cols[k] = np.array(vals, dtype=np.int64)
            except OverflowError:
                cols[k] = np.array(vals, dtype=np.float64)
        else:
            cols[k] = np.array([np.nan if v is None else float(v) for v in vals], np.float64)
    return cols


class McapReader(LogReader):
    """MCAP files; JSON messages become table rows per topic.

    Every check the file allows is made (``docs/logs_reading.md``, "What partial means"):
    chunk CRCs (a damaged chunk is skipped, the chunks after it are read), each chunk's
    message index records and time range against the messages the chunk holds, the
    channels and schemas of the data section against the summary's copies, the
    summary's CRC, the statistics' per-channel message counts, the footer and what
    follows it (a second file appended).
    """

    format = "mcap"
    expected = "an MCAP file (magic '\\x89MCAP0')"
    kind = "table"

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        super().__init__(path, chunk_frames)
        self._check_magic((MCAP_MAGIC,), "MCAP magic")
        #: topic -> schema name (message type), filled while reading
        self.topic_types: dict[str, str] = {}
        #: topic -> messages met in the file (read, undecodable or of unknown encoding)
        self.seen: dict[str, int] = {}
        self._channels: dict[int, Any] = {}
        self._schemas: dict[int, Any] = {}

    def _decode(self, channel: Any, message: Any) -> tuple[int, dict[str, Any]] | None:
        """A message as ``(timestamp ns, flat row)``; None when its encoding is not read
        (counted in ``unknown_encodings``). Raises on a message that cannot be decoded."""
        enc = channel.message_encoding
        if enc != "json":
            self.report.unknown_encodings[enc] = self.report.unknown_encodings.get(enc, 0) + 1
            return None
        return message.log_time, flatten(json.loads(message.data))

    def _chunks(self) -> Iterator[TableChunk]:
        from mcap.exceptions import McapError
        from mcap.records import (
            Channel,
            Chunk,
            Footer,
            Message,
            MessageIndex,
            Metadata,
            MetadataIndex,
            Schema,
            Statistics,
        )
        from mcap.stream_reader import StreamReader

        rep = self.report
        with open(self.path, "rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise self.not_a_log("no MCAP magic")
            fh.seek(0)
            self._position = fh.tell
            # emit_chunks: a chunk whose CRC fails is skipped here and the stream goes on
            reader = StreamReader(fh, emit_chunks=True, validate_crcs=True,
                                  record_size_limit=RECORD_SIZE_LIMIT)
            channels, schemas = self._channels, self._schemas
            buffers: dict[str, _Rows] = {}
            per_channel: dict[int, int] = {}
            undecodable: dict[str, int] = {}
            n_messages = lost = 0
            stats = footer = None
            footer_end = 0
            index: dict[int, list[tuple[int, int]]] | None = None  # the last chunk's
            bad_chunk = False

            def damage(what: str) -> None:
                rep.mark_partial(f"byte {fh.tell()}, after {n_messages} messages: {what}")

            def take(rec: Any) -> Iterator[TableChunk]:
                nonlocal n_messages
                if isinstance(rec, Message):
                    n_messages += 1
                    per_channel[rec.channel_id] = per_channel.get(rec.channel_id, 0) + 1
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        rep.drop("message on an undeclared channel")
                        return
                    self.seen[ch.topic] = self.seen.get(ch.topic, 0) + 1
                    try:
                        got = self._decode(ch, rec)
                    except Exception:  # noqa: BLE001 - a damaged payload raises anything
                        undecodable[ch.topic] = undecodable.get(ch.topic, 0) + 1
                        rep.drop(f"undecodable {ch.message_encoding} message on {ch.topic}")
                        return
                    if got is None:
                        return
                    rows = buffers.setdefault(ch.topic, _Rows())
                    rows.add(got[0], rec.log_time, got[1])
                    if len(rows.rows) >= self.chunk_frames:
                        yield self._flush(ch.topic, buffers)
                elif isinstance(rec, (Channel, Schema)):
                    known = (channels if isinstance(rec, Channel) else schemas).get(rec.id)
                    if known is not None and known != rec:
                        # the summary repeats the data section's channels and schemas
                        damage(f"{type(rec).__name__.lower()} {rec.id} differs between the "
                               "data section and the summary (damaged)")
                    if known is None:
                        (channels if isinstance(rec, Channel) else schemas)[rec.id] = rec
                    if isinstance(rec, Channel):
                        sch = schemas.get(rec.schema_id)
                        self.topic_types.setdefault(rec.topic,
                                                    sch.name if sch is not None else "")

            last_end = len(MCAP_MAGIC)  # where the record being read starts
            try:
                for rec in reader.records:
                    if isinstance(rec, Chunk):
                        try:
                            inner = chunk_records(rec)
                        except Exception as exc:  # noqa: BLE001 - CRC, zstd, lz4 errors
                            bad_chunk, index = True, None
                            damage(f"chunk damaged ({str(exc)[:80]}); its messages "
                                   "skipped, the rest read")
                            continue
                        bad_chunk = False
                        index = {}
                        times = []
                        for off, r in inner:
                            if isinstance(r, Message):
                                index.setdefault(r.channel_id, []).append((r.log_time, off))
                                times.append(r.log_time)
                            yield from take(r)
                        if times and (min(times), max(times)) != (rec.message_start_time,
                                                                  rec.message_end_time):
                            damage("a chunk's time range differs from its messages' "
                                   "(damaged chunk header)")
                    elif isinstance(rec, MessageIndex):
                        if bad_chunk:
                            lost += len(rec.records)  # the damaged chunk's messages
                        elif index is not None and (sorted(rec.records)
                                                    != sorted(index.get(rec.channel_id, []))):
                            damage(f"the message index of channel {rec.channel_id} differs "
                                   "from its chunk's messages (damaged index)")
                    elif isinstance(rec, Statistics):
                        stats = rec
                    elif isinstance(rec, (Metadata, MetadataIndex)):
                        pass
                    elif isinstance(rec, Footer):
                        footer, footer_end = rec, fh.tell()
                    else:
                        yield from take(rec)
                    last_end = fh.tell()
            except (McapError, ValueError, EOFError, OSError, KeyError, IndexError) as exc:
                # ValueError covers damaged records, McapError EndOfFile
                if type(exc).__name__ == "EndOfFile":
                    # cut inside a chunk: its complete records before the cut are kept
                    before = n_messages
                    for _, r in cut_chunk_records(self.path, last_end):
                        yield from take(r)
                    salvaged = (f"; {n_messages - before} messages of the cut chunk at byte "
                                f"{last_end} kept (unchecked: its CRC covers the whole "
                                "chunk)") if n_messages > before else ""
                    rep.mark_partial(f"byte {rep.file_size}, after {n_messages} messages: "
                                     f"file ends before the footer{salvaged}")
                else:
                    damage(f"{type(exc).__name__}: {str(exc)[:100]}")
            except Exception as exc:  # noqa: BLE001  other decompression errors
                damage(f"{type(exc).__name__}: {str(exc)[:100]}")
            rep.bytes_read = min(fh.tell(), rep.file_size)
            end = fh.tell()
        if lost:
            rep.drop("messages in a damaged chunk", lost)
        if undecodable:
            rep.mark_partial("undecodable messages dropped (" + ", ".join(
                f"{t}: {k}" for t, k in sorted(undecodable.items())) + "); the others read")
        if footer is None:
            rep.mark_partial("end of file: no footer")
        else:
            if not _summary_crc_ok(self.path, footer, footer_end):
                rep.mark_partial("the summary section's CRC fails (damaged summary)")
            if end < rep.file_size:
                # the reader stops at the closing magic: bytes after it (a second file
                # concatenated, garbage appended) were never read, which must be said
                rep.mark_partial(
                    f"byte {end}: {rep.file_size - end} bytes after the end of the MCAP "
                    "file (another file or garbage appended); not read")
        if stats is not None:
            self._check_counts(stats, per_channel, n_messages, lost)
        self.schemas = {s.name: s.data.decode("utf-8", "replace") for s in schemas.values()}
        for topic in list(buffers):
            if buffers[topic].rows:
                yield self._flush(topic, buffers)

    def _check_counts(self, stats: Any, per_channel: dict[int, int], n_messages: int,
                      lost: int) -> None:
        """Compare the statistics' message counts (per channel when given) with the
        messages found; a shortfall beyond the damaged chunks' is damage."""
        rep = self.report
        counts = stats.channel_message_counts or {}
        short = {cid: k - per_channel.get(cid, 0) for cid, k in counts.items()
                 if k > per_channel.get(cid, 0)}
        missing = sum(short.values()) if counts else stats.message_count - n_messages
        if missing > lost:
            rep.drop("messages declared but not found", missing - lost)
            where = ", ".join(f"{self._channels[c].topic if c in self._channels else c}: "
                              f"{k}" for c, k in sorted(short.items()))
            rep.mark_partial(f"statistics declare {stats.message_count} messages, "
                             f"{n_messages} found" + (f" (short: {where})" if where else ""))

    def _flush(self, topic: str, buffers: dict[str, _Rows]) -> TableChunk:
        """The buffered rows of ``topic`` as a chunk (the buffer is emptied)."""
        rows = buffers.pop(topic)
        return TableChunk(topic, np.asarray(rows.times, np.int64), rows_to_columns(rows.rows))


class _Rows:
    """A topic's buffered rows: row time, receive (log) time and the flat row."""

    __slots__ = ("times", "received", "rows")

    def __init__(self) -> None:
        self.times: list[int] = []
        self.received: list[int] = []
        self.rows: list[dict[str, Any]] = []

    def add(self, t: int, received: int, row: dict[str, Any]) -> None:
        self.times.append(int(t))
        self.received.append(int(received))
        self.rows.append(row)


def chunk_records(chunk: Any) -> list[tuple[int, Any]]:
    """The records of an MCAP chunk with their offsets in its uncompressed data.

    ``mcap.stream_reader.breakup_chunk`` does the same without the offsets, which the
    chunk's message index records are checked against. Raises on a CRC mismatch, a
    decompression error or a damaged record.
    """
    from mcap.stream_reader import get_chunk_data_stream

    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    if size != chunk.uncompressed_size:
        raise ValueError(f"uncompressed size {size} != the declared "
                         f"{chunk.uncompressed_size}")
    return _records(stream, size)


def _records(stream: Any, size: int, cut: bool = False) -> list[tuple[int, Any]]:
    """The records of a chunk's uncompressed data (``size`` bytes in ``stream``) with
    their offsets; ``cut``: the data ends mid-record, the complete records are kept."""
    from mcap.opcode import Opcode
    from mcap.records import Channel, Message, Schema

    out: list[tuple[int, Any]] = []
    while stream.count + 9 <= size:
        offset = stream.count
        opcode = stream.read1()
        length = stream.read8()
        if stream.count + length > size:
            if cut:
                break
            raise ValueError(f"record at chunk offset {offset} runs past the chunk")
        if opcode == Opcode.MESSAGE:
            out.append((offset, Message.read(stream, length)))
        elif opcode == Opcode.CHANNEL:
            out.append((offset, Channel.read(stream)))
        elif opcode == Opcode.SCHEMA:
            out.append((offset, Schema.read(stream)))
        else:
            stream.read(length)
    return out


def cut_chunk_records(path: Path, start: int) -> list[tuple[int, Any]]:
    """The complete records of the chunk record at byte ``start`` of a file cut inside
    that chunk (the MCAP library reads whole records only).

    The chunk's records are decompressed as far as the file goes (zstd and lz4 stream
    decompressors give what the bytes present hold) and the complete ones kept. They
    cannot be checked: the chunk's CRC covers its whole data. Returns [] when the
    record at ``start`` is not a chunk or its header is cut.
    """
    import io
    import struct

    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode

    with open(path, "rb") as fh:
        fh.seek(start)
        raw = fh.read(RECORD_SIZE_LIMIT)
    if len(raw) < 9 + 28 + 4 or raw[0] != Opcode.CHUNK:
        return []
    pos = 9 + 28  # opcode, length; start, end times, uncompressed size and CRC
    (n,) = struct.unpack_from("<I", raw, pos)
    compression = raw[pos + 4:pos + 4 + n].decode("ascii", "replace")
    pos += 4 + n + 8  # the compression string, the records' length
    data = raw[pos:]
    try:
        if compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.LZ4FrameDecompressor().decompress(data)
        elif compression:
            return []
    except Exception:  # noqa: BLE001 - the compressed stream is damaged, not only cut
        return []
    return _records(ReadDataStream(io.BytesIO(data)), len(data), cut=True)


def _summary_crc_ok(path: Path, footer: Any, footer_end: int) -> bool:
    """The footer's summary CRC (over the summary section and the footer's first two
    fields) matches the file; True when the file has no summary or no CRC."""
    if not footer.summary_start or not footer.summary_crc:
        return True
    stop = footer_end - 4  # the CRC field itself is not covered
    if not 0 < footer.summary_start < stop:
        return False
    with open(path, "rb") as fh:
        fh.seek(footer.summary_start)
        crc = 0
        left = stop - footer.summary_start
        while left > 0:
            block = fh.read(min(left, 1 << 20))
            if not block:
                return False
            crc = zlib.crc32(block, crc)
            left -= len(block)
    return crc == footer.summary_crc
