"""Issue 25's "Done when", end to end through the CLI: a small acceleration-commanded
robot's log — made here from the reduced model with known parameters and IMU noise
(``tests/small_robot.py``), 500 Hz, headerless and whitespace-separated, angles in
degrees, the accelerometer as an angle — goes through ``scorpio info``, ``scorpio
reanalyze`` (pitch within 0.5° RMS of the truth, at the log's own 2 ms) and ``scorpio
identify --input wheel_acceleration`` (every identifiable parameter within 5 %, its truth
inside its 95 % interval); the same log with its gyro's sign wrong gets the axis warning
naming ``gyro_y`` and the fix, from both commands.

The reanalysis's pitch is the IMU's (it cannot know the mounting offset): compared with
the true body pitch plus the true offset.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import small_robot as robot

DURATION_S = 16.0


@pytest.fixture(scope="module")
def robot_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[robot.Recording, Path,
                                                                 Path, Path]:
    d = tmp_path_factory.mktemp("small_robot")
    rec = robot.simulate(DURATION_S, seed=25)
    return (rec, robot.write_log(rec, d / "robot.dat"), robot.write_map(d / "robot.toml"),
            robot.write_log(rec, d / "flipped.dat", flip_gyro=True))


def _run(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    from scorpio.pipeline.cli.app import main

    with pytest.raises(SystemExit) as exc:
        main(list(args))
    cap = capsys.readouterr()
    return int(exc.value.code or 0), cap.out, cap.err


def test_info_reanalyze_identify(robot_log: tuple, tmp_path: Path,
                                 capsys: pytest.CaptureFixture) -> None:
    rec, log, smap, _ = robot_log
    code, out, err = _run(capsys, "info", str(log), "--signal-map", str(smap), "--json")
    assert code == 0, err
    chans = {c["channel"]: c for c in json.loads(out)["channels"]}
    assert {"gyro_y", "acc_pitch", "enc_left", "enc_right",
            "wheel_acceleration_cmd"} <= set(chans)
    assert chans["gyro_y"]["rate_hz"] == pytest.approx(robot.RATE_HZ, rel=1e-6)
    # reanalysis at the log's own rate
    code, out, err = _run(capsys, "reanalyze", str(log), "--signal-map", str(smap),
                          "--out", str(tmp_path / "re"))
    assert code == 0, err
    assert "grid 2 ms" in err and "looks" not in err, err
    frame = pd.read_parquet(tmp_path / "re" / "reanalysis.parquet")
    t = frame["t"].to_numpy()
    assert np.median(np.diff(t)) == pytest.approx(0.002)
    truth = np.interp(t, rec.t, rec.theta) + robot.TRUTH["imu_pitch_offset"]
    e = np.degrees(frame["theta_off"].to_numpy() - truth)
    ok = np.isfinite(e) & (t > 1.0)  # after the filter's start-up
    rms = float(np.sqrt(np.mean(e[ok] ** 2)))
    print(f"reanalysis pitch RMS error {rms:.3f} deg")
    assert rms < 0.5, rms
    # identification, at the log's own rate
    out_dir = tmp_path / "id"
    code, out, err = _run(capsys, "identify", str(log), "--signal-map", str(smap),
                          "--input", "wheel_acceleration", "--known", robot.KNOWN_ARG,
                          "--out", str(out_dir))
    assert code == 0, err
    assert "grid 2 ms" in err and "looks" not in err, err
    res = json.loads((out_dir / "identify.json").read_text())
    assert res["method"]["grid"]["period_s"] == pytest.approx(0.002)
    assert res["axis_findings"] == []
    identified = [n for n, p in res["parameters"].items() if p["identifiable"]]
    assert {"L", "input_gain", "input_lag", "imu_pitch_offset"} <= set(identified), res
    for n in identified:
        p, truth_n = res["parameters"][n], robot.TRUTH[n]
        print(f"{n}: {p['value']:.6g} (truth {truth_n:.6g}) [{p['ci95'][0]:.6g}, "
              f"{p['ci95'][1]:.6g}]")
        assert abs(p["value"] / truth_n - 1) < 0.05, (n, p)
        assert p["ci95"][0] <= truth_n <= p["ci95"][1], (n, p)


def test_flipped_gyro_is_named_with_its_fix(robot_log: tuple, tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    _, _, smap, flipped = robot_log
    code, _, err = _run(capsys, "reanalyze", str(flipped), "--signal-map", str(smap),
                        "--out", str(tmp_path / "re"))
    assert "gyro_y looks inverted: sign = -1" in err, err
    code, _, err = _run(capsys, "identify", str(flipped), "--signal-map", str(smap),
                        "--input", "wheel_acceleration", "--known", robot.KNOWN_ARG,
                        "--out", str(tmp_path / "id"), "--strict")
    # the fit of a log read with the gyro inverted fails or is flagged; either way the
    # finding is named with its fix, and --strict makes it exit 3 (or 2 with no fit)
    assert "gyro_y looks inverted: sign = -1" in err, err
    assert code in (2, 3), err
    assert "Traceback" not in err
