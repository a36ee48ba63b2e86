"""``scorpio info LOG [--dbc FILE] [--json]``: IDs, counts, rates, DLCs of any log."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from test_cli_decode import _run
from test_io_common import write_can

from scorpio.data import SCORPIO_DBC
from scorpio.pipeline.logs.info import log_info

T0 = 1_765_000_000.0


def _candump(path: Path, n_ids: int = 180, frames: int = 3600) -> Path:
    """A capture of ``n_ids`` IDs sent round-robin every 0.5 ms: each ID at 2000/n_ids Hz,
    the last ID with DLC 4 (the others 8)."""
    lines = []
    for k in range(frames):
        fid = 0x100 + k % n_ids
        data = "11223344" if fid == 0x100 + n_ids - 1 else f"{k % 256:02X}11223344556677"
        lines.append(f"({T0 + k * 0.0005:.6f}) can0 {fid:03X}#{data}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_candump_without_dbc_lists_every_id(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    log = _candump(tmp_path / "capture.log")
    assert _run(["info", str(log)]) == 0
    text = capsys.readouterr().out
    assert "candump, 3600 frames, 1.800 s, 180 IDs" in text
    rows = [line.split() for line in text.splitlines()[2:]]
    assert len(rows) == 180 and rows[0][0] == "0x100" and rows[-1][0] == "0x1B3"
    assert rows[0][1] == "20" and float(rows[0][2]) == pytest.approx(1 / 0.09, abs=0.01)
    assert rows[-1][3] == "4"
    info = log_info(log)
    first = info["ids"][1]
    assert first["first_s"] == pytest.approx(0.0005) and first["last_s"] == pytest.approx(
        0.0005 + 19 * 0.09)


def test_dbc_names_messages_and_unknown_ids(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    msgs = []
    for k in range(300):
        fid = (0x101, 0x102, 0x7AB)[k % 3]
        msgs.append(can.Message(timestamp=T0 + k * 0.005, arbitration_id=fid,
                                is_extended_id=False, dlc=8, data=bytes(8), channel=0))
    msgs.append(can.Message(timestamp=T0 + 2.0, arbitration_id=0x18FF0001,
                            is_extended_id=True, dlc=3, data=bytes(3), channel=0))
    log = write_can(tmp_path / "bus.blf", msgs)
    assert _run(["info", str(log), "--dbc", str(SCORPIO_DBC), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "blf" and info["frames"] == 301
    by_id = {r["id"]: r for r in info["ids"]}
    assert by_id["0x101"]["message"] == "IMU_Accel" and "ImuAccX" in by_id["0x101"]["signals"]
    assert by_id["0x101"]["count"] == 100 and by_id["0x101"]["rate_hz"] == pytest.approx(
        1 / 0.015, rel=1e-6)
    assert info["unknown_ids"] == ["0x7AB", "0x18FF0001x"]
    assert by_id["0x18FF0001x"]["rate_hz"] is None  # one frame: no rate (JSON null)
    assert "MotorCmd" in info["dbc_messages_absent"]
    assert _run(["info", str(log), "--dbc", str(SCORPIO_DBC)]) == 0
    text = capsys.readouterr().out
    assert "IMU_Accel (ImuAccX" in text and "IDs not in the DBC: 2 (0x7AB, 0x18FF0001x)" in text


def test_tables_list_topics(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from test_ros2 import N, write_bag

    bag = write_bag(tmp_path / "bag", "sqlite3")
    info = log_info(bag)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/imu/data"]["type"] == "sensor_msgs/msg/Imu"
    assert topics["/imu/data"]["count"] == N
    assert topics["/imu/data"]["rate_hz"] == pytest.approx(200.0)
    assert topics["/joint_states"]["rate_hz"] == pytest.approx(50.0)
    assert "angular_velocity.y" in topics["/imu/data"]["fields"]
    phone = Path(__file__).parent / "data" / "phone_imu.csv"
    assert _run(["info", str(phone)]) == 0
    assert "csv-table, 1200 messages, 5.995 s" in capsys.readouterr().out


def test_damaged_and_unreadable(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log = _candump(tmp_path / "c.log", frames=100)
    cut = tmp_path / "cut.log"
    cut.write_bytes(log.read_bytes()[:-7])
    assert _run(["info", str(cut)]) == 3
    assert "PARTIAL" in capsys.readouterr().out
    bad = tmp_path / "x.blf"
    bad.write_bytes(b"hello world")
    assert _run(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_info_with_a_signal_map_lists_the_channels(capsys: pytest.CaptureFixture) -> None:
    data = Path(__file__).parent / "data"
    assert _run(["info", str(data / "phone_imu.csv"), "--signal-map",
                 str(data / "phone_imu.toml"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    chans = {c["channel"]: c for c in info["channels"]}
    assert chans["gyro_y"]["unit"] == "rad/s" and chans["gyro_y"]["count"] == 1200
    assert chans["acc_z"]["from"] == "Accelerometer Z (g)"
    assert 9.7 < chans["acc_z"]["max"] < 10.5  # g -> m/s^2
    assert chans["gyro_y"]["rate_hz"] == pytest.approx(200, rel=0.01)


def test_info_of_an_unknown_suffix_says_how_to_read_it(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    log = tmp_path / "robot.txt"
    log.write_text("0.000 1.0 2.0\n0.002 1.1 2.1\n")
    assert _run(["info", str(log)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "robot.txt" in err
    assert 'signal map with source = "csv"' in err and "docs/logs_reading.md" in err
