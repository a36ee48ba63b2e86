"""The metrics of a run computed fast (issue 22) are the metric functions' own values, bit
for bit: on a run's columns as on its DataFrame, for a run alone and a lockstep run, and
against each documented function applied to each window's samples."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
import pytest

from scorpio.pipeline import metrics as M
from scorpio.pipeline.sim.lockstep import RunRequest, simulate_many
from scorpio.pipeline.sim.runner import RunResult, simulate


def _same(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Equal to the bit: the same keys in the same order, the same JSON text."""
    return list(a) == list(b) and json.dumps(a) == json.dumps(b)


def reference_window(ts: pd.DataFrame, t: np.ndarray, i0: int, i1: int, t_e: float,
                     t_end: float, t_fall: float | None, ev: Mapping | None,
                     limit: float) -> dict:
    """An event window's metrics by the definition: each public metric function of
    :mod:`scorpio.pipeline.metrics` on the window's own samples."""
    m: dict = dict.fromkeys(M.EVENT_METRICS)
    m["event_t"] = t_e
    fell_here = t_fall is not None and t_e - 1e-9 <= t_fall < t_end - 1e-9
    if fell_here:
        m["time_to_fall"] = t_fall - t_e
    if i1 - i0 < 1:
        return m
    c = {k: ts[k].to_numpy(dtype=float)[i0:i1] for k in ts.columns if k != "fallen"}
    tw = t[i0:i1]
    complete = not fell_here and i1 - i0 >= 2
    e = M.pitch_error(c["theta"], c["theta_eq"])
    m["peak_pitch_error"] = M.peak_abs(e)
    m["pitch_overshoot"], m["pitch_overshoot_ratio"] = M.overshoot(e)
    m["pitch_crossings"] = M.hysteresis_crossings(e)
    m["peak_pitch_rate"] = M.peak_abs(c["omega"])
    il, ir = c["i_left"], c["i_right"]
    m["peak_current"] = M.peak_current(il, ir)
    m["time_at_limit"] = M.time_at_limit(tw, il, ir, limit)
    k = int(np.searchsorted(tw, t_e + M.INITIAL_SPAN + 1e-9, side="right"))
    if k >= 2 and tw[k - 1] >= t_e + M.INITIAL_SPAN - 1e-6 and (
            t_fall is None or t_fall > t_e + M.INITIAL_SPAN):
        m["initial_rms_current"] = M.rms_current(tw[:k], il[:k], ir[:k])
        m["initial_charge"] = M.charge(tw[:k], il[:k], ir[:k])
    x0 = float(c["x"][0])
    m["max_displacement"] = M.max_displacement(c["x"], x0)
    if complete:
        m["iae_pitch"], m["ise_pitch"] = M.iae(tw, e), M.ise(tw, e)
        m["itae_pitch"], m["settling_time"] = M.itae(tw, e, t_e), M.settling_time(tw, e, t_e)
        m["rms_current"] = M.rms_current(tw, il, ir)
        m["energy"] = M.electrical_energy(tw, c["u_left"], il, c["u_right"], ir)
        m["energy_abs"] = M.electrical_energy(tw, c["u_left"], il, c["u_right"], ir,
                                              absolute=True)
        m["final_displacement"] = M.final_displacement(c["x"], x0)
        m["position_recovery"] = M.position_recovery(c["x"], x0)
        m["final_speed"] = M.final_speed(tw, c["v"])
        m["speed_trend"] = M.speed_trend(tw, c["v"])
        if "ctl_theta_o" in c:
            d = c["ctl_theta_o"] - c["theta_eq"]
            m["zero_offset_error"] = abs(float(d[-1]))
            m["zero_offset_convergence_time"] = M.settling_time(tw, d, t_e,
                                                                band=M.ZERO_OFFSET_BAND)
    if ev is not None and ev.get("kind") == "push":
        direction = M._push_direction(ev, t, ts["F_push"].to_numpy(dtype=float))
        m["rebound"], m["rebound_ratio"] = M.rebound(c["x"], x0, direction)
        m["rebound_travel"] = M.rebound_travel(c["x"], x0, direction)
    return {key: M._clean(v) for key, v in m.items()}


def reference_metrics(ts: pd.DataFrame, events: list, fell: bool | None,
                      limit: float = M.CURRENT_LIMIT) -> dict:
    """:func:`compute_metrics` by the definition: every window (the primary event's
    computed on its own) and the whole-run metrics from the public functions."""
    t = ts["t"].to_numpy(dtype=float)
    t_fall = M.fall_time(t, ts["fallen"].to_numpy(dtype=bool), fell)
    n = len(t) if t_fall is None else int(np.searchsorted(t, t_fall, side="right"))
    evs = sorted(events, key=lambda e: float(e["t"]))

    def window(ev: Mapping | None) -> dict:
        t_e = float(ev["t"]) if ev is not None else float(t[0])
        i0 = int(np.searchsorted(t, t_e - 1e-9, side="left"))
        t_end = M._window_end(evs, t_e) if ev is not None else math.inf
        i1 = min(int(np.searchsorted(t, t_end - 1e-9, side="left")), n)
        return reference_window(ts, t, i0, max(i0, i1), t_e, t_end, t_fall, ev, limit)

    out = window(M.primary_event(evs))
    for prefix, ev in M.disturbance_events(evs):
        out.update({f"{prefix}_{k}": v for k, v in window(ev).items()})
    c = {k: ts[k].to_numpy(dtype=float)[:n] for k in ts.columns if k != "fallen"}
    run = {"fell": t_fall is not None, "t_fall": t_fall, "duration": float(t[-1] - t[0]),
           "yaw_drift": M.yaw_drift(c["yaw"], c["yaw_rate_target"]),
           "run_peak_current": M.peak_current(c["i_left"], c["i_right"]),
           "run_energy_abs": None, "run_max_displacement": M.max_displacement(
               c["x"], float(c["x"][0])), "run_final_displacement": None}
    if t_fall is None:
        run["run_energy_abs"] = M.electrical_energy(c["t"], c["u_left"], c["i_left"],
                                                    c["u_right"], c["i_right"], absolute=True)
        run["run_final_displacement"] = M.final_displacement(c["x"], float(c["x"][0]))
    out.update({k: M._clean(run[k]) for k in M.RUN_METRICS})
    return out


@pytest.fixture(scope="module")
def runs() -> dict[str, RunResult]:
    """Real closed-loop runs (the FMU through the runner): a push the ANC rides out, a
    release, a payload and a push (several windows), and a push that fells the PID."""
    return {
        "push": simulate("push_150N", "anc", 3, {"duration": 4.0}),
        "loaded": simulate("push_loaded", "pid", 1, {"duration": 5.0}),
        "fell": simulate("push_150N", "pid", 2, {"duration": 3.0, "push.0.peak": 1000.0}),
    }


def test_the_runs_cover_a_fall_and_several_windows(runs: dict[str, RunResult]) -> None:
    assert runs["fell"].fell and not runs["push"].fell
    assert len(M.disturbance_events(runs["loaded"].events)) >= 2


@pytest.mark.parametrize("name", ["push", "loaded", "fell"])
def test_metrics_are_the_metric_functions_on_each_window(runs: dict[str, RunResult],
                                                          name: str) -> None:
    res = runs[name]
    limit = res.meta["scenario"]["plant"].get("I_max", M.CURRENT_LIMIT)
    ref = reference_metrics(res.timeseries, res.events, res.fell, limit)
    assert _same(res.metrics, ref)


@pytest.mark.parametrize("name", ["push", "loaded", "fell"])
def test_metrics_of_the_columns_equal_those_of_the_dataframe(runs: dict[str, RunResult],
                                                              name: str) -> None:
    res = runs[name]
    ts = res.timeseries
    limit = res.meta["scenario"]["plant"].get("I_max")
    from_frame = M.compute_metrics(ts, res.events, fell=res.fell, current_limit=limit)
    # writeable columns (copied, never frozen) and read-only ones (used as they are)
    writeable = {k: ts[k].to_numpy(copy=True) for k in ts.columns}
    frozen = {k: v.copy() for k, v in writeable.items()}
    for v in frozen.values():
        v.flags.writeable = False
    assert _same(from_frame, res.metrics)
    assert _same(M.compute_metrics(writeable, res.events, fell=res.fell,
                                   current_limit=limit), res.metrics)
    assert _same(M.compute_metrics(frozen, res.events, fell=res.fell,
                                   current_limit=limit), res.metrics)
    assert all(v.flags.writeable for v in writeable.values())


def test_a_run_result_builds_its_dataframe_only_when_read() -> None:
    res = simulate("stand", "lqr", 0, {"duration": 1.0})
    # the metrics were computed from the record's columns, a few of them copied out
    lazy = res.__dict__["_timeseries"]
    assert not isinstance(lazy, pd.DataFrame)
    assert {"t", "theta", "i_left", "x"} <= set(lazy._cache) and "acc_x" not in lazy._cache
    ts = res.timeseries
    assert isinstance(ts, pd.DataFrame) and res.timeseries is ts
    assert list(ts.columns[:3]) == ["t", "x", "v"] and ts["enc_left"].dtype == np.int64
    assert ts["fallen"].dtype == bool and len(ts) == 200
    assert ts.equals(pd.DataFrame({c: lazy[c] for c in lazy}))
    assert res == RunResult(timeseries=ts, metrics=res.metrics, events=res.events,
                            status=res.status, fell=res.fell, t_fall=res.t_fall,
                            error=res.error, path=res.path, meta=res.meta)


def test_lockstep_runs_give_the_metrics_and_frames_of_runs_alone() -> None:
    reqs = [RunRequest("push_150N", "anc", s, {"duration": 2.0, "plant.M": 150.0 + s})
            for s in range(3)]
    block = simulate_many(reqs, logs="none", min_block=1)
    for rq, res in zip(reqs, block, strict=True):
        alone = simulate(rq.scenario, rq.controller, rq.seed, rq.overrides, logs="none")
        assert isinstance(res, RunResult)
        assert _same(res.metrics, alone.metrics)
        assert res.timeseries.equals(alone.timeseries)
        assert (res.timeseries.dtypes == alone.timeseries.dtypes).all()


def test_a_row_of_a_2d_sum_is_the_1d_sum_of_that_row() -> None:
    # _Run sums every quantity's trapezoids over a window in one call, along the rows of
    # a 2-D slice: the bits of summing each row alone (numpy's pairwise summation along
    # the contiguous axis), which the metrics' equality above relies on
    rng = np.random.default_rng(22)
    for _ in range(300):
        n, k = int(rng.integers(2, 3000)), int(rng.integers(1, 9))
        y = rng.normal(size=(k, n)) * 10.0 ** rng.integers(-6, 6, size=(k, 1))
        i0 = int(rng.integers(0, n - 1))
        i1 = int(rng.integers(i0 + 1, n + 1))
        rows = y[:, i0:i1].sum(axis=1)
        for j in range(k):
            assert rows[j] == np.ascontiguousarray(y[j, i0:i1]).sum()


def test_the_speed_trend_fit_is_numpy_polyfit_to_the_bit() -> None:
    rng = np.random.default_rng(7)
    for i in range(400):
        m = int(rng.integers(2, 2500))
        x = np.arange(m) * 0.005 if i % 2 else np.sort(rng.random(m)) * 10.0 * rng.random()
        x = x - x[0]
        y = np.abs(rng.normal(size=m)) * 10.0 ** float(rng.integers(-6, 3))
        assert M._polyfit_slope(x, y) == float(np.polyfit(x, y, 1)[0])
    t = np.arange(0.0, 10.0, 0.005)
    assert M.speed_trend(t, 0.02 * t) == pytest.approx(0.02)


def test_the_push_direction_is_the_nan_sum_of_the_logged_force() -> None:
    t = np.arange(0.0, 3.0, 0.005)
    ev = {"kind": "push", "t": 1.0, "duration": 0.3, "peak": 150.0}
    force = np.where((t >= 1.0) & (t < 1.3), -40.0 + 1e-3 * t, 0.0)
    sel = (t >= 1.0 - 1e-9) & (t <= 1.3 + 1e-9)
    assert M._push_direction(ev, t, force) == float(np.nansum(force[sel]))
    force[sel.nonzero()[0][:5]] = np.nan  # a log with gaps: the NaNs count 0
    assert M._push_direction(ev, t, force) == float(np.nansum(force[sel])) < 0.0
    assert M._push_direction(ev, t, np.zeros_like(t)) == 150.0  # no force logged: the peak
