"""Tables as small robots write them (issue 25): headerless, whitespace- or tab-separated,
comment lines, any suffix, derived channels and the accelerometer's angle (``acc_pitch``).

The log is made here: a smooth known pitch trajectory sampled at 500 Hz with a gyro
(bias and white noise) and an accelerometer that gives the angle (white noise), angles in
degrees, written as the robot's serial port would, and reanalysed through the CLI.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_cli_decode import _run

from scorpio.errors import ConfigError
from scorpio.pipeline.logs.signal_map import (
    evaluate_expression,
    load_channels,
    load_signal_map,
    parse_expression,
)

RATE_HZ = 500
DURATION_S = 12.0
SEED = 25

#: The map of the headerless log: the fields by position, the accelerometer's angle in
#: degrees made radians by an expression, the robot's own estimate as the reference.
MAP = '''
[map]
name = "small_robot"
source = "csv"
separator = " "
comment = "#"
columns = ["t", "rate", "acc_angle", "pitch_est", "cmd"]

[channels.gyro_y]
column = "rate"
unit = "deg/s"

[channels.acc_pitch]
expr = "radians(acc_angle)"

[channels.ref_pitch]
column = "pitch_est"
unit = "deg"
'''


def _truth(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pitch (deg) and its rate (deg/s) of the known trajectory."""
    w1, w2 = 2 * math.pi * 0.4, 2 * math.pi * 1.1
    theta = 3.0 * np.sin(w1 * t) + 1.2 * np.sin(w2 * t + 0.4) + 0.5
    rate = 3.0 * w1 * np.cos(w1 * t) + 1.2 * w2 * np.cos(w2 * t + 0.4)
    return theta, rate


def _log(path: Path, header: str | None = None, sep: str = " ") -> Path:
    """Write the robot's log: t, gyro rate (deg/s, 0.4 deg/s bias, 0.15 deg/s noise),
    accelerometer angle (deg, 0.6 deg noise), onboard estimate (deg), a command."""
    rng = np.random.default_rng(SEED)
    t = np.arange(int(DURATION_S * RATE_HZ)) / RATE_HZ
    theta, rate = _truth(t)
    gyro = rate + 0.4 + rng.normal(0, 0.15, t.size)
    acc = theta + rng.normal(0, 0.6, t.size)
    est = theta + rng.normal(0, 0.05, t.size)
    cmd = np.zeros(t.size)
    lines = ["# small robot, firmware 1.2, 500 Hz"] if header is None else [header]
    for row in zip(t, gyro, acc, est, cmd, strict=True):
        lines.append(sep.join(f"{v:.6f}" if i == 0 else f"{v:.4f}"
                              for i, v in enumerate(row)))
    lines.insert(200, "# a comment line in the middle")
    path.write_text("\n".join(lines) + "\n")
    return path


def _rms_deg(res_frame: object, column: str = "theta_off") -> float:
    f = res_frame
    t = f["t"].to_numpy()  # type: ignore[index]
    truth, _ = _truth(t)
    est = np.degrees(f[column].to_numpy())  # type: ignore[index]
    ok = np.isfinite(est) & (t > 1.0)  # after the filter's start-up
    return float(np.sqrt(np.mean((est[ok] - truth[ok]) ** 2)))


def test_headerless_dat_info_and_reanalysis(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    log = _log(tmp_path / "robot.dat")
    smap = tmp_path / "robot.toml"
    smap.write_text(MAP)
    # without a map, info says how to read the file instead of only refusing it
    assert _run(["info", str(log)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'source = "csv"' in err
    assert "docs/logs_reading.md" in err
    # with it, the mapped channels
    assert _run(["info", str(log), "--signal-map", str(smap), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    chans = {c["channel"]: c for c in info["channels"]}
    n = int(DURATION_S * RATE_HZ)
    assert set(chans) == {"gyro_y", "acc_pitch", "ref_pitch"}
    assert chans["acc_pitch"]["count"] == n and chans["acc_pitch"]["unit"] == "rad"
    assert chans["gyro_y"]["rate_hz"] == pytest.approx(RATE_HZ, rel=1e-6)
    assert chans["acc_pitch"]["max"] < math.radians(6.5)
    assert not info["read"]["partial"]
    assert _run(["info", str(log), "--signal-map", str(smap)]) == 0
    text = capsys.readouterr().out
    assert "acc_pitch" in text and "expr radians(acc_angle)" in text
    # reanalysis: the offline pitch follows the truth (on the 5 ms grid)
    out = tmp_path / "re"
    assert _run(["reanalyze", str(log), "--signal-map", str(smap), "--out", str(out)]) == 0
    import pandas as pd

    frame = pd.read_parquet(out / "reanalysis.parquet")
    rms = _rms_deg(frame)
    assert rms < 0.5, rms
    # the accelerometer's pitch is the logged angle itself, no accelerations made up
    assert "acc_x" not in frame
    assert _rms_deg(frame, "theta_acc") == pytest.approx(0.6, rel=0.15)


def test_header_and_tabs(tmp_path: Path) -> None:
    from scorpio.pipeline.reanalysis import reanalyze

    log = _log(tmp_path / "robot.tsv", header="time\trate\tacc_angle\tpitch_est\tcmd",
               sep="\t")
    smap = tmp_path / "robot.toml"
    smap.write_text(MAP.replace('separator = " "', 'separator = "\\t"')
                    .replace('columns = ["t", "rate", "acc_angle", "pitch_est", "cmd"]\n',
                             ""))
    res = reanalyze(log, signal_map=smap)
    assert res.metrics["read"]["frames_read"] == int(DURATION_S * RATE_HZ)
    assert _rms_deg(res.frame) < 0.5


def test_bad_expression_is_one_line_naming_the_channel(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    log = _log(tmp_path / "robot.dat")
    for expr, why in (("radians(acc_angle", "syntax error"),
                      ("rad(acc_angle)", "unknown function 'rad'"),
                      ("radians(angle)", "'angle' is neither a column"),
                      ("__import__('os')", "unknown function")):
        smap = tmp_path / "bad.toml"
        smap.write_text(MAP.replace('"radians(acc_angle)"', json.dumps(expr)))
        assert _run(["reanalyze", str(log), "--signal-map", str(smap),
                     "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        assert "channel 'acc_pitch'" in err and why in err and "bad.toml" in err
        assert not (tmp_path / "out").exists()


def test_cycle_between_channels(tmp_path: Path) -> None:
    smap = tmp_path / "cycle.toml"
    smap.write_text(MAP + '\n[channels.theta]\nexpr = "omega + 1"\n'
                    '\n[channels.omega]\nexpr = "diff(theta)"\n')
    with pytest.raises(ConfigError, match=r"depends on itself .*(theta -> omega -> theta|"
                                          r"omega -> theta -> omega)"):
        load_signal_map(smap)


def test_diff_cumsum_and_channel_references(tmp_path: Path) -> None:
    log = _log(tmp_path / "robot.txt")
    smap = tmp_path / "robot.toml"
    smap.write_text(MAP + '\n[channels.theta]\nexpr = "cumsum(gyro_y) + acc_pitch * 0"\n'
                    '\n[channels.omega]\nexpr = "diff(acc_angle)"\nunit = "deg/s"\n'
                    '\n[channels.ctl_theta_deg]\nexpr = "degrees(theta)"\nunit = "1"\n')
    data = load_channels(log, load_signal_map(smap))
    t, gy = data.channels["gyro_y"]
    ts = (t - t[0]) / 1e9
    _, theta = data.channels["theta"]
    # cumsum = the trapezoidal integral over the rows' times, of the channel in rad/s
    expect = np.concatenate(([0.0], np.cumsum((gy[1:] + gy[:-1]) / 2 * np.diff(ts))))
    np.testing.assert_allclose(theta, expect, rtol=1e-12, atol=1e-12)
    _, ctl = data.channels["ctl_theta_deg"]
    np.testing.assert_allclose(ctl, np.degrees(theta), rtol=1e-12)
    # diff = d/dt of the column (deg/s -> rad/s after the evaluation)
    _, omega = data.channels["omega"]
    _, acc = data.channels["acc_pitch"]
    np.testing.assert_allclose(omega, np.gradient(acc, ts), rtol=1e-9, atol=1e-9)


def test_expression_functions() -> None:
    x = np.array([0.0, 0.5, -1.0, 2.0])
    t = np.arange(4) * 0.1
    e = parse_expression("atan2(sin(x), cos(x)) + sqrt(abs(x)) - degrees(radians(x))",
                         "m: channel c")
    assert e.names == frozenset({"x"})
    got = evaluate_expression(e, {"x": x}, t)
    np.testing.assert_allclose(got, np.arctan2(np.sin(x), np.cos(x)) + np.sqrt(np.abs(x))
                               - x, atol=1e-14)
    assert evaluate_expression(parse_expression("1 / 2 + pi", "m"), {}, t)[0] == 0.5 + math.pi


def test_damaged_dat_is_partial(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log = _log(tmp_path / "robot.dat")
    lines = log.read_text().splitlines()
    lines[3000] = lines[3000] + " 7 8"  # a line with too many fields ends the read
    log.write_text("\n".join(lines) + "\n")
    smap = tmp_path / "robot.toml"
    smap.write_text(MAP)
    data = load_channels(log, load_signal_map(smap))
    rep = data.read_report
    assert rep.partial
    # the rows before the damaged line are read: 3000 lines minus two comment lines
    assert data.channels["acc_pitch"][0].size == 2998
    assert _run(["info", str(log), "--signal-map", str(smap)]) == 3
    capsys.readouterr()


def test_shipped_map_reads_the_log(tmp_path: Path) -> None:
    log = _log(tmp_path / "robot.log")  # a .log that is no candump: the map says so
    data = load_channels(log, load_signal_map("small_robot_dat"))
    t, pitch = data.channels["acc_pitch"]
    assert t.size == int(DURATION_S * RATE_HZ) and not data.read_report.partial
    truth, _ = _truth(t / 1e9)
    assert np.sqrt(np.mean((np.degrees(pitch) - truth) ** 2)) == pytest.approx(0.6, rel=0.1)


def test_headerless_csv_says_how_to_read_it(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    log = tmp_path / "robot.csv"
    log.write_text("0.000,1.5,0.2\n0.002,1.4,0.3\n")
    assert _run(["info", str(log)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no time column" in err
    assert 'columns = [...]' in err


def test_damaged_dat_reanalysis_is_exit_3(tmp_path: Path,
                                          capsys: pytest.CaptureFixture) -> None:
    smap = tmp_path / "robot.toml"
    smap.write_text(MAP)
    log = _log(tmp_path / "robot.dat")
    text = log.read_text()
    log.write_text(text[: len(text) // 2 + 7])  # cut mid-line: the rest is analysed
    assert _run(["reanalyze", str(log), "--signal-map", str(smap),
                 "--out", str(tmp_path / "cut")]) == 3
    assert (tmp_path / "cut" / "reanalysis.parquet").is_file()
    # damaged before its first complete row: nothing salvaged, still a damaged log
    log.write_text("# banner\n0.000 1.0 x 0.1 0\n0.002 1.0 2.0 0.1 0\n")
    assert _run(["reanalyze", str(log), "--signal-map", str(smap),
                 "--out", str(tmp_path / "early")]) == 3
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "damaged log" in err and "robot.dat" in err


def test_accelerometer_pitch_prefers_the_accelerations() -> None:
    import pandas as pd

    from scorpio.pipeline.reanalysis.offline_kalman import accelerometer_pitch, theta_acc
    from scorpio.pipeline.reanalysis.replay import replay_kalman, resolve_params

    ax, az = np.array([0.5, -1.0, 0.0]), np.array([9.8, 9.7, 9.81])
    both = pd.DataFrame({"acc_x": ax, "acc_z": az, "acc_pitch": [1.0, 2.0, 3.0]})
    np.testing.assert_array_equal(accelerometer_pitch(both), theta_acc(ax, az))
    angle = pd.DataFrame({"acc_pitch": [0.1, 0.2, 0.3]})
    np.testing.assert_array_equal(accelerometer_pitch(angle, [2, 0]), [0.3, 0.1])
    # the filter on the angle alone; acc_comp corrects accelerations and says it needs them
    frame = pd.DataFrame({"t": np.arange(3) * 0.005, "acc_pitch": [0.1, 0.1, 0.1],
                          "gyro_y": [0.0, 0.0, 0.0]})
    params, _ = resolve_params({}, {})
    out, _ = replay_kalman(frame, params)
    np.testing.assert_array_equal(out["theta_acc"], [0.1, 0.1, 0.1])
    assert abs(out["theta_off"][-1] - 0.1) < 1e-12
    params["kalman"]["acc_comp"] = True
    with pytest.raises(ConfigError, match="acc_comp = true needs acc_x, acc_z"):
        replay_kalman(frame, params)
