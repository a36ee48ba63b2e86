"""Text CAN logs read with python-can's own readers (ASC, candump, CAN CSV, TRC).

python-can parses the lines; this module only batches its messages into columnar
:class:`~scorpio.pipeline.logs.readers.base.CanChunk` blocks and adds the damage policy:

- the file is read through :class:`~scorpio.pipeline.logs.readers.base.CompleteLines`, so an
  unterminated last line (a file cut off mid-write) is never turned into a shorter
  frame; it is reported as damage;
- a line python-can cannot parse ends the read there (partial), keeping every frame
  before it (python-can's generators cannot resume after raising);
- the first bytes are checked against the format's signature so that a file that is
  not a log of that format is a one-line :class:`~scorpio.errors.LogFormatError`
  instead of an empty result;
- python-can's ASC and TRC readers skip a line they do not recognise without a word,
  so a damaged frame line would silently lose its frame: for those formats the lines
  that look like events are counted as they are read, and any that python-can did not
  turn into a frame (and that are not a known non-frame event) make the read partial.
"""

from __future__ import annotations

import io
import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import can

from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    EARLY_END_EVENT,
    CanChunk,
    ChunkBuilder,
    CompleteLines,
    LogReader,
)

CAN_CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"


def _head_text(path: Path, nbytes: int = 4096) -> str | None:
    """The first bytes of a file as text, or None if it is not text."""
    with open(path, "rb") as fh:
        raw = fh.read(nbytes)
    if b"\x00" in raw:
        return None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start >= len(raw) - 4:  # a multi-byte character cut by the read size
            return raw[: exc.start].decode("utf-8", "replace")
        return None


def _first_line(text: str) -> str:
    for line in text.splitlines():
        if line.strip():
            return line.strip()
    return ""


#: a frame whose time is this much (ns) before the latest one ends the read: time
#: going back is another log appended (two logs concatenated); a smaller step back is
#: loggers' reordering across channels, left to the alignment (which sorts and counts it)
BACKWARD_LIMIT_NS = 1_000_000


class NotText(ValueError):
    """A line of a text log holds bytes that are not UTF-8."""


class _CountingText(io.TextIOWrapper):
    """A text stream that counts the lines matching ``event`` but not ``non_frame``.

    Opened with ``errors="surrogateescape"``: a strict decoder fails on a whole 8 kB
    buffer, so one bad byte lost the ~100 intact lines decoded with it; here the line
    holding the bad byte raises :class:`NotText`, and every line before it is read.
    """

    event: re.Pattern | None = None
    non_frame: re.Pattern | None = None
    events = 0

    def __next__(self) -> str:
        line = super().__next__()
        if not line.isascii() and any("\udc80" <= ch <= "\udcff" for ch in line):
            raise NotText("a line holds bytes that are not UTF-8 text")
        if self.event is not None and self.event.match(line) and not (
                self.non_frame is not None and self.non_frame.search(line)):
            self.events += 1
        return line


class PythonCanTextReader(LogReader):
    """Adapter of a python-can text reader; subclasses set the class and the sniffing."""

    #: lines that are events of the log (a frame, or a known non-frame event); None: the
    #: python-can reader raises on what it cannot parse, nothing to count
    event_line: re.Pattern | None = None
    #: event lines that are not frames (status, statistics, markers)
    non_frame_line: re.Pattern | None = None

    #: the python-can reader class
    can_reader: type = can.ASCReader
    #: timestamps are rounded to this resolution (ns): the format's own resolution
    resolution_ns: int = 1000
    #: keyword arguments of the python-can reader
    reader_kwargs: dict = {}

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        super().__init__(path, chunk_frames)
        head = _head_text(self.path)
        if head is None:
            raise self.not_a_log("binary content")
        if not self.sniff(head):
            raise self.not_a_log(f"first line {_first_line(head)[:60]!r}")

    def sniff(self, head: str) -> bool:
        """True if ``head`` (the file's first bytes) looks like this format."""
        raise NotImplementedError

    def _chunks(self) -> Iterator[CanChunk]:
        view = CompleteLines(self.path)
        self._position = lambda: view.consumed
        text = _CountingText(io.BufferedReader(view, buffer_size=1 << 16),
                             encoding="utf-8", errors="surrogateescape", newline=None)
        text.event, text.non_frame = self.event_line, self.non_frame_line
        builder = ChunkBuilder(self.chunk_frames)
        skipped: Counter = Counter()
        res = self.resolution_ns
        n = 0
        latest = None
        try:
            reader = self.can_reader(text, **self.reader_kwargs)
            for msg in reader:
                if msg.is_error_frame:
                    skipped["error frame"] += 1
                    continue
                ts = int(round(msg.timestamp * 1e9 / res)) * res
                if latest is not None and ts < latest - BACKWARD_LIMIT_NS:
                    self.report.mark_partial(
                        f"frame {n}, near byte {view.consumed}: time goes back by "
                        f"{(latest - ts) / 1e9:.6g} s (another log appended?); the read "
                        "stops there")
                    break
                latest = ts if latest is None else max(latest, ts)
                payload = bytes(msg.data) if not msg.is_remote_frame else b""
                chunk = builder.add(ts, msg.arbitration_id, msg.is_extended_id, msg.dlc,
                                    payload, _channel(msg.channel), msg.is_remote_frame)
                n += 1
                if chunk is not None:
                    yield chunk
        except Exception as exc:  # python-can raises ValueError, IndexError, ... on bad lines
            self.report.mark_partial(
                f"after frame {n}, near byte {view.consumed}: "
                f"{type(exc).__name__}: {str(exc)[:120]}")
            self.report.drop("unparseable line", 1)
        finally:
            self.report.bytes_read = view.consumed
            text.close()
        seen = n + sum(skipped.values())
        if not self.report.partial and self.event_line is not None and text.events > seen:
            lost = text.events - seen
            self.report.mark_partial(
                f"{lost} event line(s) python-can did not read as a frame (damaged lines); "
                f"{n} frames read")
            self.report.drop("unrecognised frame line", lost)
        if not self.report.partial and view.tail_bytes:
            self.report.mark_partial(
                f"byte {view.limit}: file ends with an unterminated line "
                f"({view.tail_bytes} bytes not read)")
            self.report.drop("unterminated last line", 1)
            self.report.bytes_read = view.limit
        if not self.report.partial and not self.complete_ending():
            self.report.mark_partial(f"byte {view.limit}: {self.missing_ending}")
        for reason, count in skipped.items():
            self.report.dropped_reasons[reason] = count
        last = builder.flush()
        if last is not None:
            yield last


    #: why :meth:`complete_ending` failed
    missing_ending = ""

    def complete_ending(self) -> bool:
        """True if the file ends as a complete file of the format does (if it can tell)."""
        return True


def _channel(channel: object) -> int:
    if channel is None:
        return -1
    if isinstance(channel, int):
        return channel
    m = re.search(r"(\d+)$", str(channel))
    return int(m.group(1)) if m else -1


class AscReader(PythonCanTextReader):
    """Vector ASC (``.asc``) through :class:`can.ASCReader`."""

    format = "asc"
    expected = "a Vector ASC log starting with a 'date' or 'base' line"
    can_reader = can.ASCReader
    resolution_ns = 1000
    # absolute times (the 'date' line + the offsets), like the other formats
    reader_kwargs = {"relative_timestamp": False}

    missing_ending = "no 'End TriggerBlock' line: the file is cut off"
    # every line but the header and block markers is an event (a damaged time stamp
    # still makes the line an event); CANoe's non-frame events are known
    event_line = re.compile(r"^(?!\s*(date|base|internal events|no internal events|"
                            r"begin triggerblock|end triggerblock|//))\s*\S",
                            re.IGNORECASE)
    non_frame_line = re.compile(r"Start of measurement|Statistic:|Status:|SV:|J1939TP|"
                                r"[Tt]rigger|EnvVar|GET_|SET_|System variable|"
                                + re.escape(EARLY_END_EVENT).replace(r"\{status\}", r"\w+"))

    def sniff(self, head: str) -> bool:
        first = _first_line(head).lower()
        return first.startswith(("date", "base", "//", "begin triggerblock"))

    def complete_ending(self) -> bool:
        # an ASC file ends with "End TriggerBlock" (CANoe and python-can write it); the
        # other text formats have no footer, so a cut exactly at a line end is not seen
        with open(self.path, "rb") as fh:
            fh.seek(max(0, self.report.file_size - 512))
            tail = fh.read().decode("utf-8", "replace").strip().splitlines()
        return bool(tail) and tail[-1].strip().lower().startswith("end triggerblock")


class CandumpReader(PythonCanTextReader):
    """SocketCAN candump ``-L`` (``.log``) through :class:`can.CanutilsLogReader`."""

    format = "candump"
    expected = "a candump -L log of lines '(timestamp) interface id#data'"
    can_reader = can.CanutilsLogReader
    resolution_ns = 1000
    _line = re.compile(r"^\(\d+(\.\d+)?\)\s+\S+\s+[0-9A-Fa-f]+#")

    def sniff(self, head: str) -> bool:
        return bool(self._line.match(_first_line(head)))


class CanCsvReader(PythonCanTextReader):
    """python-can's CAN CSV (``.csv`` with the header ``timestamp,arbitration_id,...``)."""

    format = "can-csv"
    expected = f"python-can's CAN CSV with the header '{CAN_CSV_HEADER}'"
    can_reader = can.CSVReader
    resolution_ns = 1  # python-can writes the float timestamp in full

    def sniff(self, head: str) -> bool:
        return _first_line(head).replace(" ", "") == CAN_CSV_HEADER


class TrcReader(PythonCanTextReader):
    """PEAK TRC (``.trc``) through :class:`can.TRCReader`."""

    format = "trc"
    expected = "a PEAK TRC log starting with ';' header lines"
    can_reader = can.TRCReader
    resolution_ns = 1000
    # every line that is not a ';' comment is an event; status, error-counter and event
    # records (TRC 2.x types ST, EC, EV) are not frames
    event_line = re.compile(r"^\s*[^;\s]")
    non_frame_line = re.compile(r"^\s*\d+\)?\s+[\d.]+\s+(ST|EC|EV)\b")

    def sniff(self, head: str) -> bool:
        return _first_line(head).startswith(";")
