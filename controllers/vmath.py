"""Elementwise math for the controllers' array steps, equal bit for bit to :mod:`math`.

The scalar step (Python floats, :mod:`math`) is the reference; an array step of N runs
must give each run exactly the floats its scalar step gives (issue 22: a lockstep run's
outputs equal those of the run simulated alone). Arithmetic (``+ - * /``, ``abs``,
``copysign``, comparisons, ``sqrt``) is correctly rounded by IEEE 754 in both, so numpy
gives the same bits when it evaluates the same operations in the same order. The
transcendental functions are not specified to the bit: Python calls the C library's
(glibc's) ``sin``, ``atan2``, ``pow`` ...; numpy calls the same functions on most CPUs,
but has its own SIMD versions of some (``tanh`` on AVX2, ``sin``/``cos``/``exp``/``pow``
with AVX-512) that differ from the C library by an ulp or more, and a fast path for
``x ** 2`` (``x * x``, which differs from ``pow(x, 2.0)`` in ~0.1 % of the cases).

So each function here is numpy's ufunc *if* that ufunc gives the C library's bits on
this machine, checked once (on first use) over a fixed sample of the ranges the
controllers use; otherwise it is the C library's function applied element by element
(:func:`numpy.frompyfunc` of the :mod:`math` function: exact, about 20x slower). The
power always takes an array exponent, which bypasses numpy's ``x ** 2`` fast path.
:func:`report` says which one each function uses (``benchmarks/bench_lockstep.py``
prints it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache

import numpy as np

# the probe: a fixed sample (seeded) over the magnitudes the controllers see: pitch and
# rates (~0.001-10), accelerations (~10), the cosh arguments (w e, up to ~50), tiny
# values near the fal linear zones, and exact zeros and signs
_RNG = np.random.default_rng(20261219)
_PROBE = np.concatenate([
    _RNG.normal(0.0, 1.0, 4000), _RNG.normal(0.0, 20.0, 2000),
    _RNG.uniform(-1e-3, 1e-3, 1000), np.linspace(-50.0, 50.0, 1001), [0.0, -0.0],
])


def _exact(fn: Callable[..., float], nin: int) -> Callable[..., np.ndarray]:
    def total(*args: float) -> float:
        # numpy's answers where math raises (sin(inf), cosh(1000), asinh is total):
        # a run that fell and is stepped on in its block must not stop the block
        try:
            return fn(*args)
        except ValueError:
            return math.nan
        except OverflowError:
            return math.inf

    ufunc = np.frompyfunc(total, nin, 1)

    def apply(*args: np.ndarray) -> np.ndarray:
        return np.asarray(ufunc(*args), dtype=np.float64)

    apply.__name__ = f"exact_{fn.__name__}"
    return apply


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    # bit equality (NaN == NaN, 0.0 != -0.0)
    return bool(np.array_equal(a.view(np.int64), b.view(np.int64)))


_CHOICE: dict[str, str] = {}


@cache
def _pick(name: str) -> Callable[..., np.ndarray]:
    p = _PROBE
    q = np.roll(_PROBE, 17) * 0.7 + 0.3
    if name == "pow":
        base = np.abs(p)
        expo = np.resize(np.array([0.25, 0.5, 0.75, 0.9, 2.0, 3.0, -0.25, -0.5, 1.0]),
                         p.size)
        fast = lambda a, b: np.power(a, b)  # noqa: E731
        ref = _exact(math.pow, 2)
        args: tuple[np.ndarray, ...] = (base, expo)
    elif name == "atan2":
        fast, ref, args = np.arctan2, _exact(math.atan2, 2), (p, q)
    else:
        fn = {"sin": (np.sin, math.sin), "cos": (np.cos, math.cos),
              "cosh": (np.cosh, math.cosh), "asinh": (np.arcsinh, math.asinh),
              "tanh": (np.tanh, math.tanh), "exp": (np.exp, math.exp),
              "sqrt": (np.sqrt, math.sqrt)}[name]
        arg = np.clip(p, -700.0, 700.0) if name in ("cosh", "exp") else p
        if name == "sqrt":
            arg = np.abs(p)
        fast, ref, args = fn[0], _exact(fn[1], 1), (arg,)
    with np.errstate(all="ignore"):
        ok = _same(np.asarray(fast(*args), dtype=np.float64), ref(*args))
    _CHOICE[name] = "numpy" if ok else "math (element by element)"
    return fast if ok else ref


def sin(x: np.ndarray) -> np.ndarray:
    """``math.sin`` of each element."""
    return _pick("sin")(x)


def cos(x: np.ndarray) -> np.ndarray:
    """``math.cos`` of each element."""
    return _pick("cos")(x)


def atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``math.atan2(y, x)`` of each pair of elements, rad."""
    return _pick("atan2")(y, x)


def cosh(x: np.ndarray) -> np.ndarray:
    """``math.cosh`` of each element (inf where it overflows, as numpy, not OverflowError)."""
    return _pick("cosh")(x)


def asinh(x: np.ndarray) -> np.ndarray:
    """``math.asinh`` of each element."""
    return _pick("asinh")(x)


def tanh(x: np.ndarray) -> np.ndarray:
    """``math.tanh`` of each element."""
    return _pick("tanh")(x)


def exp(x: np.ndarray) -> np.ndarray:
    """``math.exp`` of each element."""
    return _pick("exp")(x)


def sqrt(x: np.ndarray) -> np.ndarray:
    """``math.sqrt`` of each element (correctly rounded in both: always numpy's)."""
    return _pick("sqrt")(x)


def power(base: np.ndarray, exponent: np.ndarray | float) -> np.ndarray:
    """``base ** exponent`` element by element, as Python's float ``**`` (C ``pow``).

    ``exponent`` may be a scalar (per-run parameters are arrays); it is broadcast to an
    array first, so numpy's ``x ** 2 -> x * x`` fast path never applies.
    """
    b = np.asarray(base, dtype=np.float64)
    e = np.broadcast_to(np.asarray(exponent, dtype=np.float64), b.shape)
    return _pick("pow")(b, e)


def report() -> dict[str, str]:
    """Which implementation each function uses on this machine (``numpy`` or ``math``)."""
    for name in ("sin", "cos", "atan2", "cosh", "asinh", "tanh", "exp", "sqrt", "pow"):
        _pick(name)
    return dict(_CHOICE)
