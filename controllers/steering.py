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
