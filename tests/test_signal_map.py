"""Signal maps: validation, unit conversion, and the real log's axes and pitch convention."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from real_data import REAL

from scorpio.errors import ConfigError
from scorpio.pipeline.logs.decode import load_dbc
from scorpio.pipeline.logs.signal_map import load_channels, load_signal_map, unwrap

MAPS = Path(__file__).resolve().parents[1] / "data" / "signal_maps"
DATA = MAPS.parent

GOOD = """
[map]
name = "t"
source = "can"

[channels.gyro_y]
message = "gnss_imu"
signal = "AngularRateY"
unit = "deg/s"
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "map.toml"
    p.write_text(text)
    return p


def test_shipped_maps_fit_their_dbcs() -> None:
    css = load_signal_map(MAPS / "css_gnss_imu.toml")
    css.check_dbc(load_dbc(REAL / "gnss.dbc"))
    assert {"acc_x", "acc_z", "gyro_y", "gyro_z", "heading", "ref_pitch"} <= set(css.channels)
    if (DATA / "scorpio.dbc").exists():
        own = load_signal_map(MAPS / "scorpio.toml")
        own.check_dbc(load_dbc(DATA / "scorpio.dbc"))
        assert {"acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right", "heading",
                "i_left", "i_right", "ctl_theta_hat"} <= set(own.channels)
        assert own.alive["IMU_Accel"].modulo == 256


def test_unit_conversion_and_sign(tmp_path: Path) -> None:
    m = load_signal_map(_write(tmp_path, GOOD.replace('unit = "deg/s"',
                                                        'unit = "deg/s"\nsign = -1')))
    spec = m.channels["gyro_y"]
    assert spec.convert(np.array([180.0]))[0] == pytest.approx(-math.pi, rel=1e-15)
    g = load_signal_map(_write(tmp_path, GOOD.replace("gyro_y", "acc_x").replace(
        'unit = "deg/s"', 'unit = "g"')))
    assert g.channels["acc_x"].convert(np.array([1.0]))[0] == 9.80665


@pytest.mark.parametrize("change, match", [
    (('signal = "AngularRateY"', 'signal = "AngularRateQ"'), "signal 'AngularRateQ' is not in"),
    (('message = "gnss_imu"', 'message = "gnss_imu_nope"'), "message 'gnss_imu_nope' is not"),
])
def test_missing_signal_or_message_is_named(tmp_path: Path, change: tuple, match: str) -> None:
    m = load_signal_map(_write(tmp_path, GOOD.replace(*change)))
    with pytest.raises(ConfigError, match=match) as err:
        m.check_dbc(load_dbc(REAL / "gnss.dbc"))
    assert "channel 'gyro_y'" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConfigError, match=match):
        load_channels(REAL / "gnss_imu.MF4", m, dbc=REAL / "gnss.dbc")


@pytest.mark.parametrize("change, match", [
    (("gyro_y", "gyro_q"), "not a canonical channel"),
    (('unit = "deg/s"', 'unit = "furlong"'), "key 'channels.gyro_y.unit'"),
    (('unit = "deg/s"', 'unit = "m/s^2"'), "cannot be converted to rad/s"),
    (('unit = "deg/s"', 'unit = "deg/s"\nsign = 2'), "key 'channels.gyro_y.sign'"),
    (('signal = "AngularRateY"', 'signal = "AngularRateY"\ncolumn = "x"'), "not used by"),
    (('source = "can"', 'source = "can"\ncolour = "red"'), "unknown key 'map.colour'"),
])
def test_bad_maps(tmp_path: Path, change: tuple, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_signal_map(_write(tmp_path, GOOD.replace(*change)))


def test_csv_map_and_missing_column(tmp_path: Path) -> None:
    csv = tmp_path / "imu.csv"
    pd.DataFrame({"t": [0.0, 0.005, 0.01], "ax_g": [0.0, 0.5, 1.0]}).to_csv(csv, index=False)
    text = '[map]\nname = "c"\nsource = "csv"\n[channels.acc_x]\ncolumn = "ax_g"\nunit = "g"\n'
    data = load_channels(csv, load_signal_map(_write(tmp_path, text)))
    t, v = data.channels["acc_x"]
    assert t.tolist() == [0, 5_000_000, 10_000_000]
    assert v.tolist() == [0.0, 0.5 * 9.80665, 9.80665]
    bad = load_signal_map(_write(tmp_path, text.replace('"ax_g"', '"ay_g"')))
    with pytest.raises(ConfigError, match="column 'ay_g' is not in the log"):
        load_channels(csv, bad)


def test_unwrap_24_bit_counter() -> None:
    true = np.arange(0, 3 * 2**24, 1_000_003, dtype=np.int64) - 2**23
    wrapped = ((true + 2**23) % 2**24) - 2**23
    assert (unwrap(wrapped.astype(float), 2**24) == true).all()


def test_real_log_channels_and_pitch_convention() -> None:
    """The map's axes give theta_acc = atan2(-acc_x, acc_z) > 0 (nose slightly down)."""
    data = load_channels(REAL / "gnss_imu.MF4", MAPS / "css_gnss_imu.toml",
                         dbc=REAL / "gnss.dbc")
    ax = data.channels["acc_x"][1]
    az = data.channels["acc_z"][1]
    assert len(ax) == 4724 and data.decode_stats["unknown_ids"]["0x10"] == 291
    theta_acc = np.degrees(np.arctan2(-ax, az))
    assert theta_acc.mean() == pytest.approx(0.716, abs=0.01)
    assert az.mean() == pytest.approx(10.02, abs=0.01)  # z up: +g at rest
    # the device's Pitch is 0.0 throughout (attitude not converged, accuracy 6.7 deg):
    # the accelerometer pitch lies within the device's stated accuracy
    ref = np.degrees(data.channels["ref_pitch"][1])
    assert len(ref) == 44 and np.all(ref == 0.0)
    assert abs(theta_acc.mean() - ref.mean()) < 6.7
    # gyro_y sign: the pitch rate agrees with the derivative of theta_acc
    t = data.channels["gyro_y"][0] / 1e9
    k = np.ones(37) / 37
    dth = np.gradient(np.convolve(np.radians(theta_acc), k, "same"), t)
    gy = data.channels["gyro_y"][1]
    gy = np.convolve(gy - gy.mean(), k, "same")
    assert np.corrcoef(dth[50:-50], gy[50:-50])[0, 1] > 0.2


def test_project_mcap_map_fits_the_writer_streams() -> None:
    mw = pytest.importorskip("scorpio.pipeline.logs.writers.mcap_writer")
    smap = load_signal_map(MAPS / "scorpio_mcap.toml")
    fields = {topic: set(cols) for topic, _, _, cols in mw.STREAMS}
    fields["/controller"] = {c.field for c in smap.channels.values()
                             if c.source == "/controller"}
    smap.check_tables(fields)
    assert smap.source == "mcap" and smap.channels["theta"].source == "/truth"


_TABLE = """
[map]
name = "t"
source = "csv"
separator = " "
columns = ["t", "rate", "ang"]

[channels.gyro_y]
column = "rate"
unit = "deg/s"
"""


@pytest.mark.parametrize(("text", "match"), [
    (GOOD + '\n[channels.acc_pitch]\nexpr = "1"\n',
     r"channels.acc_pitch.expr': derived channels are read from tables only"),
    (_TABLE + '\n[channels.acc_pitch]\nexpr = "ang"\ncolumn = "ang"\n',
     r"channels.acc_pitch.column': a derived channel"),
    (_TABLE + '\n[channels.acc_pitch]\nexpr = "__ang"\n', r"channel 'acc_pitch'.*'__'"),
    (_TABLE + '\n[channels.acc_pitch]\nexpr = "ang.real"\n', r"attribute is not allowed"),
    (_TABLE + '\n[channels.acc_pitch]\nexpr = "atan2(ang)"\n', r"atan2\(\) takes 2"),
    (_TABLE + '\n[channels.acc_pitch]\ncolumn = "angle"\n',
     r"channel 'acc_pitch': column 'angle' is not in map.columns"),
    (_TABLE.replace('"ang"]', '"ang", "ang"]'), r"'ang' named twice"),
    (_TABLE.replace('"t", ', ""), r"map.columns': no time column"),
    (_TABLE.replace('separator = " "', 'separator = " "\ncomment = " "'),
     r"key 'map.comment'"),
    (GOOD.replace('source = "can"', 'source = "can"\ncolumns = ["t"]'),
     r"map.columns': only for a 'csv' map"),
])
def test_table_and_expression_keys(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as exc:
        load_signal_map(_write(tmp_path, text))
    assert "\n" not in str(exc.value) and "map.toml" in str(exc.value)


def test_derived_channels_kept_with_what_they_read(tmp_path: Path) -> None:
    smap = load_signal_map(_write(tmp_path, _TABLE + '\n[channels.x]\ncolumn = "ang"\n'
                                  'unit = "m"\n\n[channels.acc_pitch]\nexpr = "x * 2"\n'))
    smap.select(lambda k: k == "acc_pitch")
    assert set(smap.channels) == {"acc_pitch", "x"}
    assert smap.channels["acc_pitch"].unit == "rad"  # default: the canonical unit
