"""Analytic linearization of the plant model of docs/model.md §1 about the balance point.

This is the model the FMU integrates (``fmu/src/model.c``), linearized by hand; the
tests compare it with finite differences of the FMU's own dynamics, and
``docs/model.md`` compares its coefficients with the paper's printed eq. 12.

State ``s = [x, v, theta, omega, delta, delta_dot]`` (m, m/s, rad, rad/s, rad, rad/s),
with ``theta`` measured from the balance pitch ``theta_eq`` when a payload is present.
Inputs are either the two motor currents ``[i_L, i_R]`` (A; the drivers' fast current
loop neglected) or, as in the paper's eq. 12, the two armature voltages ``[U_L, U_R]``
(V; the motor law of eq. 11 with the wheel speed relative to the body).

The model (docs/model.md §1, with frictions):

    K_x v' + M L cos(phi) omega' - M L sin(phi) omega^2 = tau/r - b_roll v + F
    M L cos(phi) v' + K_theta omega' - M g L sin(phi)  = -tau + F h_F cos(theta)
    J_yaw delta'' = (tau_R - tau_L) D/(2 r) - b_roll D^2/4 delta'

with ``phi = theta + alpha`` (alpha the CoG angle offset of a payload),
``K_x = 2 m + M + 2 J_W / r^2``, ``K_theta = J_p + M L^2``,
``J_yaw = J_delta + D^2 (m + J_W / r^2) / 2``, and per wheel
``tau_side = K_m i_side - b_motor w_rel_side``, ``w_rel_side = v_side / r - omega``,
``v_L = v - D/2 delta'``, ``v_R = v + D/2 delta'``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from scorpio.fmu.variables import default_parameters


@dataclass(frozen=True)
class BodyProperties:
    """Mass properties of the body with its payload.

    Attributes
    ----------
    M : float
        Total body mass, kg.
    L : float
        Distance from axle to the combined centre of gravity, m.
    J_p : float
        Pitch inertia about the combined centre of gravity, kg·m².
    alpha : float
        CoG angle offset ``atan2(c_x, c_z)``, rad; the balance pitch is ``-alpha``.
    """

    M: float
    L: float
    J_p: float
    alpha: float

    @property
    def theta_eq(self) -> float:
        """Balance pitch, rad (what the IMU reads at the balance point)."""
        return -self.alpha


def body_properties(
    p: Mapping[str, float], payload_mass: float = 0.0, payload_x: float = 0.0,
    payload_z: float = 0.0,
) -> BodyProperties:
    """Combine the body (mass ``M`` at ``(0, L)``) with a point payload at ``(x, z)``.

    Parameters
    ----------
    p : mapping
        Plant parameters (``M``, ``L``, ``J_p``), SI units.
    payload_mass : float
        Payload mass, kg.
    payload_x, payload_z : float
        Payload offset from the axle in the body frame (forward, up), m.
    """
    M0, L0, J0 = float(p["M"]), float(p["L"]), float(p["J_p"])
    mp = float(payload_mass)
    Mt = M0 + mp
    cx = mp * payload_x / Mt
    cz = (M0 * L0 + mp * payload_z) / Mt
    L = math.hypot(cx, cz)
    # parallel axes: each part's inertia moved to the combined CoG
    J = J0 + M0 * (cx**2 + (L0 - cz) ** 2) + mp * ((payload_x - cx) ** 2 + (payload_z - cz) ** 2)
    return BodyProperties(M=Mt, L=L, J_p=J, alpha=math.atan2(cx, cz))


def linearize(
    params: Mapping[str, float] | None = None,
    inputs: str = "current",
    payload_mass: float = 0.0,
    payload_x: float = 0.0,
    payload_z: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time linearization ``s' = A s + B u`` about the balance point.

    Parameters
    ----------
    params : mapping, optional
        Plant parameters (defaults: the FMU's start values, ``fmu/variables.toml``).
    inputs : {"current", "voltage"}
        ``"current"``: ``u = [i_L, i_R]`` in A. ``"voltage"``: ``u = [U_L, U_R]`` in V,
        with per-wheel torque ``K_m (U - K_e w_rel) / r_a`` (paper eq. 11).
    payload_mass, payload_x, payload_z : float
        Optional payload (kg, m, m), as :func:`body_properties`.

    Returns
    -------
    A : ndarray, shape (6, 6)
    B : ndarray, shape (6, 2)
    """
    p = dict(default_parameters())
    if params:
        p.update(params)
    body = body_properties(p, payload_mass, payload_x, payload_z)
    M, L, Jp = body.M, body.L, body.J_p
    m, r, D, JW = p["m"], p["r"], p["D"], p["J_W"]
    g, Km, Ke, ra = p["g"], p["K_m"], p["K_e"], p["r_a"]
    bm, br = p["b_motor"], p["b_roll"]
    Kx = 2 * m + M + 2 * JW / r**2
    Kth = Jp + M * L**2
    Jyaw = p["J_delta"] + D**2 * (m + JW / r**2) / 2
    det = Kx * Kth - (M * L) ** 2

    if inputs == "current":
        k_i = Km  # torque per unit input, per wheel
        b_rel = bm  # torque per unit of relative wheel speed, per wheel
    elif inputs == "voltage":
        k_i = Km / ra
        b_rel = bm + Km * Ke / ra
    else:
        raise ValueError(f"inputs: expected 'current' or 'voltage', got {inputs!r}")

    # tau (sum of both wheels) = k_i (u_L + u_R) - 2 b_rel (v / r - omega)
    # Generalized forces: Q_x = tau / r - br v,  Q_th = M g L theta - tau
    # [v'; omega'] = Minv @ [Q_x; Q_th],  Minv = [[Kth, -ML], [-ML, Kx]] / det
    inv = np.array([[Kth, -M * L], [-M * L, Kx]]) / det
    # d(Q)/d(v, theta, omega) and d(Q)/d(u)
    dtau_dv, dtau_dw = -2 * b_rel / r, 2 * b_rel
    dQ = np.array([
        # v, theta, omega
        [dtau_dv / r - br, 0.0, dtau_dw / r],
        [-dtau_dv, M * g * L, -dtau_dw],
    ])
    dQu = np.array([[k_i / r, k_i / r], [-k_i, -k_i]])
    acc = inv @ dQ
    accu = inv @ dQu

    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 1] = 1.0
    A[2, 3] = 1.0
    A[4, 5] = 1.0
    A[1, [1, 2, 3]] = acc[0]
    A[3, [1, 2, 3]] = acc[1]
    B[1] = accu[0]
    B[3] = accu[1]
    # yaw: (tau_R - tau_L) = k_i (u_R - u_L) - b_rel D delta' / r
    A[5, 5] = (-b_rel * D / r * D / (2 * r) - br * D**2 / 4) / Jyaw
    B[5] = np.array([-k_i, k_i]) * D / (2 * r) / Jyaw
    return A, B
