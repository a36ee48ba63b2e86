"""The composed ANC: interface, mode switch, telemetry, closed loop on the real FMU."""

import math

import numpy as np
import pytest
from closed_loop import (
    RELEASE,
    SHIPPED_UNLOADED,
    check_balances,
    check_settles_on_shipped,
    check_survives_push_and_release,
    run,
    synthetic_measurement,
)

from scorpio.controllers import make_controller
from scorpio.controllers.base import Command, Controller

ABLATIONS = {
    "full": {},
    "no_eso": {"eso.enabled": False},
    "no_adaptation": {"adaptive.enabled": False},
    "no_cog": {"cog.enabled": False},
    "linear": {"attitude.nonlinear": False},
    "all_off": {"eso.enabled": False, "adaptive.enabled": False, "cog.enabled": False,
                "attitude.nonlinear": False},
}


def test_interface_and_telemetry():
    c = make_controller("anc")
    assert isinstance(c, Controller) and c.name == "anc" and c.dt == 0.005
    for n in ("theta_hat", "omega_hat", "bias_hat", "v_hat", "yaw_hat", "theta_target",
              "theta_o", "u_att", "u_speed", "u_steer", "z1", "z2", "z3", "k_v", "k_B",
              "u_I"):
        assert n in c.telemetry_names
    a = c.step(synthetic_measurement(theta=0.02), Command())
    tel = c.telemetry()
    assert len(tel) == len(c.telemetry_names)
    d = c.telemetry_dict()
    assert d["theta_hat"] == pytest.approx(0.02, abs=1e-6)
    # a forward lean asks for forward (positive) current on both wheels
    assert a.i_left > 0 and a.i_right > 0


def test_resting_outputs_zero_and_holds_loops():
    c = make_controller("anc")
    rest = Command(balance=False)
    for k in range(400):
        a = c.step(synthetic_measurement(t=k * 0.005, theta=0.1, gyro=0.005), rest)
        assert a.i_left == 0.0 and a.i_right == 0.0
    d = c.telemetry_dict()
    # estimators ran: pitch estimated, bias learnt
    assert d["theta_hat"] == pytest.approx(0.1, abs=2e-3)
    assert d["bias_hat"] == pytest.approx(0.005, abs=2e-3)
    # loops held: no integral, no disturbance estimate, ESO at the measured state
    assert d["u_I"] == 0.0 and d["z3"] == 0.0 and d["theta_o"] == 0.0
    assert d["z1"] == pytest.approx(d["theta_hat"])
    # first balancing tick: the attitude law acts on the measured pitch only
    a = c.step(synthetic_measurement(t=2.0, theta=0.1, gyro=0.005), Command())
    assert a.i_left > 0 and c.telemetry_dict()["u_I"] == pytest.approx(0.0, abs=1e-4)


def test_reset_restores_initial_state():
    c = make_controller("anc")
    for k in range(100):
        c.step(synthetic_measurement(t=k * 0.005, theta=0.05), Command())
    c.reset()
    d = c.telemetry_dict()
    assert all(v == 0.0 for v in d.values())
    assert c.speed.e1 == 0.0 and c.eso.z3 == 0.0 and not c.fe.kf.initialised


def test_saturation_at_i_max():
    c = make_controller("anc", {"robot.i_max": 5.0})
    a = c.step(synthetic_measurement(theta=0.3), Command())
    assert a.i_left == 5.0 and a.i_right == 5.0
    assert c.telemetry_dict()["u_att"] > 5.0  # the law asked for more
    # the ESO's next update is fed what the drivers were actually asked for
    z2 = c.eso.z2
    c.eso.update(c.eso.z1, c._u_applied)
    assert c._u_applied == 5.0
    assert c.eso.z2 - z2 == pytest.approx(c.eso.h * (c.eso.z3 + c.eso.b * 5.0), rel=1e-6)


@pytest.mark.parametrize("ablation", sorted(ABLATIONS))
def test_closed_loop_ablations_balance(ablation):
    r = check_balances(make_controller("anc", ABLATIONS[ablation]))
    assert np.max(np.abs(r["x"])) < 1.0


@pytest.mark.parametrize("ablation", sorted(ABLATIONS))
def test_closed_loop_ablations_release(ablation):
    c = make_controller("anc", ABLATIONS[ablation])
    r = run({**RELEASE, "duration": 5.0}, c, seed=2)
    assert not r["fallen"].any()
    assert abs(r["theta"][-1]) < 0.05


def test_tuned_anc_survives_push_and_release():
    push, release = check_survives_push_and_release(make_controller("anc"))
    assert np.max(np.abs(push["theta"][push["t"] > 6.0])) < 0.03
    assert np.max(np.abs(push["i_ref_left"])) <= 40.0 + 1e-9
    assert math.isfinite(release["ctl_z3"][-1])


def test_cog_compensator_learns_payload_on_fmu():
    # one 5 kg weight at 0.3 m forward: theta_o moves towards the new balance pitch
    c = make_controller("anc")
    r = run({"description": "one 5 kg weight at 1 s", "duration": 20.0,
             "payload": [{"t": 1.0, "mass": 5.0, "x": 0.3, "z": 0.3}]}, c, seed=5)
    assert not r["fallen"].any()
    theta_eq = r["theta_eq"][-1]
    assert theta_eq < -0.03
    assert abs(r["ctl_theta_o"][-1] - theta_eq) < 0.5 * abs(theta_eq)


@pytest.mark.parametrize("scenario", SHIPPED_UNLOADED)
def test_shipped_unloaded_scenarios_through_runner(scenario):
    check_settles_on_shipped(scenario, make_controller("anc"))
