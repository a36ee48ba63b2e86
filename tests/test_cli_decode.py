"""``scorpio decode LOG --dbc FILE --out DIR``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from real_data import REAL
from test_io_common import make_messages, write_can

from scorpio.pipeline.cli.app import main
from scorpio.pipeline.logs.decode import load_dbc
from scorpio.pipeline.output import MARKER


def _run(argv: list[str]) -> int:
    try:
        main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def test_decode_real_mf4(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    code = _run(["decode", str(REAL / "gnss_imu.MF4"), "--dbc", str(REAL / "gnss.dbc"),
                 "--out", str(out), "--chunk-frames", "1000"])
    assert code == 0
    text = capsys.readouterr().out
    assert "5588 frames" in text and "9 messages" in text and "512 frames of 3 unknown" in text
    files = sorted(p.name for p in out.iterdir() if p.name != ".scorpio-output")
    assert "gnss_imu_0x9.parquet" in files and len(files) == 9  # no temporary names left
    imu = pd.read_parquet(out / "gnss_imu_0x9.parquet")
    assert len(imu) == 4724 and imu.columns[0] == "timestamp_ns"
    assert imu["timestamp_ns"].is_monotonic_increasing
    db = load_dbc(REAL / "gnss.dbc")
    msg = db.get_message_by_frame_id(9)
    assert list(imu.columns[1:]) == [s.name for s in msg.signals]
    schema = pq.read_schema(out / "gnss_imu_0x9.parquet")
    assert schema.field("AccelerationX").metadata[b"unit"] == b"m/s^2"
    assert schema.metadata[b"frame_id"] == b"0x9"


def test_decode_partial_log_exits_3(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    dbc = tmp_path / "t.dbc"
    dbc.write_text('VERSION ""\nBS_:\nBU_: A\nBO_ 291 M: 2 A\n SG_ s : 0|16@1+ (1,0) [0|0] "" A\n')
    msgs = [m for m in make_messages(8000, seed=2)]
    for m in msgs:
        m.arbitration_id, m.is_extended_id, m.dlc, m.data = 291, False, 2, bytearray(m.data[:2]
                                                                                   .ljust(2, b"\0"))
    log = write_can(tmp_path / "x.blf", msgs)
    cut = tmp_path / "cut.blf"
    cut.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    out = tmp_path / "out"
    code = _run(["decode", str(cut), "--dbc", str(dbc), "--out", str(out)])
    assert code == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "damaged log" in err
    df = pd.read_parquet(out / "M.parquet")
    assert 0 < len(df) < 8000
    want = np.array([int.from_bytes(bytes(m.data), "little") for m in msgs[: len(df)]])
    assert (df["s"].to_numpy() == want).all()


def test_decode_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "x.xyz"
    bad.write_text("hello")
    assert _run(["decode", str(bad), "--dbc", str(REAL / "gnss.dbc"), "--out",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "unknown log suffix" in err
    empty = tmp_path / "e.blf"
    empty.write_bytes(b"")
    assert _run(["decode", str(empty), "--dbc", str(REAL / "gnss.dbc"), "--out",
                 str(tmp_path)]) == 2
    assert "empty file" in capsys.readouterr().err
    assert _run(["decode", str(REAL / "gnss_imu.MF4"), "--dbc", str(tmp_path / "no.dbc"),
                 "--out", str(tmp_path)]) == 2
    assert "DBC file not found" in capsys.readouterr().err


def _imu_log(tmp_path: Path, extra_short: int = 0) -> Path:
    """IMU_Accel (0x101) and IMU_Gyro (0x102) of data/scorpio.dbc every 5 ms for 1 s, and
    ``extra_short`` frames of ID 0x101 with 4 bytes (another device on the same ID)."""
    import can

    msgs = []
    for k in range(200):
        for fid in (0x101, 0x102):
            msgs.append(can.Message(timestamp=1.765e9 + k * 0.005, arbitration_id=fid,
                                    is_extended_id=False, dlc=8,
                                    data=bytes([k % 256, 0, 1, 0, 2, 0, k % 256, 0]),
                                    channel=0))
    for k in range(extra_short):
        msgs.append(can.Message(timestamp=1.765e9 + 1.0 + k * 0.001, arbitration_id=0x101,
                                is_extended_id=False, dlc=4, data=bytes(4), channel=0))
    return write_can(tmp_path / "imu.blf", msgs)


def test_decode_csv_signals_and_time_cut(tmp_path: Path) -> None:
    from scorpio.data import SCORPIO_DBC

    log = _imu_log(tmp_path)
    out = tmp_path / "out"
    code = _run(["decode", str(log), "--dbc", str(SCORPIO_DBC), "--out", str(out),
                 "--format", "csv", "--signals", "ImuAccX,IMU_Gyro.ImuGyroY",
                 "--start", "0.0975", "--stop", "0.4975"])
    assert code == 0
    # the output-policy marker, then one file per decoded message
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "IMU_Accel.csv", "IMU_Gyro.csv"]
    acc = pd.read_csv(out / "IMU_Accel.csv")
    assert list(acc.columns) == ["timestamp_ns", "ImuAccX"]
    t = (acc["timestamp_ns"] - round(1.765e9 * 1e9)) / 1e9
    assert len(acc) == 80 and t.min() == pytest.approx(0.1, abs=1e-6)
    assert t.max() == pytest.approx(0.495, abs=1e-6)
    assert list(pd.read_csv(out / "IMU_Gyro.csv").columns) == ["timestamp_ns", "ImuGyroY"]


def test_decode_without_dbc_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log = _imu_log(tmp_path)
    assert _run(["decode", str(log), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "--dbc" in err
    assert not (tmp_path / "o").exists()
    assert _run(["decode", str(log), "--dbc", str(log.with_suffix(".dbc")), "--signals",
                 "Nope", "--out", str(tmp_path / "o")]) == 2


def test_decode_warns_wrong_dbc_and_collision(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    from scorpio.data import SCORPIO_DBC

    dbc = tmp_path / "other.dbc"
    dbc.write_text('VERSION ""\nBS_:\nBU_: A\nBO_ 1911 M: 2 A\n SG_ s : 0|16@1+ (1,0) [0|0] "" A\n')
    log = _imu_log(tmp_path)
    assert _run(["decode", str(log), "--dbc", str(dbc), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "no frame of 400 decoded" in err and "wrong DBC" in err
    assert _run(["decode", str(log), "--dbc", str(dbc), "--out", str(tmp_path / "b"),
                 "--strict"]) == 3
    assert "error:" in capsys.readouterr().err
    # 600 frames of 0x101 with 4 bytes: IMU_Accel is 8 bytes long in the DBC
    log = _imu_log(tmp_path, extra_short=600)
    assert _run(["decode", str(log), "--dbc", str(SCORPIO_DBC), "--out", str(tmp_path / "c"),
                 "--strict"]) == 3
    err = capsys.readouterr().err
    assert "600 frames shorter than their message" in err and "0x101 of IMU_Accel" in err
    assert "ID collision" in err
    # a log the DBC fits: no warning
    log = _imu_log(tmp_path)
    assert _run(["decode", str(log), "--dbc", str(SCORPIO_DBC), "--out", str(tmp_path / "d"),
                 "--strict"]) == 0
    assert capsys.readouterr().err == ""
