"""The plant's pitch-plane equations (docs/model.md §1, :mod:`scorpio.fmu.reference`) as
the identification uses them: vectorised over windows, and as linear regressors.

State ``[x, v, θ, ω]``; the yaw drops out of the pitch plane (``ω_rel,L + ω_rel,R =
2 (v/r − ω)``)::

    K_x v' + M L cos φ ω' − M L sin φ ω²  =  τ/r − b_roll v + F
    M L cos φ v' + K_θ ω' − M g L sin φ    = −τ + F h_F cos θ
    τ = K_m (i_L + i_R) − 2 b_motor (v/r − ω),   φ = θ + α

and the sensors (§3): ``a_x = v' cos θ + h ω' − g sin θ``, ``a_z = v' sin θ − h ω² + g cos θ``
rotated by the mounting offset ``β`` (``imu_pitch_offset``), ``gyro = ω + b``, the mean
encoder angle ``x/r − θ``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.signal import savgol_filter

#: Parameters the identification can fit, with the scale its Jacobian is taken in (the
#: nominal value, or for angles 5 mrad: a scaled standard error of 0.1 is 10 % / 0.5 mrad).
FITTABLE = {"L": 0.21, "J_p": 25.5, "K_m": 1.59, "b_motor": 0.5, "b_roll": 5.0,
            "imu_pitch_offset": 0.005, "M": 175.0}
#: Fitted by default (M is known: a robot is weighed).
DEFAULT_FREE = ("L", "J_p", "K_m", "b_motor", "b_roll", "imu_pitch_offset")
#: The CoG's angle α: not an FMU parameter (a payload's), but part of the identifiability
#: analysis, where it shows that only β − α is determined.
ALPHA_SCALE = 0.005
#: Scales of the per-window initial state and gyro bias ``[x0, v0, θ0, ω0, b]``.
LOCAL_SCALE = np.array([0.01, 0.01, 1e-3, 1e-3, 1e-3])
LOCALS = ("x0", "v0", "theta0", "omega0", "gyro_bias")
#: Savitzky–Golay filter of the equation error: 21 samples (0.1 s at 5 ms), cubic.
SG_WINDOW, SG_ORDER = 21, 3


def sg_window(dt: float) -> int:
    """The Savitzky–Golay filter's length at a sample interval ``dt``: 0.1 s, odd
    (:data:`SG_WINDOW` samples at the controller's 5 ms; 51 at a 2 ms log's own rate)."""
    n = int(round(SG_WINDOW * 0.005 / dt))
    return max(n + 1 - n % 2, SG_ORDER + 2 + SG_ORDER % 2)


def _sg(y: np.ndarray, dt: float, deriv: int = 0) -> np.ndarray:
    return savgol_filter(y, sg_window(dt), SG_ORDER, deriv=deriv, delta=dt, mode="interp")


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs ``[a, b)`` of True."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def smoothed_motion(exp, r: float) -> dict[str, np.ndarray]:
    """What both equation-error starts (:mod:`.fit`'s current model, :mod:`.axle`'s
    wheel-driven one) regress on, from an experiment (:class:`.experiment.Experiment`)
    and the wheel radius ``r`` (m): ``rows``, the usable stretches without their
    Savitzky-Golay filter edges (bool), and the smoothed signals ``th`` (the Kalman
    pitch, rad), ``om`` (bias-corrected gyro, rad/s), ``thdd`` (rad/s²), ``phid`` and
    ``phidd`` (the wheels' angle relative to the body, its rate and acceleration) and
    ``xdd = r (phidd + thdd)`` (m/s²).

    Raises
    ------
    ConfigError
        No usable stretch of 100 samples beyond the filter's edges.
    """
    from scorpio.errors import ConfigError

    dt = exp.dt
    rows = np.zeros(len(exp.t), bool)
    sgw = sg_window(dt)
    for a, b in _segments(exp.usable):
        if b - a > 3 * sgw:  # filter edges excluded
            rows[a + sgw:b - sgw] = True
    if rows.sum() < 100:
        raise ConfigError(f"{exp.path}: too short a usable stretch for the fit")
    gy = np.where(exp.usable, exp.gyro, 0.0)
    enc = np.where(exp.usable, exp.enc, 0.0)
    thdd = _sg(gy, dt, 1)
    phidd = _sg(enc, dt, 2)
    return {"rows": rows, "th": np.nan_to_num(exp.theta_kf),
            "om": _sg(gy - np.nan_to_num(exp.bias_kf), dt), "thdd": thdd,
            "phid": _sg(enc, dt, 1), "phidd": phidd, "xdd": r * (phidd + thdd)}


def _accel(p: Mapping[str, float], alpha: float, v, th, om, i, F):
    """``(v', ω')`` of the pitch-plane equations (arrays broadcast)."""
    M, L, m, r, JW, g = p["M"], p["L"], p["m"], p["r"], p["J_W"], p["g"]
    ML = M * L
    Kx = 2 * m + M + 2 * JW / r**2
    Kth = p["J_p"] + M * L**2
    tau = p["K_m"] * i - 2 * p["b_motor"] * (v / r - om)
    phi = th + alpha
    c = ML * np.cos(phi)
    sn = np.sin(phi)
    Qx = tau / r - p["b_roll"] * v + F + ML * sn * om * om
    Qth = -tau + F * p["h_F"] * np.cos(th) + ML * g * sn
    det = Kx * Kth - c * c
    return (Kth * Qx - c * Qth) / det, (Kx * Qth - c * Qx) / det


def simulate_windows(p: Mapping[str, float], alpha: float, x0: np.ndarray,
                     i_step: np.ndarray, F_step: np.ndarray, i_sample: np.ndarray,
                     F_sample: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """Integrate every window from its own initial state; predict the sensors.

    Parameters
    ----------
    p : mapping
        Plant parameters (FMU names), plus the offset ``imu_pitch_offset`` (β, rad).
    alpha : float
        CoG angle α, rad.
    x0 : ndarray, shape (W, 5)
        Per window ``[x0, v0, θ0, ω0, gyro bias]`` (SI).
    i_step, F_step : ndarray, shape (W, n)
        Total current (A) and push (N) during each step (held over the step).
    i_sample, F_sample : ndarray, shape (W, n)
        The same at each sample instant (for the IMU's acceleration).
    dt : float
        Step, s (RK4, one stage set per step: the mechanical time constants are
        ≥ 0.27 s, the driver's fast transient is already averaged into ``i_step``).

    Returns
    -------
    dict
        ``acc_x``, ``acc_z``, ``gyro``, ``enc``, ``theta``, ``x`` of shape (W, n).
    """
    W, n = i_step.shape
    x = np.empty((W, n))
    v = np.empty((W, n))
    th = np.empty((W, n))
    om = np.empty((W, n))
    xs, vs, ts, os_ = x0[:, 0].copy(), x0[:, 1].copy(), x0[:, 2].copy(), x0[:, 3].copy()
    for k in range(n):
        x[:, k], v[:, k], th[:, k], om[:, k] = xs, vs, ts, os_
        if k == n - 1:
            break
        i, F = i_step[:, k], F_step[:, k]
        a1, b1 = _accel(p, alpha, vs, ts, os_, i, F)
        v2, t2, o2 = vs + 0.5 * dt * a1, ts + 0.5 * dt * os_, os_ + 0.5 * dt * b1
        a2, b2 = _accel(p, alpha, v2, t2, o2, i, F)
        v3, t3, o3 = vs + 0.5 * dt * a2, ts + 0.5 * dt * o2, os_ + 0.5 * dt * b2
        a3, b3 = _accel(p, alpha, v3, t3, o3, i, F)
        v4, t4, o4 = vs + dt * a3, ts + dt * o3, os_ + dt * b3
        a4, b4 = _accel(p, alpha, v4, t4, o4, i, F)
        xs = xs + dt / 6 * (vs + 2 * v2 + 2 * v3 + v4)
        ts = ts + dt / 6 * (os_ + 2 * o2 + 2 * o3 + o4)
        vs = vs + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        os_ = os_ + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    # parameters given per row (several parameter sets simulated at once, the Jacobian's
    # columns): as column vectors against the (W, n) samples; scalars stay scalars
    pc = {k: (np.asarray(v)[:, None] if np.ndim(v) else v) for k, v in p.items()}
    vd, od = _accel(pc, alpha, v, th, om, i_sample, F_sample)
    h, g = pc["h_imu"], pc["g"]
    ax = vd * np.cos(th) + h * od - g * np.sin(th)
    az = vd * np.sin(th) - h * om * om + g * np.cos(th)
    beta = pc["imu_pitch_offset"]
    cb, sb = np.cos(beta), np.sin(beta)
    return {"acc_x": ax * cb - az * sb, "acc_z": ax * sb + az * cb,
            "gyro": om + x0[:, 4:5], "enc": x / p["r"] - th, "theta": th, "x": x}
