"""Attitude Kalman filter (eqs. 13-19, consistent form)."""

import math

import numpy as np
import pytest

from scorpio.controllers.kalman import AttitudeKalman


def synthetic(n=4000, dt=0.005, bias=0.02, sig_th=0.01, sig_g=0.002, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    theta = 0.1 * np.sin(2 * np.pi * 0.5 * t)
    omega = 0.1 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    z_th = theta + sig_th * rng.standard_normal(n)
    z_g = omega + bias + sig_g * rng.standard_normal(n)
    return theta, omega, z_th, z_g


def test_converges_to_known_bias():
    theta, omega, z_th, z_g = synthetic(bias=0.02)
    kf = AttitudeKalman(dt=0.005, q_omega=1e-4, r_theta=1e-4, r_omega=4e-6, q_bias=1e-12)
    est = np.array([(kf.update(a, b), kf.omega, kf.bias)[1:] + (kf.theta,)
                    for a, b in zip(z_th, z_g, strict=True)])
    # last second: bias within 2 mrad/s, pitch within 3 mrad rms, rate within 5 mrad/s rms
    tail = slice(-200, None)
    assert abs(est[tail, 1].mean() - 0.02) < 2e-3
    assert np.sqrt(np.mean((est[tail, 2] - theta[tail]) ** 2)) < 3e-3
    assert np.sqrt(np.mean((est[tail, 0] - omega[tail]) ** 2)) < 5e-3
    # the estimate beats the raw accelerometer pitch
    assert np.std(est[tail, 2] - theta[tail]) < 0.5 * np.std(z_th[tail] - theta[tail])


def test_nis_consistent():
    # data drawn from the filter's own model (random-walk rate, constant bias): the mean
    # normalised innovation squared is chi-square with 2 degrees of freedom
    rng = np.random.default_rng(7)
    dt, q1, r0, r1, n = 0.005, 1e-4, 1e-4, 4e-6, 6000
    kf = AttitudeKalman(dt=dt, q_theta=0.0, q_omega=q1, q_bias=0.0, r_theta=r0,
                        r_omega=r1, p0_bias=1e-3)
    th, om, b = 0.0, 0.0, 0.01
    nis = []
    for _ in range(n):
        th = th + dt * om
        om = om + math.sqrt(q1) * rng.standard_normal()
        kf.update(th + math.sqrt(r0) * rng.standard_normal(),
                  om + b + math.sqrt(r1) * rng.standard_normal())
        nis.append(kf.nis)
    m = np.mean(nis[500:])
    # 95 % band of the mean of ~5500 chi2(2) samples is 2 +- 0.075
    assert 1.85 < m < 2.15


def test_matches_filterpy_reference():
    filterpy = pytest.importorskip("filterpy.kalman")
    dt = 0.005
    q = (1e-8, 4e-4, 2e-10)
    r = (4e-4, 4e-6)
    ref = filterpy.KalmanFilter(dim_x=3, dim_z=2)
    ref.F = np.array([[1, dt, 0], [0, 1, 0], [0, 0, 1.0]])
    ref.H = np.array([[1, 0, 0], [0, 1, 1.0]])
    ref.Q = np.diag(q)
    ref.R = np.diag(r)
    ref.P = np.diag([1e-2, 1e-2, 1e-4])
    _, _, z_th, z_g = synthetic(n=500)
    ref.x = np.array([z_th[0], z_g[0], 0.0])
    kf = AttitudeKalman(dt, *q, *r)
    for a, b in zip(z_th, z_g, strict=True):
        kf.update(a, b)
        ref.predict()
        ref.update(np.array([a, b]))
        assert np.allclose([kf.theta, kf.omega, kf.bias], ref.x, atol=1e-12, rtol=1e-9)
    assert np.allclose(kf.P, ref.P, atol=1e-15, rtol=1e-7)


def test_first_update_initialises_from_accelerometer():
    kf = AttitudeKalman()
    assert kf.theta_acc(-9.81 * math.sin(0.1), 9.81 * math.cos(0.1)) == pytest.approx(0.1)
    kf.update(0.1, 0.0)
    assert kf.theta == pytest.approx(0.1, abs=1e-6)


def test_gate_limits_outlier_effect():
    plain = AttitudeKalman(gate=0.0)
    gated = AttitudeKalman(gate=3.0)
    for kf in (plain, gated):
        for _ in range(400):
            kf.update(0.0, 0.0)
        kf.update(0.3, 0.0)  # a 0.3 rad accelerometer spike (a push)
    assert abs(gated.theta) < 0.5 * abs(plain.theta)
    assert abs(gated.bias) < 0.5 * abs(plain.bias)
