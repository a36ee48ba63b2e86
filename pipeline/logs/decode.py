"""Vectorised DBC decoding of columnar CAN chunks.

The DBC is parsed by cantools; the *decoding* is done here with numpy because cantools
decodes one frame at a time (``Database.decode_message``), which is far too slow for
long logs. For every message of the DBC a plan is compiled once: for every signal the
byte it starts in, its shift and mask in a 64-bit word read little- or big-endian from
the payload matrix, its signedness, float-ness and cantools' conversion (identity,
integer-linear or linear). A chunk's frames are grouped by ID (one stable argsort) and
each message's frames are decoded with a handful of array operations per signal.

The values are *equal* to ``db.decode_message(frame_id, data, decode_choices=False)``,
frame for frame and bit for bit: integer conversions stay integers (int64 / uint64),
linear conversions compute ``raw * scale + offset`` in float64 exactly as cantools does
in Python floats. Value tables (choices) are not applied; they are available from
:meth:`Decoder.choices`. Multiplexed messages fall back to cantools frame by frame.

Frames cantools would refuse are not decoded and are counted: IDs the DBC does not
describe (``DecodeStats.unknown_ids``), frames shorter than the message
(``short_frames``), remote frames.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools
import numpy as np
from cantools.database import conversion as _conv

from scorpio.errors import ConfigError
from scorpio.pipeline.logs.readers.base import CanChunk

_U64 = np.uint64


def load_dbc(path: str | Path) -> cantools.database.can.Database:
    """Load a DBC with cantools; any problem is a one-line :class:`ConfigError`.

    DBCs in the wild often break cantools' strict checks (overlapping or out-of-range
    signals, messages defined twice under two IDs), so the database is loaded with
    ``strict=False``; duplicate names keep both messages (lookup is by frame ID).
    """
    import logging

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: DBC file not found")
    log = logging.getLogger("cantools")
    level = log.level
    log.setLevel(logging.ERROR)  # "Overwriting message ..." for duplicated names
    try:
        db = cantools.database.load_file(str(p), database_format="dbc", strict=False)
    except Exception as exc:  # noqa: BLE001 - cantools raises ParseError, UnsupportedDatabase..
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{p}: not a readable DBC ({first[:160]})") from None
    finally:
        log.setLevel(level)
    if not isinstance(db, cantools.database.can.Database):
        raise ConfigError(f"{p}: not a CAN database")
    return db


@dataclass
class _SignalPlan:
    name: str
    byte: int          # first byte of the 8-byte window
    order: str         # "<" little endian (Intel), ">" big endian (Motorola)
    shift: int         # right shift of the window word
    length: int
    extra: int         # 9-byte span: bits taken from the 9th byte (0 otherwise)
    signed: bool
    is_float: bool
    kind: str          # "identity", "int", "linear"
    scale: Any
    offset: Any

    @property
    def mask(self) -> np.uint64:
        return _U64((1 << self.length) - 1)


def _conversion_of(sig: Any) -> tuple[str, Any, Any]:
    conv = sig.conversion
    if isinstance(conv, _conv.NamedSignalConversion):
        conv = conv._conversion  # what decode_choices=False applies
    if isinstance(conv, _conv.IdentityConversion):
        return "identity", 1, 0
    if isinstance(conv, _conv.LinearIntegerConversion):
        return "int", int(conv.scale), int(conv.offset)
    return "linear", conv.scale, conv.offset


def _plan_signal(sig: Any) -> _SignalPlan:
    length = int(sig.length)
    kind, scale, offset = _conversion_of(sig)
    if sig.byte_order == "little_endian":
        s = int(sig.start)  # LSB bit index, Intel numbering
        b0 = s // 8
        shift = s - 8 * b0
        span_end = s + length - 1
        extra = max(0, span_end - (8 * b0 + 63))
        return _SignalPlan(sig.name, b0, "<", shift, length, extra, bool(sig.is_signed),
                           bool(sig.is_float), kind, scale, offset)
    s = int(sig.start)  # MSB, DBC sawtooth numbering
    msb = 8 * (s // 8) + (7 - s % 8)  # network bit number of the MSB
    lsb = msb + length - 1
    b0 = msb // 8
    rel = lsb - 8 * b0  # 0..71
    if rel <= 63:
        shift, extra = 63 - rel, 0
    else:
        shift, extra = 71 - rel, rel - 63  # shift within the 9th byte
    return _SignalPlan(sig.name, b0, ">", shift, length, extra, bool(sig.is_signed),
                       bool(sig.is_float), kind, scale, offset)


class _Words:
    """Cache of 64-bit windows of a payload matrix, by start byte and byte order."""

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.n = data.shape[0]
        self.cache: dict[tuple[int, str], np.ndarray] = {}
        self.padded: np.ndarray | None = None

    def _window(self, b0: int) -> np.ndarray:
        d = self.data
        if b0 == 0 and d.shape[1] == 8 and d.flags.c_contiguous:
            return d
        if self.padded is None:
            self.padded = np.zeros((self.n, d.shape[1] + 16), np.uint8)
            self.padded[:, : d.shape[1]] = d
        return np.ascontiguousarray(self.padded[:, b0:b0 + 8])

    def word(self, b0: int, order: str) -> np.ndarray:
        key = (b0, order)
        w = self.cache.get(key)
        if w is None:
            win = self._window(b0)
            w = win.view(order + "u8").reshape(self.n)
            if order == ">":
                w = w.astype(_U64)  # native byte order for fast arithmetic
            self.cache[key] = w
        return w

    def byte(self, b: int) -> np.ndarray:
        if b < self.data.shape[1]:
            return self.data[:, b].astype(_U64)
        return np.zeros(self.n, _U64)


def _extract(plan: _SignalPlan, words: _Words) -> np.ndarray:
    w = words.word(plan.byte, plan.order)
    if plan.order == "<":
        raw = w >> _U64(plan.shift) if plan.shift else w
        if plan.extra:
            raw = raw | (words.byte(plan.byte + 8) << _U64(64 - plan.shift))
    else:
        if plan.extra:
            nine = words.byte(plan.byte + 8)
            raw = (w << _U64(8 - plan.shift)) | (nine >> _U64(plan.shift))
        else:
            raw = w >> _U64(plan.shift) if plan.shift else w
    if plan.length < 64:
        raw = raw & plan.mask
    return raw


def _convert(plan: _SignalPlan, raw: np.ndarray) -> np.ndarray:
    n = plan.length
    if plan.is_float:
        if n == 32:
            value = raw.astype(np.uint32).view(np.float32).astype(np.float64)
        elif n == 64:
            value = raw.view(np.float64)
        else:  # pragma: no cover - cantools only allows 16/32/64-bit floats
            value = raw.astype(np.uint16).view(np.float16).astype(np.float64)
    elif plan.signed:
        if n == 64:
            value = raw.view(np.int64)
        else:
            half = 1 << (n - 1)
            value = (raw ^ _U64(half)).astype(np.int64) - np.int64(half)
    else:
        value = raw if n == 64 else raw.astype(np.int64)
    if plan.kind == "identity":
        return value.copy() if value is raw else value
    if plan.kind == "int" and not plan.is_float:
        if value.dtype == np.uint64:
            return value * _U64(plan.scale) + _U64(plan.offset) \
                if plan.scale >= 0 and plan.offset >= 0 else \
                value.astype(np.int64) * np.int64(plan.scale) + np.int64(plan.offset)
        return value * np.int64(plan.scale) + np.int64(plan.offset)
    return value.astype(np.float64) * float(plan.scale) + float(plan.offset)


EXTENDED_FLAG = 0x80000000


def message_key(frame_id: int, extended: bool) -> int:
    """The key of a message, as cantools and DBC files write it: bit 31 set if extended.

    cantools looks a frame up by this key, so a standard and an extended frame with the
    same number are different messages; identifiers above 0x7FF are always extended.
    """
    return int(frame_id) | (EXTENDED_FLAG if extended or frame_id > 0x7FF else 0)


def key_label(key: int) -> str:
    """``0x1A`` for a standard ID, ``0x18FF0001x`` for an extended one."""
    fid = key & 0x1FFFFFFF
    return f"0x{fid:X}x" if key & EXTENDED_FLAG else f"0x{fid:X}"


class MessageDecoder:
    """The compiled decoding plan of one DBC message."""

    def __init__(self, message: Any, db: Any) -> None:
        self.message = message
        self.db = db
        self.name: str = message.name
        self.frame_id: int = int(message.frame_id)
        self.key: int = message_key(self.frame_id, bool(message.is_extended_frame))
        self.length: int = int(message.length)
        self.multiplexed: bool = bool(message.is_multiplexed())
        self.signal_names: list[str] = [s.name for s in message.signals]
        self.plans = [] if self.multiplexed else [_plan_signal(s) for s in message.signals]

    def decode(self, data: np.ndarray) -> dict[str, np.ndarray]:
        """Decode frames (rows of ``data``, at least ``length`` bytes each) into columns."""
        if self.multiplexed:
            return self._decode_cantools(data)
        words = _Words(data)
        return {p.name: _convert(p, _extract(p, words)) for p in self.plans}

    def _decode_cantools(self, data: np.ndarray) -> dict[str, np.ndarray]:
        # Multiplexed messages: which signals exist depends on each frame's selector,
        # so they are decoded by cantools frame by frame (the issue allows it).
        rows = [self.message.decode(bytes(row[: self.length]), decode_choices=False)
                for row in data]
        cols: dict[str, np.ndarray] = {}
        for name in self.signal_names:
            vals = [r.get(name) for r in rows]
            # always float64 (NaN where a frame's selector does not carry the signal),
            # so that the column type does not change from chunk to chunk
            cols[name] = np.array([np.nan if v is None else float(v) for v in vals])
        return cols


@dataclass
class DecodedBlock:
    """The decoded frames of one message in one chunk."""

    name: str
    frame_id: int   # the message key: bit 31 set for an extended ID (see message_key)
    timestamps_ns: np.ndarray
    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.timestamps_ns.shape[0])


@dataclass
class DecodeStats:
    """Counts over everything decoded so far."""

    frames: int = 0
    # all keyed by message key (frame ID, bit 31 set if extended; see message_key)
    decoded: Counter = field(default_factory=Counter)
    unknown_ids: Counter = field(default_factory=Counter)
    short_frames: Counter = field(default_factory=Counter)
    remote_frames: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (IDs as hex strings)."""
        def hexed(c: Counter) -> dict[str, int]:
            return {key_label(k): int(v) for k, v in sorted(c.items())}

        return {"frames": self.frames, "decoded": hexed(self.decoded),
                "unknown_ids": hexed(self.unknown_ids),
                "short_frames": hexed(self.short_frames),
                "remote_frames": self.remote_frames}


class Decoder:
    """Decode :class:`CanChunk` blocks with a DBC.

    Parameters
    ----------
    dbc : path or cantools Database
        The DBC.
    only : iterable of str or int, optional
        Decode only these messages (names or frame IDs); frames of the DBC's other
        messages are skipped (not counted as unknown).
    """

    def __init__(self, dbc: str | Path | Any, only: Iterable[str | int] | None = None) -> None:
        self.db = load_dbc(dbc) if isinstance(dbc, (str, Path)) else dbc
        self.by_id: dict[int, MessageDecoder] = {}
        for m in self.db.messages:
            dec = MessageDecoder(m, self.db)
            self.by_id[dec.key] = dec
        self.known_ids = set(self.by_id)
        if only is not None:
            wanted = set(only)
            self.by_id = {k: v for k, v in self.by_id.items()
                          if k in wanted or v.frame_id in wanted or v.name in wanted}
        self.stats = DecodeStats()
        names = Counter(m.name for m in self.by_id.values())
        self._dup = {n for n, c in names.items() if c > 1}

    def label(self, frame_id: int) -> str:
        """A unique label of a message key: its name, with the ID when the name is reused."""
        m = self.by_id[frame_id]
        return f"{m.name}_{key_label(frame_id)}" if m.name in self._dup else m.name

    def choices(self, message: str | int, signal: str) -> dict[int, str]:
        """The value table of a signal (raw value -> label), empty if it has none."""
        m = (self.by_id[message].message if isinstance(message, int)  # a message key
             else self.db.get_message_by_name(message))
        sig = m.get_signal_by_name(signal)
        return {int(k): str(v) for k, v in (sig.choices or {}).items()}

    def decode_chunk(self, chunk: CanChunk) -> dict[int, DecodedBlock]:
        """Decode one chunk; returns decoded blocks by frame ID (frames in time order)."""
        n = len(chunk)
        self.stats.frames += n
        out: dict[int, DecodedBlock] = {}
        if n == 0:
            return out
        ids = chunk.arbitration_id.astype(np.uint32)
        flag = chunk.is_extended | (ids > 0x7FF)
        if flag.any():
            ids = ids | np.where(flag, np.uint32(EXTENDED_FLAG), np.uint32(0))
        order = np.argsort(ids, kind="stable")
        sorted_ids = ids[order]
        starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
        ends = np.r_[starts[1:], n]
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            fid = int(sorted_ids[a])
            idx = order[a:b]
            dec = self.by_id.get(fid)
            if dec is None:
                if fid not in self.known_ids:
                    self.stats.unknown_ids[fid] += b - a
                continue
            remote = chunk.is_remote[idx]
            ok = (chunk.length[idx] >= dec.length) & ~remote
            if not ok.all():
                self.stats.remote_frames += int(remote.sum())
                short = int((~ok).sum()) - int(remote.sum())
                if short:
                    self.stats.short_frames[fid] += short
                idx = idx[ok]
                if idx.size == 0:
                    continue
            data = chunk.data[idx]
            out[fid] = DecodedBlock(dec.name, fid, chunk.timestamps_ns[idx], dec.decode(data))
            self.stats.decoded[fid] += int(idx.size)
        return out

    def decode_chunks(self, chunks: Iterable[CanChunk]) -> Iterator[dict[int, DecodedBlock]]:
        """Decode a stream of chunks."""
        for chunk in chunks:
            yield self.decode_chunk(chunk)


def decode_all(chunks: Iterable[CanChunk], dbc: str | Path | Any,
               only: Iterable[str | int] | None = None
               ) -> tuple[dict[int, DecodedBlock], DecodeStats, Decoder]:
    """Decode every chunk and concatenate per message (for small logs and tests)."""
    dec = Decoder(dbc, only=only)
    parts: dict[int, list[DecodedBlock]] = {}
    for blocks in dec.decode_chunks(chunks):
        for fid, blk in blocks.items():
            parts.setdefault(fid, []).append(blk)
    merged = {}
    for fid, blks in parts.items():
        merged[fid] = DecodedBlock(
            blks[0].name, fid, np.concatenate([b.timestamps_ns for b in blks]),
            {k: np.concatenate([b.columns[k] for b in blks]) for k in blks[0].columns})
    return merged, dec.stats, dec


#: Below this fraction of decoded frames, ``scorpio decode`` warns (and fails with
#: ``--strict``): a DBC that fits the bus decodes nearly every frame.
LOW_DECODE_FRACTION = 0.5


def diagnose(stats: DecodeStats, db: Any | None = None,
             threshold: float = LOW_DECODE_FRACTION) -> str | None:
    """Why few frames decoded, in one sentence, or None when enough did.

    The likely cause is named from the counts: no frame of any DBC message (wrong DBC:
    the log's most frequent IDs are listed), frames shorter than their message (an ID
    collision: another device sends the same ID with fewer bytes, or the DBC's length
    is wrong), or most of the bus unknown to the DBC.
    """
    total = stats.frames - stats.remote_frames
    decoded = sum(stats.decoded.values())
    if total <= 0 or decoded >= threshold * total:
        return None
    short = sum(stats.short_frames.values())
    unknown = sum(stats.unknown_ids.values())
    top = ", ".join(key_label(k) for k, _ in stats.unknown_ids.most_common(5))
    head = (f"only {decoded} of {total} frames decoded ({100 * decoded / total:.1f} %)"
            if decoded else f"no frame of {total} decoded")
    if short >= unknown and short:
        key, n = stats.short_frames.most_common(1)[0]
        length = ""
        if db is not None:
            for m in db.messages:
                if message_key(m.frame_id, m.is_extended_frame) == key:
                    length = f" of {m.name} ({m.length} bytes in the DBC)"
        return (f"{head}: {short} frames shorter than their message, most of them ID "
                f"{key_label(key)}{length} ({n} frames): an ID collision (another "
                "device sends this ID) or a DBC written for another version of the bus")
    if not decoded:
        return (f"{head}: none of the log's {len(stats.unknown_ids)} IDs is in the DBC "
                f"(most frequent: {top}): wrong DBC? (list the IDs with scorpio info LOG)")
    return (f"{head}: {unknown} frames of {len(stats.unknown_ids)} IDs are not in the DBC "
            f"(most frequent: {top}): a DBC for part of the bus, or the wrong DBC")
