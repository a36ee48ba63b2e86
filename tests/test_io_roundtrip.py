"""Round trips: write with python-can's / mcap's / pandas' writers, read with ours."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest
from real_data import REAL
from test_io_common import CAN_WRITERS, TS_TOLERANCE_NS, frames_of, make_messages, write_can

from scorpio.pipeline.logs.readers import CanChunk, open_log, read_all

REAL_MF4 = REAL / "gnss_imu.MF4"


def _check_same(chunk: CanChunk, msgs: list[can.Message], tol_ns: int) -> None:
    assert len(chunk) == len(msgs)
    assert chunk.arbitration_id.tolist() == [m.arbitration_id for m in msgs]
    assert chunk.is_extended.tolist() == [m.is_extended_id for m in msgs]
    assert chunk.length.tolist() == [len(m.data) for m in msgs]
    for i, m in enumerate(msgs):
        assert bytes(chunk.data[i, : chunk.length[i]]) == bytes(m.data), i
        assert not chunk.data[i, chunk.length[i]:].any()
    want = np.array([round(m.timestamp * 1e9) for m in msgs], dtype=np.int64)
    assert np.abs(chunk.timestamps_ns - want).max() <= tol_ns


@pytest.mark.parametrize("suffix", sorted(CAN_WRITERS))
def test_can_round_trip(tmp_path: Path, suffix: str) -> None:
    msgs = make_messages(3000, seed=sum(map(ord, suffix)))
    path = write_can(tmp_path / f"log{suffix}", msgs)
    chunk, report = frames_of(path, chunk_frames=700)  # several chunks
    assert not report.partial, report.broke_at
    assert report.frames_read == len(msgs) and report.frames_dropped == 0
    _check_same(chunk, msgs, TS_TOLERANCE_NS[suffix])


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".mf4"])
def test_can_fd_round_trip(tmp_path: Path, suffix: str) -> None:
    msgs = make_messages(600, seed=7, fd=True)
    chunk, report = frames_of(write_can(tmp_path / f"fd{suffix}", msgs))
    assert not report.partial, report.broke_at
    assert chunk.data.shape[1] == 64
    _check_same(chunk, msgs, TS_TOLERANCE_NS[suffix])


def test_chunks_are_bounded(tmp_path: Path) -> None:
    path = write_can(tmp_path / "x.blf", make_messages(2500))
    sizes = [len(c) for c in open_log(path, chunk_frames=1000)]
    assert sizes == [1000, 1000, 500]


def test_real_mf4_matches_python_can() -> None:
    chunk, report = frames_of(REAL_MF4)
    ref = list(can.LogReader(str(REAL_MF4)))
    assert report.frames_read == len(ref) == 5588 and not report.partial
    _check_same(chunk, ref, 1000)


# ------------------------------------------------------------------------------- MCAP


def write_mcap(path: Path, n: int = 500) -> None:
    """JSON messages on two topics (one nested) and a protobuf topic (unknown)."""
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        schema = json.dumps({"type": "object", "properties": {
            "acc_x": {"type": "number"}, "gyro_y": {"type": "number"},
            "n": {"type": "integer"}, "ok": {"type": "boolean"}}}).encode()
        sid = w.register_schema("scorpio.Imu", "jsonschema", schema)
        imu = w.register_channel("/imu", "json", sid)
        nested = w.register_channel("/nested", "json", sid)
        psid = w.register_schema("foo.Bar", "protobuf", b"\x00\x01")
        proto = w.register_channel("/proto", "protobuf", psid)
        for i in range(n):
            t = 1_000_000_000 + i * 5_000_000
            w.add_message(imu, log_time=t, publish_time=t, data=json.dumps(
                {"acc_x": 0.5 * i, "gyro_y": -0.25 * i, "n": i, "ok": i % 2 == 0,
                 "label": "x"}).encode())
            if i % 5 == 0:
                w.add_message(nested, log_time=t, publish_time=t, data=json.dumps(
                    {"a": {"b": i}, "q": [1.0, 2.0 * i]}).encode())
            if i % 2 == 0:
                w.add_message(proto, log_time=t, publish_time=t, data=b"\x08\x01")
        w.finish()


def test_mcap_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    write_mcap(path)
    chunks, report = read_all(path, chunk_frames=128)
    assert not report.partial, report.broke_at
    assert report.unknown_encodings == {"protobuf": 250}
    imu = [c for c in chunks if c.topic == "/imu"]
    assert max(len(c) for c in imu) <= 128
    ts = np.concatenate([c.timestamp_ns for c in imu])
    acc = np.concatenate([c.columns["acc_x"] for c in imu])
    n = np.concatenate([c.columns["n"] for c in imu])
    ok = np.concatenate([c.columns["ok"] for c in imu])
    assert (ts == 1_000_000_000 + np.arange(500) * 5_000_000).all()
    assert (acc == 0.5 * np.arange(500)).all() and n.dtype == np.int64
    assert ok.dtype == bool and ok[0] and not ok[1]
    assert "label" not in imu[0].columns
    nested = [c for c in chunks if c.topic == "/nested"]
    assert set(nested[0].columns) == {"a.b", "q.0", "q.1"}
    assert sum(len(c) for c in nested) == 100


def test_project_mcap_writer_round_trip(tmp_path: Path) -> None:
    from scorpio.pipeline.logs.writers import mcap_writer as mw

    k = np.arange(400)
    ts = pd.DataFrame({"t": k * 0.005, "acc_x": np.sin(k / 50.0), "acc_z": 9.8 + 0 * k,
                       "gyro_y": np.cos(k / 30.0), "gyro_z": 0.01 * k,
                       "enc_left": k * 3, "enc_right": -k, "heading": 0.001 * k,
                       "i_ref_left": 0.1 * k, "i_ref_right": -0.1 * k})
    path = tmp_path / "log.mcap"
    mw.write_mcap(path, ts, [], {"status": "complete"})
    chunks, report = read_all(path)
    assert not report.partial, report.broke_at
    imu = [c for c in chunks if c.topic == "/imu"]
    acc = np.concatenate([c.columns["acc_x"] for c in imu])
    np.testing.assert_allclose(acc, ts["acc_x"].to_numpy(), rtol=1e-14, atol=1e-300)


# ------------------------------------------------------------------------------- CSV


def test_csv_table_round_trip(tmp_path: Path) -> None:
    k = np.arange(1000)
    df = pd.DataFrame({"t": k * 0.005, "acc_x": np.sin(k / 10), "gyro_y": k * 1e-3,
                       "enc_left": k * 7, "fallen": k > 900})
    path = tmp_path / "imu.csv"
    df.to_csv(path, index=False, float_format="%.17g")
    chunks, report = read_all(path, chunk_frames=300)
    assert not report.partial, report.broke_at
    assert report.format == "csv-table" and [len(c) for c in chunks] == [300, 300, 300, 100]
    cols = {name: np.concatenate([c.columns[name] for c in chunks]) for name in df.columns}
    ts = np.concatenate([c.timestamp_ns for c in chunks])
    assert (ts == k * 5_000_000).all()
    for name in df.columns:
        assert (cols[name] == df[name].to_numpy()).all(), name
    assert cols["fallen"].dtype == bool


def test_csv_timestamp_ns_column(tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    path.write_text("timestamp_ns,acc_x\n1700000000000000001,1.5\n1700000000005000001,2.5\n")
    chunks, _ = read_all(path)
    assert chunks[0].timestamp_ns.tolist() == [1700000000000000001, 1700000000005000001]


def test_can_csv_told_apart_by_header(tmp_path: Path) -> None:
    path = write_can(tmp_path / "can.csv", make_messages(10))
    reader = open_log(path)
    assert reader.format == "can-csv" and reader.kind == "can"


def _blf_chunks(path: Path, chunk_frames: int) -> list[CanChunk]:
    chunks, rep = read_all(path, chunk_frames=chunk_frames)
    return chunks, rep


@pytest.mark.parametrize("chunk_frames", [777, 65536])
def test_blf_columnar_runs_equal_per_object_parser(tmp_path: Path, chunk_frames: int,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The columnar reading of classic CAN runs gives the per-object parser's chunks,
    field for field and with the same boundaries: a log mixing classic frames (standard,
    extended, remote, short DLC) with CAN FD frames and error frames, in many
    containers, and the project's own BLF (ns timestamps)."""
    from scorpio.pipeline.logs.readers import blf

    rng = np.random.default_rng(5)
    msgs = make_messages(6000, seed=11)
    for i, m in enumerate(msgs):
        if i % 97 == 0:
            m.is_remote_frame, m.data, m.dlc = True, bytearray(), int(rng.integers(0, 9))
        elif i % 13 == 0:
            m.dlc = int(rng.integers(0, 8))
            m.data = m.data[: m.dlc]
    fd = make_messages(900, seed=3, fd=True)
    mixed = sorted(msgs + fd[::3], key=lambda m: m.timestamp)
    mixed.insert(2500, can.Message(timestamp=mixed[2500].timestamp, is_error_frame=True,
                                   channel=0))
    logs = [write_can(tmp_path / "mixed.blf", mixed)]
    from scorpio.pipeline.sim.runner import simulate

    run = simulate("stand", "pid", seed=1, overrides={"duration": 1.0}, out=tmp_path / "run",
                   logs="all", can_format="blf", compute=False)
    logs.append(Path(run.path) / "can.blf")
    for log in logs:
        fast, rep_fast = _blf_chunks(log, chunk_frames)
        monkeypatch.setattr(blf, "_CAN_RECORDS", {})
        slow, rep_slow = _blf_chunks(log, chunk_frames)
        monkeypatch.undo()
        assert rep_fast.to_dict() == rep_slow.to_dict()
        assert [len(c) for c in fast] == [len(c) for c in slow]
        for a, b in zip(fast, slow, strict=True):
            for f in ("timestamps_ns", "arbitration_id", "is_extended", "dlc", "length",
                      "data", "channel", "is_remote"):
                x, y = getattr(a, f), getattr(b, f)
                assert x.dtype == y.dtype and x.shape == y.shape, f
                np.testing.assert_array_equal(x, y, err_msg=f)
    assert rep_fast.frames_read > 1000
