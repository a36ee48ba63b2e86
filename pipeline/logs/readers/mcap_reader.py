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
before the cut, and the read is reported as partial. Chunk CRCs are validated.
"""

from __future__ import annotations

import json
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
    """MCAP files; JSON messages become table rows per topic."""

    format = "mcap"
    expected = "an MCAP file (magic '\\x89MCAP0')"
    kind = "table"

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        super().__init__(path, chunk_frames)
        self._check_magic((MCAP_MAGIC,), "MCAP magic")
        #: topic -> schema name (message type), filled while reading
        self.topic_types: dict[str, str] = {}

    def _chunks(self) -> Iterator[TableChunk]:
        from mcap.exceptions import McapError
        from mcap.records import Channel, Footer, Message, Schema, Statistics
        from mcap.stream_reader import StreamReader

        with open(self.path, "rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise self.not_a_log("no MCAP magic")
            fh.seek(0)
            self._position = fh.tell
            reader = StreamReader(fh, validate_crcs=True,
                                  record_size_limit=RECORD_SIZE_LIMIT)
            channels: dict[int, Channel] = {}
            schemas: dict[int, Schema] = {}
            buffers: dict[str, tuple[list[int], list[dict]]] = {}
            n_messages = 0
            declared = None
            footer = False
            try:
                for rec in reader.records:
                    if isinstance(rec, Message):
                        n_messages += 1
                        ch = channels.get(rec.channel_id)
                        if ch is None:
                            self.report.drop("message on an undeclared channel")
                            continue
                        enc = ch.message_encoding
                        if enc != "json":
                            self.report.unknown_encodings[enc] = (
                                self.report.unknown_encodings.get(enc, 0) + 1)
                            continue
                        try:
                            row = flatten(json.loads(rec.data))
                        except (ValueError, UnicodeDecodeError):
                            self.report.drop("undecodable JSON message")
                            continue
                        ts, rows = buffers.setdefault(ch.topic, ([], []))
                        ts.append(rec.log_time)
                        rows.append(row)
                        if len(rows) >= self.chunk_frames:
                            yield self._flush(ch.topic, buffers)
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                        sch = schemas.get(rec.schema_id)
                        self.topic_types[rec.topic] = sch.name if sch is not None else ""
                    elif isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Statistics):
                        declared = rec.message_count
                    elif isinstance(rec, Footer):
                        footer = True
            except (McapError, ValueError, EOFError, OSError, KeyError, IndexError) as exc:
                # ValueError covers CRC failures and damaged records, McapError EndOfFile
                what = "file ends before the footer" if type(exc).__name__ == "EndOfFile" \
                    else f"{type(exc).__name__}: {str(exc)[:100]}"
                self.report.mark_partial(f"byte {fh.tell()}, after {n_messages} messages: "
                                         f"{what}")
            except Exception as exc:  # noqa: BLE001  other decompression errors
                self.report.mark_partial(f"byte {fh.tell()}, after {n_messages} messages: "
                                         f"{type(exc).__name__}: {str(exc)[:100]}")
            self.report.bytes_read = min(fh.tell(), self.report.file_size)
            if not self.report.partial and not footer:
                self.report.mark_partial("end of file: no footer")
            if not self.report.partial and fh.tell() < self.report.file_size:
                # the reader stops at the closing magic: bytes after it (a second file
                # concatenated, garbage appended) were never read, which must be said
                self.report.mark_partial(
                    f"byte {fh.tell()}: {self.report.file_size - fh.tell()} bytes after "
                    "the end of the MCAP file (another file or garbage appended); not read")
            if declared is not None and declared > n_messages:
                self.report.drop("messages declared but not found", declared - n_messages)
                self.report.mark_partial(f"statistics declare {declared} messages, "
                                         f"{n_messages} found")
        self.schemas = {s.name: s.data.decode("utf-8", "replace") for s in schemas.values()}
        for topic in list(buffers):
            if buffers[topic][1]:
                yield self._flush(topic, buffers)

    @staticmethod
    def _flush(topic: str, buffers: dict[str, tuple[list[int], list[dict]]]) -> TableChunk:
        ts, rows = buffers.pop(topic)
        return TableChunk(topic, np.asarray(ts, np.int64), rows_to_columns(rows))
