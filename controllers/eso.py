"""Nonlinear extended state observer (paper eq. 22) and its compensation (eq. 23).

The pitch channel is modelled as ``θ'' = f + b u`` with ``f`` the total disturbance
(gravity torque, coupling with the wheels, pushes, CoG changes, model error) and ``u``
the common-mode current actually commanded to the drivers (after saturation). Eq. 22::

    e  = z1 - y,   fe = fal(e, λ1, δ),   fe1 = fal(e, λ2, δ)
    z1 ← z1 + h (z2 - β01 e)
    z2 ← z2 + h (z3 - β02 fe + b u)
    z3 ← z3 + h (-β03 fe1)

and the attitude output becomes ``u_b = u0 - z3 / b`` (eq. 23).

With this project's signs (a positive current drives the wheels forward and pitches the
body back) ``b`` is negative: ``b = B[3,0] + B[3,1]`` of ``fmu.linear.linearize()``
(≈ -0.241 rad/s² per A of common-mode current).

The observer is explicit Euler at step ``h`` and can be unstable for large gains: the
constructor linearises it at the origin (fal slope ``δ^(λ-1)`` inside ``±δ``) and checks
the spectral radius of its error-transition matrix.
"""

from __future__ import annotations

import math

import numpy as np

from scorpio.controllers import vmath
from scorpio.controllers.fal import fal_slope0
from scorpio.controllers.window import Limit, keep, saturate
from scorpio.errors import ConfigError


def eso_matrix(beta01: float, beta02: float, beta03: float, lambda1: float,
               lambda2: float, delta: float, h: float) -> np.ndarray:
    """Error-transition matrix of eq. 22 linearised at the origin.

    The estimation error ``ε = z - x`` of the (linearised) observer evolves as
    ``ε_{k+1} = A_o ε_k`` with::

        A_o = [[1 - h β01,       h, 0],
               [-h β02 g1,       1, h],
               [-h β03 g2,       0, 1]],   g_i = δ^(λ_i - 1)
    """
    g1 = fal_slope0(lambda1, delta)
    g2 = fal_slope0(lambda2, delta)
    return np.array([
        [1.0 - h * beta01, h, 0.0],
        [-h * beta02 * g1, 1.0, h],
        [-h * beta03 * g2, 0.0, 1.0],
    ])


def eso_spectral_radius(beta01: float, beta02: float, beta03: float, lambda1: float,
                        lambda2: float, delta: float, h: float) -> float:
    """Spectral radius of :func:`eso_matrix` (< 1: small-signal stable)."""
    A = eso_matrix(beta01, beta02, beta03, lambda1, lambda2, delta, h)
    return float(max(abs(np.linalg.eigvals(A))))


def bandwidth_gains(omega0: float) -> tuple[float, float, float]:
    """Linear-ESO gains with all three poles at ``-ω0`` (Gao's bandwidth tuning):
    ``(3 ω0, 3 ω0², ω0³)``. A starting point for β01..β03 (with λ = 1 they are exact)."""
    return 3.0 * omega0, 3.0 * omega0**2, omega0**3


class ESO:
    """Paper eq. 22 with eq. 23's compensation.

    Parameters
    ----------
    b : float
        Input gain, rad/s² per A of common-mode current (negative here, see module).
    beta01, beta02, beta03 : float
        Observer gains (1/s, 1/s² · fal-unit⁻¹, 1/s³ · fal-unit⁻¹).
    lambda1, lambda2 : float
        fal exponents of the z2 and z3 corrections, in [0, 1].
    delta : float
        fal linear-zone half-width δ, rad.
    h : float
        Observer step, s (the controller period).
    z3_max : float
        Bound on ``|z3|``, rad/s² (keeps the compensation finite if the robot falls).

    Raises
    ------
    ConfigError
        If the linearised discrete observer has spectral radius >= 1.
    """

    __slots__ = ("b", "beta01", "beta02", "beta03", "lambda1", "lambda2", "delta", "h",
                 "z3_max", "radius", "z1", "z2", "z3", "_g1", "_g2")

    def __init__(self, b: float, beta01: float, beta02: float, beta03: float,
                 lambda1: float = 0.5, lambda2: float = 0.25, delta: float = 0.01,
                 h: float = 0.005, z3_max: float = 200.0) -> None:
        if b == 0.0 or not math.isfinite(b):
            raise ConfigError(f"ESO: b must be a finite non-zero number, got {b!r}")
        self.b = float(b)
        self.beta01, self.beta02, self.beta03 = float(beta01), float(beta02), float(beta03)
        self.lambda1, self.lambda2 = float(lambda1), float(lambda2)
        self.delta, self.h = float(delta), float(h)
        self.z3_max = float(z3_max)
        self.radius = eso_spectral_radius(self.beta01, self.beta02, self.beta03,
                                          self.lambda1, self.lambda2, self.delta, self.h)
        if not self.radius < 1.0:
            raise ConfigError(
                f"key 'eso': ESO setting is unstable: the discrete observer linearised at "
                f"the origin has spectral radius {self.radius:.4f} >= 1 "
                f"(eso.beta01={self.beta01}, eso.beta02={self.beta02}, "
                f"eso.beta03={self.beta03}, eso.delta={self.delta}, h={self.h}); lower the "
                f"gains or the step")
        self._g1 = fal_slope0(self.lambda1, self.delta)
        self._g2 = fal_slope0(self.lambda2, self.delta)
        self.reset()

    def reset(self, z1: float = 0.0, z2: float = 0.0, z3: float = 0.0) -> None:
        """Set the observer state (rad, rad/s, rad/s²)."""
        self.z1, self.z2, self.z3 = float(z1), float(z2), float(z3)

    def update(self, y: float, u: float) -> float:
        """One step of eq. 22 with output ``y`` (rad) and applied input ``u`` (A); returns z3."""
        e = self.z1 - y
        d = self.delta
        if -d <= e <= d:
            fe = e * self._g1
            fe1 = e * self._g2
        else:
            ae = abs(e)
            fe = math.copysign(ae ** self.lambda1, e)
            fe1 = math.copysign(ae ** self.lambda2, e)
        h = self.h
        z1, z2, z3 = self.z1, self.z2, self.z3
        self.z1 = z1 + h * (z2 - self.beta01 * e)
        self.z2 = z2 + h * (z3 - self.beta02 * fe + self.b * u)
        z3 = z3 - h * self.beta03 * fe1
        zm = self.z3_max
        self.z3 = zm if z3 > zm else (-zm if z3 < -zm else z3)
        return self.z3

    def compensation(self) -> float:
        """Eq. 23's term ``-z3 / b``, A (add it to the attitude law's ``u0``)."""
        return -self.z3 / self.b


class ESOArray:
    """The array form of :class:`ESO` (paper eqs. 22–23), bit for bit, for N runs.

    Parameters
    ----------
    b, beta01, beta02, beta03, lambda1, lambda2, delta, z3_max : ndarray, shape (n,)
        Each run's :class:`ESO` parameters (same units).
    h : float
        Observer step, s (the block's controller period).

    Raises
    ------
    ConfigError
        A run's setting is invalid (``b`` zero or not finite, or the linearised observer
        unstable): the scalar constructor's message, which names the key.

    Attributes
    ----------
    z1, z2, z3 : ndarray, shape (n,)
        Observer state (rad, rad/s, rad/s²).
    radius : ndarray, shape (n,)
        Each run's spectral radius (:func:`eso_spectral_radius`).
    """

    __slots__ = ("b", "beta01", "beta02", "beta03", "lambda1", "lambda2", "delta", "h",
                 "z3_max", "radius", "z1", "z2", "z3", "_g1", "_g2", "n", "_z3_lim")

    def __init__(self, b: np.ndarray, beta01: np.ndarray, beta02: np.ndarray,
                 beta03: np.ndarray, lambda1: np.ndarray, lambda2: np.ndarray,
                 delta: np.ndarray, h: float, z3_max: np.ndarray) -> None:
        f = [np.array(a, dtype=np.float64) for a in (b, beta01, beta02, beta03, lambda1,
                                                     lambda2, delta, z3_max)]
        (self.b, self.beta01, self.beta02, self.beta03, self.lambda1, self.lambda2,
         self.delta, self.z3_max) = f
        self.h = float(h)
        self.n = self.b.size
        # one scalar observer per run validates it and gives the slopes and the radius
        # exactly as the scalar constructor computes them (one implementation)
        ref = [ESO(*(float(a[r]) for a in f[:7]), h=self.h, z3_max=float(f[7][r]))
               for r in range(self.n)]
        self.radius = np.array([o.radius for o in ref])
        self._z3_lim = Limit(self.z3_max)
        self._g1 = np.array([o._g1 for o in ref])
        self._g2 = np.array([o._g2 for o in ref])
        self.z1 = np.zeros(self.n)
        self.z2 = np.zeros(self.n)
        self.z3 = np.zeros(self.n)

    def reset(self, z1: np.ndarray | float = 0.0, z2: np.ndarray | float = 0.0,
              z3: np.ndarray | float = 0.0, mask: np.ndarray | None = None) -> None:
        """Set the observer state (rad, rad/s, rad/s²) of every run, or of the runs where
        ``mask`` is True."""
        shape = (self.n,)
        self.z1 = keep(mask, np.broadcast_to(np.asarray(z1, np.float64), shape), self.z1)
        self.z2 = keep(mask, np.broadcast_to(np.asarray(z2, np.float64), shape), self.z2)
        self.z3 = keep(mask, np.broadcast_to(np.asarray(z3, np.float64), shape), self.z3)
        if mask is None:
            self.z1, self.z2, self.z3 = self.z1.copy(), self.z2.copy(), self.z3.copy()

    def update(self, y: np.ndarray, u: np.ndarray, mask: np.ndarray | None = None
               ) -> np.ndarray:
        """One step of eq. 22 for each run (or the runs where ``mask`` is True) with
        output ``y`` (rad) and applied input ``u`` (A); returns z3, shape (n,)."""
        with np.errstate(all="ignore"):
            e = self.z1 - y
            # fal(e, λ1, δ) and fal(e, λ2, δ) (eq. 21) sharing the zone test and |e|, as
            # the scalar update does
            d = self.delta
            inside = (-d <= e) & (e <= d)
            ae = np.abs(e)
            fe = np.where(inside, e * self._g1, np.copysign(vmath.power(ae, self.lambda1), e))
            fe1 = np.where(inside, e * self._g2, np.copysign(vmath.power(ae, self.lambda2), e))
            h = self.h
            z1, z2, z3 = self.z1, self.z2, self.z3
            n1 = z1 + h * (z2 - self.beta01 * e)
            n2 = z2 + h * (z3 - self.beta02 * fe + self.b * u)
            z3 = z3 - h * self.beta03 * fe1
            n3 = saturate(z3, self._z3_lim)
        self.z1 = keep(mask, n1, self.z1)
        self.z2 = keep(mask, n2, self.z2)
        self.z3 = keep(mask, n3, self.z3)
        return self.z3

    def compensation(self) -> np.ndarray:
        """Eq. 23's term ``-z3 / b`` of each run, A."""
        return -self.z3 / self.b
