"""The two real CANedge MF4 layouts read frame for frame as python-can reads them, and
their damage seen (issue 21, items 1 and 4).

``canedge_multibus.MF4`` (73 channel groups, one per bus and direction, most of them
empty) read as 0 frames, PARTIAL, exit 3 before the fix: the record walk of unfinalised
files capped every group at the payload count of the (empty) VLSD groups.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest
from real_data import REAL
from test_cli_decode import _run

from scorpio.pipeline.logs.readers import CanChunk, open_log

FILES = {"gnss_imu.MF4": 5588, "canedge_multibus.MF4": 72009}
#: bytes per frame in the data block: record id + record (+ the VLSD payload record)
RECORD = {"gnss_imu.MF4": 1 + 22 + 1 + 4 + 8, "canedge_multibus.MF4": 1 + 16}


def _data_start(raw: bytes) -> int:
    """Where the records of the (one) DT block start."""
    return raw.index(b"##DT") + 24


def _read(path: Path, chunk_frames: int = 65536) -> tuple[CanChunk, object]:
    reader = open_log(path, chunk_frames=chunk_frames)
    with reader:
        chunks = list(reader)
    assert all(len(c) <= chunk_frames for c in chunks)
    return CanChunk.concat(chunks), reader.report


@pytest.fixture(scope="module")
def reference() -> dict[str, dict[str, np.ndarray]]:
    """python-can's ``MF4Reader`` of each real file, as columns."""
    out = {}
    for name in FILES:
        with can.io.MF4Reader(str(REAL / name)) as reader:
            msgs = list(reader)
        out[name] = {
            "ts": np.array([m.timestamp for m in msgs]),
            "id": np.array([m.arbitration_id for m in msgs]),
            "ext": np.array([m.is_extended_id for m in msgs]),
            "dlc": np.array([m.dlc for m in msgs]),
            "channel": np.array([m.channel for m in msgs]),
            "data": [bytes(m.data) for m in msgs],
        }
    return out


@pytest.mark.parametrize("chunk_frames", [65536, 3000])
@pytest.mark.parametrize("name", sorted(FILES))
def test_real_mf4_frame_for_frame_as_python_can(reference: dict, name: str,
                                                chunk_frames: int) -> None:
    ref = reference[name]
    chunk, report = _read(REAL / name, chunk_frames)
    assert not report.partial, report.broke_at
    assert len(chunk) == report.frames_read == len(ref["id"]) == FILES[name]
    assert np.array_equal(chunk.arbitration_id, ref["id"])
    assert np.array_equal(chunk.is_extended, ref["ext"])
    assert np.array_equal(chunk.channel, ref["channel"])
    # python-can's dlc is the payload length (it passes no DLC); both files are classic
    assert np.array_equal(chunk.length, ref["dlc"]) and np.array_equal(chunk.dlc, ref["dlc"])
    assert [bytes(chunk.data[i, :n]) for i, n in enumerate(chunk.length)] == ref["data"]
    # python-can's float epoch seconds carry ~0.2 µs; ours are integer ns
    assert np.abs(chunk.timestamps_ns / 1e9 - ref["ts"]).max() < 1e-6
    assert np.all(np.diff(chunk.timestamps_ns) >= 0)


def test_multibus_groups_are_merged_in_time() -> None:
    """The three non-empty groups (CAN9 Rx, CAN1 Rx, CAN1 Tx) come interleaved."""
    chunk, _ = _read(REAL / "canedge_multibus.MF4", 5000)
    assert sorted(set(chunk.channel.tolist())) == [1, 9]
    assert int((chunk.channel == 9).sum()) == 56707
    assert np.count_nonzero(np.diff(chunk.channel)) > 1000


@pytest.mark.parametrize("frac", [0.3, 0.5, 0.9])
@pytest.mark.parametrize("name", sorted(FILES))
def test_cut_real_mf4_is_partial_with_the_frames_before_the_cut(
        tmp_path: Path, reference: dict, name: str, frac: float) -> None:
    raw = (REAL / name).read_bytes()
    cut = int(len(raw) * frac)
    if (cut - _data_start(raw)) % RECORD[name] == 0:
        cut += 1  # a cut between two frames is undetectable (see below)
    q = tmp_path / name
    q.write_bytes(raw[:cut])
    chunk, report = _read(q)
    assert report.partial and "cut short" in report.broke_at, report.broke_at
    n = len(chunk)
    # the data is nearly all of each file: a cut at frac keeps about frac of the frames
    assert FILES[name] * (frac - 0.1) < n < FILES[name] * frac
    ours = sorted(zip(chunk.timestamps_ns.tolist(), chunk.arbitration_id.tolist(),
                      strict=True))
    ref = reference[name]
    full = sorted(zip(np.round(ref["ts"] * 1e6).astype(np.int64).tolist(),
                      ref["id"].tolist(), strict=True))
    # every salvaged frame is a frame of the intact file (time to the µs, ID)
    assert set((round(t / 1e3), i) for t, i in ours) <= set(full)


def test_cut_between_two_frames_is_indistinguishable_from_a_shorter_log(
        tmp_path: Path) -> None:
    """An unfinalised file (how a CANedge logger leaves every file) has no frame count:
    cut exactly between two frames it is a valid shorter log (as when the logger lost
    power there), read complete. Said in docs/logs_reading.md."""
    raw = (REAL / "canedge_multibus.MF4").read_bytes()
    q = tmp_path / "cut.MF4"
    q.write_bytes(raw[: _data_start(raw) + 17 * 1000])
    chunk, report = _read(q)
    assert not report.partial and len(chunk) == 1000


@pytest.mark.parametrize("name", sorted(FILES))
def test_garbage_appended_to_a_real_mf4_is_damage(tmp_path: Path, name: str) -> None:
    garbage = np.random.default_rng(21).integers(0, 256, 1024, dtype=np.uint8).tobytes()
    q = tmp_path / name
    q.write_bytes((REAL / name).read_bytes() + garbage)
    chunk, report = _read(q)
    assert report.partial
    assert len(chunk) == FILES[name]


@pytest.mark.parametrize("compression", [0, 2])
def test_garbage_appended_to_a_finalised_mf4_is_damage(tmp_path: Path,
                                                       compression: int) -> None:
    """python-can's writer finalises its files: the last block ends the file, and 1 KiB
    after it was read as complete before."""
    q = tmp_path / "w.mf4"
    writer = can.MF4Writer(str(q), compression_level=compression)
    for k in range(2000):
        writer.on_message_received(can.Message(timestamp=1.7e9 + k * 1e-3,
                                               arbitration_id=k % 50, data=bytes(8)))
    writer.stop()
    chunk, report = _read(q)
    assert not report.partial and len(chunk) == 2000
    garbage = np.random.default_rng(3).integers(0, 256, 1024, dtype=np.uint8).tobytes()
    q.write_bytes(q.read_bytes() + garbage)
    chunk, report = _read(q)
    assert report.partial and "bytes after the last block" in report.broke_at
    assert len(chunk) == 2000


def test_damaged_zlib_data_block_is_partial(tmp_path: Path) -> None:
    q = tmp_path / "z.mf4"
    writer = can.MF4Writer(str(q))  # compressed (DZ) data blocks
    for k in range(3000):
        writer.on_message_received(can.Message(timestamp=1.7e9 + k * 1e-3,
                                               arbitration_id=k % 50, data=bytes([k % 256]) * 8))
    writer.stop()
    raw = bytearray(q.read_bytes())
    dz = raw.index(b"##DZ")
    raw[dz + 48 + 100] ^= 0xFF  # inside the deflate stream
    q.write_bytes(bytes(raw))
    chunk, report = _read(q)
    assert report.partial and len(chunk) < 3000


def test_cli_on_the_multibus_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """``scorpio info`` and ``scorpio decode`` (no DBC comes with it: the project's,
    which describes none of its IDs) read it whole, exit 0."""
    log = REAL / "canedge_multibus.MF4"
    assert _run(["info", str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 72009 and not info["read"]["partial"]
    assert sorted(r["id"] for r in info["ids"]) == sorted(
        ["0x65", "0x66", "0x67", "0x68", "0x6A", "0x6B", "0x6F", "0x7E0", "0x7E8"])
    dbc = Path(__file__).resolve().parents[1] / "data" / "scorpio.dbc"
    assert _run(["decode", str(log), "--dbc", str(dbc), "--out", str(tmp_path / "d"),
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["read"]["frames_read"] == 72009 and not out["read"]["partial"]
    assert sum(out["decode"]["unknown_ids"].values()) == 72009


def test_cli_exit_3_on_a_cut_multibus_file(tmp_path: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    raw = (REAL / "canedge_multibus.MF4").read_bytes()
    q = tmp_path / "cut.MF4"
    q.write_bytes(raw[: len(raw) // 2])
    assert _run(["info", str(q)]) == 3
