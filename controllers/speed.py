"""Velocity estimate and the cosh speed loop (paper eqs. 24–25, docs/controllers.md).

Velocity (paper Fig. 3, "sliding window filter"): the encoders count the wheel angle
relative to the body, so the wheel's ground speed is ``r (φ̇_rel + ω)``. Each tick the
count difference gives ``φ̇_rel``, the Kalman filter gives ``ω``; the sum times ``r`` is
averaged over a sliding window.

Speed law: the printed ``k_i cosh(e_i, ω_i)`` is even in the error and cannot give a
signed output (eq. 24 sign erratum). The project uses the odd law::

    u_v = k0 e0 cosh(w0 e0) + k1 e1 cosh(w1 e1) + k2 e2 cosh(w2 e2)

with e0 = v_T - v̂ (m/s), e1 = Σ e0 Δt (m, the integral), e2 = e0 - e0_prev (m/s, the
difference). The gain grows with the error (the paper's intent: low gain near the
origin, fast response far from it). The output is the attitude loop's target pitch,
saturated at ``±out_max``; the integral term is limited so that its contribution never
exceeds ``integral_limit`` (the paper: one third of the maximum output) — e1 is clamped
at the value where ``k1 |e1| cosh(w1 e1)`` reaches that limit, so the integral cannot
wind up beyond what it may contribute.

Sign: if the robot runs faster than asked (e0 < 0) the target pitch is negative (lean
back to decelerate), so the ``k_i`` are positive.
"""

from __future__ import annotations

import math

import numpy as np

from scorpio.controllers import vmath
from scorpio.controllers.window import (
    Limit,
    SlidingWindow,
    SlidingWindowArray,
    keep,
    saturate,
    update_state,
)


class VelocityEstimator:
    """Ground speed from the encoders and the estimated pitch rate, window-averaged.

    Parameters
    ----------
    r : float
        Wheel radius, m.
    enc_cpr : int
        Encoder counts per wheel revolution (relative to the body).
    dt : float
        Sampling period, s.
    window : int
        Sliding-window length, samples.

    Attributes
    ----------
    v : float
        Filtered forward speed, m/s.
    v_left, v_right : float
        Unfiltered per-wheel ground speed of the last tick, m/s.
    x : float
        Distance travelled by the axle centre since :meth:`reset` (encoders + pitch), m.
    """

    __slots__ = ("r", "enc_cpr", "dt", "win", "_k", "_prev_l", "_prev_r", "v", "v_left",
                 "v_right", "x", "_theta0", "_started", "_enc0")

    def __init__(self, r: float = 0.19, enc_cpr: int = 4096, dt: float = 0.005,
                 window: int = 10) -> None:
        self.r, self.enc_cpr, self.dt = float(r), int(enc_cpr), float(dt)
        self.win = SlidingWindow(window)
        self._k = 2.0 * math.pi / self.enc_cpr / self.dt  # counts per tick -> rad/s
        self.reset()

    def reset(self) -> None:
        """Forget the history; the next update sets the encoder reference."""
        self.win.reset()
        self._prev_l = self._prev_r = 0
        self.v = self.v_left = self.v_right = 0.0
        self.x = 0.0
        self._theta0 = 0.0
        self._enc0 = 0
        self._started = False

    def update(self, enc_left: int, enc_right: int, omega: float, theta: float) -> float:
        """Return the filtered speed (m/s).

        Parameters
        ----------
        enc_left, enc_right : int
            Encoder counts (wheel angle relative to the body).
        omega : float
            Estimated pitch rate, rad/s.
        theta : float
            Estimated pitch, rad (for the travelled distance only).
        """
        if not self._started:
            self._prev_l, self._prev_r = enc_left, enc_right
            self._theta0 = theta
            self._started = True
            self._enc0 = enc_left + enc_right
        k = self._k
        rr = self.r
        wl = (enc_left - self._prev_l) * k + omega
        wr = (enc_right - self._prev_r) * k + omega
        self._prev_l, self._prev_r = enc_left, enc_right
        self.v_left = rr * wl
        self.v_right = rr * wr
        self.v = self.win.push(0.5 * (self.v_left + self.v_right))
        # wheel absolute angle = relative angle + pitch
        self.x = rr * ((enc_left + enc_right - self._enc0) * (math.pi / self.enc_cpr)
                       + theta - self._theta0)
        return self.v


_CAP = 30.0


def _cosh_term_limit(k: float, w: float, limit: float) -> float:
    """Largest ``e >= 0`` with ``k e cosh(w e) <= limit`` (bisection; k, limit > 0)."""
    if k <= 0.0:
        return math.inf
    hi = limit / k  # k e cosh(w e) >= k e, so the root is below limit / k
    lo = 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if k * mid * math.cosh(w * mid) > limit:
            hi = mid
        else:
            lo = mid
    return lo


class SpeedLoop:
    """The cosh speed loop; with all ``w_i = 0`` it is a linear PID (the PID baseline's PI).

    Parameters
    ----------
    k0, k1, k2 : float
        Gains on the velocity error (rad per m/s), its integral (rad per m) and its
        difference (rad per m/s).
    w0, w1, w2 : float
        cosh scale factors (s/m, 1/m, s/m); 0 makes the term linear.
    out_max : float
        Saturation of the output (target pitch), rad.
    integral_limit : float
        Maximum magnitude of the integral term's contribution, rad.
    dt : float
        Sampling period, s.

    Attributes
    ----------
    u_i : float
        The integral term's contribution ``gain · k1 e1 cosh(w1 e1)`` to the output of the
        last step, rad (``u_I`` of eq. 29).
    u : float
        Last output (saturated), rad.
    """

    __slots__ = ("k0", "k1", "k2", "w0", "w1", "w2", "out_max", "integral_limit", "dt",
                 "e1_max", "e1", "e0_prev", "u_i", "u", "u_raw")

    def __init__(self, k0: float, k1: float, k2: float = 0.0, w0: float = 0.0,
                 w1: float = 0.0, w2: float = 0.0, out_max: float = 0.15,
                 integral_limit: float | None = None, dt: float = 0.005) -> None:
        self.k0, self.k1, self.k2 = float(k0), float(k1), float(k2)
        self.w0, self.w1, self.w2 = float(w0), float(w1), float(w2)
        self.out_max = float(out_max)
        self.integral_limit = (self.out_max / 3.0 if integral_limit is None
                               else float(integral_limit))
        self.dt = float(dt)
        self.e1_max = _cosh_term_limit(abs(self.k1), self.w1, self.integral_limit)
        self.reset()

    def reset(self) -> None:
        """Zero the integral and the difference memory."""
        self.e1 = 0.0
        self.e0_prev = 0.0
        self.u_i = 0.0
        self.u = 0.0
        self.u_raw = 0.0

    def hold(self, v_target: float, v_hat: float) -> None:
        """Track the error without acting (robot resting): integral held at its start."""
        self.e0_prev = v_target - v_hat

    def step(self, v_target: float, v_hat: float, gain: float = 1.0) -> float:
        """Return the target pitch (rad) for the target and estimated speeds (m/s).

        ``gain`` (the adaptive regulator's ``k_v``, eq. 26) scales the whole law.
        """
        e0 = v_target - v_hat
        e1 = self.e1 + e0 * self.dt
        em = self.e1_max
        if e1 > em:
            e1 = em
        elif e1 < -em:
            e1 = -em
        self.e1 = e1
        e2 = e0 - self.e0_prev
        self.e0_prev = e0
        ui = self.k1 * e1 * math.cosh(self.w1 * e1)
        self.u_i = gain * ui
        # cosh arguments capped: the law saturates long before, and cosh(>710) overflows
        a0 = self.w0 * e0
        a2 = self.w2 * e2
        a0 = _CAP if a0 > _CAP else (-_CAP if a0 < -_CAP else a0)
        a2 = _CAP if a2 > _CAP else (-_CAP if a2 < -_CAP else a2)
        u = gain * (self.k0 * e0 * math.cosh(a0) + ui + self.k2 * e2 * math.cosh(a2))
        self.u_raw = u
        om = self.out_max
        self.u = om if u > om else (-om if u < -om else u)
        return self.u


class VelocityEstimatorArray:
    """The array form of :class:`VelocityEstimator`, bit for bit: N runs' speed estimates.

    Parameters
    ----------
    r : ndarray, shape (n,)
        Wheel radius of each run, m.
    enc_cpr : int
        Encoder counts per revolution (structural: equal over the block).
    dt : float
        Sampling period, s (shared).
    window : int
        Sliding-window length, samples (shared).

    Attributes
    ----------
    v, v_left, v_right, x : ndarray, shape (n,)
        As the scalar's, per run (m/s, m/s, m/s, m).
    win : SlidingWindowArray
        The speed window.
    """

    _STATE = ("_prev_l", "_prev_r", "v", "v_left", "v_right", "x", "_theta0", "_enc0",
              "_started")

    def __init__(self, r: np.ndarray, enc_cpr: int = 4096, dt: float = 0.005,
                 window: int = 10) -> None:
        self.r = np.array(r, dtype=np.float64, ndmin=1)
        self.n = self.r.shape[0]
        self.enc_cpr, self.dt = int(enc_cpr), float(dt)
        self.win = SlidingWindowArray(window, self.n)
        self._k = 2.0 * math.pi / self.enc_cpr / self.dt  # as the scalar's, a Python float
        self._kx = math.pi / self.enc_cpr
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the history of all runs (or of those where ``mask`` is True)."""
        self.win.reset(mask)
        zi = np.zeros(self.n, dtype=np.int64)
        zf = np.zeros(self.n)
        fresh = {"_prev_l": zi, "_prev_r": zi, "v": zf, "v_left": zf, "v_right": zf,
                 "x": zf, "_theta0": zf, "_enc0": zi,
                 "_started": np.zeros(self.n, dtype=bool)}
        for name, value in fresh.items():
            setattr(self, name, value.copy() if mask is None
                    else keep(mask, value, getattr(self, name)))
        self._all_started = False  # every run started: the start branch is skipped

    def update(self, enc_left: np.ndarray, enc_right: np.ndarray, omega: np.ndarray,
               theta: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Wheel ground speed ``r (φ̇_rel + ω)`` window-averaged, per run (m/s), as
        :meth:`VelocityEstimator.update`; encoder counts int64, differences in int64."""
        if self._all_started:
            prev_l, prev_r, theta0, enc0 = self._prev_l, self._prev_r, self._theta0, self._enc0
        else:
            st = self._started
            prev_l = np.where(st, self._prev_l, enc_left)
            prev_r = np.where(st, self._prev_r, enc_right)
            theta0 = np.where(st, self._theta0, theta)
            enc0 = np.where(st, self._enc0, enc_left + enc_right)
        k = self._k
        rr = self.r
        with np.errstate(all="ignore"):
            wl = (enc_left - prev_l) * k + omega
            wr = (enc_right - prev_r) * k + omega
            v_left = rr * wl
            v_right = rr * wr
            v = self.win.push(0.5 * (v_left + v_right), mask)
            # wheel absolute angle = relative angle + pitch
            x = rr * ((enc_left + enc_right - enc0) * self._kx + theta - theta0)
        new = {"_prev_l": enc_left, "_prev_r": enc_right, "v": v, "v_left": v_left,
               "v_right": v_right, "x": x, "_theta0": theta0, "_enc0": enc0,
               "_started": np.ones(self.n, dtype=bool)}
        if self._all_started:
            for name in ("_theta0", "_enc0", "_started"):
                del new[name]
        update_state(self, new, mask)
        if not self._all_started:
            self._all_started = bool(self._started.all())
        return self.v


class SpeedLoopArray:
    """The array form of :class:`SpeedLoop`, bit for bit: the cosh speed law (eqs. 24–25,
    odd form) of N runs, each with its own gains.

    Parameters are those of :class:`SpeedLoop` as (n,) arrays (``integral_limit`` None:
    ``out_max / 3`` per run), ``dt`` a shared float. Attributes ``e1, e0_prev, u_i, u,
    u_raw`` (n,) as the scalar's; ``e1_max`` (n,) is computed per run by the scalar's
    bisection at construction.
    """

    _STATE = ("e1", "e0_prev", "u_i", "u", "u_raw")

    def __init__(self, k0, k1, k2, w0, w1, w2, out_max, integral_limit=None,
                 dt: float = 0.005) -> None:
        if integral_limit is None:
            integral_limit = np.asarray(out_max, dtype=np.float64) / 3.0
        arrays = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (
            k0, k1, k2, w0, w1, w2, out_max, integral_limit)))
        (self.k0, self.k1, self.k2, self.w0, self.w1, self.w2, self.out_max,
         self.integral_limit) = (np.array(a, ndmin=1) for a in arrays)
        self.dt = float(dt)
        self.n = self.k0.shape[0]
        # per run with the scalar's function (construction only, not the step), once
        # per distinct (k1, w1, limit): the bisection costs ~0.1 ms
        # (keyed by repr: -0.0 and 0.0 are different inputs)
        solved: dict[str, float] = {}
        e1_max = []
        for k, w, lim in zip(self.k1.tolist(), self.w1.tolist(), self.integral_limit.tolist(),
                             strict=True):
            key = repr((k, w, lim))
            if key not in solved:
                solved[key] = _cosh_term_limit(abs(k), w, lim)
            e1_max.append(solved[key])
        self.e1_max = np.array(e1_max)
        self._e1_lim, self._out_lim = Limit(self.e1_max), Limit(self.out_max)
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Zero the integral and the difference memory of all runs (or of the masked)."""
        for name in self._STATE:
            setattr(self, name, np.zeros(self.n) if mask is None
                    else keep(mask, 0.0, getattr(self, name)))

    def hold(self, v_target: np.ndarray, v_hat: np.ndarray,
             mask: np.ndarray | None = None) -> None:
        """Track the error without acting (robot resting), as :meth:`SpeedLoop.hold`."""
        self.e0_prev = keep(mask, v_target - v_hat, self.e0_prev)

    def step(self, v_target: np.ndarray, v_hat: np.ndarray, gain: np.ndarray | float = 1.0,
             mask: np.ndarray | None = None) -> np.ndarray:
        """Target pitch (rad) of each run, ``u_v = gain (k0 e0 cosh(w0 e0) + k1 e1
        cosh(w1 e1) + k2 e2 cosh(w2 e2))`` saturated at ``±out_max`` (eq. 24, odd form),
        as :meth:`SpeedLoop.step`; runs where ``mask`` is False keep their state."""
        with np.errstate(all="ignore"):
            e0 = v_target - v_hat
            e1 = saturate(self.e1 + e0 * self.dt, self._e1_lim)
            e2 = e0 - self.e0_prev
            ui = self.k1 * e1 * vmath.cosh(self.w1 * e1)
            # cosh arguments capped: the law saturates long before, and cosh(>710) overflows
            a0 = saturate(self.w0 * e0, _CAP)
            a2 = saturate(self.w2 * e2, _CAP)
            u = gain * (self.k0 * e0 * vmath.cosh(a0) + ui + self.k2 * e2 * vmath.cosh(a2))
            new = {"e1": e1, "e0_prev": e0, "u_i": gain * ui, "u_raw": u,
                   "u": saturate(u, self._out_lim)}
        update_state(self, new, mask)
        return self.u
