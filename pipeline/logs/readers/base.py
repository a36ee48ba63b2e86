"""The reader interface shared by every log format: chunks, report, helpers.

The organisation follows python-can's ``can/io`` package (one reader class per format,
chosen by the file suffix through a registry) but the readers yield *columnar chunks*
(numpy arrays) instead of one Python object per frame, so that memory stays bounded
by ``chunk_frames`` whatever the length of the log and decoding can be vectorised. The
registry and :func:`~scorpio.pipeline.logs.readers.formats.open_log` sit above the
readers, in :mod:`scorpio.pipeline.logs.readers.formats` (python-can's ``player.py``):
this module imports none of them.

Damage policy (``docs/logs_reading.md``): a reader never raises half-way through a
file. When it meets damage it stops, keeps every complete frame read before the damage,
and records in its :class:`ReadReport` where it broke (``partial = True``). A file that
cannot be read at all (empty, not a log of the expected format, unknown suffix) raises a
one-line :class:`scorpio.errors.LogFormatError` when it is opened or on its first chunk.
"""

from __future__ import annotations

import io
import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from scorpio.errors import LogFormatError, PartialLogError

#: Default number of frames (CAN) or rows (tables) per chunk.
DEFAULT_CHUNK_FRAMES = 65536

#: The event the CAN writers add at the end of the log of a run that ended early
#: (BLF and ASC: the formats with text events); a reader takes it as an event of the
#: log, never as a damaged frame.
EARLY_END_EVENT = "scorpio run {status}: log ends early"


@dataclass
class CanChunk:
    """A block of CAN frames in columnar form (all arrays have length ``n``).

    Attributes
    ----------
    timestamps_ns : numpy.ndarray of int64
        Absolute receive time in ns since the Unix epoch (or since the log's own
        origin when the format carries no absolute start time).
    arbitration_id : numpy.ndarray of uint32
        The 11- or 29-bit identifier, without flag bits.
    is_extended : numpy.ndarray of bool
        29-bit identifier.
    dlc : numpy.ndarray of uint8
        The data length code as the format stores it (for CAN FD the DLC code).
    length : numpy.ndarray of uint8
        Number of valid payload bytes of each frame (0..64).
    data : numpy.ndarray of uint8, shape (n, 8) or (n, 64)
        Payload bytes, zero-padded beyond ``length``; 64 columns when a frame of the
        chunk is longer than 8 bytes (CAN FD).
    channel : numpy.ndarray of int16
        Bus channel as the format numbers it, ``-1`` when unknown.
    is_remote : numpy.ndarray of bool
        Remote frames (no payload); error frames are not returned as frames.
    """

    timestamps_ns: np.ndarray
    arbitration_id: np.ndarray
    is_extended: np.ndarray
    dlc: np.ndarray
    length: np.ndarray
    data: np.ndarray
    channel: np.ndarray
    is_remote: np.ndarray

    def __len__(self) -> int:
        return int(self.timestamps_ns.shape[0])

    @classmethod
    def empty(cls, width: int = 8) -> CanChunk:
        """A chunk of zero frames."""
        return cls(np.zeros(0, np.int64), np.zeros(0, np.uint32), np.zeros(0, bool),
                   np.zeros(0, np.uint8), np.zeros(0, np.uint8),
                   np.zeros((0, width), np.uint8), np.zeros(0, np.int16), np.zeros(0, bool))

    def take(self, index: np.ndarray | slice) -> CanChunk:
        """The frames selected by ``index`` (boolean mask, indices or slice)."""
        return CanChunk(self.timestamps_ns[index], self.arbitration_id[index],
                        self.is_extended[index], self.dlc[index], self.length[index],
                        self.data[index], self.channel[index], self.is_remote[index])

    @classmethod
    def concat(cls, chunks: list[CanChunk]) -> CanChunk:
        """Concatenate chunks (the payload matrix is widened to the widest)."""
        if not chunks:
            return cls.empty()
        width = max(c.data.shape[1] for c in chunks)
        data = [c.data if c.data.shape[1] == width else
                np.pad(c.data, ((0, 0), (0, width - c.data.shape[1]))) for c in chunks]
        return cls(*(np.concatenate([getattr(c, f) for c in chunks])
                     for f in ("timestamps_ns", "arbitration_id", "is_extended", "dlc",
                               "length")),
                   np.concatenate(data),
                   np.concatenate([c.channel for c in chunks]),
                   np.concatenate([c.is_remote for c in chunks]))


@dataclass
class TableChunk:
    """A block of rows of a numeric table (MCAP topic, CSV IMU table).

    Attributes
    ----------
    topic : str
        MCAP topic, or the CSV file's stem.
    timestamp_ns : numpy.ndarray of int64
        Row times in ns (MCAP ``log_time``; CSV: the time column converted to ns).
    columns : dict of str to numpy.ndarray
        One float64 (or int64 / bool) array per numeric field; nested JSON fields
        are flattened with dots (``imu.acc_x``). Missing values are NaN.
    units : dict of str to str
        A column's unit when the log states it (CSV ``Name (unit)`` headers).
    """

    topic: str
    timestamp_ns: np.ndarray
    columns: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.timestamp_ns.shape[0])


@dataclass
class ReadReport:
    """What a reader read, what it dropped, and where it broke.

    Attributes
    ----------
    path : str
        The file.
    format : str
        Format name (``blf``, ``asc``, ``candump``, ``can-csv``, ``trc``, ``mf4``,
        ``mcap``, ``csv-table``).
    frames_read : int
        Frames (CAN) or messages/rows (tables) returned in chunks.
    frames_dropped : int
        Frames known to exist but not returned (damaged, truncated, or of a kind the
        reader does not return such as error frames); see ``dropped_reasons``.
    bytes_read : int
        Bytes of the file consumed up to where reading stopped.
    file_size : int
        Size of the file in bytes.
    partial : bool
        The file was damaged or truncated; what was read before the damage is valid.
    broke_at : str or None
        Where reading stopped on damage (byte offset and/or frame index) and why.
    unknown_encodings : dict of str to int
        MCAP messages skipped because their encoding is not readable, by encoding.
    dropped_reasons : dict of str to int
        Counts of dropped or skipped items by reason.
    """

    path: str
    format: str
    frames_read: int = 0
    frames_dropped: int = 0
    bytes_read: int = 0
    file_size: int = 0
    partial: bool = False
    broke_at: str | None = None
    unknown_encodings: dict[str, int] = field(default_factory=dict)
    dropped_reasons: dict[str, int] = field(default_factory=dict)

    def drop(self, reason: str, count: int = 1) -> None:
        """Count ``count`` items dropped for ``reason``."""
        self.frames_dropped += count
        self.dropped_reasons[reason] = self.dropped_reasons.get(reason, 0) + count

    def mark_partial(self, where: str) -> None:
        """Record damage: reading stopped at ``where`` (the first damage is kept)."""
        if not self.partial:
            self.partial = True
            self.broke_at = where

    def summary(self) -> str:
        """One line for humans."""
        text = (f"{self.path}: {self.format}, {self.frames_read} frames read, "
                f"{self.frames_dropped} dropped")
        if self.unknown_encodings:
            text += f", {sum(self.unknown_encodings.values())} messages of unknown encoding"
        if self.partial:
            text += f"; PARTIAL, broke at {self.broke_at}"
        return text

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


class LogReader(ABC):
    """Base of all readers: iterate columnar chunks, then look at :attr:`report`.

    Parameters
    ----------
    path : str or Path
        The log file.
    chunk_frames : int
        Maximum frames (rows) per chunk.

    Notes
    -----
    Use as an iterator (``for chunk in reader``) once; :attr:`report` is complete when
    the iteration ends. ``kind`` is ``"can"`` (chunks are :class:`CanChunk`) or
    ``"table"`` (chunks are :class:`TableChunk`).
    """

    #: Format name, set by subclasses.
    format: str = ""
    #: ``"can"`` or ``"table"``.
    kind: str = "can"
    #: What a file of this format is, for error messages.
    expected: str = ""
    #: Rows of a topic come in time order (a CSV table): time going back by more than
    #: :data:`BACKWARD_LIMIT_NS` ends the read, reported (another table appended).
    time_ordered: bool = False
    #: With ``time_ordered``: time going back ends only that topic's rows (the rest of the
    #: topic dropped and counted), not the read (a ROS 2 bag's topics are independent).
    time_back_ends_topic: bool = False
    #: With ``time_ordered``: how far (ns) time may step back before it counts as going
    #: back (:data:`BACKWARD_LIMIT_NS`; a ROS 2 bag's header stamps allow more).
    backward_limit_ns: int = 1_000_000

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        self.path = Path(path)
        if chunk_frames < 1:
            raise ValueError("chunk_frames must be >= 1")
        self.chunk_frames = int(chunk_frames)
        size = _file_size(self.path)
        if size == 0:
            raise LogFormatError(f"{self.path}: empty file, expected {self.expected}")
        self.report = ReadReport(path=str(self.path), format=self.format, file_size=size)
        self._iterated = False
        self._position: Callable[[], int] | None = None

    def _check_magic(self, magic: tuple[bytes, ...], what: str) -> None:
        """Raise the one-line "not a log" error unless the file starts with ``magic``."""
        with open(self.path, "rb") as fh:
            head = fh.read(max(len(m) for m in magic))
        if not any(head.startswith(m) for m in magic):
            raise self.not_a_log(f"no {what}")

    def position(self) -> int:
        """Best-effort byte position reached so far (for progress bars)."""
        try:
            return int(self._position()) if self._position is not None else 0
        except (ValueError, OSError):
            return self.report.file_size

    def __iter__(self) -> Iterator[CanChunk | TableChunk]:
        if self._iterated:
            raise RuntimeError(f"{self.path}: a reader can be iterated once; open it again")
        self._iterated = True
        latest: dict[str, int] = {}
        ended: set[str] = set()
        topic_rows: dict[str, int] = {}  # rows of each topic handed out
        for chunk in self._chunks():
            if self.time_ordered and isinstance(chunk, TableChunk) and len(chunk):
                if chunk.topic in ended:
                    self.report.drop(f"rows after time goes back on {chunk.topic}", len(chunk))
                    continue
                n = len(chunk)
                chunk, back = _until_time_goes_back(chunk, latest, self.backward_limit_ns)
                if back is not None:
                    # rows whose time goes back: another table appended (a concatenation);
                    # what came before is kept, the read (or the topic) ends there
                    if self.time_back_ends_topic:
                        ended.add(chunk.topic)
                        self.report.drop(f"rows after time goes back on {chunk.topic}",
                                         n - len(chunk))
                        row = topic_rows.get(chunk.topic, 0) + len(chunk)
                        self.report.mark_partial(
                            f"topic {chunk.topic}, row {row}: time goes back by "
                            f"{back / 1e9:.6g} s; the topic's later rows are not read")
                    else:
                        self.report.mark_partial(
                            f"row {self.report.frames_read + len(chunk)}: time goes back by "
                            f"{back / 1e9:.6g} s (another table appended?); the read stops "
                            "there")
                    if len(chunk):
                        self.report.frames_read += len(chunk)
                        yield chunk
                    if self.time_back_ends_topic:
                        continue
                    return
            if len(chunk):
                self.report.frames_read += len(chunk)
                if isinstance(chunk, TableChunk):
                    topic_rows[chunk.topic] = topic_rows.get(chunk.topic, 0) + len(chunk)
                yield chunk

    @abstractmethod
    def _chunks(self) -> Iterator[CanChunk | TableChunk]:
        """Yield chunks; on damage call ``self.report.mark_partial`` and return."""

    def not_a_log(self, why: str = "") -> LogFormatError:
        """The one-line error for a file that is not of this reader's format."""
        extra = f" ({why})" if why else ""
        return LogFormatError(f"{self.path}: not a {self.format} log{extra}, "
                              f"expected {self.expected}")

    def raise_if_partial(self) -> None:
        """Raise :class:`PartialLogError` (with the report) if the file was damaged."""
        if self.report.partial:
            raise PartialLogError(self.report.summary(), report=self.report)

    def close(self) -> None:
        """Release the file (readers open their file lazily; nothing to do by default)."""
        return None

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: a step back in time (ns) beyond which a time-ordered log holds a second log appended
BACKWARD_LIMIT_NS = 1_000_000


def _until_time_goes_back(chunk: TableChunk, latest: dict[str, int],
                          limit_ns: int = BACKWARD_LIMIT_NS
                          ) -> tuple[TableChunk, int | None]:
    """The rows of ``chunk`` before its time first goes back by more than ``limit_ns``
    (per topic, ``latest`` carried between chunks), and by how much it went back (None if
    it never did)."""
    ts = chunk.timestamp_ns
    run = np.maximum.accumulate(ts)
    if chunk.topic in latest:
        run = np.maximum(run, latest[chunk.topic])
    prev = np.concatenate([[latest.get(chunk.topic, ts[0])], run[:-1]])
    back = np.flatnonzero(ts < prev - limit_ns)
    if back.size == 0:
        latest[chunk.topic] = int(run[-1])
        return chunk, None
    k = int(back[0])
    cut = TableChunk(chunk.topic, ts[:k], {c: v[:k] for c, v in chunk.columns.items()})
    return cut, int(prev[k] - ts[k])


def _file_size(path: Path) -> int:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise LogFormatError(f"{path}: file not found") from None
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read ({exc.strerror})") from None
    if not path.is_file():
        raise LogFormatError(f"{path}: not a regular file, expected a log file")
    return int(st.st_size)


# ----------------------------------------------------------------------------- registry

# The registry and open_log live in readers/formats.py, above the per-format modules
# (python-can's can/io/player.py keeps its suffix table above the readers the same way),
# so this module imports no reader. Transitional: pipeline/logs/signal_map.py and
# pipeline/logs/info.py still import open_log from here; once they import it from
# scorpio.pipeline.logs.readers, delete this function and its entry in
# tests/test_architecture.py's LAZY_BACK_EDGES.
# ----------------------------------------------------------------------------- helpers


class CompleteLines(io.RawIOBase):
    """A read-only binary view of a file that ends at its last newline.

    Text logs are written line by line; a file cut off mid-line ends with a partial
    line that a line parser could silently turn into a shorter frame. Readers of text
    formats read through this view and report the unterminated tail as damage.

    Parameters
    ----------
    path : Path
        The file.
    """

    def __init__(self, path: Path) -> None:
        super().__init__()
        self._fh: BinaryIO = open(path, "rb")  # noqa: SIM115 (closed in close())
        size = os.fstat(self._fh.fileno()).st_size
        end = size
        # find the last newline, scanning backwards in blocks
        block = 65536
        while end > 0:
            start = max(0, end - block)
            self._fh.seek(start)
            buf = self._fh.read(end - start)
            k = buf.rfind(b"\n")
            if k >= 0:
                end = start + k + 1
                break
            end = start
        self.limit = end
        self.tail_bytes = size - end
        self._fh.seek(0)
        self.consumed = 0

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        room = self.limit - self.consumed
        if room <= 0:
            return 0
        view = memoryview(b)
        n = self._fh.readinto(view[: min(len(view), room)])
        self.consumed += n or 0
        return n or 0

    def close(self) -> None:
        self._fh.close()
        super().close()


class ChunkBuilder:
    """Accumulates frames row by row into fixed-size numpy buffers.

    Used by readers that get frames one at a time (python-can readers, the BLF
    parser); a full buffer is handed out as a :class:`CanChunk` and started anew, so
    memory is bounded by ``capacity`` frames.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._new()

    def _new(self) -> None:
        c = self.capacity
        self.ts = np.zeros(c, np.int64)
        self.aid = np.zeros(c, np.uint32)
        self.ext = np.zeros(c, bool)
        self.dlc = np.zeros(c, np.uint8)
        self.length = np.zeros(c, np.uint8)
        self.data = np.zeros((c, 64), np.uint8)
        self.channel = np.full(c, -1, np.int16)
        self.remote = np.zeros(c, bool)
        self.n = 0
        self.wide = False

    def add(self, ts_ns: int, aid: int, ext: bool, dlc: int, payload: bytes,
            channel: int, remote: bool = False) -> CanChunk | None:
        """Add one frame; return a full chunk when the buffer is full."""
        i = self.n
        self.ts[i] = ts_ns
        self.aid[i] = aid
        self.ext[i] = ext
        self.dlc[i] = dlc & 0xFF
        k = len(payload)
        self.length[i] = k
        if k:
            self.data[i, :k] = np.frombuffer(payload, np.uint8)
            if k > 8:
                self.wide = True
        self.channel[i] = channel if -32768 <= channel < 32768 else -1
        self.remote[i] = remote
        self.n = i + 1
        if self.n == self.capacity:
            return self.flush()
        return None

    def add_many(self, ts_ns: np.ndarray, aid: np.ndarray, ext: np.ndarray, dlc: np.ndarray,
                 length: np.ndarray, data: np.ndarray, channel: np.ndarray,
                 remote: np.ndarray) -> Iterator[CanChunk]:
        """Add a block of classic frames (``data`` of shape (n, 8), zero beyond
        ``length``) as :meth:`add` would one by one; yield each chunk that fills up.

        The chunk boundaries are the same as with :meth:`add`, so a reader may mix both.
        """
        n = len(ts_ns)
        i = 0
        while i < n:
            j0 = self.n
            k = min(n - i, self.capacity - j0)
            sl = slice(j0, j0 + k)
            src = slice(i, i + k)
            self.ts[sl] = ts_ns[src]
            self.aid[sl] = aid[src]
            self.ext[sl] = ext[src]
            self.dlc[sl] = dlc[src]
            self.length[sl] = length[src]
            self.data[sl, :8] = data[src]
            self.channel[sl] = channel[src]
            self.remote[sl] = remote[src]
            self.n = j0 + k
            i += k
            if self.n == self.capacity:
                chunk = self.flush()
                if chunk is not None:
                    yield chunk

    def flush(self) -> CanChunk | None:
        """The frames added so far as a chunk (None if there are none)."""
        n = self.n
        if n == 0:
            return None
        width = 64 if self.wide else 8
        chunk = CanChunk(self.ts[:n].copy(), self.aid[:n].copy(), self.ext[:n].copy(),
                         self.dlc[:n].copy(), self.length[:n].copy(),
                         np.ascontiguousarray(self.data[:n, :width]),
                         self.channel[:n].copy(), self.remote[:n].copy())
        self._new()
        return chunk
