"""A recorded log as an identification experiment: the channels the plant's equations need,
on the 5 ms grid, and the inputs as the plant saw them.

The log is read like every log of the pipeline (:func:`~scorpio.pipeline.reanalysis.resolve_source`,
:func:`~scorpio.pipeline.reanalysis.build_grid`): a run directory, Parquet, MCAP, a CAN log
with its DBC and signal map, or a CSV table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scorpio.errors import ConfigError, LogFormatError

#: Channels the fit cannot do without (besides a motor current pair).
REQUIRED = ("acc_x", "acc_z", "gyro_y", "enc_left", "enc_right")
#: Current pairs, in order of preference: the set-points (with the driver's known
#: first-order response, exactly what the plant integrates), else the measured currents.
CURRENTS = (("i_ref_left", "i_ref_right"), ("i_left", "i_right"))
#: The motor torques of ``--input torque`` (N·m, each wheel's motor as the drive reports
#: it: ``K_m i``).
TORQUES = ("tau_left", "tau_right")
#: What drives the plant (``scorpio identify --input``): the motor currents, the motor
#: torques, or the wheels' commanded speed or acceleration relative to the body
#: (:mod:`.axle`, the canonical channels ``wheel_velocity_cmd``, rad/s, and
#: ``wheel_acceleration_cmd``, rad/s²).
INPUTS = ("current", "torque", "wheel_velocity", "wheel_acceleration")
#: The command channel of each wheel input (canonical channels, docs/interfaces.md).
COMMANDS = {"wheel_velocity": "wheel_velocity_cmd", "wheel_acceleration": "wheel_acceleration_cmd"}
#: Channels a wheel-command fit needs besides its command (the accelerometer as
#: ``acc_x``, ``acc_z`` or as its angle ``acc_pitch``).
WHEEL_REQUIRED = ("gyro_y", "enc_left", "enc_right")


@dataclass
class Experiment:
    """The log's samples the identification uses (SI units, one row per 5 ms tick).

    Attributes
    ----------
    t : ndarray
        Time, s.
    acc_x, acc_z, gyro, enc : ndarray
        IMU specific force (m/s²), pitch gyro (rad/s), mean encoder angle of the wheels
        relative to the body ``(φ_L + φ_R)/2`` (rad, centre of the count).
    i_sample : ndarray
        Total motor current ``i_L + i_R`` at each sample time, A (what the IMU's
        acceleration at that instant is driven by); ``--input torque``: the total motor
        torque, N·m; a wheel command: the command (rad/s or rad/s²).
    i_step : ndarray
        Total current averaged over the step ``[t_k, t_k+1)``, A (what moves the plant);
        the torque's, N·m; a wheel command as held over the step.
    F_step, F_sample : ndarray
        Push force during the step and at the sample (zero when the log has none), N.
    usable : ndarray of bool
        Balancing, not fallen, every needed channel finite.
    theta_kf, omega_kf, bias_kf : ndarray
        The offline attitude Kalman filter's pitch (as the IMU sees it), rate and gyro
        bias (:func:`~scorpio.pipeline.reanalysis.replay_kalman`).
    truth : dict
        Truth channels of a simulated log (``theta``, ``x``), for the report only.
    meta : dict
        The run's metadata (``run.json``), or empty.
    partial : str or None
        Where a damaged log broke (what was read before is used).
    notes : list of str
    input : str
        What drives the plant (:data:`INPUTS`).
    dt, period_from : float, str
        The grid's period, s, and where it came from (the log's own rate, its median
        sample interval, or ``--dt``: :func:`~scorpio.pipeline.reanalysis.log_period`).
    axis_findings : list of AxisFinding
        The axis and sign check of the log
        (:func:`~scorpio.pipeline.reanalysis.axes.check_axes`): empty when it looks right.
    acc_pitch : ndarray or None
        The accelerometer's pitch as the log carries it (rad), where it has no
        ``acc_x``, ``acc_z`` (then NaN).
    """

    path: Path
    t: np.ndarray
    acc_x: np.ndarray
    acc_z: np.ndarray
    gyro: np.ndarray
    enc: np.ndarray
    i_sample: np.ndarray
    i_step: np.ndarray
    F_step: np.ndarray
    F_sample: np.ndarray
    usable: np.ndarray
    theta_kf: np.ndarray
    omega_kf: np.ndarray
    bias_kf: np.ndarray
    dt: float
    truth: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    partial: str | None = None
    notes: list[str] = field(default_factory=list)
    input: str = "current"
    acc_pitch: np.ndarray | None = None
    period_from: str = "the controller's 5 ms"
    axis_findings: list = field(default_factory=list)


def driver_currents(i_ref: np.ndarray, dt: float, tau_i: float, i_max: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The current of a first-order driver loop ``di/dt = (i_cmd − i)/τ_i`` (docs/model.md §2)
    held set-point by set-point: the current at each sample and its mean over the step.

    The set-point is clamped to ``±I_max``; the voltage limit is not modelled (it binds
    only above ≈ 25 rad/s of wheel speed). Exact for a piecewise-constant set-point:
    ``i_{k+1} = c + (i_k − c) e^{−h/τ}``, mean ``c − (c − i_k) τ/h (1 − e^{−h/τ})``.
    """
    c = np.clip(np.nan_to_num(np.asarray(i_ref, float)), -i_max, i_max)
    e = math.exp(-dt / tau_i)
    w = tau_i / dt * (1.0 - e)
    # a first-order recursion: scipy's IIR filter, i_{k+1} = e i_k + (1 - e) c_k
    from scipy.signal import lfilter

    nxt = lfilter([1.0 - e], [1.0, -e], c)
    cur = np.concatenate([[0.0], nxt[:-1]])
    return cur, c - (c - cur) * w


#: Channels read from a log (the reanalysis's grid keeps only its own, without currents).
WANTED = frozenset(REQUIRED + CURRENTS[0] + CURRENTS[1] + TORQUES + (
    "F_push", "support", "fallen", "theta", "omega", "x", "v", "acc_pitch",
    "wheel_velocity_cmd", "wheel_acceleration_cmd"))


#: The range of a log's sample interval the fit can use, s: the 5 ms grid needs a
#: sample at least every 0.1 s (10 Hz), and no logger samples an IMU faster than every
#: 10 µs (100 kHz). Outside it the time column's unit is wrong (a column in ms read as
#: s makes a 60 s log 17 hours long, and its grid 12 million ticks).
SAMPLE_INTERVAL_S = (1e-5, 0.1)


def _csv_interval(src) -> tuple[float, str, str]:
    """A CSV table's median sample interval over its first rows (s, as read), its time
    column and the unit it was read in (``"s"``, ``"ms"``...): read before the grid is
    built, whose size a wrong unit multiplies."""
    from scorpio.pipeline.logs.readers import open_log
    from scorpio.pipeline.logs.readers.csv_table import TIME_UNITS
    from scorpio.pipeline.logs.signal_map import load_signal_map, open_mapped

    # through the map's reader, so that a table under any suffix (.dat, .txt) opens
    reader_cm = (open_mapped(src.path, load_signal_map(src.signal_map), 1000)
                 if src.signal_map is not None else open_log(src.path, chunk_frames=1000))
    with reader_cm as reader:
        chunk = next(iter(reader), None)
        col, factor = reader.time_column, reader.time_factor
    ts = np.unique(chunk.timestamp_ns) if chunk is not None else np.zeros(0)
    dt = float(np.median(np.diff(ts))) * 1e-9 if len(ts) > 1 else math.nan
    return dt, col, next((u for u, f in TIME_UNITS.items() if f == factor), "s")


def check_sample_interval(src, align: dict | None = None) -> None:
    """Refuse a log sampled at an absurd interval for the declared unit of its time
    (:data:`SAMPLE_INTERVAL_S`). A CSV table (``align`` None): its time column over its
    first rows, the error naming the column and the unit that makes the interval
    plausible; any other log: its needed channels' interval from the alignment report.

    Raises
    ------
    ConfigError
        ``LOG: time column 't (s)' read in s: a sample every 5 s ...; is it in ms? ...``.
    """
    from scorpio.pipeline.logs.readers.csv_table import TIME_UNITS

    lo, hi = SAMPLE_INTERVAL_S
    if align is None:
        dt, col, unit = _csv_interval(src)
        if not math.isfinite(dt) or lo <= dt <= hi:
            return
        # the unit that puts the interval nearest the grid's 5 ms
        read_as = TIME_UNITS[unit] or 1
        fits = {u: dt * f / read_as for u, f in TIME_UNITS.items() if f}
        best = min(fits, key=lambda u: abs(math.log(fits[u] / 0.005)))
        raise ConfigError(f"{src.path}: time column {col!r} read in {unit}: a sample every "
                          f"{dt:.3g} s, outside the {lo:g} to {hi:g} s of an IMU log; is it "
                          f"in {best}? (a header 't ({best})', or time_unit = \"{best}\" in "
                          "the signal map)")
    periods = [c["nominal_period_ns"] * 1e-9 for name, c in align.get("channels", {}).items()
               if name in REQUIRED and c.get("nominal_period_ns")]
    if periods and not lo <= max(periods) <= hi:
        raise ConfigError(f"{src.path}: a sample every {max(periods):.3g} s in the log's "
                          f"timestamps, outside the {lo:g} to {hi:g} s of an IMU log")


def load_experiment(log: str | Path, dbc: str | Path | None = None,
                    signal_map: str | Path | None = None,
                    plant: dict | None = None, input: str = "current",
                    dt: float | None = None) -> Experiment:
    """Read ``log`` into an :class:`Experiment` driven by ``input`` (:data:`INPUTS`), on a
    grid at the log's own rate (its IMU's median sample interval) or ``dt`` (s, ``--dt``).

    Raises
    ------
    ConfigError
        A needed channel missing (named), or no usable stretch.
    LogFormatError
        Not a readable log.
    """
    from scorpio.pipeline.reanalysis import build_grid, log_period, resolve_source
    from scorpio.pipeline.reanalysis.axes import check_axes
    from scorpio.pipeline.reanalysis.source import check_period

    if input not in INPUTS:  # before the log is read: a typo costs nothing
        raise ConfigError(f"--input {input}: expected one of {', '.join(INPUTS)}")
    period_ns = None if dt is None else check_period(dt, None, "the log")
    src = resolve_source(log, dbc, signal_map)
    if src.kind == "csv":
        check_sample_interval(src)  # before the grid, which a wrong unit blows up
    grid = (build_grid(src, period_ns=period_ns) if src.kind == "parquet"
            else build_grid(src, channels=WANTED, period_ns=period_ns))
    f = grid.frame
    if len(f) == 0:
        raise LogFormatError(f"{src.path}: no samples")
    if src.kind not in ("csv", "parquet"):
        check_sample_interval(src, grid.align or {})
    step, period_from = log_period(grid)
    try:
        findings = check_axes(f, step)
    except (KeyError, ValueError):  # no gyro or accelerometer: the missing one is named below
        findings = []
    wheel = input in ("wheel_velocity", "wheel_acceleration")
    if wheel:
        exp = _wheel_experiment(src, grid, input, plant or {}, step)
        exp.period_from, exp.axis_findings = period_from, findings
        return exp
    for need in REQUIRED:
        if need not in f:
            raise ConfigError(f"{src.path}: the log has no channel {need!r}, which the "
                              "identification needs (map it with --signal-map)")
    if input == "torque":
        pair = TORQUES if set(TORQUES) <= set(f) else None
        if pair is None:
            raise ConfigError(f"{src.path}: the log has no motor torques (channels "
                              "'tau_left'/'tau_right'), which --input torque needs")
    else:
        pair = next((p for p in CURRENTS if set(p) <= set(f)), None)
    if pair is None:
        raise ConfigError(f"{src.path}: the log has no motor currents (channels "
                          "'i_ref_left'/'i_ref_right' or 'i_left'/'i_right'), which the "
                          "identification needs")
    p = plant or {}
    dt = step
    n = len(f)
    notes = list(src.notes) + list(grid.notes)
    col = {c: f[c].to_numpy(dtype=np.float64) for c in f.columns if c != "timestamp_ns"}
    if pair[0] == "i_ref_left":
        il, il_m = driver_currents(col["i_ref_left"], dt, p["tau_i"], p["I_max"])
        ir, ir_m = driver_currents(col["i_ref_right"], dt, p["tau_i"], p["I_max"])
        notes.append(f"currents: set-points through the driver model (tau_i = {p['tau_i']} s, "
                     f"I_max = {p['I_max']} A)")
    else:
        il, ir = col[pair[0]], col[pair[1]]
        il_m = np.concatenate([(il[:-1] + il[1:]) / 2, il[-1:]])
        ir_m = np.concatenate([(ir[:-1] + ir[1:]) / 2, ir[-1:]])
        notes.append("currents: measured i_left/i_right (step mean: trapezoid)"
                     if input == "current" else
                     "torques: logged tau_left/tau_right, N.m (step mean: trapezoid; K_m = 1)")
    cpr = float(p["enc_cpr"])
    enc = ((col["enc_left"] + col["enc_right"]) / 2 + 0.5) * 2 * math.pi / cpr
    if "F_push" in col:
        F = np.nan_to_num(col["F_push"])
        notes.append("push force: logged F_push used as a known input")
    else:
        F = np.zeros(n)
        notes.append("push force: not in the log (pushes act as unmodelled disturbances)")
    F_sample = np.concatenate([[0.0], F[:-1]])
    usable = _usable(col, REQUIRED + pair, n)
    if usable.sum() * dt < 1.0:
        raise ConfigError(f"{src.path}: fewer than 1 s of usable samples (balancing, all of "
                          f"{', '.join(REQUIRED + pair)} present)")
    kal = _kalman(src, f, dt)
    truth = {c: col[c] for c in ("theta", "x", "v", "omega") if c in col}
    partial = None
    if grid.read.get("partial"):
        partial = str(grid.read.get("broke_at") or "damaged log")
    return Experiment(
        path=src.path, t=col["t"] if "t" in col else np.arange(n) * dt,
        acc_x=col["acc_x"], acc_z=col["acc_z"], gyro=col["gyro_y"], enc=enc,
        i_sample=il + ir, i_step=il_m + ir_m, F_step=F, F_sample=F_sample, usable=usable,
        theta_kf=kal["theta_off"], omega_kf=kal["omega_off"], bias_kf=kal["bias_off"], dt=dt,
        truth=truth, meta=src.meta, partial=partial, notes=notes, period_from=period_from,
        axis_findings=findings)


def _usable(col: dict[str, np.ndarray], needed, n: int) -> np.ndarray:
    """The grid points a fit may use: every ``needed`` channel finite, the robot not on
    its support, and nothing from its fall on (bool, length ``n``)."""
    usable = np.ones(n, bool)
    for c in needed:
        usable &= np.isfinite(col[c])
    if "support" in col:
        usable &= np.nan_to_num(col["support"]) == 0
    if "fallen" in col:
        fallen = np.nan_to_num(col["fallen"]) != 0
        if fallen.any():
            usable[int(np.argmax(fallen)):] = False
    return usable


def _kalman(src, frame, dt: float) -> dict:
    """The offline attitude Kalman filter over the grid (the start of every window), at
    the grid's period ``dt`` (the controller's own float where the grid is at its
    period, as the reanalysis does, so the project's logs replay bit for bit)."""
    from scorpio.pipeline.reanalysis import replay_kalman, resolve_params

    params, _ = resolve_params(src.meta, {})
    ctl_dt = float(params["robot"]["dt"])
    same = int(round(dt * 1e9)) == int(round(ctl_dt * 1e9))
    kal, _info = replay_kalman(frame, params, 0, fast=True, dt=ctl_dt if same else dt)
    return kal


def _wheel_experiment(src, grid, input: str, p: dict, dt: float) -> Experiment:
    """The experiment of a robot driven by its wheels' speed or acceleration command
    (:mod:`.axle`): the command, the gyro, the encoders and the accelerometer (its two
    axes, or its angle ``acc_pitch``)."""
    f = grid.frame
    cmd = COMMANDS[input]
    for need in (*WHEEL_REQUIRED, cmd):
        if need not in f:
            raise ConfigError(f"{src.path}: the log has no channel {need!r}, which "
                              f"--input {input} needs (map it with --signal-map)")
    has_xz = {"acc_x", "acc_z"} <= set(f)
    if not has_xz and "acc_pitch" not in f:
        raise ConfigError(f"{src.path}: the log has neither 'acc_x'/'acc_z' nor "
                          f"'acc_pitch', one of which --input {input} needs")
    n = len(f)
    col = {c: f[c].to_numpy(dtype=np.float64) for c in f.columns if c != "timestamp_ns"}
    notes = list(src.notes) + list(grid.notes)
    acc = ("acc_x", "acc_z") if has_xz else ("acc_pitch",)
    notes.append(f"input: {cmd} (the wheels' {input.split('_')[1]} relative to the body), "
                 f"accelerometer: {', '.join(acc)}")
    u = np.nan_to_num(col[cmd])
    usable = _usable(col, (*WHEEL_REQUIRED, cmd, *acc), n)
    if usable.sum() * dt < 1.0:
        raise ConfigError(f"{src.path}: fewer than 1 s of usable samples (all of "
                          f"{', '.join((*WHEEL_REQUIRED, cmd, *acc))} present)")
    cpr = float(p["enc_cpr"])
    enc = ((col["enc_left"] + col["enc_right"]) / 2 + 0.5) * 2 * math.pi / cpr
    kal = _kalman(src, f, dt)
    nan = np.full(n, np.nan)
    zero = np.zeros(n)
    partial = None
    if grid.read.get("partial"):
        partial = str(grid.read.get("broke_at") or "damaged log")
    truth = {c: col[c] for c in ("theta", "x", "v", "omega") if c in col}
    return Experiment(
        path=src.path, t=col["t"] if "t" in col else np.arange(n) * dt,
        acc_x=col["acc_x"] if has_xz else nan, acc_z=col["acc_z"] if has_xz else nan,
        gyro=col["gyro_y"], enc=enc, i_sample=u, i_step=u, F_step=zero, F_sample=zero,
        usable=usable, theta_kf=kal["theta_off"], omega_kf=kal["omega_off"],
        bias_kf=kal["bias_off"], dt=dt, truth=truth, meta=src.meta, partial=partial,
        notes=notes, input=input, acc_pitch=None if has_xz else col["acc_pitch"])
