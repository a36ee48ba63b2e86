"""The readers' registry: the suffix table, the directory reader and :func:`open_log`.

It sits above the per-format modules, as python-can's ``can/io/player.py`` keeps its
suffix table (``LogReader.message_readers``) above the readers it names: the interface
(:mod:`~scorpio.pipeline.logs.readers.base`) imports no reader, each reader imports the
interface, and this module imports them all, so the imports have no cycle
(``tests/test_architecture.py``). Importing it loads every format's module (about two
seconds with asammdf, rosbags and mcap); ``scorpio.pipeline.logs.readers`` therefore
imports it on first use of ``open_log``, ``read_all``, ``READERS`` or
``register_reader``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from scorpio.errors import LogFormatError
from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    CanChunk,
    LogReader,
    ReadReport,
    TableChunk,
)
from scorpio.pipeline.logs.readers.blf import BlfReader
from scorpio.pipeline.logs.readers.can_text import AscReader, CandumpReader, TrcReader
from scorpio.pipeline.logs.readers.csv_table import open_csv
from scorpio.pipeline.logs.readers.mf4 import Mf4Reader
from scorpio.pipeline.logs.readers.ros2 import Ros2Reader, is_rosbag_dir, open_mcap
from scorpio.pipeline.logs.readers.sqlite import SqliteLogReader

#: Suffix (lower case, with dot) -> factory ``(path, chunk_frames, **options) -> LogReader``.
READERS: dict[str, Callable[..., LogReader]] = {
    ".blf": BlfReader,
    ".asc": AscReader,
    ".log": CandumpReader,
    ".trc": TrcReader,
    ".csv": open_csv,
    ".mf4": Mf4Reader,
    ".mcap": open_mcap,  # the project's JSON MCAP or a ROS 2 bag's
    ".db": SqliteLogReader,
    ".db3": Ros2Reader,
}

#: ``(is_log_directory(path), factory)`` for logs that are directories (rosbag2).
DIRECTORY_READER: tuple[Callable[[Path], bool], Callable[[Path, int], LogReader]] = (
    is_rosbag_dir, Ros2Reader)


def register_reader(suffix: str, factory: Callable[..., LogReader]) -> None:
    """Register (or replace) the reader for a file suffix such as ``".blf"``."""
    READERS[suffix.lower()] = factory


def open_log(path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
             **options: Any) -> LogReader:
    """Open a log file with the reader its suffix selects.

    Parameters
    ----------
    path : str or Path
        ``.blf``, ``.asc``, ``.log`` (candump), ``.csv`` (python-can CAN CSV or a
        numeric table with a time column, told apart by the header), ``.trc``, ``.mf4``,
        ``.mcap``, ``.db`` (python-can SQLite), ``.db3`` or a rosbag2 directory.
    chunk_frames : int
        Maximum frames (rows) per chunk.
    **options
        Reading options of the format's reader (CSV tables: ``time_column``,
        ``time_unit``, ``separator``, ``header_row``, from a signal map's ``[map]``).

    Returns
    -------
    LogReader
        Iterate it for chunks; its ``report`` is complete after the iteration.

    Raises
    ------
    LogFormatError
        Unknown suffix, missing, empty or non-log file (one line naming the file).
    """
    p = Path(path)
    if p.is_dir() and DIRECTORY_READER[0](p):
        return DIRECTORY_READER[1](p, chunk_frames)
    suffix = p.suffix.lower()
    if suffix not in READERS:
        known = ", ".join(sorted(READERS))
        raise LogFormatError(f"{p}: unknown log suffix {p.suffix!r}, expected one of {known}")
    if options:
        return READERS[suffix](p, chunk_frames, **options)
    return READERS[suffix](p, chunk_frames)


def read_all(path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
             strict: bool = False) -> tuple[list[CanChunk | TableChunk], ReadReport]:
    """Read a whole log into a list of chunks (for tests and small files).

    Parameters
    ----------
    strict : bool
        Raise :class:`PartialLogError` (carrying the report) if the file was damaged.
    """
    reader = open_log(path, chunk_frames=chunk_frames)
    with reader:
        chunks = list(reader)
    if strict:
        reader.raise_if_partial()
    return chunks, reader.report
