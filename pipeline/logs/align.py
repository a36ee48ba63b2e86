"""Resample canonical channels onto the controller grid and report timing problems.

Method: **zero-order hold** by default. At grid time ``t_k`` each channel takes its last
sample with a timestamp ``<= t_k`` — exactly what a controller running at ``t_k`` could
have seen, so the offline replay sees the same inputs the online controller saw (for
the project's own logs, whose samples sit on the grid, the hold returns the logged
values bit for bit). Linear interpolation (``method="linear"``) is available for
plotting and comparison, but it uses a sample from the future and smooths quantised
values, so it is not the default.

A held value older than ``gap_factor`` nominal periods is not held: those grid points
are NaN and the gap is reported. Before a channel's first sample the channel is NaN.

Reported per channel: samples, nominal period (median spacing), gaps (> ``gap_factor``
× nominal), duplicated samples (same timestamp twice: the later one is dropped),
out-of-order timestamps (the samples are sorted, stably, before resampling). Per
message with an alive counter (signal map ``[alive.*]``): frames dropped (counter steps
> 1), duplicated (step 0), and counter jumps that look like resets. Frames no DBC
message describes come from the decoder's statistics and are copied into the report.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

DEFAULT_PERIOD_NS = 5_000_000
DEFAULT_GAP_FACTOR = 3.0
#: A sample up to this late still counts for a grid point (timestamps stored as float
#: seconds since the epoch carry ~0.2 µs of rounding noise, so a frame sent at t_k may be
#: logged at t_k - 1 ns or t_k + 1 ns).
DEFAULT_TOLERANCE_NS = 1000


@dataclass
class Gap:
    """A stretch without samples: from the last sample before it to the first after."""

    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


@dataclass
class ChannelTiming:
    """Timing of one channel's source samples."""

    samples: int
    nominal_period_ns: int
    gaps: list[Gap] = field(default_factory=list)
    duplicates: int = 0
    out_of_order: int = 0


@dataclass
class AliveReport:
    """What an alive counter says about a message's frames."""

    frames: int
    dropped: int
    duplicated: int
    resets: int


@dataclass
class AlignReport:
    """Everything :func:`align` found."""

    period_ns: int
    method: str
    gap_factor: float
    t0_ns: int
    n_samples: int
    channels: dict[str, ChannelTiming] = field(default_factory=dict)
    alive: dict[str, AliveReport] = field(default_factory=dict)
    unknown_ids: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)

    @property
    def total_gaps(self) -> int:
        return sum(len(c.gaps) for c in self.channels.values())


def check_alive(timestamps_ns: np.ndarray, counter: np.ndarray, modulo: int) -> AliveReport:
    """Count dropped and duplicated frames from an alive (rolling) counter.

    A step of ``k`` (mod ``modulo``) means ``k - 1`` frames were lost; a step of 0 is a
    duplicated frame. A step larger than half the modulo is counted as a reset (the
    sender restarted), not as losses.
    """
    c = np.asarray(counter, np.int64)
    ts = np.asarray(timestamps_ns)
    if ts.size > 1 and not bool(np.all(ts[1:] >= ts[:-1])):  # sorted: the stable order
        c = c[np.argsort(ts, kind="stable")]
    if c.size < 2:
        return AliveReport(int(c.size), 0, 0, 0)
    step = np.mod(np.diff(c), modulo)
    dup = int((step == 0).sum())
    reset = step > modulo // 2
    lost = np.where((step > 1) & ~reset, step - 1, 0)
    return AliveReport(int(c.size), int(lost.sum()), dup, int(reset.sum()))


def channel_timing(t: np.ndarray, gap_factor: float = DEFAULT_GAP_FACTOR
                   ) -> tuple[ChannelTiming, np.ndarray]:
    """Check one channel's timestamps; return the timing and the sort/keep index."""
    t = np.asarray(t, np.int64)
    ooo = int((np.diff(t) < 0).sum()) if t.size > 1 else 0
    # in time order (the stable sort's order is the identity then): no sort
    order = np.arange(t.size) if ooo == 0 else np.argsort(t, kind="stable")
    ts = t if ooo == 0 else t[order]
    keep = np.ones(ts.size, bool)
    if ts.size > 1:
        same = ts[1:] == ts[:-1]
        keep[:-1] &= ~same  # of equal timestamps keep the last one written
    dups = int((~keep).sum())
    idx = order[keep]
    tk = t[idx]
    d = np.diff(tk)
    nominal = int(np.median(d)) if d.size else 0
    gaps = []
    if d.size and nominal > 0:
        for k in np.flatnonzero(d > gap_factor * nominal):
            gaps.append(Gap(int(tk[k]), int(tk[k + 1])))
    return ChannelTiming(int(t.size), nominal, gaps, dups, ooo), idx


def align(channels: dict[str, tuple[np.ndarray, np.ndarray]],
          period_ns: int = DEFAULT_PERIOD_NS, method: str = "zoh",
          gap_factor: float = DEFAULT_GAP_FACTOR, t_start_ns: int | None = None,
          t_end_ns: int | None = None,
          alive: dict[str, tuple[np.ndarray, np.ndarray, int]] | None = None,
          unknown_ids: dict[str, int] | None = None,
          tolerance_ns: int = DEFAULT_TOLERANCE_NS, consume: bool = False
          ) -> tuple[pd.DataFrame, AlignReport]:
    """Resample channels onto a uniform grid.

    Parameters
    ----------
    channels : dict of str to (timestamps_ns, values)
        Each channel's own samples (as :func:`~scorpio.pipeline.logs.signal_map.load_channels`
        returns them).
    period_ns : int
        Grid period (default 5 ms, the controller period). Grid points are the
        multiples of the period (so the project's grid ``t_k = k·Δt`` is reproduced).
    method : {"zoh", "linear"}
        Zero-order hold (default) or linear interpolation.
    gap_factor : float
        A spacing larger than this many nominal periods of a channel is a gap; held or
        interpolated values are not produced inside it (NaN).
    t_start_ns, t_end_ns : int, optional
        Grid limits; default from the earliest to the latest sample of any channel.
    alive : dict of str to (timestamps_ns, counter, modulo), optional
        Alive counters by message.
    unknown_ids : dict, optional
        Frames no DBC message describes, per ID (copied into the report).
    tolerance_ns : int
        A sample stamped up to this much after ``t_k`` is taken as available at ``t_k``
        (timestamp rounding noise; default 1 µs).
    consume : bool
        Remove each channel from ``channels`` once it is on the grid, so that its samples
        can be freed while the next ones are resampled (a caller that needs them no
        more: an hour of the project's bus holds ~100 MiB of samples). The same frame.

    Returns
    -------
    frame : pandas.DataFrame
        Columns ``timestamp_ns`` (int64, absolute), ``t`` (s from the first grid
        point) and one float64 column per channel.
    report : AlignReport
    """
    if method not in ("zoh", "linear"):
        raise ValueError(f"method must be 'zoh' or 'linear', got {method!r}")
    if period_ns <= 0:
        raise ValueError("period_ns must be > 0")
    firsts = [int(np.min(t)) for t, _ in channels.values() if len(t)]
    lasts = [int(np.max(t)) for t, _ in channels.values() if len(t)]
    start = t_start_ns if t_start_ns is not None else (min(firsts) if firsts else 0)
    end = t_end_ns if t_end_ns is not None else (max(lasts) if lasts else start)
    k0 = -(-(start - tolerance_ns) // period_ns)  # ceil: first grid point at/after start
    k1 = end // period_ns
    grid = np.arange(k0, k1 + 1, dtype=np.int64) * period_ns
    report = AlignReport(period_ns, method, gap_factor, int(grid[0]) if grid.size else start,
                         int(grid.size), unknown_ids=dict(unknown_ids or {}))
    out: dict[str, np.ndarray] = {"timestamp_ns": grid,
                                  "t": (grid - (grid[0] if grid.size else 0)) / 1e9}
    # channels of one message share one timestamp array (load_channels): its times are
    # checked, sorted and looked up on the grid once
    seen: dict[int, tuple[ChannelTiming, np.ndarray, np.ndarray | None, np.ndarray]] = {}
    # how many channels still to come share each timestamp array: its sort and grid
    # lookup (an int64 per grid point) are dropped after its last channel
    users: dict[int, int] = {}
    for t, _ in channels.values():
        users[id(t)] = users.get(id(t), 0) + 1
    for name in list(channels):
        t, v = channels.pop(name) if consume else channels[name]
        hit = seen.get(id(t))
        if hit is None:
            timing, idx = channel_timing(t, gap_factor)
            # in time order with no duplicate (the project's logs): no copy, no gather
            ident = idx.size == len(t) and (idx.size == 0 or bool(
                idx[0] == 0 and idx[-1] == idx.size - 1 and np.all(idx[1:] > idx[:-1])))
            ts = np.asarray(t, np.int64) if ident else np.asarray(t, np.int64)[idx]
            hit = seen[id(t)] = (timing, None if ident else idx, ts,
                                 _zoh_pick(ts, grid, timing, gap_factor, tolerance_ns)
                                 if method == "zoh" and ts.size and grid.size else None)
        timing, idx, ts, last = hit
        report.channels[name] = replace(timing, gaps=list(timing.gaps))
        vs = np.asarray(v, np.float64)
        vs = vs if idx is None else vs[idx]
        out[name] = _resample(ts, vs, grid, method, timing, gap_factor, tolerance_ns, last)
        users[id(t)] -= 1
        if not users[id(t)]:
            del seen[id(t)]
        del t, v, vs, ts, idx, last, hit
    for name, (t, c, modulo) in (alive or {}).items():
        report.alive[name] = check_alive(t, c, modulo)
    # copy=False: the columns are not copied into one 2-D block (an hour: ~100 MiB)
    return pd.DataFrame(out, copy=False), report


def last_sample_index(ts: np.ndarray, grid: np.ndarray, tolerance_ns: int) -> np.ndarray:
    """Index of the last sample stamped at or before each grid point (+ the tolerance),
    -1 before the first: ``searchsorted(ts, grid + tolerance_ns, "right") - 1``.

    ``ts`` sorted. On the uniform grid of :func:`align` it is computed in one pass
    (the grid point each sample becomes available at, then a running maximum) instead
    of a binary search per grid point: the same integers, ~5 x faster on an hour's
    720,000 ticks.
    """
    if grid.size < 2 or ts.size == 0:
        return np.searchsorted(ts, grid + tolerance_ns, side="right") - 1
    period = int(grid[1] - grid[0])
    # first grid index k with grid[k] + tol >= ts_j: ceil((ts_j - tol - grid[0]) / P)
    k = np.clip(-((grid[0] - (ts - tolerance_ns)) // period), 0, grid.size)
    last = np.flatnonzero(np.r_[k[1:] != k[:-1], True])  # the last sample of each k
    at = np.full(grid.size + 1, -1, np.int64)
    at[k[last]] = last
    return np.maximum.accumulate(at[:-1])


def _zoh_pick(ts: np.ndarray, grid: np.ndarray, timing: ChannelTiming, gap_factor: float,
              tolerance_ns: int) -> np.ndarray:
    """Per grid point, the index of the sample the zero-order hold takes, -1 for NaN
    (before the first sample, or held longer than ``gap_factor`` nominal periods)."""
    i = last_sample_index(ts, grid, tolerance_ns)
    if timing.nominal_period_ns:
        max_age = gap_factor * timing.nominal_period_ns
        age = grid - ts[np.maximum(i, 0)]
        i[age > max_age] = -1
    return i


def _resample(ts: np.ndarray, vs: np.ndarray, grid: np.ndarray, method: str,
              timing: ChannelTiming, gap_factor: float, tolerance_ns: int,
              pick: np.ndarray | None = None) -> np.ndarray:
    if ts.size == 0 or grid.size == 0:
        return np.full(grid.size, np.nan)
    if method == "zoh":
        # the last sample at or before t_k (+ the tolerance), unless too old; ``pick``
        # is given when channels share their timestamps
        if pick is None:
            pick = _zoh_pick(ts, grid, timing, gap_factor, tolerance_ns)
        res = vs[np.maximum(pick, 0)]
        res[pick < 0] = np.nan
        return res
    res = np.full(grid.size, np.nan)
    i = last_sample_index(ts, grid, tolerance_ns)
    valid = i >= 0
    inside = valid & (grid <= ts[-1])
    res[inside] = np.interp(grid[inside], ts, vs)
    if timing.nominal_period_ns:
        max_age = gap_factor * timing.nominal_period_ns
        ii = np.clip(i, 0, ts.size - 1)
        nxt = np.clip(i + 1, 0, ts.size - 1)
        span = ts[nxt] - ts[ii]
        res[valid & (span > max_age)] = np.nan
    return res
