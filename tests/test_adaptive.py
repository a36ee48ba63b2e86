"""Adaptive regulator (eqs. 26-27 as gain scheduling)."""

import math

import numpy as np
import pytest

from scorpio.controllers.adaptive import AdaptiveRegulator, omega1_for


def test_kv_bounded_monotone_even():
    a = AdaptiveRegulator(kv0=1.0, theta_max=0.3)
    ths = np.linspace(0.0, 1.0, 200)
    kv = np.array([a.update(t, 0.0)[0] for t in ths])
    assert kv[0] == pytest.approx(1.0)
    assert np.all(np.diff(kv) < 0) and np.all(kv > 0) and np.all(kv <= 1.0)
    assert a.update(-0.2, 0.0)[0] == pytest.approx(a.update(0.2, 0.0)[0])


def test_omega1_steepest_slope_at_half_theta_max():
    theta_max = 0.3
    w1 = omega1_for(theta_max)
    ths = np.linspace(0.001, theta_max, 30001)
    slope = np.abs(np.gradient(1.0 / np.cosh(w1 * ths), ths))
    assert ths[np.argmax(slope)] == pytest.approx(theta_max / 2, abs=1e-3)


def test_kB_grows_and_saturates():
    a = AdaptiveRegulator(kB0=1.0, kB_max=1.5, omega2=0.5)
    vs = np.linspace(0.0, 10.0, 500)
    kb = np.array([a.update(0.0, v)[1] for v in vs])
    assert kb[0] == pytest.approx(1.0)
    assert np.all(np.diff(kb) >= 0) and kb.max() == pytest.approx(1.5)
    assert a.update(0.0, 0.5)[1] == pytest.approx(math.cosh(0.25))
    assert a.update(0.0, -0.5)[1] == pytest.approx(math.cosh(0.25))


def test_disabled_holds_nominal():
    a = AdaptiveRegulator(kv0=0.8, kB0=1.2, enabled=False)
    assert a.update(0.5, 3.0) == (0.8, 1.2)
