"""Reanalysis at the log's own rate (issue 25, item 4): the grid is the median sample
interval of the log's IMU, or ``--dt``, and the command says which.

The small robot's 500 Hz headerless table is the one of ``tests/test_tables.py`` (its
writer and map reused); the project's run is a short simulated one (5 ms: today's grid).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_cli_decode import _run
from test_tables import DURATION_S, MAP, RATE_HZ, _log, _rms_deg

from scorpio.pipeline.reanalysis import build_grid, log_period, reanalyze, resolve_source
from scorpio.pipeline.reanalysis.cog import cog_at_period
from scorpio.pipeline.sim.runner import simulate


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("robot")
    smap = d / "robot.toml"
    smap.write_text(MAP)
    return _log(d / "robot.dat"), smap


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rate") / "stand"
    simulate("stand", "anc", seed=4, overrides={"duration": 4.0}, out=out, compute=False)
    return out


def test_own_rate_2ms(tmp_path: Path, robot: tuple[Path, Path],
                      capsys: pytest.CaptureFixture) -> None:
    log, smap = robot
    out = tmp_path / "re"
    # --strict: a finding would make it exit 3 (tests/test_axes.py)
    assert _run(["reanalyze", str(log), "--signal-map", str(smap), "--strict",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "grid 2 ms (median sample interval of gyro_y: 2.000 ms)" in err
    assert "warning" not in err and "error" not in err  # no axis finding, no gate alarm
    frame = pd.read_parquet(out / "reanalysis.parquet")
    # every sample of the log on its own grid point: none dropped, none held twice
    assert len(frame) == int(DURATION_S * RATE_HZ)
    assert np.allclose(np.diff(frame["t"].to_numpy()), 0.002, rtol=0, atol=1e-12)
    assert _rms_deg(frame) < 0.5
    m = json.loads((out / "metrics.json").read_text())
    assert m["grid"] == {"period_s": 0.002,
                         "from": "median sample interval of gyro_y: 2.000 ms"}
    assert m["axes"] == []
    # the CoG identification keeps its time constants at 2 ms: a 1 s window of 500 samples
    assert m["choices"]["cog"]["window"] == 500
    assert "grid: 2 ms (median sample interval of gyro_y: 2.000 ms)" in \
        (out / "report.md").read_text()
    assert "grid: 2 ms" in (out / "report.html").read_text()


def test_dt_option_is_honoured(tmp_path: Path, robot: tuple[Path, Path],
                               capsys: pytest.CaptureFixture) -> None:
    log, smap = robot
    out = tmp_path / "re4"
    assert _run(["reanalyze", str(log), "--signal-map", str(smap), "--dt", "0.004",
                 "--out", str(out)]) == 0
    assert "grid 4 ms (--dt 0.004)" in capsys.readouterr().err
    frame = pd.read_parquet(out / "reanalysis.parquet")
    assert len(frame) == int(DURATION_S * RATE_HZ) // 2
    assert _rms_deg(frame) < 0.5
    m = json.loads((out / "metrics.json").read_text())
    assert m["grid"] == {"period_s": 0.004, "from": "--dt 0.004"}


@pytest.mark.parametrize(("dt", "why"), [("0", "must be a number of seconds > 0"),
                                         ("-0.002", "must be a number of seconds > 0"),
                                         ("nan", "must be a number of seconds > 0"),
                                         ("1.0", "samples every 2 ms"),
                                         ("0.0001", "samples every 2 ms")])
def test_bad_dt_one_line_exit_2(tmp_path: Path, robot: tuple[Path, Path],
                                capsys: pytest.CaptureFixture, dt: str, why: str) -> None:
    log, smap = robot
    out = tmp_path / "bad"
    assert _run(["reanalyze", str(log), "--signal-map", str(smap), "--dt", dt,
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "--dt " in err[0]
    assert why in err[0], err
    assert not out.exists()


def test_project_log_keeps_its_5ms_grid(run_dir: Path) -> None:
    # the project's logs: their own rate is the controller's 5 ms, every format
    for log in (run_dir, run_dir / "log.mcap", run_dir / "can.blf"):
        g = build_grid(resolve_source(log))
        assert log_period(g)[0] == 0.005, log
        assert g.period_ns == 5_000_000
    res = reanalyze(run_dir)
    assert res.metrics["grid"]["period_s"] == 0.005
    assert res.metrics["theta_off_vs_ctl_theta_hat"]["exact"]
    assert res.metrics["choices"]["controller_replay"] == "replayed at the controller's period"
    assert res.metrics["axes"] == []
    # --dt 0.005 is the same grid: the same numbers, bit for bit
    same = reanalyze(run_dir, dt=0.005)
    for c in ("theta_off", "theta_o_off", "replay_theta_hat"):
        np.testing.assert_array_equal(same.frame[c].to_numpy(), res.frame[c].to_numpy())
    assert same.metrics["grid"]["from"] == "--dt 0.005"


def test_other_rate_skips_the_controller_replay(run_dir: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    # the run directory's Parquet resampled to 10 ms (its truth beside it)
    res = reanalyze(run_dir, dt=0.01)
    m = res.metrics
    assert len(res.frame) == 400  # 800 samples of 5 ms
    assert m["grid"] == {"period_s": 0.01, "from": "--dt 0.01"}
    assert m["choices"]["controller_replay"].startswith(
        "not replayed: the grid is 10 ms, the run's controller ran every 5 ms")
    assert not any(c.startswith("replay_") for c in res.frame.columns)
    # the Kalman filter runs at the grid's 10 ms and still follows the truth
    assert m["theta_off_vs_theta"]["rms"] < np.radians(0.5)
    assert m["choices"]["cog"]["window"] == 100
    out = run_dir.parent / "o10"
    assert _run(["reanalyze", str(run_dir / "can.blf"), "--dt", "0.01",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "note: " in err and "not replayed: the grid is 10 ms" in err


def test_cog_parameters_at_another_period() -> None:
    cog = {"window": 200, "c0": 0.00282, "h_max": 0.01837, "mu": 1.5e-16, "d0": 1.0}
    assert cog_at_period(cog, 0.005, 0.005) == cog
    fast = cog_at_period(cog, 0.005, 0.002)
    assert fast["window"] == 500 and fast["d0"] == 1.0
    # the output filter's time constant in seconds is kept: (1 - c0')^(1/dt') the same
    for k in ("c0", "h_max"):
        assert (1 - fast[k]) ** (1 / 0.002) == pytest.approx((1 - cog[k]) ** (1 / 0.005),
                                                             rel=1e-12)
    assert fast["mu"] == pytest.approx(cog["mu"] * 0.4, rel=1e-12)


def test_median_period_rounding() -> None:
    from scorpio.pipeline.reanalysis.source import median_period

    # float seconds since the epoch (python-can's writers): ~0.2 µs of rounding noise
    epoch = 1_767_225_600.0
    for rate, expect in ((200.0, 5_000_000), (500.0, 2_000_000), (333.0, 3_003_000)):
        t = epoch + np.arange(2000) / rate
        ns = np.round(t * 1e9).astype(np.int64)
        assert median_period({"gyro_y": (ns, None)})[0] == expect
    # the gyro first; a channel with one sample, or only duplicated stamps, is skipped
    ch = {"acc_x": (np.arange(10) * 4_000_000, None), "gyro_y": (np.zeros(5), None)}
    assert median_period(ch) == (4_000_000, "median sample interval of acc_x: 4.000 ms")
    assert median_period({"enc_left": (np.arange(10), None)}) is None
