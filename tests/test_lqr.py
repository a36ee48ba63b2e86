"""LQR baseline: gain against python-control, stability, closed loop on the FMU."""

import numpy as np
import pytest
from closed_loop import (
    SHIPPED_UNLOADED,
    check_balances,
    check_settles_on_shipped,
    check_survives_push_and_release,
    synthetic_measurement,
)

from scorpio.controllers import make_controller
from scorpio.controllers.base import Command
from scorpio.controllers.lqr import c2d_zoh, design_model, lqr_gains
from scorpio.controllers.params import load_params


def test_gain_matches_python_control():
    control = pytest.importorskip("control")
    lq = load_params("lqr")["lqr"]
    K4, K2 = lqr_gains(lq, 0.005)
    A4, B4, A2, B2 = design_model()
    Ad, Bd = c2d_zoh(A4, B4, 0.005)
    Kc, _, _ = control.dlqr(Ad, Bd, np.diag([lq["q_x"], lq["q_v"], lq["q_theta"],
                                             lq["q_omega"]]), np.array([[lq["r_u"]]]))
    assert np.allclose(K4, Kc, rtol=1e-8)
    Ad2, Bd2 = c2d_zoh(A2, B2, 0.005)
    Kc2, _, _ = control.dlqr(Ad2, Bd2, np.diag([lq["q_yaw"], lq["q_yaw_rate"]]),
                             np.array([[lq["r_diff"]]]))
    assert np.allclose(K2, Kc2, rtol=1e-8)
    # and the ZOH discretisation agrees with python-control's
    sysd = control.c2d(control.ss(A4, B4, np.eye(4), 0), 0.005, method="zoh")
    assert np.allclose(sysd.A, Ad) and np.allclose(sysd.B, Bd)


def test_closed_loop_stable_and_signs():
    lq = load_params("lqr")["lqr"]
    K4, _ = lqr_gains(lq, 0.005)
    A4, B4, _, _ = design_model()
    Ad, Bd = c2d_zoh(A4, B4, 0.005)
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K4))) < 1.0
    assert np.max(np.abs(np.linalg.eigvals(Ad))) > 1.0  # open loop unstable
    # u = -K s: a forward lean gives forward current
    assert -K4[0, 2] > 0


def test_resting_zero_output():
    c = make_controller("lqr")
    a = c.step(synthetic_measurement(theta=0.1), Command(balance=False))
    assert (a.i_left, a.i_right) == (0.0, 0.0)


def test_closed_loop_balances_from_small_pitch():
    check_balances(make_controller("lqr"))


def test_lqr_survives_unloaded_scenarios():
    check_survives_push_and_release(make_controller("lqr"))


@pytest.mark.parametrize("scenario", SHIPPED_UNLOADED)
def test_shipped_unloaded_scenarios_through_runner(scenario):
    check_settles_on_shipped(scenario, make_controller("lqr"))
