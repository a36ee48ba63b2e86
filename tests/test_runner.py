"""The co-simulation runner on the real plant FMU (through fmpy) and the real controllers."""

import math

import numpy as np
import pandas as pd
import pytest

from scorpio.controllers import make_controller
from scorpio.controllers.base import Actuation, Controller
from scorpio.errors import ConfigError
from scorpio.pipeline.sim.runner import simulate

SCENARIOS = ("mode_switch", "push_150N", "cog_change", "mode_switch_loaded", "push_loaded",
             "drive", "stand")


@pytest.mark.parametrize("controller", ["anc", "pid", "lqr"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_scenario_runs_with_every_controller(scenario, controller):
    r = simulate(scenario, controller, seed=0, compute=False)
    ts = r.timeseries
    assert r.status == "complete", r.error
    assert len(ts) == r.meta["steps"] and len(ts) > 0
    assert np.isfinite(ts[["x", "theta", "i_left", "i_right"]].to_numpy()).all()
    if not r.fell:
        assert len(ts) == r.meta["steps_planned"]


@pytest.mark.parametrize("scenario", ["stand", "push_150N", "mode_switch"])
def test_anc_balances(scenario):
    r = simulate(scenario, "anc", seed=1, compute=False)
    ts = r.timeseries
    assert not r.fell
    last = ts[ts.t > ts.t.iloc[-1] - 2.0]
    assert (last.theta - last.theta_eq).abs().max() < math.radians(2.0)
    assert last.x.abs().max() < 1.0


def test_runs_are_bit_identical_for_a_seed_and_differ_across_seeds():
    a = simulate("push_150N", "anc", seed=3, overrides={"duration": 4.0}, compute=False)
    b = simulate("push_150N", "anc", seed=3, overrides={"duration": 4.0}, compute=False)
    c = simulate("push_150N", "anc", seed=4, overrides={"duration": 4.0}, compute=False)
    pd.testing.assert_frame_equal(a.timeseries, b.timeseries, check_exact=True)
    assert not a.timeseries["gyro_y"].equals(c.timeseries["gyro_y"])


def test_fmi3_gives_the_fmi2_result():
    a = simulate("push_150N", "pid", seed=0, overrides={"duration": 3.0}, compute=False)
    b = simulate("push_150N", "pid", seed=0, overrides={"duration": 3.0}, compute=False,
                 fmi_version=3)
    pd.testing.assert_frame_equal(a.timeseries, b.timeseries, check_exact=True)


def test_truth_never_reaches_the_controller():
    seen = []

    class Spy(Controller):
        name = "spy"
        telemetry_names = ()

        def reset(self):
            pass

        def step(self, meas, cmd):
            seen.append(meas)
            return Actuation(0.0, 0.0)

        def telemetry(self):
            return ()

    from scorpio.pipeline.sim import scenario as sc
    simulate(sc.resolve(sc.load("stand", {"duration": 0.1}), 0), Spy(), compute=False)
    fields = set(seen[0].__slots__)
    assert fields == {"t", "acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right",
                      "heading"}


def test_measurement_delay_shifts_what_the_controller_sees():
    got = {}

    class Recorder(Controller):
        name = "rec"
        telemetry_names = ("gyro",)

        def __init__(self):
            self.g = 0.0

        def reset(self):
            pass

        def step(self, meas, cmd):
            self.g = meas.gyro_y
            return Actuation(0.0, 0.0)

        def telemetry(self):
            return (self.g,)

    from scorpio.pipeline.sim import scenario as sc
    data = sc.load("stand", {"duration": 0.5, "delay_steps": 3})
    r = simulate(sc.resolve(data, 0, "stand"), Recorder(), compute=False)
    ts = r.timeseries
    got["seen"] = ts["ctl_gyro"].to_numpy()
    np.testing.assert_array_equal(got["seen"][3:], ts["gyro_y"].to_numpy()[:-3])


def test_a_fall_ends_the_run_as_an_outcome():
    class Off(Controller):
        name = "off"
        telemetry_names = ()

        def reset(self):
            pass

        def step(self, meas, cmd):
            return Actuation(0.0, 0.0)

        def telemetry(self):
            return ()

    r = simulate("push_150N", Off(), compute=False)
    assert r.status == "complete" and r.fell
    assert 2.0 < r.t_fall < 5.0
    assert r.timeseries["fallen"].iloc[-1] and len(r.timeseries) < r.meta["steps_planned"]
    assert abs(r.timeseries["theta"].iloc[-1]) == pytest.approx(0.6)
    # the fall is detected at the FMU's own contact angle, whatever it is set to
    r = simulate("push_150N", Off(), overrides={"plant.theta_fall": 0.3}, compute=False)
    assert r.fell and r.timeseries["fallen"].sum() == 1
    assert abs(r.timeseries["theta"].iloc[-1]) == pytest.approx(0.3)
    assert (r.timeseries["theta"].abs().iloc[:-1] < 0.3).all()


class Boom(Controller):
    name = "boom"
    telemetry_names = ("k",)

    def __init__(self, at: int):
        self.at = at
        self.k = 0

    def reset(self):
        self.k = 0

    def step(self, meas, cmd):
        self.k += 1
        if self.k > self.at:
            raise RuntimeError("injected failure")
        return Actuation(0.0, 0.0)

    def telemetry(self):
        return (float(self.k),)


def test_a_controller_that_raises_ends_the_run_with_the_error_and_valid_files(tmp_path):
    r = simulate("stand", Boom(at=100), out=tmp_path / "run", logs="none")
    assert r.status == "failed" and "injected failure" in r.error and "0.500 s" in r.error
    assert len(r.timeseries) == 100
    import json

    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["status"] == "failed" and "injected failure" in meta["error"]
    back = pd.read_parquet(tmp_path / "run" / "timeseries.parquet")
    assert len(back) == 100


def test_user_errors_are_config_errors():
    with pytest.raises(ConfigError, match="unknown controller 'anx'"):
        simulate("stand", "anx")
    with pytest.raises(ConfigError, match="unknown scenario 'stnad'"):
        simulate("stnad", "anc")
    with pytest.raises(ConfigError, match="unknown key 'plant.Mass'"):
        simulate("stand", "anc", overrides={"plant.Mass": 3.0})


def test_plant_overrides_reach_the_fmu():
    r = simulate("stand", "pid", overrides={"duration": 0.2, "plant.U_bus": 12.0,
                                            "initial.theta": 0.0}, compute=False)
    assert r.status == "complete"
    # an unphysical value is a configuration error naming the key, before the FMU
    # is instantiated (it was the FMU's "refused the parameters", a failed run)
    for key, value in (("plant.M", -1.0), ("plant.M", 0.0), ("plant.r", 0.0),
                       ("plant.theta_fall", 2.0)):
        with pytest.raises(ConfigError, match=rf"key '{key}': .* is not physical"):
            simulate("stand", "pid", overrides={"duration": 0.2, key: value}, compute=False)


def test_controller_overrides_apply():
    a = simulate("push_150N", "pid", overrides={"duration": 3.0}, compute=False)
    b = simulate("push_150N", "pid", overrides={"duration": 3.0, "ctl.attitude.kp": 150.0},
                 compute=False)
    assert b.meta["controller"]["params"]["attitude"]["kp"] == 150.0
    assert a.meta["controller"]["params"]["attitude"]["kp"] == make_controller("pid").params[
        "attitude"]["kp"]
    assert not np.array_equal(a.timeseries["i_ref_left"], b.timeseries["i_ref_left"])
