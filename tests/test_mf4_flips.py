"""One flipped byte in the real CANedge MF4 (issue 21, item 4): what MDF 4 lets a reader see.

MDF 4 has no checksum on its blocks or records, so a flipped byte can be seen only where
it breaks the structure: a block identifier, an alignment, a length, a link, a record
id, a field no CAN frame can have, a time stamp going back. A flipped byte inside a
payload is undetectable. The tests assert the detected kinds are partial; run as a
script for the figures of ``docs/logs_reading.md``::

    .venv/bin/python tests/test_mf4_flips.py [--step 997]
"""

from __future__ import annotations

import argparse
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_data import REAL

from scorpio.errors import ScorpioError
from scorpio.pipeline.logs.readers import CanChunk, open_log

MF4 = REAL / "gnss_imu.MF4"


def _frames(path: Path) -> tuple[CanChunk, object]:
    reader = open_log(path)
    with reader:
        chunk = CanChunk.concat(list(reader))
    return chunk, reader.report


def _same(a: CanChunk, b: CanChunk) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(getattr(a, f), getattr(b, f))
        for f in ("timestamps_ns", "arbitration_id", "is_extended", "dlc", "length",
                  "data", "channel"))


def classify(raw: bytes, pos: int, q: Path, intact: CanChunk) -> str:
    """``detected`` (partial or refused), ``harmless`` (complete, the same frames) or
    ``silent`` (complete, other frames) for ``raw`` with byte ``pos`` inverted."""
    b = bytearray(raw)
    b[pos] ^= 0xFF
    q.write_bytes(bytes(b))
    try:
        chunk, report = _frames(q)
    except ScorpioError:
        return "detected"
    if report.partial:
        return "detected"
    return "harmless" if _same(chunk, intact) else "silent"


def _blocks(raw: bytes) -> list[tuple[int, bytes, int, int]]:
    """Every block reachable from the header: (address, id, length, links)."""
    seen, todo, out = set(), [64], []
    while todo:
        a = todo.pop()
        if a in seen or not a:
            continue
        seen.add(a)
        length, n = struct.unpack_from("<QQ", raw, a + 8)
        out.append((a, raw[a + 2:a + 4], length, n))
        todo.extend(struct.unpack_from(f"<{n}Q", raw, a + 24))
    return sorted(out)


@pytest.fixture(scope="module")
def intact() -> tuple[bytes, CanChunk]:
    chunk, report = _frames(MF4)
    assert not report.partial and len(chunk) == 5588
    return MF4.read_bytes(), chunk


def _structure_positions(raw: bytes) -> dict[str, list[int]]:
    """Byte positions whose flip the reader must see, by kind, in a few blocks."""
    blocks = _blocks(raw)
    picked = [b for b in blocks if b[1] in (b"DG", b"CG", b"CN", b"HD")][:6]
    out: dict[str, list[int]] = {"identifier": [], "length": [], "link": []}
    for a, _, _, n in picked:
        out["identifier"] += [a, a + 2, a + 3]
        out["length"] += [a + 8, a + 12, a + 16]  # block length (low, high), link count
        out["link"] += [a + 24 + 8 * k + j for k in range(n) for j in (0, 4)
                        if struct.unpack_from("<Q", raw, a + 24 + 8 * k)[0]][:4]
    return out


@pytest.mark.parametrize("kind", ["identifier", "length", "link"])
def test_flipped_structure_bytes_are_partial(tmp_path: Path, intact: tuple, kind: str) -> None:
    """A flipped block identifier, block length / link count or link is reported."""
    raw, frames = intact
    positions = _structure_positions(raw)[kind]
    assert len(positions) >= 12
    q = tmp_path / "flip.MF4"
    got = {pos: classify(raw, pos, q, frames) for pos in positions}
    assert set(got.values()) == {"detected"}, {p: v for p, v in got.items()
                                               if v != "detected"}


def test_flipped_record_id_and_impossible_fields_are_partial(tmp_path: Path,
                                                             intact: tuple) -> None:
    """In the data: a record id (the walk meets an unknown group), then fields no CAN
    frame has: a standard ID above 0x7FF, a data length of 127, BRS without EDL."""
    raw, frames = intact
    dt = raw.index(b"##DT")
    first = dt + 24  # record id 1, then the 22-byte CAN_DataFrame record
    assert raw[first] == 1
    q = tmp_path / "flip.MF4"
    assert classify(raw, first + 23 * 40, q, frames) == "detected"  # a record id further on
    # record 0 (22 bytes after its id): time 0-7, IDE / bus / ID 8-11, Dir and data
    # length 12, EDL / BRS / ESI / DLC 13, VLSD offset 14-21
    for pos, value in ((first + 1 + 11, raw[first + 12] | 0x80),  # ID bit 28, IDE 0
                       (first + 1 + 12, 0xFE),                    # data length 127
                       (first + 1 + 13, raw[first + 14] | 0x02)):  # BRS on a classic frame
        b = bytearray(raw)
        b[pos] = value
        q.write_bytes(bytes(b))
        chunk, report = _frames(q)
        assert report.partial and "fields no CAN frame has" in report.broke_at, report.broke_at
        assert report.dropped_reasons == {"frames with impossible fields": 1}
        assert len(chunk) == 5587


def test_flipped_payload_length_is_partial_not_a_crash(tmp_path: Path,
                                                      intact: tuple) -> None:
    """Byte 15,952 is the length of a payload (VLSD) record: inverted (8 -> 247) the
    walk resynchronised and asammdf read out of bounds in C (a segmentation fault)."""
    raw, frames = intact
    assert raw[15952] == 8 and raw[15951] == 2  # payload record id 2, its length
    assert _isolated(raw, 15952, tmp_path / "flip.MF4", frames) == "detected"


def _isolated(raw: bytes, pos: int, q: Path, intact: CanChunk) -> str:
    """:func:`classify` in a forked child: ``crash`` if the child dies (asammdf's C
    code on a damaged file), ``hang`` after 60 s."""
    import os
    import select

    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: classify, answer, leave without cleanup
        os.close(rfd)
        try:
            os.write(wfd, classify(raw, pos, q, intact).encode())
        finally:
            os._exit(0)
    os.close(wfd)
    ready, _, _ = select.select([rfd], [], [], 60)
    answer = os.read(rfd, 64).decode() if ready else ""
    if not ready:
        os.kill(pid, 9)
    os.waitpid(pid, 0)
    os.close(rfd)
    return answer or ("crash" if ready else "hang")


def measure(step: int, tmp: Path) -> dict[str, list[int]]:
    """Classify the flip of every ``step``-th byte of the real file."""
    raw = MF4.read_bytes()
    intact, _ = _frames(MF4)
    out: dict[str, list[int]] = {k: [] for k in ("detected", "harmless", "silent",
                                                 "crash", "hang")}
    for pos in range(0, len(raw), step):
        out[_isolated(raw, pos, tmp / "flip.MF4", intact)].append(pos)
    return out


if __name__ == "__main__":
    import tempfile

    ap = argparse.ArgumentParser(description="single-byte flips of gnss_imu.MF4")
    ap.add_argument("--step", type=int, default=997)
    args = ap.parse_args()
    raw = MF4.read_bytes()
    data = raw.index(b"##DT") + 24
    with tempfile.TemporaryDirectory() as d:
        res = measure(args.step, Path(d))
    total = sum(len(v) for v in res.values())
    print(f"{total} positions (every {args.step}th byte of {len(raw)}; metadata "
          f"< byte {data} <= data)")
    for kind, pos in res.items():
        meta = sum(p < data for p in pos)
        print(f"  {kind:9s} {len(pos):4d} ({100 * len(pos) / total:5.1f} %): "
              f"{meta} in the metadata, {len(pos) - meta} in the data")
        if kind in ("silent", "crash", "hang") and pos:
            print(f"    at bytes {pos[:20]}")
