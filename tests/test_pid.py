"""PID baseline: structure, integral limit from the paper's rule, closed loop on the FMU."""

import numpy as np
import pytest
from closed_loop import ScenarioEvents, run_scenario, simulate, synthetic_measurement

from scorpio.controllers import make_controller
from scorpio.controllers.base import Command
from scorpio.controllers.params import load_params
from scorpio.fmu.linear import body_properties
from scorpio.fmu.variables import default_parameters

# the paper's 5 kg weight, placed 0.3 m forward and 0.3 m up on the chassis
WEIGHT = (5.0, 0.3, 0.3)


def test_integral_limit_holds_one_weight_not_two():
    p = default_parameters()
    one = body_properties(p, *WEIGHT).theta_eq
    two = body_properties(p, 2 * WEIGHT[0], WEIGHT[1], WEIGHT[2]).theta_eq
    pid = load_params("pid")["speed"]
    anc = load_params("anc")["speed"]
    assert abs(one) < pid["i_limit"] < abs(two)
    # the PID's integral limit is larger than the ANC's (one third of its output)
    assert pid["i_limit"] > anc["out_max"] / 3.0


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
    r = simulate(make_controller("pid"), 5.0, None, theta0=0.05, seed=1)
    assert not r["fallen"].any()
    assert np.max(np.abs(r["theta"][r["t"] > 3.0])) < 0.03


def test_tuned_pid_survives_unloaded_scenarios():
    c = make_controller("pid")
    r = simulate(c, 8.0, ScenarioEvents(pushes=[(1.0, 150.0, 0.3)]), seed=3)
    assert not r["fallen"].any()
    r = simulate(c, 6.0, ScenarioEvents(t_release=0.5), theta0=0.1, seed=4)
    assert not r["fallen"].any()


@pytest.mark.parametrize("scenario", ["mode_switch", "push_150N"])
def test_shipped_unloaded_scenarios_through_runner(scenario):
    r = run_scenario(scenario, make_controller("pid"), seed=1)
    assert not r["fallen"].any()
    assert np.max(np.abs(r["theta"][r["t"] > r["t"][-1] - 2.0])) < 0.03
    assert np.max(np.abs(r["x"])) < 1.0


def test_tuning_cost_and_fall_penalty():
    from scorpio.controllers.tuning import FALL_PENALTY, evaluate, scenario_cost

    t = np.arange(200) * 0.005
    ok = {"t": t, "theta": np.full(200, 0.01), "theta_eq": np.zeros(200), "x": np.zeros(200),
          "i_left": np.zeros(200), "i_right": np.zeros(200), "fallen": np.zeros(200, bool)}
    assert scenario_cost(ok, 1.0, 0.005) == pytest.approx(0.01)
    fell = dict(ok, fallen=t >= 0.5)
    assert scenario_cost(fell, 1.0, 0.005) == pytest.approx(0.01 + FALL_PENALTY + 50.0)
    cost, parts = evaluate("pid")
    assert np.isfinite(cost) and cost < FALL_PENALTY and len(parts) == 2
