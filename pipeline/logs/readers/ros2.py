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
"""

from __future__ import annotations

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
from scorpio.pipeline.logs.readers.mcap_reader import MCAP_MAGIC, McapReader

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


class Ros2Reader(LogReader):
    """ROS 2 bag: rosbag2 directory, or its ``.mcap`` / ``.db3`` storage file."""

    format = "ros2"
    kind = "table"
    expected = ("a ROS 2 bag (rosbag2 directory with metadata.yaml, or a .mcap / .db3 "
                "storage file) with CDR messages")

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
        self._bag = self._open()

    def _open(self) -> Any:
        from rosbags.highlevel import AnyReader

        try:
            bag = AnyReader([self.path])
            bag.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise self.not_a_log(first[:120]) from None
        for c in bag.connections:
            t = self.topics.setdefault(c.topic, {"type": c.msgtype, "count": 0})
            t["count"] += int(c.msgcount or 0)
        return bag

    def close(self) -> None:
        if self._bag is not None:
            bag, self._bag = self._bag, None
            bag.close()

    def _chunks(self) -> Iterator[TableChunk]:
        bag = self._bag
        buffers: dict[str, tuple[list[int], list[dict]]] = {}
        n = 0
        try:
            for conn, log_time, raw in bag.messages():
                n += 1
                try:
                    msg = bag.deserialize(raw, conn.msgtype)
                except Exception:  # noqa: BLE001 - a damaged or foreign message
                    self.report.drop("undeserialisable message")
                    continue
                row: dict[str, Any] = {}
                flatten_message(msg, "", row)
                ts = log_time
                sec, nsec = row.get("header.stamp.sec"), row.get("header.stamp.nanosec")
                if sec is not None and nsec is not None and (sec or nsec):
                    ts = int(sec) * 1_000_000_000 + int(nsec)
                times, rows = buffers.setdefault(conn.topic, ([], []))
                times.append(int(ts))
                rows.append(row)
                if len(rows) >= self.chunk_frames:
                    yield self._flush(conn.topic, buffers)
        except Exception as exc:  # noqa: BLE001 - damaged storage: keep what was read
            self.report.mark_partial(f"after {n} messages: {type(exc).__name__}: "
                                     f"{str(exc)[:100]}")
        self.report.bytes_read = self.report.file_size
        for topic in list(buffers):
            if buffers[topic][1]:
                yield self._flush(topic, buffers)

    _flush = staticmethod(McapReader._flush)  # per-topic rows to a TableChunk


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
        return Ros2Reader(path, chunk_frames)
    return McapReader(path, chunk_frames)
