"""Vectorised offline run of the attitude Kalman filter (:mod:`scorpio.controllers.kalman`).

With constant ``Q`` and ``R`` the covariance, and so the gain sequence, of the filter does
not depend on the data. :func:`gain_sequence` runs the covariance recursion once — the
same expressions, in the same order, as :meth:`AttitudeKalman.update` — until the gain
has converged (relative change below ``tol``) and caches it per parameter set. The state
recursion is then

* for the transient steps ``k < k_c``: a scalar loop with the precomputed gains (the same
  arithmetic as the online filter, so bit-identical to it),
* for ``k >= k_c``: the linear time-invariant system ``x_k = F x_{k-1} + K z_k`` with
  ``F = (I - K H) A``, run as three first-order recursions of its modes
  (``scipy.signal.lfilter``; eigen-decomposition of ``F``), which is exact to rounding
  (≈1e-12 against the step filter, tested to 1e-9).

The gate. The online filter's robust accelerometer update (``gate > 0``) inflates ``R``
when an innovation exceeds ``gate`` standard deviations: then the gain depends on the
data. :func:`run_fast` handles it honestly: it runs the ungated fast path, finds the
first step the gate would have acted on, replays the online :class:`AttitudeKalman`
step by step from there (so every gated step is the online code) until the gate has
been quiet and the covariance is back on the nominal sequence (relative ``tol``), then
resumes the fast path; :attr:`FastResult.stepped` counts the samples replayed step by
step. Where the gate acts often, the gated filter gets little speed-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.signal import lfilter

from scorpio.controllers.kalman import AttitudeKalman

#: The fast path resumes after a gated stretch when the online filter's covariance is
#: within this relative distance of the nominal (ungated) sequence ...
RESUME_TOL = 1e-9
#: ... and the gate has been quiet for at least this many steps.
QUIET_STEPS = 16

#: Parameters of :class:`AttitudeKalman` the offline filter takes.
KF_KEYS = ("q_theta", "q_omega", "q_bias", "r_theta", "r_omega", "p0_theta", "p0_omega",
           "p0_bias", "gate")


@dataclass(frozen=True)
class Gains:
    """The data-independent part of the filter for ``n`` steps.

    Attributes
    ----------
    K : ndarray, shape (n_c, 3, 2)
        Gain of each transient step ``k < n_c``; row ``n_c - 1`` is the converged gain.
    P : ndarray, shape (n_c, 6)
        Updated covariance ``(p00, p01, p02, p11, p12, p22)`` after each transient step.
    Ppred00 : ndarray, shape (n_c,)
        Predicted ``p00`` of each step (for the gate test).
    converged : bool
        True if the gain converged within the steps computed (then steps ``>= n_c`` use
        ``K[-1]``, ``P[-1]``).
    """

    K: np.ndarray
    P: np.ndarray
    Ppred00: np.ndarray
    converged: bool

    @property
    def n_c(self) -> int:
        """Number of transient steps."""
        return int(self.K.shape[0])


def _params_tuple(dt: float, params: dict) -> tuple[float, ...]:
    return (float(dt),) + tuple(float(params.get(k, d)) for k, d in
                                zip(KF_KEYS[:-1], (1e-8, 4e-4, 2e-10, 4e-4, 4e-6,
                                                   1e-2, 1e-2, 1e-4), strict=True))


@lru_cache(maxsize=16)
def _gains_cached(ptuple: tuple[float, ...], n_max: int, tol: float) -> Gains:
    dt, q0, q1, q2, r0, r1, p00i, p11i, p22i = ptuple
    p00, p11, p22 = p00i, p11i, p22i
    p01 = p02 = p12 = 0.0
    ks: list[tuple[float, ...]] = []
    ps: list[tuple[float, ...]] = []
    pp: list[float] = []
    prev = None
    converged = False
    for _k in range(n_max):
        # predict and gain: the expressions of AttitudeKalman.update, in its order
        n01 = p01 + dt * p11
        n02 = p02 + dt * p12
        n00 = p00 + dt * (p01 + n01) + q0
        n11 = p11 + q1
        n12 = p12
        n22 = p22 + q2
        c00, c01 = n00, n01 + n02
        c10, c11 = n01, n11 + n12
        c20, c21 = n02, n12 + n22
        s00 = n00 + r0
        s01 = c01
        s11 = c11 + c21 + r1
        inv_det = 1.0 / (s00 * s11 - s01 * s01)
        i00 = s11 * inv_det
        i01 = -s01 * inv_det
        i11 = s00 * inv_det
        k = (c00 * i00 + c01 * i01, c00 * i01 + c01 * i11,
             c10 * i00 + c11 * i01, c10 * i01 + c11 * i11,
             c20 * i00 + c21 * i01, c20 * i01 + c21 * i11)
        p00 = n00 - (k[0] * c00 + k[1] * c01)
        p01 = n01 - (k[0] * c10 + k[1] * c11)
        p02 = n02 - (k[0] * c20 + k[1] * c21)
        p11 = n11 - (k[2] * c10 + k[3] * c11)
        p12 = n12 - (k[2] * c20 + k[3] * c21)
        p22 = n22 - (k[4] * c20 + k[5] * c21)
        ks.append(k)
        ps.append((p00, p01, p02, p11, p12, p22))
        pp.append(n00)
        if prev is not None and all(abs(a - b) <= tol * abs(b) for a, b in
                                    zip(k, prev, strict=True)):
            converged = True
            break
        prev = k
    K = np.asarray(ks).reshape(-1, 3, 2)
    return Gains(K, np.asarray(ps), np.asarray(pp), converged)


def gain_sequence(dt: float, params: dict, n: int, tol: float = 1e-14) -> Gains:
    """The gain and covariance sequence of the filter (cached per parameter set).

    Parameters
    ----------
    dt : float
        Sampling period, s.
    params : dict
        :class:`AttitudeKalman` parameters (``q_*``, ``r_*``, ``p0_*``; ``gate`` ignored).
    n : int
        Number of samples to filter (no more steps than this are computed).
    tol : float
        Convergence: the relative change of every gain entry between two steps.
    """
    n_max = max(1, int(n))
    # compute in blocks of 2^k steps so that the cache serves logs of similar length
    n_max = 1 << (n_max - 1).bit_length()
    return _gains_cached(_params_tuple(dt, params), min(n_max, 1 << 22), float(tol))


@dataclass
class FastResult:
    """Output of :func:`run_fast`.

    Attributes
    ----------
    theta, omega, bias : ndarray
        Filtered pitch, pitch rate and gyro bias after each sample.
    stepped : int
        Samples replayed step by step with the online filter (gate active nearby).
    gated : int
        Samples where the gate acted.
    n_transient : int
        Samples before the gain converged.
    rejected : ndarray of bool or None
        Per sample, whether the gate acted (the accelerometer update was de-weighted);
        ``rejected.sum() == gated``. None only for an empty input.
    """

    theta: np.ndarray
    omega: np.ndarray
    bias: np.ndarray
    stepped: int = 0
    gated: int = 0
    n_transient: int = 0
    rejected: np.ndarray | None = None


def _transient(z0: np.ndarray, z1: np.ndarray, K: np.ndarray, dt: float,
               x0: tuple[float, float, float], out: np.ndarray, start: int) -> None:
    """Scalar state recursion with precomputed gains (AttitudeKalman's arithmetic)."""
    theta, omega, bias = x0
    kk = K.reshape(-1, 6).tolist()
    z0l, z1l = z0.tolist(), z1.tolist()
    rows = []
    for j in range(len(z0l)):
        k00, k01, k10, k11, k20, k21 = kk[j]
        th = theta + dt * omega
        y0 = z0l[j] - th
        y1 = z1l[j] - (omega + bias)
        theta = th + k00 * y0 + k01 * y1
        omega = omega + k10 * y0 + k11 * y1
        bias = bias + k20 * y0 + k21 * y1
        rows.append((theta, omega, bias))
    if rows:
        out[start:start + len(rows)] = rows


def _steady(z0: np.ndarray, z1: np.ndarray, K: np.ndarray, dt: float,
            x0: np.ndarray) -> np.ndarray:
    """Constant-gain recursion ``x_k = F x_{k-1} + K z_k`` by modes (lfilter)."""
    A = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    F = (np.eye(3) - K @ H) @ A
    lam, V = np.linalg.eig(F)
    W = np.linalg.solve(V, K)            # modal input matrix
    m0 = np.linalg.solve(V, x0.astype(V.dtype))
    u = W[:, 0:1] * z0[None, :] + W[:, 1:2] * z1[None, :]
    modes = np.empty_like(u)
    for i in range(3):
        zi = np.array([lam[i] * m0[i]])
        modes[i], _ = lfilter([1.0], [1.0, -lam[i]], u[i], zi=zi)
    return (V @ modes).real.T


def run_fast(theta_meas: np.ndarray, gyro: np.ndarray, dt: float, params: dict,
             tol: float = 1e-14, resume_tol: float = RESUME_TOL) -> FastResult:
    """Run the attitude filter over whole arrays.

    Parameters
    ----------
    theta_meas : ndarray
        Accelerometer pitch ``atan2(-a_x, a_z)`` per sample, rad.
    gyro : ndarray
        Gyro pitch rate per sample, rad/s.
    dt : float
        Sampling period, s.
    params : dict
        :class:`AttitudeKalman` parameters (``gate`` included).
    tol : float
        Convergence of the gain sequence, relative.

    Returns
    -------
    FastResult
        Equal to :meth:`AttitudeKalman.update` step by step to ~1e-12 (bit-identical
        over the transient steps and wherever the gate made it replay the online code).
    """
    z0 = np.ascontiguousarray(theta_meas, dtype=np.float64)
    z1 = np.ascontiguousarray(gyro, dtype=np.float64)
    n = z0.size
    out = np.empty((n, 3))
    # the gate acts only inside the stretches replayed step by step below: elsewhere the
    # fast path found no innovation beyond it, so False there is exact
    res = FastResult(out[:, 0], out[:, 1], out[:, 2], rejected=np.zeros(n, dtype=bool))
    if n == 0:
        return res
    g = gain_sequence(dt, params, n, tol)
    gate = float(params.get("gate", 0.0))
    r0 = float(params.get("r_theta", 4e-4))
    # the online filter starts from the first measurement
    x0 = (float(z0[0]), float(z1[0]), 0.0)
    nc = min(g.n_c, n)
    res.n_transient = nc
    _transient(z0[:nc], z1[:nc], g.K[:nc], dt, x0, out, 0)
    k = nc
    if k < n:
        out[k:] = _steady(z0[k:], z1[k:], g.K[-1], dt, out[k - 1].copy())
    if gate <= 0.0:
        return res
    # the gate: find the first step it acts on, replay the online filter from there
    pos = 0
    while True:
        first = _first_gated(z0, out, g, dt, gate, r0, pos, x0)
        if first < 0:
            return res
        kf = _online_at(first, out, g, dt, params, x0)
        quiet = 0
        k = first
        upd = kf.update
        rows = []
        z0l = z0[first:].tolist()
        z1l = z1[first:].tolist()
        for a, b in zip(z0l, z1l, strict=True):
            upd(a, b)
            rows.append((kf.theta, kf.omega, kf.bias))
            k += 1
            if kf.r0_eff != r0:
                res.gated += 1
                res.rejected[k - 1] = True
                quiet = 0
            else:
                quiet += 1
                if quiet >= QUIET_STEPS and quiet % 16 == 0 and _on_nominal(
                        kf, g, k - 1, resume_tol):
                    break
        out[first:k] = rows
        res.stepped += k - first
        if k >= n:
            return res
        # resume the fast path from the online filter's state at k - 1
        x = np.array([kf.theta, kf.omega, kf.bias])
        if k < g.n_c:
            _transient(z0[k:g.n_c], z1[k:g.n_c], g.K[k:g.n_c], dt, tuple(x), out, k)
            k2 = g.n_c
            if k2 < n:
                out[k2:] = _steady(z0[k2:], z1[k2:], g.K[-1], dt, out[k2 - 1].copy())
        else:
            out[k:] = _steady(z0[k:], z1[k:], g.K[-1], dt, x)
        pos = k


def _first_gated(z0: np.ndarray, out: np.ndarray, g: Gains, dt: float, gate: float,
                 r0: float, pos: int, x0: tuple[float, float, float]) -> int:
    """First step ``>= pos`` whose pitch innovation exceeds the gate, or -1."""
    n = z0.size
    th_prev = np.empty(n - pos)
    if pos == 0:
        th_prev[0] = x0[0] + dt * x0[1]
        th_prev[1:] = out[:n - 1, 0] + dt * out[:n - 1, 1]
    else:
        th_prev[:] = out[pos - 1:n - 1, 0] + dt * out[pos - 1:n - 1, 1]
    y0 = z0[pos:] - th_prev
    pp = np.full(n - pos, g.Ppred00[-1])
    m = max(0, min(g.n_c, n) - pos)
    if m:
        pp[:m] = g.Ppred00[pos:pos + m]
    hit = np.flatnonzero(y0 * y0 > gate * gate * (pp + r0))
    return int(hit[0]) + pos if hit.size else -1


def _online_at(k: int, out: np.ndarray, g: Gains, dt: float, params: dict,
               x0: tuple[float, float, float]) -> AttitudeKalman:
    """An online filter holding the state and covariance after step ``k - 1``."""
    kf = AttitudeKalman(dt=dt, **{key: params[key] for key in KF_KEYS if key in params})
    if k == 0:
        return kf
    kf.initialised = True
    kf.theta, kf.omega, kf.bias = (float(v) for v in out[k - 1])
    p = g.P[min(k - 1, g.n_c - 1)]
    kf.p00, kf.p01, kf.p02, kf.p11, kf.p12, kf.p22 = (float(v) for v in p)
    return kf


def _on_nominal(kf: AttitudeKalman, g: Gains, k: int, tol: float) -> bool:
    """Whether the filter's covariance is back on the nominal sequence at step ``k``."""
    p = g.P[min(k, g.n_c - 1)]
    mine = (kf.p00, kf.p01, kf.p02, kf.p11, kf.p12, kf.p22)
    return all(abs(a - b) <= tol * abs(b) + 1e-300 for a, b in zip(mine, p, strict=True))


def run_step(theta_meas: np.ndarray, gyro: np.ndarray, dt: float,
             params: dict, rejected: np.ndarray | None = None) -> np.ndarray:
    """The online filter step by step (the reference); returns ``(n, 3)`` θ, ω, b.

    ``rejected``: a bool array of ``n`` samples, filled with whether the gate acted on
    each update (:attr:`AttitudeKalman.gated`); the estimates are the same either way.
    """
    kf = AttitudeKalman(dt=dt, **{key: params[key] for key in KF_KEYS if key in params})
    z0 = np.asarray(theta_meas, float)
    z1 = np.asarray(gyro, float)
    out = np.empty((z0.size, 3))
    upd = kf.update
    for s in range(0, z0.size, 65536):   # blocks: no Python list of the whole log
        rows = []
        if rejected is None:
            for a, b in zip(z0[s:s + 65536].tolist(), z1[s:s + 65536].tolist(),
                            strict=True):
                upd(a, b)
                rows.append((kf.theta, kf.omega, kf.bias))
            out[s:s + len(rows)] = rows
        else:
            flags = []
            for a, b in zip(z0[s:s + 65536].tolist(), z1[s:s + 65536].tolist(),
                            strict=True):
                upd(a, b)
                rows.append((kf.theta, kf.omega, kf.bias))
                flags.append(kf.gated)
            out[s:s + len(rows)] = rows
            rejected[s:s + len(flags)] = flags
    return out


def rejection_stats(rejected: np.ndarray, dt: float, t: np.ndarray | None = None
                    ) -> dict[str, float | int | None]:
    """How much of a log the gate rejected (de-weighted) the accelerometer on.

    Parameters
    ----------
    rejected : ndarray of bool
        Per filter update, whether the gate acted (:func:`run_step`,
        :attr:`FastResult.rejected`).
    dt : float
        Sampling period, s.
    t : ndarray, optional
        Time of each update, s (default ``k dt``): the longest stretch's start.

    Returns
    -------
    dict
        ``ticks`` (updates), ``rejected`` (updates the gate acted on), ``fraction``
        (``rejected / ticks``), ``longest_ticks`` and ``longest_s`` (the longest run of
        consecutive rejected updates, ticks and ``ticks · dt`` s), ``longest_start_s``
        (time of its first update, None without any).
    """
    r = np.asarray(rejected, dtype=bool)
    n = int(r.size)
    k = int(r.sum())
    out: dict[str, float | int | None] = {
        "ticks": n, "rejected": k, "fraction": k / n if n else 0.0,
        "longest_ticks": 0, "longest_s": 0.0, "longest_start_s": None}
    if k:
        # runs of True: starts where r rises, ends where it falls (padded with False)
        edges = np.flatnonzero(np.diff(np.concatenate(([0], r.view(np.int8), [0]))))
        starts, ends = edges[0::2], edges[1::2]
        i = int(np.argmax(ends - starts))  # the first of the longest
        length = int(ends[i] - starts[i])
        start = int(starts[i])
        out.update(longest_ticks=length, longest_s=length * float(dt),
                   longest_start_s=float(t[start]) if t is not None else start * float(dt))
    return out


#: The accelerometer's pitch as a log may carry it, in the order taken: the accelerations
#: (the online filter's own measurement, ``controllers/frontend.py``), else the angle the
#: robot logged (canonical channel ``acc_pitch``, rad).
PITCH_SOURCES = (("acc_x", "acc_z"), ("acc_pitch",))


def pitch_source(columns: Any) -> tuple[str, ...] | None:
    """The channels the accelerometer's pitch is taken from among ``columns``
    (:data:`PITCH_SOURCES`, first complete one), or None."""
    return next((s for s in PITCH_SOURCES if set(s) <= set(columns)), None)


def accelerometer_pitch(frame: Any, rows: Any = slice(None)) -> np.ndarray:
    """The accelerometer's pitch of ``frame``'s ``rows``, rad: :func:`theta_acc` of
    ``acc_x``, ``acc_z`` where the log has them, else its ``acc_pitch`` as logged (a
    robot that logs the angle needs no made-up accelerations)."""
    src = pitch_source(frame)
    if src is None:
        raise KeyError("acc_x, acc_z or acc_pitch")
    if len(src) == 2:
        return theta_acc(frame["acc_x"].to_numpy()[rows], frame["acc_z"].to_numpy()[rows])
    return np.asarray(frame["acc_pitch"].to_numpy(dtype=np.float64)[rows], dtype=np.float64)


def theta_acc(acc_x: np.ndarray, acc_z: np.ndarray) -> np.ndarray:
    """Accelerometer pitch ``atan2(-a_x, a_z)`` with :func:`math.atan2` (the online one)."""
    ax = -np.asarray(acc_x, float)
    az = np.asarray(acc_z, float)
    out = np.empty(ax.size)
    for s in range(0, ax.size, 65536):  # blocks: no Python list of the whole log
        out[s:s + 65536] = list(map(math.atan2, ax[s:s + 65536].tolist(),
                                    az[s:s + 65536].tolist()))
    return out
