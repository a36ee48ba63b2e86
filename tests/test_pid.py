"""PID baseline: structure, integral limit from the paper's rule, closed loop on the FMU."""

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
from scorpio.controllers.params import load_params
from scorpio.fmu.linear import body_properties
from scorpio.fmu.variables import default_parameters

# the paper's 5 kg weight, placed 0.3 m forward and 0.3 m up on the chassis
WEIGHT = (5.0, 0.3, 0.3)


def test_integral_limit_against_the_weights_balance_pitch():
    # the balance-pitch shifts the integral limit is read against (docs/controllers.md);
    # the limit itself is searched by `scorpio tune pid` (tests/test_tune.py checks the
    # shipped value is the study's pick), no longer set to hold one weight and not two
    p = default_parameters()
    one = body_properties(p, *WEIGHT).theta_eq
    two = body_properties(p, 2 * WEIGHT[0], WEIGHT[1], WEIGHT[2]).theta_eq
    assert one == pytest.approx(-0.039, abs=5e-4) and two == pytest.approx(-0.075, abs=5e-4)
    pid = load_params("pid")["speed"]
    assert 0.0 < pid["i_limit"] <= pid["out_max"]


def test_pd_law_by_hand():
    c = make_controller("pid", {"speed.kp": 0.0, "speed.ki": 0.0})
    kp = c.kp
    c.step(synthetic_measurement(theta=0.01), Command())
    th = c.telemetry_dict()["theta_hat"]
    a = c.step(synthetic_measurement(t=0.005, theta=0.01), Command())
    th = c.telemetry_dict()["theta_hat"]
    om = c.telemetry_dict()["omega_hat"]
    assert a.i_left == pytest.approx(kp * th + c.kd * om)
    assert a.i_left > 0


def test_resting_zero_output_and_held_integral():
    c = make_controller("pid")
    for k in range(100):
        a = c.step(synthetic_measurement(t=k * 0.005, theta=0.1), Command(v_target=0.3,
                                                                           balance=False))
        assert (a.i_left, a.i_right) == (0.0, 0.0)
    assert c.speed.e1 == 0.0


def test_closed_loop_balances_from_small_pitch():
    check_balances(make_controller("pid"))


def test_tuned_pid_survives_unloaded_scenarios():
    check_survives_push_and_release(make_controller("pid"))


@pytest.mark.parametrize("scenario", SHIPPED_UNLOADED)
def test_shipped_unloaded_scenarios_through_runner(scenario):
    check_settles_on_shipped(scenario, make_controller("pid"))
