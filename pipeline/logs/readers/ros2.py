"""ROS 2 bags (rosbag2 directories, ``.mcap`` and ``.db3`` storage, CDR messages) read with
the ``rosbags`` library: no ROS installation needed.

Each message becomes a row of its topic's table, like the project's MCAP reader: the
fields of the (nested) message are flattened with dots (``angular_velocity.y``,
``header.stamp.sec``); fixed arrays and sequences of numbers with indices
(``orientation_covariance.0``). A message with a ``name`` list and parallel arrays
(``sensor_msgs/msg/JointState``) also gets each array's values under the joint's name
(``position.left_wheel_joint``), so a signal map does not depend on the joints' order.
Strings are ignored.

Time: a message with a ``header`` (``std_msgs/msg/Header``) is stamped with its
``header.stamp`` (when the sensor measured), otherwise, or when the stamp is zero, with
the bag's receive time. Both are ns since the epoch.

The message types are the ones the bag carries (rosbag2 stores each connection's message
definition; ``rosbags.highlevel.AnyReader`` registers them), so custom messages are read
too. An MCAP written by rosbags or ``ros2 bag record`` is told apart from the project's
own MCAP (JSON messages, empty profile) by its header's profile ``ros2`` or its channels'
``cdr`` encoding (:func:`is_ros2_mcap`).

Damage (``docs/logs_reading.md``, "What partial means"): MCAP storage is read by the
project's MCAP reader (:class:`Ros2McapReader`: CRCs, indexes, summary, a cut or appended
file), rosbags only deserialising the CDR; undecodable messages are counted per topic,
absurd header stamps (:func:`absurd_stamps`) dropped and counted, time going back ends
its topic (``LogReader.time_back_ends_topic``), ``metadata.yaml``'s counts are compared
with the messages found, and a cut ``.db3`` is read up to the cut.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.errors import LogFormatError
from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    LogReader,
    ReadReport,
    TableChunk,
    _file_size,
)
from scorpio.pipeline.logs.readers.mcap_reader import (
    MCAP_MAGIC,
    McapReader,
    _Rows,
    rows_to_columns,
)

#: Arrays longer than this are not flattened (images, point clouds, laser scans).
MAX_ARRAY = 64


def is_rosbag_dir(path: Path) -> bool:
    """A rosbag2 directory: it holds a ``metadata.yaml``."""
    return path.is_dir() and (path / "metadata.yaml").is_file()


def is_ros2_mcap(path: Path) -> bool:
    """An MCAP file of ROS 2 (profile ``ros2``, or a channel with ``cdr`` encoding)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return False
    if not head.startswith(MCAP_MAGIC):
        return False
    pos = len(MCAP_MAGIC)
    # the header record (opcode 0x01) comes first: u64 length, then the profile string
    if len(head) >= pos + 13 and head[pos] == 0x01:
        (n,) = struct.unpack_from("<I", head, pos + 9)
        if head[pos + 13:pos + 13 + n] == b"ros2":
            return True
    # otherwise a channel record (opcode 0x04) near the start with "cdr" encoding
    return b"\x03\x00\x00\x00cdr" in head


#: A header stamp further than this (ns) from its topic's usual stamp-to-receive-time
#: offset is absurd (a damaged stamp, e.g. one in 2038): the message is dropped and
#: counted, so that it does not stretch the log's span (``info``'s duration, the
#: reanalysis grid). One hour: far beyond transport latency and clock jitter, far below
#: any clock error worth keeping.
ABSURD_STAMP_NS = 3600 * 1_000_000_000
#: how far a topic's header stamps may step back before the topic counts as damaged: the
#: interleaving of several publishers on one topic is not damage (``LogReader.backward_limit_ns``)
HEADER_BACKWARD_LIMIT_NS = 1_000_000_000


def stamp_of(row: dict[str, Any], received: int) -> int:
    """A message's time (ns): its ``header.stamp`` when it has a non-zero one, else the
    bag's receive time ``received``."""
    sec, nsec = row.get("header.stamp.sec"), row.get("header.stamp.nanosec")
    if sec is not None and nsec is not None and (sec or nsec):
        return int(sec) * 1_000_000_000 + int(nsec)
    return int(received)


def absurd_stamps(times: np.ndarray, received: np.ndarray) -> np.ndarray:
    """Mask of the absurd stamps among a topic's rows.

    The rule: a row's offset ``stamp - receive time`` further than
    :data:`ABSURD_STAMP_NS` from the median offset of the rows (a topic's buffered block
    of at most ``chunk_frames`` rows) is absurd. The offset, not the stamp, is compared,
    so a long bag and a sensor clock that differs from the recorder's (simulated time)
    are not absurd; a stamp that jumps back by seconds is not absurd either (it ends
    the topic, as time going back does in every time-ordered log).
    """
    offset = times.astype(np.int64) - received.astype(np.int64)
    return np.abs(offset - np.median(offset)) > ABSURD_STAMP_NS


def _flush_checked(reader: LogReader, topic: str, rows: _Rows) -> TableChunk:
    """A topic's buffered rows as a chunk, without its absurd stamps (dropped, counted
    and reported)."""
    times = np.asarray(rows.times, np.int64)
    bad = absurd_stamps(times, np.asarray(rows.received, np.int64))
    kept = rows.rows
    if bad.any():
        n = int(bad.sum())
        reader.report.drop(f"absurd header stamp on {topic}", n)
        first = int(np.flatnonzero(bad)[0])
        reader.report.mark_partial(
            f"topic {topic}: {n} header stamps more than {ABSURD_STAMP_NS // 10**9} s off "
            f"the topic's others (first {times[first] / 1e9:.9g} s since the epoch); dropped")
        times = times[~bad]
        kept = [r for r, b in zip(rows.rows, bad.tolist(), strict=True) if not b]
    return TableChunk(topic, times, rows_to_columns(kept))


def _typestore(schemas: list[Any]) -> Any:
    """A rosbags typestore of the message definitions an MCAP's schemas carry.

    ``rosbags.highlevel.AnyReader`` does the same from its connections, but it needs a
    bag it can open whole (an MCAP's summary), which a cut or damaged file lacks.
    """
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    typs: dict[str, Any] = {}
    sep = "=" * 80 + "\n"
    for sch in schemas:
        text = sch.data.decode("utf-8", "replace")
        if sch.encoding == "ros2msg":
            typs.update(get_types_from_msg(text, sch.name))
        elif sch.encoding in ("ros2idl", "omgidl"):
            parts = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
            for part in parts:
                typs.update(get_types_from_idl(part.split("\n", 1)[1]
                                               if part.startswith("IDL: ") else part))
    store = get_typestore(Stores.ROS2_HUMBLE if not typs else Stores.EMPTY)
    if typs:
        store.register(typs)
    return store


class Ros2McapReader(McapReader):
    """A ROS 2 bag's MCAP storage file, read with the project's MCAP reader (every check
    of :class:`McapReader`: CRCs, indexes, summary, footer, a file appended) and its CDR
    messages deserialised with rosbags."""

    format = "ros2"
    expected = "a ROS 2 bag's MCAP file with CDR messages"
    time_ordered = True
    time_back_ends_topic = True
    #: header stamps of one topic may interleave by the publishers' latencies (several
    #: nodes publishing one topic, /diagnostics, /tf): a step back of up to 1 s is such
    #: interleaving, not damage; beyond it the topic holds another recording or a clock
    #: reset (a 4.5 s jump back, a concatenation)
    backward_limit_ns = HEADER_BACKWARD_LIMIT_NS

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        super().__init__(path, chunk_frames)
        #: topic -> message type and declared count (the summary's), on opening
        self.topics: dict[str, dict[str, Any]] = _summary_topics(self.path)
        self._store: Any = None
        self._store_of: int = -1

    def _decode(self, channel: Any, message: Any) -> tuple[int, dict[str, Any]] | None:
        if channel.message_encoding != "cdr":
            return super()._decode(channel, message)
        sch = self._schemas.get(channel.schema_id)
        if sch is None:
            raise ValueError("no schema")
        if self._store is None or self._store_of != len(self._schemas):
            self._store = _typestore(list(self._schemas.values()))
            self._store_of = len(self._schemas)
        self.topics.setdefault(channel.topic, {"type": sch.name, "count": 0})
        msg = self._store.deserialize_cdr(message.data, sch.name)
        row: dict[str, Any] = {}
        flatten_message(msg, "", row)
        return stamp_of(row, message.log_time), row

    def _flush(self, topic: str, buffers: dict[str, _Rows]) -> TableChunk:
        return _flush_checked(self, topic, buffers.pop(topic))


def _summary_topics(path: Path) -> dict[str, dict[str, Any]]:
    """Topic -> message type and count from an MCAP's summary ({} without one)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001 - a damaged or cut file: filled while reading
        return {}
    if summary is None:
        return {}
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    out: dict[str, dict[str, Any]] = {}
    for cid, ch in summary.channels.items():
        sch = summary.schemas.get(ch.schema_id)
        t = out.setdefault(ch.topic, {"type": sch.name if sch else "", "count": 0})
        t["count"] += int(counts.get(cid, 0))
    return out


class Ros2Reader(LogReader):
    """ROS 2 bag: rosbag2 directory, or its ``.db3`` storage file (a ``.mcap`` storage
    file alone is :class:`Ros2McapReader`).

    A directory's ``metadata.yaml`` declares each topic's message count; fewer messages
    found in the storage is damage. A directory with MCAP storage is read file by file
    with :class:`Ros2McapReader`; SQLite storage with ``rosbags`` (``AnyReader``), or,
    when SQLite refuses the file as a whole (a cut ``.db3``), row by row with
    ``sqlite3`` up to the damage.
    """

    format = "ros2"
    kind = "table"
    expected = ("a ROS 2 bag (rosbag2 directory with metadata.yaml, or a .mcap / .db3 "
                "storage file) with CDR messages")
    time_ordered = True
    time_back_ends_topic = True
    #: header stamps of one topic may interleave by the publishers' latencies (several
    #: nodes publishing one topic, /diagnostics, /tf): a step back of up to 1 s is such
    #: interleaving, not damage; beyond it the topic holds another recording or a clock
    #: reset (a 4.5 s jump back, a concatenation)
    backward_limit_ns = HEADER_BACKWARD_LIMIT_NS

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        # not LogReader.__init__: a rosbag2 bag may be a directory
        self.path = Path(path)
        if chunk_frames < 1:
            raise ValueError("chunk_frames must be >= 1")
        self.chunk_frames = int(chunk_frames)
        if self.path.is_dir():
            if not is_rosbag_dir(self.path):
                raise LogFormatError(f"{self.path}: a directory without metadata.yaml, "
                                     f"expected {self.expected}")
            size = sum(f.stat().st_size for f in self.path.iterdir() if f.is_file())
        else:
            size = _file_size(self.path)
            if size == 0:
                raise LogFormatError(f"{self.path}: empty file, expected {self.expected}")
        self.report = ReadReport(path=str(self.path), format=self.format, file_size=size)
        self._iterated = False
        self._position = None
        #: topic -> message type, count and declared frequency, filled on opening
        self.topics: dict[str, dict[str, Any]] = {}
        #: topic -> messages met in the storage (read or dropped)
        self.seen: dict[str, int] = {}
        self._bag: Any = None
        self._mcap_files: list[Path] = []
        self._salvage = False
        self._copy: Path | None = None  # the patched copy of a cut .db3
        self._declared: dict[str, int] = {}
        if self.path.is_dir():
            self._declared = self._metadata()
        if not self._mcap_files:
            self._bag = self._open()

    def _metadata(self) -> dict[str, int]:
        """Parse ``metadata.yaml``: the topics, their declared counts, the storage files
        (MCAP storage without compression is read by :class:`Ros2McapReader`)."""
        from ruamel.yaml import YAML  # rosbags' own YAML parser

        try:
            meta = YAML(typ="safe").load((self.path / "metadata.yaml").read_text())
            info = meta["rosbag2_bagfile_information"]
            declared: dict[str, int] = {}
            for t in info["topics_with_message_count"]:
                name = t["topic_metadata"]["name"]
                declared[name] = declared.get(name, 0) + int(t["message_count"])
                top = self.topics.setdefault(name, {"type": t["topic_metadata"]["type"],
                                                    "count": 0})
                top["count"] += int(t["message_count"])
            files = [self.path / Path(f).name for f in info["relative_file_paths"]]
            plain = (info.get("compression_mode") or "none").lower() in ("", "none")
        except Exception as exc:  # noqa: BLE001 - YAML errors, missing keys, bad values
            raise self.not_a_log(f"metadata.yaml: {str(exc).splitlines()[0][:100]}"
                                 if str(exc) else "metadata.yaml unreadable") from None
        if info.get("storage_identifier") == "mcap" and plain and all(
                f.is_file() for f in files):
            self._mcap_files = files
        return declared

    def _open(self) -> Any:
        from rosbags.highlevel import AnyReader

        try:
            bag = AnyReader([self.path])
            bag.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds
            if self._can_salvage():
                self._salvage = True
                return None
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise self.not_a_log(first[:120]) from None
        if not self.topics:
            for c in bag.connections:
                t = self.topics.setdefault(c.topic, {"type": c.msgtype, "count": 0})
                t["count"] += int(c.msgcount or 0)
        return bag

    def _can_salvage(self) -> bool:
        """Prepare to read a ``.db3`` that SQLite refuses whole, row by row.

        A cut file is shorter than the page count in its header, and SQLite then refuses
        every query ("database disk image is malformed"). A temporary copy with the
        header's page count set to the pages present (SQLite's own rule for a file
        whose header count is not trusted) lets SQLite read every table row up to the
        first missing page. The user's file is never written; the copy is removed on
        :meth:`close`.
        """
        import shutil
        import tempfile

        if self.path.is_dir() or not _is_sqlite(self.path):
            return False
        tmp = tempfile.mkdtemp(prefix="scorpio-db3-")
        copy = Path(tmp) / self.path.name
        try:
            with open(self.path, "rb") as src, open(copy, "wb") as dst:
                head = bytearray(src.read(100))
                (page,) = struct.unpack_from(">H", head, 16)
                page = 65536 if page == 1 else page
                pages = self.report.file_size // page
                struct.pack_into(">I", head, 28, pages)
                dst.write(head)
                shutil.copyfileobj(src, dst)
                dst.truncate(pages * page)
            con = sqlite3.connect(f"file:{copy}?mode=ro", uri=True)
            try:
                tables = {r[0] for r in con.execute(
                    "SELECT name FROM sqlite_master WHERE type='table'")}
            finally:
                con.close()
        except (sqlite3.DatabaseError, OSError, struct.error):
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        if not {"messages", "topics"} <= tables:
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        self._copy = copy
        return True

    def close(self) -> None:
        if self._bag is not None:
            bag, self._bag = self._bag, None
            bag.close()
        if self._copy is not None:
            import shutil

            copy, self._copy = self._copy, None
            shutil.rmtree(copy.parent, ignore_errors=True)

    def _chunks(self) -> Iterator[TableChunk]:
        if self._mcap_files:
            yield from self._mcap_chunks()
        elif self._salvage:
            yield from self._sqlite_chunks()
        else:
            yield from self._bag_chunks()
        self.report.bytes_read = self.report.file_size
        short = {t: k - self.seen.get(t, 0) for t, k in self._declared.items()
                 if k > self.seen.get(t, 0)}
        if short:
            self.report.drop("messages declared in metadata.yaml but not found",
                             sum(short.values()))
            self.report.mark_partial("metadata.yaml declares more messages than found (" +
                                     ", ".join(f"{t}: {k} missing"
                                               for t, k in sorted(short.items())) + ")")

    def _mcap_chunks(self) -> Iterator[TableChunk]:
        """A directory's MCAP storage files, one after the other."""
        rep = self.report
        for f in self._mcap_files:
            sub = Ros2McapReader(f, self.chunk_frames)
            yield from sub._chunks()
            for topic, k in sub.seen.items():
                self.seen[topic] = self.seen.get(topic, 0) + k
            for reason, k in sub.report.dropped_reasons.items():
                rep.drop(reason, k)
            for enc, k in sub.report.unknown_encodings.items():
                rep.unknown_encodings[enc] = rep.unknown_encodings.get(enc, 0) + k
            if sub.report.partial:
                rep.mark_partial(f"{f.name}: {sub.report.broke_at}")

    def _bag_chunks(self) -> Iterator[TableChunk]:
        """The messages through rosbags' ``AnyReader``."""
        bag = self._bag
        yield from self._rows(((conn.topic, conn.msgtype, t, raw)
                               for conn, t, raw in bag.messages()), bag.deserialize)

    def _sqlite_chunks(self) -> Iterator[TableChunk]:
        """A ``.db3`` that SQLite refuses as a whole, read row by row up to the damage;
        the types are the bag's own definitions when its table holds them, else ROS 2
        Humble's (rosbags' store)."""
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        con = sqlite3.connect(f"file:{self._copy}?mode=ro", uri=True)
        try:
            store = get_typestore(Stores.ROS2_HUMBLE)
            try:
                defs = con.execute("SELECT topic_type, encoding, encoded_message_definition "
                                   "FROM message_definitions").fetchall()
                typs: dict[str, Any] = {}
                for name, enc, text in defs:
                    if enc == "ros2msg" and text:
                        typs.update(get_types_from_msg(text, name))
                if typs:
                    store = get_typestore(Stores.EMPTY)
                    store.register(typs)
            except Exception:  # noqa: BLE001 - no such table, or damaged: Humble's types
                pass
            try:
                topics = {i: (n, t) for i, n, t in con.execute(
                    "SELECT id, name, type FROM topics")}
            except sqlite3.DatabaseError as exc:
                self.report.mark_partial(f"topics table unreadable: {exc}")
                return
            for name, typ in topics.values():
                self.topics.setdefault(name, {"type": typ, "count": 0})
            rows = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")

            def messages() -> Iterator[tuple[str, str, int, bytes]]:
                for tid, t, raw in rows:
                    name, typ = topics.get(tid, (f"topic {tid}", ""))
                    yield name, typ, int(t), raw

            yield from self._rows(messages(), store.deserialize_cdr)
            self.report.mark_partial("SQLite refuses the file whole (cut or damaged); "
                                     "every row it still holds read")
        finally:
            con.close()

    def _rows(self, messages: Iterator[tuple[str, str, int, bytes]],
              deserialize: Any) -> Iterator[TableChunk]:
        """Messages ``(topic, type, receive time ns, CDR bytes)`` into chunks per topic;
        an undecodable message is dropped and counted per topic; damaged storage ends
        the read, what was read before kept."""
        rep = self.report
        buffers: dict[str, _Rows] = {}
        undecodable: dict[str, int] = {}
        n = 0
        try:
            for topic, msgtype, log_time, raw in messages:
                n += 1
                self.seen[topic] = self.seen.get(topic, 0) + 1
                try:
                    msg = deserialize(raw, msgtype)
                except Exception:  # noqa: BLE001 - a damaged or foreign message
                    undecodable[topic] = undecodable.get(topic, 0) + 1
                    rep.drop(f"undecodable cdr message on {topic}")
                    continue
                row: dict[str, Any] = {}
                flatten_message(msg, "", row)
                rows = buffers.setdefault(topic, _Rows())
                rows.add(stamp_of(row, log_time), log_time, row)
                if len(rows.rows) >= self.chunk_frames:
                    yield _flush_checked(self, topic, buffers.pop(topic))
        except Exception as exc:  # noqa: BLE001 - damaged storage: keep what was read
            rep.mark_partial(f"after {n} messages: {type(exc).__name__}: {str(exc)[:100]}")
        if undecodable:
            rep.mark_partial("undecodable messages dropped (" + ", ".join(
                f"{t}: {k}" for t, k in sorted(undecodable.items())) + "); the others read")
        for topic in list(buffers):
            if buffers[topic].rows:
                yield _flush_checked(self, topic, buffers.pop(topic))


def _is_sqlite(path: Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(16) == b"SQLite format 3\x00"


def flatten_message(msg: Any, prefix: str, out: dict[str, Any]) -> None:
    """Flatten a deserialised ROS message into ``{dotted.name: number or bool}``."""
    fields = getattr(msg, "__dataclass_fields__", None)
    if fields is None:
        return
    names = None
    values: dict[str, Any] = {}
    for name in fields:
        if name.startswith("__"):
            continue
        values[name] = getattr(msg, name)
    raw_names = values.get("name")
    if isinstance(raw_names, list) and raw_names and all(isinstance(x, str)
                                                          for x in raw_names):
        names = raw_names
    for name, v in values.items():
        key = f"{prefix}{name}"
        if isinstance(v, (bool, int, float, np.number, np.bool_)):
            out[key] = v.item() if isinstance(v, np.generic) else v
        elif isinstance(v, np.ndarray):
            if v.ndim == 1 and v.size <= MAX_ARRAY and v.dtype.kind in "biuf":
                items = v.tolist()
                for i, x in enumerate(items):
                    out[f"{key}.{i}"] = x
                if names is not None and len(names) == len(items):
                    for j, x in zip(names, items, strict=True):
                        out[f"{key}.{j}"] = x
        elif isinstance(v, list):
            for i, x in enumerate(v[:MAX_ARRAY]):
                if isinstance(x, (bool, int, float)):
                    out[f"{key}.{i}"] = x
                else:
                    flatten_message(x, f"{key}.{i}.", out)
        elif hasattr(v, "__dataclass_fields__"):
            flatten_message(v, key + ".", out)


def open_mcap(path: Path, chunk_frames: int) -> LogReader:
    """The ROS 2 reader for a ROS 2 MCAP, the project's MCAP reader otherwise."""
    if _file_size(path) and is_ros2_mcap(path):
        return Ros2McapReader(path, chunk_frames)
    return McapReader(path, chunk_frames)
