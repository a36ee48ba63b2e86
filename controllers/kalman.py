"""Attitude Kalman filter (paper eqs. 13–19, in the consistent form of docs/controllers.md).

State ``x = [θ, ω, b]``: pitch (rad), pitch rate (rad/s) and the pitch gyro's bias
(rad/s). Model (Δt the controller period)::

    θ_k = θ_{k-1} + Δt ω_{k-1},   ω_k = ω_{k-1} + w_ω,   b_k = b_{k-1} + w_b
    z_k = [θ_acc, gyro_y] = [θ_k, ω_k + b_k] + v_k,   θ_acc = atan2(-acc_x, acc_z)

Departures from the printed equations (see docs/controllers.md): eq. 13 puts the bias in
the dynamics (``-Δt b`` in the θ and ω rows) and eq. 14 measures ``ω`` directly, which
leaves ``b`` unobservable; here the bias enters the gyro measurement, where it physically
is. Eq. 17 lacks the inverse of the innovation covariance; the standard gain
``K = P Hᵀ (H P Hᵀ + R)⁻¹`` is used.

The 3×3 algebra is expanded by hand on Python floats: at 5 ms per step a numpy version
of these tiny products costs several times more than the arithmetic itself.
"""

from __future__ import annotations

import math

import numpy as np

from scorpio.controllers import vmath
from scorpio.controllers.window import keep, update_state


class AttitudeKalman:
    """Three-state pitch / pitch-rate / gyro-bias Kalman filter.

    Parameters
    ----------
    dt : float
        Sampling period Δt, s.
    q_theta, q_omega, q_bias : float
        Process noise variances per step of θ (rad²), ω (rad²/s²) and b (rad²/s²).
    r_theta : float
        Variance of the accelerometer pitch ``θ_acc``, rad² (includes the IMU's
        linear-acceleration error during motion, so it is larger than the chip noise).
    r_omega : float
        Variance of the gyro pitch rate, rad²/s².
    p0_theta, p0_omega, p0_bias : float
        Initial covariance diagonal (rad², rad²/s², rad²/s²).
    gate : float
        Robust accelerometer update (0 disables it): when the pitch innovation exceeds
        ``gate`` standard deviations, its variance is inflated so that the innovation
        sits at the gate (a Huber-type update). The accelerometer also measures the
        IMU's own acceleration, which during a push or a hard start corrupts ``θ_acc``
        by tenths of a radian for a fraction of a second; without the gate that error is
        learnt as gyro bias. Not in the paper (docs/controllers.md).

    Attributes
    ----------
    theta, omega, bias : float
        Current estimates (rad, rad/s, rad/s).
    nis : float
        Normalised innovation squared ``yᵀ S⁻¹ y`` of the last update (χ² with 2 degrees
        of freedom when the filter is consistent).
    gated : bool
        The gate acted on the last update: its accelerometer pitch was beyond ``gate``
        standard deviations and was de-weighted (a *rejected* accelerometer update in
        the reanalysis report; bookkeeping only, the estimates do not read it).
    n_gated : int
        Updates the gate acted on since :meth:`reset`.
    """

    __slots__ = ("dt", "q0", "q1", "q2", "r0", "r1", "p0_diag", "theta", "omega", "bias",
                 "p00", "p01", "p02", "p11", "p12", "p22", "nis", "initialised",
                 "innov_theta", "innov_gyro", "gate", "r0_eff", "gated", "n_gated")

    def __init__(self, dt: float = 0.005, q_theta: float = 1e-8, q_omega: float = 4e-4,
                 q_bias: float = 2e-10, r_theta: float = 4e-4, r_omega: float = 4e-6,
                 p0_theta: float = 1e-2, p0_omega: float = 1e-2,
                 p0_bias: float = 1e-4, gate: float = 0.0) -> None:
        self.dt = float(dt)
        self.q0, self.q1, self.q2 = float(q_theta), float(q_omega), float(q_bias)
        self.r0, self.r1 = float(r_theta), float(r_omega)
        self.p0_diag = (float(p0_theta), float(p0_omega), float(p0_bias))
        self.gate = float(gate)
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next :meth:`update` initialises θ from the accelerometer."""
        self.theta = self.omega = self.bias = 0.0
        self.p00, self.p11, self.p22 = self.p0_diag
        self.p01 = self.p02 = self.p12 = 0.0
        self.nis = 0.0
        self.innov_theta = self.innov_gyro = 0.0
        self.r0_eff = self.r0
        self.gated = False
        self.n_gated = 0
        self.initialised = False

    @staticmethod
    def theta_acc(acc_x: float, acc_z: float) -> float:
        """Pitch from the accelerometer, ``atan2(-a_x, a_z)``, rad."""
        return math.atan2(-acc_x, acc_z)

    def update(self, theta_meas: float, gyro: float) -> float:
        """One predict + update step (eqs. 15–19); return the pitch estimate, rad.

        Parameters
        ----------
        theta_meas : float
            Accelerometer pitch ``θ_acc``, rad.
        gyro : float
            Gyro pitch rate, rad/s (bias included).
        """
        if not self.initialised:
            # start from the first measurement: no spurious transient at power-up
            self.theta = theta_meas
            self.omega = gyro - self.bias
            self.initialised = True
        dt = self.dt
        # ---- predict (eqs. 15, 16): A = [[1, dt, 0], [0, 1, 0], [0, 0, 1]]
        th = self.theta + dt * self.omega
        om = self.omega
        b = self.bias
        p01 = self.p01 + dt * self.p11
        p02 = self.p02 + dt * self.p12
        p00 = self.p00 + dt * (self.p01 + p01) + self.q0
        p11 = self.p11 + self.q1
        p12 = self.p12
        p22 = self.p22 + self.q2
        # ---- innovation, H = [[1, 0, 0], [0, 1, 1]]
        y0 = theta_meas - th
        y1 = gyro - (om + b)
        # C = P Hᵀ (3×2)
        c00, c01 = p00, p01 + p02
        c10, c11 = p01, p11 + p12
        c20, c21 = p02, p12 + p22
        # S = H P Hᵀ + R (2×2, symmetric), S⁻¹ by hand
        r0 = self.r0
        gate = self.gate
        gated = False
        if gate > 0.0:
            lim2 = gate * gate * (p00 + r0)
            if y0 * y0 > lim2:
                # inflate R so that y0² = gate² (p00 + r0_eff)
                r0 = y0 * y0 / (gate * gate) - p00
                gated = True
                self.n_gated += 1
        self.r0_eff = r0
        self.gated = gated
        s00 = p00 + r0
        s01 = c01
        s11 = c11 + c21 + self.r1
        inv_det = 1.0 / (s00 * s11 - s01 * s01)
        i00 = s11 * inv_det
        i01 = -s01 * inv_det
        i11 = s00 * inv_det
        # K = C S⁻¹ (eq. 17 with the inverse)
        k00 = c00 * i00 + c01 * i01
        k01 = c00 * i01 + c01 * i11
        k10 = c10 * i00 + c11 * i01
        k11 = c10 * i01 + c11 * i11
        k20 = c20 * i00 + c21 * i01
        k21 = c20 * i01 + c21 * i11
        # state update (eq. 19)
        self.theta = th + k00 * y0 + k01 * y1
        self.omega = om + k10 * y0 + k11 * y1
        self.bias = b + k20 * y0 + k21 * y1
        # covariance update (eq. 18) as P - K Cᵀ, which is symmetric term by term
        self.p00 = p00 - (k00 * c00 + k01 * c01)
        self.p01 = p01 - (k00 * c10 + k01 * c11)
        self.p02 = p02 - (k00 * c20 + k01 * c21)
        self.p11 = p11 - (k10 * c10 + k11 * c11)
        self.p12 = p12 - (k10 * c20 + k11 * c21)
        self.p22 = p22 - (k20 * c20 + k21 * c21)
        self.nis = y0 * (i00 * y0 + i01 * y1) + y1 * (i01 * y0 + i11 * y1)
        self.innov_theta = y0
        self.innov_gyro = y1
        return self.theta

    @property
    def P(self) -> list[list[float]]:
        """The 3×3 error covariance as nested lists (for inspection and tests)."""
        return [[self.p00, self.p01, self.p02],
                [self.p01, self.p11, self.p12],
                [self.p02, self.p12, self.p22]]


class AttitudeKalmanArray:
    """The array form of :class:`AttitudeKalman`, bit for bit: N filters, one per run.

    Parameters are those of :class:`AttitudeKalman`; ``dt`` is shared by the block, the
    others are per-run arrays, shape (n,) (or floats, broadcast). Every attribute of the
    scalar filter (``theta, omega, bias, p00 ... p22, nis, r0_eff, gated, n_gated,
    innov_theta, innov_gyro, initialised``) is an array over the runs (``n_gated``
    int64, ``gated`` and ``initialised`` bool).
    """

    _STATE = ("theta", "omega", "bias", "p00", "p01", "p02", "p11", "p12", "p22", "nis",
              "innov_theta", "innov_gyro", "r0_eff", "gated", "n_gated", "initialised")

    def __init__(self, dt: float, q_theta, q_omega, q_bias, r_theta, r_omega, p0_theta,
                 p0_omega, p0_bias, gate) -> None:
        arrays = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (
            q_theta, q_omega, q_bias, r_theta, r_omega, p0_theta, p0_omega, p0_bias, gate)))
        (self.q0, self.q1, self.q2, self.r0, self.r1, p0t, p0o, p0b,
         self.gate) = (np.array(a, ndmin=1) for a in arrays)
        self.dt = float(dt)
        self.n = self.q0.shape[0]
        self.p0_diag = (p0t, p0o, p0b)
        self._g2 = self.gate * self.gate
        self._gate_on = self.gate > 0.0
        self._any_gate = bool(self._gate_on.any())
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the state of all runs (or of those where ``mask`` is True)."""
        z = np.zeros(self.n)
        fresh = {"theta": z, "omega": z, "bias": z, "p00": self.p0_diag[0],
                 "p01": z, "p02": z, "p11": self.p0_diag[1], "p12": z,
                 "p22": self.p0_diag[2], "nis": z, "innov_theta": z, "innov_gyro": z,
                 "r0_eff": self.r0, "gated": np.zeros(self.n, dtype=bool),
                 "n_gated": np.zeros(self.n, dtype=np.int64),
                 "initialised": np.zeros(self.n, dtype=bool)}
        for name, value in fresh.items():
            setattr(self, name, value.copy() if mask is None
                    else keep(mask, value, getattr(self, name)))
        self._all_init = False  # every run initialised: the first-update branch is skipped

    @staticmethod
    def theta_acc(acc_x: np.ndarray, acc_z: np.ndarray) -> np.ndarray:
        """Pitch from the accelerometer, ``atan2(-a_x, a_z)``, rad, per run."""
        return vmath.atan2(-acc_x, acc_z)

    def update(self, theta_meas: np.ndarray, gyro: np.ndarray,
               mask: np.ndarray | None = None) -> np.ndarray:
        """One predict + update step (eqs. 15–19) of every run (or of the runs where
        ``mask`` is True); return the pitch estimates, rad, shape (n,).

        The operations of :meth:`AttitudeKalman.update` in the same order; its branches
        (first update, gate) are masks.
        """
        with np.errstate(all="ignore"):
            return self._update(theta_meas, gyro, mask)

    def _update(self, theta_meas, gyro, mask):
        if self._all_init:
            theta0, omega0 = self.theta, self.omega
        else:
            # start from the first measurement: no spurious transient at power-up
            init = self.initialised
            theta0 = np.where(init, self.theta, theta_meas)
            omega0 = np.where(init, self.omega, gyro - self.bias)
        dt = self.dt
        # ---- predict (eqs. 15, 16): A = [[1, dt, 0], [0, 1, 0], [0, 0, 1]]
        th = theta0 + dt * omega0
        om = omega0
        b = self.bias
        p01 = self.p01 + dt * self.p11
        p02 = self.p02 + dt * self.p12
        p00 = self.p00 + dt * (self.p01 + p01) + self.q0
        p11 = self.p11 + self.q1
        p12 = self.p12
        p22 = self.p22 + self.q2
        # ---- innovation, H = [[1, 0, 0], [0, 1, 1]]
        y0 = theta_meas - th
        y1 = gyro - (om + b)
        c00, c01 = p00, p01 + p02
        c10, c11 = p01, p11 + p12
        c20, c21 = p02, p12 + p22
        # robust gate: inflate R so that y0² = gate² (p00 + r0_eff)
        if self._any_gate:
            g2 = self._g2
            gated = self._gate_on & (y0 * y0 > g2 * (p00 + self.r0))
            r0 = np.where(gated, y0 * y0 / g2 - p00, self.r0)
        else:
            gated, r0 = np.zeros(self.n, dtype=bool), self.r0
        s00 = p00 + r0
        s01 = c01
        s11 = c11 + c21 + self.r1
        inv_det = 1.0 / (s00 * s11 - s01 * s01)
        i00 = s11 * inv_det
        i01 = -s01 * inv_det
        i11 = s00 * inv_det
        # K = C S⁻¹ (eq. 17 with the inverse)
        k00 = c00 * i00 + c01 * i01
        k01 = c00 * i01 + c01 * i11
        k10 = c10 * i00 + c11 * i01
        k11 = c10 * i01 + c11 * i11
        k20 = c20 * i00 + c21 * i01
        k21 = c20 * i01 + c21 * i11
        new = {
            # state update (eq. 19)
            "theta": th + k00 * y0 + k01 * y1,
            "omega": om + k10 * y0 + k11 * y1,
            "bias": b + k20 * y0 + k21 * y1,
            # covariance update (eq. 18) as P - K Cᵀ
            "p00": p00 - (k00 * c00 + k01 * c01),
            "p01": p01 - (k00 * c10 + k01 * c11),
            "p02": p02 - (k00 * c20 + k01 * c21),
            "p11": p11 - (k10 * c10 + k11 * c11),
            "p12": p12 - (k10 * c20 + k11 * c21),
            "p22": p22 - (k20 * c20 + k21 * c21),
            "nis": y0 * (i00 * y0 + i01 * y1) + y1 * (i01 * y0 + i11 * y1),
            "innov_theta": y0,
            "innov_gyro": y1,
            "r0_eff": r0,
            "gated": gated,
            "n_gated": self.n_gated + gated,
        }
        if not self._all_init:
            new["initialised"] = np.ones(self.n, dtype=bool)
        update_state(self, new, mask)
        if not self._all_init:
            self._all_init = bool(self.initialised.all())
        return self.theta
