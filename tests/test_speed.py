"""Velocity estimate and the cosh speed loop (eqs. 24-25)."""

import math

import numpy as np
import pytest

from scorpio.controllers.speed import SpeedLoop, VelocityEstimator


def test_integral_contribution_never_passes_limit():
    loop = SpeedLoop(k0=0.1, k1=0.05, k2=0.01, w0=1.0, w1=2.0, w2=0.5, out_max=0.15)
    lim = 0.15 / 3.0
    rng = np.random.default_rng(0)
    seen = 0.0
    for k in range(20000):
        v_hat = 2.0 * math.sin(k * 0.001) + 0.3 * rng.standard_normal()
        loop.step(0.0, v_hat)
        assert abs(loop.u_i) <= lim + 1e-12
        assert abs(loop.u) <= 0.15 + 1e-12
        seen = max(seen, abs(loop.u_i))
    assert seen == pytest.approx(lim, rel=1e-6)  # the limit is reached, not undercut


def test_signed_law_hand_value():
    loop = SpeedLoop(k0=0.2, k1=0.0, k2=0.0, w0=1.5, out_max=1.0)
    # running too fast (v_hat > v_T): lean back, negative target pitch
    u = loop.step(0.0, 0.4)
    assert u == pytest.approx(0.2 * -0.4 * math.cosh(1.5 * 0.4))
    loop.reset()
    assert loop.step(0.0, -0.4) == pytest.approx(-u)  # odd


def test_gain_grows_with_error():
    loop = SpeedLoop(k0=0.2, k1=0.0, w0=2.0, out_max=10.0)
    g = []
    for e in (0.05, 0.5, 1.0):
        loop.reset()
        g.append(loop.step(e, 0.0) / e)
    assert g[0] < g[1] < g[2]


def test_linear_pid_mode_and_hold():
    loop = SpeedLoop(k0=0.1, k1=0.2, k2=0.0, out_max=1.0, integral_limit=0.06, dt=0.01)
    for _ in range(10):
        loop.step(0.5, 0.0)
    assert loop.e1 == pytest.approx(0.05)
    assert loop.u == pytest.approx(0.1 * 0.5 + 0.2 * 0.05)
    loop.reset()
    loop.hold(0.0, 0.3)
    assert loop.e1 == 0.0 and loop.e0_prev == pytest.approx(-0.3)


def test_velocity_from_encoders_and_pitch_rate():
    r, cpr, dt = 0.19, 4096, 0.005
    est = VelocityEstimator(r=r, enc_cpr=cpr, dt=dt, window=10)
    v_true, omega = 0.8, 0.3
    theta = 0.0
    phi_rel = 0.0
    for _ in range(200):
        # wheel ground angle x/r = phi_rel + theta
        theta += omega * dt
        phi_rel += (v_true / r - omega) * dt
        c = math.floor(phi_rel * cpr / (2 * math.pi))
        est.update(c, c, omega, theta)
    assert est.v == pytest.approx(v_true, abs=0.01)
    assert est.x == pytest.approx(v_true * 200 * dt - v_true * dt, abs=0.01)
