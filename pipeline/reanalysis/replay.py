"""Replay of the online estimators on a log: the parameters, the attitude filter, the ANC.

The online code (:mod:`scorpio.controllers`) is a deterministic function of the logged
measurements and commands, so running it again on them reproduces what ran online.
"""

from __future__ import annotations

import copy
import os
import signal
import sys
from collections.abc import Callable, Mapping
from operator import itemgetter
from typing import Any

import numpy as np
import pandas as pd

from scorpio.config import Field, SetPrefix, check_set_keys, check_value
from scorpio.errors import ConfigError
from scorpio.pipeline.reanalysis.offline_kalman import (
    accelerometer_pitch,
    pitch_source,
    rejection_stats,
    run_fast,
    run_step,
)
from scorpio.pipeline.reanalysis.source import release_memory

#: Ticks converted to Python floats at a time by the step-by-step replays.
REPLAY_BLOCK = 65536
#: Replay a controller that has ``step_estimates`` (the ANC) through it: only the blocks
#: its estimates depend on, the same values (False: the whole ``step`` every tick, the
#: path before issue 16; the tests compare both).
ESTIMATES_ONLY = True
#: Replay the ANC's estimates in two processes on Linux with two CPUs or more: a forked
#: child runs the front end (Kalman filter, speed, yaw: the measurements only) block by
#: block ahead of this process, which runs the schedule, speed loop and CoG on its
#: θ̂ and v̂ (sent as float64 bytes, exact). Same values; False: one process.
PIPELINE = True
#: Fewer ticks than this are replayed in one process (a fork costs ~10-50 ms).
PIPELINE_MIN = 100_000
#: Ticks per block sent through the pipeline's pipe.
PIPELINE_BLOCK = 8192
#: A Kalman run whose gate rejected (de-weighted) the accelerometer on more than this
#: fraction of the ticks is warned about (docs/reanalysis.md). With the shipped 3-sigma
#: gate a consistent filter's Gaussian innovations pass it on all but 0.27 % of the
#: ticks; a push or a hard start corrupts the accelerometer pitch for a fraction of a
#: second (0.2-0.3 s of rejected ticks per push in the simulated scenarios, 1 % of the
#: real CSS MF4 drive). 5 % is well above that over a log of some length ...
REJECTED_FRACTION_WARN = 0.05
#: ... when those ticks also add up to more than this, s: in a short log one push alone
#: is more than 5 % (a 3 s push_150N run: 7 %, 0.22 s), and that is no alarm.
REJECTED_TOTAL_MIN_S = 1.0
#: A run whose longest stretch of consecutive rejected ticks is longer than this, s, is
#: warned about whatever the fraction: its pitch is then the gyro's integral alone for
#: that long, the filter has parted from the accelerometer (diverged, a wrong axis or
#: sign in the signal map, a sustained acceleration), and its estimate there is not to
#: be trusted. The longest stretch of a push is ~0.25 s.
REJECTED_STRETCH_WARN_S = 1.0


def run_controller(meta: Mapping[str, Any]) -> tuple[str | None, dict | None]:
    """The controller a run recorded: its name and parameters, or ``(None, None)``.

    ``run.json`` (and an MCAP's ``scorpio.run`` metadata) hold
    ``{"controller": {"name": ..., "params": {...}}}`` for every controller — the ANC,
    the PID, the LQR, an ANC ablation (name ``anc``, its switches in the parameters).
    """
    ctl = meta.get("controller") if isinstance(meta, Mapping) else None
    if not isinstance(ctl, Mapping):
        return None, None
    name, params = ctl.get("name"), ctl.get("params")
    if not isinstance(name, str) or not isinstance(params, Mapping) or "kalman" not in params:
        return None, None
    return name, copy.deepcopy(dict(params))


def resolve_params(meta: Mapping[str, Any], overrides: Mapping[str, Any]
                   ) -> tuple[dict, str]:
    """The parameters of the offline estimators, and where they came from.

    The offline analysis runs the ANC's estimators — the attitude Kalman filter and the
    CoG identification (eqs. 29–30) — on every log, as the paper's offline analysis
    would: with the run's own sections where its controller has them (every controller
    has the Kalman front end, so that replay is bit-exact), and
    ``data/controllers/anc.toml``'s for the sections it lacks (a PID or LQR run has no
    ``[cog]``). ``kf.KEY`` overrides ``kalman.KEY``, ``cog.KEY`` overrides ``cog.KEY``.
    """
    from scorpio.controllers.params import ANC_SCHEMA, load_params

    name, run_params = run_controller(meta)
    anc = load_params("anc")
    if run_params is not None:
        params = run_params
        where = f"the log's run metadata (controller {name!r})"
        missing = [s for s in ("robot", "kalman", "cog") if s not in params]
        for section in missing:
            params[section] = anc[section]
        if missing:
            where += (f"; [{'], ['.join(missing)}] from data/controllers/anc.toml (the "
                      f"run's controller has none: the ANC's estimators run offline)")
    else:
        params = anc
        where = "data/controllers/anc.toml (the log has no run metadata)"
    # map.* was taken by the signal map (listed here for the message)
    check_set_keys(overrides, [
        SetPrefix("kf.", "Kalman filter parameter", "kf.gate=2.5",
                  tuple(params.get("kalman", {}))),
        SetPrefix("cog.", "CoG identification parameter", "cog.enabled=false",
                  tuple(params.get("cog", {}))),
        SetPrefix("map.", "signal map override", "map.topic.OLD=NEW")])
    for key, value in overrides.items():
        group, _, name = key.partition(".")
        table = {"kf": "kalman", "cog": "cog"}[group]
        allowed = params.get(table, {})
        # the value must fit the key as in a controller file: the ANC's schema (type,
        # range), else the type of the logged value
        spec = ANC_SCHEMA.get(table, {}).get(name)
        if not isinstance(spec, Field):
            old = allowed[name]
            spec = Field(bool if isinstance(old, bool) else int if isinstance(old, int)
                         else float)
        allowed[name] = check_value(value, spec, f"--set {key}")
    if overrides:
        where += " + " + ", ".join(f"{k}={v}" for k, v in overrides.items())
    return params, where


# -------------------------------------------------------------------------- replays


def _inputs(frame: pd.DataFrame, delay: int) -> tuple[np.ndarray, int, int]:
    """Row index the controller saw at each row (delay), first usable row, filled rows."""
    acc = pitch_source(frame) or ("acc_x", "acc_z")  # or the accelerometer's angle
    need = frame[[*acc, "gyro_y"]].to_numpy()
    ok = np.isfinite(need).all(axis=1)
    if not ok.any():
        raise ConfigError(f"the log has no complete IMU sample ({', '.join(acc)}, gyro_y)")
    first = int(np.argmax(ok))
    idx = np.arange(len(frame))
    idx = np.maximum(idx - delay, 0)
    # interior gaps: hold the last complete sample (counted)
    last = np.maximum.accumulate(np.where(ok, np.arange(len(frame)), -1))
    src = np.where(ok[idx], idx, last[idx])
    src = np.where(src < 0, first, src)
    filled = int((~ok[first:]).sum())
    return src, first, filled


def replay_kalman(frame: pd.DataFrame, params: Mapping[str, Any], delay: int = 0,
                  fast: bool = True, dt: float | None = None
                  ) -> tuple[dict[str, np.ndarray], dict]:
    """The online attitude filter on the logged IMU; also the vectorised one.

    ``dt``: the grid's period, s (the filter's prediction step); default the
    controller's ``robot.dt`` of ``params``."""
    kp = dict(params["kalman"])
    dt = float(params["robot"]["dt"]) if dt is None else float(dt)
    src, first, filled = _inputs(frame, delay)
    gy = frame["gyro_y"].to_numpy()[src][first:]
    n = len(frame)
    out = {k: np.full(n, np.nan) for k in ("theta_acc", "theta_off", "omega_off",
                                           "bias_off", "theta_fast")}
    info: dict[str, Any] = {"first_row": first, "filled_rows": filled, "delay_steps": delay}
    ta = accelerometer_pitch(frame, src[first:])
    out["theta_acc"][first:] = ta
    if kp.get("acc_comp", False):
        if not {"acc_x", "acc_z"} <= set(frame):
            raise ConfigError("kalman.acc_comp = true needs acc_x, acc_z in the log (it "
                              "corrects the accelerations, not an angle)")
        if not {"enc_left", "enc_right"} <= set(frame):
            raise ConfigError("kalman.acc_comp = true needs the encoders in the log")
        from scorpio.controllers.base import Measurement
        from scorpio.controllers.frontend import FrontEnd

        # the front end at the grid's period (its filter's step, its speed's differences)
        fe = FrontEnd({**params, "robot": {**params["robot"], "dt": dt}})
        cols = [frame[c].to_numpy()[src][first:].tolist() for c in
                ("acc_x", "acc_z", "gyro_y", "enc_left", "enc_right")]
        rows = []
        flags = []
        for a, b, c, el, er in zip(*cols, strict=True):
            fe.update(Measurement(0.0, a, b, c, 0.0, int(el), int(er), 0.0))
            rows.append((fe.kf.theta, fe.kf.omega, fe.kf.bias))
            flags.append(fe.kf.gated)
        res = np.asarray(rows).reshape(-1, 3)
        rejected = np.asarray(flags, dtype=bool)
        info["method"] = "online FrontEnd step by step (acc_comp)"
    else:
        rejected = np.zeros(len(ta), dtype=bool)
        res = run_step(ta, gy, dt, kp, rejected=rejected)
        info["method"] = "online AttitudeKalman step by step (math.atan2 like FrontEnd)"
    t = frame["t"].to_numpy()[first:] if "t" in frame else None
    runs = {"replayed": rejected}
    out["theta_off"][first:] = res[:, 0]
    out["omega_off"][first:] = res[:, 1]
    out["bias_off"][first:] = res[:, 2]
    if fast and not kp.get("acc_comp", False):
        fr = run_fast(ta, gy, dt, kp)
        out["theta_fast"][first:] = fr.theta
        info["fast"] = {"max_abs_diff_theta": float(np.max(np.abs(fr.theta - res[:, 0])))
                        if len(res) else 0.0, "stepped": fr.stepped, "gated": fr.gated,
                        "n_transient": fr.n_transient}
        runs["offline"] = fr.rejected
    info["rejections"] = rejections(runs, dt, t, float(kp.get("gate", 0.0)))
    release_memory()  # the step-by-step filter's Python floats
    return out, info


#: What the filter runs of :func:`rejections` are, for the report.
FILTER_RUNS = {"replayed": "replayed online filter (AttitudeKalman step by step: theta_off)",
               "offline": "vectorised offline filter (offline_kalman.run_fast: theta_fast)"}


def rejections(runs: Mapping[str, np.ndarray], dt: float, t: np.ndarray | None,
               gate: float) -> dict[str, Any]:
    """The gate's rejected accelerometer updates of each Kalman filter run, and warnings.

    Parameters
    ----------
    runs : mapping
        ``{"replayed" | "offline": bool array}``: per tick, whether the gate acted.
    dt : float
        Controller period, s.
    t : ndarray, optional
        Time of each tick on the frame's ``t`` axis, s.
    gate : float
        The filter's gate, standard deviations (0: no gate, nothing is ever rejected).

    Returns
    -------
    dict
        ``gate``, ``thresholds`` (``fraction``: :data:`REJECTED_FRACTION_WARN`,
        ``total_s``: :data:`REJECTED_TOTAL_MIN_S`, ``longest_s``:
        :data:`REJECTED_STRETCH_WARN_S`), one :func:`rejection_stats` per run (with its
        ``filter`` described) and ``warnings``: one sentence per run above a threshold
        (empty when none is).
    """
    out: dict[str, Any] = {"gate": gate,
                           "thresholds": {"fraction": REJECTED_FRACTION_WARN,
                                          "total_s": REJECTED_TOTAL_MIN_S,
                                          "longest_s": REJECTED_STRETCH_WARN_S}}
    warnings = []
    for name, flags in runs.items():
        st = {"filter": FILTER_RUNS[name], **rejection_stats(flags, dt, t)}
        out[name] = st
        why = []
        if (st["fraction"] > REJECTED_FRACTION_WARN
                and st["rejected"] * dt > REJECTED_TOTAL_MIN_S):
            why.append(f"on {100 * st['fraction']:.1f} % of the ticks "
                       f"({st['rejected'] * dt:.2f} s; > {100 * REJECTED_FRACTION_WARN:g} % "
                       f"and > {REJECTED_TOTAL_MIN_S:g} s)")
        if st["longest_s"] > REJECTED_STRETCH_WARN_S:
            why.append(f"for {st['longest_s']:.2f} s in a row ({st['longest_ticks']} ticks "
                       f"from t = {st['longest_start_s']:.3f} s; > "
                       f"{REJECTED_STRETCH_WARN_S:g} s)")
        if why:
            warnings.append(f"the {name} Kalman filter's gate rejected the accelerometer "
                            + " and ".join(why) + ": its pitch there is the gyro's "
                            "integral alone and may have parted from the attitude")
    out["warnings"] = warnings
    return out


#: Telemetry of the replayed controller kept by :func:`replay_controller` (where it has it).
REPLAYED = ("theta_hat", "theta_o", "u_I", "v_hat")


def replay_controller(frame: pd.DataFrame, name: str, params: Mapping[str, Any],
                      delay: int = 0, progress: Callable[[int], None] | None = None
                      ) -> dict[str, np.ndarray] | None:
    """The run's whole online controller on the logged measurements and commands.

    Parameters
    ----------
    frame : DataFrame
        The log on the controller grid (canonical channels).
    name : {"anc", "pid", "lqr"}
        The run's controller; ``params`` its recorded parameters.
    delay : int
        The run's measurement delay, ticks.

    Returns
    -------
    dict or None
        The replayed telemetry of :data:`REPLAYED` the controller has (``u_I``: the
        ANC's and the PID's speed-loop integral; the LQR has none), per row; None if the
        log lacks a measurement the controller reads.
    """
    need = ("acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right", "heading")
    if not set(need) <= set(frame):
        return None
    from scorpio.controllers import build_controller
    from scorpio.controllers.base import Command, Measurement

    ctl = build_controller(name, params)
    ctl.reset()
    n = len(frame)
    src, first, _ = _inputs(frame, delay)

    def col(name: str, default: float, rows: Any = slice(None)) -> np.ndarray:
        """Column ``name`` at ``rows``, non-finite values (and a missing column) as
        ``default``."""
        if name in frame:
            v = frame[name].to_numpy(dtype=np.float64)[rows]
            return np.where(np.isfinite(v), v, default)
        return np.full(len(range(n)[rows]) if isinstance(rows, slice) else len(rows),
                       default)

    # the inputs are taken block by block (an hour's whole columns, copied, were ~75 MB)
    def measurements(a: int, b: int) -> tuple[list, ...]:
        rows = src[a:b]
        ax, az, gy, gz, el, er, hd = (col(c, 0.0, rows) for c in need)
        return (ax.tolist(), az.tolist(), gy.tolist(), gz.tolist(),
                el.astype(np.int64).tolist(), er.astype(np.int64).tolist(), hd.tolist())

    def commands(a: int, b: int) -> tuple[list, ...]:
        return (col("v_target", 0.0, slice(a, b)).tolist(),
                col("yaw_rate_target", 0.0, slice(a, b)).tolist(),
                (col("support", 0.0, slice(a, b)) != 0.0).tolist())

    fallen = col("fallen", 0.0) != 0.0
    stop = int(np.argmax(fallen[first:])) + first if fallen[first:].any() else n
    names = ctl.telemetry_names
    kept = [k for k in REPLAYED if k in names]  # theta_hat, theta_o, v_hat at least
    # the ANC's estimates do not depend on its attitude law, ESO and steering (they only
    # shape the currents): step_estimates skips them, ~40 % of a tick
    estimates = getattr(ctl, "step_estimates", None) if ESTIMATES_ONLY else None
    if estimates is not None and list(ctl.ESTIMATES) != kept:
        estimates = None
    # one C call per tick (a list comprehension here cost 0.35 µs a tick, ~1 % of a step)
    pick = itemgetter(*(names.index(k) for k in kept))
    out = np.full((n, len(kept)), np.nan)
    dt = ctl.dt
    blocks = [(a, min(a + REPLAY_BLOCK, stop)) for a in range(first, stop, REPLAY_BLOCK)]
    if estimates is not None and PIPELINE and _two_cpus() and stop - first >= PIPELINE_MIN:
        # smaller blocks: this process waits for the first one, the child idles on the last
        small = min(PIPELINE_BLOCK, REPLAY_BLOCK)
        piped = [(a, min(a + small, stop)) for a in range(first, stop, small)]
        try:
            _replay_pipelined(ctl, piped, measurements, commands, out, progress)
            release_memory()
            return {k: out[:, i] for i, k in enumerate(kept)}
        except _PipelineBroken:
            ctl = build_controller(name, params)  # start again, in this process
            ctl.reset()
            estimates = ctl.step_estimates
            out[:] = np.nan
    m, c = Measurement(0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0), Command()
    step, tel = ctl.step, ctl.telemetry
    # in blocks: Python floats for the online code without lists of the whole log
    for a, b in blocks:
        ax, az, gy, gz, el, er, hd = measurements(a, b)
        vt, wt, sup = commands(a, b)
        if estimates is not None:
            # one Measurement and one Command refilled every tick (building them cost
            # ~2 µs a tick, a fifth of it): step_estimates reads them, keeps neither
            rows = []
            append = rows.append
            for j, x, z, g, w, l, r, h, v, y, s in zip(range(a, b), ax, az, gy, gz, el, er,
                                                        hd, vt, wt, sup, strict=True):
                m.t, m.acc_x, m.acc_z, m.gyro_y, m.gyro_z = j * dt, x, z, g, w
                m.enc_left, m.enc_right, m.heading = l, r, h
                c.v_target, c.yaw_rate_target, c.balance = v, y, not s
                append(estimates(m, c))
        else:
            rows = []
            for j in range(b - a):
                step(Measurement((a + j) * dt, ax[j], az[j], gy[j], gz[j], el[j], er[j],
                                 hd[j]), Command(vt[j], wt[j], not sup[j]))
                t = tel()
                rows.append(pick(t))
        out[a:b] = rows
        if progress is not None:
            progress(b - a)
    release_memory()  # the replay's Python floats
    return {k: out[:, i] for i, k in enumerate(kept)}


class _NoYaw:
    """Stands for the front end's yaw estimator where nothing reads the yaw."""

    __slots__ = ()

    def update(self, gyro_z: float, heading: float) -> None:
        return None


class _PipelineBroken(Exception):
    """The front-end process of a pipelined replay ended before sending every block."""


def _two_cpus() -> bool:
    if not sys.platform.startswith("linux") or not hasattr(os, "fork"):
        return False
    try:
        return len(os.sched_getaffinity(0)) >= 2
    except OSError:  # pragma: no cover
        return False


def _replay_pipelined(ctl: Any, blocks: list[tuple[int, int]],
                      measurements: Callable[[int, int], tuple[list, ...]],
                      commands: Callable[[int, int], tuple[list, ...]], out: np.ndarray,
                      progress: Callable[[int], None] | None) -> None:
    """:meth:`ANC.step_estimates` over ``blocks`` split in two processes (see
    :data:`PIPELINE`): the child's ``ctl.fe.update``, then here ``ctl.loop_estimates``
    on its θ̂ and v̂; the rows of ``out`` filled. Raises :class:`_PipelineBroken` if the
    child fails (nothing of ``out`` is to be trusted then)."""
    from scorpio.controllers.base import Command, Measurement

    fe, dt = ctl.fe, ctl.dt
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: front end only, its θ̂ and v̂ down the pipe
        code = 1
        try:
            os.close(r)
            # this process is the bottleneck: the yaw estimate, which only the steering
            # loop reads (not run here), is not computed (its state is this copy's)
            fe.yaw = _NoYaw()
            m = Measurement(0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0)
            update, kf, vel = fe.update, fe.kf, fe.vel
            for a, b in blocks:
                th, vv = [], []
                ax, az, gy, _, el, er, _ = measurements(a, b)
                for j, x, z, g, le, ri in zip(range(a, b), ax, az, gy, el, er, strict=True):
                    m.t, m.acc_x, m.acc_z, m.gyro_y = j * dt, x, z, g
                    m.enc_left, m.enc_right = le, ri
                    update(m)
                    th.append(kf.theta)
                    vv.append(vel.v)
                view = memoryview(np.array([th, vv], np.float64).tobytes())
                while view:
                    view = view[os.write(w, view):]
            code = 0
        except BaseException:  # noqa: BLE001 - the parent sees the short read
            pass
        finally:
            os._exit(code)
    os.close(w)
    try:
        c = Command()
        loop = ctl.loop_estimates
        for a, b in blocks:
            need = 16 * (b - a)
            parts, got = [], 0
            while got < need:
                piece = os.read(r, need - got)
                if not piece:
                    raise _PipelineBroken
                parts.append(piece)
                got += len(piece)
            fr = np.frombuffer(b"".join(parts), np.float64).reshape(2, b - a)
            rows = []
            append = rows.append
            for th, v, vt, wt, sup in zip(fr[0].tolist(), fr[1].tolist(), *commands(a, b),
                                          strict=True):
                c.v_target, c.yaw_rate_target, c.balance = vt, wt, not sup
                append(loop(th, v, c))
            out[a:b] = rows
            if progress is not None:
                progress(b - a)
    finally:
        os.close(r)
        try:
            os.kill(pid, signal.SIGKILL)  # done (or interrupted): never left running
        except ProcessLookupError:  # pragma: no cover
            pass
        os.waitpid(pid, 0)
