"""The axis and sign check (issue 25, item 3): a wrong sign, unit or axis in a signal map
is found and named with its fix; a right map, on the project's runs and the real
recordings, gives no finding (a false alarm is a bug).

Logs: the small robot's 500 Hz headerless table of ``tests/test_tables.py`` (its writer
and map reused), a simulated push run of the project (its CAN log read with the map's
signs changed by ``--set map.…``), the real MF4 recording of ``tests/data/real/``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from real_data import REAL
from test_cli_decode import _run
from test_tables import MAP, _log, _truth

from scorpio.config import parse_assignments
from scorpio.errors import EXIT_PARTIAL
from scorpio.pipeline.reanalysis import (
    AxisError,
    AxisFinding,
    build_grid,
    check_axes,
    reanalyze,
    resolve_source,
)

#: The small robot's map with its gyro's sign the other way round.
FLIPPED = MAP.replace('unit = "deg/s"', 'unit = "deg/s"\nsign = -1')


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _log(tmp_path_factory.mktemp("robot") / "robot.dat")


@pytest.fixture(scope="module")
def push_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from scorpio.pipeline.sim.runner import simulate

    out = tmp_path_factory.mktemp("axes") / "push"
    simulate("push_150N", "anc", seed=1, out=out, compute=False)
    return out


def _map(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


def test_message() -> None:
    f = AxisFinding("gyro_y", "inverted", "sign = -1",
                    "corr of integrated rate with accelerometer pitch -0.97")
    assert f.message() == ("gyro_y looks inverted: sign = -1 (corr of integrated rate "
                           "with accelerometer pitch -0.97)")
    assert f.to_dict()["message"] == f.message()
    assert AxisError("x").exit_code == EXIT_PARTIAL == 3


def test_flipped_gyro_warns_and_strict_exits_3(tmp_path: Path, robot: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    smap = _map(tmp_path, FLIPPED)
    out = tmp_path / "re"
    assert _run(["reanalyze", str(robot), "--signal-map", str(smap), "--out", str(out)]) == 0
    err = [x for x in capsys.readouterr().err.splitlines() if "looks" in x]
    assert len(err) == 1, err
    assert err[0].startswith(f"warning: {robot}: gyro_y looks inverted: sign = -1 (corr of "
                             "integrated rate with accelerometer pitch -1.00")
    m = json.loads((out / "metrics.json").read_text())
    assert [(a["channel"], a["problem"], a["fix"]) for a in m["axes"]] == [
        ("gyro_y", "inverted", "sign = -1")]
    for report in ("report.md", "report.html"):
        text = (out / report).read_text()
        assert "gyro_y looks inverted: sign = -1" in text and "Axis and sign check" in text
    # --strict: the same outputs written, exit 3
    strict = tmp_path / "strict"
    assert _run(["reanalyze", str(robot), "--signal-map", str(smap), "--strict",
                 "--out", str(strict)]) == 3
    err = capsys.readouterr().err
    assert "error: " in err and "gyro_y looks inverted: sign = -1" in err
    assert (strict / "reanalysis.parquet").is_file() and (strict / "report.md").is_file()
    # (the right map, no finding, exit 0 even with --strict: tests/test_reanalysis_rate.py)


@pytest.mark.parametrize(("mapped", "channel", "fix"), [
    # the gyro logged in deg/s, mapped as rad/s
    (MAP.replace('unit = "deg/s"', 'unit = "rad/s"'), "gyro_y", 'unit = "deg/s"'),
    # the accelerometer's angle logged in degrees, mapped as radians
    (MAP.replace('"radians(acc_angle)"', '"acc_angle"'), "acc_pitch", 'unit = "deg"'),
])
def test_unit_error(tmp_path: Path, robot: Path, mapped: str, channel: str,
                    fix: str) -> None:
    res = reanalyze(robot, signal_map=_map(tmp_path, mapped))
    found = res.metrics["axes"]
    assert [(a["channel"], a["problem"]) for a in found] == [(channel, "unit")], found
    assert found[0]["fix"].startswith(fix)
    ratio = float(found[0]["evidence"].rsplit("gain ", 1)[1])
    assert 1 / 57.3 / 1.2 < ratio < 1 / 57.3 * 1.2 if channel == "gyro_y" else \
        57.3 / 1.2 < ratio < 57.3 * 1.2


def test_wrong_axis() -> None:
    # gyro_y mapped to a roll-rate signal, the pitch rate on gyro_z: named, with the fix
    dt = 0.002
    t = np.arange(int(12 / dt)) * dt
    theta, rate = _truth(t)
    rng = np.random.default_rng(7)
    frame = pd.DataFrame({
        "t": t, "acc_pitch": np.radians(theta + rng.normal(0, 0.6, t.size)),
        "gyro_y": np.radians(0.8 * np.sin(2 * np.pi * 0.23 * t + 1.0)
                             + rng.normal(0, 0.2, t.size)),
        "gyro_z": -np.radians(rate + rng.normal(0, 0.15, t.size))})
    found = check_axes(frame, dt)
    assert [(f.channel, f.problem) for f in found] == [("gyro_y", "axis")]
    assert found[0].fix == "map gyro_y to the signal now mapped as gyro_z with sign = -1"
    # the right axis: nothing
    frame["gyro_y"], frame["gyro_z"] = -frame["gyro_z"], frame["gyro_y"]
    assert check_axes(frame, dt) == []


def test_too_little_motion_is_not_judged() -> None:
    dt = 0.005
    t = np.arange(int(20 / dt)) * dt
    rng = np.random.default_rng(3)
    still = pd.DataFrame({"t": t, "acc_pitch": rng.normal(0, 0.01, t.size),
                          "gyro_y": -np.full(t.size, 0.01)})
    assert check_axes(still, dt) == []
    assert check_axes(still.iloc[: int(5 / dt)], dt) == []  # too short as well


def test_project_run_no_finding_and_its_flips_found(push_run: Path) -> None:
    for log in (push_run, push_run / "log.mcap", push_run / "can.blf"):
        g = build_grid(resolve_source(log))
        assert check_axes(g.frame, g.dt) == [], log
    blf = push_run / "can.blf"
    cases = {("map.gyro_y.sign=-1",): [("gyro_y", "inverted", "sign = -1")],
             # the encoders' sign is not judged (pipeline/reanalysis/axes.py: no
             # threshold separates it on the project's runs), and a flip misleads nothing
             ("map.enc_left.sign=-1", "map.enc_right.sign=-1"): [],
             ("map.gyro_y.unit=deg/s",): [("gyro_y", "unit", 'unit = "rad/s" (logged in '
                                          'rad/s, read as deg/s)')]}
    for ov, expect in cases.items():
        sets = parse_assignments(list(ov))
        g = build_grid(resolve_source(blf), map_overrides={k[4:]: v for k, v in sets.items()})
        got = [(f.channel, f.problem, f.fix) for f in check_axes(g.frame, g.dt)]
        assert got == expect, (ov, got)


def test_real_recording_no_finding() -> None:
    res = reanalyze(REAL / "gnss_imu.MF4", dbc=REAL / "gnss.dbc",
                    signal_map="css_gnss_imu")
    assert res.metrics["axes"] == []
