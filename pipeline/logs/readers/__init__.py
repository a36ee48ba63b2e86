"""Log readers: one interface over CAN logs (python-can formats), MCAP, ROS 2 bags
(rosbags) and CSV tables.

``open_log(path)`` picks the reader by suffix and returns a :class:`LogReader`;
iterating it yields columnar chunks (:class:`CanChunk` or :class:`TableChunk`), and its
``report`` (:class:`ReadReport`) says what was read and whether the file was damaged.
See ``docs/logs_reading.md``.
"""

from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    READERS,
    CanChunk,
    LogReader,
    ReadReport,
    TableChunk,
    open_log,
    read_all,
    register_reader,
)

__all__ = ["DEFAULT_CHUNK_FRAMES", "READERS", "CanChunk", "LogReader", "ReadReport",
           "TableChunk", "open_log", "read_all", "register_reader"]
