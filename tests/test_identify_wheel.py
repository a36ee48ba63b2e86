"""``scorpio identify --input wheel_velocity|wheel_acceleration`` (issue 25, item 5): a
small robot driven by its wheels' command, simulated by ``tests/small_robot.py`` from the
reduced model with known parameters and IMU noise, its log headerless, whitespace-separated,
in degrees, with the accelerometer as an angle, read through its signal map.

The logs are at 200 Hz (identified at that, their own rate; the 500 Hz log of the issue
is ``test_identify_small_robot.py``'s): fewer steps per window, a fit of a few seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import small_robot as robot
from proc_tools import assert_one_line_exit_2, command_in_process

RATE = 200


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    d = tmp_path_factory.mktemp("wheel")
    out = {}
    for kind, seed in (("wheel_acceleration", 2), ("wheel_velocity", 1)):
        # steps of ±2 rad/s: 8 s determine J_p to a few % (the ±1 of the 500 Hz log
        # needs 16 s)
        rec = robot.simulate(8.0, seed=seed, kind=kind, rate_hz=RATE, speed=2.0)
        out[kind] = (robot.write_log(rec, d / f"{kind}.dat"),
                     robot.write_map(d / f"{kind}.toml", kind))
    return out




@pytest.mark.parametrize("kind", ["wheel_acceleration", "wheel_velocity"])
def test_small_robot_is_identified(logs: dict, kind: str, tmp_path: Path,
                                   capsys: pytest.CaptureFixture) -> None:
    log, smap = logs[kind]
    out = tmp_path / "id"
    code, err = command_in_process(capsys, "identify", str(log), "--signal-map", str(smap),
                                   "--input", kind, "--known", robot.KNOWN_ARG,
                                   "--out", str(out), "--validate")
    assert code == 0, err
    res = json.loads((out / "identify.json").read_text())
    assert res["method"]["input"] == kind
    assert res["free"] == ["L", "J_p", "input_gain", "input_lag", "imu_pitch_offset"]
    identified = {n for n, p in res["parameters"].items() if p["identifiable"]}
    # the body's length, the drive: always; J_p and the offset on most logs (on this 8 s
    # speed-commanded one the offset's calibrated error is 0.54 mrad, above the 0.5 mrad
    # of "identifiable", and its estimate 0.7 mrad off: said so, not hidden)
    assert {"L", "input_gain", "input_lag"} <= identified, res["parameters"]
    for name, p in res["parameters"].items():
        truth = robot.TRUTH[name]
        if not p["identifiable"]:
            continue
        if name == "imu_pitch_offset":
            assert abs(p["value"] - truth) < 1e-3, (name, p)  # 1 mrad
        else:
            assert abs(p["value"] / truth - 1) < 0.05, (name, p)
        lo, hi = p["ci95"]
        assert lo <= truth <= hi, (name, p)
    # --validate without a controller to replay: the last 30 % predicted, not fitted
    h = res["holdout"]
    assert h["fraction"] == 0.3 and h["windows"] >= 4
    assert set(h["nrmse"]) == {"acc_pitch", "gyro", "enc"}
    assert h["nrmse"]["gyro"] < 0.1 and h["nrmse"]["enc"] < 0.01, h
    assert "validation" not in res
    toml = (out / "identified.toml").read_text()
    assert "input_gain" in toml.split("[plant]")[1].split("# drive")[1]  # a comment only
    assert "L = " in toml
    # J_p: its value, or said not identifiable — never Scorpio's nominal 25.5 kg m²
    assert "J_p = " in toml or "# J_p NOT IDENTIFIABLE" in toml
    assert "J_p = 25.5" not in toml
    assert (out / "report.md").is_file() and (out / "fit.png").is_file()


def test_missing_command_and_bad_holdout_are_one_line_exit_2(
        logs: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log, smap = logs["wheel_acceleration"]
    code, err = command_in_process(capsys, "identify", str(log), "--signal-map", str(smap),
                                   "--input", "wheel_velocity", "--known", robot.KNOWN_ARG,
                                   "--out", str(tmp_path / "o"))
    assert_one_line_exit_2(code, err, "wheel_velocity_cmd", "--input wheel_velocity")
    code, err = command_in_process(capsys, "identify", str(log), "--signal-map", str(smap),
                                   "--input", "wheel_acceleration", "--holdout", "0.9",
                                   "--out", str(tmp_path / "o"))
    assert_one_line_exit_2(code, err, "--holdout 0.9")
    code, err = command_in_process(capsys, "identify", str(log), "--signal-map", str(smap),
                                   "--input", "steam", "--out", str(tmp_path / "o"))
    assert_one_line_exit_2(code, err, "--input steam")
    # a current-driven fit of a log with no currents names them
    code, err = command_in_process(capsys, "identify", str(log), "--signal-map", str(smap),
                                   "--out", str(tmp_path / "o"))
    assert code == 2 and "acc_x" in err
