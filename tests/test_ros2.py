"""ROS 2 bags (rosbag2, MCAP and SQLite3 storage, CDR) written by rosbags' own writer,
read through the pipeline's reader interface and the shipped ``ros2_imu`` map."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from scorpio.errors import ConfigError, LogFormatError
from scorpio.pipeline.logs.readers import open_log, read_all
from scorpio.pipeline.logs.readers.mcap_reader import McapReader
from scorpio.pipeline.logs.readers.ros2 import Ros2McapReader, Ros2Reader, is_ros2_mcap
from scorpio.pipeline.logs.signal_map import load_channels, load_signal_map

rosbags = pytest.importorskip("rosbags")

T0 = 1_765_000_000_000_000_000  # ns since the epoch
IMU_PERIOD = 5_000_000
N = 400  # 2 s at 200 Hz
CPR_PER_RAD = 4096 / (2 * math.pi)


def imu_values(k: np.ndarray) -> dict[str, np.ndarray]:
    """The IMU's true pitch motion: a 0.5 Hz, 0.05 rad oscillation about 0.01 rad."""
    t = k * IMU_PERIOD / 1e9
    theta = 0.01 + 0.05 * np.sin(2 * math.pi * 0.5 * t)
    omega = 0.05 * 2 * math.pi * 0.5 * np.cos(2 * math.pi * 0.5 * t)
    return {"ax": -9.80665 * np.sin(theta), "az": 9.80665 * np.cos(theta), "gy": omega}


def write_bag(path: Path, storage: str = "mcap", joints: bool = True,
              stamp: Callable[[int, int], int] | None = None,
              payload: Callable[[int, bytes], bytes] | None = None) -> Path:
    """A rosbag2 bag like a robot records: IMU at 200 Hz, joint states at 50 Hz.

    The header stamps are the measurement times; the bag's receive times lag them by
    1.5 ms (transport), so a reader that uses the receive time is caught. ``stamp(i,
    t)`` gives the header stamp of IMU message ``i`` (true time ``t`` ns) and
    ``payload(i, cdr)`` its CDR bytes as stored, to write damaged bags.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Imu = ts.types["sensor_msgs/msg/Imu"]
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Quat = ts.types["geometry_msgs/msg/Quaternion"]
    Vec = ts.types["geometry_msgs/msg/Vector3"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    k = np.arange(N)
    v = imu_values(k)
    with Writer(path, version=9, storage_plugin=plugin) as w:
        imu = w.add_connection("/imu/data", Imu.__msgtype__, typestore=ts)
        js = w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts) \
            if joints else None
        for i in range(N):
            t = T0 + i * IMU_PERIOD
            st = t if stamp is None else stamp(i, t)
            hdr = Header(Time(st // 10**9, st % 10**9), "imu_link")
            msg = Imu(hdr, Quat(0.0, 0.0, 0.0, 1.0), np.zeros(9),
                      Vec(0.001, float(v["gy"][i]), -0.002), np.zeros(9),
                      Vec(float(v["ax"][i]), 0.0, float(v["az"][i])), np.zeros(9))
            cdr = bytes(ts.serialize_cdr(msg, Imu.__msgtype__))
            w.write(imu, t + 1_500_000, cdr if payload is None else payload(i, cdr))
            if js is not None and i % 4 == 0:
                angle = 0.5 * i * IMU_PERIOD / 1e9  # rad, the wheels roll slowly
                # the joints in a different order than the map's names suggest
                m = JointState(Header(Time(t // 10**9, t % 10**9), "base"),
                               ["right_wheel_joint", "left_wheel_joint"],
                               np.array([angle * 1.01, angle]), np.array([0.5, 0.5]),
                               np.zeros(2))
                w.write(js, t + 2_000_000, ts.serialize_cdr(m, JointState.__msgtype__))
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    mc = write_bag(root / "robot_mcap", "mcap")
    db = write_bag(root / "robot_db3", "sqlite3")
    imu_only = write_bag(root / "imu_only", "mcap", joints=False)
    return {"dir": mc, "mcap": mc / "robot_mcap.mcap", "db3": db / "robot_db3.db3",
            "db3dir": db, "imu_only": imu_only}


@pytest.mark.parametrize("kind", ["dir", "mcap", "db3", "db3dir"])
def test_reader_reads_every_storage(bags: dict[str, Path], kind: str) -> None:
    reader = open_log(bags[kind])
    assert isinstance(reader, Ros2McapReader if kind == "mcap" else Ros2Reader)
    assert reader.topics["/imu/data"] == {"type": "sensor_msgs/msg/Imu", "count": N}
    with reader:
        chunks = list(reader)
    imu = [c for c in chunks if c.topic == "/imu/data"]
    assert sum(len(c) for c in imu) == N
    c = imu[0]
    # header stamp, not the receive time 1.5 ms later
    assert c.timestamp_ns[0] == T0 and c.timestamp_ns[1] == T0 + IMU_PERIOD
    np.testing.assert_array_equal(c.columns["angular_velocity.y"],
                                  imu_values(np.arange(len(c)))["gy"])
    js = next(c for c in chunks if c.topic == "/joint_states")
    np.testing.assert_array_equal(js.columns["position.left_wheel_joint"],
                                  js.columns["position.1"])
    assert reader.report.frames_read == N + N // 4 and not reader.report.partial


def test_shipped_map_channels(bags: dict[str, Path]) -> None:
    smap = load_signal_map("ros2_imu")
    assert smap.source == "ros2" and smap.channels["gyro_y"].unit == "rad/s"
    data = load_channels(bags["mcap"], smap)
    t, gy = data.channels["gyro_y"]
    assert len(t) == N and t[0] == T0
    np.testing.assert_array_equal(gy, imu_values(np.arange(N))["gy"])
    tl, el = data.channels["enc_left"]
    _, er = data.channels["enc_right"]
    assert len(tl) == N // 4
    # by joint name, not position: right = 1.01 x left
    np.testing.assert_allclose(er[1:] / el[1:], 1.01)
    np.testing.assert_allclose(el[-1], 0.5 * (N - 4) * IMU_PERIOD / 1e9 * CPR_PER_RAD)


def test_imu_only_bag_skips_optional_wheels(bags: dict[str, Path]) -> None:
    data = load_channels(bags["imu_only"], "ros2_imu")
    assert "gyro_y" in data.channels and "enc_left" not in data.channels


def test_missing_topic_is_named(bags: dict[str, Path], tmp_path: Path) -> None:
    text = (Path(load_signal_map("ros2_imu").path).read_text()
            .replace('"/imu/data"', '"/imu/raw"'))
    p = tmp_path / "m.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match="topic '/imu/raw' is not in the log"):
        load_channels(bags["dir"], p)
    with pytest.raises(ConfigError, match="map source is 'ros2'"):
        load_channels(Path(__file__).parent / "data" / "phone_imu.csv", "ros2_imu")


def test_project_mcap_is_not_ros2(tmp_path: Path, bags: dict[str, Path]) -> None:
    from mcap.writer import Writer

    p = tmp_path / "own.mcap"
    with p.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="test")
        sid = w.register_schema("imu", "jsonschema", b"{}")
        cid = w.register_channel("/imu", "json", sid)
        w.add_message(cid, log_time=5, publish_time=5, data=json.dumps({"a": 1}).encode())
        w.finish()
    assert not is_ros2_mcap(p) and is_ros2_mcap(bags["mcap"])
    assert isinstance(open_log(p), McapReader)


def test_not_a_bag(tmp_path: Path) -> None:
    d = tmp_path / "emptydir"
    d.mkdir()
    with pytest.raises(LogFormatError):
        open_log(d)
    f = tmp_path / "x.db3"
    f.write_bytes(b"not sqlite at all" * 10)
    with pytest.raises(LogFormatError, match="x.db3: not a ros2 log"):
        read_all(f)


@pytest.mark.parametrize("kind", ["dir", "db3"])
def test_reanalyze_bag_same_as_any_log(bags: dict[str, Path], kind: str,
                                       tmp_path: Path) -> None:
    """The bag's IMU reanalysed through ros2_imu gives the same estimates as the same
    samples in a CSV table, and tracks the true pitch."""
    import pandas as pd

    from scorpio.pipeline.cli.app import main
    from scorpio.pipeline.reanalysis import reanalyze

    res = reanalyze(bags[kind], signal_map="ros2_imu")
    assert res.source.kind == "ros2"
    v = imu_values(np.arange(N))
    t = np.arange(N) * IMU_PERIOD
    csv = tmp_path / "same.csv"
    pd.DataFrame({"timestamp_ns": T0 + t, "acc_x": v["ax"], "acc_z": v["az"],
                  "gyro_y": v["gy"], "gyro_z": -0.002}).to_csv(csv, index=False,
                                                              float_format="%.17g")
    ref = reanalyze(csv)
    np.testing.assert_array_equal(res.frame["theta_off"].to_numpy(),
                                  ref.frame["theta_off"].to_numpy())
    truth = 0.01 + 0.05 * np.sin(2 * math.pi * 0.5 * res.frame["t"].to_numpy())
    assert np.abs(res.frame["theta_off"].to_numpy() - truth)[100:].max() < 2e-3
    out = tmp_path / "re"
    try:
        main(["reanalyze", str(bags[kind]), "--signal-map", "ros2_imu", "--out", str(out)])
    except SystemExit as exc:
        assert not exc.code
    assert (out / "metrics.json").is_file() and (out / "report.md").is_file()


def test_set_map_overrides(bags: dict[str, Path], tmp_path: Path) -> None:
    """``--set map.…``: another topic for every channel reading it, another field."""
    from scorpio.pipeline.reanalysis import reanalyze

    smap = load_signal_map("ros2_imu", {"topic./imu/data": "/robot/imu",
                                        "enc_left.field": "position.0"})
    assert {c.source for c in smap.channels.values()} == {"/robot/imu", "/joint_states"}
    assert smap.channels["enc_left"].field == "position.0"
    with pytest.raises(ConfigError, match="no channel of .* reads topic '/nope'"):
        load_signal_map("ros2_imu", {"topic./nope": "/x"})
    with pytest.raises(ConfigError, match="'wheel' is not a channel"):
        load_signal_map("ros2_imu", {"wheel.field": "x"})
    with pytest.raises(ConfigError, match="topic '/robot/imu' is not in the log"):
        reanalyze(bags["dir"], signal_map="ros2_imu",
                  overrides=["map.topic./imu/data=/robot/imu"])
    res = reanalyze(bags["dir"], signal_map="ros2_imu",
                    overrides=["map.enc_left.field=position.right_wheel_joint"])
    np.testing.assert_array_equal(res.frame["enc_left"], res.frame["enc_right"])
