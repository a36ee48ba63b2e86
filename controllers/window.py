"""O(1) sliding-window mean and variance (used by the speed loop's velocity filter and
the centre-of-gravity compensator, paper Fig. 3 "sliding window filter" and eq. 29).

The window keeps its samples in a ring buffer and updates the mean and the sum of
squared deviations with the sliding form of Welford's algorithm (one add and one remove
per sample), which does not lose precision the way running sums of ``x`` and ``x²`` do
when the mean is large beside the spread. Rounding still accumulates slowly over a long
run, so the two moments are recomputed exactly from the buffer once per window length
(amortised O(1)); the result equals ``numpy.mean`` / ``numpy.var`` (ddof=0) over the
same samples to ~1e-12.
"""

from __future__ import annotations


class SlidingWindow:
    """Mean and population variance of the last ``n`` samples.

    Parameters
    ----------
    n : int
        Window length, samples (>= 1). Until ``n`` samples have arrived the statistics
        are over the samples received so far.
    """

    __slots__ = ("n", "_buf", "_i", "_count", "mean", "_m2", "_since_exact")

    def __init__(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"window length must be >= 1, got {n}")
        self.n = int(n)
        self.reset()

    def reset(self) -> None:
        """Empty the window."""
        self._buf = [0.0] * self.n
        self._i = 0
        self._count = 0
        self.mean = 0.0
        self._m2 = 0.0
        self._since_exact = 0

    @property
    def count(self) -> int:
        """Number of samples currently in the window."""
        return self._count

    @property
    def full(self) -> bool:
        """True once ``n`` samples have been pushed."""
        return self._count == self.n

    @property
    def var(self) -> float:
        """Population variance (numpy's ``var`` with ddof=0) of the window, 0 if empty."""
        if self._count == 0:
            return 0.0
        v = self._m2 / self._count
        return v if v > 0.0 else 0.0

    def push(self, x: float) -> float:
        """Add one sample (dropping the oldest once full); return the new mean."""
        n = self.n
        i = self._i
        if self._count < n:
            # growing phase: plain Welford
            self._count += 1
            d = x - self.mean
            self.mean += d / self._count
            self._m2 += d * (x - self.mean)
        else:
            old = self._buf[i]
            mean_old = self.mean
            mean_new = mean_old + (x - old) / n
            self._m2 += (x - old) * (x - mean_new + old - mean_old)
            self.mean = mean_new
        self._buf[i] = x
        i += 1
        self._i = 0 if i == n else i
        self._since_exact += 1
        if self._since_exact >= n:
            self._exact()
        return self.mean

    def _exact(self) -> None:
        """Recompute mean and squared deviations from the buffer (kills drift)."""
        c = self._count
        buf = self._buf if c == self.n else self._buf[:c]
        mean = sum(buf) / c
        m2 = 0.0
        for v in buf:
            d = v - mean
            m2 += d * d
        self.mean = mean
        self._m2 = m2
        self._since_exact = 0

    def values(self) -> list[float]:
        """The samples in the window, oldest first."""
        c = self._count
        if c < self.n:
            return self._buf[:c]
        return self._buf[self._i:] + self._buf[: self._i]
