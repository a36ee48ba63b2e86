"""Nonlinear ESO (eq. 22), compensation (eq. 23) and the stability check."""

import numpy as np
import pytest

from scorpio.controllers.eso import ESO, bandwidth_gains, eso_matrix, eso_spectral_radius
from scorpio.controllers.fal import fal_slope0
from scorpio.controllers.params import load_params
from scorpio.errors import ConfigError
from scorpio.fmu.linear import linearize


def shipped_eso(**kw):
    e = load_params("anc")["eso"]
    args = dict(b=e["b"], beta01=e["beta01"], beta02=e["beta02"], beta03=e["beta03"],
                lambda1=e["lambda1"], lambda2=e["lambda2"], delta=e["delta"], h=0.005)
    args.update(kw)
    return ESO(**args)


def test_b_matches_linearization_and_is_negative():
    _, B = linearize()
    b = load_params("anc")["eso"]["b"]
    assert b < 0
    assert b == pytest.approx(B[3, 0] + B[3, 1], rel=1e-3)


def test_linear_case_radius_hand_computed():
    # λ = 1 (fal is the identity): bandwidth gains put all poles of the continuous
    # observer at -ω0; the Euler-discretised matrix has eigenvalues 1 - h ω0 (triple)
    w0, h = 40.0, 0.005
    b1, b2, b3 = bandwidth_gains(w0)
    A = eso_matrix(b1, b2, b3, 1.0, 1.0, 0.01, h)
    assert np.allclose(np.poly(A), np.poly([1 - h * w0] * 3), atol=1e-9)
    assert eso_spectral_radius(b1, b2, b3, 1.0, 1.0, 0.01, h) == pytest.approx(1 - h * w0,
                                                                               abs=1e-4)


def test_unstable_setting_refused_with_radius():
    with pytest.raises(ConfigError, match=r"unstable.*spectral radius \d"):
        ESO(b=-0.24, beta01=900.0, beta02=3e5, beta03=1e7, lambda1=0.5, lambda2=0.25,
            delta=0.01, h=0.005)
    # the same gains pass at a smaller step
    e = ESO(b=-0.24, beta01=90.0, beta02=270.0, beta03=854.0, h=0.005)
    assert e.radius < 1.0


def test_estimates_constant_disturbance():
    # plant θ'' = f + b u with a constant unknown f; the ESO's z3 must converge to f and
    # its compensation -z3/b to the current that cancels it
    eso = shipped_eso()
    b, f, h = eso.b, 1.5, 0.005
    th = om = 0.0
    u = 0.0
    for _ in range(1200):
        # simple stabilising feedback on the true state, with the ESO's compensation
        u = 60.0 * th + 20.0 * om + eso.compensation()
        sub = 10
        for _ in range(sub):
            acc = f + b * u
            om += acc * h / sub
            th += om * h / sub
        eso.update(th, u)
    assert eso.z3 == pytest.approx(f, rel=0.05)
    assert eso.compensation() == pytest.approx(-f / b, rel=0.05)
    assert abs(th) < 0.01  # the compensated loop holds the pitch near zero


def test_reset_sets_state():
    eso = shipped_eso()
    eso.reset(0.1, 0.2, 0.0)
    assert (eso.z1, eso.z2, eso.z3) == (0.1, 0.2, 0.0)


def test_fal_slope_used_in_matrix():
    A = eso_matrix(10.0, 20.0, 30.0, 0.5, 0.25, 0.04, 0.01)
    assert A[1, 0] == pytest.approx(-0.01 * 20.0 * fal_slope0(0.5, 0.04))
    assert A[2, 0] == pytest.approx(-0.01 * 30.0 * fal_slope0(0.25, 0.04))
