"""The array blocks of the controllers' front end and loops (issue 22) against their
scalar blocks: N runs with different parameters and inputs, masked steps and resets,
every output and state equal bit for bit at every tick (``int64`` views: -0.0 and NaN
payloads count)."""

from __future__ import annotations

import numpy as np
import pytest

from scorpio.controllers.window import SlidingWindow, SlidingWindowArray, python_sum

N = 6
TICKS = 3000


def bits(x) -> np.ndarray:
    """Bit pattern of float values (an array, or a list of Python floats)."""
    return np.asarray(x, dtype=np.float64).view(np.int64)


def assert_same(array_value, scalar_values, what: str, tick: int) -> None:
    a = np.asarray(array_value)
    s = np.asarray(scalar_values, dtype=a.dtype)
    if a.dtype == np.float64:
        ok = np.array_equal(bits(a), bits(s))
    else:
        ok = np.array_equal(a, s)
    assert ok, f"{what} differs at tick {tick}: array {a!r}, scalar {s!r}"


def masks(rng: np.random.Generator, n: int = N) -> np.ndarray | None:
    """A random mask one tick in two (about a third of the runs out), else None."""
    if rng.random() < 0.5:
        return None
    return rng.random(n) > 0.33


def test_python_sum_is_builtin_sum() -> None:
    rng = np.random.default_rng(1)
    rows = rng.normal(0.0, 1.0, (12, 400)) * 10.0 ** rng.integers(-8, 9, (12, 400))
    rows[:, 0] = -0.0
    rows[3, 1] = np.inf
    got = python_sum(rows)
    want = [sum(rows[:, c].tolist()) for c in range(rows.shape[1])]
    assert np.array_equal(bits(got), bits(want))

@pytest.mark.parametrize("length", [1, 3, 10])
def test_sliding_window(length: int) -> None:
    rng = np.random.default_rng(length)
    scalars = [SlidingWindow(length) for _ in range(N)]
    arr = SlidingWindowArray(length, N)
    offset = rng.normal(0.0, 100.0, N)  # large means: the drift the recomputation kills
    for k in range(TICKS):
        x = offset + rng.normal(0.0, 1.0, N)
        if k % 97 == 5:
            x[k % N] = -0.0
        if k % 503 == 400:  # reset some runs
            m = rng.random(N) > 0.5
            arr.reset(m)
            for r in np.flatnonzero(m):
                scalars[r].reset()
        m = masks(rng)
        got = arr.push(x, m)
        want = []
        for r, w in enumerate(scalars):
            if m is None or m[r]:
                w.push(float(x[r]))
            want.append(w.mean)
        assert_same(got, want, "push", k)
        assert_same(arr.mean, want, "mean", k)
        assert_same(arr.var, [w.var for w in scalars], "var", k)
        assert_same(arr.count, [w.count for w in scalars], "count", k)
        assert_same(arr.full, [w.full for w in scalars], "full", k)
