"""Offline Kalman filter throughput: the vectorised filter vs filterpy vs the online one.

Usage::

    .venv/bin/python benchmarks/bench_kalman.py [--samples 200000] [--reps 5] [--out FILE]

Data: the raw IMU of a ``cog_change`` run (seed 1, 8,000 ticks) repeated to
``--samples`` samples: ``z = [atan2(-acc_x, acc_z), gyro_y]``. Parameters: the
``[kalman]`` table of ``data/controllers/anc.toml`` **without the gate** (filterpy's
filter has none; the gated filter is data-dependent, see docs/reanalysis.md).

Measured on the same data in the same run (samples/s, medians of ``--reps``):

- ``offline (warm)``: :func:`scorpio.pipeline.reanalysis.offline_kalman.run_fast`, gain sequence
  already cached (a second log with the same parameters);
- ``offline (cold)``: the same with the gain cache cleared (the gain recursion until
  convergence, ~19,000 steps, is included);
- ``online step filter``: :class:`scorpio.controllers.kalman.AttitudeKalman` step by step;
- ``filterpy``: ``filterpy.kalman.KalmanFilter`` ``predict()`` + ``update(z)`` per sample
  (F, H, Q = diag(q), R = diag(r), P0 as ours; x0 from the first measurement like ours).

All three equal the step filter to 1e-9 (checked, max |difference| printed).
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from pathlib import Path

import numpy as np
from timing import timed


def data(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Accelerometer pitch and gyro of a cog_change run, tiled to ``n`` samples."""
    import pandas as pd

    from scorpio.pipeline.reanalysis.offline_kalman import theta_acc
    from scorpio.pipeline.sim.runner import simulate

    with tempfile.TemporaryDirectory() as tmp:
        simulate("cog_change", "anc", seed=1, out=Path(tmp) / "r", logs="none",
                 compute=False)
        ts = pd.read_parquet(Path(tmp) / "r" / "timeseries.parquet")
    ta = theta_acc(ts["acc_x"].to_numpy(), ts["acc_z"].to_numpy())
    gy = ts["gyro_y"].to_numpy()
    reps = -(-n // len(ta))
    return np.tile(ta, reps)[:n], np.tile(gy, reps)[:n]


def filterpy_run(z0: np.ndarray, z1: np.ndarray, dt: float, p: dict) -> np.ndarray:
    """filterpy's KalmanFilter predict/update loop; returns (n, 3)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.F = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    kf.Q = np.diag([p["q_theta"], p["q_omega"], p["q_bias"]])
    kf.R = np.diag([p["r_theta"], p["r_omega"]])
    kf.P = np.diag([p["p0_theta"], p["p0_omega"], p["p0_bias"]])
    kf.x = np.array([[z0[0]], [z1[0]], [0.0]])
    out = np.empty((len(z0), 3))
    z = np.column_stack([z0, z1])
    for k in range(len(z0)):
        kf.predict()
        kf.update(z[k])
        out[k] = kf.x[:, 0]
    return out




def main() -> None:
    from scorpio.controllers.params import load_params
    from scorpio.pipeline.reanalysis import offline_kalman as ko
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--filterpy-samples", type=int, default=50_000,
                    help="filterpy runs on the first N samples (it is slow); rates compared")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    params = load_params("anc")
    dt = params["robot"]["dt"]
    p = {k: params["kalman"][k] for k in ko.KF_KEYS}
    p["gate"] = 0.0
    z0, z1 = data(args.samples)
    n, nf = len(z0), min(args.filterpy_samples, len(z0))

    def cold() -> object:
        ko._gains_cached.cache_clear()
        return ko.run_fast(z0, z1, dt, p)

    t_cold, _ = timed(cold, args.reps)
    t_warm, fast = timed(lambda: ko.run_fast(z0, z1, dt, p), args.reps)
    t_step, ref = timed(lambda: ko.run_step(z0, z1, dt, p), max(1, args.reps // 2))
    t_fp, fp = timed(lambda: filterpy_run(z0[:nf], z1[:nf], dt, p), max(1, args.reps // 2))
    got = np.column_stack([fast.theta, fast.omega, fast.bias])
    d_fast = float(np.abs(got - ref).max())
    d_fp = float(np.abs(fp - ref[:nf]).max())
    assert d_fast <= 1e-9 and d_fp <= 1e-9, (d_fast, d_fp)
    rate = {"offline (warm)": n / t_warm, "offline (cold)": n / t_cold,
            "online step filter": n / t_step, "filterpy": nf / t_fp}
    lines = [f"Kalman, {n:,} samples (filterpy {nf:,}), median of {args.reps}, "
             f"{platform.processor() or platform.machine()}, python {platform.python_version()}",
             "| method | samples/s | vs filterpy |", "| --- | ---: | ---: |"]
    for k, v in rate.items():
        lines.append(f"| {k} | {v:,.0f} | {v / rate['filterpy']:.1f}× |")
    lines.append(f"max |offline - step| = {d_fast:.1e}, max |filterpy - step| = {d_fp:.1e}; "
                 f"gain converged after {fast.n_transient:,} steps")
    text = "\n".join(lines)
    print(text)
    if args.out:
        with args.out.open("a") as fh:
            fh.write(text + "\n\n")


if __name__ == "__main__":
    main()
