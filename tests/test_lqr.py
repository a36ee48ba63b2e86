"""LQR and LQI baselines: gains against python-control, stability, closed loop on the FMU,
the LQI's offset-free hold of a payload and its anti-windup."""

import numpy as np
import pandas as pd
import pytest
from closed_loop import (
    SHIPPED_UNLOADED,
    check_balances,
    check_settles_on_shipped,
    check_survives_push_and_release,
    run,
    synthetic_measurement,
)

from scorpio.controllers import make_controller
from scorpio.controllers.base import Command
from scorpio.controllers.lqr import (
    augmented_model,
    c2d_zoh,
    design_model,
    integral_limit,
    lqi_gains,
    lqr_gains,
)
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


# ---------------------------------------------------------------------------- LQI

#: Two 5 kg weights put on 0.35 m forward, 0.45 m up while balancing: a balance offset of
#: 0.085 rad (fmu.linear.body_properties), whose pitch feedback the LQR's clamped position
#: error (0.5 m) cannot cancel, so the LQR drives off at a constant speed. 40 s: the
#: shipped (tuned) LQI's integral is slow, it is back within 2 cm of its start after ~30 s.
TWO_WEIGHTS = {"description": "two 5 kg weights off the axle while balancing",
               "duration": 40.0,
               "payload": [{"t": 1.0, "mass": 5.0, "x": 0.35, "z": 0.45},
                           {"t": 2.0, "mass": 5.0, "x": 0.35, "z": 0.45}]}


def test_lqi_gain_matches_python_control_integral_action():
    """The augmented gain against python-control's own augmentation (``dlqr`` with
    ``integral_action``: the integrators last, ``ξ[k+1] = ξ[k] + C x[k]``)."""
    control = pytest.importorskip("control")
    lq = load_params("lqi")["lqr"]
    dt = 0.005
    K5, K2 = lqi_gains(lq, dt)
    sysd = control.c2d(control.ss(*design_model()[:2], np.eye(4), 0), dt, method="zoh")
    Q = np.diag([lq["q_x"], lq["q_v"], lq["q_theta"], lq["q_omega"], lq["q_i"]])
    Kc, _, _ = control.dlqr(sysd.A, sysd.B, Q, np.array([[lq["r_u"]]]),
                            integral_action=np.array([[dt, 0.0, 0.0, 0.0]]))
    # ours is ordered [ξ, x, v, θ, ω]
    assert np.allclose(K5[0], np.r_[Kc[0, 4], Kc[0, :4]], rtol=1e-7)
    assert np.allclose(K2, lqr_gains(lq, dt)[1])  # the yaw gain is the LQR's
    # the augmented closed loop is stable and the integral's gain is not negligible
    Aa, Ba = augmented_model(*c2d_zoh(*design_model()[:2], dt), dt)
    assert np.max(np.abs(np.linalg.eigvals(Aa - Ba @ K5))) < 1.0
    assert abs(K5[0, 0]) > 1.0


def test_lqi_is_offset_free_where_the_lqr_drives_off():
    """Real FMU, two weights off the axle: the LQR ends driving and metres away, the LQI
    at rest at its start position (speed and position error both asserted)."""
    out = {}
    for name in ("lqr", "lqi"):
        r = run(TWO_WEIGHTS, make_controller(name), seed=2)
        assert not r["fallen"].any(), name
        last = r["t"] > r["t"][-1] - 2.0
        out[name] = (float(np.mean(np.abs(r["v"][last]))), float(abs(r["x"][-1])))
    v_lqr, x_lqr = out["lqr"]
    v_lqi, x_lqi = out["lqi"]
    assert v_lqr > 0.1 and x_lqr > 1.0, out  # the plain LQR drives off
    assert v_lqi < 0.01 and x_lqi < 0.05, out  # the LQI holds the weights in place


def test_lqi_anti_windup_bounds_the_integral():
    """A clamped position error held for twice the time that fills ξ_max: the integral
    stops at ±ξ_max (its current at |k_θ| i_theta_max) instead of growing to twice that,
    and it unwinds from the first tick the error reverses."""
    c = make_controller("lqi")
    lq = load_params("lqi")["lqr"]
    xi_max = integral_limit(c.ki, c.kth, lq["i_theta_max"])
    assert c.xi_max == xi_max > 0.0
    i_xi, i_u = c.telemetry_names.index("x_int"), c.telemetry_names.index("u_int")
    xs, us = [], []
    k = 0
    # 1.19 m ahead of the reference, the clamped error held for twice what fills ξ_max
    n_hold = int(2.0 * xi_max / (lq["x_err_max"] * c.dt)) + 100
    for enc in (0,) * 10 + (4096,) * n_hold:
        c.step(synthetic_measurement(t=k * c.dt, enc=enc), Command(balance=True))
        tel = c.telemetry()
        xs.append(tel[i_xi])
        us.append(tel[i_u])
        k += 1
    xs = np.abs(np.array(xs))
    assert xs.max() == xi_max  # reached, never exceeded (unclamped: 2 ξ_max)
    assert (xs[-100:] == xi_max).all()
    assert np.abs(us).max() <= abs(c.kth) * lq["i_theta_max"] * (1 + 1e-12)
    c.step(synthetic_measurement(t=k * c.dt, enc=-4096), Command(balance=True))
    assert abs(c.telemetry()[i_xi]) < xi_max  # no stored excess to unwind first
    # resting: the integral is held at zero
    c.step(synthetic_measurement(t=(k + 1) * c.dt, enc=-4096), Command(balance=False))
    assert c.telemetry()[i_xi] == 0.0 and c.xi == 0.0


def test_lqi_resting_zero_output_and_balances():
    c = make_controller("lqi")
    a = c.step(synthetic_measurement(theta=0.1), Command(balance=False))
    assert (a.i_left, a.i_right) == (0.0, 0.0)
    check_balances(make_controller("lqi"))


@pytest.mark.parametrize("scenario", SHIPPED_UNLOADED)
def test_lqi_shipped_unloaded_scenarios_through_runner(scenario):
    check_settles_on_shipped(scenario, make_controller("lqi"))


def test_lqi_lockstep_equals_runs_alone():
    """The lockstep runner steps the LQI with its array form (one block per timeline, runs
    with their own weights and seeds): every run's time series equals the run alone,
    bit for bit, with the payload scenarios where the integral works."""
    from scorpio.controllers.array import array_class, make_controller_array
    from scorpio.pipeline.sim.lockstep import RunRequest, simulate_many
    from scorpio.pipeline.sim.runner import simulate

    assert type(make_controller_array("lqi", [load_params("lqi")])) is array_class("lqi")
    requests = [RunRequest(s, "lqi", seed, {"duration": 6.0, **over})
                for s in ("cog_change", "mode_switch_loaded")
                for seed, over in ((0, {}), (1, {}), (0, {"ctl.lqr.q_i": 50.0}))]
    many = simulate_many(requests, logs="none", min_block=1)
    for rq, m in zip(requests, many, strict=True):
        assert not isinstance(m, Exception), m
        alone = simulate(rq.scenario, rq.controller, rq.seed, rq.overrides, logs="none")
        assert alone.status == m.status == "complete"
        assert "ctl_x_int" in m.timeseries
        pd.testing.assert_frame_equal(alone.timeseries, m.timeseries, check_exact=True)


def test_shipped_lqi_file_is_its_studys_pick():
    """data/controllers/lqi.toml holds the picked point of data/tuning/lqi/ key for key,
    picked by the project's rule from the committed trials (as tests/test_tune.py checks
    for anc, pid and lqr)."""
    import json

    from scorpio.data import data_path
    from scorpio.pipeline.tuning.study import pick

    d = data_path("tuning", "lqi")
    info = json.loads((d / "study.json").read_text())
    trials = pd.read_parquet(d / "trials.parquet")
    assert len(trials) == info["n_trials"] == 200
    n = pick(trials)
    assert n == info["picked"]["number"]
    row = trials.set_index("number").loc[n]
    assert row["pareto"] and row["feasible"] > 0
    lq = load_params("lqi")["lqr"]
    assert info["picked"]["overrides"].keys() == {f"lqr.{k}" for k in
                                                  ("q_i", "q_x", "q_v", "q_theta", "q_omega",
                                                   "x_err_max")}
    for key, value in info["picked"]["overrides"].items():
        assert lq[key.split(".", 1)[1]] == value == row[f"p.{key}"], key
