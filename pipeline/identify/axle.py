"""The body's pitch driven by the wheels' commanded motion: the pendulum on an accelerating
axle, for robots whose wheels are commanded in speed or acceleration (stepper motors,
velocity-mode drives) — ``scorpio identify --input wheel_velocity|wheel_acceleration``.

Derivation (docs/identification.md, "Speed- and acceleration-driven robots"): the plant's
two pitch-plane equations (docs/model.md §1, :mod:`.model`) hold the motor torque ``τ``,
which such a drive does not report. ``r`` × the forward equation plus the pitch equation
eliminates it — the angular momentum about the wheels' contact line, where the ground's
force has no moment::

    (r K_x + M L cos σ) v' + (K_θ + r M L cos σ) ω' = M L (g + r ω²) sin σ

(rolling friction and pushes dropped, σ = θ + α). The drive imposes the wheels' rotation
relative to the body ``φ`` (what a stepper counts and an encoder measures: ``v = r (φ̇ + ω)``),
so ``v' = r (φ̈ + ω')`` and::

    D ω' = M L (g + r ω²) sin σ − r (r K_x + M L cos σ) φ̈,
    D = K_θ + 2 r M L cos σ + r² K_x,   K_x = 2m + M + 2 J_W/r²,   K_θ = J_p + M L²

The drive follows its command ``u`` through a gain and a first-order lag ``τ_u``:
``φ̈ = (K_u u − φ̇)/τ_u`` (speed command, rad/s) or ``a' = (K_u u − a)/τ_u, φ̈ = a``
(acceleration command, rad/s²). Divided by ``M L`` the equation holds two numbers,
``K_θ/(M L)`` (the effective pendulum length about the axle) and ``K_x/(M L)``: with ``M``,
``m``, ``J_W``, ``r`` known both ``L`` and ``J_p`` follow.

The sensors are the plant's (§3): ``a_x = v' cos θ + h ω' − g sin θ``,
``a_z = v' sin θ − h ω² + g cos θ`` turned by ``β``, or their angle
``atan2(−a_x, a_z)`` where the log carries the accelerometer's pitch; ``gyro = ω + b``;
the mean encoder angle ``φ``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from scorpio.pipeline.identify.experiment import COMMANDS
from scorpio.pipeline.identify.model import _sg, smoothed_motion

__all__ = ["COMMANDS", "DRIVE", "FREE", "default_window", "equation_error", "initial_locals",
           "lag_response", "scales", "simulate_windows"]

#: Parameters fitted by default for a speed/acceleration-driven robot.
FREE = ("L", "J_p", "input_gain", "input_lag", "imu_pitch_offset")
#: Parameters of the drive (not FMU parameters): nominal value, unit.
DRIVE = {"input_gain": (1.0, "1"), "input_lag": (0.0, "s")}
#: Scale of the lag, s, below which its scaled error is taken absolute: a lag of 2 ms
#: known to ±1 ms is determined, a 10 % rule on it would not say so.
LAG_SCALE_MIN = 0.02
#: Per-window local states ``[φ0, φ̇0, θ0, ω0, b]`` (+ ``a0`` for an acceleration command).
LOCAL_SCALE = {"wheel_velocity": np.array([0.01, 0.01, 1e-3, 1e-3, 1e-3]),
               "wheel_acceleration": np.array([0.01, 0.01, 0.1, 1e-3, 1e-3, 1e-3])}


#: The wheel-command fit's standard errors are this much larger than the largest of its
#: Jacobian's, bootstrap's and Newey–West's. Why: over 20 perturbed small robots (6 s
#: logs, ``tests/test_identify_coverage.py``) the errors of ``L``, ``J_p`` and the offset
#: were 1.2× their standard errors in RMS, with tails to 2.6 — the short windows' own
#: states (six unknowns per 0.3 s window: the incidental-parameter bias of a fit with
#: many nuisance states) and the curvature of ``D`` in ``J_p`` and ``L`` that a
#: linearised error does not see. Measured, not derived: the coverage test keeps it
#: honest (docs/identification.md, "Coverage of the intervals").
SE_FACTOR = 1.3


def n_lag_states(kind: str) -> int:
    """1 for an acceleration command (the lagged acceleration is a state), else 0."""
    return 1 if kind == "wheel_acceleration" else 0


def _constants(p: Mapping[str, float]) -> tuple:
    """``(M L, r K_x, K_θ + r² K_x, r, g)`` of the pitch equation (scalars, or arrays of
    one value per row when several parameter sets are simulated at once)."""
    M, L, r = p["M"], p["L"], p["r"]
    ML = M * L
    Kx = 2 * p["m"] + M + 2 * p["J_W"] / r**2
    return ML, r * Kx, p["J_p"] + M * L**2 + r * r * Kx, r, p["g"]


def _omega_dot(k: tuple, alpha: float, th, om, phidd):
    """``ω'`` of the pitch equation above (arrays broadcast; ``k``: :func:`_constants`)."""
    ML, rKx, D0, r, g = k
    sg = th + alpha
    c = ML * np.cos(sg)
    return (ML * (g + r * om * om) * np.sin(sg) - r * (rKx + c) * phidd) / (D0 + 2 * r * c)


def simulate_windows(p: Mapping[str, float], alpha: float, x0: np.ndarray,
                     u_step: np.ndarray, dt: float, kind: str,
                     acc_pitch: bool = False) -> dict[str, np.ndarray]:
    """Integrate every window from its own initial state (RK4, the command held over each
    step) and predict the sensors.

    Parameters
    ----------
    p : mapping
        ``M``, ``m``, ``r``, ``J_W``, ``g``, ``h_imu``, ``L``, ``J_p``, ``imu_pitch_offset``
        (β, rad), ``input_gain`` (1), ``input_lag`` (s).
    x0 : ndarray, shape (W, 5) or (W, 6)
        Per window ``[φ0, φ̇0, θ0, ω0, b]``, with ``a0`` (rad/s²) after ``φ̇0`` for an
        acceleration command.
    u_step : ndarray, shape (W, n)
        The command, rad/s (speed) or rad/s² (acceleration), held over each step.
    kind : str
        ``"wheel_velocity"`` or ``"wheel_acceleration"``.
    acc_pitch : bool
        Also predict the accelerometer's angle ``atan2(−a_x, a_z)`` (``acc_pitch``).

    Returns
    -------
    dict
        ``acc_x``, ``acc_z``, ``gyro``, ``enc``, ``theta``, ``x`` (and ``acc_pitch``),
        shape (W, n).
    """
    W, n = u_step.shape
    acc = n_lag_states(kind) == 1
    K, tau = p["input_gain"], np.maximum(p["input_lag"], 1e-9)
    kc = _constants(p)
    ph, pd_, th, om, aa = (np.empty((W, n)) for _ in range(5))
    s_ph, s_pd = x0[:, 0].copy(), x0[:, 1].copy()
    s_a = x0[:, 2].copy() if acc else np.zeros(W)
    s_th, s_om = x0[:, 2 + acc].copy(), x0[:, 3 + acc].copy()

    def f(pd, a, t, o, u):
        """Derivatives ``(φ', φ̇', a', θ', ω')`` and the wheel acceleration φ̈."""
        phidd = a if acc else (K * u - pd) / tau
        da = (K * u - a) / tau if acc else 0.0 * a
        return pd, phidd, da, o, _omega_dot(kc, alpha, t, o, phidd)

    for k in range(n):
        ph[:, k], pd_[:, k], aa[:, k], th[:, k], om[:, k] = s_ph, s_pd, s_a, s_th, s_om
        if k == n - 1:
            break
        u = u_step[:, k]
        k1 = f(s_pd, s_a, s_th, s_om, u)
        k2 = f(s_pd + 0.5 * dt * k1[1], s_a + 0.5 * dt * k1[2], s_th + 0.5 * dt * k1[3],
               s_om + 0.5 * dt * k1[4], u)
        k3 = f(s_pd + 0.5 * dt * k2[1], s_a + 0.5 * dt * k2[2], s_th + 0.5 * dt * k2[3],
               s_om + 0.5 * dt * k2[4], u)
        k4 = f(s_pd + dt * k3[1], s_a + dt * k3[2], s_th + dt * k3[3], s_om + dt * k3[4], u)
        s_ph = s_ph + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        s_pd = s_pd + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        s_a = s_a + dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        s_th = s_th + dt / 6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
        s_om = s_om + dt / 6 * (k1[4] + 2 * k2[4] + 2 * k3[4] + k4[4])
    # the wheel acceleration at each sample: the lag state, or the speed loop's response
    # to the command that starts there
    K2, tau2 = (np.asarray(K)[..., None], np.asarray(tau)[..., None]) if np.ndim(K) else (K, tau)
    phidd = aa if acc else (K2 * u_step - pd_) / tau2
    kc2 = tuple(np.asarray(v)[..., None] if np.ndim(v) else v for v in kc)
    od = _omega_dot(kc2, alpha, th, om, phidd)
    r, h, g = p["r"], p["h_imu"], p["g"]
    vd = r * (phidd + od)
    ax = vd * np.cos(th) + h * od - g * np.sin(th)
    az = vd * np.sin(th) - h * om * om + g * np.cos(th)
    beta = np.asarray(p["imu_pitch_offset"])
    if beta.ndim:
        beta = beta[:, None]
    cb, sb = np.cos(beta), np.sin(beta)
    out = {"acc_x": ax * cb - az * sb, "acc_z": ax * sb + az * cb,
           "gyro": om + x0[:, -1:], "enc": ph, "theta": th, "x": r * (ph + th)}
    if acc_pitch:
        out["acc_pitch"] = np.arctan2(-out["acc_x"], out["acc_z"])
    return out


def lag_response(u: np.ndarray, dt: float, gain: float, lag: float) -> np.ndarray:
    """The drive's first-order response ``y' = (K u − y)/τ`` to ``u`` held over each step
    (exact for a piecewise-constant command; ``lag`` 0: ``K u``)."""
    from scipy.signal import lfilter

    if lag <= 0:
        return gain * u
    e = math.exp(-dt / lag)
    nxt = lfilter([1.0 - e], [1.0, -e], gain * u)
    return np.concatenate([[gain * u[0]], nxt[:-1]])


#: Lags the equation-error start tries, s (the output error refines the best).
LAG_GRID = (0.0, 0.005, 0.01, 0.02, 0.04, 0.08, 0.15, 0.3)


def equation_error(exp, p: Mapping[str, float], free: Sequence[str]) -> dict:
    """Linear least-squares start of the axle model (docs/identification.md).

    The pitch equation with ``τ`` eliminated and gravity replaced by the accelerometer
    (``g sin θ = ẍ cos θ + h θ̈ − a_x``), with ``ẍ = r (φ̈ + θ̈)`` from the encoders and
    gyro::

        K_θ θ̈ + M L (r cos θ θ̈ − r ω² sin θ − h θ̈ + a_x) + M L β a_z = −r K_x ẍ

    linear in ``(K_θ, M L, M L β)``; where the log has only the accelerometer's angle,
    ``a_x ≈ −g sin θ_acc``, ``a_z ≈ g cos θ_acc`` (a start only). The drive's gain and
    lag: the lag of :data:`LAG_GRID` whose response to the command fits the encoders' φ̈
    (acceleration) or φ̇ (speed) best, its gain by least squares.
    """
    dt, r, h, M, g = exp.dt, p["r"], p["h_imu"], p["M"], p["g"]
    Kx = 2 * p["m"] + M + 2 * p["J_W"] / r**2
    sm = smoothed_motion(exp, r)
    rows, th, om, thdd, phid, phidd, xdd = (
        sm[k] for k in ("rows", "th", "om", "thdd", "phid", "phidd", "xdd"))
    if exp.acc_pitch is not None:
        ap = np.nan_to_num(exp.acc_pitch)
        ax_raw, az_raw = -g * np.sin(ap), g * np.cos(ap)
    else:
        ax_raw, az_raw = np.nan_to_num(exp.acc_x), np.nan_to_num(exp.acc_z)
    ax, az = _sg(ax_raw, dt), _sg(az_raw, dt)
    cth, sth = np.cos(th), np.sin(th)
    X = np.column_stack([thdd, r * cth * thdd - r * om**2 * sth - h * thdd + ax, az])[rows]
    y = (-r * Kx * xdd)[rows]
    sol, *_ = np.linalg.lstsq(X, y, rcond=None)
    Kth, ML, MLb = (float(s) for s in sol)
    out = dict(p)
    if ML > 0:
        out["L"] = ML / M
        out["J_p"] = Kth - ML**2 / M
        out["imu_pitch_offset"] = MLb / ML
    # the drive: its response to the command against the encoders' motion
    u = np.nan_to_num(exp.i_sample)
    meas = phidd if n_lag_states(exp.input) else phid
    best = None
    for lag in LAG_GRID:
        resp = _sg(lag_response(u, dt, 1.0, lag), dt)[rows]
        den = float(resp @ resp)
        if den <= 0:
            continue
        gain = float(resp @ meas[rows]) / den
        err = float(np.sum((gain * resp - meas[rows]) ** 2))
        if best is None or err < best[0]:
            best = (err, gain, lag)
    if best is not None:
        out["input_gain"], out["input_lag"] = best[1], max(best[2], 2 * dt)
    # a wild start (a log with little excitation) is no starting point: the nominal one
    for n in ("L", "J_p"):
        if not out[n] > 0:
            out[n] = p[n]
    if not 0.05 < out.get("input_gain", 1.0) < 20:
        out["input_gain"] = 1.0
    if not abs(out.get("imu_pitch_offset", 0.0)) < 0.2:
        out["imu_pitch_offset"] = 0.0
    out.setdefault("input_gain", DRIVE["input_gain"][0])
    out.setdefault("input_lag", 2 * dt)
    return {"params": {n: float(out[n]) for n in free}, "rows": int(rows.sum())}


def unstable_pole(p: Mapping[str, float]) -> float:
    """The upright body's unstable pole with the wheels held, 1/s: ``√(M L g / D)`` at θ = 0."""
    ML, _, D0, r, g = _constants(p)
    return math.sqrt(max(ML * g / (D0 + 2 * r * ML), 1e-12))


def default_window(p: Mapping[str, float]) -> float:
    """The output-error window of a wheel-command fit, s: 2 time constants of the unstable
    pole (a window's prediction error grows as e^(λ t), e² ≈ 7 over it), in [0.2, 1] s
    (Scorpio: λ ≈ 3.7/s, 0.54 s; a 1 kg robot with its CoG 8 cm up: λ ≈ 6.6/s, 0.3 s)."""
    return float(min(max(round(2.0 / unstable_pole(p) / 0.05) * 5 / 100, 0.2), 1.0))


def scales(start: Mapping[str, float]) -> dict[str, float]:
    """The fit's scale of each parameter: its start value (a small robot's ``J_p`` is
    1e-3 of Scorpio's, the nominal table's scale would call any error on it small),
    ``LAG_SCALE_MIN`` at least for the lag, 5 mrad for the offset (as :data:`.model.FITTABLE`)."""
    out = {}
    for n, v in start.items():
        if n == "imu_pitch_offset":
            out[n] = 0.005
        elif n == "input_lag":
            out[n] = max(abs(v), LAG_SCALE_MIN)
        else:
            out[n] = abs(v) if v != 0 else 1.0
    return out


def initial_locals(exp, start: np.ndarray, p: Mapping[str, float]) -> np.ndarray:
    """Each window's ``[φ0, φ̇0, (a0,) θ0, ω0, b]`` from the Kalman filter and the encoders."""
    beta = p["imu_pitch_offset"]
    th = np.nan_to_num(exp.theta_kf[start]) - beta
    om = np.nan_to_num(exp.omega_kf[start])
    enc = np.where(exp.usable, exp.enc, 0.0)
    phid = _sg(enc, exp.dt, 1)[start]
    cols = [exp.enc[start], phid]
    if n_lag_states(exp.input):
        # the drive's response to its command (the start's gain and lag): the encoders'
        # second difference is mostly their quantization
        resp = lag_response(np.nan_to_num(exp.i_sample), exp.dt, p["input_gain"],
                            p["input_lag"])
        cols.append(resp[start])
    b = np.nan_to_num(exp.bias_kf[start])
    return np.column_stack([*cols, th, om, b])
