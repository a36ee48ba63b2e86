"""Alignment onto the controller grid and its timing report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from real_data import REAL

from scorpio.pipeline.logs.align import align, channel_timing, check_alive
from scorpio.pipeline.logs.signal_map import load_channels

MAPS = Path(__file__).resolve().parents[1] / "data" / "signal_maps"
MS = 1_000_000


def test_zoh_on_grid_is_exact() -> None:
    t = np.arange(100, dtype=np.int64) * 5 * MS + 10_000 * 5 * MS
    v = np.random.default_rng(0).normal(size=100)
    frame, rep = align({"acc_x": (t, v)})
    assert (frame["timestamp_ns"].to_numpy() == t).all()
    assert (frame["acc_x"].to_numpy() == v).all()  # bit for bit
    assert frame["t"].iloc[1] == 0.005 and rep.n_samples == 100 and rep.total_gaps == 0


def test_zoh_holds_last_sample_and_linear_interpolates() -> None:
    t = np.array([0, 10, 20, 30], dtype=np.int64) * MS
    v = np.array([0.0, 1.0, 2.0, 3.0])
    zoh, _ = align({"a": (t, v)})
    lin, _ = align({"a": (t, v)}, method="linear")
    assert zoh["a"].tolist() == [0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0]
    assert lin["a"].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]


def test_gaps_duplicates_out_of_order() -> None:
    t = np.arange(200, dtype=np.int64) * 5 * MS
    t = np.delete(t, np.arange(50, 70))          # a 105 ms gap
    t = np.insert(t, 10, t[10])                   # a duplicated sample
    t[[100, 101]] = t[[101, 100]]                 # one pair out of order
    v = t.astype(float)
    frame, rep = align({"a": (t, v)}, gap_factor=3.0)
    timing = rep.channels["a"]
    assert timing.duplicates == 1 and timing.out_of_order == 1
    assert len(timing.gaps) == 1
    assert timing.gaps[0].start_ns == 49 * 5 * MS and timing.gaps[0].end_ns == 70 * 5 * MS
    a = frame["a"].to_numpy()
    k = frame["timestamp_ns"].to_numpy() // (5 * MS)
    inside = (k > 49 + 3) & (k < 70)
    assert np.isnan(a[inside]).all()              # not held through the gap
    ok = ~np.isnan(a)
    assert (a[ok] <= frame["timestamp_ns"].to_numpy()[ok]).all()  # never from the future
    assert timing.nominal_period_ns == 5 * MS


def test_channel_before_first_sample_is_nan() -> None:
    a = (np.arange(10, dtype=np.int64) * 5 * MS, np.ones(10))
    b = (np.arange(5, 10, dtype=np.int64) * 5 * MS, np.zeros(5))
    frame, _ = align({"a": a, "b": b})
    assert np.isnan(frame["b"].to_numpy()[:5]).all() and (frame["b"].to_numpy()[5:] == 0).all()


def test_alive_counter() -> None:
    c = np.arange(1000) % 256
    c = np.delete(c, [100, 101, 500])    # 3 frames lost
    c = np.insert(c, 300, c[299])         # one duplicated
    t = np.arange(c.size, dtype=np.int64)
    rep = check_alive(t, c, 256)
    assert (rep.dropped, rep.duplicated, rep.resets) == (3, 1, 0)
    frame, arep = align({"x": (t, c.astype(float))}, period_ns=1, alive={"M": (t, c, 256)},
                        unknown_ids={"0x10": 5})
    assert arep.alive["M"].dropped == 3 and arep.unknown_ids == {"0x10": 5}


def test_channel_timing_keeps_last_of_equal_timestamps() -> None:
    _, idx = channel_timing(np.array([0, 5, 5, 10]))
    assert idx.tolist() == [0, 2, 3]


def test_real_log_on_the_5ms_grid() -> None:
    data = load_channels(REAL / "gnss_imu.MF4", MAPS / "css_gnss_imu.toml",
                         dbc=REAL / "gnss.dbc")
    frame, rep = align(data.channels)
    assert rep.channels["acc_x"].nominal_period_ns == pytest.approx(10 * MS, rel=0.01)
    assert rep.channels["acc_x"].gaps  # the IMU stream has 0.5 s holes
    first = min(int(t.min()) for t, _ in data.channels.values())
    last = max(int(t.max()) for t, _ in data.channels.values())
    assert abs(len(frame) - (last - first) / (5 * MS)) <= 2
    assert frame["timestamp_ns"].iloc[0] % (5 * MS) == 0
    assert np.isfinite(frame["acc_x"]).mean() > 0.9


def test_project_can_log_end_to_end(tmp_path: Path) -> None:
    """A CAN log written by the project's writer, mapped by scorpio.toml, on the grid."""
    import pandas as pd

    from scorpio.pipeline.logs.writers import can_writer as cw

    n = 400
    k = np.arange(n)
    cols = ["x", "v", "theta", "omega", "yaw", "yaw_rate", "i_left", "i_right", "u_left",
            "u_right", "theta_eq", "acc_x", "acc_z", "gyro_y", "gyro_z", "heading",
            "i_ref_left", "i_ref_right", "F_push", "payload_mass", "payload_x", "payload_z",
            "v_target", "yaw_rate_target", "ctl_theta_hat", "ctl_omega_hat", "ctl_bias_hat",
            "ctl_v_hat", "ctl_theta_target", "ctl_theta_o"]
    ts = pd.DataFrame({c: 0.01 * np.sin(k / 20.0 + i) for i, c in enumerate(cols)})
    ts["t"] = k * 0.005
    ts["acc_z"] = 9.8
    ts["enc_left"] = (k * 40_000).astype(np.int64)  # passes the 24-bit wrap
    ts["enc_right"] = -(k * 30_000).astype(np.int64)
    ts["fallen"] = False
    ts["support"] = k < 100
    path = tmp_path / "can.blf"
    cw.write_can(path, ts, params={"r": 0.19, "D": 0.45})
    data = load_channels(path, MAPS / "scorpio.toml", dbc=MAPS.parent / "scorpio.dbc")
    frame, rep = align(data.channels,
                       alive={m: (t, c, 256) for m, (t, c) in data.alive.items()},
                       t_start_ns=int(data.channels["acc_x"][0][0]))
    assert all(a.dropped == 0 and a.duplicated == 0 for a in rep.alive.values())
    assert rep.total_gaps == 0
    acc = data.channels["acc_x"][1]
    np.testing.assert_allclose(acc, ts["acc_x"].to_numpy(), atol=0.0012)
    enc = data.channels["enc_left"][1]
    assert (enc == ts["enc_left"].to_numpy()).all()  # unwrapped across 2^24
    assert (data.channels["support"][1] == ts["support"].to_numpy()[::10]).all()  # 50 ms
    # the IMU frames sit on the grid: zero-order hold returns them unchanged
    assert np.array_equal(frame["acc_x"].to_numpy()[: len(acc)], acc)


def test_last_sample_index_equals_searchsorted() -> None:
    """The one-pass index on the uniform grid is searchsorted's, on jittered, duplicated,
    early and late samples."""
    from scorpio.pipeline.logs.align import last_sample_index

    rng = np.random.default_rng(16)
    for tol in (0, 1000, 4_000_000):
        ts = np.sort(np.r_[rng.integers(-10**9, 3 * 10**9, 5000),
                           np.arange(0, 2 * 10**9, 5_000_000),
                           np.arange(0, 10**9, 5_000_000) + 1]).astype(np.int64)
        grid = np.arange(3, 400, dtype=np.int64) * 5_000_000
        want = np.searchsorted(ts, grid + tol, side="right") - 1
        np.testing.assert_array_equal(last_sample_index(ts, grid, tol), want)
        np.testing.assert_array_equal(last_sample_index(ts[:1], grid, tol),
                                      np.searchsorted(ts[:1], grid + tol, side="right") - 1)


def test_consume_gives_the_same_frame_and_empties_the_channels() -> None:
    # shared timestamps (one message, two signals), one out of order, one duplicated
    rng = np.random.default_rng(3)
    t1 = np.sort(rng.integers(0, 2_000 * MS, 300)).astype(np.int64)
    t1[[5, 6]] = t1[[6, 5]]
    t2 = np.arange(0, 2_000 * MS, 10 * MS, dtype=np.int64)
    t2[40] = t2[39]

    def channels() -> dict:
        return {"a": (t1, rng.normal(size=t1.size)), "b": (t1, rng.normal(size=t1.size)),
                "c": (t2, rng.normal(size=t2.size))}

    rng = np.random.default_rng(4)
    kept = channels()
    rng = np.random.default_rng(4)
    eaten = channels()
    f1, r1 = align(kept)
    f2, r2 = align(eaten, consume=True)
    assert f1.equals(f2) and r1 == r2
    assert eaten == {} and list(kept) == ["a", "b", "c"]
