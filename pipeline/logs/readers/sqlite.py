"""python-can's SQLite log (``.db``, table ``messages``) through :class:`can.SqliteReader`.

SQLite streams the rows from its cursor, so memory stays bounded; the frames are batched
into :class:`~scorpio.pipeline.logs.readers.base.CanChunk` blocks. A damaged database (SQLite's
"database disk image is malformed") ends the read there and is reported as partial;
``COUNT(*)`` of the table is compared with the frames read.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path

import can

from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    CanChunk,
    ChunkBuilder,
    LogReader,
)
from scorpio.pipeline.logs.readers.can_text import _channel

SQLITE_MAGIC = b"SQLite format 3\x00"


class SqliteLogReader(LogReader):
    """python-can's SQLite log (``.db``)."""

    format = "sqlite"
    expected = "a python-can SQLite log (table 'messages')"

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        super().__init__(path, chunk_frames)
        self._check_magic((SQLITE_MAGIC,), "SQLite header")

    def _chunks(self) -> Iterator[CanChunk]:
        builder = ChunkBuilder(self.chunk_frames)
        n = 0
        declared = None
        reader = None
        try:
            reader = can.SqliteReader(str(self.path))
            try:
                declared = len(reader)
            except sqlite3.OperationalError as exc:
                raise self.not_a_log(str(exc)) from None
            for msg in reader:
                if msg.is_error_frame:
                    self.report.dropped_reasons["error frame"] = (
                        self.report.dropped_reasons.get("error frame", 0) + 1)
                    continue
                chunk = builder.add(int(round(msg.timestamp * 1e9)), msg.arbitration_id,
                                    msg.is_extended_id, msg.dlc,
                                    b"" if msg.is_remote_frame else bytes(msg.data),
                                    _channel(msg.channel), msg.is_remote_frame)
                n += 1
                if chunk is not None:
                    yield chunk
        except sqlite3.DatabaseError as exc:
            if declared is None and n == 0 and "malformed" not in str(exc):
                raise self.not_a_log(str(exc)) from None
            self.report.mark_partial(f"after frame {n}: {type(exc).__name__}: {exc}")
        except (TypeError, ValueError, OverflowError) as exc:  # a damaged row (NULLs, ...)
            self.report.mark_partial(f"after frame {n}: damaged row "
                                     f"({type(exc).__name__}: {str(exc)[:100]})")
            self.report.drop("damaged row", 1)
        finally:
            if reader is not None:
                reader.stop()
        if declared is not None and n + sum(self.report.dropped_reasons.values()) < declared:
            self.report.mark_partial(f"the table declares {declared} frames, {n} read")
            self.report.drop("rows not readable", declared - n)
        self.report.bytes_read = self.report.file_size
        last = builder.flush()
        if last is not None:
            yield last
