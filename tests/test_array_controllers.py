"""The array controllers (issue 22) against the scalar controllers, tick by tick, over
every shipped scenario: bit-identical currents and telemetry.

For each controller, every shipped scenario is run in closed loop with the real plant
FMU through the project's runner (:func:`scorpio.pipeline.sim.runner.simulate`), the
scalar controller wrapped so that every tick's Measurement, Command, currents and
telemetry are recorded. The runs (every scenario, each with two parameter sets, one of
them weak enough to fall in some) then become the N runs of one array controller, which
is fed the recorded measurement and command sequences (a run that ended - fell - is
padded by repeating its last tick, and its padded ticks are not compared); every
recorded tick's currents and telemetry must equal the scalar's bit for bit (int64 views:
-0.0 and NaN payloads count).

Durations are cut to ``DURATION`` s (every scenario's first events fall within), and
``push_loaded_late``'s push is moved into that window, to keep the file fast.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from scorpio.controllers import build_controller
from scorpio.controllers.array import (
    CommandArray,
    MeasurementArray,
    array_class,
    make_controller_array,
)
from scorpio.controllers.base import Actuation, Command, Controller, Measurement
from scorpio.controllers.params import load_params
from scorpio.pipeline.sim import scenario as scenario_mod
from scorpio.pipeline.sim.runner import simulate

DURATION = 9.0
SCENARIO_OVERRIDES = {"push_loaded_late": {"push.0.t": 5.0}}
#: parameter variants common to every controller (the [robot] and [kalman] tables): the
#: defaults, and a weaker, differently filtered robot (a lower current limit: it falls
#: in the harder scenarios, which exercises the padding and the saturations)
VARIANTS = [{}, {"robot.i_max": 8.0, "robot.r": 0.185, "kalman.r_theta": 9e-4,
                 "kalman.gate": 2.0}]
#: and per controller, gains of its own laws changed in that second variant too (per-run
#: parameters of every block differ within the array)
OWN_VARIANT = {"pid": {"attitude.kp": 1500.0, "attitude.kd": 600.0, "speed.ki": 0.2,
                       "steering.kp": 25.0},
               "lqr": {"lqr.q_x": 30.0, "lqr.r_u": 0.02, "lqr.q_yaw": 2.0,
                       "lqr.x_err_max": 0.3},
               # a strong integral with a tight anti-windup: the clamp of ξ is exercised
               "lqi": {"lqr.q_x": 30.0, "lqr.r_u": 0.02, "lqr.q_yaw": 2.0,
                       "lqr.x_err_max": 0.3, "lqr.q_i": 300.0, "lqr.i_theta_max": 0.01}}
#: the controllers with an array form under test (the ANC's joins with its name here)
CONTROLLERS = ["pid", "lqr", "lqi"]


def variants(name: str) -> list[dict]:
    """The parameter variants of controller ``name``."""
    return [VARIANTS[0], {**VARIANTS[1], **OWN_VARIANT.get(name, {})}]


class Recording(Controller):
    """A scalar controller that records what it is given and returns, tick by tick."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name, self.dt = inner.name, inner.dt
        self.telemetry_names = inner.telemetry_names
        self.meas: list[Measurement] = []
        self.cmd: list[Command] = []
        self.act: list[tuple[float, float]] = []
        self.tel: list[tuple[float, ...]] = []

    def reset(self) -> None:
        self.inner.reset()
        self.meas.clear()
        self.cmd.clear()
        self.act.clear()
        self.tel.clear()

    def step(self, meas: Measurement, cmd: Command) -> Actuation:
        a = self.inner.step(meas, cmd)
        self.meas.append(meas)
        self.cmd.append(cmd)
        self.act.append((a.i_left, a.i_right))
        self.tel.append(tuple(self.inner.telemetry()))
        return a

    def telemetry(self) -> tuple[float, ...]:
        return self.inner.telemetry()


def closed_loop_runs(name: str) -> tuple[list[dict], list[Recording]]:
    """Every shipped scenario x every variant in closed loop with the scalar controller."""
    params, recs = [], []
    for i, scenario in enumerate(sorted(scenario_mod.available())):
        for variant in variants(name):
            p = load_params(name, None, variant)
            rec = Recording(build_controller(name, p))
            res = simulate(scenario, rec, seed=11 + i, overrides={
                "duration": DURATION, **SCENARIO_OVERRIDES.get(scenario, {})},
                logs="none", compute=False)
            assert res.status == "complete", res.error
            assert len(rec.act) > 0
            params.append(p)
            recs.append(rec)
    return params, recs


def stacked(recs: list[Recording]):
    """The recorded sequences as (ticks, runs) arrays, each run padded with its last tick."""
    t_max = max(len(r.meas) for r in recs)

    def col(seqs: list[list], field: str, dtype: type) -> np.ndarray:
        out = np.empty((t_max, len(seqs)), dtype=dtype)
        for j, seq in enumerate(seqs):
            values = [getattr(x, field) for x in seq]
            out[: len(values), j] = values
            out[len(values):, j] = values[-1]
        return out

    meas = {f: col([r.meas for r in recs], f, np.int64 if f.startswith("enc") else np.float64)
            for f in ("t", "acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right",
                      "heading")}
    cmd = {f: col([r.cmd for r in recs], f, bool if f == "balance" else np.float64)
           for f in ("v_target", "yaw_rate_target", "balance")}
    return t_max, meas, cmd


@pytest.fixture(scope="module", params=CONTROLLERS)
def recorded(request):
    name = request.param
    params, recs = closed_loop_runs(name)
    return name, params, recs


def test_array_class_is_used(recorded) -> None:
    name, params, _ = recorded
    ctl = make_controller_array(name, params)
    assert type(ctl) is array_class(name) and ctl.n == len(params)
    assert ctl.telemetry_names == build_controller(name, params[0]).telemetry_names


def test_array_equals_scalar_tick_by_tick(recorded) -> None:
    name, params, recs = recorded
    lengths = np.array([len(r.act) for r in recs])
    # the runs differ: some fell (shorter), some rested (balance off) for a while
    assert lengths.min() < lengths.max()
    t_max, meas, cmd = stacked(recs)
    assert (~cmd["balance"]).any() and cmd["balance"].any()
    ctl = make_controller_array(name, params)
    ctl.reset()
    n_tel = len(ctl.telemetry_names)
    il = np.empty((t_max, len(recs)))
    ir = np.empty((t_max, len(recs)))
    tel = np.empty((t_max, len(recs), n_tel))
    with np.errstate(all="raise"):  # the padded, fallen runs must not warn or raise
        for k in range(t_max):
            m = MeasurementArray(float(meas["t"][k, 0]), meas["acc_x"][k], meas["acc_z"][k],
                                 meas["gyro_y"][k], meas["gyro_z"][k], meas["enc_left"][k],
                                 meas["enc_right"][k], meas["heading"][k])
            c = CommandArray(cmd["v_target"][k], cmd["yaw_rate_target"][k],
                             cmd["balance"][k])
            a, b = ctl.step(m, c)
            il[k], ir[k] = a, b
            tel[k] = ctl.telemetry()
    # the current limits were reached (the saturations were exercised)
    i_max = np.array([p["robot"]["i_max"] for p in params])
    assert (np.abs(il) == i_max).any()
    if name == "lqi":  # and the integral's anti-windup clamp, in some run
        assert (np.abs(tel[:, :, ctl.telemetry_names.index("x_int")]) == ctl.xi_max).any()
    for j, rec in enumerate(recs):
        n = lengths[j]
        want_act = np.array(rec.act)
        want_tel = np.array(rec.tel).reshape(n, n_tel)
        for what, got, want in (("i_left", il[:n, j], want_act[:, 0]),
                                ("i_right", ir[:n, j], want_act[:, 1]),
                                ("telemetry", tel[:n, j], want_tel)):
            same = got.view(np.int64) == want.view(np.int64)
            if not same.all():
                k = int(np.argwhere(~same)[0][0])
                pytest.fail(f"{name} run {j}: {what} differs first at tick {k}: "
                            f"array {got[k]!r}, scalar {want[k]!r}")


@pytest.mark.parametrize("name", CONTROLLERS)
def test_fallen_runs_neither_warn_nor_raise(name: str) -> None:
    """The runner keeps stepping runs that fell: inf and NaN in some runs' sensors must
    not warn, raise, or change the other runs' results."""
    params = [load_params(name, None, v) for v in variants(name)] * 2
    ctl, ref = make_controller_array(name, params), make_controller_array(name, params)
    rng = np.random.default_rng(5)
    n = len(params)
    bad = np.array([False, True, False, True])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            for k in range(400):
                acc_x, gz = rng.normal(0.0, 0.3, n), rng.normal(0.0, 0.1, n)
                enc = np.full(n, 3 * k, dtype=np.int64)
                clean = MeasurementArray(k * 0.005, acc_x, np.full(n, 9.81), -acc_x, gz, enc,
                                         enc, gz)
                dirty = MeasurementArray(k * 0.005, np.where(bad, np.inf, acc_x),
                                         np.where(bad, np.nan, 9.81), np.where(bad, -np.inf,
                                                                               -acc_x),
                                         np.where(bad, np.nan, gz), enc, enc,
                                         np.where(bad, np.inf, gz))
                c = CommandArray(np.full(n, 0.1), np.zeros(n), np.array([k > 50] * n))
                a = ctl.step(dirty, c)
                b = ref.step(clean, c)
                for x, y in zip(a, b, strict=True):
                    assert np.array_equal(x[~bad].view(np.int64), y[~bad].view(np.int64))
                assert np.array_equal(ctl.telemetry()[~bad].view(np.int64),
                                      ref.telemetry()[~bad].view(np.int64))
    assert not np.isfinite(ctl.telemetry()[bad]).all()
