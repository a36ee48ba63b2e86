"""The array blocks of the controllers' front end and loops (issue 22) against their
scalar blocks: N runs with different parameters and inputs, masked steps and resets,
every output and state equal bit for bit at every tick (``int64`` views: -0.0 and NaN
payloads count)."""

from __future__ import annotations

import numpy as np
import pytest

from scorpio.controllers.kalman import AttitudeKalman, AttitudeKalmanArray
from scorpio.controllers.window import SlidingWindow, SlidingWindowArray, python_sum

N = 6
TICKS = 2000


def bits(x) -> np.ndarray:
    """Bit pattern of float values (an array, or a list of Python floats)."""
    return np.asarray(x, dtype=np.float64).view(np.int64)


def assert_same(array_value, scalar_values, what: str, tick: int) -> None:
    a = np.asarray(array_value)
    s = np.asarray(scalar_values, dtype=a.dtype)
    if a.dtype == np.float64:
        ok = np.array_equal(bits(a), bits(s))
    else:
        ok = np.array_equal(a, s)
    assert ok, f"{what} differs at tick {tick}: array {a!r}, scalar {s!r}"


def masks(rng: np.random.Generator, n: int = N) -> np.ndarray | None:
    """A random mask one tick in two (about a third of the runs out), else None."""
    if rng.random() < 0.5:
        return None
    return rng.random(n) > 0.33


def test_python_sum_is_builtin_sum() -> None:
    rng = np.random.default_rng(1)
    rows = rng.normal(0.0, 1.0, (12, 400)) * 10.0 ** rng.integers(-8, 9, (12, 400))
    rows[:, 0] = -0.0
    rows[3, 1] = np.inf
    got = python_sum(rows)
    want = [sum(rows[:, c].tolist()) for c in range(rows.shape[1])]
    assert np.array_equal(bits(got), bits(want))

@pytest.mark.parametrize("length", [1, 10])
def test_sliding_window(length: int) -> None:
    rng = np.random.default_rng(length)
    scalars = [SlidingWindow(length) for _ in range(N)]
    arr = SlidingWindowArray(length, N)
    offset = rng.normal(0.0, 100.0, N)  # large means: the drift the recomputation kills
    for k in range(TICKS):
        x = offset + rng.normal(0.0, 1.0, N)
        if k % 97 == 5:
            x[k % N] = -0.0
        if k % 503 == 400:  # reset some runs
            m = rng.random(N) > 0.5
            arr.reset(m)
            for r in np.flatnonzero(m):
                scalars[r].reset()
        m = masks(rng)
        got = arr.push(x, m)
        want = []
        for r, w in enumerate(scalars):
            if m is None or m[r]:
                w.push(float(x[r]))
            want.append(w.mean)
        assert_same(got, want, "push", k)
        assert_same(arr.mean, want, "mean", k)
        assert_same(arr.var, [w.var for w in scalars], "var", k)
        assert_same(arr.count, [w.count for w in scalars], "count", k)
        assert_same(arr.full, [w.full for w in scalars], "full", k)


KALMAN_STATE = AttitudeKalmanArray._STATE


def test_attitude_kalman() -> None:
    rng = np.random.default_rng(2)
    kw = {"q_theta": rng.uniform(1e-9, 1e-7, N), "q_omega": rng.uniform(1e-4, 1e-3, N),
          "q_bias": rng.uniform(1e-11, 1e-9, N), "r_theta": rng.uniform(1e-4, 1e-3, N),
          "r_omega": rng.uniform(1e-6, 1e-5, N), "p0_theta": rng.uniform(1e-3, 1e-1, N),
          "p0_omega": rng.uniform(1e-3, 1e-1, N), "p0_bias": rng.uniform(1e-5, 1e-3, N),
          "gate": np.array([3.0, 0.0, 2.5, 3.0, 0.0, 1.5])}
    scalars = [AttitudeKalman(0.005, **{k: float(v[r]) for k, v in kw.items()})
               for r in range(N)]
    arr = AttitudeKalmanArray(0.005, **kw)
    theta = np.zeros(N)
    for k in range(TICKS):
        theta = 0.99 * theta + rng.normal(0.0, 0.01, N)
        th_meas = theta + rng.normal(0.0, 0.02, N)
        th_meas[rng.random(N) < 0.03] += rng.normal(0.0, 0.5)  # pushes: the gate acts
        gyro = rng.normal(0.01, 0.3, N)
        if k % 701 == 600:
            m = rng.random(N) > 0.5
            arr.reset(m)
            for r in np.flatnonzero(m):
                scalars[r].reset()
        m = masks(rng)
        got = arr.update(th_meas, gyro, m)
        for r, f in enumerate(scalars):
            if m is None or m[r]:
                f.update(float(th_meas[r]), float(gyro[r]))
        assert_same(got, [f.theta for f in scalars], "theta", k)
        for name in KALMAN_STATE:
            assert_same(getattr(arr, name), [getattr(f, name) for f in scalars], name, k)
    assert arr.n_gated.sum() > 10 and arr.n_gated[1] == 0
    acc_x, acc_z = rng.normal(0.0, 3.0, 500), rng.normal(9.8, 1.0, 500)
    want = [AttitudeKalman.theta_acc(a, b) for a, b in zip(acc_x.tolist(), acc_z.tolist(),
                                                            strict=True)]
    assert_same(AttitudeKalmanArray.theta_acc(acc_x, acc_z), want, "theta_acc", 0)
