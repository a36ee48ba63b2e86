"""CSV signal maps for real exports: named time column and unit, ``Name (unit)`` headers,
units converted through the one unit table, separator and header line."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scorpio.errors import ConfigError, LogFormatError
from scorpio.pipeline.logs.readers import open_log
from scorpio.pipeline.logs.readers.csv_table import split_unit
from scorpio.pipeline.logs.signal_map import UNITS, load_channels, load_signal_map

DATA = Path(__file__).parent / "data"
PHONE = DATA / "phone_imu.csv"
PHONE_MAP = DATA / "phone_imu.toml"


def _map(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "map.toml"
    p.write_text(text)
    return p


def test_split_unit() -> None:
    assert split_unit("Gyroscope X (deg/s)") == ("Gyroscope X", "deg/s")
    assert split_unit("Time [s]") == ("Time", "s")
    assert split_unit("acc_x") == ("acc_x", None)
    assert split_unit("(s)") == ("(s)", None)


def test_phone_export_units_converted() -> None:
    raw = pd.read_csv(PHONE)
    data = load_channels(PHONE, load_signal_map(PHONE_MAP))
    t, gy = data.channels["gyro_y"]
    # time column "Time (s)" in s -> ns since the export's origin
    assert t[0] == 3_100_000 and t[1] == 8_100_000
    np.testing.assert_allclose(gy, -raw["Gyroscope X (deg/s)"] * math.pi / 180)
    _, ax = data.channels["acc_x"]
    np.testing.assert_allclose(ax, raw["Accelerometer Y (g)"] * 9.80665)
    _, az = data.channels["acc_z"]
    assert 9.7 < np.median(az) < 9.9
    assert not data.read_report.partial and data.read_report.frames_read == len(raw)


def test_phone_export_reanalyses(tmp_path: Path) -> None:
    from scorpio.pipeline.reanalysis import reanalyze

    res = reanalyze(PHONE, signal_map=PHONE_MAP)
    assert res.metrics["read"]["frames_read"] == 1200
    # the export's pitch: 0.02 rad + a decaying 0.06 rad oscillation (tests/data); the
    # offline filter's estimate follows the accelerometer's to within the gyro bias
    theta = res.frame["theta_off"].to_numpy()
    t = res.frame["t"].to_numpy() + 0.0031
    truth = 0.02 + 0.06 * np.sin(2 * np.pi * 0.4 * t) * np.exp(-0.1 * t)
    assert np.abs(theta - truth)[400:].max() < 0.01


def test_time_unit_ms_separator_header_row(tmp_path: Path) -> None:
    csv = tmp_path / "logger.csv"
    csv.write_text("# logger v2, device 17\n# exported 2026-12-16\n"
                   "stamp;ax (m/s^2);wy (rad/s)\n0;0.1;0.01\n5;0.2;0.02\n10;0.3;0.03\n")
    text = ('[map]\nname = "l"\nsource = "csv"\ntime_column = "stamp"\ntime_unit = "ms"\n'
            'separator = ";"\nheader_row = 3\n'
            '[channels.acc_x]\ncolumn = "ax"\n[channels.gyro_y]\ncolumn = "wy (rad/s)"\n')
    data = load_channels(csv, _map(tmp_path, text))
    t, v = data.channels["acc_x"]
    assert t.tolist() == [0, 5_000_000, 10_000_000]
    assert v.tolist() == [0.1, 0.2, 0.3]


def test_iso_time(tmp_path: Path) -> None:
    csv = tmp_path / "iso.csv"
    csv.write_text("when,gyro (deg/s)\n2026-12-16T10:00:00.000Z,180\n"
                   "2026-12-16T10:00:00.005Z,90\n")
    text = ('[map]\nname = "i"\nsource = "csv"\ntime_column = "when"\ntime_unit = "iso"\n'
            '[channels.gyro_y]\ncolumn = "gyro"\n')
    data = load_channels(csv, _map(tmp_path, text))
    t, v = data.channels["gyro_y"]
    base = int(pd.Timestamp("2026-12-16T10:00:00Z").value)
    assert t.tolist() == [base, base + 5_000_000]
    np.testing.assert_allclose(v, [math.pi, math.pi / 2])


def test_time_found_by_name_before_unit(tmp_path: Path) -> None:
    csv = tmp_path / "a.csv"
    csv.write_text("Time (ms),acc_x\n0,1\n10,2\n")
    chunks = list(open_log(csv))
    assert chunks[0].timestamp_ns.tolist() == [0, 10_000_000]
    assert chunks[0].units == {"Time (ms)": "ms"}


def test_bad_unit_and_missing_time_column(tmp_path: Path) -> None:
    csv = tmp_path / "b.csv"
    csv.write_text("Time (s),Gyro (furlong/s),Acc (deg)\n0,1,2\n0.01,1,2\n")
    text = '[map]\nname = "b"\nsource = "csv"\n[channels.gyro_y]\ncolumn = "Gyro"\n'
    with pytest.raises(ConfigError, match="unknown unit 'furlong/s'"):
        load_channels(csv, _map(tmp_path, text))
    text = '[map]\nname = "b"\nsource = "csv"\n[channels.acc_x]\ncolumn = "Acc"\n'
    with pytest.raises(ConfigError, match="'deg' cannot be converted to m/s\\^2"):
        load_channels(csv, _map(tmp_path, text))
    text = ('[map]\nname = "b"\nsource = "csv"\ntime_column = "Zeit"\n'
            '[channels.gyro_y]\ncolumn = "Gyro"\nunit = "deg/s"\n')
    with pytest.raises(LogFormatError, match="time column 'Zeit' is not in the header"):
        load_channels(csv, _map(tmp_path, text))
    text = '[map]\nname = "b"\nsource = "can"\ntime_unit = "s"\n[channels.gyro_y]\n' \
           'message = "m"\nsignal = "s"\nunit = "deg/s"\n'
    with pytest.raises(ConfigError, match="map.time_unit': only for a 'csv' map"):
        load_signal_map(_map(tmp_path, text))


def test_unit_table_is_the_one_of_the_docs() -> None:
    doc = (Path(__file__).parents[1] / "docs" / "logs_reading.md").read_text()
    for unit in UNITS:
        assert f"`{unit}`" in doc, unit


def test_whitespace_table_with_header_comments_and_header_units(tmp_path: Path) -> None:
    log = tmp_path / "robot.txt"
    log.write_text("# banner of the firmware\n"
                   "t_ms   rate(deg/s)  ang(deg)   # fields\n"
                   "0      1.0   2.0\n"
                   "2\t    2.0   4.0\n"
                   "\n"
                   "4      3.0   6.0  # a note\n")
    smap = _map(tmp_path, '[map]\nname = "r"\nsource = "csv"\nseparator = " "\n'
                'comment = "#"\n\n[channels.gyro_y]\ncolumn = "rate"\n\n'
                '[channels.acc_pitch]\ncolumn = "ang"\n')
    data = load_channels(log, load_signal_map(smap))
    t, gy = data.channels["gyro_y"]
    assert t.tolist() == [0, 2_000_000, 4_000_000]  # t_ms: ms
    np.testing.assert_allclose(gy, np.radians([1.0, 2.0, 3.0]))  # unit from the header
    np.testing.assert_allclose(data.channels["acc_pitch"][1], np.radians([2.0, 4.0, 6.0]))
    assert not data.read_report.partial
