"""Offline reanalysis (pipeline/reanalysis/, pipeline/reanalysis/offline_kalman.py).

Bounds measured (docs/reanalysis.md): the offline replay of an ANC run equals the online
``ctl_theta_hat`` and ``ctl_theta_o`` bit for bit from ``timeseries.parquet``, from
``log.mcap`` (IMU restored onto the DBC grid) and from ``can.blf`` (the IMU decodes
exactly); against the CAN log's own ``CtrlThetaHat`` (5e-5 rad LSB) the difference is at
most half an LSB. The identified θ_o at the end of cog_change / push_loaded runs is within
2.1 mrad of the truth θ_eq over seeds 1-4 (bound 4 mrad). The real log's offline pitch
differs from the device's Pitch (0.0 throughout) by RMS 0.0134 rad, max 0.035 rad.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from real_data import REAL

from scorpio.errors import ConfigError
from scorpio.pipeline.reanalysis import reanalyze, replay_cog, write_outputs
from scorpio.pipeline.reanalysis.offline_kalman import run_fast, run_step, theta_acc
from scorpio.pipeline.sim.runner import simulate

KF = dict(q_theta=1e-8, q_omega=4e-4, q_bias=2e-10, r_theta=4e-4, r_omega=4e-6,
          p0_theta=1e-2, p0_omega=1e-2, p0_bias=1e-4)


@pytest.fixture(scope="module")
def cog_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("re") / "cog"
    simulate("cog_change", "anc", seed=1, out=out, compute=False)
    return out


@pytest.fixture(scope="module")
def ts(cog_run: Path) -> pd.DataFrame:
    return pd.read_parquet(cog_run / "timeseries.parquet")


def test_parquet_replay_bit_exact(cog_run: Path, ts: pd.DataFrame) -> None:
    r = reanalyze(cog_run)
    f = r.frame
    for off, on in (("theta_off", "ctl_theta_hat"), ("omega_off", "ctl_omega_hat"),
                    ("bias_off", "ctl_bias_hat"), ("theta_o_off", "ctl_theta_o"),
                    ("replay_theta_hat", "ctl_theta_hat"), ("replay_theta_o", "ctl_theta_o")):
        assert np.array_equal(f[off].to_numpy(), ts[on].to_numpy()), off
    assert r.metrics["theta_off_vs_ctl_theta_hat"]["exact"]
    assert r.metrics["choices"]["u_I"] == "logged ctl_u_I"


def test_mcap_replay_bit_exact(cog_run: Path, ts: pd.DataFrame) -> None:
    r = reanalyze(cog_run / "log.mcap")
    f = r.frame
    assert len(f) == len(ts)
    # the MCAP holds 15 significant digits; the IMU is restored onto the DBC grid
    assert np.array_equal(f["acc_x"].to_numpy(), ts["acc_x"].to_numpy())
    assert np.array_equal(f["theta_off"].to_numpy(), ts["ctl_theta_hat"].to_numpy())
    assert np.array_equal(f["theta_o_off"].to_numpy(), ts["ctl_theta_o"].to_numpy())
    # against the MCAP's own (printed) online values: within its print precision
    assert r.metrics["theta_off_vs_ctl_theta_hat"]["max_abs"] <= 1e-15


def test_mcap_alone_uses_its_metadata(tmp_path: Path, cog_run: Path,
                                      ts: pd.DataFrame) -> None:
    import shutil

    shutil.copy(cog_run / "log.mcap", tmp_path / "x.mcap")   # no run.json beside it
    r = reanalyze(tmp_path / "x.mcap")
    assert r.metrics["choices"]["parameters"].startswith("the log's run metadata")
    assert np.array_equal(r.frame["theta_off"].to_numpy(), ts["ctl_theta_hat"].to_numpy())


def test_blf_replay(cog_run: Path, ts: pd.DataFrame) -> None:
    r = reanalyze(cog_run / "can.blf")
    f = r.frame
    n = len(ts)
    assert np.array_equal(f["theta_off"].to_numpy()[:n], ts["ctl_theta_hat"].to_numpy())
    assert np.array_equal(f["theta_o_off"].to_numpy()[:n], ts["ctl_theta_o"].to_numpy())
    m = r.metrics["theta_off_vs_ctl_theta_hat"]   # CtrlThetaHat: 5e-5 rad per LSB, 10 ms
    assert m["n"] == n // 2 and m["max_abs"] <= 2.5e-5 + 1e-12
    assert r.metrics["theta_o_off_vs_ctl_theta_o"]["max_abs"] <= 2.5e-5 + 1e-12
    assert "4 ms tolerance" in " ".join(r.metrics["choices"]["notes"])


@pytest.mark.parametrize("gate", [0.0, 3.0])
def test_fast_kalman_equals_step_filter(ts: pd.DataFrame, gate: float) -> None:
    rng = np.random.default_rng(3)
    ta = theta_acc(ts["acc_x"].to_numpy(), ts["acc_z"].to_numpy())
    gy = ts["gyro_y"].to_numpy()
    # long enough for the gain to converge and the constant-gain path to run
    z0 = np.concatenate([ta] * 5 + [0.01 * rng.standard_normal(40000)])
    z1 = np.concatenate([gy] * 5 + [0.002 * rng.standard_normal(40000)])
    p = dict(KF, gate=gate)
    ref = run_step(z0, z1, 0.005, p)
    got = run_fast(z0, z1, 0.005, p)
    assert got.n_transient < len(z0)
    diff = np.abs(np.column_stack([got.theta, got.omega, got.bias]) - ref).max()
    assert diff <= 1e-9
    if gate:
        assert got.gated > 0 and got.stepped > 0


def test_theta_acc_is_math_atan2() -> None:
    import math

    ax = np.array([0.1, -2.0, 0.0])
    az = np.array([9.8, 9.7, -1.0])
    assert theta_acc(ax, az).tolist() == [math.atan2(-a, b)
                                          for a, b in zip(ax, az, strict=True)]


#: The ANC as shipped before the tuning, whose CoG compensator converges within these
#: scenarios. The tuned ANC (data/controllers/anc.toml) converges slower — its objectives
#: reward holding position, not identifying θ_eq (docs/controllers.md) — so the
#: identification itself is tested with this set; the tuned gains are checked below.
BEFORE_TUNING = Path(__file__).parent / "data" / "anc_before_tuning.toml"


@pytest.mark.parametrize("scenario", ["cog_change", "push_loaded"])
def test_identified_offset_near_truth(tmp_path: Path, scenario: str) -> None:
    from scorpio.controllers import make_controller

    simulate(scenario, make_controller("anc", params_file=BEFORE_TUNING), seed=2,
             out=tmp_path / "r", logs="none", compute=False)
    r = reanalyze(tmp_path / "r")
    e = r.metrics["identified_offset_end"]
    assert abs(e["error"]) < 4e-3, e          # measured <= 2.1 mrad, seeds 1-4
    if scenario == "push_loaded":             # constant theta_eq: the batch offset fits
        assert abs(r.metrics["batch_offset"]["error_vs_theta_eq"]) < 3e-3


def test_tuned_anc_identification_is_replayed_and_reported(tmp_path: Path) -> None:
    # with the shipped (tuned) gains the offline identification is the online one, and
    # its error at the end of push_loaded is what docs/controllers.md reports (22.6 mrad)
    simulate("push_loaded", "anc", seed=2, out=tmp_path / "r", logs="none", compute=False)
    r = reanalyze(tmp_path / "r")
    assert r.metrics["theta_o_off_vs_ctl_theta_o"]["max_abs"] == 0.0
    assert 0.015 < abs(r.metrics["identified_offset_end"]["error"]) < 0.030


def test_real_log_vs_device_pitch() -> None:
    r = reanalyze(REAL / "gnss_imu.MF4", dbc=REAL / "gnss.dbc",
                  signal_map=Path(__file__).parents[1] / "data/signal_maps/css_gnss_imu.toml")
    m = r.metrics
    ref = m["theta_off_vs_ref_pitch"]
    assert m["ref_pitch_summary"]["min"] == m["ref_pitch_summary"]["max"] == 0.0
    # on the log's own 10 ms grid (its IMU's median sample interval; 9,662 points and
    # RMS 0.0134, max 0.035 on the fixed 5 ms grid before issue 25)
    assert m["grid"]["period_s"] == 0.01
    assert ref["n"] > 4500 and ref["rms"] < 0.02 and ref["max_abs"] < 0.05  # 0.0128, 0.021
    assert m["theta_acc_vs_ref_pitch"]["max_abs"] > ref["max_abs"]  # the filter smooths
    assert abs(m["batch_offset"]["median"] - 0.0125) < 0.003     # +0.72 deg at rest
    assert m["choices"]["u_I"].startswith("none in the log")
    assert np.array_equal(r.frame["theta_fast"].to_numpy(), r.frame["theta_off"].to_numpy())


def test_overrides_and_csv(tmp_path: Path, cog_run: Path, ts: pd.DataFrame) -> None:
    r = reanalyze(cog_run, overrides=["kf.gate=0", "kf.r_theta=1e-3"])
    assert r.metrics["kalman"]["fast"]["max_abs_diff_theta"] <= 1e-9
    assert not r.metrics["theta_off_vs_ctl_theta_hat"]["exact"]
    with pytest.raises(ConfigError, match="unknown key 'nope'"):
        reanalyze(cog_run, overrides=["kf.nope=1"])
    csv = tmp_path / "imu.csv"
    ts[["t", "acc_x", "acc_z", "gyro_y"]].to_csv(csv, index=False, float_format="%.17g")
    r = reanalyze(csv)
    assert np.array_equal(r.frame["theta_off"].to_numpy(), ts["ctl_theta_hat"].to_numpy())
    assert r.metrics["choices"]["u_I"].startswith("none in the log")
    assert np.isfinite(r.frame["theta_o_off"]).all()


def test_pitch_only_cog_tracks_mean_pitch() -> None:
    params = {"cog": dict(window=200, d0=1.0, mu=1e-14, h_max=0.002, c0=0.01,
                          threshold=0.003, theta_o0=0.0, theta_max=0.2, enabled=True)}
    rng = np.random.default_rng(0)
    th = 0.03 + 0.002 * rng.standard_normal(20000)
    to = replay_cog(th, None, params)
    assert abs(to[-1] - 0.03) < 0.0035      # converges to within the freeze threshold


def test_write_outputs_atomic_on_interrupt(tmp_path: Path, cog_run: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import scorpio.pipeline.reanalysis.outputs as ra_outputs

    r = reanalyze(cog_run, controller=False)

    def boom(*a: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(ra_outputs, "_figures", boom)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(r, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []
