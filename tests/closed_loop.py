"""Closed-loop helpers for the controller tests.

Every closed-loop test runs the real plant FMU through the project's runner,
:func:`scorpio.pipeline.sim.runner.simulate`. The experiments are scenario dicts in the
scenario file format (``data/scenarios/*.toml``, ``pipeline/sim/scenario.py``); :func:`run`
also takes a shipped scenario's name.
"""

from __future__ import annotations

import math

import numpy as np

from scorpio.controllers.base import Measurement
from scorpio.pipeline.sim.runner import simulate

__all__ = ["BALANCE", "PUSH", "RELEASE", "SHIPPED_UNLOADED", "check_balances",
           "check_settles_on_shipped", "check_survives_push_and_release", "run",
           "synthetic_measurement"]

#: The shipped unloaded scenarios (those of the tuning, pipeline/tuning/objectives.py).
SHIPPED_UNLOADED = ("mode_switch", "push_150N")
#: Balancing from t = 0, starting at a 0.05 rad forward lean (no support), 5 s.
BALANCE = {"description": "balancing from a 0.05 rad lean", "duration": 5.0,
           "initial": {"theta": 0.05}}
#: Resting on the tracks at 0.1 rad, support released at 0.5 s, 6 s.
RELEASE = {"description": "released from rest at 0.1 rad at 0.5 s", "duration": 6.0,
           "initial": {"theta": 0.1, "release_time": 0.5}}
#: A 150 N rectangular push for 0.3 s at 1 s (at the plant's h_F) while balancing, 8 s.
PUSH = {"description": "150 N rectangular push at 1 s", "duration": 8.0,
        "push": [{"t": 1.0, "peak": 150.0, "duration": 0.3, "shape": "rect"}]}


def run(scenario, controller, seed: int = 0) -> dict[str, np.ndarray]:
    """Run ``controller`` on ``scenario`` (dict or shipped name) through the runner.

    Returns the time series as ``{column: array}``. A failed run (controller exception,
    FMU error) or a non-finite current set-point fails the test.
    """
    res = simulate(scenario, controller, seed=seed, logs="none", compute=False)
    assert res.status == "complete", res.error
    ts = res.timeseries
    out = {c: ts[c].to_numpy() for c in ts.columns}
    assert np.isfinite(out["i_ref_left"]).all() and np.isfinite(out["i_ref_right"]).all()
    return out


def _max_abs(a: np.ndarray) -> float:
    return float(np.max(np.abs(a)))


def check_balances(controller) -> dict[str, np.ndarray]:
    """:data:`BALANCE` (seed 1): no fall, |θ| < 0.03 rad after 3 s. Returns the run."""
    r = run(BALANCE, controller, seed=1)
    assert not r["fallen"].any(), "fell"
    peak = _max_abs(r["theta"][r["t"] > 3.0])
    assert peak < 0.03, f"max |theta| after 3 s: {peak:.4f} rad"
    return r


def check_survives_push_and_release(controller) -> tuple[dict, dict]:
    """:data:`PUSH` (seed 3) and :data:`RELEASE` (seed 4) without a fall; returns both runs."""
    push = run(PUSH, controller, seed=3)
    assert not push["fallen"].any(), "fell after the push"
    release = run(RELEASE, controller, seed=4)
    assert not release["fallen"].any(), "fell after the release"
    return push, release


def check_settles_on_shipped(scenario: str, controller) -> None:
    """A shipped scenario (seed 1): no fall, |θ| < 0.03 rad over the last 2 s, |x| < 1 m."""
    r = run(scenario, controller, seed=1)
    assert not r["fallen"].any(), "fell"
    peak = _max_abs(r["theta"][r["t"] > r["t"][-1] - 2.0])
    assert peak < 0.03, f"max |theta| over the last 2 s: {peak:.4f} rad"
    x = _max_abs(r["x"])
    assert x < 1.0, f"max |x|: {x:.3f} m"


def synthetic_measurement(t: float = 0.0, theta: float = 0.0, gyro: float = 0.0,
                          enc: int = 0) -> Measurement:
    """A measurement of a robot at rest at pitch ``theta`` (no plant needed)."""
    g = 9.81
    return Measurement(t, -g * math.sin(theta), g * math.cos(theta), gyro, 0.0, enc, enc, 0.0)
