"""Centre-of-gravity deviation compensator (paper eqs. 29–30).

Two estimates of the balance pitch are fused by their information (inverse variance)
over a sliding window::

    θ_I = θ_o + u_I / d0                    (speed-loop integral as an angle)
    h1 = 1/Σ1, h2 = 1/Σ2                    (Σ1, Σ2: window variances of θ_I and θ)
    θ_Σ = Σ2/(Σ1+Σ2) · mean(θ_I) + Σ1/(Σ1+Σ2) · mean(θ)
    h  = clamp(μ h1 h2, 0, h_max)
    θ_C ← (1 - h) θ_C + h θ_Σ                                           (eq. 29)
    θ_o ← (1 - c0) θ_o + c0 θ_C                                         (eq. 30)

Departures (docs/controllers.md): the paper writes ``θ_I = u_I / d0``; the integral
term, though, only holds what the *current* compensation θ_o does not, so the balance
pitch it implies is ``θ_o + u_I/d0``. With the printed form the fixed point is
``θ_o = θ_eq / (1 + w)`` instead of θ_eq. The window means (the paper's "average
filtering") enter the fusion rather than the raw samples. ``h`` is clamped to
``[0, h_max]`` (eq. 29's ``μ h1 h2`` is unbounded as the variances vanish).

Freeze (the paper's two conditions, zeroing μ): while ``|mean(θ) - θ_o|`` is under
``threshold`` (the balance point is already right) or while a remote command is active
(the attitude changes on purpose).
"""

from __future__ import annotations

import numpy as np

from scorpio.controllers.window import (
    Limit,
    SlidingWindow,
    SlidingWindowArray,
    keep,
    saturate,
)


class CoGCompensator:
    """Paper eqs. 29–30.

    Parameters
    ----------
    window : int
        Sliding-window length, samples.
    d0 : float
        Conversion of the speed loop's integral output into an angle (dimensionless
        here: the speed loop already outputs a pitch, rad).
    mu : float
        Convergence scale μ, rad⁴ (``h = μ / (Σ1 Σ2)``).
    h_max : float
        Upper bound of the convergence factor per step (0..1).
    c0 : float
        First-order output filter coefficient per step (0..1).
    threshold : float
        Freeze while ``|mean(θ) - θ_o|`` is below this, rad.
    theta_o0 : float
        Initial balance-point compensation, rad.
    theta_max : float
        Bound on ``|θ_C|`` and ``|θ_o|``, rad.
    enabled : bool
        False keeps ``θ_o = theta_o0`` (the "no CoG compensation" ablation).

    Attributes
    ----------
    theta_o : float
        Balance-point compensation given to the attitude loop, rad.
    theta_c : float
        Compensation angle before the output filter, rad.
    h : float
        Convergence factor of the last step.
    frozen : bool
        Whether the last step was frozen.
    """

    __slots__ = ("d0", "mu", "h_max", "c0", "threshold", "theta_o0", "theta_max",
                 "enabled", "win_i", "win_t", "theta_o", "theta_c", "theta_sigma", "h",
                 "frozen")

    def __init__(self, window: int = 200, d0: float = 1.0, mu: float = 1e-14,
                 h_max: float = 0.002, c0: float = 0.01, threshold: float = 0.003,
                 theta_o0: float = 0.0, theta_max: float = 0.2,
                 enabled: bool = True) -> None:
        self.d0, self.mu, self.h_max, self.c0 = float(d0), float(mu), float(h_max), float(c0)
        self.threshold, self.theta_o0 = float(threshold), float(theta_o0)
        self.theta_max = float(theta_max)
        self.enabled = bool(enabled)
        self.win_i = SlidingWindow(window)
        self.win_t = SlidingWindow(window)
        self.reset()

    def reset(self) -> None:
        """Initial compensation, empty windows."""
        self.win_i.reset()
        self.win_t.reset()
        self.theta_o = self.theta_c = self.theta_sigma = self.theta_o0
        self.h = 0.0
        self.frozen = True

    def update(self, u_i: float, theta: float, command_active: bool) -> float:
        """One step; return θ_o (rad).

        Parameters
        ----------
        u_i : float
            Speed loop's integral contribution, rad.
        theta : float
            Estimated pitch, rad.
        command_active : bool
            True while the remote asks for motion (freezes the update).
        """
        if not self.enabled:
            return self.theta_o
        wi, wt = self.win_i, self.win_t
        mi = wi.push(self.theta_o + u_i / self.d0)
        mt = wt.push(theta)
        s1, s2 = wi.var, wt.var
        ssum = s1 + s2
        if ssum > 0.0:
            self.theta_sigma = (s2 * mi + s1 * mt) / ssum
        else:
            self.theta_sigma = 0.5 * (mi + mt)
        d = mt - self.theta_o
        frozen = command_active or not wt.full or -self.threshold < d < self.threshold
        self.frozen = frozen
        if frozen:
            h = 0.0
        else:
            prod = s1 * s2
            h = self.h_max if prod <= 0.0 else self.mu / prod
            if h > self.h_max:
                h = self.h_max
        self.h = h
        tm = self.theta_max
        tc = (1.0 - h) * self.theta_c + h * self.theta_sigma
        self.theta_c = tm if tc > tm else (-tm if tc < -tm else tc)
        to = (1.0 - self.c0) * self.theta_o + self.c0 * self.theta_c
        self.theta_o = tm if to > tm else (-tm if to < -tm else to)
        return self.theta_o


class CoGCompensatorArray:
    """The array form of :class:`CoGCompensator` (paper eqs. 29–30), bit for bit, for N
    runs, on :class:`SlidingWindowArray`.

    Parameters
    ----------
    window : int
        Sliding-window length, samples (structural, equal over the block).
    d0, mu, h_max, c0, threshold, theta_o0, theta_max : ndarray, shape (n,)
        Each run's :class:`CoGCompensator` parameters (same units).
    enabled : bool
        Structural, equal over the block.

    Attributes
    ----------
    theta_o, theta_c, theta_sigma, h : ndarray, shape (n,)
        As :class:`CoGCompensator`'s, per run.
    frozen : ndarray of bool, shape (n,)
        Whether each run's last update was frozen.
    win : SlidingWindowArray
        The two windows of eq. 29 of every run in one window array of 2n columns:
        columns ``0..n-1`` are the scalar's ``win_i`` (θ_I), ``n..2n-1`` its ``win_t``
        (θ). The columns are independent, so this is the scalar's two windows, bit for
        bit, in one push per tick instead of two (the step's cost is numpy's per-call
        overhead).
    """

    __slots__ = ("d0", "mu", "h_max", "c0", "threshold", "theta_o0", "theta_max",
                 "enabled", "win", "theta_o", "theta_c", "theta_sigma", "h", "frozen", "n",
                 "_tm_lim")

    def __init__(self, window: int, d0: np.ndarray, mu: np.ndarray, h_max: np.ndarray,
                 c0: np.ndarray, threshold: np.ndarray, theta_o0: np.ndarray,
                 theta_max: np.ndarray, enabled: bool = True) -> None:
        f = [np.array(a, dtype=np.float64) for a in (d0, mu, h_max, c0, threshold,
                                                     theta_o0, theta_max)]
        self.d0, self.mu, self.h_max, self.c0, self.threshold, self.theta_o0, \
            self.theta_max = f
        self.n = self.d0.size
        self.enabled = bool(enabled)
        self.win = SlidingWindowArray(window, 2 * self.n)
        self._tm_lim = Limit(self.theta_max)
        self.theta_o = self.theta_o0.copy()
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Initial compensation and empty windows for every run, or for the runs where
        ``mask`` is True."""
        self.win.reset(None if mask is None else np.concatenate((mask, mask)))
        o0 = self.theta_o0
        if mask is None:
            self.theta_o, self.theta_c, self.theta_sigma = o0.copy(), o0.copy(), o0.copy()
            self.h = np.zeros(self.n)
            self.frozen = np.ones(self.n, dtype=bool)
            return
        self.theta_o = keep(mask, o0, self.theta_o)
        self.theta_c = keep(mask, o0, self.theta_c)
        self.theta_sigma = keep(mask, o0, self.theta_sigma)
        self.h = keep(mask, 0.0, self.h)
        self.frozen = keep(mask, True, self.frozen)

    def update(self, u_i: np.ndarray, theta: np.ndarray, command_active: np.ndarray,
               mask: np.ndarray | None = None) -> np.ndarray:
        """Eqs. 29–30 for each run (or the runs where ``mask`` is True): the speed loop's
        integral contributions ``u_i`` (rad), the estimated pitches ``theta`` (rad) and
        whether each run's remote command is active (bool); returns θ_o (rad), shape (n,).
        """
        if not self.enabled:
            return self.theta_o
        n, win = self.n, self.win
        with np.errstate(all="ignore"):
            x = np.concatenate((self.theta_o + u_i / self.d0, theta))
            means = win.push(x, None if mask is None else np.concatenate((mask, mask)))
            var = win.var
            mi, mt = means[:n], means[n:]
            s1, s2 = var[:n], var[n:]
            ssum = s1 + s2
            sigma = np.where(ssum > 0.0, (s2 * mi + s1 * mt) / ssum, 0.5 * (mi + mt))
            d = mt - self.theta_o
            thr = self.threshold
            frozen = command_active | ~win.full[n:] | ((-thr < d) & (d < thr))
            prod = s1 * s2
            h_max = self.h_max
            h = np.where(prod <= 0.0, h_max, self.mu / prod)
            h = np.where(h > h_max, h_max, h)
            h = np.where(frozen, 0.0, h)
            tm = self._tm_lim
            tc = (1.0 - h) * self.theta_c + h * sigma
            tc = saturate(tc, tm)
            to = (1.0 - self.c0) * self.theta_o + self.c0 * tc
            to = saturate(to, tm)
        self.theta_sigma = keep(mask, sigma, self.theta_sigma)
        self.frozen = keep(mask, frozen, self.frozen)
        self.h = keep(mask, h, self.h)
        self.theta_c = keep(mask, tc, self.theta_c)
        self.theta_o = keep(mask, to, self.theta_o)
        return self.theta_o
