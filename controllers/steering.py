"""Yaw estimation (gyro + compass) and the steering loop (paper section IV-B, eq. 28).

Yaw: the gyro's yaw rate is integrated and pulled towards the compass heading by a
second-order complementary filter (a steady-state Kalman filter of the model
``δ' = gyro_z - b_z``, ``b_z' = 0`` with the compass as yaw measurement): ::

    ŷ ← ŷ + Δt (gyro_z - b̂_z) + k_c ε,    b̂_z ← b̂_z - k_b ε,    ε = wrap(heading - ŷ)

The compass is disturbed by the motor current, so its weight is small (its corner
frequency ``k_c / Δt`` well below the steering loop's bandwidth): it only removes the
slow gyro drift.

Steering law (differential current, A, added to the right wheel and subtracted from the
left, so positive turns left)::

    u_s = k_δ wrap(δ_hold - ŷ) + k_r (ω_T - (gyro_z - b̂_z))

with the heading gain scheduled as eq. 28: ``k_δ = k0`` while ``|v_T| + |ω_T| = 0``
and 0 otherwise. While a remote command is active the held heading follows the
estimate, so the robot keeps the heading it has when the command returns to zero.
"""

from __future__ import annotations

import math

import numpy as np

from scorpio.controllers.window import Limit, keep, saturate, update_state

_TWO_PI = 2.0 * math.pi


def wrap(a: float) -> float:
    """Wrap an angle to (-π, π], rad."""
    return a - _TWO_PI * math.floor((a + math.pi) / _TWO_PI)


def heading_gain(k0: float, v_target: float, yaw_rate_target: float) -> float:
    """Paper eq. 28: ``k0`` when ``|v_T| + |ω_T| = 0``, else 0."""
    return k0 if abs(v_target) + abs(yaw_rate_target) == 0.0 else 0.0


class YawEstimator:
    """Gyro + compass complementary filter.

    Parameters
    ----------
    dt : float
        Sampling period, s.
    k_compass : float
        Compass correction gain per step (0..1); corner ≈ k_compass / dt rad/s.
    k_bias : float
        Gyro-bias correction gain per step, rad/s per rad of compass error.

    Attributes
    ----------
    yaw : float
        Yaw estimate, rad (unwrapped: it follows the gyro through full turns).
    bias : float
        Estimated yaw-gyro bias, rad/s.
    rate : float
        Bias-corrected yaw rate, rad/s.
    """

    __slots__ = ("dt", "k_compass", "k_bias", "yaw", "bias", "rate", "_started")

    def __init__(self, dt: float = 0.005, k_compass: float = 0.002,
                 k_bias: float = 2e-4) -> None:
        self.dt, self.k_compass, self.k_bias = float(dt), float(k_compass), float(k_bias)
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next update starts from the compass heading."""
        self.yaw = self.bias = self.rate = 0.0
        self._started = False

    def update(self, gyro_z: float, heading: float) -> float:
        """Return the yaw estimate (rad) for the yaw gyro (rad/s) and compass (rad)."""
        if not self._started:
            self.yaw = heading
            self._started = True
        rate = gyro_z - self.bias
        y = self.yaw + self.dt * rate
        eps = wrap(heading - y)
        self.yaw = y + self.k_compass * eps
        self.bias -= self.k_bias * eps
        self.rate = rate
        return self.yaw


class SteeringLoop:
    """Heading hold (eq. 28 schedule) plus yaw-rate feedback; outputs a differential current.

    Parameters
    ----------
    k0 : float
        Heading gain while no remote command is active, A/rad.
    k_rate : float
        Yaw-rate gain, A per rad/s.
    out_max : float
        Saturation of the differential current, A.

    Attributes
    ----------
    yaw_hold : float
        The heading held while the command is zero, rad.
    k_delta : float
        The heading gain used at the last step (k0 or 0), A/rad.
    u : float
        Last output, A.
    """

    __slots__ = ("k0", "k_rate", "out_max", "yaw_hold", "k_delta", "u")

    def __init__(self, k0: float, k_rate: float, out_max: float = 10.0) -> None:
        self.k0, self.k_rate, self.out_max = float(k0), float(k_rate), float(out_max)
        self.reset()

    def reset(self, yaw: float = 0.0) -> None:
        """Hold heading ``yaw`` (rad) and zero the output."""
        self.yaw_hold = float(yaw)
        self.k_delta = 0.0
        self.u = 0.0

    def step(self, yaw_hat: float, yaw_rate_hat: float, v_target: float,
             yaw_rate_target: float, gain: float = 1.0) -> float:
        """Return the differential current (A, positive turns left).

        ``gain`` scales the heading gain (adaptation of the steering loop, if any).
        """
        kd = heading_gain(self.k0, v_target, yaw_rate_target) * gain
        if kd == 0.0:
            # command active: hold the heading the robot has when it stops
            self.yaw_hold = yaw_hat
        self.k_delta = kd
        u = kd * wrap(self.yaw_hold - yaw_hat) + self.k_rate * (yaw_rate_target - yaw_rate_hat)
        om = self.out_max
        self.u = om if u > om else (-om if u < -om else u)
        return self.u


def wrap_array(a: np.ndarray) -> np.ndarray:
    """:func:`wrap` per element, bit for bit (the same operations; ``floor`` is exact)."""
    return a - _TWO_PI * np.floor((a + math.pi) / _TWO_PI)


def heading_gain_array(k0: np.ndarray, v_target: np.ndarray,
                       yaw_rate_target: np.ndarray) -> np.ndarray:
    """Paper eq. 28 per run: ``k0`` where ``|v_T| + |ω_T| = 0``, else 0 (:func:`heading_gain`)."""
    return np.where(np.abs(v_target) + np.abs(yaw_rate_target) == 0.0, k0, 0.0)


class YawEstimatorArray:
    """The array form of :class:`YawEstimator`, bit for bit: N runs' gyro + compass filters.

    Parameters: ``dt`` (s, shared), ``k_compass`` and ``k_bias`` (n,) arrays. Attributes
    ``yaw``, ``bias``, ``rate`` (n,) as the scalar's.
    """

    _STATE = ("yaw", "bias", "rate", "_started")

    def __init__(self, dt: float, k_compass: np.ndarray, k_bias: np.ndarray) -> None:
        kc, kb = np.broadcast_arrays(np.asarray(k_compass, dtype=np.float64),
                                     np.asarray(k_bias, dtype=np.float64))
        self.k_compass, self.k_bias = np.array(kc, ndmin=1), np.array(kb, ndmin=1)
        self.dt = float(dt)
        self.n = self.k_compass.shape[0]
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the state of all runs (or of the masked ones)."""
        for name in self._STATE:
            fresh = np.zeros(self.n, dtype=bool if name == "_started" else np.float64)
            setattr(self, name, fresh if mask is None else keep(mask, fresh, getattr(self, name)))
        self._all_started = False

    def update(self, gyro_z: np.ndarray, heading: np.ndarray,
               mask: np.ndarray | None = None) -> np.ndarray:
        """``ŷ ← ŷ + Δt (gyro_z - b̂) + k_c ε``, ``b̂ ← b̂ - k_b ε``, ``ε = wrap(heading - ŷ)``
        per run (:meth:`YawEstimator.update`); return the yaw estimates, rad."""
        with np.errstate(all="ignore"):
            yaw0 = self.yaw if self._all_started else np.where(self._started, self.yaw, heading)
            rate = gyro_z - self.bias
            y = yaw0 + self.dt * rate
            eps = wrap_array(heading - y)
            new = {"yaw": y + self.k_compass * eps, "bias": self.bias - self.k_bias * eps,
                   "rate": rate}
        if not self._all_started:
            new["_started"] = np.ones(self.n, dtype=bool)
        update_state(self, new, mask)
        if not self._all_started:
            self._all_started = bool(self._started.all())
        return self.yaw


class SteeringLoopArray:
    """The array form of :class:`SteeringLoop`, bit for bit: heading hold (eq. 28
    schedule) plus yaw-rate feedback of N runs, each with its own gains.

    Parameters ``k0``, ``k_rate``, ``out_max``: (n,) arrays. Attributes ``yaw_hold``,
    ``k_delta``, ``u`` (n,) as the scalar's.
    """

    _STATE = ("yaw_hold", "k_delta", "u")

    def __init__(self, k0: np.ndarray, k_rate: np.ndarray, out_max: np.ndarray) -> None:
        arrays = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64)
                                       for v in (k0, k_rate, out_max)))
        self.k0, self.k_rate, self.out_max = (np.array(a, ndmin=1) for a in arrays)
        self.n = self.k0.shape[0]
        self._out_lim = Limit(self.out_max)
        self.reset(np.zeros(self.n))

    def reset(self, yaw: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Hold heading ``yaw`` (rad, per run) and zero the output, for all runs or the
        masked ones."""
        yaw = np.broadcast_to(np.asarray(yaw, dtype=np.float64), (self.n,))
        fresh = {"yaw_hold": yaw.copy(), "k_delta": np.zeros(self.n), "u": np.zeros(self.n)}
        for name, value in fresh.items():
            setattr(self, name, value if mask is None else keep(mask, value, getattr(self, name)))

    def step(self, yaw_hat: np.ndarray, yaw_rate_hat: np.ndarray, v_target: np.ndarray,
             yaw_rate_target: np.ndarray, mask: np.ndarray | None = None, *,
             gain: np.ndarray | float = 1.0) -> np.ndarray:
        """Differential current (A, positive turns left) of each run, ``u_s = k_δ
        wrap(δ_hold - ŷ) + k_r (ω_T - ω̂)`` saturated (:meth:`SteeringLoop.step`; its
        ``gain`` scales the heading gain, keyword-only here)."""
        with np.errstate(all="ignore"):
            kd = heading_gain_array(self.k0, v_target, yaw_rate_target) * gain
            # command active: hold the heading the robot has when it stops
            hold = np.where(kd == 0.0, yaw_hat, self.yaw_hold)
            u = kd * wrap_array(hold - yaw_hat) + self.k_rate * (yaw_rate_target - yaw_rate_hat)
            new = {"yaw_hold": hold, "k_delta": kd, "u": saturate(u, self._out_lim)}
        update_state(self, new, mask)
        return self.u
