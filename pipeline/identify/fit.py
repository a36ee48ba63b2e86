"""The fit: equation error, then output error over short windows, then the uncertainty.

1. **Equation error** (linear least squares, :func:`equation_error`): the two pitch-plane
   equations with every term measured — ``θ̈`` from the gyro, the wheel angle rate ``φ̇``
   and ``ẍ = r (φ̈ + θ̈)`` from the encoders, all through one Savitzky–Golay filter — and the
   gravity term of the pitch equation replaced by the accelerometer
   (``g sin θ = ẍ cos θ + h θ̈ − a_x``), which removes the need for an unbiased pitch::

       M L (cos θ θ̈ − sin θ ω²) − K_m i/r + 2 b_m φ̇/r + b_r ẋ = F − K_x ẍ
       (K_θ − M L h) θ̈ + M L a_x + M L (β − α) a_z + K_m i − 2 b_m φ̇ = F h_F cos θ

   linear in ``(K_θ − M L h, M L, M L (β − α), K_m, b_m, b_r)``; the known ``K_x`` (``M``
   weighed) sets the scale. It is the starting point.
2. **Output error** (:func:`output_error`): the log is cut into windows of ``window_s``;
   each window is integrated (:func:`~.model.simulate_windows`) from its own initial state
   and gyro bias — fitted with it, started at the Kalman filter's estimate — and the
   predicted accelerometer, gyro and encoder are compared with the log, each channel
   weighted by its noise. The open-loop plant is unstable (pole +3.7 rad/s): it is never
   integrated over more than one window. ``scipy.optimize.least_squares`` with the
   Jacobian's sparsity (a window's residuals depend on the global parameters and its own
   five).
3. **Uncertainty** (:func:`uncertainty`): the window states profiled out of the Jacobian
   (Schur complement per window) give the global parameters' Fisher matrix; its inverse
   times the residual variance is the covariance. A bootstrap over windows (one
   Gauss–Newton step from the optimum per resample, with the same per-window blocks)
   checks it; the 95 % interval uses the larger of the two standard errors.
4. **Identifiability** (:func:`identifiability`): eigen-decomposition (the SVD of the scaled
   Jacobian) of the scaled Fisher matrix, with the CoG angle ``α`` added beside the
   mounting offset ``β``. A direction whose scaled standard error exceeds 0.1 (10 % of a
   parameter's nominal value, 0.5 mrad of an angle) is poorly determined; a parameter
   whose own scaled standard error exceeds it is *not identifiable*, and the
   well-determined combination it takes part in is reported.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from scorpio.errors import ConfigError
from scorpio.pipeline.identify import axle
from scorpio.pipeline.identify.experiment import Experiment
from scorpio.pipeline.identify.model import (
    ALPHA_SCALE,
    FITTABLE,
    LOCAL_SCALE,
    _segments,
    _sg,
    simulate_windows,
    smoothed_motion,
)

#: Scaled standard error above which a parameter or direction is not identifiable.
SE_LIMIT = 0.1
CHANNELS = ("acc_x", "acc_z", "gyro", "enc")


def equation_error(exp: Experiment, p: Mapping[str, float], free: Sequence[str]) -> dict:
    """Linear least-squares estimate of the free parameters (see the module docstring).

    Returns
    -------
    dict
        Parameter values by FMU name (the fixed ones as given) and ``rows`` used.
    """
    dt, r, h, M = exp.dt, p["r"], p["h_imu"], p["M"]
    Kx0 = 2 * p["m"] + 2 * p["J_W"] / r**2
    sm = smoothed_motion(exp, r)
    rows, th, om, thdd, phid, xdd = (sm[k] for k in ("rows", "th", "om", "thdd", "phid",
                                                     "xdd"))
    v = r * (phid + om)
    # the same smoothing on every regressor, so that the filtered equation still holds
    i = _sg(exp.i_sample, dt)
    F = _sg(exp.F_sample, dt)
    ax, az = _sg(np.nan_to_num(exp.acc_x), dt), _sg(np.nan_to_num(exp.acc_z), dt)
    cth, sth = np.cos(th), np.sin(th)
    z = np.zeros(len(th))
    # columns: A = K_th - M L h, ML, C = ML (beta - alpha), K_m, b_m, b_r, M
    eq1 = np.column_stack([z, cth * thdd - sth * om**2, z, -i / r, 2 * phid / r, v, xdd])
    rhs1 = F - Kx0 * xdd
    eq2 = np.column_stack([thdd, ax, az, i, -2 * phid, z, z])
    rhs2 = F * p["h_F"] * cth
    names = ["A", "ML", "C", "K_m", "b_motor", "b_roll", "M"]
    known = {"K_m": p["K_m"], "b_motor": p["b_motor"], "b_roll": p["b_roll"], "M": M}
    fixed = [n for n in ("K_m", "b_motor", "b_roll", "M") if n not in free]
    if "M" not in free:
        rhs1 = rhs1 - M * xdd
    keep = [j for j, n in enumerate(names) if n not in fixed]
    X1, X2 = eq1[rows], eq2[rows]
    y1, y2 = rhs1[rows], rhs2[rows]
    for j, n in enumerate(names):
        if n in fixed and n != "M":
            y1 = y1 - X1[:, j] * known[n]
            y2 = y2 - X2[:, j] * known[n]
    X1, X2 = X1[:, keep], X2[:, keep]
    w1 = w2 = 1.0
    for _ in range(2):  # weights: each equation by its residual's spread
        X = np.vstack([X1 * w1, X2 * w2])
        y = np.concatenate([y1 * w1, y2 * w2])
        sol, *_ = np.linalg.lstsq(X, y, rcond=None)
        w1 = 1.0 / max(np.std(X1 @ sol - y1), 1e-12)
        w2 = 1.0 / max(np.std(X2 @ sol - y2), 1e-12)
    u = dict(known)
    u.update({names[j]: float(s) for j, s in zip(keep, sol, strict=True)})
    Mv = u["M"]
    out = dict(p)
    if "L" in free or "J_p" in free:
        out["L"] = u["ML"] / Mv
        out["J_p"] = u["A"] + u["ML"] * h - u["ML"] ** 2 / Mv
    for n in ("K_m", "b_motor", "b_roll", "M"):
        if n in free:
            out[n] = u[n]
    if "imu_pitch_offset" in free:
        out["imu_pitch_offset"] = u["C"] / u["ML"]
    # a wild equation-error value (a log with little excitation) is no starting point
    for n in free:
        nominal = p[n]
        if n != "imu_pitch_offset" and not (0.2 * abs(nominal) < out[n] < 5 * abs(nominal)):
            out[n] = nominal
        if n == "imu_pitch_offset" and not abs(out[n]) < 0.2:
            out[n] = 0.0
    return {"params": {n: float(out[n]) for n in free}, "rows": int(rows.sum())}


@dataclass
class Windows:
    """The log cut into windows of equal length (index arrays into the experiment).

    ``model``: ``"current"`` (the plant's equations, :mod:`.model`, driven by the motor
    currents or torques in ``i_step``/``i_sample``) or a wheel command
    (``"wheel_velocity"``, ``"wheel_acceleration"``: :mod:`.axle`, the command in
    ``i_step``/``i_sample``). ``scales``: each free parameter's scale (the unknowns are
    value/scale); ``local_scale``: that of the per-window states; ``channels``: the
    measured channels compared.
    """

    start: np.ndarray
    n: int
    meas: dict
    sigma: dict
    i_step: np.ndarray
    F_step: np.ndarray
    i_sample: np.ndarray
    F_sample: np.ndarray
    model: str = "current"
    scales: Mapping[str, float] = field(default_factory=lambda: dict(FITTABLE))
    local_scale: np.ndarray = field(default_factory=lambda: LOCAL_SCALE)
    channels: tuple[str, ...] = CHANNELS


#: The output-error window's range, s. At least 40 controller periods (0.2 s): a shorter
#: window holds too little of the slow dynamics (the mechanical time constants are
#: >= 0.27 s) to tell the parameters from its own initial state. At most 1.5 s: the
#: open-loop plant is unstable (pole +3.7 rad/s), a window's prediction error grows as
#: e^(3.7 t) — x250 over 1.5 s, x1600 over 2 s, x1e8 over 5 s — and the fit crawls to
#: its iteration limit (a 12 s log: 2 s windows took 466 s on a loaded machine, a 5 s
#: window ran past 120 s), while the time per iteration grows with the window's steps.
WINDOW_MIN_S, WINDOW_MAX_S = 0.2, 1.5
#: Iteration limit of a wheel-command fit (:mod:`.axle`).
WHEEL_MAX_ITER = 100


def check_window(window_s: float, exp: Experiment | None = None) -> None:
    """Refuse an output-error window outside [:data:`WINDOW_MIN_S`, :data:`WINDOW_MAX_S`]
    or, given the experiment, one too long for two windows in its usable stretches.

    Raises
    ------
    ConfigError
        ``--window ...`` with the range or the longest window the log allows.
    """
    import math

    if not (math.isfinite(window_s) and WINDOW_MIN_S <= window_s <= WINDOW_MAX_S):
        why = ("a shorter window holds too little of the dynamics" if window_s < WINDOW_MIN_S
               else "the open-loop plant is unstable: a longer window's prediction diverges")
        raise ConfigError(f"--window {window_s:g}: expected {WINDOW_MIN_S:g} to "
                          f"{WINDOW_MAX_S:g} s ({why})")
    if exp is None:
        return
    n = int(round(window_s / exp.dt))
    segs = [b - a for a, b in _segments(exp.usable)]
    if sum(s // n for s in segs) < 2:
        longest = max(segs, default=0) * exp.dt
        total = sum(segs) * exp.dt
        raise ConfigError(f"--window {window_s:g}: {exp.path} has {total:.2f} s of usable "
                          f"samples (longest stretch {longest:.2f} s), fewer than two "
                          f"{window_s:g} s windows; choose a shorter --window or a longer log")


def make_windows(exp: Experiment, window_s: float, p: Mapping[str, float],
                 scales: Mapping[str, float] | None = None) -> Windows:
    """Non-overlapping windows of ``window_s`` inside the usable stretches (``scales``:
    the free parameters' scales, default :data:`~.model.FITTABLE`)."""
    n = int(round(window_s / exp.dt))
    starts = []
    for a, b in _segments(exp.usable):
        starts += list(range(a, b - n + 1, n))
    if len(starts) < 2:
        raise ConfigError(f"{exp.path}: fewer than two {window_s:g} s windows of usable "
                          "samples")
    st = np.asarray(starts)
    idx = st[:, None] + np.arange(n)[None, :]
    channels = channels_of(exp)
    meas = {"gyro": exp.gyro[idx], "enc": exp.enc[idx]}
    if exp.acc_pitch is not None and "acc_pitch" in channels:
        meas["acc_pitch"] = exp.acc_pitch[idx]
    else:
        meas["acc_x"], meas["acc_z"] = exp.acc_x[idx], exp.acc_z[idx]
    # noise of each channel: the spread of its second difference (white noise: sqrt(6)
    # times the noise; the motion of a 200 Hz signal adds little), the encoder's count
    # quantization as a floor
    sigma = {}
    for c in (c for c in channels if c != "enc"):
        d2 = np.diff(meas[c], 2, axis=1).ravel()
        sigma[c] = float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6))
        sigma[c] = max(sigma[c], 1e-6)
    sigma["enc"] = float(2 * np.pi / p["enc_cpr"] / np.sqrt(12))
    model = "current" if exp.input in ("current", "torque") else exp.input
    local = LOCAL_SCALE if model == "current" else axle.LOCAL_SCALE[model]
    return Windows(st, n, meas, sigma, exp.i_step[idx], exp.F_step[idx], exp.i_sample[idx],
                   exp.F_sample[idx], model, dict(scales or FITTABLE), local, channels)


def channels_of(exp: Experiment) -> tuple[str, ...]:
    """The measured channels the output error compares: ``acc_x``, ``acc_z``, ``gyro``,
    ``enc``, or for a log that carries only the accelerometer's angle (a wheel-command
    input) ``acc_pitch``, ``gyro``, ``enc``."""
    if exp.input in axle.COMMANDS and exp.acc_pitch is not None and (
            exp.acc_x is None or not np.isfinite(exp.acc_x).any()):
        return ("acc_pitch", "gyro", "enc")
    return CHANNELS


@dataclass
class OutputErrorFit:
    """Result of :func:`output_error`."""

    free: list[str]
    params: dict
    locals: np.ndarray
    z: np.ndarray
    jac: object
    residual: np.ndarray
    cost: float
    nfev: int
    wall_s: float
    windows: Windows
    pred: dict = field(default_factory=dict)
    status: str = ""
    converged: bool = True
    correlation_times: dict = field(default_factory=dict)


def _unpack(z: np.ndarray, free: Sequence[str], W: int, base: Mapping[str, float],
            win: Windows) -> tuple[dict, np.ndarray]:
    g = len(free)
    p = dict(base)
    for j, n in enumerate(free):
        p[n] = z[j] * win.scales[n]
    loc = z[g:].reshape(W, len(win.local_scale)) * win.local_scale
    return p, loc


def _simulate(p: Mapping[str, float], alpha: float, loc: np.ndarray, win: Windows,
              dt: float) -> dict[str, np.ndarray]:
    """The windows' prediction by the model of ``win`` (:attr:`Windows.model`)."""
    if win.model == "current":
        return simulate_windows(p, alpha, loc, win.i_step, win.F_step, win.i_sample,
                                win.F_sample, dt)
    return axle.simulate_windows(p, alpha, loc, win.i_step, dt, win.model,
                                 acc_pitch="acc_pitch" in win.channels)


def residuals(z: np.ndarray, free: Sequence[str], base: Mapping[str, float], win: Windows,
              dt: float, alpha: float = 0.0) -> np.ndarray:
    """Weighted residuals ``(prediction − log)/σ``, window-major ``[w, channel, k]``."""
    W = len(win.start)
    p, loc = _unpack(z, free, W, base, win)
    pred = _simulate(p, alpha, loc, win, dt)
    r = np.stack([(pred[c] - win.meas[c]) / win.sigma[c] for c in win.channels], axis=1)
    return r.ravel()


def initial_locals(exp: Experiment, win: Windows, p: Mapping[str, float]) -> np.ndarray:
    """Each window's ``[x0, v0, θ0, ω0, b]`` from the Kalman filter and the encoders (a
    wheel-command model: :func:`.axle.initial_locals`)."""
    st = win.start
    if win.model != "current":
        return axle.initial_locals(exp, st, p)
    beta = p["imu_pitch_offset"]
    th = np.nan_to_num(exp.theta_kf[st]) - beta
    om = np.nan_to_num(exp.omega_kf[st])
    phid = _sg(np.where(exp.usable, exp.enc, 0.0), exp.dt, 1)[st]
    x0 = p["r"] * (exp.enc[st] + th)
    v0 = p["r"] * (phid + om)
    b = np.nan_to_num(exp.bias_kf[st])
    return np.column_stack([x0, v0, th, om, b])


def _jacobian(z: np.ndarray, r0: np.ndarray, free: Sequence[str], base, win: Windows,
              dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward-difference Jacobian in its block structure: ``G`` (W, rows, globals) and
    ``S`` (W, rows, 5). A window's residuals depend only on its own five states, so one
    simulation with local ``j`` perturbed in every window gives column ``j`` of all of
    them: 5 + len(free) simulations per Jacobian, all in one batched simulation."""
    return _jacobian_batched(z, r0.reshape(len(win.start), -1), free, base, win, dt)


def _residuals_many(Z: np.ndarray, free: Sequence[str], base, win: Windows, dt: float
                    ) -> np.ndarray:
    """:func:`residuals` of several unknown vectors ``Z`` (k, nz) in one simulation of
    k × W windows: the integration's Python loop runs once for all the Jacobian's columns
    instead of once per column (elementwise the same arithmetic: the same numbers)."""
    W, k = len(win.start), len(Z)
    unpacked = [_unpack(z, free, W, base, win) for z in Z]
    p = dict(base)
    for n in free:
        p[n] = np.repeat([u[0][n] for u in unpacked], W)
    loc = np.concatenate([u[1] for u in unpacked])
    def tile(a: np.ndarray) -> np.ndarray:
        return np.tile(a, (k, 1))

    if win.model == "current":
        pred = simulate_windows(p, 0.0, loc, tile(win.i_step), tile(win.F_step),
                                tile(win.i_sample), tile(win.F_sample), dt)
    else:
        pred = axle.simulate_windows(p, 0.0, loc, tile(win.i_step), dt, win.model,
                                     acc_pitch="acc_pitch" in win.channels)
    r = np.stack([(pred[c] - np.tile(win.meas[c], (k, 1))) / win.sigma[c]
                  for c in win.channels], axis=1)
    return r.reshape(k, W, -1)


def _jacobian_batched(z: np.ndarray, R0: np.ndarray, free: Sequence[str], base,
                      win: Windows, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_jacobian` with every perturbed simulation in one :func:`_residuals_many`."""
    W, g, nl = len(win.start), len(free), len(win.local_scale)
    Z, steps = [], []
    for j in range(g):
        h = 1e-6 * max(1.0, abs(z[j]))
        zz = z.copy()
        zz[j] += h
        Z.append(zz)
        steps.append(np.full(W, h))
    for j in range(nl):
        zz = z.copy()
        cols = g + nl * np.arange(W) + j
        h = 1e-6 * np.maximum(1.0, np.abs(z[cols]))
        zz[cols] += h
        Z.append(zz)
        steps.append(h)
    R = _residuals_many(np.asarray(Z), free, base, win, dt)
    D = (R - R0[None]) / np.asarray(steps)[:, :, None]  # (g + nl, W, rows)
    return np.moveaxis(D[:g], 0, 2), np.moveaxis(D[g:], 0, 2)


def _block_lm(z: np.ndarray, free: Sequence[str], base, win: Windows, dt: float,
              lo: np.ndarray, max_iter: int) -> tuple[np.ndarray, np.ndarray, int, str]:
    """Levenberg–Marquardt on the block-arrow normal equations (globals + per-window
    states): each window's 5×5 block is eliminated by its Schur complement, so a step
    costs a few small solves besides the 5 + len(free) simulations of the Jacobian.

    Written here rather than left to ``least_squares``: its sparse trust-region solver
    (LSMR) on the ~300–600 columns took most of the 54 s a 60 s log needed (see
    docs/identification.md); this reaches the same optimum in a few seconds.
    """
    W, g, nl = len(win.start), len(free), len(win.local_scale)
    r = residuals(z, free, base, win, dt)
    cost = 0.5 * float(r @ r)
    lam = 1e-3
    it = 0
    msg = "maximum number of iterations reached"
    while it < max_iter:
        it += 1
        G, S = _jacobian(z, r, free, base, win, dt)
        R = r.reshape(W, -1)
        Hgg = np.einsum("wri,wrj->ij", G, G)
        Hgl = np.einsum("wri,wrj->wij", G, S)
        Hll = np.einsum("wri,wrj->wij", S, S)
        bg = np.einsum("wri,wr->i", G, R)
        bl = np.einsum("wri,wr->wi", S, R)
        dg_ = np.diag(Hgg).copy()
        dl_ = np.diagonal(Hll, axis1=1, axis2=2).copy()
        improved = False
        for _ in range(12):
            Hl = Hll + lam * dl_[:, :, None] * np.eye(nl)[None]
            Hl_inv = np.linalg.inv(Hl)
            T = np.einsum("wij,wjk->wik", Hgl, Hl_inv)  # (W, g, 5)
            A = Hgg + lam * np.diag(dg_) - np.einsum("wik,wjk->ij", T, Hgl)
            b = bg - np.einsum("wik,wk->i", T, bl)
            dgl = -np.linalg.solve(A, b)
            dll = -np.einsum("wij,wj->wi", Hl_inv, bl + np.einsum("wij,i->wj", Hgl, dgl))
            zn = z + np.concatenate([dgl, dll.ravel()])
            zn = np.maximum(zn, lo)
            rn = residuals(zn, free, base, win, dt)
            cn = 0.5 * float(rn @ rn)
            if np.isfinite(cn) and cn < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            msg = "no further decrease of the cost"
            break
        rel = (cost - cn) / max(cost, 1e-300)
        # no globals (the locals alone, --holdout's prediction): the cost decides
        step = float(np.max(np.abs(zn[:g] - z[:g]) / np.maximum(1.0, np.abs(z[:g])))) \
            if g else 1.0
        z, r, cost = zn, rn, cn
        lam = max(lam / 10.0, 1e-9)
        if rel < 1e-10 or step < 1e-9:
            msg = "converged (relative cost decrease < 1e-10 or step < 1e-9)"
            break
    return z, r, it, msg


def correlation_times(r: np.ndarray, win: Windows, max_lag: int = 100) -> dict[str, float]:
    """Integrated autocorrelation time ``1 + 2 Σ ρ_k`` of each channel's residuals within
    the windows (summed until the autocorrelation first drops below zero): 1 for white
    residuals, the number of samples one independent sample is worth otherwise."""
    W = len(win.start)
    R = r.reshape(W, len(win.channels), win.n)
    out = {}
    for j, c in enumerate(win.channels):
        x = R[:, j, :] - R[:, j, :].mean(axis=1, keepdims=True)
        var = float(np.mean(x * x))
        tau = 1.0
        for k in range(1, min(max_lag, win.n - 1)):
            rho = float(np.mean(x[:, k:] * x[:, :-k])) / var if var > 0 else 0.0
            if rho <= 0:
                break
            tau += 2 * rho
        out[c] = tau
    return out


def output_error(exp: Experiment, start: Mapping[str, float], base: Mapping[str, float],
                 free: Sequence[str], window_s: float = 1.0, max_iter: int = 30,
                 solver: str = "block") -> OutputErrorFit:
    """Fit the free parameters and every window's initial state by output error.

    ``solver = "block"``: :func:`_block_lm`; ``"least_squares"``: scipy's
    ``least_squares`` (trust-region reflective, sparse Jacobian) on the same residuals,
    kept as the cross-check the benchmark runs.
    """
    t0 = time.perf_counter()
    p0 = {**base, **start}
    wheel = exp.input in axle.COMMANDS
    if wheel:
        # a speed command's fit zig-zags down a long valley (the lag against the gain) for
        # 40-60 iterations; its batched Jacobian makes one iteration cheap
        max_iter = max(max_iter, WHEEL_MAX_ITER)
    win = make_windows(exp, window_s, p0, axle.scales(start) if wheel else None)
    W, g = len(win.start), len(free)
    loc0 = initial_locals(exp, win, p0)
    z0 = np.concatenate([[p0[n] / win.scales[n] for n in free],
                         (loc0 / win.local_scale).ravel()])
    lo = np.full(len(z0), -np.inf)
    for j, n in enumerate(free):
        if n in ("L", "J_p", "K_m", "M", "input_gain"):
            lo[j] = 0.05
        elif n in ("b_motor", "b_roll"):
            lo[j] = 0.0
        elif n == "input_lag":
            # a lag below a fraction of the step is not determined by the log (and RK4 of
            # the stiff lag diverges below dt/2.8): held at dt/2
            lo[j] = 0.5 * exp.dt / win.scales[n]
    z0 = np.maximum(z0, lo)
    if solver not in ("block", "least_squares"):
        raise ConfigError(f"solver {solver!r}: expected 'block' or 'least_squares'")

    def solve(z_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, str]:
        if solver == "block":
            return _block_lm(z_start, free, base, win, exp.dt, lo, max_iter)
        nr, nl = len(win.channels) * win.n, len(win.local_scale)
        sp = lil_matrix((W * nr, g + nl * W), dtype=np.int8)
        for w in range(W):
            sp[w * nr:(w + 1) * nr, :g] = 1
            sp[w * nr:(w + 1) * nr, g + nl * w:g + nl * w + nl] = 1
        res = least_squares(residuals, np.maximum(z_start, lo + 1e-9), bounds=(lo, np.inf),
                            jac_sparsity=sp.tocsr(), method="trf", x_scale="jac",
                            max_nfev=10 * max_iter, args=(free, base, win, exp.dt),
                            ftol=1e-10, xtol=1e-10, gtol=1e-10)
        return res.x, res.fun, int(res.nfev), str(res.message)

    z, r, nfev, msg = solve(z0)
    if wheel:
        # the scales were the start's (a small robot's values are not Scorpio's): now the
        # optimum's, so that a scaled standard error of 0.1 is 10 % of the estimate
        for j, n in enumerate(free):
            if n not in ("imu_pitch_offset", "input_lag") and z[j] > 0:
                new = z[j] * win.scales[n]
                z[j], win.scales[n] = 1.0, new
            elif n == "input_lag":
                new = max(z[j] * win.scales[n], axle.LAG_SCALE_MIN)
                z[j], win.scales[n] = z[j] * win.scales[n] / new, new
                lo[j] = 0.5 * exp.dt / new
    tau = correlation_times(r, win)
    if max(tau.values()) > 1.5:
        # correlated residuals (the encoder's count quantization while the wheels barely
        # turn, the bias drift) carry less information than white ones: the channels are
        # re-weighted by sqrt(tau) and the fit polished, so that neither the estimate nor
        # its standard error treats them as independent samples
        for c in win.channels:
            win.sigma[c] *= float(np.sqrt(tau[c]))
        z, r, n2, msg = solve(z)
        nfev += n2
    G, S = _jacobian(z, r, free, base, win, exp.dt)
    p, loc = _unpack(z, free, W, base, win)
    pred = _simulate(p, 0.0, loc, win, exp.dt)
    # the iteration limit in a flat valley is no optimum: its Jacobian's standard errors
    # do not describe the estimate (a log without excitation ends there)
    converged = not msg.startswith("maximum") and "exceeded" not in msg
    return OutputErrorFit(list(free), {n: float(p[n]) for n in free}, loc, z, (G, S),
                          r, 0.5 * float(r @ r), nfev, time.perf_counter() - t0, win, pred,
                          msg, converged, tau)


def _blocks(fit: OutputErrorFit, extra: np.ndarray | None = None):
    """Per window: the profiled Fisher block ``A_w`` and gradient ``g_w`` of the globals
    (the window's own five states eliminated by their Schur complement); ``extra``: more
    global columns (the CoG angle's), residual-ordered."""
    G, S = fit.jac
    W = G.shape[0]
    if extra is not None:
        G = np.concatenate([G, extra.reshape(W, -1, 1)], axis=2)
    R = fit.residual.reshape(W, -1)
    A, Gr = [], []
    for w in range(W):
        Q, _ = np.linalg.qr(S[w])
        Gp = G[w] - Q @ (Q.T @ G[w])
        rp = R[w] - Q @ (Q.T @ R[w])
        A.append(Gp.T @ Gp)
        Gr.append(Gp.T @ rp)
    return np.asarray(A), np.asarray(Gr)


def uncertainty(fit: OutputErrorFit, n_boot: int = 200, seed: int = 0) -> dict:
    """Standard errors (Jacobian and bootstrap over windows), 95 % intervals, correlation.

    Returns
    -------
    dict
        ``se_jac``, ``se_boot``, ``se``, ``lo``, ``hi`` (by parameter, SI), ``corr``
        (matrix, free-parameter order), ``sigma2`` (residual variance, 1 = the noise
        the channels were weighted by).
    """
    A, G = _blocks(fit)
    W = len(A)
    nres = fit.residual.size
    npar = len(fit.free) + len(fit.windows.local_scale) * W
    sigma2 = float(np.sum(fit.residual**2) / max(nres - npar, 1))
    Fi = A.sum(axis=0)
    cov_z = sigma2 * np.linalg.pinv(Fi)
    scale = np.array([fit.windows.scales[n] for n in fit.free])
    cov = cov_z * np.outer(scale, scale)
    se_jac = np.sqrt(np.maximum(np.diag(cov), 0.0))
    rng = np.random.Generator(np.random.PCG64(seed))
    boot = []
    for _ in range(n_boot):
        pick = rng.integers(0, W, W)
        dz = -np.linalg.pinv(A[pick].sum(axis=0)) @ G[pick].sum(axis=0)
        boot.append(dz * scale)
    boot = np.asarray(boot)
    # robust spread (1.4826 MAD): where a parameter is weakly determined (M freed: the
    # scale rests on the few windows where the wheels' own inertia shows) a resample
    # without those windows is near-singular and its one linearised step unbounded,
    # a step no refit would take; those rare draws must not be the standard error
    med = np.median(boot, axis=0)
    se_boot = 1.4826 * np.median(np.abs(boot - med), axis=0)
    se_hac, lag = _newey_west(A, G, scale)
    se = np.maximum(np.maximum(se_jac, se_boot), se_hac)
    if fit.windows.model != "current":
        se = se * axle.SE_FACTOR
    d = np.where(se_jac > 0, se_jac, 1.0)
    corr = cov / np.outer(d, d)
    val = np.array([fit.params[n] for n in fit.free])
    # the sandwich rests on W window scores: Student's t with W - 1 degrees of freedom
    # (cluster-robust inference with few clusters), not the normal 1.96
    from scipy.stats import t as student_t

    q = float(student_t.ppf(0.975, max(W - 1, 1)))
    return {"sigma2": sigma2,
            "se_jac": dict(zip(fit.free, se_jac.tolist(), strict=True)),
            "se_boot": dict(zip(fit.free, se_boot.tolist(), strict=True)),
            "se_hac": dict(zip(fit.free, se_hac.tolist(), strict=True)),
            "se": dict(zip(fit.free, se.tolist(), strict=True)),
            "lo": dict(zip(fit.free, (val - q * se).tolist(), strict=True)),
            "hi": dict(zip(fit.free, (val + q * se).tolist(), strict=True)),
            "quantile": q, "hac_lag": lag,
            "corr": corr.tolist(), "n_boot": n_boot, "windows": W}


def _newey_west(A: np.ndarray, G: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, int]:
    """Standard errors of the sandwich ``F⁻¹ S F⁻¹`` (SI), ``F = Σ A_w`` the profiled
    Fisher matrix, ``S`` the Newey–West long-run covariance of the windows' profiled
    scores ``g_w = G_w`` (Bartlett weights up to ``⌈W^(1/3)⌉`` windows apart), and that lag.

    Why: the Jacobian's error assumes white residuals of the noise's variance, the
    bootstrap over windows independent windows; the residuals of a real log hold model
    error (the driver's response, the integration, unmodelled forces) that stays
    correlated within a window and from one window to the next. The score of each window
    sums its residuals (any correlation inside a window counted), the lags count the
    correlation between windows; ``statsmodels`` has the same estimator for regressions,
    not for this profiled nonlinear fit's blocks, hence written here.
    """
    W = len(G)
    lag = int(np.ceil(W ** (1.0 / 3.0)))
    g = G - G.mean(axis=0)
    S = g.T @ g
    for k in range(1, min(lag, W - 1) + 1):
        w = 1.0 - k / (lag + 1.0)
        C = g[k:].T @ g[:-k]
        S += w * (C + C.T)
    Finv = np.linalg.pinv(A.sum(axis=0))
    cov = Finv @ S @ Finv * np.outer(scale, scale)
    return np.sqrt(np.maximum(np.diag(cov), 0.0)), lag


def alpha_column(fit: OutputErrorFit, base: Mapping[str, float], dt: float) -> np.ndarray:
    """The Jacobian column of the CoG angle ``α`` (scaled by ``ALPHA_SCALE``) at the
    optimum, by central differences (α is not fitted: only β − α is determinable)."""
    e = 1e-3
    rp = residuals(fit.z, fit.free, base, fit.windows, dt, alpha=e * ALPHA_SCALE)
    rm = residuals(fit.z, fit.free, base, fit.windows, dt, alpha=-e * ALPHA_SCALE)
    return (rp - rm) / (2 * e)


def identifiability(fit: OutputErrorFit, base: Mapping[str, float], dt: float,
                    sigma2: float) -> dict:
    """Which parameters the log determines, and which combinations (module docstring).

    Returns
    -------
    dict
        ``parameters`` (scaled SE and the verdict per parameter, ``alpha`` included),
        ``directions`` (eigen-directions, scaled SE, components), ``combinations`` (the
        well-determined combinations a non-identifiable parameter takes part in).
    """
    names = list(fit.free)
    has_beta = "imu_pitch_offset" in names
    extra = alpha_column(fit, base, dt) if has_beta else None
    if has_beta:
        names = names + ["alpha"]
    A, _ = _blocks(fit, extra)
    Fi = A.sum(axis=0) / sigma2
    lam, V = np.linalg.eigh(Fi)
    lam = np.maximum(lam, 1e-300)
    se_dir = 1.0 / np.sqrt(lam)
    cov = V @ np.diag(1.0 / lam) @ V.T
    se_par = np.sqrt(np.maximum(np.diag(cov), 0.0))
    params = {}
    for j, n in enumerate(names):
        # from the error bars alone: a fit that stopped on its iteration limit is said so
        # (``converged``), its verdict is still its errors' (report.py adds the
        # calibrated interval's)
        params[n] = {"scaled_se": float(se_par[j]),
                     "identifiable": bool(se_par[j] <= SE_LIMIT)}
    dirs = []
    for i in np.argsort(se_dir)[::-1]:
        comp = {n: float(V[j, i]) for j, n in enumerate(names) if abs(V[j, i]) > 0.1}
        dirs.append({"scaled_se": float(se_dir[i]), "determined": bool(se_dir[i] <= SE_LIMIT),
                     "components": comp})
    combos = []
    bad = [n for n in names if not params[n]["identifiable"]]
    for d in dirs:
        if not d["determined"]:
            continue
        involved = [n for n in bad if abs(d["components"].get(n, 0.0)) > 0.3]
        if involved:
            combos.append({"parameters": involved, **d})
    out = {"limit": SE_LIMIT, "parameters": params, "directions": dirs,
           "combinations": combos,
           "scales": {**{n: fit.windows.scales[n] for n in fit.free}, "alpha": ALPHA_SCALE}}
    if has_beta:
        # the balance point as the IMU sees it, beta - alpha: its scaled SE from the same
        # covariance (the fitted offset is this difference, alpha being held at 0)
        jb, ja = names.index("imu_pitch_offset"), names.index("alpha")
        c = np.zeros(len(names))
        c[jb], c[ja] = fit.windows.scales["imu_pitch_offset"], -ALPHA_SCALE
        se_d = float(np.sqrt(max(c @ cov @ c, 0.0)))
        out["balance_offset"] = {"value": fit.params["imu_pitch_offset"], "se": se_d,
                                 "identifiable": bool(se_d <= SE_LIMIT * ALPHA_SCALE)}
    out["converged"] = fit.converged
    return out
