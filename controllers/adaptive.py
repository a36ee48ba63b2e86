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

import numpy as np

from scorpio.controllers import vmath
from scorpio.controllers.window import keep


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


class AdaptiveRegulatorArray:
    """The array form of :class:`AdaptiveRegulator` (eqs. 26–27 as scheduling), bit for
    bit, for N runs.

    Parameters
    ----------
    kv0, kB0, kB_max, theta_max, omega2 : ndarray, shape (n,)
        Each run's :class:`AdaptiveRegulator` parameters (same units).
    enabled : bool
        Structural, equal over the block.

    Attributes
    ----------
    k_v, k_B : ndarray, shape (n,)
        The scheduled factors of the last update.
    """

    __slots__ = ("kv0", "kB0", "kB_max", "theta_max", "omega1", "omega2", "enabled",
                 "k_v", "k_B")

    def __init__(self, kv0: np.ndarray, kB0: np.ndarray, kB_max: np.ndarray,
                 theta_max: np.ndarray, omega2: np.ndarray, enabled: bool = True) -> None:
        f = [np.array(a, dtype=np.float64) for a in (kv0, kB0, kB_max, theta_max, omega2)]
        self.kv0, self.kB0, self.kB_max, self.theta_max, self.omega2 = f
        # ω1 as the scalar constructor computes it (math.asinh, Python floats)
        self.omega1 = np.array([omega1_for(float(t)) for t in self.theta_max])
        self.enabled = bool(enabled)
        self.k_v, self.k_B = self.kv0.copy(), self.kB0.copy()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Nominal gains for every run, or for the runs where ``mask`` is True."""
        self.k_v = self.kv0.copy() if mask is None else keep(mask, self.kv0, self.k_v)
        self.k_B = self.kB0.copy() if mask is None else keep(mask, self.kB0, self.k_B)

    def update(self, theta: np.ndarray, v: np.ndarray, mask: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 26–27: ``(k_v, k_B)`` of each run for the pitch deviations (rad) and speeds
        (m/s); only the runs where ``mask`` is True (all if None) are updated."""
        if not self.enabled:
            return self.k_v, self.k_B
        with np.errstate(all="ignore"):
            # np.abs where the scalar has `-a if a < 0.0 else a`: they differ only on the
            # sign of -0.0 and NaN, which neither `a < 700` nor the even cosh sees
            a = np.abs(self.omega1 * theta)
            ok = a < 700.0  # the scalar's first branch (NaN takes the second)
            # cosh only of the runs that take it (the others' would overflow, unused)
            k_v = np.where(ok, self.kv0 / vmath.cosh(np.where(ok, a, 0.0)), 0.0)
            c = np.abs(self.omega2 * v)
            ok = c < 700.0
            kb = np.where(ok, self.kB0 * vmath.cosh(np.where(ok, c, 0.0)), np.inf)
            k_B = np.where(kb < self.kB_max, kb, self.kB_max)
        self.k_v = keep(mask, k_v, self.k_v)
        self.k_B = keep(mask, k_B, self.k_B)
        return self.k_v, self.k_B
