"""``scorpio plot LOG SIGNAL... --out FILE.png``: signals over time, one axis per unit."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from test_cli_decode import _imu_log, _run

from scorpio.data import SCORPIO_DBC
from scorpio.errors import ConfigError
from scorpio.pipeline.logs.plot import log_signals

PHONE = Path(__file__).parent / "data" / "phone_imu.csv"


def test_plot_dbc_signals_one_axis_per_unit(tmp_path: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    log = _imu_log(tmp_path)
    out = tmp_path / "imu.png"
    code = _run(["plot", str(log), "ImuAccX", "IMU_Accel.ImuAccZ", "ImuGyroY",
                 "--dbc", str(SCORPIO_DBC), "--out", str(out), "--start", "0.2"])
    assert code == 0
    img = mpimg.imread(out)
    assert img.shape[0] > img.shape[1] / 2  # two axes stacked: m/s2 and rad/s
    assert "ImuAccX (200 samples)" in capsys.readouterr().out
    series = log_signals(log, ["ImuAccX", "ImuGyroY"], dbc=SCORPIO_DBC)
    assert series["ImuAccX"][2] == "m/s2" and series["ImuGyroY"][2] == "rad/s"
    assert not list(tmp_path.glob(".*partial*"))


def test_plot_csv_fields_and_map_channels(tmp_path: Path) -> None:
    s = log_signals(PHONE, ["Gyroscope X", "Accelerometer Z (g)"])
    assert s["Gyroscope X"][2] == "deg/s" and s["Accelerometer Z (g)"][2] == "g"
    m = log_signals(PHONE, ["gyro_y"], signal_map=PHONE.with_suffix(".toml"))
    np.testing.assert_allclose(m["gyro_y"][1], -np.radians(s["Gyroscope X"][1]))
    assert m["gyro_y"][2] == "rad/s"
    out = tmp_path / "p.svg"
    assert _run(["plot", str(PHONE), "gyro_y", "acc_z", "--signal-map",
                 str(PHONE.with_suffix(".toml")), "--out", str(out)]) == 0
    assert out.read_text().lstrip().startswith("<?xml")


def test_plot_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log = _imu_log(tmp_path)
    assert _run(["plot", str(log), "ImuAccX", "--out", str(tmp_path / "a.png")]) == 2
    assert "needs --dbc" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="'Nope' is not a signal"):
        log_signals(log, ["Nope"], dbc=SCORPIO_DBC)
    with pytest.raises(ConfigError, match="no field 'Magnetometer X'"):
        log_signals(PHONE, ["Magnetometer X"])
    assert not (tmp_path / "a.png").exists()
