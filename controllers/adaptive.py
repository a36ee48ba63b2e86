"""Adaptive regulator (paper eqs. 26–27) as gain scheduling (docs/controllers.md).

The printed recursions ``k_v(t+1) = k_v(t) / cosh(θ, ω1)`` and
``k_B(t+1) = cosh(v, ω2) k_B(t)`` multiply the gain every step, so any non-zero pitch
drives ``k_v`` to 0 and any motion drives ``k_B`` to infinity. The project reads them as
the schedule the text describes::

    k_v = k_v0 · sech(ω1 θ),      ω1 = asinh(1) / (θ_max / 2)
    k_B = min(k_B0 · cosh(ω2 v), k_B,max)

``ω1`` puts the steepest slope of ``sech`` at half the maximum pitch, as the paper asks
(d/dx sech x is extreme where sinh x = 1). ``k_v`` scales the speed loop's output,
``k_B`` the attitude law (eq. 20's gains): the speed loop yields to the attitude loop at
large pitch, the attitude loop stiffens at speed.
"""

from __future__ import annotations

import math


def omega1_for(theta_max: float) -> float:
    """``ω1 = asinh(1) / (θ_max / 2)``, 1/rad."""
    return math.asinh(1.0) / (0.5 * theta_max)


class AdaptiveRegulator:
    """Scheduled speed-loop and attitude-loop gains.

    Parameters
    ----------
    kv0 : float
        Speed-loop gain factor at zero pitch (dimensionless).
    kB0 : float
        Attitude-loop gain factor at zero speed (dimensionless).
    kB_max : float
        Upper bound of the attitude-loop factor (>= kB0).
    theta_max : float
        Maximum pitch the schedule is designed for, rad.
    omega2 : float
        Speed scale of the attitude schedule, s/m.
    enabled : bool
        False holds ``k_v = kv0`` and ``k_B = kB0`` (the "no adaptation" ablation).
    """

    __slots__ = ("kv0", "kB0", "kB_max", "theta_max", "omega1", "omega2", "enabled",
                 "k_v", "k_B")

    def __init__(self, kv0: float = 1.0, kB0: float = 1.0, kB_max: float = 1.5,
                 theta_max: float = 0.3, omega2: float = 0.5, enabled: bool = True) -> None:
        self.kv0, self.kB0, self.kB_max = float(kv0), float(kB0), float(kB_max)
        self.theta_max = float(theta_max)
        self.omega1 = omega1_for(self.theta_max)
        self.omega2 = float(omega2)
        self.enabled = bool(enabled)
        self.reset()

    def reset(self) -> None:
        """Nominal gains."""
        self.k_v = self.kv0
        self.k_B = self.kB0

    def update(self, theta: float, v: float) -> tuple[float, float]:
        """Return ``(k_v, k_B)`` for the pitch deviation (rad) and speed (m/s)."""
        if not self.enabled:
            return self.k_v, self.k_B
        a = self.omega1 * theta
        a = -a if a < 0.0 else a
        self.k_v = self.kv0 / math.cosh(a) if a < 700.0 else 0.0
        c = self.omega2 * v
        c = -c if c < 0.0 else c
        kb = self.kB0 * math.cosh(c) if c < 700.0 else math.inf
        self.k_B = kb if kb < self.kB_max else self.kB_max
        return self.k_v, self.k_B
