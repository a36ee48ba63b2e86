"""The measurement front end shared by all controllers (paper Fig. 3, left side).

Kalman attitude filter (eqs. 13–19), sliding-window velocity estimate and gyro + compass
yaw estimate, built from the ``[robot]``, ``[kalman]``, ``[velocity]`` and (optionally)
``[yaw]`` tables of a parameter file. Every controller runs the same front end, so the
baselines differ from the ANC only in their control laws.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from scorpio.controllers import vmath
from scorpio.controllers.array import ControllerArray, MeasurementArray, per_run, shared
from scorpio.controllers.base import Controller, Measurement
from scorpio.controllers.kalman import AttitudeKalman, AttitudeKalmanArray
from scorpio.controllers.speed import VelocityEstimator, VelocityEstimatorArray
from scorpio.controllers.steering import YawEstimator, YawEstimatorArray
from scorpio.controllers.window import Limit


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


class FrontEndArray:
    """The array form of :class:`FrontEnd`, bit for bit: the front ends of N runs.

    Parameters
    ----------
    params : sequence of mapping
        One validated parameter set per run, with one :func:`~scorpio.controllers.array.
        block_key` (``dt``, ``enc_cpr``, the velocity window and ``acc_comp`` shared;
        the float parameters per run).

    Attributes
    ----------
    kf : AttitudeKalmanArray
    vel : VelocityEstimatorArray
    yaw : YawEstimatorArray
    theta_acc, a_base : ndarray, shape (n,)
        Accelerometer pitch (rad) and base acceleration estimate (m/s²) of the last tick.
    """

    def __init__(self, params: Sequence[Mapping[str, Any]]) -> None:
        # Each run's scalar front end turns its parameters into its blocks' values (the
        # defaults of an absent [yaw] table, the float conversions): the array blocks
        # take exactly those values, so there is one place where parameters are read.
        fes = [FrontEnd(p) for p in params]
        self.n = len(fes)
        self.dt = float(shared(params, "robot", "dt"))
        self.acc_comp = bool(shared(params, "kalman", "acc_comp"))
        self._n = int(shared(params, "velocity", "window"))

        def col(get: Any) -> np.ndarray:
            return np.array([float(get(fe)) for fe in fes])

        self.kf = AttitudeKalmanArray(
            self.dt, col(lambda f: f.kf.q0), col(lambda f: f.kf.q1), col(lambda f: f.kf.q2),
            col(lambda f: f.kf.r0), col(lambda f: f.kf.r1), col(lambda f: f.kf.p0_diag[0]),
            col(lambda f: f.kf.p0_diag[1]), col(lambda f: f.kf.p0_diag[2]),
            col(lambda f: f.kf.gate))
        self.vel = VelocityEstimatorArray(col(lambda f: f.vel.r), int(shared(
            params, "robot", "enc_cpr")), self.dt, self._n)
        self.yaw = YawEstimatorArray(self.dt, col(lambda f: f.yaw.k_compass),
                                     col(lambda f: f.yaw.k_bias))
        self._a_div = self._n * self.dt  # as the scalar's (int * float, a Python float)
        self.reset()

    def reset(self) -> None:
        """Reset all three estimators of every run."""
        self.kf.reset()
        self.vel.reset()
        self.yaw.reset()
        self._vbuf = np.zeros((self._n, self.n))
        self._vi = 0
        self.a_base = np.zeros(self.n)
        self.theta_acc = np.zeros(self.n)
        self._all_full = False  # every run's speed window full (it stays so until reset)

    def update(self, m: MeasurementArray) -> None:
        """Run the three estimators of every run on one measurement (:meth:`FrontEnd.update`)."""
        kf = self.kf
        ax, az = m.acc_x, m.acc_z
        with np.errstate(all="ignore"):
            if self.acc_comp:
                # the base acceleration out of the accelerometer (see FrontEnd.update)
                th = kf.theta
                a = self.a_base
                ax = ax - a * vmath.cos(th)
                az = az - a * vmath.sin(th)
            self.theta_acc = vmath.atan2(-ax, az)
            kf.update(self.theta_acc, m.gyro_y)
            v = self.vel.update(m.enc_left, m.enc_right, kf.omega, kf.theta)
            # every run is updated every tick: one ring position for the block
            i = self._vi
            old = self._vbuf[i].copy()
            self._vbuf[i] = v
            self._vi = 0 if i + 1 == self._n else i + 1
            if not self._all_full:
                self._all_full = bool((self.vel.win.count >= self._n).all())
            a = (v - old) / self._a_div
            self.a_base = a if self._all_full else np.where(self.vel.win.count >= self._n,
                                                            a, self.a_base)
            self.yaw.update(m.gyro_z, m.heading)


class SensorFedArray(ControllerArray):
    """Base of the project's array controllers (the array form of
    :class:`SensorFedController`): parameters, period, per-run current limit and the
    shared :class:`FrontEndArray`."""

    def __init__(self, params: Sequence[Mapping[str, Any]]) -> None:
        self.params = list(params)
        self.n = len(self.params)
        self.dt = float(shared(self.params, "robot", "dt"))
        self.i_max = per_run(self.params, "robot", "i_max")
        self._i_lim = Limit(self.i_max)
        self.fe = FrontEndArray(self.params)
