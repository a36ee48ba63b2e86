"""Log readers: one interface over CAN logs (python-can formats), MCAP, ROS 2 bags
(rosbags) and CSV tables.

``open_log(path)`` picks the reader by suffix and returns a :class:`LogReader`;
iterating it yields columnar chunks (:class:`CanChunk` or :class:`TableChunk`), and its
``report`` (:class:`ReadReport`) says what was read and whether the file was damaged.
See ``docs/logs_reading.md``.

The interface is :mod:`.base` (imports no reader), the readers are one module per
format (each imports the interface), and :mod:`.formats` is the registry above them
(``READERS``, ``register_reader``, ``open_log``, ``read_all``). The registry's names are imported on
first use: loading every format's module takes about two seconds, which a module that
only needs the interface (``import ...readers.base`` runs this file) should not pay.
"""

from typing import Any

from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    CanChunk,
    LogReader,
    ReadReport,
    TableChunk,
)

_REGISTRY = ("READERS", "open_log", "read_all", "register_reader")

__all__ = ["DEFAULT_CHUNK_FRAMES", "READERS", "CanChunk", "LogReader", "ReadReport",
           "TableChunk", "open_log", "read_all", "register_reader"]


def __getattr__(name: str) -> Any:
    """The registry's names from :mod:`.formats`, on first use."""
    if name in _REGISTRY:
        from scorpio.pipeline.logs.readers import formats

        value = getattr(formats, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
