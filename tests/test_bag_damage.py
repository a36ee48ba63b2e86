"""Damaged ROS 2 bags and MCAP files are read as partial (exit 3), never as complete, and
what the damage spared is read intact (issue 21): bags written by rosbags with damaged CDR
payloads or header stamps, a ROS 2 MCAP concatenated with itself, cut or with a flipped
byte, a cut ``.db3``, a ``metadata.yaml`` declaring more messages than stored, and the
project's own ``log.mcap`` with a flipped byte — through the real CLI (``scorpio info``,
``scorpio reanalyze``)."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from test_ros2 import IMU_PERIOD, T0, N, imu_values, write_bag

from scorpio.pipeline.cli.app import main
from scorpio.pipeline.logs.readers import read_all

pytest.importorskip("rosbags")

N_JS = N // 4  # joint states: every 4th IMU period
Y2038 = 2_145_000_000 * 10**9  # a header stamp in 2038, ns


def cli(*args: str) -> tuple[int, str, str]:
    """Run ``scorpio ARGS`` in-process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def info(path: Path) -> tuple[int, dict]:
    code, out, err = cli("info", str(path), "--json")
    assert code in (0, 3), err
    return code, json.loads(out)


def imu_rows(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """The IMU rows read (times, gyro y) and the read report."""
    chunks, rep = read_all(path)
    imu = [c for c in chunks if c.topic == "/imu/data"]
    t = np.concatenate([c.timestamp_ns for c in imu])
    gy = np.concatenate([c.columns["angular_velocity.y"] for c in imu])
    return t, gy, rep.to_dict()


def assert_intact(t: np.ndarray, gy: np.ndarray) -> None:
    """Every IMU row read is the one written: its time and value."""
    k = (t - T0) // IMU_PERIOD
    assert np.array_equal(t, T0 + k * IMU_PERIOD)
    np.testing.assert_array_equal(gy, imu_values(k)["gy"])


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("damage")


@pytest.fixture(scope="module")
def good(root: Path) -> Path:
    return write_bag(root / "good", "mcap")


@pytest.fixture(scope="module")
def good_db3(root: Path) -> Path:
    return write_bag(root / "good_db3", "sqlite3")


def test_undamaged_bag_is_complete(good: Path) -> None:
    code, j = info(good)
    assert code == 0 and not j["read"]["partial"] and j["frames"] == N + N_JS
    assert j["read"]["frames_dropped"] == 0


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("how", ["cut", "overwritten"])
def test_undecodable_cdr_counted_per_topic(root: Path, storage: str, how: str) -> None:
    """Every 7th IMU payload cut in half, or every 10th overwritten after its CDR
    header: the read is partial, the topic and count named, the good messages kept."""
    def damage(i: int, cdr: bytes) -> bytes:
        if how == "cut":
            return cdr[: len(cdr) // 2] if i % 7 == 3 else cdr
        return cdr[:4] + bytes(len(cdr) - 4) if i % 10 == 5 else cdr

    bad = len([i for i in range(N) if (i % 7 == 3 if how == "cut" else i % 10 == 5)])
    bag = write_bag(root / f"{how}_{storage}", storage, payload=damage)
    code, j = info(bag)
    assert code == 3 and j["frames"] == N - bad + N_JS
    assert j["read"]["dropped_reasons"] == {"undecodable cdr message on /imu/data": bad}
    assert f"/imu/data: {bad}" in j["read"]["broke_at"]
    t, gy, _ = imu_rows(bag)
    assert len(t) == N - bad
    assert_intact(t, gy)


def test_time_going_back_ends_the_topic(root: Path) -> None:
    """Header stamps jump back 4.5 s from the 200th IMU message on: reported as time
    going back (base.py, as for CSV and CAN text logs); the other topic is read whole."""
    bag = write_bag(root / "back", stamp=lambda i, t: t - 4_500_000_000 if i >= 200 else t)
    code, j = info(bag)
    assert code == 3 and "time goes back by 4.495 s" in j["read"]["broke_at"]
    assert "/imu/data, row 200" in j["read"]["broke_at"]
    assert j["read"]["dropped_reasons"] == {"rows after time goes back on /imu/data": 200}
    assert {r["topic"]: r["count"] for r in j["topics"]} == {"/imu/data": 200,
                                                            "/joint_states": N_JS}
    t, gy, _ = imu_rows(bag)
    assert len(t) == 200
    assert_intact(t, gy)


def test_interleaved_publishers_are_not_damage(root: Path) -> None:
    """Two publishers on one topic: every other header stamp lags by 50 ms (the stamps
    step back 50 ms each time the other node's message arrives). That is a normal
    recording, not time going back: complete, every message read."""
    bag = write_bag(root / "two_publishers",
                    stamp=lambda i, t: t - 50_000_000 if i % 2 else t)
    code, j = info(bag)
    assert code == 0 and not j["read"]["partial"], j["read"]
    assert {r["topic"]: r["count"] for r in j["topics"]}["/imu/data"] == N


def test_absurd_stamp_dropped_no_12_year_duration(root: Path, tmp_path: Path) -> None:
    """One header stamp in 2038: dropped and counted; ``info``'s duration and the
    reanalysis grid stay the bag's 2 s (no 12-year span, no out-of-memory)."""
    bag = write_bag(root / "y2038", stamp=lambda i, t: Y2038 if i == 150 else t)
    code, j = info(bag)
    assert code == 3 and j["duration_s"] < 2.1
    assert j["read"]["dropped_reasons"] == {"absurd header stamp on /imu/data": 1}
    assert "1 header stamps more than 3600 s off" in j["read"]["broke_at"]
    t, gy, _ = imu_rows(bag)
    assert len(t) == N - 1 and 150 not in (t - T0) // IMU_PERIOD
    assert_intact(t, gy)
    out = tmp_path / "re"
    code, _, err = cli("reanalyze", str(bag), "--signal-map", "ros2_imu", "--out", str(out))
    assert code == 3, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["partial"] is True


def test_mcap_concatenated_with_itself(good: Path, tmp_path: Path) -> None:
    raw = (good / "good.mcap").read_bytes()
    f = tmp_path / "twice.mcap"
    f.write_bytes(raw + raw)
    code, j = info(f)
    assert code == 3 and j["frames"] == N + N_JS  # the first copy, once
    assert f"{len(raw)} bytes after the end of the MCAP file" in j["read"]["broke_at"]


def _records(raw: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of an MCAP file's records."""
    out, pos = [], 8
    while pos + 9 <= len(raw) - 8:
        op, n = raw[pos], struct.unpack_from("<Q", raw, pos + 1)[0]
        out.append((pos, op, n))
        pos += 9 + n
    return out


def _flip(raw: bytes, opcode: int, which: int = 0) -> bytes:
    """``raw`` with one byte flipped in the middle of the ``which``-th record of
    ``opcode``."""
    pos, _, n = [r for r in _records(raw) if r[1] == opcode][which]
    b = bytearray(raw)
    b[pos + 9 + n // 2] ^= 0x10
    return bytes(b)


def with_crcs(src: Path, dst: Path, chunk_size: int = 16384) -> Path:
    """``src`` (rosbags' MCAP, whose chunk CRCs are 0) rewritten with the ``mcap``
    library's writer as ``ros2 bag record``'s MCAP writer does: chunk CRCs, and here
    small chunks so that a bag holds several."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo, chunk_size=chunk_size)
        w.start(profile="ros2", library="test")
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        for sch, ch, m in r.iter_messages():
            if sch.id not in sids:
                sids[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
            if ch.id not in cids:
                cids[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                 sids[sch.id], ch.metadata)
            w.add_message(cids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


def test_ros2_mcap_flipped_byte_in_chunk(good: Path, tmp_path: Path) -> None:
    """A byte flipped in the third chunk of a ROS 2 MCAP with CRCs: that chunk is
    skipped and counted, every other message read intact."""
    crc = with_crcs(good / "good.mcap", tmp_path / "crc.mcap")
    code, j = info(crc)
    assert code == 0 and j["frames"] == N + N_JS
    raw = crc.read_bytes()
    assert len([r for r in _records(raw) if r[1] == 0x06]) >= 4
    f = tmp_path / "flip.mcap"
    f.write_bytes(_flip(raw, 0x06, 2))
    code, j = info(f)
    assert code == 3 and "chunk damaged" in j["read"]["broke_at"]
    lost = j["read"]["dropped_reasons"]["messages in a damaged chunk"]
    assert 0 < lost < N and j["frames"] == N + N_JS - lost
    t, gy, _ = imu_rows(f)
    assert_intact(t, gy)
    assert t[0] == T0 and t[-1] == T0 + (N - 1) * IMU_PERIOD  # chunks before and after


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.9])
def test_cut_mcap_salvaged(good: Path, tmp_path: Path, fraction: float) -> None:
    raw = (good / "good.mcap").read_bytes()
    f = tmp_path / "cut.mcap"
    f.write_bytes(raw[: int(len(raw) * fraction)])
    code, j = info(f)
    assert code == 3 and "file ends before the footer" in j["read"]["broke_at"]
    t, gy, _ = imu_rows(f)
    # the messages before the cut, in order and intact: at least the fraction's share
    # but for the last few bytes' worth
    assert fraction * N - 10 < len(t) <= N
    assert np.array_equal(t, T0 + np.arange(len(t)) * IMU_PERIOD)
    assert_intact(t, gy)


def test_cut_db3_salvaged(good_db3: Path, tmp_path: Path) -> None:
    raw = (good_db3 / "good_db3.db3").read_bytes()
    f = tmp_path / "cut.db3"
    f.write_bytes(raw[: len(raw) // 2])
    code, j = info(f)
    assert code == 3 and "malformed" in j["read"]["broke_at"]
    t, gy, _ = imu_rows(f)
    assert 0.3 * N < len(t) < N
    assert np.array_equal(t, T0 + np.arange(len(t)) * IMU_PERIOD)
    assert_intact(t, gy)
    assert f.read_bytes() == raw[: len(raw) // 2]  # the user's file untouched


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_metadata_counts_checked(good: Path, good_db3: Path, storage: str,
                                 tmp_path: Path) -> None:
    """``metadata.yaml`` declaring 10 more IMU messages than stored: a shortfall."""
    src = good if storage == "mcap" else good_db3
    bag = tmp_path / "bag"
    shutil.copytree(src, bag)
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    old = f"- message_count: {N}\n    topic_metadata:\n      name: /imu/data\n"
    assert old in text
    meta.write_text(text.replace(old, old.replace(str(N), str(N + 10))))
    code, j = info(bag)
    assert code == 3 and "/imu/data: 10 missing" in j["read"]["broke_at"]
    assert j["frames"] == N + N_JS


@pytest.fixture(scope="module")
def run_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's own ``log.mcap`` of a 3 s run (several chunks)."""
    from scorpio.pipeline.sim.runner import simulate

    out = tmp_path_factory.mktemp("run") / "stand"
    simulate("stand", "pid", seed=1, overrides={"duration": 3.0}, out=out, compute=False)
    return out / "log.mcap"


@pytest.mark.parametrize("region", ["chunk", "message index"])
def test_own_mcap_flipped_byte(run_mcap: Path, tmp_path: Path, region: str) -> None:
    """A byte flipped in the second chunk (its CRC fails: skipped, the others read) or in
    a message index (checked against its chunk's messages; ``data_section_crc`` is 0)."""
    raw = run_mcap.read_bytes()
    ref, rep0 = read_all(run_mcap)
    assert not rep0.partial
    total = sum(len(c) for c in ref)
    assert len([r for r in _records(raw) if r[1] == 0x06]) >= 2
    f = tmp_path / "log.mcap"
    f.write_bytes(_flip(raw, 0x06 if region == "chunk" else 0x07, 1))
    code, j = info(f)
    assert code == 3
    if region == "chunk":
        assert "chunk damaged" in j["read"]["broke_at"]
        lost = j["read"]["dropped_reasons"]["messages in a damaged chunk"]
        assert 0 < lost < total and j["frames"] == total - lost
    else:
        assert "message index" in j["read"]["broke_at"] and j["frames"] == total
