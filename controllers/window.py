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

import sys

import numpy as np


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


def keep(mask: np.ndarray | None, new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """``new`` where ``mask`` is True (all of it if ``mask`` is None), else ``old``.

    The masked update of every array block (issue 22): a run masked out keeps its state
    exactly. ``np.where`` only selects, so each element is one of the two, bit for bit.
    """
    if mask is None:
        return new
    return np.where(mask, new, old)


def update_state(block: object, new: dict[str, np.ndarray], mask: np.ndarray | None) -> None:
    """Set the state attributes ``new`` (name -> (n,) array) of an array block, only for
    the runs where ``mask`` is True (all if None): the others keep their values."""
    if mask is None:
        block.__dict__.update(new)
        return
    for name, value in new.items():
        setattr(block, name, np.where(mask, value, getattr(block, name)))


class Limit:
    """A symmetric saturation ``±lim`` of N runs, prepared once for :func:`saturate`.

    Parameters
    ----------
    lim : ndarray, shape (n,), or float
        The limit of each run (> 0 for the fast form; 0, negative or NaN are valid too).
    """

    __slots__ = ("hi", "lo", "positive")

    def __init__(self, lim: np.ndarray | float) -> None:
        self.hi = np.array(lim, dtype=np.float64)
        self.lo = -self.hi
        self.positive = bool(np.all(self.hi > 0.0))


def saturate(u: np.ndarray, lim: np.ndarray | float | Limit) -> np.ndarray:
    """The scalar code's ``lim if u > lim else (-lim if u < -lim else u)`` per element.

    With every limit > 0, ``minimum(maximum(u, -lim), lim)`` gives the same bits (u
    beyond a limit gives the limit; u inside, u itself; at a tie both are the same
    nonzero value; NaN propagates) and is several times cheaper than two ``np.where``.
    Otherwise (a zero limit, where -0.0 and 0.0 tie) the same two comparisons in the
    same order as the ternary (``np.clip`` does not promise its sign of zero).
    """
    if isinstance(lim, Limit):
        if lim.positive:
            return np.minimum(np.maximum(u, lim.lo), lim.hi)
        lim = lim.hi
    elif isinstance(lim, float) and lim > 0.0:
        return np.minimum(np.maximum(u, -lim), lim)
    return np.where(u > lim, lim, np.where(u < -lim, -lim, u))


def python_sum(rows: np.ndarray) -> np.ndarray:
    """Python's ``sum(list)`` of each column of ``rows`` (shape (m, n) -> (n,)), bit for bit.

    ``np.sum`` adds pairwise, which rounds differently. Python's ``sum`` starts from the
    int 0 (``0 + -0.0`` is ``0.0``) and adds left to right; from Python 3.12 on it adds
    floats with Neumaier's compensated summation (CPython's ``builtin_sum_impl``), which
    is replicated here for the interpreter that runs the scalar code.
    """
    acc = 0.0 + rows[0]
    if sys.version_info < (3, 12):
        for j in range(1, rows.shape[0]):
            acc = acc + rows[j]
        return acc
    c = np.zeros_like(acc)
    for j in range(1, rows.shape[0]):
        x = rows[j]
        t = acc + x
        c = c + np.where(np.abs(acc) >= np.abs(x), (acc - t) + x, (x - t) + acc)
        acc = t
    # CPython adds the compensation only when it is nonzero and finite (keeps -0.0, inf)
    return np.where((c != 0.0) & np.isfinite(c), acc + c, acc)


class SlidingWindowArray:
    """The array form of :class:`SlidingWindow`, bit for bit: N windows of one length.

    Each run has its own ring buffer, counters and moments and does exactly what its
    :class:`SlidingWindow` does (the same sliding Welford update, the same exact
    recomputation every ``length`` pushes of that run); a run masked out of a
    :meth:`push` does not advance.

    Parameters
    ----------
    length : int
        Window length, samples (>= 1), equal for all runs.
    n : int
        Number of runs.

    Attributes
    ----------
    mean : ndarray, shape (n,)
        Mean of each run's window.
    count : ndarray of int64, shape (n,)
        Samples in each run's window.
    """

    def __init__(self, length: int, n: int) -> None:
        if length < 1:
            raise ValueError(f"window length must be >= 1, got {length}")
        self.length = int(length)
        self.n = int(n)
        self._cols = np.arange(self.n)
        self._buf = np.zeros((self.length, self.n))
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Empty the windows of all runs, or of those where ``mask`` is True."""
        if mask is None:
            self._buf[:] = 0.0
            self._i = np.zeros(self.n, dtype=np.int64)
            self.count = np.zeros(self.n, dtype=np.int64)
            self.mean = np.zeros(self.n)
            self._m2 = np.zeros(self.n)
            self._since_exact = np.zeros(self.n, dtype=np.int64)
            # every run's counters are equal until a masked push or reset: kept as
            # Python ints, the ring position is then one row for the whole block
            self._uniform = True
            self._u_i = self._u_since = 0
            return
        self._leave_uniform()
        self._buf[:, mask] = 0.0
        # rebound, never written in place: callers may hold the previous arrays
        for name in ("_i", "count", "mean", "_m2", "_since_exact"):
            setattr(self, name, keep(mask, np.zeros_like(getattr(self, name)),
                                     getattr(self, name)))

    def _leave_uniform(self) -> None:
        if self._uniform:
            self._i = np.full(self.n, self._u_i, dtype=np.int64)
            self._since_exact = np.full(self.n, self._u_since, dtype=np.int64)
            self._uniform = False

    @property
    def full(self) -> np.ndarray:
        """True for the runs whose window holds ``length`` samples."""
        return self.count == self.length

    @property
    def var(self) -> np.ndarray:
        """Population variance of each run's window (as :attr:`SlidingWindow.var`)."""
        with np.errstate(all="ignore"):
            v = self._m2 / self.count
        return np.where(self.count == 0, 0.0, np.where(v > 0.0, v, 0.0))

    def push(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Add one sample per run (runs where ``mask`` is False are left alone); return
        the means, shape (n,). :meth:`SlidingWindow.push`'s operations, per run."""
        if mask is None and self._uniform:
            return self._push_uniform(x)
        self._leave_uniform()
        L = self.length
        cols = self._cols
        count, mean, m2, i = self.count, self.mean, self._m2, self._i
        with np.errstate(all="ignore"):
            growing = count < L
            # growing phase: plain Welford
            c1 = count + 1
            d = x - mean
            mean_g = mean + d / c1
            m2_g = m2 + d * (x - mean_g)
            # full: one sample in, the oldest out
            old = self._buf[i, cols]
            mean_f = mean + (x - old) / L
            m2_f = m2 + (x - old) * (x - mean_f + old - mean)
            new_mean = np.where(growing, mean_g, mean_f)
            new_m2 = np.where(growing, m2_g, m2_f)
            new_count = np.where(growing, c1, count)
        act = np.ones(self.n, dtype=bool) if mask is None else mask
        self._buf[i[act], cols[act]] = x[act]
        i1 = i + 1
        self._i = keep(mask, np.where(i1 == L, 0, i1), i)
        self.count = keep(mask, new_count, count)
        self.mean = keep(mask, new_mean, mean)
        self._m2 = keep(mask, new_m2, m2)
        self._since_exact = keep(mask, self._since_exact + 1, self._since_exact)
        due = self._since_exact >= L
        if due.any():
            self._exact(due)
        return self.mean

    def _push_uniform(self, x: np.ndarray) -> np.ndarray:
        """:meth:`push` of every run while all runs' counters are equal (the usual case:
        no masks), the same operations with the counters as Python ints."""
        L, i = self.length, self._u_i
        with np.errstate(all="ignore"):
            c = int(self.count[0])
            if c < L:
                # growing phase: plain Welford
                c += 1
                d = x - self.mean
                mean = self.mean + d / c
                self._m2 = self._m2 + d * (x - mean)
                self.count = np.full(self.n, c, dtype=np.int64)
            else:
                old = self._buf[i]
                mean_old = self.mean
                mean = mean_old + (x - old) / L
                self._m2 = self._m2 + (x - old) * (x - mean + old - mean_old)
            self.mean = mean
        self._buf[i] = x
        self._u_i = 0 if i + 1 == L else i + 1
        self._u_since += 1
        if self._u_since >= L:
            self._exact(slice(None))
            self._u_since = 0
        return self.mean

    def _exact(self, rows: np.ndarray | slice) -> None:
        """Recompute mean and squared deviations of the runs ``rows`` (bool) from their
        buffers (:meth:`SlidingWindow._exact`). A run is due after ``length`` pushes
        since its reset or last recomputation, so its window is full: the whole buffer,
        in buffer order, as the scalar's ``sum(buf)`` and its loop."""
        buf = self._buf[:, rows]
        with np.errstate(all="ignore"):
            mean = python_sum(buf) / self.length
            m2 = np.zeros_like(mean)
            for j in range(self.length):
                d = buf[j] - mean
                m2 = m2 + d * d
        if isinstance(rows, slice):
            self.mean, self._m2 = mean, m2
            return
        self.mean[rows] = mean  # both arrays were made by this push
        self._m2[rows] = m2
        self._since_exact[rows] = 0
