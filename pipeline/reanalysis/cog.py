"""Identification of the centre of gravity offline: the online CoG compensator replayed,
and a batch estimate of the balance offset over the whole log."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

#: Quasi-static stretches for the batch offset: |ω̂| and |v̂| below these, after SETTLE_S.
QS_OMEGA = 0.05   # rad/s
QS_V = 0.05       # m/s
SETTLE_S = 2.0    # s after the start (filter transient) excluded
#: Ticks converted to Python floats at a time by :func:`replay_cog`.
BLOCK = 65536


def cog_at_period(cog: Mapping[str, Any], dt_from: float, dt_to: float) -> dict[str, Any]:
    """The CoG compensator's parameters ``[cog]``, tuned for a controller stepping every
    ``dt_from`` s, for one stepping every ``dt_to`` s (a log's own rate), with the same
    behaviour in time: the window (samples) keeps its length in seconds, and the
    per-step factors their time constants — ``c0`` and ``h_max`` as
    ``1 - (1 - c)^(dt_to/dt_from)`` (a first-order filter's step at another rate),
    ``mu`` (``h = mu / (Σ1 Σ2)``, a per-step factor) in proportion ``dt_to/dt_from``.
    Equal periods: the parameters unchanged."""
    out = dict(cog)
    if dt_from == dt_to:
        return out
    ratio = dt_to / dt_from
    out["window"] = max(2, int(round(int(cog["window"]) / ratio)))
    for k in ("c0", "h_max"):
        out[k] = 1.0 - (1.0 - float(cog[k])) ** ratio
    out["mu"] = float(cog["mu"]) * ratio
    return out


def replay_cog(theta: np.ndarray, u_i: np.ndarray | None, params: Mapping[str, Any],
               balance: np.ndarray | None = None, command: np.ndarray | None = None
               ) -> np.ndarray:
    """The online CoG identification (eqs. 29–30) on a pitch and ``u_I`` sequence.

    Parameters
    ----------
    theta : ndarray
        Pitch estimate per tick, rad (NaN ticks are skipped).
    u_i : ndarray or None
        The speed loop's integral output, rad; None: pitch only
        (``u_I := d0 (θ - θ_o)`` each tick, both of eq. 29's estimates are the pitch).
    balance : ndarray of bool, optional
        Ticks the robot balanced (the ANC runs the compensator only then and, with
        ``cog.reset_on_rest``, resets it when it comes to rest); default all.
    command : ndarray of bool, optional
        A remote command active (freezes the update); default none.

    Returns
    -------
    ndarray
        θ_o after each tick, rad (as the ANC records ``ctl_theta_o``).
    """
    from scorpio.controllers.cog import CoGCompensator

    c = params["cog"]
    cog = CoGCompensator(c["window"], c["d0"], c["mu"], c["h_max"], c["c0"],
                         c["threshold"], c["theta_o0"], c["theta_max"], enabled=c["enabled"])
    n = len(theta)
    theta = np.asarray(theta, float)
    u_i = None if u_i is None else np.asarray(u_i, float)
    balance = None if balance is None else np.asarray(balance, bool)
    command = None if command is None else np.asarray(command, bool)
    out = np.full(n, np.nan)
    was = False
    reset_on_rest = bool(c.get("reset_on_rest", True))
    d0 = cog.d0
    upd = cog.update
    start = -1
    done = False
    # in blocks of Python floats: an hour's whole columns as lists were ~80 MB
    for a in range(0, n, BLOCK):
        b = min(a + BLOCK, n)
        th = theta[a:b].tolist()
        ui = None if u_i is None else u_i[a:b].tolist()
        bal = [True] * (b - a) if balance is None else balance[a:b].tolist()
        cmd = [False] * (b - a) if command is None else command[a:b].tolist()
        res = []
        first = -1  # the first tick of this block written
        for j in range(b - a):
            x = th[j]
            if x != x:  # NaN: not a tick of the controller
                if start >= 0:
                    done = True
                    break
                continue
            if start < 0:
                start = a + j
            if first < 0:
                first = a + j
            if not bal[j]:
                if was and reset_on_rest:
                    cog.reset()
                was = False
                res.append(cog.theta_o)
                continue
            was = True
            u = ui[j] if ui is not None else d0 * (x - cog.theta_o)
            upd(u, x, cmd[j])
            res.append(cog.theta_o)
        if res:
            out[first:first + len(res)] = res
        if done:
            break
    from scorpio.pipeline.reanalysis.source import release_memory

    release_memory()  # the replay's Python floats
    return out


def batch_offset(theta: np.ndarray, omega: np.ndarray, t: np.ndarray,
                 v: np.ndarray | None = None, balance: np.ndarray | None = None
                 ) -> tuple[float, float, np.ndarray]:
    """Batch estimate of the balance offset from the whole log.

    ``θ̄ = median{θ̂_k : k ∈ S}``, ``S = {k : t_k ≥ SETTLE_S, |ω̂_k| < QS_OMEGA,
    |v̂_k| < QS_V (when the log has a speed), balancing (when known)}`` — the robust mean
    of the offline pitch over the quasi-static stretches, where a balancing robot's
    pitch averages its balance point (gravity torque zero) and a parked vehicle's its
    mounting offset.

    Returns
    -------
    median, mean : float
        Over S (NaN if S is empty).
    mask : ndarray of bool
        S.
    """
    m = np.isfinite(theta) & np.isfinite(omega) & (t >= SETTLE_S) & (np.abs(omega) < QS_OMEGA)
    if v is not None:
        m &= np.isfinite(v) & (np.abs(v) < QS_V)
    if balance is not None:
        m &= np.asarray(balance, bool)
    if not m.any():
        return math.nan, math.nan, m
    return float(np.median(theta[m])), float(np.mean(theta[m])), m
