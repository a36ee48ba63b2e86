"""Vector BLF reader with a bounded parser.

Why not :class:`can.BLFReader`: on a damaged file python-can's reader can loop forever
(hardbyte/python-can#1584: an inner object with ``obj_size == 0`` keeps the parser on
the same position, re-yielding the same message or, with an unknown header version,
spinning without yielding — #1581). A watchdog around it cannot interrupt the loop that
never yields, so this module parses the objects itself, reusing python-can's struct
layouts (``can.io.blf``) and adding the checks that make every step advance:

- every object must be at least a base header long and at most ``MAX_OBJECT_SIZE``;
- the position strictly increases; the carried-over tail is bounded;
- a container that does not decompress, or decompresses to a different size than it
  declares, ends the read there (``partial``), keeping the frames before it;
- a truncated last container is decompressed as far as it goes and reported.

It also fills numpy buffers directly (no ``can.Message`` per frame), and reads runs of
classic CAN objects in columns: a log container's objects are all the same 48- or
56-byte record (``CAN_MESSAGE`` / ``CAN_MESSAGE2`` with a version-1 header) in nearly
every log, so from each such object on the parser views the rest of the decompressed
container as a numpy structured array of that record, checks every record's signature,
type, size and header (the run ends at the first that differs) and converts the whole
run with array operations; whatever is not such a run (CAN FD, error frames, events,
a damaged object) goes through the per-object parser. The frames, their order and the
chunk boundaries are identical to the per-object parser's.
"""

from __future__ import annotations

import zlib
from collections import Counter, deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import BinaryIO

import numpy as np
from can.io import blf as _b

from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    CanChunk,
    ChunkBuilder,
    LogReader,
)

MAX_OBJECT_SIZE = 1 << 20  # CAN objects are < 200 bytes; markers/text a few kB
MAX_CONTAINER_SIZE = 64 << 20
#: Containers decompressed ahead of the parser (each ~128 KiB once decompressed).
DECOMPRESS_AHEAD = 4
_BASE = _b.OBJ_HEADER_BASE_STRUCT
_V1 = _b.OBJ_HEADER_V1_STRUCT
_V2 = _b.OBJ_HEADER_V2_STRUCT
_CAN = _b.CAN_MSG_STRUCT
_FD = _b.CAN_FD_MSG_STRUCT
_FD64 = _b.CAN_FD_MSG_64_STRUCT

#: A classic CAN object with a version-1 header as one record: base header, V1 header
#: (python-can's ``OBJ_HEADER_V1_STRUCT``) and ``CAN_MSG_STRUCT``; CAN_MESSAGE2 has 8
#: more bytes (frame length, bit count) the reader does not use.
_CAN_FIELDS = [("sig", "S4"), ("hsize", "<u2"), ("hver", "<u2"), ("osize", "<u4"),
               ("otype", "<u4"), ("flags", "<u4"), ("client", "<u2"), ("over", "<u2"),
               ("ts", "<u8"), ("ch", "<u2"), ("fl", "u1"), ("dlc", "u1"), ("cid", "<u4"),
               ("data", "u1", (8,))]
_CAN_RECORDS = {
    _b.CAN_MESSAGE: np.dtype(_CAN_FIELDS),
    _b.CAN_MESSAGE2: np.dtype([*_CAN_FIELDS, ("extra", "V8")]),
}
_BYTE_INDEX = np.arange(8, dtype=np.uint8)


class _Damage(Exception):
    """Internal: the data is damaged at the described place."""


class BlfReader(LogReader):
    """Vector Binary Logging Format (``.blf``)."""

    format = "blf"
    expected = "a Vector BLF file starting with 'LOGG'"

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> None:
        super().__init__(path, chunk_frames)
        self._check_magic((b"LOGG",), "'LOGG' signature")

    def _chunks(self) -> Iterator[CanChunk]:
        builder = ChunkBuilder(self.chunk_frames)
        skipped: Counter = Counter()
        with open(self.path, "rb") as fh:
            self._position = fh.tell
            head = fh.read(_b.FILE_HEADER_STRUCT.size)
            if len(head) < _b.FILE_HEADER_STRUCT.size or head[:4] != b"LOGG":
                raise self.not_a_log("no 'LOGG' signature")
            header = _b.FILE_HEADER_STRUCT.unpack(head)
            header_size = header[1]
            if header_size < _b.FILE_HEADER_STRUCT.size or header_size > 4096:
                raise self.not_a_log(f"implausible header size {header_size}")
            if header_size > self.report.file_size:
                # a file cut inside its header is not an empty log
                self.report.mark_partial(f"byte {self.report.file_size}: file ends inside "
                                         f"the {header_size}-byte file header")
                self.report.bytes_read = self.report.file_size
                return
            self._declared_objects = header[12]
            start = _b.systemtime_to_timestamp(header[14:22])
            self._start_ns = int(round(start * 1000)) * 1_000_000
            fh.seek(header_size)
            tail = b""
            tell = header_size
            # the containers are decompressed in a thread, a few ahead of the parser
            # (zlib releases the GIL): the same results in the same order, the damage
            # found at the same place; what was read ahead past damage is discarded
            with ThreadPoolExecutor(max_workers=1) as pool:
                pending: deque = deque()
                events = self._objects(fh, header_size)
                try:
                    while True:
                        while len(pending) < DECOMPRESS_AHEAD:
                            ev = next(events, None)
                            if ev is None:
                                break
                            fut = (pool.submit(self._container_data, ev[1], ev[2], ev[3])
                                   if ev[0] == "container" else None)
                            pending.append((ev, fut))
                            if ev[0] == "stop":
                                break
                        if not pending:
                            break
                        ev, fut = pending.popleft()
                        tell = ev[-1]
                        if ev[0] == "stop":
                            if ev[1]:
                                self.report.mark_partial(ev[1])
                            break
                        if ev[0] == "other":
                            skipped[f"top-level object type {ev[1]}"] += 1
                            if ev[2]:
                                self.report.mark_partial(f"byte {tell}: truncated object")
                                break
                            continue
                        _, _, truncated, pos, tell = ev
                        try:
                            data = fut.result()
                        except _Damage as exc:
                            # args: (where, the data decompressed before the damage)
                            self.report.mark_partial(str(exc.args[0]))
                            data = exc.args[1] if len(exc.args) > 1 else b""
                            yield from self._parse(tail + data, builder, skipped, pos,
                                                   final=True)
                            tail = b""
                            break
                        buf = tail + data
                        tail = b""
                        try:
                            for item in self._parse(buf, builder, skipped, pos, final=False):
                                if isinstance(item, bytes):
                                    tail = item
                                else:
                                    yield item
                        except _Damage as exc:
                            self.report.mark_partial(str(exc))
                            break
                        if truncated:
                            self.report.mark_partial(
                                f"byte {tell}: file ends inside a log container")
                            break
                finally:
                    for _, f in pending:
                        if f is not None:
                            f.cancel()
            self.report.bytes_read = min(tell, self.report.file_size)
        # an object whose size is not a multiple of 4 is followed by up to 3 zero bytes
        # of padding (python-can and CANoe write them, e.g. after a global marker): at
        # the end of the file they are not an incomplete object
        if len(tail) < 4 and not tail.strip(b"\x00"):
            tail = b""
        if tail and not self.report.partial:
            self.report.mark_partial(
                f"end of file: {len(tail)} bytes of an incomplete object")
        for reason, count in skipped.items():
            self.report.dropped_reasons[reason] = count
        last = builder.flush()
        if last is not None:
            yield last

    def _objects(self, fh: BinaryIO, pos: int) -> Iterator[tuple]:
        """The top-level objects from ``pos`` on, each with the file position after it.

        ``("container", body, truncated, start, after)``, ``("other", type, truncated,
        after)`` for other objects, and last ``("stop", damage or None, after)``.
        """
        while True:
            base = fh.read(_BASE.size)
            if not base:
                yield ("stop", None, fh.tell())
                return
            if len(base) < _BASE.size:
                yield ("stop", f"byte {pos}: truncated object header", fh.tell())
                return
            sig, _, _, obj_size, obj_type = _BASE.unpack(base)
            if sig != b"LOBJ":
                yield ("stop", f"byte {pos}: no 'LOBJ' signature", fh.tell())
                return
            if obj_size < _BASE.size or obj_size > MAX_CONTAINER_SIZE:
                yield ("stop", f"byte {pos}: implausible object size {obj_size}", fh.tell())
                return
            body = fh.read(obj_size - _BASE.size)
            truncated = len(body) < obj_size - _BASE.size
            fh.read(obj_size % 4)  # padding
            after = fh.tell()
            if obj_type != _b.LOG_CONTAINER:
                yield ("other", obj_type, truncated, after)
            else:
                yield ("container", body, truncated, pos, after)
            if truncated:
                return
            pos = after

    def _container_data(self, body: bytes, truncated: bool, pos: int) -> bytes:
        if len(body) < _b.LOG_CONTAINER_STRUCT.size:
            raise _Damage(f"byte {pos}: truncated log container header")
        method, size = _b.LOG_CONTAINER_STRUCT.unpack_from(body)
        payload = body[_b.LOG_CONTAINER_STRUCT.size:]
        if method == _b.NO_COMPRESSION:
            data = payload
        elif method == _b.ZLIB_DEFLATE:
            # incremental, so that a corrupted stream still yields what precedes it
            zobj = zlib.decompressobj()
            parts = []
            step = 1 << 14
            for k in range(0, len(payload), step):
                try:
                    parts.append(zobj.decompress(payload[k:k + step], MAX_CONTAINER_SIZE))
                except zlib.error as exc:
                    # deflate may only notice the damage at the checksum: nothing of
                    # this container can be trusted, so none of it is returned
                    raise _Damage(f"byte {pos}: log container does not decompress ({exc}); "
                                  "its frames are dropped") from None
            data = b"".join(parts)
            if not truncated and not zobj.eof:
                raise _Damage(f"byte {pos}: log container's zlib stream is incomplete; "
                              "its frames are dropped")
        else:
            raise _Damage(f"byte {pos}: unknown compression method {method}")
        if truncated:
            raise _Damage(f"byte {pos}: file ends inside a log container", data)
        if len(data) != size:
            raise _Damage(f"byte {pos}: log container holds {len(data)} bytes, "
                          f"declares {size}; its frames are dropped")
        return data

    def _parse(self, buf: bytes, builder: ChunkBuilder, skipped: Counter, pos0: int,
               final: bool) -> Iterator[CanChunk | bytes]:
        """Parse inner objects of ``buf``; yield full chunks, then the unparsed tail."""
        n = len(buf)
        pos = 0
        start_ns = self._start_ns
        while True:
            if n - pos < _BASE.size:
                break
            k = buf.find(b"LOBJ", pos, pos + 8)
            if k < 0:
                if final:
                    return
                raise _Damage(f"log container at byte {pos0}, offset {pos}: "
                              "no object signature")
            _, hsize, hver, osize, otype = _BASE.unpack_from(buf, k)
            if osize < _BASE.size or osize > MAX_OBJECT_SIZE or hsize > osize:
                if final:
                    return
                raise _Damage(f"log container at byte {pos0}, offset {k}: "
                              f"implausible object size {osize}")
            if k + osize > n:
                pos = k
                break
            rec = _CAN_RECORDS.get(otype)
            if rec is not None and hver == 1 and osize == rec.itemsize:
                done = 0
                for item in self._run(buf, k, rec, hsize, builder):
                    if isinstance(item, int):
                        done = item
                    else:
                        yield item
                if done:
                    pos = k + done * osize
                    continue
            p = k + _BASE.size
            nxt = k + osize  # > k: the parser always advances
            try:
                if hver == 1:
                    flags, _, _, ts = _V1.unpack_from(buf, p)
                    p += _V1.size
                elif hver == 2:
                    flags, _, _, ts = _V2.unpack_from(buf, p)
                    p += _V2.size
                else:
                    skipped[f"object with header version {hver}"] += 1
                    pos = nxt
                    continue
                t_ns = start_ns + (ts * 10_000 if flags == _b.TIME_TEN_MICS else ts)
                chunk = None
                if otype in (_b.CAN_MESSAGE, _b.CAN_MESSAGE2):
                    if p + _CAN.size > nxt:
                        raise ValueError("object too short")
                    ch, fl, dlc, cid, data = _CAN.unpack_from(buf, p)
                    remote = bool(fl & _b.REMOTE_FLAG)
                    payload = b"" if remote else data[:min(dlc, 8)]
                    chunk = builder.add(t_ns, cid & 0x1FFFFFFF, bool(cid & _b.CAN_MSG_EXT),
                                        dlc, payload, ch - 1, remote)
                elif otype == _b.CAN_FD_MESSAGE:
                    if p + _FD.size > nxt:
                        raise ValueError("object too short")
                    ch, fl, dlc, cid, _, _, fdf, valid, data = _FD.unpack_from(buf, p)
                    remote = bool(fl & _b.REMOTE_FLAG)
                    payload = b"" if remote else data[:min(valid, 64)]
                    chunk = builder.add(t_ns, cid & 0x1FFFFFFF, bool(cid & _b.CAN_MSG_EXT),
                                        dlc, payload, ch - 1, remote)
                elif otype == _b.CAN_FD_MESSAGE_64:
                    if p + _FD64.size > nxt:
                        raise ValueError("object too short")
                    f = _FD64.unpack_from(buf, p)
                    ch, dlc, valid, cid, fdf, ext_off = f[0], f[1], f[2], f[4], f[6], f[13]
                    avail = (ext_off or osize) - hsize - _FD64.size
                    start = p + _FD64.size
                    payload = buf[start:start + max(0, min(valid, avail, 64))]
                    payload = payload.ljust(min(valid, 64), b"\x00")
                    remote = bool(fdf & 0x0010)
                    chunk = builder.add(t_ns, cid & 0x1FFFFFFF, bool(cid & _b.CAN_MSG_EXT),
                                        dlc, b"" if remote else payload, ch - 1, remote)
                elif otype == _b.CAN_ERROR_EXT:
                    skipped["error frame"] += 1
                else:
                    skipped[f"object type {otype}"] += 1
            except (ValueError, IndexError) as exc:
                if final:
                    return
                raise _Damage(f"log container at byte {pos0}, offset {k}: "
                              f"damaged object ({exc})") from None
            if chunk is not None:
                yield chunk
            pos = nxt
        if not final:
            yield buf[pos:]

    def _run(self, buf: bytes, k: int, rec: np.dtype, hsize: int,
             builder: ChunkBuilder) -> Iterator[CanChunk | int]:
        """Frames of the run of identical classic CAN records from ``k`` (columnar).

        Yields the chunks that fill up, then the number of records taken (0: none, the
        per-object parser takes the object). The values are those of the per-object
        parser: time in ns from the file's start (10 µs units with TIME_TEN_MICS), the
        ID without its extended flag, channel - 1, no payload for remote frames.
        """
        m = (len(buf) - k) // rec.itemsize
        arr = np.frombuffer(buf, dtype=rec, count=m, offset=k)
        ok = ((arr["sig"] == b"LOBJ") & (arr["otype"] == arr["otype"][0])
              & (arr["osize"] == rec.itemsize) & (arr["hver"] == 1)
              & (arr["hsize"] == hsize))
        run = m if ok.all() else int(np.argmin(ok))
        if run == 0:
            yield 0
            return
        a = arr[:run]
        ts = a["ts"].astype(np.int64)
        ts = self._start_ns + np.where(a["flags"] == _b.TIME_TEN_MICS, ts * 10_000, ts)
        cid = a["cid"]
        remote = (a["fl"] & _b.REMOTE_FLAG) != 0
        length = np.where(remote, 0, np.minimum(a["dlc"], 8)).astype(np.uint8)
        data = np.where(_BYTE_INDEX[None, :] < length[:, None], a["data"], 0).astype(np.uint8)
        ch = a["ch"].astype(np.int32) - 1
        channel = np.where(ch < 32768, ch, -1).astype(np.int16)
        yield from builder.add_many(ts, (cid & 0x1FFFFFFF).astype(np.uint32),
                                    (cid & _b.CAN_MSG_EXT) != 0, a["dlc"], length, data,
                                    channel, remote)
        yield run
