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

Columnar fast path (ASC, candump, CAN CSV, TRC): python-can builds a ``can.Message`` per line
(~10-20 µs a frame). The lines are fed to it by :class:`_LineSource`, which, once
python-can is past the header, takes every run of *canonical* frame lines (one regular
expression per format, matched over a whole block of lines at C speed) itself and
converts the run with numpy into the chunk buffers; every other line (headers, events,
remote, FD and error frames, damaged or odd lines, a frame whose time goes back) is
handed to python-can as before. A canonical line is one python-can would read exactly
so (the same frame, bit for bit): the chunks are identical to the per-line path's
(:data:`COLUMNAR` = False switches the fast path off; the tests compare both), and so is
the damage report except the approximate "near byte" offset of a time going back.
TRC's canonical line depends on the file's version (python-can's reader state after the
header, :meth:`PythonCanTextReader._patterns`): 1.0 (or no version line), 1.1, 1.3 and
2.0 / 2.1 with the columns ``N,O,T,B,I,d,R,L,D`` (what python-can's ``TRCWriter`` writes,
and PEAK's own layout) are read in columns; 2.x with other columns per line.
"""

from __future__ import annotations

import io
import re
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
from can.io.trc import TRCFileVersion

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


def is_can_csv(path: Path) -> bool:
    """True if the ``.csv`` file ``path`` is python-can's CAN CSV (its header line is
    :data:`CAN_CSV_HEADER`), False for anything else (a table): the one test of both the
    reader registry and the reanalysis's choice of a CAN or a table source."""
    head = _head_text(path)
    return head is not None and _first_line(head).replace(" ", "") == CAN_CSV_HEADER


class NotText(ValueError):
    """A line of a text log holds bytes that are not UTF-8."""


def _take_line(src: Any, line: str) -> str:
    """A line handed to python-can by either path: refused (:class:`NotText`) if it holds
    bytes that are not UTF-8, counted in ``src.events`` if it matches ``src.event`` but
    not ``src.non_frame``."""
    if not line.isascii() and any("\udc80" <= ch <= "\udcff" for ch in line):
        raise NotText("a line holds bytes that are not UTF-8 text")
    if src.event is not None and src.event.match(line) and not (
            src.non_frame is not None and src.non_frame.search(line)):
        src.events += 1
    return line


class _CountingText(io.TextIOWrapper):
    """The per-line path (:data:`COLUMNAR` off): a text stream that counts the lines
    matching ``event`` but not ``non_frame``.

    Opened with ``errors="surrogateescape"``: a strict decoder fails on a whole 8 kB
    buffer, so one bad byte lost the ~100 intact lines decoded with it; here the line
    holding the bad byte raises :class:`NotText`, and every line before it is read.
    """

    event: re.Pattern | None = None
    non_frame: re.Pattern | None = None
    events = 0

    def __next__(self) -> str:
        return _take_line(self, super().__next__())


#: Read the canonical frame lines of text logs in columns (False: every line
#: through python-can, the path before issue 16; the tests compare both).
COLUMNAR = True
#: Bytes of a text log read at once by :class:`_LineSource`.
BLOCK_BYTES = 1 << 20


#: The per-line path reads the file in pieces of this many bytes (``io.TextIOWrapper``'s
#: chunk, each one raw read): the byte offsets of its damage reports are multiples of it.
TEXT_CHUNK = 8192
_EOL = re.compile(rb"\r\n?|\n")


class _LineSource:
    """The lines of a text log for a python-can reader, counting the lines matching
    ``event`` but not ``non_frame``, and taking runs of canonical frame lines itself.

    Lines are split and newlines translated as ``io.TextIOWrapper(newline=None)`` does
    (``\\r\\n`` and ``\\r`` end a line too, and become ``\\n``), decoded as UTF-8 with
    ``surrogateescape``: a strict decoder fails on a whole buffer, so one bad byte lost
    the intact lines decoded with it; here the line holding the bad byte raises
    :class:`NotText`, and every line before it is read.

    ``fast(buf, start, end)``, when set and :attr:`armed`, is offered the whole lines of
    ``buf[start:end]``; it returns how many bytes of them it took (whole canonical frame
    lines from ``start``; 0: the next line goes to python-can).
    """

    def __init__(self, raw: io.BufferedReader, limit: int, event: re.Pattern | None,
                 non_frame: re.Pattern | None,
                 fast: Callable[[bytes, int, int], int] | None = None) -> None:
        self.raw = raw
        self.limit = limit
        self.event, self.non_frame = event, non_frame
        self.events = 0
        self.fast = fast
        self.armed = False
        self.buf = b""
        self.pos = 0
        self.offset = 0   # file offset of buf[0]
        self.line_end = 0  # file offset after the last line handed out or taken
        self.eof = False

    def __iter__(self) -> _LineSource:
        return self

    def near(self) -> int:
        """The byte offset the per-line path reports at this point: what its text
        stream had read, whole :data:`TEXT_CHUNK` pieces up to the current line."""
        return min(self.limit, -(-self.line_end // TEXT_CHUNK) * TEXT_CHUNK)

    def _fill(self) -> bool:
        """Append the next block; False at the end of the file."""
        if self.eof:
            return False
        block = self.raw.read(BLOCK_BYTES)
        if not block:
            self.eof = True
            return False
        self.offset += self.pos
        self.buf = self.buf[self.pos:] + block
        self.pos = 0
        return True

    def __next__(self) -> str:
        while True:
            if self.armed and self.fast is not None:
                end = self.buf.rfind(b"\n", self.pos) + 1
                if end > self.pos:
                    took = self.fast(self.buf, self.pos, end)
                    if took:
                        self.pos += took
                        self.line_end = self.offset + self.pos
                        continue
            m = _EOL.search(self.buf, self.pos)
            # a \r at the end of what is read may be the first half of \r\n
            if m is None or (m.end() == len(self.buf) and m.group() == b"\r"
                             and not self.eof):
                if self._fill():
                    continue
                if m is None:
                    if self.pos >= len(self.buf):
                        raise StopIteration
                    # no newline at the very end (CompleteLines ends at one): as is
                    m = re.compile(rb"$").search(self.buf, self.pos)
            raw = self.buf[self.pos:m.start()]
            self.pos = m.end()
            self.line_end = self.offset + self.pos
            return _take_line(self, raw.decode("utf-8", "surrogateescape")
                              + ("\n" if m.end() > m.start() else ""))

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def close(self) -> None:
        self.raw.close()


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

    #: a run of canonical frame lines (each ending with its newline) of the format, or
    #: None (no columnar path); :meth:`_fast_fields` converts them
    run_lines: re.Pattern[bytes] | None = None
    #: one canonical frame line, its fields as groups (``findall`` over a run)
    fast_line: re.Pattern[bytes] | None = None

    def _chunks(self) -> Iterator[CanChunk]:
        view = CompleteLines(self.path)
        self._position = lambda: view.consumed
        raw = io.BufferedReader(view, buffer_size=1 << 16)
        columnar = COLUMNAR and self.run_lines is not None
        if columnar:
            text: _LineSource | _CountingText = _LineSource(
                raw, view.limit, self.event_line, self.non_frame_line)
        else:
            text = _CountingText(raw, encoding="utf-8", errors="surrogateescape",
                                 newline=None)
            text.event, text.non_frame = self.event_line, self.non_frame_line
        builder = ChunkBuilder(self.chunk_frames)
        skipped: Counter = Counter()
        res = self.resolution_ns
        # frames read and the latest time, shared with the columnar runs
        st = {"n": 0, "latest": None}
        full: list[CanChunk] = []  # chunks the columnar runs filled, in order

        def near() -> int:  # where the per-line path's text stream is
            return text.near() if columnar else view.consumed
        try:
            reader = self.can_reader(text, **self.reader_kwargs)
            if columnar:
                text.fast = lambda buf, a, b: self._fast_run(buf, a, b, reader, text,
                                                             builder, st, full)
            for msg in reader:
                yield from full
                full.clear()
                # python-can yields from its main loop only: past the header, the
                # canonical lines that follow may be taken in columns
                if columnar:
                    text.armed = True
                if msg.is_error_frame:
                    skipped["error frame"] += 1
                    continue
                ts = int(round(msg.timestamp * 1e9 / res)) * res
                latest = st["latest"]
                if latest is not None and ts < latest - BACKWARD_LIMIT_NS:
                    self.report.mark_partial(
                        f"frame {st['n']}, near byte {near()}: time goes back by "
                        f"{(latest - ts) / 1e9:.6g} s (another log appended?); the read "
                        "stops there")
                    break
                st["latest"] = ts if latest is None else max(latest, ts)
                payload = bytes(msg.data) if not msg.is_remote_frame else b""
                chunk = builder.add(ts, msg.arbitration_id, msg.is_extended_id, msg.dlc,
                                    payload, _channel(msg.channel), msg.is_remote_frame)
                st["n"] += 1
                if chunk is not None:
                    yield chunk
        except Exception as exc:  # noqa: BLE001 - python-can raises ValueError, IndexError..
            self.report.mark_partial(
                f"after frame {st['n']}, near byte {near()}: "
                f"{type(exc).__name__}: {str(exc)[:120]}")
            self.report.drop("unparseable line", 1)
        finally:
            self.report.bytes_read = near()
            text.close()
        yield from full
        n = st["n"]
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


    def _fast_run(self, buf: bytes, a: int, b: int, reader: object, text: _LineSource,
                  builder: ChunkBuilder, st: dict, full: list[CanChunk]) -> int:
        """Take the canonical frame lines of ``buf[a:b]`` in columns; return the bytes
        taken (whole lines: up to the first frame python-can must see, one whose time
        goes back or an error frame)."""
        pats = self._patterns(reader)
        if pats is None:
            return 0
        fast_line, run_lines = pats
        # the next line first (one match): a log of many odd lines costs one match each
        if fast_line.match(buf, a) is None:
            return 0
        # at most a window of lines at a time: it doubles while whole windows are
        # canonical and shrinks to about the runs' length when odd lines cut them, so
        # that odd lines every few hundred lines are not each followed by a scan of the
        # whole block
        win = st.get("window", 1 << 16)
        if b - a > win:
            cut = buf.rfind(b"\n", a, a + win) + 1
            b = cut if cut > a else buf.index(b"\n", a) + 1
        rows = fast_line.findall(buf, a, b)
        # each match starts at a line start and ends with its newline: as many matches as
        # lines only if every line of buf[a:b] is canonical; else only the run of
        # canonical lines from ``a``
        if len(rows) == buf.count(b"\n", a, b):
            st["window"] = min(2 * win, BLOCK_BYTES)
        else:
            b = run_lines.match(buf, a, b).end()
            st["window"] = max(2 * (b - a), 1 << 12)
            rows = fast_line.findall(buf, a, b)
        cols = self._fast_fields(rows, reader)
        if cols is None:
            return 0
        ts_s, aid, ext, dlc, length, data, channel, ok = cols
        res = self.resolution_ns
        # int(round(t * 1e9 / res)) * res, as the per-line path (round half to even)
        ts = np.rint(ts_s * 1e9 / res).astype(np.int64) * res
        # a frame whose time goes back by more than the limit ends the read: it and what
        # follows are left to the per-line path, which reports it
        latest = st["latest"]
        prev = np.maximum.accumulate(ts)
        prev = np.concatenate([[ts[0] if latest is None else latest], prev[:-1]])
        if latest is not None:
            prev = np.maximum(prev, latest)
        ok = ok & (ts >= prev - BACKWARD_LIMIT_NS)
        k = ts.size if ok.all() else int(np.argmin(ok))
        if k == 0:
            return 0
        remote = np.zeros(k, bool)
        full.extend(builder.add_many(ts[:k], aid[:k], ext[:k], dlc[:k], length[:k],
                                     data[:k], channel[:k], remote))
        st["n"] += k
        st["latest"] = int(ts[:k].max()) if latest is None else max(latest, int(ts[:k].max()))
        text.events += k if self.event_line is not None else 0
        if k == ts.size:
            return b - a
        # the byte after the k-th line
        pos = a
        for _ in range(k):
            pos = buf.index(b"\n", pos) + 1
        return pos - a

    def _patterns(self, reader: object) -> tuple[re.Pattern[bytes], re.Pattern[bytes]] | None:
        """(:attr:`fast_line`, :attr:`run_lines`) for the file being read by ``reader``
        (past its header), or None: no columnar path for this file."""
        return self.fast_line, self.run_lines

    def _fast_fields(self, rows: list, reader: object) -> tuple | None:
        """Columns of canonical frame lines (``fast_line.findall``): times (s, float64),
        ID, extended, DLC, length, (n, 8) data, channel, and which lines are frames the
        columnar path may take (False: leave it and what follows to python-can); None
        if the reader's state does not allow the columnar path."""
        raise NotImplementedError

    #: why :meth:`complete_ending` failed
    missing_ending = ""

    def complete_ending(self) -> bool:
        """True if the file ends as a complete file of the format does (if it can tell)."""
        return True


_HEX = np.full(256, 0, np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
#: DLC -> data length (``can.util.dlc2len``)
_DLC2LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], np.uint8)
_BYTE_INDEX = np.arange(8)


def _hex_ids(ids: np.ndarray) -> np.ndarray:
    """``int(x, 16)`` of every hex string of a bytes array (a log has few distinct IDs:
    each is parsed once)."""
    uniq, inv = np.unique(ids, return_inverse=True)
    return np.array([int(u, 16) for u in uniq.tolist()], np.int64)[inv.reshape(-1)]


def _hex_bytes(arr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hex digit strings (a bytes array) -> (n, 8) uint8 of their first 8 bytes, how
    many whole bytes each holds, and whether its number of digits is even."""
    n = len(arr)
    width = max(arr.dtype.itemsize, 16)
    u8 = np.zeros((n, width), np.uint8)
    if arr.dtype.itemsize:
        u8[:, :arr.dtype.itemsize] = arr.view(np.uint8).reshape(n, arr.dtype.itemsize)
    nib = _HEX[u8[:, :16]]
    data = (nib[:, 0::2] << 4) | nib[:, 1::2]
    digits = np.char.str_len(arr) if arr.dtype.itemsize else np.zeros(n, np.int64)
    return data, digits // 2, digits % 2 == 0


def _hex_tokens(tokens: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Data columns of blank-separated hex tokens (bytes, one a line) -> (n, 8) uint8 of
    their first 8 bytes, how many bytes they hold, and whether every token is of
    exactly two digits (else the line is python-can's)."""
    # runs of hex digits between blanks, packed to the front, blanks dropped
    arr = np.array(tokens, dtype="S")
    w = max(arr.dtype.itemsize, 1)
    u8 = np.zeros((len(tokens), w + 2), np.uint8)
    if arr.dtype.itemsize:
        u8[:, 1:w + 1] = arr.view(np.uint8).reshape(len(tokens), w)
    digit = (u8 != 0) & (u8 != 32) & (u8 != 9)
    lone = digit[:, 1:-1] & ~digit[:, :-2] & ~digit[:, 2:]
    three = digit[:, 2:] & digit[:, 1:-1] & digit[:, :-2]
    ok = ~(lone.any(axis=1) | three.any(axis=1))
    order = np.argsort(~digit[:, 1:-1], axis=1, kind="stable")
    packed = np.take_along_axis(u8[:, 1:-1], order, axis=1)
    packed[~np.take_along_axis(digit[:, 1:-1], order, axis=1)] = 0
    raw, count, _ = _hex_bytes(packed.view(f"S{w}").reshape(-1))
    return raw, count, ok


#: base64 alphabet -> 6-bit values ('=' and the padding of short strings: 0)
_B64 = np.zeros(256, np.uint8)
for _i, _c in enumerate(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"):
    _B64[_c] = _i


def _b64_bytes(texts: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """base64 strings of at most 12 characters (bytes, '=' padding only at the end) ->
    (n, 8) uint8 of their first 8 decoded bytes, the decoded length, and whether
    ``base64.b64decode`` decodes them so (a length that is a multiple of 4, at most 8
    bytes; the bits past the last byte are ignored, as it does)."""
    arr = np.array(texts, dtype="S12")
    n = len(texts)
    u8 = arr.view(np.uint8).reshape(n, 12)
    six = _B64[u8].astype(np.uint32).reshape(n, 3, 4)
    word = (six[:, :, 0] << 18) | (six[:, :, 1] << 12) | (six[:, :, 2] << 6) | six[:, :, 3]
    out = np.empty((n, 3, 3), np.uint8)
    out[:, :, 0] = word >> 16
    out[:, :, 1] = (word >> 8) & 0xFF
    out[:, :, 2] = word & 0xFF
    chars = np.char.str_len(arr)
    pads = (u8 == ord("=")).sum(axis=1)
    length = chars // 4 * 3 - pads
    ok = (chars % 4 == 0) & (length <= 8)
    length = np.where(ok, length, 0)
    raw = np.where(_BYTE_INDEX[None, :] < length[:, None], out.reshape(n, 9)[:, :8], 0)
    return raw.astype(np.uint8), length.astype(np.uint8), ok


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
    # a classic data frame as python-can's ASCWriter writes it (hex base): time,
    # channel, ID (x: extended), Rx/Tx, d, DLC, data bytes
    # (the data: blanks and hex digits after a blank; that its tokens are all of two digits
    # is checked on the columns, a flat class matches ~1.7 x faster than a repetition)
    fast_line = re.compile(rb"^[ \t]*(\d+\.\d+)[ \t]+(\d+)[ \t]+([0-9A-Fa-f]{1,8})([xX]?)"
                           rb"[ \t]+(?:Rx|Tx)[ \t]+d[ \t]+([0-9A-Fa-f])"
                           rb"((?:[ \t][ \t0-9A-Fa-f]*)?)\n", re.MULTILINE)
    run_lines = re.compile(b"(?:" + fast_line.pattern[1:] + b")*")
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

    def _fast_fields(self, rows: list, reader: object) -> tuple | None:
        # what python-can does with such a line: time float(t) + the start time of the
        # 'date' / 'Begin Triggerblock' line, channel int - 1, ID int(hex), DLC
        # dlc2len(int(hex)), the first min(8, DLC) data tokens
        if getattr(reader, "_converted_base", None) != 16:
            return None
        start = float(getattr(reader, "start_time", 0.0))
        t, ch, cid, x, dlc, data = zip(*rows, strict=True)
        ts = np.array(t, dtype="S").astype(np.float64) + start
        channel = np.array(ch, dtype="S").astype(np.int64) - 1
        channel = np.where((channel >= -32768) & (channel < 32768), channel, -1)
        aid = _hex_ids(np.array(cid, dtype="S")).astype(np.uint32)
        ext = np.array(x, dtype="S") != b""
        dlc_len = _DLC2LEN[_HEX[np.array(dlc, dtype="S1").view(np.uint8)]]
        raw, count, ok = _hex_tokens(data)
        length = np.minimum(np.minimum(count, 8), dlc_len).astype(np.uint8)
        raw = np.where(_BYTE_INDEX[None, :] < length[:, None], raw, 0).astype(np.uint8)
        return (ts, aid, ext, dlc_len, length, raw, channel.astype(np.int16), ok)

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
    # a classic data frame as candump -L and python-can write it: (time) interface
    # ID#data, optionally a direction R / T
    # (an ID of 3 or 8 digits and an even number of data digits are checked on the columns)
    fast_line = re.compile(rb"^\((\d+\.\d+)\) ([!-~]+) ([0-9A-Fa-f]{3,8})#([0-9A-Fa-f]{0,16})"
                           rb"(?: [RrTt])?\n", re.MULTILINE)
    run_lines = re.compile(b"(?:" + fast_line.pattern[1:] + b")*")

    def _fast_fields(self, rows: list, reader: object) -> tuple | None:
        # what python-can does with such a line: time float, channel int if all digits
        # (else the name: its trailing number here), extended if the ID has more than 3
        # digits, ID & 0x1FFFFFFF, DLC = length = bytes of data; an error frame (error
        # flag and bus-error class) is left to python-can
        t, ch, cid, data = zip(*rows, strict=True)
        ts = np.array(t, dtype="S").astype(np.float64)
        names, inv = np.unique(np.array(ch, dtype="S"), return_inverse=True)
        channel = np.array([_channel(int(c) if c.isdigit() else c.decode("ascii"))
                            for c in names.tolist()], np.int64)[inv.reshape(-1)]
        channel = np.where((channel >= -32768) & (channel < 32768), channel, -1)
        cida = np.array(cid, dtype="S")
        idv = _hex_ids(cida)
        id_len = np.char.str_len(cida)
        ext = id_len > 3
        raw, count, even = _hex_bytes(np.array(data, dtype="S"))
        ok = (((id_len == 3) | (id_len == 8)) & even
              & ~(((idv & 0x20000000) != 0) & ((idv & 0x00000080) != 0)))
        length = count.astype(np.uint8)
        return (ts, (idv & 0x1FFFFFFF).astype(np.uint32), ext, length, length, raw,
                channel.astype(np.int16), ok)

    def sniff(self, head: str) -> bool:
        return bool(self._line.match(_first_line(head)))


class CanCsvReader(PythonCanTextReader):
    """python-can's CAN CSV (``.csv`` with the header ``timestamp,arbitration_id,...``)."""

    format = "can-csv"
    expected = f"python-can's CAN CSV with the header '{CAN_CSV_HEADER}'"
    can_reader = can.CSVReader
    resolution_ns = 1  # python-can writes the float timestamp in full
    # a data frame as python-can's CSVWriter writes it: repr(time), hex(ID), extended,
    # remote 0, error 0, DLC, base64 data of at most 12 characters (padding at the end);
    # LF or CRLF (python-can's writer on Windows)
    fast_line = re.compile(rb"^(\d+\.\d+),(?:0[xX])?([0-9A-Fa-f]{1,8}),([01]),0,0,(\d{1,2}),"
                           rb"((?=[A-Za-z0-9+/=]{0,12}\r?\n)[A-Za-z0-9+/]*={0,2})\r?\n",
                           re.MULTILINE)
    run_lines = re.compile(b"(?:" + fast_line.pattern[1:] + b")*")

    def _fast_fields(self, rows: list, reader: object) -> tuple | None:
        # what python-can does with such a line: line.split(","), time float, ID
        # int(hex) (a 0x prefix allowed), extended / remote / error == "1", DLC int (as
        # is: not checked against the data), data b64decode (the newline is dropped)
        t, cid, x, dlc, data = zip(*rows, strict=True)
        ts = np.array(t, dtype="S").astype(np.float64)
        aid = _hex_ids(np.array(cid, dtype="S")).astype(np.uint32)
        ext = np.array(x, dtype="S1") == b"1"
        dlcv = np.array(dlc, dtype="S2").astype(np.int64).astype(np.uint8)
        raw, length, ok = _b64_bytes(data)
        channel = np.full(len(rows), -1, np.int16)
        return (ts, aid, ext, dlcv, length, raw, channel, ok)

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

    # a data frame as python-can's TRCWriter writes it, by version (the reader splits
    # the stripped line on whitespace; blanks here, so that the split is the same):
    # 2.x with the writer's (and PEAK's) columns N,O,T,B,I,d,R,L,D: number, time offset
    # (ms), DT, bus, ID, Rx/Tx, reserved, DLC, data bytes (that they are at most 8, of
    # two digits each, is checked on the columns: a flat class matches ~3 x faster)
    fast_line = re.compile(rb"^[ \t]*\d+[ \t]+(\d+\.\d+)[ \t]+DT[ \t]+(\d{1,5})[ \t]+"
                           rb"([0-9A-Fa-f]{1,8})[ \t]+[RT]x[ \t]+[!-~]+[ \t]+([0-8])"
                           rb"((?:[ \t][ \t0-9A-Fa-f]*)?)\r?\n", re.MULTILINE)
    run_lines = re.compile(b"(?:" + fast_line.pattern[1:] + b")*")
    V2_COLUMNS = {c: i for i, c in enumerate("N,O,T,B,I,d,R,L,D".split(","))}
    # 1.x, python-can's split of the whole line: 1.0 (also a file without a version
    # line) "N) time ID DLC data", 1.1 "N) time Rx|Tx ID DLC data", 1.3 "N) time bus Rx|Tx
    # ID reserved DLC data"; the groups: time (ms), bus (empty: channel 1), ID, DLC, data
    _V1_DATA = rb"([0-9A-Fa-f]{1,8})[ \t]+([0-8])((?:[ \t][ \t0-9A-Fa-f]*)?)\r?\n"
    _V1_TIME = rb"^[ \t]*\d+\)[ \t]+(\d+(?:\.\d+)?)[ \t]+"
    fast_lines_v1 = {
        "1.0": re.compile(_V1_TIME + rb"()" + _V1_DATA, re.MULTILINE),
        "1.1": re.compile(_V1_TIME + rb"()[RT]x[ \t]+" + _V1_DATA, re.MULTILINE),
        "1.3": re.compile(_V1_TIME + rb"(\d{1,5})[ \t]+[RT]x[ \t]+([0-9A-Fa-f]{1,8})[ \t]+"
                          rb"[!-~]+[ \t]+([0-8])((?:[ \t][ \t0-9A-Fa-f]*)?)\r?\n",
                          re.MULTILINE),
    }
    run_lines_v1 = {v: re.compile(b"(?:" + pat.pattern[1:] + b")*")
                    for v, pat in fast_lines_v1.items()}

    def _version(self, reader: object) -> str | None:
        """'2.x', '1.0', '1.1', '1.3' or None: the columnar layout of the lines python-can
        reads this file with (None: every line through python-can)."""
        version = getattr(reader, "file_version", None)
        ncols = getattr(reader, "_num_columns", None)
        if version in (TRCFileVersion.V2_0, TRCFileVersion.V2_1):
            if getattr(reader, "columns", None) == self.V2_COLUMNS and ncols == 8:
                return "2.x"
        elif ncols == -1:  # no $COLUMNS line: the whole line split
            return {TRCFileVersion.UNKNOWN: "1.0", TRCFileVersion.V1_0: "1.0",
                    TRCFileVersion.V1_1: "1.1", TRCFileVersion.V1_3: "1.3"}.get(version)
        return None

    def _patterns(self, reader: object) -> tuple[re.Pattern[bytes], re.Pattern[bytes]] | None:
        version = self._version(reader)
        if version == "2.x":
            return self.fast_line, self.run_lines
        if version is not None:
            return self.fast_lines_v1[version], self.run_lines_v1[version]
        return None

    def _fast_fields(self, rows: list, reader: object) -> tuple | None:
        version = self._version(reader)
        start = getattr(reader, "_start_time", None)
        if version is None or not isinstance(start, float | int):
            return None
        t, ch, cid, dlc, data = zip(*rows, strict=True)
        dlcv = np.array(dlc, dtype="S1").astype(np.uint8)
        raw, count, ok = _hex_tokens(data)
        ok = ok & (count <= 8)
        ts = np.array(t, dtype="S").astype(np.float64) / 1000
        if version == "2.x":
            # python-can: time float(O) / 1000 + the start time, ID int(hex), extended
            # if the ID has more than 4 digits, channel int(B), DLC int(L), data
            # fromhex(D) if DLC > 0 (all of its bytes: not cut to the DLC; DLC > 0 and
            # no data is an IndexError, a line python-can drops: left to it)
            ts = ts + start
            ok = ok & ~((dlcv > 0) & (count == 0))
            length = np.where(dlcv > 0, count, 0).astype(np.uint8)
        else:
            # python-can: time float / 1000 (1.1, 1.3: + the start time), ID int(hex)
            # (1.0: FFFFFFFF is a bus information line, not a frame: left to it), channel
            # 1 (1.3: int(bus)), DLC int, the first DLC data tokens (fewer: an IndexError,
            # the line dropped: left to it)
            if version != "1.0":
                ts = ts + start
            ok = ok & (count >= dlcv)
            if version == "1.0":
                ok = ok & (np.array(cid, dtype="S") != b"FFFFFFFF")
            length = dlcv.copy()
        if version in ("2.x", "1.3"):
            channel = np.array(ch, dtype="S").astype(np.int64)
            channel = np.where(channel < 32768, channel, -1).astype(np.int16)
        else:
            channel = np.ones(len(rows), np.int16)
        cida = np.array(cid, dtype="S")
        aid = _hex_ids(cida).astype(np.uint32)
        ext = np.char.str_len(cida) > 4
        raw = np.where(_BYTE_INDEX[None, :] < length[:, None], raw, 0).astype(np.uint8)
        return (ts, aid, ext, dlcv, length, raw, channel, ok)

    def sniff(self, head: str) -> bool:
        return _first_line(head).startswith(";")
