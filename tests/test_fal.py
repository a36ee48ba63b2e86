"""fal (eq. 21) and the attitude law (eq. 20)."""

import math

import numpy as np
import pytest

from scorpio.controllers.fal import AttitudeLaw, fal, fal_slope0


@pytest.mark.parametrize("lam,h", [(0.5, 0.1), (0.75, 0.05), (0.25, 0.3), (1.0, 0.2), (0.0, 0.1)])
def test_fal_odd_continuous_monotone(lam, h):
    xs = np.linspace(-3 * h, 3 * h, 2001)
    ys = np.array([fal(x, lam, h) for x in xs])
    # odd
    assert np.allclose(ys, [-fal(-x, lam, h) for x in xs], atol=1e-15)
    # monotone non-decreasing
    assert np.all(np.diff(ys) >= -1e-15)
    # continuous at +-h: both pieces give h**lam
    eps = 1e-12
    for s in (1.0, -1.0):
        inside = fal(s * (h - eps), lam, h)
        outside = fal(s * (h + eps), lam, h)
        assert math.isclose(inside, outside, abs_tol=1e-9)
        assert math.isclose(fal(s * h, lam, h), s * h**lam, rel_tol=1e-12)


def test_fal_hand_values():
    # inside the zone: x / h^(1-λ) ; outside: |x|^λ sign(x)
    assert math.isclose(fal(0.01, 0.5, 0.04), 0.01 / 0.04**0.5)
    assert math.isclose(fal(-0.25, 0.5, 0.04), -0.5)
    assert math.isclose(fal(4.0, 0.5, 1.0), 2.0)
    assert fal(0.0, 0.3, 0.1) == 0.0
    assert math.isclose(fal_slope0(0.5, 0.01), 10.0)


def test_fal_high_gain_small_errors():
    # λ < 1: the effective gain fal(x)/x falls as |x| grows past h
    lam, h = 0.5, 0.1
    g = [fal(x, lam, h) / x for x in (0.05, 0.1, 0.4, 1.6)]
    assert g[0] == pytest.approx(g[1])
    assert g[1] > g[2] > g[3]


def test_attitude_law_signs_and_linear_ablation():
    law = AttitudeLaw(k1=100.0, k2=40.0, lambda1=0.75, lambda2=0.75, h1=0.05, h2=0.3)
    lin = AttitudeLaw(k1=100.0, k2=40.0, lambda1=0.75, lambda2=0.75, h1=0.05, h2=0.3,
                      nonlinear=False)
    # forward lean -> positive (forward-driving) current
    assert law.step(0.02, 0.0) > 0.0
    assert law.step(0.0, 0.1) > 0.0
    # identical inside the linear zones
    assert law.step(0.02, 0.1) == pytest.approx(lin.step(0.02, 0.1))
    # beyond the zone the nonlinear law is gentler
    assert abs(law.step(0.3, 0.0)) < abs(lin.step(0.3, 0.0))
    # eq. 20 by hand
    assert law.step(0.2, -1.0) == pytest.approx(100.0 * 0.2**0.75 - 40.0 * 1.0**0.75)
