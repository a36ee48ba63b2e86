"""ASAM MDF 4 bus logging (``.mf4``) read through asammdf, columnar.

python-can's :class:`can.io.mf4.MF4Reader` reads the ``CAN_DataFrame`` channel group
with asammdf in blocks and then builds one ``can.Message`` per frame. This reader asks
asammdf for the same blocks (``MDF.get(..., record_offset, record_count)``) and keeps
them as numpy arrays, so memory is bounded by ``chunk_frames`` and no per-frame Python
object is made. Timestamps are computed in integer ns (start time in µs from the MDF
header + the relative time rounded to ns), which keeps the resolution a float epoch
timestamp would lose. Several data-frame groups (a CANedge logger's newer layout: one
per bus and direction) are merged in python-can's order. MDF 4 has no checksums: damage
is seen only in the block structure, the record walk of an unfinalised file and fields
no CAN frame has (docs/logs_reading.md, "MF4 damage").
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

from scorpio.pipeline.logs.readers.base import (
    BACKWARD_LIMIT_NS,
    DEFAULT_CHUNK_FRAMES,
    CanChunk,
    LogReader,
)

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
        self._stopped = False
        self._extra_mdf: object | None = None  # asammdf on the part before a damage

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
            except Exception as exc:  # noqa: BLE001 - asammdf raises many kinds on damage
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
                if self._extra_mdf is not None:
                    self._extra_mdf.close()
        finally:
            log.setLevel(level)

    def _read(self, mdf: object) -> Iterator[CanChunk]:
        start = mdf.header.start_time
        if start.tzinfo is None:
            start = start.replace(tzinfo=_dt.timezone.utc)
        start_ns = (start - _EPOCH) // _dt.timedelta(microseconds=1) * 1000
        damage = _block_damage(self.path, self.report.file_size)
        if damage is not None:
            self.report.mark_partial(damage)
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
        valid, cut_at = _unfinalised_records(self.path, mdf, self.report)
        if cut_at is not None:
            mdf = self._reopen_before(cut_at, mdf)
            if mdf is None:
                return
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
        groups = [(gi, cycles) for gi, cycles in groups if cycles > 0]
        total = max(1, sum(c for _, c in groups))
        done = [0]
        self._position = lambda: self.report.file_size * done[0] // total
        # python-can's MF4Reader orders the frames of all groups (one per bus and
        # direction in the CANedge multi-bus layout) by heapq.merge on the float time
        # stamp `relative + header start`; the same key keeps the same order, ties
        # included (the lower group first)
        key0 = float(mdf.header.start_time.timestamp())
        streams = [self._group_chunks(mdf, gi, cycles, start_ns, key0, done)
                   for gi, cycles in groups]
        if len(streams) == 1:
            for chunk, _ in streams[0]:
                yield chunk
        else:
            yield from _merge(streams, self.chunk_frames)
        if self._stopped:
            return  # a group's data ended early: the file's end was not reached
        self.report.bytes_read = self.report.file_size
        second = _second_file_at(self.path)
        if second is not None:
            self.report.mark_partial(
                f"byte {second}: a second MDF file starts there (files concatenated); "
                "it is not read")

    def _reopen_before(self, cut_at: int, mdf: object) -> object | None:
        """asammdf on the file's first ``cut_at`` bytes (in memory: a damaged file
        only), closed with the reader; None (said) if it cannot open them."""
        from asammdf import MDF

        with open(self.path, "rb") as fh:
            head = fh.read(cut_at)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                cut = MDF(io.BytesIO(head), process_bus_logging=False)
        except Exception as exc:  # noqa: BLE001 - asammdf raises many kinds on damage
            self.report.mark_partial(f"byte 0: asammdf cannot open the file's first "
                                     f"{cut_at} bytes ({type(exc).__name__})")
            return None
        self._extra_mdf = cut
        return cut

    def _group_chunks(self, mdf: object, gi: int, cycles: int, start_ns: int, key0: float,
                      done: list[int]) -> Iterator[tuple[CanChunk, np.ndarray]]:
        """The frames of group ``gi`` in chunks, each with its merge key (float s)."""
        step = self.chunk_frames
        latest = -np.inf
        for offset in range(0, cycles, step):
            want = min(step, cycles - offset)
            done[0] += want
            try:
                sig = mdf.get("CAN_DataFrame", gi, record_offset=offset,
                              record_count=want, raw=False)
            except Exception as exc:  # noqa: BLE001 - asammdf raises many kinds on damage
                self._stopped = True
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
            wrong = _bad_records(samples) & ~bad
            if wrong.any():
                # fields no CAN frame has: a damaged record, dropped and said
                first = int(np.argmax(wrong))
                self.report.mark_partial(
                    f"group {gi}, record {offset + first}: {int(wrong.sum())} record(s) "
                    "with fields no CAN frame has (DLC, data length, FD flags or ID "
                    "out of range; damaged data)")
                self.report.drop("frames with impossible fields", int(wrong.sum()))
            bad |= wrong
            if bad.any():
                samples, t = samples[~bad], t[~bad]
            if len(t):
                # a logger writes each group in time order; a time stamp going back by
                # more than the text readers' tolerance is a damaged time channel
                run = np.maximum.accumulate(np.concatenate([[latest], t]))
                back = np.flatnonzero(t < run[:-1] - _BACKWARD_LIMIT_S)
                if back.size:
                    self.report.mark_partial(
                        f"group {gi}, record {offset + int(back[0])}: time goes back by "
                        f"{run[back[0]] - t[back[0]]:.6g} s within the channel group "
                        "(damaged time stamp)")
                latest = run[-1]
                yield self._to_chunk(samples, t, start_ns), t + key0
            if got < want:
                self._stopped = True
                self.report.mark_partial(
                    f"group {gi}, record {offset + got}: the data block ends "
                    f"early ({cycles} records declared)")
                self.report.drop("records missing from the data block",
                                 cycles - offset - got)
                return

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


#: a step back in time (s) within one channel group beyond which its time channel is
#: damaged: the text readers' tolerance (``BACKWARD_LIMIT_NS``)
_BACKWARD_LIMIT_S = BACKWARD_LIMIT_NS / 1e9


#: payload bytes of a CAN FD frame by DLC code (ISO 11898-1)
_FD_LENGTH = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], np.float64)


def _bad_records(s: np.ndarray) -> np.ndarray:
    """Records of a ``CAN_DataFrame`` group whose fields no CAN frame can have.

    MDF 4 has no checksum on records, so these are the only record-level checks: a DLC
    above 15, a data length beyond the record's payload field or above 64 bytes, a
    CAN FD frame longer than its DLC code allows, a bit rate switch or error state flag
    on a classic frame, an identifier with bit 29 or 30 set, or a standard frame (IDE 0)
    with an ID above 0x7FF. python-can's own writer and the CANedge loggers never write
    such a record.
    """
    # the fields compared as asammdf gives them (no conversion: it cost a tenth of a read)
    names = s.dtype.names
    bad = np.zeros(len(s), bool)
    if "CAN_DataFrame.DLC" in names:
        bad |= s["CAN_DataFrame.DLC"] > 15
    if "CAN_DataFrame.DataLength" in names:
        raw = s["CAN_DataFrame.DataBytes"]
        width = raw.shape[1] if raw.ndim == 2 else raw.dtype.itemsize
        bad |= s["CAN_DataFrame.DataLength"] > min(width, 64)
    if "CAN_DataFrame.EDL" in names:
        fd = s["CAN_DataFrame.EDL"] != 0
        for flag in ("CAN_DataFrame.BRS", "CAN_DataFrame.ESI"):
            if flag in names:  # bit rate switch, error state: CAN FD frames only
                bad |= ~fd & (s[flag] != 0)
        if fd.any() and "CAN_DataFrame.DLC" in names and "CAN_DataFrame.DataLength" in names:
            # a CAN FD frame holds at most the bytes its DLC code says
            dlc = np.clip(np.asarray(s["CAN_DataFrame.DLC"], np.int64), 0, 15)
            bad |= fd & (s["CAN_DataFrame.DataLength"] > _FD_LENGTH[dlc])
    ids = s["CAN_DataFrame.ID"]
    if ids.dtype.kind != "u":
        ids = np.asarray(ids, np.uint64)
    if ids.dtype.itemsize >= 4:  # narrower IDs (11 bits stored) cannot reach bit 29
        bad |= (ids & 0x60000000) != 0
        ids = ids & 0x1FFFFFFF
    if "CAN_DataFrame.IDE" in names:
        bad |= (s["CAN_DataFrame.IDE"] == 0) & (ids > 0x7FF)
    return bad


def _merge(streams: list[Iterator[tuple[CanChunk, np.ndarray]]], chunk_frames: int
           ) -> Iterator[CanChunk]:
    """The frames of several groups' chunk streams in the order of ``heapq.merge``.

    Each stream yields ``(chunk, key)`` in time order (its keys non-decreasing). A frame
    is emitted once no stream can still bring an earlier one: every key below the
    smallest last key of the open streams' buffers; ties go to the lower stream, as in
    ``heapq.merge`` (a stable sort of the buffers concatenated in stream order). Memory
    stays about one chunk per stream. (python-can builds one Message per frame for this;
    here it is done on columns.)
    """
    n = len(streams)
    its = [iter(st) for st in streams]
    bufs: list[CanChunk | None] = [None] * n
    keys: list[np.ndarray] = [np.zeros(0)] * n
    open_ = [True] * n

    def pull(i: int) -> None:
        item = next(its[i], None)
        if item is None:
            open_[i] = False
            return
        chunk, key = item
        bufs[i] = chunk if bufs[i] is None else CanChunk.concat([bufs[i], chunk])
        keys[i] = np.concatenate([keys[i], key])

    while True:
        for i in range(n):
            while open_[i] and not len(keys[i]):
                pull(i)
        live = [i for i in range(n) if open_[i]]
        if not live and not any(len(k) for k in keys):
            return
        # the running maximum makes the cut a prefix even for a stream out of order
        # (then reported as damaged by its reader)
        run = [np.maximum.accumulate(k) if len(k) else k for k in keys]
        limit = min(float(run[i][-1]) for i in live) if live else np.inf
        take = [int(np.searchsorted(r, limit, "left")) if live else len(r) for r in run]
        if not any(take):
            for i in live:  # every pending frame is at the limit: more data decides ties
                if float(run[i][-1]) == limit:
                    pull(i)
            continue
        parts = [bufs[i].take(slice(0, take[i])) for i in range(n) if take[i]]
        part_keys = np.concatenate([keys[i][:take[i]] for i in range(n) if take[i]])
        merged = CanChunk.concat(parts).take(np.argsort(part_keys, kind="stable"))
        for i in range(n):
            if take[i]:
                bufs[i] = bufs[i].take(slice(take[i], None))
                keys[i] = keys[i][take[i]:]
        for lo in range(0, len(merged), chunk_frames):
            yield merged.take(slice(lo, lo + chunk_frames))


#: ``id_unfin_flags`` bit: the length of the last DT block is not valid (the logger
#: was still writing; its data run to the end of the file)
_UNFIN_LAST_DT_LENGTH = 1 << 2
#: ``id_unfin_flags`` bit: the VLSD offsets in the fixed records are not valid
_UNFIN_VLSD_OFFSETS = 1 << 6
_RECORD_ID = {1: "<B", 2: "<H", 4: "<I", 8: "<Q"}


def _unfinalised_records(path: Path, mdf: object, report: object
                         ) -> tuple[dict[int, int] | None, int | None]:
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
    then come from the file and are checked against the data by the reader), and the
    byte asammdf must not read from (a damaged payload stream), or None.
    """
    with open(path, "rb") as fh:
        head = fh.read(64)
        if len(head) < 64 or not head.startswith(b"UnFinMF"):
            return None, None
        (flags,) = struct.unpack_from("<H", head, 60)
        if not flags & _UNFIN_LAST_DT_LENGTH:
            return None, None
        size = report.file_size
        try:
            raw = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (ValueError, OSError):
            return None, None
    valid: dict[int, int] = {}
    cut_at = None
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
            vlsd_at: dict[int, int] = {}  # VLSD channel group address -> group index
            for gi in members:
                cg = mdf.groups[gi].channel_group
                if int(cg.flags) & 1:  # a VLSD channel group: length + bytes
                    vlsd[int(cg.record_id)] = gi
                    vlsd_at[int(cg.address)] = gi
                else:
                    fixed[int(cg.record_id)] = (
                        gi, int(cg.samples_byte_nr) + int(cg.invalidation_bytes_nr))
            # the VLSD group holding each fixed group's payloads (a VLSD channel's data
            # link is that group's CG block); a CANedge file has one per data-frame
            # group that may carry long frames, most of them empty
            payload_of: dict[int, int] = {}
            offset_at: dict[int, int] = {}  # fixed group -> byte of its VLSD offset
            for gi, _ in fixed.values():
                for c in mdf.groups[gi].channels:
                    link = int(getattr(c, "data_block_addr", 0) or 0)
                    if int(c.channel_type) == 1 and link in vlsd_at:
                        payload_of[gi] = vlsd_at[link]
                        if int(c.bit_count) == 64 and int(c.bit_offset) == 0:
                            offset_at[gi] = int(c.byte_offset)
            # the payload streams of bus frames (CAN FD: at most 64 bytes, LIN: 8)
            can_payload = {v for gi, v in payload_of.items() if any(
                str(c.name).startswith(("CAN_", "LIN_")) for c in mdf.groups[gi].channels)}
            if flags & _UNFIN_VLSD_OFFSETS:
                offset_at = {}
            stream = dict.fromkeys(vlsd.values(), 0)  # VLSD group -> bytes so far
            counts: dict[int, int] = {}
            pos, end, damage, stream_damage = addr + 24, size, None, False
            pos = _uniform_records(raw, pos, end, rid_len, fixed, payload_of, counts)
            while pos < end:
                if pos + rid_len > end:
                    damage = f"byte {pos}: the file ends inside a record id (cut short)"
                    break
                (rid,) = struct.unpack_from(fmt, raw, pos)
                if rid in fixed:
                    n = rid_len + fixed[rid][1]
                    gi = fixed[rid][0]
                    if gi in offset_at and pos + n <= end:
                        # the frame's payload offset in its VLSD stream must be where
                        # that stream is: asammdf reads the payload there (in C, out of
                        # bounds on a damaged offset: a crash)
                        (off,) = struct.unpack_from("<Q", raw, pos + rid_len + offset_at[gi])
                        if off != stream[payload_of[gi]]:
                            damage = (f"byte {pos}: a frame's payload offset {off} is not "
                                      f"where its payload stream is "
                                      f"({stream[payload_of[gi]]}; damaged record)")
                            stream_damage = True
                            break
                elif rid in vlsd and pos + rid_len + 4 <= end:
                    length = struct.unpack_from("<I", raw, pos + rid_len)[0]
                    n = rid_len + 4 + length
                    gi = vlsd[rid]
                    if gi in can_payload and length > 64:
                        damage = (f"byte {pos}: a CAN payload record of {length} bytes "
                                  "(at most 64; damaged record)")
                        stream_damage = True
                        break
                    stream[gi] += 4 + length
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
                if gi in payload_of:
                    # each frame's payload is a VLSD record right after its frame
                    # record: a frame left without it was cut
                    payloads = counts.get(payload_of[gi], 0)
                    if payloads < valid[gi] and damage is None:
                        damage = (f"byte {pos}: {valid[gi] - payloads} frame(s) of group "
                                  f"{gi} without their payload record (cut short)")
                    valid[gi] = min(valid[gi], payloads)
            if stream_damage:
                # asammdf parses the whole payload stream on its own and reads a damaged
                # one out of bounds (a segmentation fault or a 143 GiB allocation,
                # measured on single flipped bytes of the real gnss_imu.MF4), even for
                # the frames before the damage: it is given the file up to the damaged
                # record only (see Mf4Reader._read)
                cut_at = pos
            if damage is not None:
                report.mark_partial(f"unfinalised MF4: {damage}")
    finally:
        raw.close()
    return valid, cut_at


_TXMD = frozenset({b"TX", b"MD"})
#: MDF 4 block types (the 2 letters after ``##``)
_BLOCK_IDS = frozenset(b.encode() for b in (
    "HD MD TX FH CH AT EV DG CG SI CN CC CA DT SR RD SD DL DZ HL LD DV DI RV RI GD".split()))
#: the block type each of a block's first links must point to (None: any block), from
#: the MDF 4.1 / 4.2 link sections; links beyond the list may point to any block
_LINK_TYPES: dict[bytes, tuple[frozenset[bytes] | None, ...]] = {
    b"HD": (frozenset({b"DG"}), frozenset({b"FH"}), frozenset({b"CH"}),
            frozenset({b"AT"}), frozenset({b"EV"}), _TXMD),
    b"DG": (frozenset({b"DG"}), frozenset({b"CG"}), None, _TXMD),
    b"CG": (frozenset({b"CG"}), frozenset({b"CN"}), frozenset({b"TX"}),
            frozenset({b"SI"}), frozenset({b"SR"}), _TXMD),
    b"CN": (frozenset({b"CN"}), frozenset({b"CA", b"CN"}), frozenset({b"TX"}),
            frozenset({b"SI"}), frozenset({b"CC"}), None, _TXMD, _TXMD),
    b"CC": (_TXMD, _TXMD, _TXMD, frozenset({b"CC"})),
    b"SI": (frozenset({b"TX"}), frozenset({b"TX"}), _TXMD),
    b"FH": (frozenset({b"FH"}), frozenset({b"MD"})),
    b"DL": (frozenset({b"DL"}),),
    b"HL": (frozenset({b"DL"}),),
    b"AT": (frozenset({b"AT"}), frozenset({b"TX"}), frozenset({b"TX"}), _TXMD),
}
#: the bytes of a block's data section that every version (4.0 to 4.2) has, by type
_MIN_DATA = {b"HD": 32, b"DG": 8, b"CG": 32, b"CN": 72, b"CC": 24, b"SI": 8, b"FH": 16,
             b"DZ": 24, b"DL": 8, b"HL": 8, b"CA": 16, b"SR": 24, b"EV": 32, b"AT": 24}
#: more links than any MDF 4 block has (a CA block of a large array has many; a
#: damaged link count must not make the walk read gigabytes)
_MAX_LINKS = 1 << 20


def _block_damage(path: Path, size: int) -> str | None:
    """Check the MDF 4 block structure of ``path``; say where it is damaged, or None.

    asammdf reads the blocks it needs without checking what a damaged byte makes of
    them. Here every block reachable from the header block (byte 64) is visited once:
    its ``##XX`` identifier must be a known one, it must start on an 8-byte boundary
    (the standard aligns every block), its length must hold its links and end inside
    the file, and each link must be 0 or point to a block of the type the standard
    allows there. Blocks do not overlap, and each holds at least the data section of its
    type. A finalised file ends with its last block: more bytes after it
    (appended garbage, a copy gone wrong) are damage unless they are whole blocks of
    their own (a tool's unreferenced blocks). A DZ block's header is checked (its zlib
    stream is asammdf's to inflate, Adler-32 checked). In an unfinalised
    file the last DT block's length is not valid, and its records run to the end of the
    file (checked by :func:`_unfinalised_records`). Hand-written because asammdf has no
    such check (``MDF(...)`` reads only what it needs); the layout is MDF 4.1's.
    """
    with open(path, "rb") as fh:
        try:
            raw = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (ValueError, OSError):
            return None, None
    try:
        unfinalised = raw[:7] == b"UnFinMF" and bool(
            struct.unpack_from("<H", raw, 60)[0] & _UNFIN_LAST_DT_LENGTH)
        seen: set[int] = set()
        todo: list[tuple[int, bytes, int, frozenset[bytes] | None]] = [
            (64, b"ID", 0, frozenset({b"HD"}))]
        last_end = 64
        spans: list[tuple[int, int, bytes]] = []
        while todo:
            addr, parent_id, link_no, allowed = todo.pop()
            where = f"byte {addr} (link {link_no} of a ##{parent_id.decode()} block)"
            if addr in seen:
                continue
            if addr % 8 or addr < 64 or addr + 24 > size:
                return f"{where}: a link points outside the file or between blocks"
            bid = bytes(raw[addr + 2:addr + 4])
            if raw[addr:addr + 2] != b"##" or bid not in _BLOCK_IDS:
                return f"{where}: no MDF block identifier there ({bytes(raw[addr:addr + 4])!r})"
            if allowed is not None and bid not in allowed:
                return (f"{where}: a ##{bid.decode()} block where the link must point to "
                        + " or ".join(f"##{a.decode()}" for a in sorted(allowed)))
            seen.add(addr)
            length, nlinks = struct.unpack_from("<QQ", raw, addr + 8)
            open_dt = unfinalised and bid == b"DT"
            if nlinks > _MAX_LINKS or length < 24 + 8 * nlinks + _MIN_DATA.get(bid, 0) or (
                    not open_dt and addr + length > size):
                return (f"byte {addr}: ##{bid.decode()} block of length {length} with "
                        f"{nlinks} links does not fit the file ({size} bytes)")
            last_end = max(last_end, size if open_dt else addr + length)
            spans.append((addr, size if open_dt else addr + length, bid))
            links = struct.unpack_from(f"<{nlinks}Q", raw, addr + 24)
            types = _LINK_TYPES.get(bid, ())
            for k in range(nlinks - 1, -1, -1):
                if links[k]:
                    todo.append((links[k], bid, k, types[k] if k < len(types) else None))
            if bid == b"DZ":
                damage = _dz_damage(raw, addr, length)
                if damage:
                    return f"byte {addr}: ##DZ block {damage}"
        spans.sort()
        for (a, end, bid), (b, _, bid2) in zip(spans, spans[1:], strict=False):
            if end > b:  # blocks never overlap: a length grown by a damaged byte
                return (f"byte {a}: the ##{bid.decode()} block's length reaches into the "
                        f"##{bid2.decode()} block at byte {b}")
        if last_end < size:
            pos = last_end + (-last_end) % 8
            while pos + 24 <= size and raw[pos:pos + 2] == b"##" and (
                    bytes(raw[pos + 2:pos + 4]) in _BLOCK_IDS):
                length = struct.unpack_from("<Q", raw, pos + 8)[0]
                if length < 24 or pos + length > size:
                    break
                pos += length + (-length) % 8
            if pos < size:
                return (f"byte {last_end}: {size - last_end} bytes after the last block of "
                        "the file (data appended, or the file damaged)")
        return None
    except struct.error:
        return "the block structure runs past the end of the file"
    finally:
        raw.close()


def _dz_damage(raw: mmap.mmap, addr: int, length: int) -> str | None:
    """What is wrong with the header of the DZ block at ``addr``, or None: its original
    block type (DT, SD, RD, ...), zip type (0 deflate, 1 transposition + deflate) and
    compressed length must fit the block. The zlib stream itself is not inflated here:
    asammdf inflates it when it reads the data and raises on a damaged stream (zlib's
    Adler-32), which the reader reports (inflating twice cost a third of the read)."""
    if length < 48:
        return f"of length {length}, shorter than its header"
    org_type = bytes(raw[addr + 24:addr + 26])
    zip_type = raw[addr + 26]
    data_len = struct.unpack_from("<Q", raw, addr + 40)[0]
    if zip_type not in (0, 1) or org_type not in (b"DT", b"SD", b"RD", b"DV", b"DI",
                                                  b"RV", b"RI"):
        return f"with an unknown original type or zip type ({org_type!r}, {zip_type})"
    if 48 + data_len > length:
        return f"declares {data_len} compressed bytes, more than the block holds"
    return None


def _uniform_records(raw: mmap.mmap, pos: int, end: int, rid_len: int,
                     fixed: dict[int, tuple[int, int]], payload_of: dict[int, int],
                     counts: dict[int, int]) -> int:
    """Count, in numpy, the run of records from ``pos`` that all have the first one's
    length (groups without payload records: the CANedge multi-bus layout's 16-byte
    records); add them to ``counts`` and return where the run ends, for the record by
    record walk to go on (it meets the same records a loop would, 30x faster)."""
    if pos + rid_len > end:
        return pos
    (rid,) = struct.unpack_from(_RECORD_ID[rid_len], raw, pos)
    if rid not in fixed or fixed[rid][0] in payload_of:
        return pos
    step = rid_len + fixed[rid][1]
    same = [r for r, (gi, n) in fixed.items()
            if rid_len + n == step and gi not in payload_of]
    k = (end - pos) // step
    view = np.ndarray((k,), dtype=np.dtype(_RECORD_ID[rid_len]), buffer=raw, offset=pos,
                      strides=(step,))
    rids = view.copy()  # no view may outlive the mmap
    del view
    ok = np.isin(rids, same)
    m = k if ok.all() else int(np.argmin(ok))
    values, n = np.unique(rids[:m], return_counts=True)
    for r, c in zip(values.tolist(), n.tolist(), strict=True):
        gi = fixed[r][0]
        counts[gi] = counts.get(gi, 0) + c
    return pos + m * step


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
