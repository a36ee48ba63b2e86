"""The two objectives of ``scorpio tune``, computed from the runs' time series.

Every controller is scored on the same four scenarios (:data:`SCENARIO_RUNS`, seed 0,
sensor noise on) and by the same two objectives, both minimised:

- **effort** (A): the RMS wheel current ``sqrt(mean((i_L² + i_R²)/2))`` over the first
  :data:`EFFORT_WINDOW` = 0.5 s after the release in ``mode_switch`` — the start-up current
  the paper credits the adaptive regulator with lowering (claims C1, C7);
- **rejection** (rad): summed over the scenarios, the mean from the disturbance
  ``t_d`` (release, push onset, first payload; the start if none) to the end ``T`` of
  ``|θ − θ_eq| + W_X |x − x(t_d)|`` with ``W_X`` = 0.1 rad/m — the pitch error and the
  displacement the disturbance causes, and how long they last. The mean, not the
  integral: with integrals the 34 s after the first weight of ``cog_change`` outweighed
  the 8 s after the push (1.27 against 0.19 rad·s for the old ANC), so the push hardly
  counted; as means each scenario weighs by its errors, not by its length.

**Settling** is a constraint, not an objective: after the start and each disturbance
(the release, each push, each payload change) the pitch error must stay below :data:`SETTLE_TOL`
(0.03 rad) from :data:`SETTLE_AFTER` (3 s) after it until the next disturbance or the end.
An evaluation that misses it is infeasible (it is kept in the trials, off the front). It
is there because the two means alone let the search pick gains that swing for seconds
(0.05-0.08 rad three seconds after a 0.05 rad lean), which the closed-loop tests
(``tests/closed_loop.py``: |θ| < 0.03 rad after 3 s) rightly refuse.

A run that falls is penalised so that it is dominated by every run that does not:
effort ``I_MAX + (T − t_fall)`` and rejection ``+ FALL_PENALTY + (T − t_fall)/T`` per fall
(the earlier the fall, the worse). A run that fails (the controller raises, the FMU
errors) or a setting the controller refuses gets :data:`FAILED` (and is infeasible).

Also recorded per evaluation (not optimised; for the claims and the report): the charge
``∫ (|i_L|+|i_R|)/2 dt`` (A·s) and the time at the current limit (s) in the start-up window,
the RMS current and time at the limit in the 0.5 s after the push, and each scenario's
rejection. These are computed here from the time series rather than taken from
:mod:`scorpio.pipeline.metrics`, so the tuning does not depend on the metrics' evolution.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pandas as pd

#: The scenarios of every evaluation (run with seed 0): name -> (shipped scenario,
#: scenario overrides). ``lean_start`` is ``mode_switch`` without the support: balancing
#: from a 0.05 rad lean at t = 0, while the attitude estimate still converges (the
#: closed-loop tests' ``BALANCE``), for 6 s.
SCENARIO_RUNS: dict[str, tuple[str, dict]] = {
    "mode_switch": ("mode_switch", {}),
    "push_150N": ("push_150N", {}),
    "cog_change": ("cog_change", {}),
    "lean_start": ("mode_switch", {"initial.theta": 0.05, "initial.release_time": -1.0,
                                   "duration": 6.0}),
}
SCENARIOS: tuple[str, ...] = tuple(SCENARIO_RUNS)
#: The scenario whose start-up window gives the effort objective.
EFFORT_SCENARIO = "mode_switch"
#: The scenario whose push window gives the recorded push effort.
PUSH_SCENARIO = "push_150N"
EFFORT_WINDOW = 0.5   # s after the release / push onset
W_X = 0.1             # rad/m: displacement weight of the rejection
I_MAX = 40.0          # A: the drivers' limit (robot.i_max of every shipped controller)
SETTLE_AFTER = 3.0    # s after a disturbance
SETTLE_TOL = 0.03     # rad
FALL_PENALTY = 10.0   # rad per fallen scenario (a balancing run scores < 1)
#: Objectives of a failed evaluation (effort A, rejection rad).
FAILED = (1000.0, 1000.0)

OBJECTIVES = ("effort", "rejection")


def disturbance_time(ts: pd.DataFrame) -> float:
    """Time of a run's first disturbance, s: the release (``support`` drops), the onset
    of the first push (``F_push`` non-zero) or the first payload change; 0 if none."""
    t = ts["t"].to_numpy()
    cands = []
    sup = ts["support"].to_numpy().astype(bool)
    if sup[0] and not sup.all():
        cands.append(t[np.argmax(~sup)])
    push = ts["F_push"].to_numpy() != 0.0
    if push.any():
        cands.append(t[np.argmax(push)])
    m = ts["payload_mass"].to_numpy()
    if (m != m[0]).any():
        cands.append(t[np.argmax(m != m[0])])
    return float(min(cands)) if cands else 0.0


def disturbance_times(ts: pd.DataFrame) -> list[float]:
    """Times of every disturbance of a run, s, sorted: the release, each push onset, each
    payload change."""
    t = ts["t"].to_numpy()
    sup = ts["support"].to_numpy().astype(bool)
    out = list(t[1:][sup[:-1] & ~sup[1:]])
    push = ts["F_push"].to_numpy() != 0.0
    out += list(t[1:][~push[:-1] & push[1:]])
    if push[0]:
        out.append(t[0])
    m = ts["payload_mass"].to_numpy()
    out += list(t[1:][m[1:] != m[:-1]])
    return sorted(float(x) for x in out)


def settle_error(ts: pd.DataFrame, after: float = SETTLE_AFTER) -> float:
    """Largest ``|θ − θ_eq|`` (rad) from ``after`` s after the start and each disturbance
    to the next disturbance (or the end)."""
    t = ts["t"].to_numpy()
    err = np.abs(ts["theta"].to_numpy() - ts["theta_eq"].to_numpy())
    # the start counts as a disturbance: a run may begin away from balance (lean_start)
    times = [0.0, *(x for x in disturbance_times(ts) if x > 0.0)]
    sel = np.zeros(len(t), bool)
    for k, td in enumerate(times):
        end = times[k + 1] if k + 1 < len(times) else np.inf
        sel |= (t >= td + after - 1e-9) & (t < end - 1e-9)
    return float(err[sel].max()) if sel.any() else 0.0


def window_effort(ts: pd.DataFrame, t0: float, length: float = EFFORT_WINDOW,
                  i_max: float = I_MAX) -> dict[str, float]:
    """Current over ``[t0, t0 + length)``: RMS (A), charge (A·s), time at the limit (s).

    The time at the limit counts the ticks where either wheel's set-point is within
    1e-6 A of ``i_max`` (the controllers saturate the set-point there).
    """
    t = ts["t"].to_numpy()
    dt = float(t[1] - t[0])
    sel = (t >= t0 - 1e-9) & (t < t0 + length - 1e-9)
    il, ir = ts["i_left"].to_numpy()[sel], ts["i_right"].to_numpy()[sel]
    ref = np.maximum(np.abs(ts["i_ref_left"].to_numpy()[sel]),
                     np.abs(ts["i_ref_right"].to_numpy()[sel]))
    return {"rms": float(np.sqrt(np.mean(0.5 * (il**2 + ir**2)))) if sel.any() else 0.0,
            "charge": float(dt * np.sum(0.5 * (np.abs(il) + np.abs(ir)))),
            "t_limit": float(dt * np.count_nonzero(ref >= i_max - 1e-6))}


def rejection(ts: pd.DataFrame, t0: float) -> float:
    """Mean of ``|θ − θ_eq| + W_X |x − x(t0)|`` over ``t >= t0`` (rad)."""
    t = ts["t"].to_numpy()
    sel = t >= t0 - 1e-9
    th = ts["theta"].to_numpy()[sel] - ts["theta_eq"].to_numpy()[sel]
    x = ts["x"].to_numpy()[sel]
    return float(np.mean(np.abs(th) + W_X * np.abs(x - x[0])))


def fall_time(ts: pd.DataFrame) -> float | None:
    """Time of the fall, s, or None."""
    f = ts["fallen"].to_numpy().astype(bool)
    return float(ts["t"].to_numpy()[np.argmax(f)]) if f.any() else None


def evaluate_failed() -> dict[str, float]:
    """The objectives of an evaluation that could not run (a failed run, a setting the
    controller refuses): :data:`FAILED`, infeasible."""
    return {"effort": FAILED[0], "rejection": FAILED[1], "feasible": 0.0,
            "falls": float(len(SCENARIOS)), "unsettled": 1.0}


#: The time-series columns the objectives read.
COLUMNS = ("t", "x", "theta", "theta_eq", "i_left", "i_right", "i_ref_left", "i_ref_right",
           "fallen", "support", "F_push", "payload_mass")


def run_terms(ts: pd.DataFrame) -> dict[str, float]:
    """What the objectives need of one run, from its time series: the rejection from its
    first disturbance (rad), its fall time (s, NaN if none), its settling error (rad),
    the current over :data:`EFFORT_WINDOW` after the disturbance (``rms``, ``charge``,
    ``t_limit``), and ``finite`` (0 when a current set-point is not finite: the
    controller diverged, counted as a failed run).

    A flat dict of numbers, so that the batch engine computes it in the worker
    (``run_batch(reduce="scorpio.pipeline.tuning.objectives:run_terms")``) and no time
    series is read back; :func:`combine` makes the objectives of an evaluation of them.
    """
    refs = ts[["i_ref_left", "i_ref_right"]].to_numpy()
    if not np.isfinite(refs).all():
        return {"finite": 0.0}
    t0 = disturbance_time(ts)
    tf = fall_time(ts)
    w = window_effort(ts, t0)
    return {"finite": 1.0, "rejection": rejection(ts, t0),
            "t_fall": float("nan") if tf is None else tf,
            "settle": settle_error(ts) if tf is None else float("nan"),
            "rms": w["rms"], "charge": w["charge"], "t_limit": w["t_limit"]}


def combine(terms: Mapping[str, Mapping[str, float] | None],
            durations: Mapping[str, float]) -> dict[str, float]:
    """Objectives and recorded extras of one evaluation from its runs' :func:`run_terms`
    (scenario name → terms, or None for a failed run) and planned durations T (s).

    Returns ``effort`` (A), ``rejection`` (rad), ``feasible`` (0/1 as float: no fall, no
    failure, settled), ``falls``, ``unsettled`` (rad: the sum over the scenarios of the
    settling error beyond :data:`SETTLE_TOL`), ``settle.SCENARIO`` (rad), and the extras
    named in the module docstring.
    """
    if any(terms.get(s) is None or not terms[s].get("finite") for s in SCENARIOS):
        return evaluate_failed()
    # a NaN may arrive as None (the batch engine's rows are JSON-safe)
    terms = {s: {k: float("nan") if v is None else float(v) for k, v in terms[s].items()}
             for s in SCENARIOS}
    out: dict[str, float] = {}
    total, falls, effort_pen, unsettled = 0.0, 0, 0.0, 0.0
    for s in SCENARIOS:
        tr, t_end = terms[s], durations[s]
        r = tr["rejection"]
        fell = not math.isnan(tr["t_fall"])
        if fell:
            falls += 1
            r += FALL_PENALTY + (t_end - tr["t_fall"]) / t_end
            effort_pen = max(effort_pen, I_MAX + (t_end - tr["t_fall"]))
        out[f"rejection.{s}"] = r
        total += r
        out[f"settle.{s}"] = tr["settle"]
        unsettled += 1.0 if fell else max(0.0, tr["settle"] - SETTLE_TOL)
        if s == EFFORT_SCENARIO:
            out.update({"startup.rms": tr["rms"], "startup.charge": tr["charge"],
                        "startup.t_limit": tr["t_limit"]})
        if s == PUSH_SCENARIO:
            out.update({"push.rms": tr["rms"], "push.charge": tr["charge"],
                        "push.t_limit": tr["t_limit"]})
    out["effort"] = max(out["startup.rms"], effort_pen) if falls else out["startup.rms"]
    out["rejection"] = total
    out["feasible"] = 0.0 if falls or unsettled > 0.0 else 1.0
    out["falls"] = float(falls)
    out["unsettled"] = unsettled
    return out


def evaluate_runs(runs: Mapping[str, tuple[pd.DataFrame | None, float]]) -> dict[str, float]:
    """Objectives and recorded extras of one evaluation (:func:`combine` of the runs'
    :func:`run_terms`).

    Parameters
    ----------
    runs : mapping
        Scenario name → (time series, or None for a failed run; planned duration T, s),
        for every scenario of :data:`SCENARIOS`.
    """
    return combine({s: None if runs[s][0] is None else run_terms(runs[s][0])
                    for s in SCENARIOS}, {s: runs[s][1] for s in SCENARIOS})
