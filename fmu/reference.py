"""An independent integration of the plant's continuous equations (scipy ``solve_ivp``).

It shares nothing with the C model but the equations of ``docs/model.md`` §1
and the mass properties of :func:`scorpio.fmu.linear.body_properties`; the tests drive it
with the FMU's own motor currents and compare ``x`` and ``theta``. The drivers, limits,
support, fall and sensors are left out: the currents are given.

Equations (state ``[x, v, theta, omega, yaw, yaw_rate]``)::

    K_x v' + M L cos(phi) omega' - M L sin(phi) omega^2 = tau/r - b_roll v + F
    M L cos(phi) v' + K_theta omega' - M g L sin(phi)   = -tau + F h_F cos(theta)
    J_yaw yaw'' = (tau_R - tau_L) D / (2 r) - b_roll D^2/4 yaw'

with ``phi = theta + alpha`` and ``tau_side = K_m i_side - b_motor (v_side/r - omega)``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from scipy.integrate import solve_ivp

from scorpio.fmu.linear import body_properties
from scorpio.fmu.variables import default_parameters


def simulate(
    t_eval: np.ndarray,
    currents: Callable[[float], tuple[float, float]],
    params: Mapping[str, float] | None = None,
    theta0: float | None = None,
    F_push: float = 0.0,
    payload: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> dict[str, np.ndarray]:
    """Integrate the free (unsupported, not fallen) robot from rest.

    Parameters
    ----------
    t_eval : array
        Output times, s (the first one is the start).
    currents : callable
        ``t -> (i_left, i_right)``, the motor currents in A.
    params : mapping, optional
        Plant parameters (defaults: ``fmu/variables.toml``).
    theta0 : float, optional
        Initial pitch, rad (default: the parameter ``theta0``).
    F_push : float
        Constant horizontal push at height ``h_F``, N.
    payload : (mass, x, z)
        Payload, kg and m in the body frame.
    rtol, atol : float
        Tolerances of the DOP853 integrator.

    Returns
    -------
    dict
        ``t``, ``x``, ``v``, ``theta``, ``omega``, ``yaw``, ``yaw_rate`` arrays (SI).
    """
    p = dict(default_parameters())
    if params:
        p.update(params)
    body = body_properties(p, *payload)
    M, L, alpha = body.M, body.L, body.alpha
    m, r, D, JW, g = p["m"], p["r"], p["D"], p["J_W"], p["g"]
    Km, bm, br, hF = p["K_m"], p["b_motor"], p["b_roll"], p["h_F"]
    Kx = 2 * m + M + 2 * JW / r**2
    Kth = body.J_p + M * L**2
    Jyaw = p["J_delta"] + D**2 * (m + JW / r**2) / 2

    def rhs(t: float, y: np.ndarray) -> list[float]:
        _, v, th, om, _, yr = y
        il, ir = currents(t)
        vl, vr = v - D / 2 * yr, v + D / 2 * yr
        tl = Km * il - bm * (vl / r - om)
        tr = Km * ir - bm * (vr / r - om)
        tau = tl + tr
        phi = th + alpha
        mass = np.array([[Kx, M * L * np.cos(phi)], [M * L * np.cos(phi), Kth]])
        rhs_ = np.array([
            tau / r - br * v + F_push + M * L * np.sin(phi) * om**2,
            -tau + F_push * hF * np.cos(th) + M * g * L * np.sin(phi),
        ])
        vdot, omdot = np.linalg.solve(mass, rhs_)
        yacc = ((tr - tl) * D / (2 * r) - br * D**2 / 4 * yr) / Jyaw
        return [v, vdot, om, omdot, yr, yacc]

    th0 = p["theta0"] if theta0 is None else theta0
    t_eval = np.asarray(t_eval, dtype=float)
    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), [0.0, 0.0, th0, 0.0, 0.0, 0.0],
                    method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol, max_step=1e-3)
    if not sol.success:
        raise RuntimeError(f"reference integration failed: {sol.message}")
    names = ("x", "v", "theta", "omega", "yaw", "yaw_rate")
    out = {"t": sol.t}
    out.update({n: sol.y[k] for k, n in enumerate(names)})
    return out
