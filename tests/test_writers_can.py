"""CAN logs: every frame decodes with cantools and data/scorpio.dbc and matches the run."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import can
import cantools
import numpy as np
import pandas as pd
import pytest

from scorpio.data import SCORPIO_DBC
from scorpio.fmu.variables import default_parameters
from scorpio.pipeline.logs.readers import read_all
from scorpio.pipeline.logs.writers import DEFAULT_START_EPOCH, can_writer
from scorpio.pipeline.logs.writers._synthetic import synthetic_timeseries
from scorpio.pipeline.logs.writers.can_writer import FRAME_SLOT_S, write_can

EPOCH = DEFAULT_START_EPOCH
N = 1200  # 6 s of 5 ms rows
DT = 0.005

# message -> {signal: timeseries column}; the rest are checked by formula below
DIRECT = {
    "IMU_Accel": {"ImuAccX": "acc_x", "ImuAccZ": "acc_z"},
    "IMU_Gyro": {"ImuGyroY": "gyro_y", "ImuGyroZ": "gyro_z"},
    "MotorCmd": {"IRefLeft": "i_ref_left", "IRefRight": "i_ref_right"},
    "DrvStatusLeft": {"DrvLCurrent": "i_left", "DrvLEncoder": "enc_left"},
    "DrvStatusRight": {"DrvRCurrent": "i_right", "DrvREncoder": "enc_right"},
    "CtrlStatus": {"CtrlThetaHat": "ctl_theta_hat", "CtrlThetaTarget": "ctl_theta_target",
                   "CtrlThetaO": "ctl_theta_o", "CtrlFallen": "fallen"},
    "CtrlEstimates": {"CtrlOmegaHat": "ctl_omega_hat", "CtrlVHat": "ctl_v_hat",
                      "CtrlBiasHat": "ctl_bias_hat"},
    "RemoteCmd": {"RemoteVTarget": "v_target", "RemoteYawRateTarget": "yaw_rate_target"},
}
RATES_MS = {"IMU_Accel": 5, "IMU_Gyro": 5, "MotorCmd": 5, "DrvStatusLeft": 5,
            "DrvStatusRight": 5, "Compass": 20, "CtrlStatus": 10, "CtrlEstimates": 10,
            "RemoteCmd": 50}


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return cantools.database.load_file(SCORPIO_DBC)


@pytest.fixture(scope="module")
def ts() -> pd.DataFrame:
    return synthetic_timeseries(N, seed=5)


def test_dbc_loads_cleanly(caplog) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with caplog.at_level(logging.WARNING):
            db = cantools.database.load_file(SCORPIO_DBC)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert {m.name: m.cycle_time for m in db.messages} == RATES_MS
    assert all(m.length == 8 and not m.is_extended_frame for m in db.messages)
    assert all(m.comment for m in db.messages)
    for m in db.messages:
        alive = [s for s in m.signals if s.name.endswith("Alive")]
        assert len(alive) == 1 and alive[0].length == 8, m.name


def _decode(db, path: Path) -> dict[str, list[tuple[float, dict]]]:
    out: dict[str, list[tuple[float, dict]]] = {}
    with can.LogReader(path) as reader:
        for msg in reader:
            assert msg.dlc == 8 and not msg.is_extended_id
            m = db.get_message_by_frame_id(msg.arbitration_id)
            out.setdefault(m.name, []).append(
                (msg.timestamp, db.decode_message(msg.arbitration_id, msg.data,
                                                  decode_choices=False)))
    return out


def _check(db, ts: pd.DataFrame, frames: dict, absolute_times: bool) -> None:
    n = len(ts)
    params = default_parameters()
    for name, rate in RATES_MS.items():
        m = db.get_message_by_name(name)
        every = rate // 5
        rows = np.arange(0, n, every)
        got = frames.get(name, [])
        assert len(got) == len(rows), name
        times = np.array([g[0] for g in got])
        # frame rate as stated
        if len(times) > 1:
            np.testing.assert_allclose(np.diff(times), rate / 1000.0, atol=2e-6)
        if absolute_times and len(times):
            delay = m.dbc.attributes["GenMsgStartDelayTime"].value / 1000.0
            assert times[0] - EPOCH == pytest.approx(delay, abs=FRAME_SLOT_S * 3 + 1e-6)
        sig = {s.name: s for s in m.signals}
        vals = {k: np.array([g[1][k] for g in got]) for k in sig}
        # alive counters increment by one per frame and wrap at 255
        (alive,) = [k for k in sig if k.endswith("Alive")]
        assert vals[alive].tolist() == [k % 256 for k in range(len(rows))]
        for s_name, col in DIRECT.get(name, {}).items():
            want = ts[col].to_numpy(dtype=float)[rows]
            np.testing.assert_allclose(vals[s_name], want, rtol=0,
                                       atol=sig[s_name].scale / 2 + 1e-12, err_msg=s_name)
    # derived signals
    sub = ts.iloc[np.arange(0, n, 4)]
    heading = np.array([g[1]["CompassHeading"] for g in frames["Compass"]])
    err = (heading - sub["heading"].to_numpy() + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(err).max() <= 0.0001 / 2 + 1e-12
    drv = frames["DrvStatusLeft"]
    speed = np.array([g[1]["DrvLSpeed"] for g in drv])
    want = (ts["v"] - ts["yaw_rate"] * params["D"] / 2) / params["r"] - ts["omega"]
    np.testing.assert_allclose(speed, want, atol=0.0005 + 1e-12)
    sub = ts.iloc[np.arange(0, n, 2)]
    mode = np.array([g[1]["CtrlMode"] for g in frames["CtrlStatus"]])
    want_mode = np.where(sub["fallen"], 2, np.where(sub["support"], 0, 1))
    assert mode.tolist() == want_mode.tolist()
    sub = ts.iloc[np.arange(0, n, 10)]
    remote = np.array([g[1]["RemoteMode"] for g in frames["RemoteCmd"]])
    assert remote.tolist() == (~sub["support"].to_numpy()).astype(int).tolist()


@pytest.mark.parametrize("fmt", ["blf", "asc", "log", "csv", "trc"])
def test_frames_decode_and_match(tmp_path: Path, db, ts: pd.DataFrame, fmt: str) -> None:
    path = tmp_path / f"can.{fmt}"
    n = write_can(path, ts, start_epoch=EPOCH)
    assert n == sum(len(range(0, len(ts), r // 5)) for r in RATES_MS.values())
    frames = _decode(db, path)
    assert sum(len(v) for v in frames.values()) == n
    _check(db, ts, frames, absolute_times=fmt != "asc")  # ASC stores times from its start


def test_frames_in_time_order(tmp_path: Path, ts: pd.DataFrame) -> None:
    path = tmp_path / "can.blf"
    write_can(path, ts, "blf")
    with can.LogReader(path) as reader:
        times = [m.timestamp for m in reader]
    assert np.all(np.diff(times) >= 0)
    assert times[0] == pytest.approx(can_writer.DEFAULT_START_EPOCH)


def test_bulk_blf_equals_python_can_per_frame(tmp_path: Path, ts: pd.DataFrame) -> None:
    times, ids, data = can_writer.encode_frames(ts)
    a, b = tmp_path / "a.blf", tmp_path / "b.blf"
    w = can_writer._BulkBLFWriter(a, compression_level=1)
    w.write_frames(times, ids, data)
    w.stop()
    w = can_writer._BulkBLFWriter(b, compression_level=1)
    w._write_per_frame(times, ids, data)
    w.stop()
    assert a.read_bytes() == b.read_bytes()


def test_early_end_flagged(tmp_path: Path, db) -> None:
    ts = synthetic_timeseries(2000, seed=1).iloc[:133].copy()
    ts.loc[ts.index[-5:], "fallen"] = True
    path = tmp_path / "can.blf"
    n = write_can(path, ts, status="interrupted", start_epoch=EPOCH)
    frames = _decode(db, path)
    assert sum(len(v) for v in frames.values()) == n
    _check(db, ts, frames, absolute_times=True)
    assert frames["CtrlStatus"][-1][1]["CtrlFallen"] == 1
    for fmt in ("asc", "log"):
        write_can(tmp_path / f"can.{fmt}", ts, status="failed")
        assert sum(len(v) for v in _decode(db, tmp_path / f"can.{fmt}").values()) == n
    # the project's readers take the early-end event as an event, not as a damaged frame
    # (the ASC reader counts event lines: the marker read as a lost frame, partial)
    for fmt in ("blf", "asc"):
        _, rep = read_all(tmp_path / f"can.{fmt}")
        assert not rep.partial and rep.frames_read == n, (fmt, rep)
    empty = tmp_path / "empty.blf"
    assert write_can(empty, ts.iloc[:0]) == 0
    assert list(can.LogReader(empty)) == []


def test_clamp_wrap_and_missing_columns(tmp_path: Path, db) -> None:
    ts = synthetic_timeseries(40).drop(columns=["ctl_theta_o", "ctl_bias_hat"])
    ts.loc[3, "i_ref_left"] = 1e6  # beyond the raw range: clamped
    ts.loc[4, "acc_x"] = np.nan  # non-finite: raw 0
    ts.loc[5, "enc_left"] = 2**23 + 10  # 24-bit rolling counter: wraps
    path = tmp_path / "can.blf"
    write_can(path, ts)
    frames = _decode(db, path)
    assert frames["MotorCmd"][3][1]["IRefLeft"] == pytest.approx(163.835)
    assert frames["IMU_Accel"][4][1]["ImuAccX"] == 0
    assert frames["DrvStatusLeft"][5][1]["DrvLEncoder"] == -(2**23) + 10
    assert all(g[1]["CtrlThetaO"] == 0 for g in frames["CtrlStatus"])


def test_format_errors_and_no_file_on_error(tmp_path: Path, ts: pd.DataFrame,
                                            monkeypatch) -> None:
    from scorpio.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown CAN log format"):
        write_can(tmp_path / "can.xyz", ts, "xyz")
    with pytest.raises(ConfigError, match="does not match"):
        write_can(tmp_path / "can.asc", ts, "blf")

    def boom(*_a, **_k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(can_writer._BulkBLFWriter, "write_frames", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_can(tmp_path / "can.blf", ts)
    assert list(tmp_path.iterdir()) == []
