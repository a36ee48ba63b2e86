"""The measurement front end shared by all controllers (paper Fig. 3, left side).

Kalman attitude filter (eqs. 13–19), sliding-window velocity estimate and gyro + compass
yaw estimate, built from the ``[robot]``, ``[kalman]``, ``[velocity]`` and (optionally)
``[yaw]`` tables of a parameter file. Every controller runs the same front end, so the
baselines differ from the ANC only in their control laws.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from scorpio.controllers.base import Controller, Measurement
from scorpio.controllers.kalman import AttitudeKalman
from scorpio.controllers.speed import VelocityEstimator
from scorpio.controllers.steering import YawEstimator


class FrontEnd:
    """Pitch, pitch rate, gyro bias, speed, travelled distance and yaw from the sensors.

    Parameters
    ----------
    params : mapping
        Validated parameters (``robot``, ``kalman``, ``velocity`` and optional ``yaw``).
    """

    __slots__ = ("kf", "vel", "yaw", "dt", "acc_comp", "_vbuf", "_vi", "_n", "a_base",
                 "theta_acc")

    def __init__(self, params: Mapping[str, Any]) -> None:
        rb = params["robot"]
        self.dt = rb["dt"]
        self.vel = VelocityEstimator(r=rb["r"], enc_cpr=rb["enc_cpr"], dt=rb["dt"],
                                     window=params["velocity"]["window"])
        yp = params.get("yaw", {})
        self.yaw = YawEstimator(dt=rb["dt"], **yp)
        kp = dict(params["kalman"])
        self.acc_comp = kp.pop("acc_comp", False)
        self.kf = AttitudeKalman(dt=rb["dt"], **kp)
        self._n = params["velocity"]["window"]
        self.reset()

    def reset(self) -> None:
        """Reset all three estimators."""
        self.kf.reset()
        self.vel.reset()
        self.yaw.reset()
        self._vbuf = [0.0] * self._n
        self._vi = 0
        self.a_base = 0.0
        self.theta_acc = 0.0

    def update(self, m: Measurement) -> None:
        """Run the three estimators on one measurement."""
        kf = self.kf
        ax, az = m.acc_x, m.acc_z
        if self.acc_comp:
            # The accelerometer also feels the base's acceleration, which it cannot tell
            # from a tilt (an inverted pendulum accelerating at a leans by ~a/g while
            # reading a_x ~ 0). Remove the base acceleration estimated from the filtered
            # encoder speed (difference over one window) before taking atan2.
            th = kf.theta
            a = self.a_base
            ax -= a * math.cos(th)
            az -= a * math.sin(th)
        self.theta_acc = math.atan2(-ax, az)
        kf.update(self.theta_acc, m.gyro_y)
        v = self.vel.update(m.enc_left, m.enc_right, kf.omega, kf.theta)
        i = self._vi
        old = self._vbuf[i]
        self._vbuf[i] = v
        self._vi = 0 if i + 1 == self._n else i + 1
        if self.vel.win.count >= self._n:
            self.a_base = (v - old) / (self._n * self.dt)
        self.yaw.update(m.gyro_z, m.heading)


class SensorFedController(Controller):
    """Base of the project's controllers: parameters, period, current limit and the
    shared :class:`FrontEnd` (Kalman pitch, encoder speed, yaw) built the same way."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.params = params
        rb = params["robot"]
        self.dt = rb["dt"]
        self.i_max = rb["i_max"]
        self.fe = FrontEnd(params)
