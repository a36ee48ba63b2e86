"""ASAM MDF 4 bus logging (``.mf4``) read through asammdf, columnar.

python-can's :class:`can.io.mf4.MF4Reader` reads the ``CAN_DataFrame`` channel group
with asammdf in blocks and then builds one ``can.Message`` per frame. This reader asks
asammdf for the same blocks (``MDF.get(..., record_offset, record_count)``) and keeps
them as numpy arrays, so memory is bounded by ``chunk_frames`` and no per-frame Python
object is made. Timestamps are computed in integer ns (start time in µs from the MDF
header + the relative time rounded to ns), which keeps the resolution a float epoch
timestamp would lose.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import gc
import io
import logging
import mmap
import struct
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from scorpio.pipeline.logs.readers.base import DEFAULT_CHUNK_FRAMES, CanChunk, LogReader

_EPOCH = _dt.datetime(1970, 1, 1, tzinfo=_dt.timezone.utc)
#: |time stamp| (s, relative to the header's start time) above which a frame's time is
#: damage: 31 years, far beyond any recording, well inside int64 nanoseconds
_MAX_RELATIVE_S = 1e9


class Mf4Reader(LogReader):
    """MDF 4 CAN bus logging (``CAN_DataFrame`` channel groups), through asammdf."""

    format = "mf4"
    expected = "an ASAM MDF 4 file with CAN bus logging (CAN_DataFrame groups)"

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        super().__init__(path, chunk_frames)
        self._check_magic((b"MDF     ", b"UnFinMF "), "'MDF' identification block")

    def _chunks(self) -> Iterator[CanChunk]:
        from asammdf import MDF

        log = logging.getLogger("asammdf")
        level = log.level
        log.setLevel(logging.CRITICAL)  # asammdf logs damaged blocks; we report them
        try:
            try:
                # the bus-logging scan asammdf does on open (IDs per group, for its own
                # decoding) is not needed here
                # asammdf prints the traceback of a failed finalisation of an unfinalised
                # file to stdout before it raises (MDF4._finalize): not the user's to see
                with contextlib.redirect_stdout(io.StringIO()):
                    mdf = MDF(str(self.path), process_bus_logging=False)
            except Exception as exc:  # asammdf raises many kinds on a damaged file
                self.report.mark_partial(
                    f"byte 0: asammdf cannot open the file ({type(exc).__name__}: "
                    f"{str(exc)[:100]})")
                mdf = None
            if mdf is None:  # out of the except block: the traceback is released by now
                _collect_half_open_mdf()
                return
            try:
                yield from self._read(mdf)
            finally:
                mdf.close()
        finally:
            log.setLevel(level)

    def _read(self, mdf: object) -> Iterator[CanChunk]:
        start = mdf.header.start_time
        if start.tzinfo is None:
            start = start.replace(tzinfo=_dt.timezone.utc)
        start_ns = (start - _EPOCH) // _dt.timedelta(microseconds=1) * 1000
        groups = []
        for gi, group in enumerate(mdf.groups):
            names = {str(c.name) for c in group.channels}
            damage = (_channel_outside_record(group)
                      if any(n.startswith("CAN_") for n in names) else None)
            if damage is None and {"CAN_DataFrame.ID", "CAN_DataFrame.DataBytes"} <= names:
                groups.append((gi, int(group.channel_group.cycles_nr)))
            elif damage is not None or any(n.startswith("CAN_DataFrame") for n in names):
                # a bus-logging group with a channel outside its record, or a data-frame
                # group whose ID or payload channel cannot be found (damaged channel
                # blocks): its frames are lost, which must be said
                damage = damage or "CAN_DataFrame group without its ID or DataBytes channel"
                cycles = int(group.channel_group.cycles_nr)
                self.report.mark_partial(f"group {gi}: {damage} (damaged channel blocks)")
                if cycles:
                    self.report.drop("frames of a damaged channel group", cycles)
            elif "CAN_RemoteFrame.ID" in names or "CAN_ErrorFrame" in names:
                kind = "remote frame" if "CAN_RemoteFrame.ID" in names else "error frame"
                cycles = int(group.channel_group.cycles_nr)
                if cycles:
                    self.report.dropped_reasons[kind] = (
                        self.report.dropped_reasons.get(kind, 0) + cycles)
        valid = _unfinalised_records(self.path, mdf, self.report)
        if valid is not None:
            # no frame past the last valid record (asammdf counted to the end of file)
            extra = sum(max(0, c - valid.get(gi, c)) for gi, c in groups)
            if extra:
                self.report.mark_partial(
                    f"{extra} record(s) asammdf counted lie past the last valid record")
                self.report.drop("records past the last valid record", extra)
            groups = [(gi, min(cycles, valid.get(gi, cycles))) for gi, cycles in groups]
        if not groups:
            if not any("CAN_" in str(c.name) for g in mdf.groups for c in g.channels):
                raise self.not_a_log("no CAN bus logging channel group")
            return  # a bus log with no data frames (error / remote frames only)
        step = self.chunk_frames
        total = max(1, sum(c for _, c in groups))
        done = [0]
        self._position = lambda: self.report.file_size * done[0] // total
        for gi, cycles in groups:
            for offset in range(0, cycles, step):
                done[0] += min(step, cycles - offset)
                try:
                    sig = mdf.get("CAN_DataFrame", gi, record_offset=offset,
                                  record_count=min(step, cycles - offset), raw=False)
                except Exception as exc:
                    self.report.mark_partial(
                        f"group {gi}, record {offset}: asammdf cannot read "
                        f"({type(exc).__name__}: {str(exc)[:100]})")
                    self.report.drop("unreadable records", cycles - offset)
                    return
                got = len(sig.timestamps)
                samples, t = sig.samples, np.asarray(sig.timestamps, np.float64)
                bad = ~(np.abs(t) < _MAX_RELATIVE_S)  # NaN too
                if bad.any():
                    # a damaged time channel or data block: such a frame has no place in
                    # time (and its ns would overflow), so it is dropped and said
                    first = int(np.argmax(bad))
                    self.report.mark_partial(
                        f"group {gi}, record {offset + first}: {int(bad.sum())} time "
                        f"stamp(s) not finite or beyond {_MAX_RELATIVE_S:.0e} s "
                        "(damaged data)")
                    self.report.drop("frames without a valid time stamp", int(bad.sum()))
                    samples, t = samples[~bad], t[~bad]
                yield self._to_chunk(samples, t, start_ns)
                if got < min(step, cycles - offset):
                    self.report.mark_partial(
                        f"group {gi}, record {offset + got}: the data block ends early "
                        f"({cycles} records declared)")
                    self.report.drop("records missing from the data block",
                                     cycles - offset - got)
                    return
        self.report.bytes_read = self.report.file_size
        second = _second_file_at(self.path)
        if second is not None:
            self.report.mark_partial(
                f"byte {second}: a second MDF file starts there (files concatenated); "
                "it is not read")

    @staticmethod
    def _to_chunk(s: np.ndarray, t: np.ndarray, start_ns: int) -> CanChunk:
        names = s.dtype.names
        ids = np.asarray(s["CAN_DataFrame.ID"], dtype=np.uint64)
        ext = (np.asarray(s["CAN_DataFrame.IDE"], bool) if "CAN_DataFrame.IDE" in names
               else (ids & 0x80000000) != 0)
        raw = np.asarray(s["CAN_DataFrame.DataBytes"], dtype=np.uint8)
        if raw.ndim == 1:
            raw = raw.reshape(len(ids), -1)
        n = len(ids)
        if "CAN_DataFrame.DataLength" in names:
            length = np.asarray(s["CAN_DataFrame.DataLength"], np.uint8)
        else:
            length = np.full(n, raw.shape[1], np.uint8)
        length = np.minimum(length, raw.shape[1]).astype(np.uint8)
        width = 8 if raw.shape[1] <= 8 and int(length.max(initial=0)) <= 8 else 64
        if raw.shape[1] == width:
            data = np.ascontiguousarray(raw)
            if data is raw:
                data = raw.copy()
        else:
            data = np.zeros((n, width), np.uint8)
            w = min(width, raw.shape[1])
            data[:, :w] = raw[:, :w]
        if int(length.min(initial=width)) < width:
            # zero the bytes beyond each frame's length (loggers may leave garbage there)
            data *= np.arange(width, dtype=np.uint8)[None, :] < length[:, None]
        dlc = (np.asarray(s["CAN_DataFrame.DLC"], np.uint8) if "CAN_DataFrame.DLC" in names
               else length.copy())
        channel = (np.asarray(s["CAN_DataFrame.BusChannel"], np.int16)
                   if "CAN_DataFrame.BusChannel" in names else np.full(n, -1, np.int16))
        ts = start_ns + np.round(t * 1e9).astype(np.int64)
        return CanChunk(ts, (ids & 0x1FFFFFFF).astype(np.uint32), ext, dlc, length, data,
                        channel, np.zeros(n, bool))


#: ``id_unfin_flags`` bit: the length of the last DT block is not valid (the logger
#: was still writing; its data run to the end of the file)
_UNFIN_LAST_DT_LENGTH = 1 << 2
_RECORD_ID = {1: "<B", 2: "<H", 4: "<I", 8: "<Q"}


def _unfinalised_records(path: Path, mdf: object, report: object) -> dict[int, int] | None:
    """Valid records per CAN_DataFrame group of an unfinalised file, by a walk of its data.

    An unfinalised MDF 4 (``UnFinMF``, as a CANedge logger leaves every file) has no valid
    cycle counters nor length of its last DT block: asammdf takes the data to run to the
    end of the file, so a file cut short or with bytes appended would decode without a
    word (a cut record ignored, garbage read as frames). The records of the data group are
    walked here (record id, then the fixed record or a VLSD length and bytes), as the
    MDF 4 standard lays them out; the walk must end exactly at the end of the file. A cut
    record, an unknown record id (appended garbage) or a frame without its VLSD payload
    makes the read partial, and no frame beyond the last valid record is read. Returns
    ``{group index: valid records}``, or None when the file is finalised (asammdf's counts
    then come from the file and are checked against the data by the reader).
    """
    with open(path, "rb") as fh:
        head = fh.read(64)
        if len(head) < 64 or not head.startswith(b"UnFinMF"):
            return None
        (flags,) = struct.unpack_from("<H", head, 60)
        if not flags & _UNFIN_LAST_DT_LENGTH:
            return None
        size = report.file_size
        try:
            raw = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (ValueError, OSError):
            return None
    valid: dict[int, int] = {}
    try:
        by_block: dict[int, list[int]] = {}
        for gi, group in enumerate(mdf.groups):
            addr = int(group.data_group.data_block_addr or 0)
            if addr:
                by_block.setdefault(addr, []).append(gi)
        for addr, members in by_block.items():
            if raw[addr:addr + 4] != b"##DT":
                continue  # a list of blocks: the last one's length is asammdf's to fix
            rid_len = int(mdf.groups[members[0]].data_group.record_id_len)
            fmt = _RECORD_ID.get(rid_len)
            if fmt is None:
                continue
            fixed: dict[int, tuple[int, int]] = {}
            vlsd: dict[int, int] = {}
            for gi in members:
                cg = mdf.groups[gi].channel_group
                if int(cg.flags) & 1:  # a VLSD channel group: length + bytes
                    vlsd[int(cg.record_id)] = gi
                else:
                    fixed[int(cg.record_id)] = (
                        gi, int(cg.samples_byte_nr) + int(cg.invalidation_bytes_nr))
            counts: dict[int, int] = {}
            pos, end, damage = addr + 24, size, None
            while pos < end:
                if pos + rid_len > end:
                    damage = f"byte {pos}: the file ends inside a record id (cut short)"
                    break
                (rid,) = struct.unpack_from(fmt, raw, pos)
                if rid in fixed:
                    n = rid_len + fixed[rid][1]
                    gi = fixed[rid][0]
                elif rid in vlsd and pos + rid_len + 4 <= end:
                    n = rid_len + 4 + struct.unpack_from("<I", raw, pos + rid_len)[0]
                    gi = vlsd[rid]
                elif rid in vlsd:
                    damage = f"byte {pos}: the file ends inside a record (cut short)"
                    break
                else:
                    damage = (f"byte {pos}: record id {rid} belongs to no channel group "
                              f"(bytes after the data: {end - pos})")
                    break
                if pos + n > end:
                    damage = f"byte {pos}: the file ends inside a record (cut short)"
                    break
                counts[gi] = counts.get(gi, 0) + 1
                pos += n
            for gi, _ in fixed.values():
                valid[gi] = counts.get(gi, 0)
            if vlsd and damage is None:
                # the CANedge layout: each frame's payload is a VLSD record right after
                # its frame record; a frame left without it was cut
                frames = sum(counts.get(gi, 0) for gi, _ in fixed.values())
                payloads = sum(counts.get(gi, 0) for gi in vlsd.values())
                if payloads < frames and frames - payloads <= len(fixed):
                    damage = f"byte {pos}: the last frame has no payload record (cut short)"
            if vlsd:
                payloads = sum(counts.get(gi, 0) for gi in vlsd.values())
                for gi, _ in fixed.values():
                    valid[gi] = min(valid[gi], payloads)
            if damage is not None:
                report.mark_partial(f"unfinalised MF4: {damage}")
    finally:
        raw.close()
    return valid


def _second_file_at(path: Path) -> int | None:
    """Where a second MDF identification block starts in ``path`` (a concatenation; a
    finalised file's blocks never reach it, so it would be ignored silently), or None."""
    with open(path, "rb") as fh:
        try:
            raw = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (ValueError, OSError):
            return None
    try:
        for magic in (b"MDF     4.", b"UnFinMF 4."):
            pos = raw.find(magic, 64)
            while pos != -1 and pos % 8:
                pos = raw.find(magic, pos + 1)
            if pos != -1:
                return pos
        return None
    finally:
        raw.close()


#: MDF 4 channel types with no bytes in the record (virtual master, virtual data)
_VIRTUAL_CHANNEL_TYPES = (3, 6)


def _channel_outside_record(group: object) -> str | None:
    """Say which channel of ``group`` claims bytes beyond the group's record, if one does.

    asammdf copies a channel's bytes out of each record in C without checking them
    against the record size, so a damaged channel block whose byte offset points past
    the record (one flipped bit of ``CAN_DataFrame.ID``'s offset, in the fuzz tests)
    crashed the process with a segmentation fault instead of raising.
    """
    cg = group.channel_group
    record = int(cg.samples_byte_nr) + int(cg.invalidation_bytes_nr)
    for c in group.channels:
        if int(c.channel_type) in _VIRTUAL_CHANNEL_TYPES:
            continue
        end = int(c.byte_offset) + (int(c.bit_offset) + int(c.bit_count) + 7) // 8
        if end > record:
            return (f"channel {str(c.name)!r} lies outside its {record}-byte record "
                    f"(bytes {int(c.byte_offset)} to {end})")
    return None


def _collect_half_open_mdf() -> None:
    """Collect the object a failed ``MDF(...)`` left behind, without its noise.

    When asammdf's constructor raises on a damaged file, the half-built ``MDF4`` object
    sits in a reference cycle with the traceback; its ``__del__`` then fails on an
    attribute the constructor never set, and Python printed that AttributeError with a
    traceback to the user's terminal when it collected the object (at exit). It is
    collected here, with that one error (``MDF4.__del__``, AttributeError) ignored.
    """
    default = sys.unraisablehook

    def hook(unraisable: object) -> None:
        if not (getattr(unraisable.object, "__qualname__", "") == "MDF4.__del__"
                and issubclass(unraisable.exc_type, AttributeError)):
            default(unraisable)

    sys.unraisablehook = hook
    try:
        gc.collect()
    finally:
        sys.unraisablehook = default
