"""The ``fal`` function (paper eq. 21) and the nonlinear attitude law (eq. 20).

``fal(x, λ, h)`` is linear with slope ``h^(λ-1)`` inside ``±h`` and ``|x|^λ sign(x)``
outside; the two pieces meet at ``±h`` (both equal ``±h^λ``), so it is continuous, odd
and monotone for ``0 <= λ <= 1``: a high gain for small errors and a lower one for large
errors (ADRC's classic nonlinearity).
"""

from __future__ import annotations

import math


def fal(x: float, lam: float, h: float) -> float:
    """Paper eq. 21.

    Parameters
    ----------
    x : float
        Input (any unit).
    lam : float
        Exponent λ in [0, 1] (λ = 1 gives the identity).
    h : float
        Half-width of the linear zone, > 0, same unit as ``x``.

    Returns
    -------
    float
        ``x / h^(1-λ)`` for ``|x| <= h``, ``|x|^λ sign(x)`` otherwise.
    """
    if -h <= x <= h:
        return x * h ** (lam - 1.0)
    return math.copysign(abs(x) ** lam, x)


def fal_slope0(lam: float, h: float) -> float:
    """Slope of :func:`fal` at the origin, ``1 / h^(1-λ)`` (used to linearise the ESO)."""
    return h ** (lam - 1.0)


class AttitudeLaw:
    """Paper eq. 20: ``u0 = k1 fal(e_θ, λ1, h1) + k2 fal(e_ω, λ2, h2)``.

    Parameters
    ----------
    k1 : float
        Pitch gain, A per fal-unit of rad (A/rad in the linear zone after the zone's
        slope, see :meth:`step`).
    k2 : float
        Pitch-rate gain, A per fal-unit of rad/s.
    lambda1, lambda2 : float
        fal exponents in [0, 1].
    h1, h2 : float
        fal linear-zone half-widths, rad and rad/s.
    nonlinear : bool
        False replaces both fal terms by their linear-zone line ``x / h^(1-λ)``
        everywhere (the "linear instead of fal" ablation keeps the small-signal gain).

    Notes
    -----
    Signs: ``e_θ = θ - θ_ref`` and ``e_ω = ω``; a forward lean (e_θ > 0) asks for a
    positive (forward-driving) current, so ``k1, k2 > 0``.
    """

    __slots__ = ("k1", "k2", "lambda1", "lambda2", "h1", "h2", "nonlinear", "_g1", "_g2")

    def __init__(self, k1: float, k2: float, lambda1: float = 0.75, lambda2: float = 0.75,
                 h1: float = 0.05, h2: float = 0.3, nonlinear: bool = True) -> None:
        self.k1, self.k2 = float(k1), float(k2)
        self.lambda1, self.lambda2 = float(lambda1), float(lambda2)
        self.h1, self.h2 = float(h1), float(h2)
        self.nonlinear = bool(nonlinear)
        self._g1 = fal_slope0(self.lambda1, self.h1)
        self._g2 = fal_slope0(self.lambda2, self.h2)

    def step(self, e_theta: float, e_omega: float) -> float:
        """Return ``u0`` (A) for the pitch error (rad) and pitch-rate error (rad/s)."""
        if self.nonlinear:
            h1, h2 = self.h1, self.h2
            if -h1 <= e_theta <= h1:
                f1 = e_theta * self._g1
            else:
                f1 = math.copysign(abs(e_theta) ** self.lambda1, e_theta)
            if -h2 <= e_omega <= h2:
                f2 = e_omega * self._g2
            else:
                f2 = math.copysign(abs(e_omega) ** self.lambda2, e_omega)
            return self.k1 * f1 + self.k2 * f2
        return self.k1 * self._g1 * e_theta + self.k2 * self._g2 * e_omega
