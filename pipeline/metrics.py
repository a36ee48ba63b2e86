"""Experiment-comparison metrics of a run (the paper's section V, in numbers).

Every metric is a pure function of numpy arrays, documented with its formula and unit;
:func:`compute_metrics` applies them to a run's timeseries (``docs/interfaces.md``) and
returns a flat, JSON-serialisable ``{name: value}`` dict. ``docs/metrics.md`` lists every
name with its unit, window and direction (lower / higher is better); :data:`METRICS` is
the same table in code, used by the reports and the regression check.

Conventions
-----------
* Pitch error ``e = theta - theta_eq`` (rad): the body's pitch minus the *true* balance
  pitch, so a payload that moves the balance point does not count as an error once the
  robot leans to the new balance point.
* Event windows start at an event's onset ``t_e`` (the first sample with ``t >= t_e``)
  and end before the next event's onset, or at the end of the run. Time in IAE/ITAE and
  in settling and convergence times is measured from ``t_e``.
* After a fall the body lies on its chassis; samples after the first ``fallen`` sample
  are not used. Metrics that need the end of the response are ``None`` when the run
  fell inside the window.
* A metric that cannot be computed (its columns are absent, the window is empty, the
  quantity is undefined) is ``None``, never NaN.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from scorpio.errors import ConfigError

#: Absolute settling band on the pitch error, rad (0.57 deg).
SETTLE_BAND = 0.01
#: Time the signal must stay inside a band, until the window ends, to count as settled, s.
SETTLE_HOLD = 0.5
#: Hysteresis of the zero-crossing count of the pitch error, rad (0.29 deg): sensor-noise
#: tremor of a balanced robot stays below it, a real oscillation does not.
CROSSING_HYSTERESIS = 0.005
#: Band of the zero-offset estimate around the true balance pitch, rad (0.29 deg); a 5 kg
#: weight moves the balance pitch by a few hundredths of a radian, so 0.01 would be too coarse.
ZERO_OFFSET_BAND = 0.005
#: Below this maximum displacement, m, position recovery is undefined (nothing to recover).
MIN_RECOVERY_DISPLACEMENT = 1e-3

#: Span at the end of a window over which the final speed is averaged, s.
FINAL_SPAN = 1.0

#: Span after an event's onset over which the saturation-robust current metrics are taken,
#: s: the start-up (after a release) or the answer to a push, where the drivers saturate.
INITIAL_SPAN = 0.5
#: The drivers' current limit, A, when the run does not say (the FMU's ``I_max`` start).
CURRENT_LIMIT = 40.0
#: A wheel current within this fraction of the limit is *at* the limit: the drivers' current
#: loop (first order, 1.5 ms) reaches a clamped set-point to within 0.1 % in two 5 ms samples.
LIMIT_TOLERANCE = 0.005

#: Event kinds that open a metric window (a remote command only closes one).
DISTURBANCE_KINDS = ("release", "push", "payload")

Value = float | int | bool | None


# --------------------------------------------------------------------------------------
# The metric table (names, units, directions) shared with docs/metrics.md and the reports
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MetricInfo:
    """What one metric means.

    Attributes
    ----------
    unit : str
        Unit of the value (``"-"`` for ratios and counts, ``"bool"`` for flags).
    direction : str
        ``"lower"`` or ``"higher"`` is better; ``"info"`` for descriptive values that are
        not a quality (for ``fell``: ``False`` is better, i.e. ``"lower"``).
    window : str
        ``"event"`` (computed in an event window; unprefixed for the primary event,
        ``<kind><n>_`` for each disturbance event) or ``"run"`` (whole run).
    summary : str
        One line: what it is.
    """

    unit: str
    direction: str
    window: str
    summary: str


METRICS: dict[str, MetricInfo] = {
    # event window
    "event_t": MetricInfo("s", "info", "event", "onset of the window's event"),
    "peak_pitch_error": MetricInfo("rad", "lower", "event", "max |theta - theta_eq|"),
    "peak_pitch_rate": MetricInfo("rad/s", "lower", "event", "max |omega|"),
    "iae_pitch": MetricInfo("rad·s", "lower", "event", "integral of |e| dt"),
    "ise_pitch": MetricInfo("rad²·s", "lower", "event", "integral of e² dt"),
    "itae_pitch": MetricInfo("rad·s²", "lower", "event", "integral of (t - t_e)|e| dt"),
    "settling_time": MetricInfo("s", "lower", "event",
                                f"time from onset until |e| <= {SETTLE_BAND} rad for good"),
    "pitch_overshoot": MetricInfo("rad", "lower", "event",
                                  "largest error opposite the main excursion, after it"),
    "pitch_overshoot_ratio": MetricInfo("-", "lower", "event",
                                        "pitch_overshoot / peak_pitch_error"),
    "pitch_crossings": MetricInfo("-", "lower", "event",
                                  f"zero crossings of e with ±{CROSSING_HYSTERESIS} rad "
                                  "hysteresis"),
    "peak_current": MetricInfo("A", "lower", "event", "max |i| over both wheels"),
    "rms_current": MetricInfo("A", "lower", "event", "max over wheels of RMS(i)"),
    "initial_rms_current": MetricInfo("A", "lower", "event",
                                      f"max over wheels of RMS(i) over the first "
                                      f"{INITIAL_SPAN:g} s"),
    "initial_charge": MetricInfo("A·s", "lower", "event",
                                 f"max over wheels of integral |i| dt over the first "
                                 f"{INITIAL_SPAN:g} s"),
    "time_at_limit": MetricInfo("s", "lower", "event",
                                "time with a wheel current at the driver's limit"),
    "energy": MetricInfo("J", "lower", "event", "integral of sum u·i dt (net)"),
    "energy_abs": MetricInfo("J", "lower", "event", "integral of sum |u·i| dt (gross)"),
    "max_displacement": MetricInfo("m", "lower", "event", "max |x - x(t_e)|"),
    "final_displacement": MetricInfo("m", "lower", "event", "|x(end) - x(t_e)|"),
    "position_recovery": MetricInfo("-", "higher", "event",
                                    "1 - final_displacement / max_displacement"),
    "final_speed": MetricInfo("m/s", "lower", "event",
                              f"mean |v| over the window's last {FINAL_SPAN:g} s "
                              "(still running away?)"),
    "rebound": MetricInfo("m", "lower", "event",
                          "push only: largest displacement back past the start, "
                          "opposite the push, after the peak"),
    "rebound_ratio": MetricInfo("-", "lower", "event",
                                "push only: rebound / peak displacement along the push"),
    "rebound_travel": MetricInfo("m", "lower", "event",
                                 "push only: travel back from the furthest point along "
                                 "the push, after it"),
    "speed_trend": MetricInfo("m/s²", "lower", "event",
                              "least-squares slope of |v| over the window's second half "
                              "(speed still growing?)"),
    "time_to_fall": MetricInfo("s", "higher", "event",
                               "t_fall - t_e if the robot fell in the window"),
    "zero_offset_error": MetricInfo("rad", "lower", "event",
                                    "|ctl_theta_o - theta_eq| at the window's end"),
    "zero_offset_convergence_time": MetricInfo(
        "s", "lower", "event",
        f"time from onset until |ctl_theta_o - theta_eq| <= {ZERO_OFFSET_BAND} rad for good"),
    # whole run
    "fell": MetricInfo("bool", "lower", "run", "the robot fell (False is better)"),
    "t_fall": MetricInfo("s", "info", "run", "time of the fall (run clock)"),
    "duration": MetricInfo("s", "info", "run", "time covered by the timeseries"),
    "yaw_drift": MetricInfo("rad", "lower", "run",
                            "|yaw(end) - yaw(start)| before any yaw command"),
    "run_peak_current": MetricInfo("A", "lower", "run", "max |i| over both wheels, whole run"),
    "run_energy_abs": MetricInfo("J", "lower", "run", "integral of sum |u·i| dt, whole run"),
    "run_max_displacement": MetricInfo("m", "lower", "run", "max |x - x(0)|, whole run"),
    "run_final_displacement": MetricInfo("m", "lower", "run", "|x(end) - x(0)|, whole run"),
}

EVENT_METRICS: tuple[str, ...] = tuple(k for k, v in METRICS.items() if v.window == "event")
RUN_METRICS: tuple[str, ...] = tuple(k for k, v in METRICS.items() if v.window == "run")


def metric_info(name: str) -> MetricInfo | None:
    """Look a metric name up, also with a per-event prefix (``payload2_rebound``).

    Parameters
    ----------
    name : str
        A key of :func:`compute_metrics`' result.

    Returns
    -------
    MetricInfo or None
        Its description, or None for an unknown name.
    """
    if name in METRICS:
        return METRICS[name]
    head, sep, base = name.partition("_")
    kind = head.rstrip("0123456789")
    if sep and kind in DISTURBANCE_KINDS and head != kind and base in EVENT_METRICS:
        return METRICS[base]
    return None


# --------------------------------------------------------------------------------------
# Display units: what a person reads (data files stay in SI)
# --------------------------------------------------------------------------------------

#: Degrees per radian (``math.degrees`` multiplies by the same constant).
DEG_PER_RAD = 180.0 / math.pi

#: The angle units every human-read table shows in degrees, as the paper does:
#: SI unit -> (unit shown, factor from the SI value). ``rad²·s`` (ISE) scales by the
#: square. Every other unit is shown as it is. ``metrics.json``, ``metrics_table.json``,
#: ``claims.json``, ``summary.csv`` and the Parquet tables keep the SI values.
DISPLAY_UNITS: dict[str, tuple[str, float]] = {
    "rad": ("deg", DEG_PER_RAD),
    "rad/s": ("deg/s", DEG_PER_RAD),
    "rad·s": ("deg·s", DEG_PER_RAD),
    "rad²·s": ("deg²·s", DEG_PER_RAD ** 2),
    "rad·s²": ("deg·s²", DEG_PER_RAD),
}


def display_unit_of(unit: str) -> tuple[str, float]:
    """The unit a person reads for an SI unit, and the factor from SI to it.

    Parameters
    ----------
    unit : str
        An SI unit as in :data:`METRICS` (``"rad"``, ``"rad/s"``, ``"A"``, …) or a
        condition's unit (``data/conditions.toml``).

    Returns
    -------
    (str, float)
        ``("deg", 57.29…)`` for ``"rad"`` (:data:`DISPLAY_UNITS`); ``(unit, 1.0)`` for
        every other unit.
    """
    return DISPLAY_UNITS.get(unit, (unit, 1.0))


def display_unit(name: str) -> tuple[str, float]:
    """The unit a metric is shown in, and the factor from its SI value.

    Parameters
    ----------
    name : str
        A metric name, also per event (``push1_peak_pitch_error``: :func:`metric_info`).

    Returns
    -------
    (str, float)
        ``("deg", 57.29…)`` for an angle metric; ``("?", 1.0)`` for an unknown name.
    """
    info = metric_info(name)
    return display_unit_of(info.unit) if info is not None else ("?", 1.0)


def display(name: str, value: Any) -> tuple[Any, str]:
    """A metric's SI value as a person reads it: the value and its unit.

    rad → deg, rad/s → deg/s, rad·s → deg·s, rad²·s → deg²·s, rad·s² → deg·s²
    (:data:`DISPLAY_UNITS`); other units unchanged. Used by every human-read table
    (``scorpio compare``, ``scorpio paper``, the batch ``summary.md``); data files keep
    the SI value.

    Parameters
    ----------
    name : str
        A metric name, also per event (``push1_peak_pitch_error``).
    value : float, int, bool or None
        The SI value (as in ``metrics.json``).

    Returns
    -------
    (value, str)
        The value in the shown unit (None, booleans and non-finite values unchanged;
        integers unchanged when the factor is 1) and the shown unit (``"?"`` for an
        unknown name).

    Examples
    --------
    >>> display("peak_pitch_error", math.pi / 36)
    (5.0, 'deg')
    >>> display("push1_peak_current", 30.0)
    (30.0, 'A')
    """
    unit, factor = display_unit(name)
    if value is None or isinstance(value, bool) or factor == 1.0:
        return value, unit
    if not isinstance(value, int | float) or not math.isfinite(value):
        return value, unit
    return float(value) * factor, unit


# --------------------------------------------------------------------------------------
# Pure functions on arrays
# --------------------------------------------------------------------------------------

def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    """Trapezoidal integral of samples ``y`` at times ``t`` (numpy-version independent)."""
    if len(t) < 2:
        return float("nan")
    return float(np.sum(_trapezoids(y, np.diff(t))))


def _trapezoids(y: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """The trapezoids ``(y_k + y_{k+1}) / 2 · Δt_k`` of samples ``y`` with intervals
    ``dt = diff(t)``: the terms :func:`_trapezoid` sums. Each depends on its two samples
    only, so the sum over a slice ``[i0, i1 - 1)`` of a run's trapezoids is the integral
    over samples ``[i0, i1)``, to the bit (:func:`compute_metrics` slices them per window
    instead of forming each window's own). ``y`` may be 2-D, a quantity per row."""
    return 0.5 * (y[..., 1:] + y[..., :-1]) * dt


def pitch_error(theta: np.ndarray, theta_eq: np.ndarray) -> np.ndarray:
    """Pitch error against the true balance pitch.

    ``e = theta - theta_eq``, rad.

    Parameters
    ----------
    theta : ndarray
        Body pitch, rad (positive leaning forward).
    theta_eq : ndarray
        True balance pitch (plant truth), rad.

    Returns
    -------
    ndarray
        Pitch error, rad.
    """
    return np.asarray(theta, dtype=float) - np.asarray(theta_eq, dtype=float)


def peak_abs(y: np.ndarray) -> float | None:
    """Peak magnitude ``max_k |y_k|`` (unit of ``y``); None for an empty array.

    Parameters
    ----------
    y : ndarray
        Samples.

    Returns
    -------
    float or None
        The largest absolute value.
    """
    y = np.asarray(y, dtype=float)
    if y.size == 0:
        return None
    return float(np.max(np.abs(y)))


def iae(t: np.ndarray, e: np.ndarray) -> float:
    """Integral of the absolute error, ``IAE = ∫ |e| dt`` (rad·s for a pitch error).

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    e : ndarray
        Error samples.

    Returns
    -------
    float
        Trapezoidal integral over the samples (NaN for fewer than two samples).
    """
    return _trapezoid(np.abs(np.asarray(e, dtype=float)), np.asarray(t, dtype=float))


def ise(t: np.ndarray, e: np.ndarray) -> float:
    """Integral of the squared error, ``ISE = ∫ e² dt`` (rad²·s for a pitch error).

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    e : ndarray
        Error samples.

    Returns
    -------
    float
        Trapezoidal integral over the samples (NaN for fewer than two samples).
    """
    e = np.asarray(e, dtype=float)
    return _trapezoid(e * e, np.asarray(t, dtype=float))


def itae(t: np.ndarray, e: np.ndarray, t0: float) -> float:
    """Integral of the time-weighted absolute error, ``ITAE = ∫ (t - t0) |e| dt``.

    Time is measured from the event onset ``t0``, so the weight is independent of when
    the event happens in the run (rad·s² for a pitch error).

    Parameters
    ----------
    t : ndarray
        Sample times, s (``t >= t0``).
    e : ndarray
        Error samples.
    t0 : float
        Event onset, s.

    Returns
    -------
    float
        Trapezoidal integral over the samples (NaN for fewer than two samples).
    """
    t = np.asarray(t, dtype=float)
    return _trapezoid((t - t0) * np.abs(np.asarray(e, dtype=float)), t)


def settling_time(t: np.ndarray, e: np.ndarray, t0: float, band: float = SETTLE_BAND,
                  hold: float = SETTLE_HOLD) -> float | None:
    """Time from ``t0`` until ``|e|`` enters an absolute band for good.

    ``T_s = t_s - t0`` where ``t_s`` is the time ``|e|`` last enters ``[0, band]``: after
    the last sample with ``|e| > band`` the crossing is interpolated linearly between that
    sample and the next. If ``|e| <= band`` on every sample, ``T_s = t[0] - t0`` (0 when the
    window starts at the onset). The band is absolute (not relative to a final value), so
    a run that settles away from the balance point never counts as settled.

    Parameters
    ----------
    t : ndarray
        Sample times, s (the window).
    e : ndarray
        Error samples (same unit as ``band``).
    t0 : float
        Event onset, s.
    band : float
        Half-width of the band, e.g. :data:`SETTLE_BAND` rad.
    hold : float
        The signal must stay in the band from ``t_s`` to the last sample for at least this
        long, s; otherwise it has not been seen to settle.

    Returns
    -------
    float or None
        Settling time, s; None if the signal is out of the band at the end, stays in it
        for less than ``hold``, or the window is empty. NaN samples count as out of band.
    """
    return _settling(np.asarray(t, dtype=float), np.abs(np.asarray(e, dtype=float)), t0,
                     band, hold)


def _settling(t: np.ndarray, a: np.ndarray, t0: float, band: float,
              hold: float) -> float | None:
    """:func:`settling_time` of ``a = |e|`` (s)."""
    if t.size == 0:
        return None
    outside = ~(a <= band)  # NaN compares False, so it counts as outside
    if not outside.any():
        ts = t[0]
    else:
        j = int(np.flatnonzero(outside)[-1])
        if j == t.size - 1:
            return None
        aj, an = a[j], a[j + 1]
        frac = (aj - band) / (aj - an) if np.isfinite(aj) and aj > an else 1.0
        ts = t[j] + frac * (t[j + 1] - t[j])
    if t[-1] - ts < hold:
        return None
    return float(ts - t0)


def overshoot(e: np.ndarray) -> tuple[float | None, float | None]:
    """Overshoot of the error after its main excursion.

    With ``k*`` the first sample of ``max |e|`` (the main excursion, sign ``s = sign e[k*]``),
    ``overshoot = max(0, max_{k >= k*} (-s e_k))``: the largest error on the opposite side
    of the main excursion, after it. ``ratio = overshoot / |e[k*]|``.

    Parameters
    ----------
    e : ndarray
        Error samples of the window (e.g. pitch error, rad).

    Returns
    -------
    (float or None, float or None)
        Overshoot (unit of ``e``) and its ratio to the main excursion (-); None for an
        empty window, ratio None for an identically zero error.
    """
    e = np.asarray(e, dtype=float)
    return _overshoot(e, np.abs(e))


def _overshoot(e: np.ndarray, a: np.ndarray) -> tuple[float | None, float | None]:
    """:func:`overshoot` of ``e`` with ``a = |e|``."""
    if e.size == 0 or not np.isfinite(e).all():
        return None, None
    k = int(np.argmax(a))
    peak = a[k]
    if peak == 0.0:
        return 0.0, None
    s = math.copysign(1.0, e[k])
    over = max(0.0, float((-s * e[k:]).max()))
    return over, over / peak


def hysteresis_crossings(e: np.ndarray, hysteresis: float = CROSSING_HYSTERESIS) -> int:
    """Zero crossings of a signal counted with a Schmitt trigger.

    The state is +1 while ``e > h``, -1 while ``e < -h`` and unchanged in between; the
    count is the number of state changes, i.e. of sign changes in the sequence of samples
    with ``|e| > h``. A tremor below ``h`` never counts; each half-period of an oscillation
    whose lobes exceed ``h`` on both sides counts once (a full period counts 2).

    Parameters
    ----------
    e : ndarray
        Signal samples (e.g. pitch error, rad).
    hysteresis : float
        Half-width ``h`` of the dead band, unit of ``e``.

    Returns
    -------
    int
        Number of crossings (-).
    """
    e = np.asarray(e, dtype=float)
    return _crossings(e, np.abs(e), hysteresis)


def _crossings(e: np.ndarray, a: np.ndarray, hysteresis: float) -> int:
    """:func:`hysteresis_crossings` of ``e`` with ``a = |e|``."""
    state = np.sign(e[a > hysteresis])
    return int(np.count_nonzero(np.diff(state)))


def peak_current(i_left: np.ndarray, i_right: np.ndarray) -> float | None:
    """Peak motor current ``max_k max(|i_L,k|, |i_R,k|)``, A.

    Parameters
    ----------
    i_left, i_right : ndarray
        Wheel motor currents, A.

    Returns
    -------
    float or None
        Peak current over both wheels; None for an empty window.
    """
    il, ir = np.asarray(i_left, dtype=float), np.asarray(i_right, dtype=float)
    if il.size == 0:
        return None
    return _peak_current(np.abs(il), np.abs(ir))


def _peak_current(a_left: np.ndarray, a_right: np.ndarray) -> float:
    """:func:`peak_current` of the magnitudes ``|i_L|``, ``|i_R|`` (A, not empty)."""
    return float(max(a_left.max(), a_right.max()))


def rms_current(t: np.ndarray, i_left: np.ndarray, i_right: np.ndarray) -> float:
    """RMS motor current of the more loaded wheel, A.

    ``I_rms = max_side sqrt( ∫ i_side² dt / (t_end - t_start) )`` (trapezoidal integral), so
    a constant current ``c`` gives exactly ``|c|``.

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    i_left, i_right : ndarray
        Wheel motor currents, A.

    Returns
    -------
    float
        RMS current (NaN for fewer than two samples).
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2 or t[-1] <= t[0]:
        return float("nan")
    span = t[-1] - t[0]
    il, ir = np.asarray(i_left, dtype=float), np.asarray(i_right, dtype=float)
    return _rms(_trapezoid(il * il, t), _trapezoid(ir * ir, t), span)


def _rms(int_left_sq: float, int_right_sq: float, span: float) -> float:
    """:func:`rms_current` from the integrals ``∫ i_side² dt`` (A²·s) over ``span`` (s)."""
    return math.sqrt(max(int_left_sq, int_right_sq) / span)


def charge(t: np.ndarray, i_left: np.ndarray, i_right: np.ndarray) -> float:
    """Charge drawn by the more loaded wheel, ``Q = max_side ∫ |i_side| dt``, A·s.

    Unlike the peak current, it keeps discriminating when both drivers sit at their
    current limit: the longer (or more often) a controller saturates, the more it draws.
    Parameters as :func:`rms_current` (times in s, currents in A); trapezoidal, NaN for
    fewer than two samples.
    """
    t = np.asarray(t, dtype=float)
    il, ir = np.abs(np.asarray(i_left, dtype=float)), np.abs(np.asarray(i_right, dtype=float))
    return max(_trapezoid(il, t), _trapezoid(ir, t))


def time_at_limit(t: np.ndarray, i_left: np.ndarray, i_right: np.ndarray,
                  limit: float = CURRENT_LIMIT, tolerance: float = LIMIT_TOLERANCE) -> float:
    """Time a wheel current spends at the driver's current limit, s.

    ``T_lim = Δt · #{k : max(|i_L,k|, |i_R,k|) >= (1 - tolerance) · I_max}`` with ``Δt``
    the median sample interval: each sample at the limit stands for one controller
    period. A peak current equal to ``I_max`` says only that the limit was reached; this
    says for how long.

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    i_left, i_right : ndarray
        Wheel motor currents, A.
    limit : float
        The drivers' current limit ``I_max``, A (the plant's ``I_max``).
    tolerance : float
        Relative band below the limit that counts as at the limit.

    Returns
    -------
    float
        Time at the limit, s (0 for fewer than two samples).
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return 0.0
    il, ir = np.abs(np.asarray(i_left, dtype=float)), np.abs(np.asarray(i_right, dtype=float))
    return _time_at_limit(_at_limit(il, ir, limit, tolerance), np.diff(t))


def _at_limit(a_left: np.ndarray, a_right: np.ndarray, limit: float,
              tolerance: float) -> np.ndarray:
    """Which samples of :func:`time_at_limit` are at the limit, from ``|i_L|``, ``|i_R|``."""
    return np.maximum(a_left, a_right) >= (1.0 - tolerance) * float(limit)


def _time_at_limit(at: np.ndarray, dt: np.ndarray) -> float:
    """:func:`time_at_limit` from the samples at the limit and the intervals ``dt`` (s)."""
    return float(np.count_nonzero(at) * np.median(dt))


def speed_trend(t: np.ndarray, v: np.ndarray) -> float | None:
    """Is the speed still growing? The slope of ``|v|`` over the window's second half.

    ``a_v`` = least-squares slope of ``|v_k|`` against ``t_k`` over the samples with
    ``t_k >= (t_0 + t_end) / 2``, m/s². A robot that holds its position or creeps at a
    constant speed has ``a_v ≈ 0`` whatever the window's length; one that keeps
    accelerating away (diverging) has ``a_v > 0``. The first half, with the transient of
    the event, is left out. The fit is ``numpy.polyfit``'s (:func:`_polyfit_slope`).

    Parameters
    ----------
    t : ndarray
        Sample times of the window, s.
    v : ndarray
        Forward speed, m/s.

    Returns
    -------
    float or None
        Slope, m/s²; None if the second half holds fewer than 1 s of samples.
    """
    return _speed_trend(np.asarray(t, dtype=float), np.abs(np.asarray(v, dtype=float)))


def _speed_trend(t: np.ndarray, a: np.ndarray) -> float | None:
    """:func:`speed_trend` of the speed's magnitude ``a = |v|`` (m/s²)."""
    if t.size < 2 or t[-1] - t[0] < 2.0 - 1e-9:
        return None
    sel = t >= 0.5 * (t[0] + t[-1])
    v = a[sel]
    if not np.isfinite(v).all():
        return None
    return _polyfit_slope(t[sel] - t[sel][0], v)


def _polyfit_slope(x: np.ndarray, y: np.ndarray) -> float:
    """``numpy.polyfit(x, y, 1)[0]``, to the bit: polyfit's own steps (the matrix
    ``[x, 1]`` scaled by its columns' norms, ``numpy.linalg.lstsq`` with
    ``rcond = len(x)·eps``, the slope unscaled), in 1-D operations. Hand-written because
    polyfit's (n, 2) array operations cost twice its least-squares solve: it was a sixth
    of a run's metrics. The norms are the sequential sums numpy forms down the matrix's
    columns (``cumsum``; the sum of ``n`` ones is ``n``). ``tests/test_metrics_fast.py``
    checks it against ``numpy.polyfit``."""
    x = np.asarray(x, dtype=float) + 0.0
    y = np.asarray(y, dtype=float) + 0.0
    m = x.size
    s0, s1 = np.sqrt(np.cumsum(x * x)[-1]), np.sqrt(np.float64(m))
    lhs = np.empty((m, 2))
    lhs[:, 0] = x / s0
    lhs[:, 1] = 1.0 / s1
    c, _, rank, _ = np.linalg.lstsq(lhs, y, m * np.finfo(np.float64).eps)
    if rank != 2:
        warnings.warn("Polyfit may be poorly conditioned", np.exceptions.RankWarning,
                      stacklevel=2)
    return float(c[0] / s0)


def electrical_energy(t: np.ndarray, u_left: np.ndarray, i_left: np.ndarray,
                      u_right: np.ndarray, i_right: np.ndarray,
                      absolute: bool = False) -> float:
    """Electrical energy delivered to the two motors, J.

    Net: ``E = ∫ (u_L i_L + u_R i_R) dt`` (regenerated energy counts negative).
    Gross (``absolute=True``): ``E_abs = ∫ (|u_L i_L| + |u_R i_R|) dt`` (no credit for
    regeneration: the effort the drivers handle).

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    u_left, u_right : ndarray
        Motor terminal voltages, V.
    i_left, i_right : ndarray
        Motor currents, A.
    absolute : bool
        Gross instead of net energy.

    Returns
    -------
    float
        Energy, J (NaN for fewer than two samples).
    """
    pl = np.asarray(u_left, dtype=float) * np.asarray(i_left, dtype=float)
    pr = np.asarray(u_right, dtype=float) * np.asarray(i_right, dtype=float)
    p = np.abs(pl) + np.abs(pr) if absolute else pl + pr
    return _trapezoid(p, np.asarray(t, dtype=float))


def max_displacement(x: np.ndarray, x0: float) -> float | None:
    """Maximum displacement from the start position, ``max_k |x_k - x0|``, m.

    Parameters
    ----------
    x : ndarray
        Wheel-centre position, m.
    x0 : float
        Start position (at the event onset), m.

    Returns
    -------
    float or None
        Maximum displacement; None for an empty window.
    """
    return peak_abs(np.asarray(x, dtype=float) - x0)


def final_displacement(x: np.ndarray, x0: float) -> float | None:
    """Distance from the start position at the window's end, ``|x_end - x0|``, m.

    Parameters
    ----------
    x : ndarray
        Wheel-centre position, m.
    x0 : float
        Start position, m.

    Returns
    -------
    float or None
        Final displacement; None for an empty window.
    """
    x = np.asarray(x, dtype=float)
    return None if x.size == 0 else float(abs(x[-1] - x0))


def position_recovery(x: np.ndarray, x0: float,
                      min_displacement: float = MIN_RECOVERY_DISPLACEMENT) -> float | None:
    """Share of the maximum displacement recovered at the window's end.

    ``R = 1 - |x_end - x0| / max_k |x_k - x0|`` (-): 1 back at the start, 0 still at the
    farthest point. Higher is better.

    Parameters
    ----------
    x : ndarray
        Wheel-centre position, m.
    x0 : float
        Start position, m.
    min_displacement : float
        Below this maximum displacement, m, there is nothing to recover and R is None.

    Returns
    -------
    float or None
        Recovery in [0, 1].
    """
    dmax = max_displacement(x, x0)
    if dmax is None:
        return None
    return _recovery(dmax, float(abs(np.asarray(x, dtype=float)[-1] - x0)), min_displacement)


def _recovery(dmax: float, final: float, min_displacement: float) -> float | None:
    """:func:`position_recovery` from the maximum and final displacements (m)."""
    if not dmax >= min_displacement:
        return None
    return 1.0 - final / dmax


def final_speed(t: np.ndarray, v: np.ndarray, span: float = FINAL_SPAN) -> float | None:
    """Mean speed at the end of a window: is the robot still running away?

    ``v_f = mean |v_k|`` over the samples with ``t_k >= t_end - span``, m/s. A robot that
    balances but drives off (a controller at its integral limit) has a large ``v_f`` even
    though it did not fall.

    Parameters
    ----------
    t : ndarray
        Sample times of the window, s.
    v : ndarray
        Forward speed, m/s.
    span : float
        Averaging span, s.

    Returns
    -------
    float or None
        Final speed; None if the window is shorter than ``span``.
    """
    return _final_speed(np.asarray(t, dtype=float), np.abs(np.asarray(v, dtype=float)), span)


def _final_speed(t: np.ndarray, a: np.ndarray, span: float) -> float | None:
    """:func:`final_speed` of the speed's magnitude ``a = |v|`` (m/s)."""
    if t.size < 2 or t[-1] - t[0] < span - 1e-9:
        return None
    sel = t >= t[-1] - span - 1e-9
    return float(a[sel].mean())


def rebound(x: np.ndarray, x0: float, direction: float) -> tuple[float | None, float | None]:
    """Rebound ("spring effect") after a push: how far the robot comes back past its start.

    With the displacement along the push ``d_k = s (x_k - x0)``, ``s = sign(direction)``,
    and ``k*`` the first sample of ``max d`` (the farthest point the push carried it to):
    ``rebound = max(0, max_{k >= k*} (-d_k))``, m: the largest displacement beyond the start
    position, opposite the push, after the peak. ``ratio = rebound / d[k*]``.

    Parameters
    ----------
    x : ndarray
        Wheel-centre position in the push window, m.
    x0 : float
        Position at the push onset, m.
    direction : float
        Push direction (its sign is used: positive forward).

    Returns
    -------
    (float or None, float or None)
        Rebound, m, and rebound ratio, -; None for an empty window, ratio None when the
        robot never moved along the push.
    """
    along = _along_push(x, x0, direction)
    if along is None:
        return None, None
    return _rebound(*along)


def _rebound(d: np.ndarray, k: int) -> tuple[float, float | None]:
    """:func:`rebound` from the displacement along the push and its peak's index."""
    back = max(0.0, float((-d[k:]).max()))
    return back, (back / d[k] if d[k] > 0.0 else None)


def _along_push(x: np.ndarray, x0: float,
                direction: float) -> tuple[np.ndarray, int] | None:
    """``(d, k*)``: the displacement along the push and its first maximum's index; None
    for an empty or non-finite window (shared by :func:`rebound` and
    :func:`rebound_travel`)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0 or not np.isfinite(x).all():
        return None
    d = math.copysign(1.0, direction) * (x - x0)
    return d, int(np.argmax(d))


def rebound_travel(x: np.ndarray, x0: float, direction: float) -> float | None:
    """Travel back after a push, from the furthest point the push carried the robot to.

    With ``d`` and ``k*`` as in :func:`rebound` (same parameters):
    ``travel = max(0, d[k*] - min_{k >= k*} d_k)``, m. It counts the swing back from the
    furthest point whether or not it passes the start (:func:`rebound` counts only what
    passes it); a robot that returns to its start has ``travel = d[k*]``. None for an
    empty window.
    """
    along = _along_push(x, x0, direction)
    if along is None:
        return None
    return _travel(*along)


def _travel(d: np.ndarray, k: int) -> float:
    """:func:`rebound_travel` from the displacement along the push and its peak's index."""
    return max(0.0, float(d[k] - d[k:].min()))


def fall_time(t: np.ndarray, fallen: np.ndarray | None, fell: bool | None = None) -> float | None:
    """Time of the fall on the run clock, s.

    The first sample with ``fallen`` true; if the run is known to have fallen (``fell``) but
    no sample is flagged (the timeseries stops at the fall), the last sample's time.

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    fallen : ndarray of bool or None
        The plant's ``fallen`` flag per sample, if logged.
    fell : bool or None
        The run's own verdict (``run.json["fell"]``), if known.

    Returns
    -------
    float or None
        Fall time; None if the robot did not fall.
    """
    t = np.asarray(t, dtype=float)
    if fallen is not None:
        idx = np.flatnonzero(np.asarray(fallen, dtype=bool))
        if idx.size:
            return float(t[idx[0]])
    if fell and t.size:
        return float(t[-1])
    return None


def yaw_drift(yaw: np.ndarray, yaw_rate_target: np.ndarray | None = None) -> float | None:
    """Heading drift while no yaw command is given, rad.

    ``|yaw_m - yaw_0|`` where ``m`` is the last sample before the first non-zero
    ``yaw_rate_target`` (the whole run if there is none).

    Parameters
    ----------
    yaw : ndarray
        True yaw, rad (continuous, not wrapped).
    yaw_rate_target : ndarray or None
        Remote yaw-rate command, rad/s.

    Returns
    -------
    float or None
        Drift; None with fewer than two command-free samples.
    """
    yaw = np.asarray(yaw, dtype=float)
    n = yaw.size
    if yaw_rate_target is not None:
        cmd = np.flatnonzero(np.asarray(yaw_rate_target, dtype=float) != 0.0)
        if cmd.size:
            n = int(cmd[0])
    if n < 2:
        return None
    return float(abs(yaw[n - 1] - yaw[0]))


# --------------------------------------------------------------------------------------
# Events and windows
# --------------------------------------------------------------------------------------

def disturbance_events(events: Sequence[Mapping[str, Any]]) -> list[tuple[str, Mapping]]:
    """The events that open a metric window, each with its name prefix.

    Releases, pushes and payloads, in time order, named ``<kind><n>`` (1-based per kind).
    A payload placed at or before the release (loaded while the robot rests on its
    support) is part of the initial condition, not a disturbance, and opens no window.

    Parameters
    ----------
    events : sequence of dict
        The run's events (``run.json["events"]``), each with ``kind`` and ``t``.

    Returns
    -------
    list of (str, dict)
        ``(prefix, event)`` pairs.
    """
    evs = _checked_events(events)
    releases = [float(e["t"]) for e in evs if e["kind"] == "release"]
    t_release = releases[0] if releases else -math.inf
    count: dict[str, int] = {}
    out = []
    for ev in evs:
        kind = ev["kind"]
        if kind not in DISTURBANCE_KINDS:
            continue
        if kind == "payload" and float(ev["t"]) <= t_release:
            continue
        count[kind] = count.get(kind, 0) + 1
        out.append((f"{kind}{count[kind]}", ev))
    return out


def primary_event(events: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The event whose window gives the unprefixed metrics.

    The first push if there is one (experiments 2 and 5), else the last payload after the
    release (experiment 3: the second weight), else the release (experiments 1 and 4),
    else None (the window is the whole run).

    Parameters
    ----------
    events : sequence of dict
        The run's events.

    Returns
    -------
    dict or None
        The primary event.
    """
    dist = [ev for _, ev in disturbance_events(events)]
    for pick in (
        [e for e in dist if e["kind"] == "push"][:1],
        [e for e in dist if e["kind"] == "payload"][-1:],
        [e for e in dist if e["kind"] == "release"][:1],
    ):
        if pick:
            return pick[0]
    return None


def _checked_events(events: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    out = []
    for i, ev in enumerate(events or ()):
        if not isinstance(ev, Mapping) or "kind" not in ev or "t" not in ev:
            raise ConfigError(f"event {i} must be a mapping with 'kind' and 't', got {ev!r}")
        try:
            float(ev["t"])
        except (TypeError, ValueError):
            raise ConfigError(f"event {i} ('{ev['kind']}'): 't' must be a number, "
                              f"got {ev['t']!r}") from None
        out.append(ev)
    return sorted(out, key=lambda e: float(e["t"]))


def _window_end(events: Sequence[Mapping[str, Any]], t_e: float) -> float:
    """Onset of the first event after ``t_e`` (any kind), or +inf."""
    later = [float(e["t"]) for e in events if float(e["t"]) > t_e]
    return min(later) if later else math.inf


# --------------------------------------------------------------------------------------
# The run's metrics
# --------------------------------------------------------------------------------------

class _Columns:
    """A timeseries' columns as read-only float arrays, each converted once per
    :func:`compute_metrics` call: from a DataFrame (a run's ~30 column lookups through
    pandas took about as long as the metrics themselves: ~10 ms of a 10 s run), or from a
    mapping of 1-D arrays (a run's record, as
    :func:`scorpio.pipeline.sim.runner.finish_run` hands it: no DataFrame is built for
    the metrics). The arrays are read-only, so a metric that would change its input in
    place fails instead of changing the next metric's input."""

    def __init__(self, ts: pd.DataFrame | Mapping[str, Any]) -> None:
        self.ts = ts
        self.frame = isinstance(ts, pd.DataFrame)
        self.names = set(ts.columns) if isinstance(ts, pd.DataFrame) else set(ts)
        self.cache: dict[str, np.ndarray] = {}

    def get(self, name: str) -> np.ndarray | None:
        if name not in self.names:
            return None
        a = self.cache.get(name)
        if a is None:
            if self.frame:
                a = np.array(self.ts[name].to_numpy(dtype=float))
            else:
                a = np.asarray(self.ts[name])
                # a read-only float64 column (finish_run's) is used as it is; any other
                # is copied, so that the caller's arrays are never frozen
                if not (a.dtype == np.float64 and a.ndim == 1 and not a.flags.writeable):
                    a = np.array(a, dtype=float)
            a.flags.writeable = False
            self.cache[name] = a
        return a

    def fallen(self) -> np.ndarray | None:
        """The ``fallen`` column as booleans (a missing value is False), or None."""
        if "fallen" not in self.names:
            return None
        f = self.ts["fallen"]
        if not self.frame and np.asarray(f).dtype == np.bool_:
            return np.asarray(f)
        return pd.Series(f).astype("boolean").fillna(False).to_numpy(dtype=bool)


def _col(ts: pd.DataFrame | _Columns, name: str) -> np.ndarray | None:
    if isinstance(ts, _Columns):
        return ts.get(name)
    if name not in ts.columns:
        return None
    return ts[name].to_numpy(dtype=float)


def _clean(v: Any) -> Value:
    """Python scalar, finite or None (JSON-serialisable, no NaN)."""
    if v is None:
        return None
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    v = float(v)
    return v if math.isfinite(v) else None


def _push_direction(ev: Mapping[str, Any], t: np.ndarray, f_push: np.ndarray | None) -> float:
    """Sign of the push: from the logged force over the push if present, else its peak."""
    t_e = float(ev["t"])
    if f_push is not None:
        dur = float(ev.get("duration") or 0.0)
        sel = (t >= t_e - 1e-9) & (t <= t_e + max(dur, 0.0) + 1e-9)
        force = f_push[sel]
        # np.nansum sums a copy with the NaNs made 0: without NaNs, the samples' own sum
        total = float(np.nansum(force) if np.isnan(force).any() else force.sum())
        if total != 0.0:
            return total
    peak = ev.get("peak")
    try:
        return float(peak) if peak not in (None, 0) else 1.0
    except (TypeError, ValueError):
        return 1.0


class _Run:
    """A run's quantities that every window slices, over its samples before the fall
    (``[0, n)``), each formed once: the pitch error ``e``, and as the rows of one array
    ``y`` the magnitudes ``|e|``, ``|ω|``, ``|i_L|``, ``|i_R|``, the squares ``e²``,
    ``i_L²``, ``i_R²`` and the motors' power, net and gross, with their trapezoids
    (:func:`_trapezoids`). A window's peaks are then one reduction over a slice of
    ``y``, its integrals one over a slice of the trapezoids: the same bits as each
    metric function on the window's own samples (an element depends on its own sample
    or two adjacent ones; a maximum is exact; a row of a 2-D sum is summed as the 1-D
    row is, ``tests/test_metrics_fast.py``), without forming them again for every
    metric and window (a run's metrics were ~700 numpy calls, most of them on copies of
    the same samples)."""

    def __init__(self, cols: _Columns, t: np.ndarray, n: int, current_limit: float) -> None:
        def col(name: str) -> np.ndarray | None:
            a = cols.get(name)
            return None if a is None else a[:n]

        self.cols, self.t_all, self.t = cols, t, t[:n]
        self.dt = np.diff(self.t)
        rows: dict[str, np.ndarray] = {}
        theta, self.theta_eq = col("theta"), col("theta_eq")
        self.e: np.ndarray | None = None
        if theta is not None and self.theta_eq is not None:
            self.e = pitch_error(theta, self.theta_eq)
            rows["ae"], rows["e2"] = np.abs(self.e), self.e * self.e
        omega = col("omega")
        if omega is not None:
            rows["a_omega"] = np.abs(omega)
        il, ir = col("i_left"), col("i_right")
        self.currents = il is not None and ir is not None
        if il is not None and ir is not None:
            rows["a_il"], rows["a_ir"] = np.abs(il), np.abs(ir)
            rows["il2"], rows["ir2"] = il * il, ir * ir
            ul, ur = col("u_left"), col("u_right")
            if ul is not None and ur is not None:
                # electrical_energy's powers, net and gross
                pl, pr = ul * il, ur * ir
                rows["p"], rows["p_abs"] = pl + pr, np.abs(pl) + np.abs(pr)
            self.at_limit = _at_limit(rows["a_il"], rows["a_ir"], current_limit,
                                      LIMIT_TOLERANCE)
        #: each quantity's row of y and of the trapezoids
        self.row = {name: i for i, name in enumerate(rows)}
        self.y = np.array(list(rows.values())) if rows else np.empty((0, n))
        self.trapezoids = _trapezoids(self.y, self.dt)
        self.x = col("x")
        v = col("v")
        self.a_v = None if v is None else np.abs(v)
        self.theta_o = col("ctl_theta_o")

    def ae(self, sl: slice) -> np.ndarray:
        return self.y[self.row["ae"], sl]

    def integrals(self, j0: int, j1: int) -> np.ndarray:
        """Every row's trapezoidal integral over samples ``[j0, j1)`` (at least two)."""
        return self.trapezoids[:, j0:j1 - 1].sum(axis=1)

    def rms_current(self, j0: int, j1: int, integrals: np.ndarray) -> float:
        """:func:`rms_current` over samples ``[j0, j1)``, from their ``integrals``."""
        t0, t1 = self.t[j0], self.t[j1 - 1]
        if j1 - j0 < 2 or t1 <= t0:
            return float("nan")
        return _rms(float(integrals[self.row["il2"]]), float(integrals[self.row["ir2"]]),
                    t1 - t0)


def _window_metrics(r: _Run, i0: int, i1: int, t_e: float, t_end: float,
                    t_fall: float | None, ev: Mapping[str, Any] | None) -> dict[str, Value]:
    """Every event-window metric on rows ``[i0, i1)``: event onset ``t_e``, window end
    ``t_end`` (the next event's onset or +inf), rows already cut after a fall. Each is
    the metric function of this module on the window's samples, reduced from the run's
    shared quantities (:class:`_Run`)."""
    m: dict[str, Value] = dict.fromkeys(EVENT_METRICS)
    m["event_t"] = t_e
    fell_here = t_fall is not None and t_e - 1e-9 <= t_fall < t_end - 1e-9
    if fell_here and t_fall is not None:  # (fell_here implies it: said for mypy)
        m["time_to_fall"] = t_fall - t_e
    if i1 - i0 < 1:
        return m
    sl = slice(i0, i1)
    trap = slice(i0, i1 - 1)  # the window's trapezoids
    tw = r.t[sl]
    complete = not fell_here and i1 - i0 >= 2
    row = r.row
    peak = r.y[:, sl].max(axis=1)  # peak_abs of every magnitude
    integral = r.integrals(i0, i1) if complete else None

    if r.e is not None:
        e, ae = r.e[sl], r.ae(sl)
        m["peak_pitch_error"] = float(peak[row["ae"]])
        m["pitch_overshoot"], m["pitch_overshoot_ratio"] = _overshoot(e, ae)
        m["pitch_crossings"] = _crossings(e, ae, CROSSING_HYSTERESIS)
        if integral is not None:
            m["iae_pitch"] = float(integral[row["ae"]])
            m["ise_pitch"] = float(integral[row["e2"]])
            m["itae_pitch"] = float(_trapezoids((tw - t_e) * ae, r.dt[trap]).sum())
            m["settling_time"] = _settling(tw, ae, t_e, SETTLE_BAND, SETTLE_HOLD)
    if "a_omega" in row:
        m["peak_pitch_rate"] = float(peak[row["a_omega"]])

    if r.currents:
        m["peak_current"] = float(max(peak[row["a_il"]], peak[row["a_ir"]]))
        m["time_at_limit"] = (_time_at_limit(r.at_limit[sl], r.dt[trap])
                              if i1 - i0 >= 2 else 0.0)
        # the first INITIAL_SPAN s, if the window (and the run, unfallen) covers it
        k = int(np.searchsorted(tw, t_e + INITIAL_SPAN + 1e-9, side="right"))
        if k >= 2 and tw[k - 1] >= t_e + INITIAL_SPAN - 1e-6 and (
                t_fall is None or t_fall > t_e + INITIAL_SPAN):
            first = r.integrals(i0, i0 + k)
            m["initial_rms_current"] = r.rms_current(i0, i0 + k, first)
            m["initial_charge"] = max(float(first[row["a_il"]]), float(first[row["a_ir"]]))
        if integral is not None:
            m["rms_current"] = r.rms_current(i0, i1, integral)
            if "p" in row:
                m["energy"] = float(integral[row["p"]])
                m["energy_abs"] = float(integral[row["p_abs"]])

    if r.x is not None:
        xw, x0 = r.x[sl], float(r.x[i0])
        dx = xw - x0
        dmax = float(np.abs(dx).max())  # max_displacement
        m["max_displacement"] = dmax
        if complete:
            final = float(abs(xw[-1] - x0))  # final_displacement
            m["final_displacement"] = final
            m["position_recovery"] = _recovery(dmax, final, MIN_RECOVERY_DISPLACEMENT)
        if complete and r.a_v is not None:
            av = r.a_v[sl]
            m["final_speed"] = _final_speed(tw, av, FINAL_SPAN)
            m["speed_trend"] = _speed_trend(tw, av)
        if ev is not None and ev.get("kind") == "push":
            direction = _push_direction(ev, r.t_all, r.cols.get("F_push"))
            if np.isfinite(xw).all():  # _along_push
                d = math.copysign(1.0, direction) * dx
                k = int(np.argmax(d))
                m["rebound"], m["rebound_ratio"] = _rebound(d, k)
                m["rebound_travel"] = _travel(d, k)

    if r.theta_o is not None and r.theta_eq is not None and complete:
        d = r.theta_o[sl] - r.theta_eq[sl]
        m["zero_offset_error"] = abs(float(d[-1]))
        m["zero_offset_convergence_time"] = _settling(tw, np.abs(d), t_e, ZERO_OFFSET_BAND,
                                                      SETTLE_HOLD)
    return {k: _clean(v) for k, v in m.items()}


def compute_metrics(ts: pd.DataFrame | Mapping[str, Any],
                    events: Sequence[Mapping[str, Any]],
                    fell: bool | None = None,
                    current_limit: float | None = None) -> dict[str, Value]:
    """All metrics of one run, as a flat JSON-serialisable dict.

    Keys (``docs/metrics.md`` defines each, :data:`METRICS` in code):

    * the event-window metrics of the *primary* event (:func:`primary_event`), unprefixed;
    * the same for every disturbance event, prefixed ``<kind><n>_`` (``release1_``,
      ``push1_``, ``payload1_``, ``payload2_``; see :func:`disturbance_events`);
    * the whole-run metrics (``fell``, ``t_fall``, ``duration``, ``yaw_drift``, ``run_*``).

    Parameters
    ----------
    ts : pandas.DataFrame or mapping of str to 1-D array
        The run timeseries (columns of ``docs/interfaces.md``; only ``t`` is required, a
        metric whose columns are absent is None): a DataFrame, or its columns as numpy
        arrays (what a run's record holds; the same metrics, to the bit).
    events : sequence of dict
        The run's events (``run.json["events"]``).
    fell : bool or None
        The run's verdict if known (``run.json["fell"]``); the robot fell if this is true
        or any ``fallen`` sample is.
    current_limit : float, optional
        The drivers' current limit ``I_max``, A, for ``time_at_limit`` (default
        :data:`CURRENT_LIMIT`, the plant's default).

    Returns
    -------
    dict
        ``{name: float | int | bool | None}``; None where a metric is undefined.

    Raises
    ------
    scorpio.errors.ConfigError
        If the timeseries has no ``t`` column or an event lacks ``kind`` / ``t``.
    """
    cols = _Columns(ts)  # every metric below reads its columns through it
    t = cols.get("t")
    if t is None:
        raise ConfigError("timeseries has no 't' column")
    evs = _checked_events(events)
    t_fall = fall_time(t, cols.fallen(), fell)
    # Samples after the first fallen one show a body lying on its chassis: not a response.
    n = len(t) if t_fall is None else int(np.searchsorted(t, t_fall, side="right"))
    run = _Run(cols, t, n, CURRENT_LIMIT if current_limit is None else current_limit)

    def window(ev: Mapping[str, Any] | None) -> dict[str, Value]:
        t_e = float(ev["t"]) if ev is not None else (float(t[0]) if len(t) else 0.0)
        i0 = int(np.searchsorted(t, t_e - 1e-9, side="left"))
        t_end = _window_end(evs, t_e) if ev is not None else math.inf
        i1 = min(int(np.searchsorted(t, t_end - 1e-9, side="left")), n)
        return _window_metrics(run, i0, max(i0, i1), t_e, t_end, t_fall, ev)

    events_windows = [(prefix, ev, window(ev)) for prefix, ev in disturbance_events(evs)]
    primary = primary_event(evs)
    # the primary event is one of the disturbance events (the same object): its window
    # once, not twice
    out = next((dict(w) for _, ev, w in events_windows if ev is primary), None)
    if out is None:
        out = window(primary)
    for prefix, _, w in events_windows:
        out.update({f"{prefix}_{k}": v for k, v in w.items()})

    runm: dict[str, Any] = dict.fromkeys(RUN_METRICS)
    runm["fell"] = t_fall is not None
    runm["t_fall"] = t_fall
    runm["duration"] = float(t[-1] - t[0]) if len(t) else None
    yaw = _col(cols, "yaw")
    if yaw is not None:
        ytt = _col(cols, "yaw_rate_target")
        runm["yaw_drift"] = yaw_drift(yaw[:n], None if ytt is None else ytt[:n])
    if run.currents:
        row = run.row
        runm["run_peak_current"] = (_peak_current(run.y[row["a_il"]], run.y[row["a_ir"]])
                                    if n else None)
        if "p_abs" in row and t_fall is None:
            # electrical_energy(absolute=True) over the whole run
            runm["run_energy_abs"] = (float(run.trapezoids[row["p_abs"]].sum()) if n >= 2
                                      else float("nan"))
    x = run.x
    if x is not None and n:
        runm["run_max_displacement"] = max_displacement(x, float(x[0]))
        if t_fall is None:
            runm["run_final_displacement"] = final_displacement(x, float(x[0]))
    out.update({k: _clean(v) for k, v in runm.items()})
    return out
