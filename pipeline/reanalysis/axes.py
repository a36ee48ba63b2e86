"""The axis and sign check of a log (issue 25, item 3): is ``gyro_y`` the pitch rate, with
the pipeline's sign and in rad/s?

Over the log's balancing stretch the integrated gyro pitch rate is compared with the
accelerometer's pitch (``atan2(-a_x, a_z)``, or the logged ``acc_pitch``): for a gyro
mapped right, ``∫ ω dt`` and the accelerometer's angle change together,

    θ_acc(t) ≈ θ_0 + ∫ gyro_y dt − b·t          (b: the gyro's bias)

so after the same band-pass filter on both (which removes θ_0 and the bias's drift, and
the accelerometer's noise and the linear accelerations' fast part) the two signals are
equal. Their correlation ``r`` and the ratio ``s = std(∫ω) / std(θ_acc)`` of the
filtered signals say what is wrong:

- ``r`` strongly negative: the gyro's sign is the other way round (``sign = -1``);
- ``s`` near 57.3 or 1/57.3: a degree/radian mix-up (``unit = "deg/s"`` on a gyro logged
  in deg/s and mapped as rad/s, or the accelerometer's angle in degrees read as radians);
- ``gyro_y`` uncorrelated while ``gyro_x`` or ``gyro_z`` follows the accelerometer's
  pitch: the wrong axis is mapped.

Where the log has both wheel encoders, the accelerometer also feels the wheels'
acceleration (``θ_acc ≈ θ − a/g``): it is regressed out before the gyro is judged. The
encoders' own sign is *not* judged: the partial correlation of ``θ_acc`` with the wheels'
acceleration, expected negative, came out anywhere from −1.00 to +0.96 on right maps of
the project's runs (mode_switch with the ANC: +0.73 and +0.96 on seeds 2 and 3), so no
threshold separates a flipped encoder from a right one.

A log with too little motion (a parked vehicle, a robot standing still) or too short a
stretch is not judged: a false alarm is worse than no alarm. Thresholds below, each with
its reason; the project's runs and the real recordings of ``tests/data/real/`` give no
finding (``tests/test_axes.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from scorpio.errors import EXIT_PARTIAL, ScorpioError

#: Band of the comparison, Hz: above the gyro bias's drift, below the accelerometer's
#: noise, the vibrations and most of a push's jolt; a balancing robot's pitch moves in it
#: (its leans and recoveries take 1-10 s). On the project's runs this band gave the
#: clearest agreement of a right map (partial correlation 0.83-0.97 where judged).
BAND_HZ = (0.1, 1.0)
#: The shortest stretch judged, s (a few periods of the band's low edge).
MIN_STRETCH_S = 8.0
#: Fewer grid points than this are not filtered (the zero-phase filter's edges).
MIN_POINTS = 100
#: Too little pitch motion in the band to judge (rad, RMS of the filtered accelerometer
#: pitch): 0.15 deg — ~3x the filtered noise of a cheap accelerometer's angle.
MIN_MOTION_RAD = math.radians(0.15)
#: Correlation beyond which the sign / the axis is called (a right map gives > 0.9 on a
#: balancing robot; noise and the linear accelerations rarely below 0.6).
STRONG = 0.7
#: Correlation under which a channel is "uncorrelated" with the pitch.
WEAK = 0.3
#: rad -> deg.
DEG = 180.0 / math.pi
#: A ratio s within this factor of 57.3 (or 1/57.3) is a unit error; within it of 1, none.
UNIT_BAND = 3.0
#: Pitch rates beyond this (rad/s, 99th percentile of |gyro_y|) are no balancing robot's:
#: the gyro, not the angle, carries the unit error.
MAX_RATE = 6.0
#: Angles beyond this (rad, 99th percentile of |acc_pitch|) are no balancing robot's:
#: the angle, not the gyro, carries the unit error.
MAX_ANGLE = 1.2


@dataclass(frozen=True)
class AxisFinding:
    """A likely error in the signal map, and the fix to write into it.

    Attributes
    ----------
    channel : str
        The canonical channel, e.g. ``"gyro_y"``.
    problem : str
        ``"inverted"``, ``"axis"`` or ``"unit"``.
    fix : str
        What to write into the map's ``[channels.CHANNEL]``, e.g. ``"sign = -1"``.
    evidence : str
        The numbers behind it.
    """

    channel: str
    problem: str
    fix: str
    evidence: str

    def message(self) -> str:
        """One line: ``gyro_y looks inverted: sign = -1 (evidence)``."""
        what = {"inverted": "inverted", "axis": "like the wrong axis",
                "unit": "in the wrong unit"}.get(self.problem, self.problem)
        return f"{self.channel} looks {what}: {self.fix} ({self.evidence})"

    def to_dict(self) -> dict[str, str]:
        """JSON-ready, with the message."""
        return {"channel": self.channel, "problem": self.problem, "fix": self.fix,
                "evidence": self.evidence, "message": self.message()}


class AxisError(ScorpioError):
    """A finding of :func:`check_axes` under ``--strict`` (exit 3: the outputs are written,
    as for a damaged log, but the result is not to be trusted as it stands)."""

    exit_code = EXIT_PARTIAL


def _stretch(frame: pd.DataFrame, need: list[str]) -> np.ndarray:
    """Rows of the longest contiguous balancing stretch where ``need`` are finite."""
    ok = np.ones(len(frame), bool)
    for c in need:
        ok &= np.isfinite(frame[c].to_numpy(dtype=np.float64))
    if "support" in frame:
        ok &= np.nan_to_num(frame["support"].to_numpy(dtype=np.float64), nan=1.0) == 0
    if "fallen" in frame:
        ok &= np.nan_to_num(frame["fallen"].to_numpy(dtype=np.float64)) == 0
    if not ok.any():
        return np.arange(0)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    starts, ends = edges[::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    return np.arange(starts[k], ends[k])


def _band(x: np.ndarray, dt: float) -> np.ndarray:
    """Zero-phase band-pass (:data:`BAND_HZ`, 2nd-order Butterworth both ways, scipy) of
    ``x`` after its linear trend is removed (the gyro bias's ramp in ``∫ω``)."""
    from scipy.signal import butter, detrend, sosfiltfilt

    sos = butter(2, BAND_HZ, btype="bandpass", fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, detrend(x))


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    sa, sb = float(np.std(a)), float(np.std(b))
    if sa == 0.0 or sb == 0.0:
        return 0.0
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))


def _integral(rate: np.ndarray, dt: float) -> np.ndarray:
    return np.cumsum(rate) * dt


def _partial(y: np.ndarray, x: np.ndarray, z: np.ndarray | None) -> tuple[float, float]:
    """Correlation of ``y`` with ``x`` and the least-squares gain of ``x`` in ``y``, both
    with ``z`` (if given) regressed out of them first: what ``x`` explains of ``y``
    beyond ``z``."""
    if z is not None and float(np.dot(z, z)) > 0.0:
        y = y - float(np.dot(z, y)) / float(np.dot(z, z)) * z
        x = x - float(np.dot(z, x)) / float(np.dot(z, z)) * z
    xx = float(np.dot(x, x))
    return _corr(y, x), (float(np.dot(x, y)) / xx if xx > 0.0 else 0.0)


def check_axes(frame: pd.DataFrame, dt: float) -> list[AxisFinding]:
    """Look for a wrong sign, axis or unit of the IMU channels of a log.

    Parameters
    ----------
    frame : DataFrame
        Canonical channels on the grid (``build_grid(...).frame``): ``gyro_y`` and the
        accelerometer's pitch (``acc_x``, ``acc_z`` or ``acc_pitch``) at least; ``gyro_x``,
        ``gyro_z``, ``enc_left``, ``enc_right`` (their acceleration regressed out, not
        judged), ``support``, ``fallen`` where present.
    dt : float
        The grid's period, s.

    Returns
    -------
    list of AxisFinding
        Empty when the map looks right, or when the log cannot tell (too short, too
        little pitch motion, no gyro or accelerometer): see the module docstring.

    Method: the accelerometer's pitch ``θ_a``, the gyro's integral ``θ_g`` and, with
    both encoders, the wheels' mean acceleration ``a_w`` are band-passed alike
    (:data:`BAND_HZ`). A driven robot's accelerometer also feels its acceleration,
    ``θ_a ≈ θ − a/g``, so ``a_w`` is regressed out first: the partial correlation ``r``
    of ``θ_a`` with ``θ_g`` and the gain ``k`` (``θ_a ≈ k θ_g + c a_w``) judge the gyro
    (``k ≈ 1`` when right; 0.5-1.2 on the project's runs).
    """
    from scorpio.pipeline.reanalysis.offline_kalman import accelerometer_pitch, pitch_source

    acc = pitch_source(frame)
    # a grid too coarse for the band (its Nyquist frequency under the band's edges) or
    # too few points to filter: not judged
    if acc is None or "gyro_y" not in frame or not 0 < dt < 0.25 / BAND_HZ[1]:
        return []
    rows = _stretch(frame, [*acc, "gyro_y"])
    if rows.size * dt < MIN_STRETCH_S or rows.size < MIN_POINTS:
        return []
    theta_a = accelerometer_pitch(frame, rows)
    with np.errstate(over="ignore", invalid="ignore"):  # junk beyond float range
        ta = _band(theta_a, dt)
        motion = float(np.std(ta))
    if not motion >= MIN_MOTION_RAD or not np.isfinite(motion):
        return []
    aw = _wheel_acceleration(frame, rows, dt)
    found: list[AxisFinding] = []
    gy = frame["gyro_y"].to_numpy(dtype=np.float64)[rows]
    with np.errstate(over="ignore", invalid="ignore"):  # junk beyond float range
        ig = _integral(gy, dt)
    if not np.isfinite(ig).all():
        return []
    tg = _band(ig, dt)
    r, k = _partial(ta, tg, aw)
    given = " given the wheels' acceleration" if aw is not None else ""
    ev = (f"corr of integrated rate with accelerometer pitch {r:+.2f}{given}, gain "
          f"{k:#.3g}")
    if r <= -STRONG:
        found.append(AxisFinding("gyro_y", "inverted", "sign = -1", ev))
    if abs(r) >= STRONG:
        u = _unit(1.0 / abs(k) if k else math.inf, gy, theta_a, acc, ev)
        if u is not None:
            found.append(u)
    elif abs(r) < WEAK:
        # another gyro axis that follows the pitch: the map took the wrong one
        best = None
        for other in ("gyro_x", "gyro_z"):
            if other not in frame:
                continue
            w = frame[other].to_numpy(dtype=np.float64)[rows]
            if not np.isfinite(w).all():
                continue
            ro, _ = _partial(ta, _band(_integral(w, dt), dt), aw)
            if abs(ro) >= STRONG and (best is None or abs(ro) > abs(best[1])):
                best = (other, ro)
        if best is not None:
            other, ro = best
            found.append(AxisFinding(
                "gyro_y", "axis",
                f"map gyro_y to the signal now mapped as {other}"
                + (" with sign = -1" if ro < 0 else ""),
                f"corr with accelerometer pitch: gyro_y {r:+.2f}, {other} {ro:+.2f}{given}"))
    return found


def _unit(s: float, gy: np.ndarray, theta_a: np.ndarray, acc: tuple[str, ...],
          ev: str) -> AxisFinding | None:
    """A degree/radian mix-up from the ratio ``s`` of the filtered integrated rate to the
    filtered angle, or None. Which channel: the one whose values no balancing robot has
    (:data:`MAX_RATE`, :data:`MAX_ANGLE`); the gyro when neither tells."""
    if not (DEG / UNIT_BAND <= s <= DEG * UNIT_BAND
            or 1 / (DEG * UNIT_BAND) <= s <= UNIT_BAND / DEG):
        return None
    big = s > 1  # the integrated rate is ~57x the angle's change
    rate99 = float(np.percentile(np.abs(gy), 99))
    angle99 = float(np.percentile(np.abs(theta_a), 99))
    angle = acc == ("acc_pitch",)
    if big:
        # gyro logged in deg/s and read as rad/s, or the angle in rad read as deg
        if angle and rate99 <= MAX_RATE:
            return AxisFinding("acc_pitch", "unit", 'unit = "rad" (logged in radians, '
                               "read as degrees)", ev)
        return AxisFinding("gyro_y", "unit", 'unit = "deg/s" (logged in deg/s, read as '
                           "rad/s)", ev)
    # gyro logged in rad/s and read as deg/s, or the angle in degrees read as radians
    if angle and angle99 > MAX_ANGLE:
        return AxisFinding("acc_pitch", "unit", 'unit = "deg" (logged in degrees, read as '
                           "radians; for an expr, its result's unit)", ev)
    return AxisFinding("gyro_y", "unit", 'unit = "rad/s" (logged in rad/s, read as deg/s)',
                       ev)


def _wheel_acceleration(frame: pd.DataFrame, rows: np.ndarray, dt: float
                        ) -> np.ndarray | None:
    """The band-passed mean acceleration of both wheels (counts/s², the differences'
    quantisation tamed by the band's low-pass), or None without both encoders or with
    wheels that do not move."""
    if not {"enc_left", "enc_right"} <= set(frame):
        return None
    el = frame["enc_left"].to_numpy(dtype=np.float64)[rows]
    er = frame["enc_right"].to_numpy(dtype=np.float64)[rows]
    if not (np.isfinite(el).all() and np.isfinite(er).all()):
        return None
    pos = 0.5 * (el + er)
    if float(np.std(np.diff(pos))) == 0.0:
        return None
    return _band(np.gradient(np.gradient(pos, dt), dt), dt)
