"""LQR and LQI baselines on the linearization of docs/model.md §1 (``fmu/linear.py``).

The pitch subsystem ``s = [x, v, θ, ω]`` with the common-mode current ``u`` (the same
current on both wheels, A) and the yaw subsystem ``[δ, δ']`` with the differential
current ``u_d`` (``i_R = u + u_d``, ``i_L = u - u_d``) are discretised with a zero-order
hold at the controller period and each given a discrete LQR gain
(``scipy.linalg.solve_discrete_are``; the tests compare with ``control.dlqr``).

Measurements come from the same front end as the other controllers (Kalman pitch and
rate, sliding-window speed, encoder distance, gyro + compass yaw). The position
reference is where the robot is released and moves with the commanded speed; the
heading reference is held while the yaw-rate command is zero.

The LQI (:class:`LQI`, controller ``lqi``) is the same controller with integral action:
the integral ``ξ`` of the (clamped) position error is a fifth state of the pitch
subsystem, ``ξ[k+1] = ξ[k] + dt (x[k] − x_ref[k])``, and the gain of the augmented model
comes from the same discrete Riccati equation (:func:`lqi_gains`). A constant unknown
balance offset (a payload off the axle) then leaves neither a position nor a speed error
at rest: the integral supplies the current the pitch feedback gives at the offset pitch.
Its anti-windup is a clamp of ``ξ`` at the value whose current equals the pitch feedback
at ``lqr.i_theta_max`` (docs/controllers.md, "LQI").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from scorpio.controllers.array import CommandArray, MeasurementArray, per_run
from scorpio.controllers.base import Actuation, Command, Measurement
from scorpio.controllers.frontend import SensorFedArray, SensorFedController
from scorpio.controllers.steering import wrap, wrap_array
from scorpio.controllers.window import Limit, saturate
from scorpio.errors import ConfigError
from scorpio.fmu.linear import linearize

LQR_TELEMETRY = (
    "theta_hat", "omega_hat", "bias_hat", "v_hat", "yaw_hat", "theta_target", "theta_o",
    "u_att", "u_speed", "u_steer", "x_hat", "x_ref",
)
#: The LQI's telemetry: the LQR's, then the integral state ξ (m·s) and its current (A).
LQI_TELEMETRY = (*LQR_TELEMETRY, "x_int", "u_int")


def design_model(params: Mapping[str, float] | None = None) -> tuple[np.ndarray, ...]:
    """Continuous models of the two subsystems.

    Returns
    -------
    A4, B4 : ndarray
        Pitch subsystem ``[x, v, θ, ω]`` with the common-mode current (4×4, 4×1).
    A2, B2 : ndarray
        Yaw subsystem ``[δ, δ']`` with the differential current (2×2, 2×1).
    """
    A, B = linearize(params)
    A4 = A[:4, :4]
    B4 = (B[:4, 0] + B[:4, 1]).reshape(4, 1)
    A2 = A[4:, 4:]
    B2 = (B[4:, 1] - B[4:, 0]).reshape(2, 1)
    return A4, B4, A2, B2


def c2d_zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation via the block matrix exponential."""
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = A
    blk[:n, n:] = B
    E = expm(blk * dt)
    return E[:n, :n], E[:n, n:]


def dlqr_gain(Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Discrete LQR gain ``K = (R + Bᵀ P B)⁻¹ Bᵀ P A`` from the discrete Riccati equation."""
    P = solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


def augmented_model(Ad: np.ndarray, Bd: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """The discrete pitch model with the position error's integral as first state.

    ``z = [ξ, x, v, θ, ω]`` with ``ξ[k+1] = ξ[k] + dt x[k]`` (forward-Euler integral of
    the position error, m·s; the controller adds the same ``dt · e_x`` each tick):
    ``A_a = [[1, dt C], [0, A_d]]``, ``B_a = [0; B_d]``, ``C = [1, 0, 0, 0]``.
    """
    n = Ad.shape[0]
    Aa = np.zeros((n + 1, n + 1))
    Aa[0, 0] = 1.0
    Aa[0, 1] = dt
    Aa[1:, 1:] = Ad
    Ba = np.vstack([np.zeros((1, Bd.shape[1])), Bd])
    return Aa, Ba


def _gains(lq: Mapping[str, float], dt: float, plant: Mapping[str, float] | None,
           integral: bool) -> tuple[np.ndarray, np.ndarray]:
    """The pitch gain (of ``[x, v, θ, ω]``, or of ``[ξ, x, v, θ, ω]`` with ``integral``)
    and the yaw gain, each from the discrete Riccati equation; ConfigError if none."""
    A4, B4, A2, B2 = design_model(plant)
    Ad4, Bd4 = c2d_zoh(A4, B4, dt)
    Ad2, Bd2 = c2d_zoh(A2, B2, dt)
    q4 = [lq["q_x"], lq["q_v"], lq["q_theta"], lq["q_omega"]]
    keys = ["q_x", "q_v", "q_theta", "q_omega", "r_u", "q_yaw", "q_yaw_rate", "r_diff"]
    if integral:
        Ad4, Bd4 = augmented_model(Ad4, Bd4, dt)
        q4 = [lq["q_i"], *q4]
        keys = ["q_i", *keys]
    Q4 = np.diag(q4)
    Q2 = np.diag([lq["q_yaw"], lq["q_yaw_rate"]])
    try:
        with np.errstate(invalid="ignore", over="ignore"):  # a failure is raised below
            K4 = dlqr_gain(Ad4, Bd4, Q4, np.array([[lq["r_u"]]]))
            K2 = dlqr_gain(Ad2, Bd2, Q2, np.array([[lq["r_diff"]]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        # weights valid one by one (>= 0) can still leave the Riccati equation without a
        # finite stabilising solution (e.g. q_x = 1e300): a setting error, not a crash
        weights = ", ".join(f"lqr.{k}={lq[k]:g}" for k in keys)
        raise ConfigError(f"key 'lqr': no finite LQR solution for these weights ({weights}): "
                          f"{exc}") from None
    if not (np.isfinite(K4).all() and np.isfinite(K2).all()):
        raise ConfigError("key 'lqr': the LQR gains are not finite for these weights")
    return K4, K2


def lqr_gains(lq: Mapping[str, float], dt: float,
              plant: Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gains of both subsystems for the ``[lqr]`` table ``lq`` at period ``dt``.

    Returns ``(K4, K2)``, shapes (1, 4) and (1, 2); ``u = -K (s - s_ref)``.
    """
    return _gains(lq, dt, plant, integral=False)


def lqi_gains(lq: Mapping[str, float], dt: float,
              plant: Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gains of the LQI: the augmented pitch model of :func:`augmented_model` with
    ``Q = diag(q_i, q_x, q_v, q_θ, q_ω)``, ``R = r_u``, and the LQR's yaw gain.

    Returns ``(K5, K2)``, shapes (1, 5) and (1, 2); ``u = -K5 [ξ, s - s_ref]``.
    """
    return _gains(lq, dt, plant, integral=True)


def integral_limit(k_i: float, k_theta: float, theta_max: float) -> float:
    """The anti-windup bound of ``ξ``, m·s: the integral whose current ``|k_i ξ|`` equals
    the pitch feedback's ``|k_θ| θ_max`` (inf if ``k_i`` is 0)."""
    return abs(k_theta) * theta_max / abs(k_i) if k_i != 0.0 else float("inf")


class LQR(SensorFedController):
    """Discrete LQR state feedback on the estimated state.

    Parameters
    ----------
    params : mapping
        Validated parameters (``data/controllers/lqr.toml``).
    """

    name = "lqr"
    telemetry_names = LQR_TELEMETRY
    #: With the position error's integral as a fifth state (:class:`LQI`).
    integral = False

    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(params)
        lq = params["lqr"]
        K4, K2 = (lqi_gains if self.integral else lqr_gains)(lq, self.dt)
        self.K4 = K4
        self.K2 = K2
        gains = [float(k) for k in K4[0]]
        self.ki = gains.pop(0) if self.integral else 0.0
        self.kx, self.kv, self.kth, self.kom = gains
        self.ky, self.kyr = (float(k) for k in K2[0])
        self.x_err_max = lq["x_err_max"]
        self.steer_max = lq["steer_max"]
        self.xi_max = (integral_limit(self.ki, self.kth, lq["i_theta_max"]) if self.integral
                       else 0.0)
        self.reset()

    def reset(self) -> None:
        """Estimators, references and the integral back to their initial state."""
        self.fe.reset()
        self.x_ref = 0.0
        self.yaw_ref = 0.0
        self.xi = 0.0
        self._tel: tuple[float, ...] = (0.0,) * len(self.telemetry_names)

    def step(self, meas: Measurement, cmd: Command) -> Actuation:
        """One controller period."""
        fe = self.fe
        fe.update(meas)
        kf, vel, yaw = fe.kf, fe.vel, fe.yaw
        th, om, v, x = kf.theta, kf.omega, vel.v, vel.x
        vt, wt = cmd.v_target, cmd.yaw_rate_target
        if not cmd.balance:
            self.x_ref = x
            self.yaw_ref = yaw.yaw
            self.xi = 0.0  # the integral is held at its initial value while resting
            self._tel = (th, om, kf.bias, v, yaw.yaw, 0.0, 0.0, 0.0, 0.0, 0.0, x, x)
            if self.integral:
                self._tel += (0.0, 0.0)
            return Actuation(0.0, 0.0)
        self.x_ref += vt * self.dt
        ex = x - self.x_ref
        xm = self.x_err_max
        if ex > xm:
            ex = xm
            self.x_ref = x - xm  # don't store an error the loop is not allowed to act on
        elif ex < -xm:
            ex = -xm
            self.x_ref = x + xm
        if self.integral:
            xi = self.xi
            u_int = -(self.ki * xi)
            u_speed = -(self.ki * xi + self.kx * ex + self.kv * (v - vt))
            # ξ[k+1] = ξ[k] + dt e_x (augmented_model), clamped: the anti-windup
            xi = xi + ex * self.dt
            xim = self.xi_max
            self.xi = xim if xi > xim else (-xim if xi < -xim else xi)
        else:
            u_speed = -(self.kx * ex + self.kv * (v - vt))
        u = u_speed - (self.kth * th + self.kom * om)
        if wt != 0.0:
            self.yaw_ref = yaw.yaw
        us = -(self.ky * wrap(yaw.yaw - self.yaw_ref) + self.kyr * (yaw.rate - wt))
        sm = self.steer_max
        us = sm if us > sm else (-sm if us < -sm else us)
        lim = self.i_max
        il, ir = u - us, u + us
        il = lim if il > lim else (-lim if il < -lim else il)
        ir = lim if ir > lim else (-lim if ir < -lim else ir)
        self._tel = (th, om, kf.bias, v, yaw.yaw, 0.0, 0.0, u, u_speed, us, x, self.x_ref)
        if self.integral:
            self._tel += (self.xi, u_int)
        return Actuation(il, ir)

    def telemetry(self) -> tuple[float, ...]:
        """Values in the order of :attr:`telemetry_names`."""
        return self._tel


class LQRArray(SensorFedArray):
    """The array form of :class:`LQR`, bit for bit: discrete LQR state feedback of N
    runs, each with its own weights (and so gains: computed per run at construction by
    :func:`lqr_gains`, as the scalar does).

    Runs resting on their tracks (``cmd.balance`` False) move their references with the
    estimates and output zero current, as the scalar does.
    """

    name = "lqr"
    telemetry_names = LQR_TELEMETRY
    integral = False

    def __init__(self, params: Sequence[Mapping[str, Any]]) -> None:
        super().__init__(params)
        # one Riccati solution per distinct [lqr] table (~4 ms each): the runs of a block
        # often share their weights (seeds, plant variants); same inputs, same bits
        solve = lqi_gains if self.integral else lqr_gains
        solved: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        gains = []
        for p in self.params:
            key = tuple(sorted((k, repr(v)) for k, v in p["lqr"].items()))  # -0.0 != 0.0
            if key not in solved:
                solved[key] = solve(p["lqr"], self.dt)
            gains.append(solved[key])
        k4 = np.array([[float(k) for k in K4[0]] for K4, _ in gains])
        k2 = np.array([[float(k) for k in K2[0]] for _, K2 in gains])
        if self.integral:
            self.ki, k4 = k4[:, 0].copy(), k4[:, 1:]
            # the scalar's integral_limit, run by run (the same float operations)
            self.xi_max = np.array([
                integral_limit(float(ki), float(kth), float(p["lqr"]["i_theta_max"]))
                for ki, kth, p in zip(self.ki, k4[:, 2], self.params, strict=True)])
            self._xi_lim = Limit(self.xi_max)
        self.kx, self.kv, self.kth, self.kom = (k4[:, j].copy() for j in range(4))
        self.ky, self.kyr = (k2[:, j].copy() for j in range(2))
        self.x_err_max = per_run(self.params, "lqr", "x_err_max")
        self.steer_max = per_run(self.params, "lqr", "steer_max")
        self._x_lim, self._steer_lim = Limit(self.x_err_max), Limit(self.steer_max)
        self._tel = np.zeros((len(self.telemetry_names), self.n))
        self.reset()

    def reset(self) -> None:
        """Estimators, references and integrals of every run back to their initial state."""
        self.fe.reset()
        self.x_ref = np.zeros(self.n)
        self.yaw_ref = np.zeros(self.n)
        self.xi = np.zeros(self.n)
        self._tel[:] = 0.0

    def step(self, meas: MeasurementArray, cmd: CommandArray) -> tuple[np.ndarray, np.ndarray]:
        """One controller period of every run (:meth:`LQR.step`): ``u = -K (s - s_ref)``
        for the pitch and yaw subsystems, the position error clamped at ``x_err_max``."""
        fe = self.fe
        fe.update(meas)
        kf, vel, yaw = fe.kf, fe.vel, fe.yaw
        th, om, v, x = kf.theta, kf.omega, vel.v, vel.x
        vt, wt = cmd.v_target, cmd.yaw_rate_target
        bal = cmd.balance
        all_bal = bool(bal.all())
        with np.errstate(all="ignore"):
            x_ref = self.x_ref + vt * self.dt
            ex = x - x_ref
            xm = self.x_err_max
            hi = ex > xm
            lo = ~hi & (ex < -xm)
            ex = saturate(ex, self._x_lim)
            # don't store an error the loop is not allowed to act on
            x_ref = np.where(hi, x - xm, np.where(lo, x + xm, x_ref))
            if self.integral:
                u_int = -(self.ki * self.xi)
                u_speed = -(self.ki * self.xi + self.kx * ex + self.kv * (v - vt))
                xi = saturate(self.xi + ex * self.dt, self._xi_lim)  # the anti-windup
            else:
                u_speed = -(self.kx * ex + self.kv * (v - vt))
            u = u_speed - (self.kth * th + self.kom * om)
            yaw_ref = np.where(wt != 0.0, yaw.yaw, self.yaw_ref)
            us = -(self.ky * wrap_array(yaw.yaw - yaw_ref) + self.kyr * (yaw.rate - wt))
            us = saturate(us, self._steer_lim)
            il = saturate(u - us, self._i_lim)
            ir = saturate(u + us, self._i_lim)
        tel = self._tel
        for j, value in enumerate((th, om, kf.bias, v, yaw.yaw)):
            tel[j] = value
        if all_bal:
            self.x_ref, self.yaw_ref = x_ref, yaw_ref
            tel[7], tel[8], tel[9] = u, u_speed, us
            if self.integral:
                self.xi = xi
                tel[12], tel[13] = xi, u_int
        else:
            # resting runs: the references follow the estimates, zero current
            self.x_ref = np.where(bal, x_ref, x)
            self.yaw_ref = np.where(bal, yaw_ref, yaw.yaw)
            tel[7], tel[8], tel[9] = (np.where(bal, a, 0.0) for a in (u, u_speed, us))
            il, ir = np.where(bal, il, 0.0), np.where(bal, ir, 0.0)
            if self.integral:
                # resting runs: the integral held at zero
                self.xi = np.where(bal, xi, 0.0)
                tel[12], tel[13] = self.xi, np.where(bal, u_int, 0.0)
        tel[10] = x
        tel[11] = self.x_ref
        return il, ir

    def telemetry(self) -> np.ndarray:
        """Each run's telemetry, shape (n, len(telemetry_names)) (a view: copy to keep)."""
        return self._tel.T


class LQI(LQR):
    """The LQR with integral action (controller ``lqi``, ``data/controllers/lqi.toml``):
    the gain of the augmented model ``[ξ, x, v, θ, ω]`` (:func:`lqi_gains`) on the same
    estimates, ``u = -(k_ξ ξ + K (s - s_ref))``, with ``ξ`` the integral of the clamped
    position error (m·s), clamped at ``±ξ_max`` (:func:`integral_limit`: the integral's
    current at most the pitch feedback's at ``lqr.i_theta_max``). Offset-free: with a
    constant unknown balance offset it ends at rest at its position reference.
    Telemetry: the LQR's, then ``x_int`` (ξ after this tick, m·s) and ``u_int`` (the
    integral's current this tick, A).
    """

    name = "lqi"
    telemetry_names = LQI_TELEMETRY
    integral = True


class LQIArray(LQRArray):
    """The array form of :class:`LQI`, bit for bit (:class:`LQRArray` with the integral)."""

    name = "lqi"
    telemetry_names = LQI_TELEMETRY
    integral = True
