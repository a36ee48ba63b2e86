"""A realistic synthetic run timeseries, for the writers' tests and benchmark (test-only:
not shipped in the package; ``benchmarks/bench_writers.py`` imports it from here)."""

from __future__ import annotations

import numpy as np
import pandas as pd

ACC_LSB = 39.2266 / 32768  # the FMU's 16-bit accelerometer quantum
GYRO_LSB = 8.7266 / 32768  # the FMU's 16-bit gyro quantum

CTL_NAMES = (
    "theta_hat", "omega_hat", "bias_hat", "v_hat", "yaw_hat", "theta_target", "theta_o",
    "u_att", "u_speed", "u_steer",
)


def synthetic_timeseries(n: int = 2000, seed: int = 0, dt: float = 0.005) -> pd.DataFrame:
    """A DataFrame with every column of ``docs/interfaces.md`` and ten ``ctl_*`` columns.

    Parameters
    ----------
    n : int
        Rows (controller ticks).
    seed : int
        Noise seed.
    dt : float
        Controller period, s.

    Returns
    -------
    pandas.DataFrame
        Signals of a robot balancing, pushed and driven, with quantized sensors.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    theta = 0.03 * np.sin(2 * np.pi * 0.7 * t) * np.exp(-0.1 * t) + 0.002 * rng.standard_normal(n)
    omega = np.gradient(theta, dt)
    v = 0.8 * np.sin(2 * np.pi * 0.05 * t)
    x = np.cumsum(v) * dt
    yaw_rate = 0.3 * np.sin(2 * np.pi * 0.03 * t)
    yaw = np.cumsum(yaw_rate) * dt
    i_left = 12 * np.sin(2 * np.pi * 0.9 * t) + rng.standard_normal(n)
    i_right = i_left + 2 * np.sin(2 * np.pi * 0.2 * t)
    g = 9.81
    acc_x = np.rint((-g * np.sin(theta) + 0.05 * rng.standard_normal(n)) / ACC_LSB) * ACC_LSB
    acc_z = np.rint((g * np.cos(theta) + 0.05 * rng.standard_normal(n)) / ACC_LSB) * ACC_LSB
    gyro_y = np.rint((omega + 0.005 + 0.002 * rng.standard_normal(n)) / GYRO_LSB) * GYRO_LSB
    gyro_z = np.rint((yaw_rate + 0.005) / GYRO_LSB) * GYRO_LSB
    wheel = x / 0.19 - theta
    enc = np.rint(wheel * 4096 / (2 * np.pi)).astype(np.int64)
    push = np.where((t > 2.0) & (t < 2.3), 150 * np.sin(np.pi * (t - 2.0) / 0.3), 0.0)
    support = t < 0.5
    cols: dict[str, object] = {
        "t": t, "x": x, "v": v, "theta": theta, "omega": omega, "yaw": yaw,
        "yaw_rate": yaw_rate, "i_left": i_left, "i_right": i_right,
        "u_left": 0.37 * i_left + 2.48 * wheel, "u_right": 0.37 * i_right + 2.48 * wheel,
        "theta_eq": np.where(t > 3.0, -0.012, 0.0), "fallen": np.zeros(n, bool),
        "acc_x": acc_x, "acc_z": acc_z, "gyro_y": gyro_y, "gyro_z": gyro_z,
        "enc_left": enc - 3, "enc_right": enc + 5,
        "heading": yaw + 0.01 * rng.standard_normal(n) + 0.002 * np.abs(i_left + i_right),
        "i_ref_left": i_left + 0.3 * rng.standard_normal(n),
        "i_ref_right": i_right + 0.3 * rng.standard_normal(n),
        "F_push": push, "payload_mass": np.where(t > 3.0, 5.0, 0.0),
        "payload_x": np.where(t > 3.0, 0.1, 0.0), "payload_z": np.where(t > 3.0, 0.4, 0.0),
        "support": support, "v_target": np.round(v, 2), "yaw_rate_target": np.round(yaw_rate, 2),
    }
    for k, name in enumerate(CTL_NAMES):
        cols[f"ctl_{name}"] = 0.01 * (k + 1) * np.sin(2 * np.pi * 0.1 * (k + 1) * t + k)
    return pd.DataFrame(cols)
