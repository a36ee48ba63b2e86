"""The ``fal`` function (paper eq. 21) and the nonlinear attitude law (eq. 20).

``fal(x, λ, h)`` is linear with slope ``h^(λ-1)`` inside ``±h`` and ``|x|^λ sign(x)``
outside; the two pieces meet at ``±h`` (both equal ``±h^λ``), so it is continuous, odd
and monotone for ``0 <= λ <= 1``: a high gain for small errors and a lower one for large
errors (ADRC's classic nonlinearity).
"""

from __future__ import annotations

import math

import numpy as np

from scorpio.controllers import vmath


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


def fal_array(x: np.ndarray, lam: np.ndarray | float, h: np.ndarray | float,
              slope: np.ndarray | None = None) -> np.ndarray:
    """Paper eq. 21 element by element: :func:`fal` of each run, bit for bit.

    Parameters
    ----------
    x : ndarray of float64, shape (n,)
        Inputs (any unit).
    lam, h : ndarray, shape (n,), or float
        Exponents λ in [0, 1] and linear-zone half-widths (> 0, unit of ``x``), per run.
    slope : ndarray, shape (n,), optional
        The linear zone's slope ``h^(λ-1)`` (:func:`fal_slope0`) if the caller holds it
        (the blocks compute it once, as their scalar forms do); computed if None.

    Returns
    -------
    ndarray
        ``x h^(λ-1)`` where ``|x| <= h``, ``|x|^λ sign(x)`` elsewhere (NaN as the scalar:
        outside the zone).
    """
    x = np.asarray(x, dtype=np.float64)
    with np.errstate(all="ignore"):
        if slope is None:
            lam, h = np.broadcast_arrays(np.asarray(lam, dtype=np.float64), h, x)[:2]
            slope = vmath.power(h, lam - 1.0)
        return np.where((-h <= x) & (x <= h), x * slope,
                        np.copysign(vmath.power(np.abs(x), lam), x))


class AttitudeLawArray:
    """The array form of :class:`AttitudeLaw` (paper eq. 20), bit for bit, for N runs.

    Parameters
    ----------
    k1, k2, lambda1, lambda2, h1, h2 : ndarray of float64, shape (n,)
        Each run's :class:`AttitudeLaw` parameters (same units).
    nonlinear : bool
        Structural, equal over the block (see :class:`AttitudeLaw`).

    Notes
    -----
    The law has no state; :meth:`step` returns ``u0`` of every run (a mask would not
    change anything, so there is none).
    """

    __slots__ = ("k1", "k2", "lambda1", "lambda2", "h1", "h2", "nonlinear", "_g1", "_g2",
                 "_lam", "_h", "_g", "n")

    def __init__(self, k1: np.ndarray, k2: np.ndarray, lambda1: np.ndarray,
                 lambda2: np.ndarray, h1: np.ndarray, h2: np.ndarray,
                 nonlinear: bool = True) -> None:
        f = [np.array(a, dtype=np.float64) for a in (k1, k2, lambda1, lambda2, h1, h2)]
        self.k1, self.k2, self.lambda1, self.lambda2, self.h1, self.h2 = f
        self.nonlinear = bool(nonlinear)
        # the slopes as the scalar constructor computes them (Python's float **)
        self._g1 = np.array([fal_slope0(float(a), float(b))
                             for a, b in zip(self.lambda1, self.h1, strict=True)])
        self._g2 = np.array([fal_slope0(float(a), float(b))
                             for a, b in zip(self.lambda2, self.h2, strict=True)])
        # both fal terms in one call on the stacked errors (θ terms, then ω terms): the
        # step's cost is numpy's per-call overhead
        self.n = self.k1.size
        self._lam = np.concatenate((self.lambda1, self.lambda2))
        self._h = np.concatenate((self.h1, self.h2))
        self._g = np.concatenate((self._g1, self._g2))

    def step(self, e_theta: np.ndarray, e_omega: np.ndarray) -> np.ndarray:
        """Eq. 20: ``u0`` (A) of each run for the pitch errors (rad) and pitch-rate errors
        (rad/s), shape (n,)."""
        if self.nonlinear:
            f = fal_array(np.concatenate((e_theta, e_omega)), self._lam, self._h, self._g)
            n = self.n
            with np.errstate(all="ignore"):
                return self.k1 * f[:n] + self.k2 * f[n:]
        with np.errstate(all="ignore"):
            return self.k1 * self._g1 * e_theta + self.k2 * self._g2 * e_omega
