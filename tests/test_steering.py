"""Yaw estimation and the steering loop with the eq. 28 schedule."""

import math

import numpy as np
import pytest

from scorpio.controllers.steering import SteeringLoop, YawEstimator, heading_gain, wrap


def test_eq28_schedule():
    assert heading_gain(5.0, 0.0, 0.0) == 5.0
    assert heading_gain(5.0, 0.1, 0.0) == 0.0
    assert heading_gain(5.0, 0.0, -0.2) == 0.0
    assert heading_gain(5.0, -0.1, 0.1) == 0.0


def test_heading_hold_switches_with_command():
    s = SteeringLoop(k0=10.0, k_rate=2.0, out_max=100.0)
    s.reset(0.0)
    # no command: a yaw error to the right (negative) gives a left-turning current
    assert s.step(-0.1, 0.0, 0.0, 0.0) == pytest.approx(1.0)
    assert s.k_delta == 10.0
    # command active: heading term off, the hold follows the estimate; rate feedback stays
    u = s.step(-0.1, 0.0, 0.5, 0.0)
    assert s.k_delta == 0.0 and u == 0.0
    assert s.step(0.3, 0.1, 0.0, 0.2) == pytest.approx(2.0 * (0.2 - 0.1))
    # command back to zero: holds the heading it had
    s.step(0.3, 0.0, 0.0, 0.0)
    assert s.yaw_hold == pytest.approx(0.3)
    assert s.step(0.35, 0.0, 0.0, 0.0) == pytest.approx(-0.5)


def test_wrap():
    assert wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap(0.2) == pytest.approx(0.2)


def test_yaw_fusion_removes_gyro_bias():
    rng = np.random.default_rng(3)
    dt = 0.005
    est = YawEstimator(dt=dt, k_compass=0.002, k_bias=2e-4)
    yaw, bias = 0.0, 0.01
    gyro_only = 0.0
    for k in range(12000):  # 60 s
        rate = 0.2 * math.sin(0.3 * k * dt)
        yaw += rate * dt
        g = rate + bias + 0.002 * rng.standard_normal()
        gyro_only += g * dt
        est.update(g, wrap(yaw + 0.01 * rng.standard_normal()))
    assert abs(wrap(est.yaw - yaw)) < 0.02
    assert abs(gyro_only - yaw) > 0.5  # pure integration drifts 0.6 rad in 60 s
    assert est.bias == pytest.approx(bias, abs=3e-3)
