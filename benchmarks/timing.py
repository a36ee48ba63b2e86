"""What the benchmarks share: the median wall time of repeated calls (the machine is
shared and noisy, so every figure is a median, and every benchmark prints ratios against
a reference run in the same process)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def timed(fn: Callable[[], object], reps: int) -> tuple[float, object]:
    """Median wall time (s) of ``reps`` calls of ``fn`` and the last call's result."""
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out
