"""The array blocks of the controllers' front end and loops (issue 22) against their
scalar blocks: N runs with different parameters and inputs, masked steps and resets,
every output and state equal bit for bit at every tick (``int64`` views: -0.0 and NaN
payloads count)."""

from __future__ import annotations

import math
import operator

import numpy as np
import pytest

from scorpio.controllers.array import MeasurementArray
from scorpio.controllers.frontend import FrontEnd, FrontEndArray
from scorpio.controllers.kalman import AttitudeKalman, AttitudeKalmanArray
from scorpio.controllers.params import load_params
from scorpio.controllers.speed import (
    SpeedLoop,
    SpeedLoopArray,
    VelocityEstimator,
    VelocityEstimatorArray,
)
from scorpio.controllers.steering import (
    SteeringLoop,
    SteeringLoopArray,
    YawEstimator,
    YawEstimatorArray,
    wrap,
    wrap_array,
)
from scorpio.controllers.window import (
    Limit,
    SlidingWindow,
    SlidingWindowArray,
    python_sum,
    saturate,
)

N = 6
TICKS = 1200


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

@pytest.mark.parametrize(("length", "masked"), [(1, True), (10, True), (10, False)])
def test_sliding_window(length: int, masked: bool) -> None:
    """Masked pushes and resets, or none (every run's counters equal: the block's
    uniform path, whole resets)."""
    rng = np.random.default_rng(length)
    scalars = [SlidingWindow(length) for _ in range(N)]
    arr = SlidingWindowArray(length, N)
    offset = rng.normal(0.0, 100.0, N)  # large means: the drift the recomputation kills
    for k in range(TICKS):
        x = offset + rng.normal(0.0, 1.0, N)
        if k % 97 == 5:
            x[k % N] = -0.0
        if k % 503 == 400:  # reset some runs, or all
            m = rng.random(N) > 0.5 if masked else np.ones(N, dtype=bool)
            arr.reset(m if masked else None)
            for r in np.flatnonzero(m):
                scalars[r].reset()
        m = masks(rng) if masked else None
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


@pytest.mark.parametrize("gates", [[3.0, 0.0, 2.5, 3.0, 0.0, 1.5], [0.0] * N])
def test_attitude_kalman(gates: list[float]) -> None:
    rng = np.random.default_rng(2)
    kw = {"q_theta": rng.uniform(1e-9, 1e-7, N), "q_omega": rng.uniform(1e-4, 1e-3, N),
          "q_bias": rng.uniform(1e-11, 1e-9, N), "r_theta": rng.uniform(1e-4, 1e-3, N),
          "r_omega": rng.uniform(1e-6, 1e-5, N), "p0_theta": rng.uniform(1e-3, 1e-1, N),
          "p0_omega": rng.uniform(1e-3, 1e-1, N), "p0_bias": rng.uniform(1e-5, 1e-3, N),
          "gate": np.array(gates)}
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
    assert (arr.n_gated.sum() > 10) == any(gates) and arr.n_gated[1] == 0
    acc_x, acc_z = rng.normal(0.0, 3.0, 500), rng.normal(9.8, 1.0, 500)
    want = [AttitudeKalman.theta_acc(a, b) for a, b in zip(acc_x.tolist(), acc_z.tolist(),
                                                            strict=True)]
    assert_same(AttitudeKalmanArray.theta_acc(acc_x, acc_z), want, "theta_acc", 0)


def test_velocity_estimator() -> None:
    rng = np.random.default_rng(3)
    r = rng.uniform(0.1, 0.3, N)
    scalars = [VelocityEstimator(float(r[j]), 2048, 0.005, 7) for j in range(N)]
    arr = VelocityEstimatorArray(r, 2048, 0.005, 7)
    enc = rng.integers(-10**6, 10**6, (2, N))
    for k in range(TICKS):
        enc = enc + rng.integers(-40, 60, (2, N))
        omega, theta = rng.normal(0.0, 0.5, N), rng.normal(0.0, 0.05, N)
        if k % 601 == 500:
            m = rng.random(N) > 0.5
            arr.reset(m)
            for j in np.flatnonzero(m):
                scalars[j].reset()
        m = masks(rng)
        got = arr.update(enc[0], enc[1], omega, theta, m)
        for j, e in enumerate(scalars):
            if m is None or m[j]:
                e.update(int(enc[0, j]), int(enc[1, j]), float(omega[j]), float(theta[j]))
        assert_same(got, [e.v for e in scalars], "v", k)
        for name in ("v", "v_left", "v_right", "x"):
            assert_same(getattr(arr, name), [getattr(e, name) for e in scalars], name, k)


def test_speed_loop() -> None:
    rng = np.random.default_rng(4)
    kw = {"k0": rng.uniform(0.1, 1.0, N), "k1": rng.uniform(0.0, 0.5, N),
          "k2": rng.uniform(0.0, 0.1, N), "w0": np.array([0.0, 1.0, 5.0, 0.0, 2.0, 40.0]),
          "w1": np.array([0.0, 2.0, 0.5, 3.0, 0.0, 1.0]),
          "w2": np.array([0.0, 0.0, 3.0, 1.0, 2.0, 50.0]), "out_max": rng.uniform(0.1, 0.2, N),
          "integral_limit": rng.uniform(0.01, 0.05, N)}
    scalars = [SpeedLoop(**{a: float(v[j]) for a, v in kw.items()}, dt=0.005)
               for j in range(N)]
    arr = SpeedLoopArray(**kw, dt=0.005)
    n_sat = n_clamp = 0
    for k in range(TICKS):
        vt = np.where(rng.random(N) < 0.7, 0.0, rng.normal(0.0, 1.0, N))
        vh = rng.normal(0.0, 0.8, N)
        gain = rng.uniform(0.5, 2.0, N) if k % 3 else 1.0
        if k % 557 == 400:
            m = rng.random(N) > 0.5
            arr.reset(m)
            for j in np.flatnonzero(m):
                scalars[j].reset()
        act = rng.random(N)
        stepping, holding = act < 0.7, act > 0.85
        arr.hold(vt, vh, holding)
        got = arr.step(vt, vh, gain, None if stepping.all() else stepping)
        g = np.broadcast_to(gain, (N,))
        for j, s in enumerate(scalars):
            if holding[j]:
                s.hold(float(vt[j]), float(vh[j]))
            if stepping[j]:
                s.step(float(vt[j]), float(vh[j]), float(g[j]))
        assert_same(got, [s.u for s in scalars], "u", k)
        n_sat += int((np.abs(got) == arr.out_max).sum())
        n_clamp += int((np.abs(arr.e1) == arr.e1_max).sum())
        for name in SpeedLoopArray._STATE:
            assert_same(getattr(arr, name), [getattr(s, name) for s in scalars], name, k)
    assert_same(arr.e1_max, [s.e1_max for s in scalars], "e1_max", 0)
    # the saturations and the integral clamp were exercised
    assert n_sat > 0 and n_clamp > 0


def test_wrap() -> None:
    rng = np.random.default_rng(5)
    a = np.concatenate([rng.normal(0.0, 10.0, 2000), [math.pi, -math.pi, 0.0, -0.0,
                                                      3 * math.pi, 1e6]])
    assert_same(wrap_array(a), [wrap(x) for x in a.tolist()], "wrap", 0)


def test_yaw_estimator() -> None:
    rng = np.random.default_rng(6)
    kc, kb = rng.uniform(0.0, 0.05, N), rng.uniform(0.0, 1e-3, N)
    scalars = [YawEstimator(0.005, float(kc[j]), float(kb[j])) for j in range(N)]
    arr = YawEstimatorArray(0.005, kc, kb)
    truth = rng.uniform(-3.0, 3.0, N)
    for k in range(TICKS):
        rate = rng.normal(0.0, 2.0, N)
        truth = truth + 0.005 * rate
        heading = np.array([wrap(x) for x in truth.tolist()]) + rng.normal(0.0, 0.05, N)
        gz = rate + 0.01 + rng.normal(0.0, 0.01, N)
        if k % 613 == 500:
            m = rng.random(N) > 0.5
            arr.reset(m)
            for j in np.flatnonzero(m):
                scalars[j].reset()
        m = masks(rng)
        got = arr.update(gz, heading, m)
        for j, e in enumerate(scalars):
            if m is None or m[j]:
                e.update(float(gz[j]), float(heading[j]))
        assert_same(got, [e.yaw for e in scalars], "yaw", k)
        for name in ("yaw", "bias", "rate"):
            assert_same(getattr(arr, name), [getattr(e, name) for e in scalars], name, k)


def test_steering_loop() -> None:
    rng = np.random.default_rng(7)
    k0, kr, om = rng.uniform(0.0, 50.0, N), rng.uniform(0.0, 50.0, N), rng.uniform(5, 15, N)
    scalars = [SteeringLoop(float(k0[j]), float(kr[j]), float(om[j])) for j in range(N)]
    arr = SteeringLoopArray(k0, kr, om)
    n_hold = n_sat = 0
    for k in range(TICKS):
        # mostly zero commands (the heading is held), -0.0 among them
        vt = np.where(rng.random(N) < 0.6, 0.0, rng.normal(0.0, 1.0, N))
        wt = np.where(rng.random(N) < 0.6, -0.0, rng.normal(0.0, 1.0, N))
        yaw, yr = rng.normal(0.0, 3.0, N), rng.normal(0.0, 1.0, N)
        gain = rng.uniform(0.5, 2.0, N) if k % 2 else 1.0
        if k % 401 == 300:
            m = rng.random(N) > 0.5
            arr.reset(yaw, m)
            for j in np.flatnonzero(m):
                scalars[j].reset(float(yaw[j]))
        m = masks(rng)
        got = arr.step(yaw, yr, vt, wt, m, gain=gain)
        g = np.broadcast_to(gain, (N,))
        for j, s in enumerate(scalars):
            if m is None or m[j]:
                s.step(float(yaw[j]), float(yr[j]), float(vt[j]), float(wt[j]), float(g[j]))
        assert_same(got, [s.u for s in scalars], "u", k)
        for name in SteeringLoopArray._STATE:
            assert_same(getattr(arr, name), [getattr(s, name) for s in scalars], name, k)
        n_hold += int((arr.k_delta != 0.0).sum())
        n_sat += int((np.abs(got) == arr.out_max).sum())
    assert n_hold > 0 and n_sat > 0


def random_measurements(rng: np.random.Generator, ticks: int, n: int):
    """A seeded stream of plausible sensor arrays for ``n`` runs: tilt, pitch rate,
    accelerations with pushes, int64 encoder counts, yaw rate and heading."""
    theta = rng.normal(0.0, 0.02, n)
    enc = rng.integers(-5000, 5000, (2, n))
    heading = rng.uniform(-3.0, 3.0, n)
    for k in range(ticks):
        omega = rng.normal(0.0, 0.3, n)
        theta = 0.98 * theta + 0.005 * omega
        push = np.where(rng.random(n) < 0.02, rng.normal(0.0, 5.0, n), 0.0)
        acc_x = -9.81 * np.sin(theta) + push + rng.normal(0.0, 0.1, n)
        acc_z = 9.81 * np.cos(theta) + rng.normal(0.0, 0.1, n)
        enc = enc + rng.integers(-30, 45, (2, n))
        gz = rng.normal(0.0, 0.5, n)
        heading = heading + 0.005 * gz
        yield MeasurementArray(k * 0.005, acc_x, acc_z, omega + 0.01, gz, enc[0].copy(),
                               enc[1].copy(), heading + rng.normal(0.0, 0.05, n))


FE_VARIANTS = [{}, {"kalman.gate": 0.0}, {"robot.r": 0.17, "kalman.q_omega": 1e-3},
               {"yaw.k_compass": 0.01, "kalman.r_theta": 1e-3}, {"kalman.gate": 2.0},
               {"yaw.k_bias": 1e-3, "robot.r": 0.21}]


@pytest.mark.parametrize(("name", "acc_comp"), [("lqr", False), ("lqr", True), ("pid", False)])
def test_front_end(name: str, acc_comp: bool) -> None:
    variants = FE_VARIANTS if name == "lqr" else [
        {k: v for k, v in o.items() if not k.startswith("yaw.")} for o in FE_VARIANTS]
    params = [load_params(name, None, {**o, "kalman.acc_comp": acc_comp}) for o in variants]
    scalars = [FrontEnd(p) for p in params]
    arr = FrontEndArray(params)
    rng = np.random.default_rng(8)
    for k, m in enumerate(random_measurements(rng, TICKS // 2, len(params))):
        if k == 300:
            arr.reset()
            for fe in scalars:
                fe.reset()
        arr.update(m)
        for r, fe in enumerate(scalars):
            fe.update(m.run(r))
        for name_, get in FE_OUTPUTS.items():
            assert_same(get(arr), [get(fe) for fe in scalars], name_, k)
    if acc_comp:
        assert np.all(arr.a_base != 0.0)


FE_OUTPUTS = {path: operator.attrgetter(path) for path in (
    "theta_acc", "a_base", *(f"kf.{a}" for a in KALMAN_STATE),
    "vel.v", "vel.v_left", "vel.v_right", "vel.x", "yaw.yaw", "yaw.bias", "yaw.rate")}


@pytest.mark.parametrize("lim", [40.0, 0.0, -0.0, np.inf, "array", "array with zeros"])
def test_saturate_is_the_scalar_ternary(lim) -> None:
    rng = np.random.default_rng(9)
    u = np.concatenate([rng.normal(0.0, 50.0, 300), [0.0, -0.0, np.nan, np.inf, -np.inf,
                                                     40.0, -40.0]])
    if lim == "array":
        lim = rng.uniform(1.0, 60.0, u.size)
        lim[-2:] = 40.0
    elif lim == "array with zeros":
        lim = np.where(rng.random(u.size) < 0.3, 0.0, rng.uniform(1.0, 60.0, u.size))
        lim[-9:] = [0.0, 0.0, -0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    lims = np.broadcast_to(lim, u.shape).tolist()
    want = [m if x > m else (-m if x < -m else x) for x, m in zip(u.tolist(), lims, strict=True)]
    for form in (lim, Limit(lim)):
        assert_same(saturate(u, form), want, "saturate", 0)
