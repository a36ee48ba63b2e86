"""Offline reanalysis of a log: attitude filter, CoG identification, batch balance offset.

Given a log — a project run directory or its ``timeseries.parquet`` / ``log.mcap`` /
``can.blf``, a foreign CAN log with its DBC and a signal map, or a CSV IMU table — the
canonical channels are built on the 5 ms controller grid
(:func:`~scorpio.pipeline.logs.signal_map.load_channels`,
:func:`~scorpio.pipeline.logs.align.align`)
and then, with the **online code** (``scorpio.controllers``):

1. the attitude Kalman filter (:class:`~scorpio.controllers.kalman.AttitudeKalman`) is run
   on the logged ``acc_x``, ``acc_z``, ``gyro_y`` with the logged parameters (``run.json``
   or the MCAP's ``scorpio.run`` metadata; ``data/controllers/anc.toml`` otherwise) and
   ``kf.KEY=VALUE`` overrides; the vectorised filter
   (:mod:`scorpio.pipeline.reanalysis.offline_kalman`) is run beside it and compared;
2. for the project's ANC logs the whole online controller is replayed on the logged
   measurements and remote commands (the controller is a deterministic function of
   them): it reproduces ``ctl_theta_hat`` and ``ctl_theta_o``;
3. the centre-of-gravity identification (:class:`~scorpio.controllers.cog.CoGCompensator`,
   eqs. 29–30) is re-run on the offline pitch and the speed loop's integral ``u_I``: the
   logged ``ctl_u_I`` (Parquet, MCAP), else the replayed controller's (project CAN logs),
   else — a foreign log has no speed loop — on the pitch alone (``u_I := d0 (θ̂ - θ_o)``,
   so that both of eq. 29's estimates are the pitch and ``θ_Σ`` is its window mean);
4. a batch estimate of the balance offset over the whole log (:func:`batch_offset`).

Everything is compared with the online estimates, the truth and the device's reference
attitude where the log has them (:func:`compare`). See ``docs/reanalysis.md``.

May import: :mod:`scorpio.pipeline.sim`, :mod:`scorpio.pipeline.logs`,
:mod:`scorpio.pipeline.metrics`, :mod:`scorpio.pipeline.output`, :mod:`scorpio.controllers`,
:mod:`scorpio.config`, :mod:`scorpio.errors`, :mod:`scorpio.data`.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scorpio.data import SCORPIO_DBC, data_path
from scorpio.errors import ConfigError, LogFormatError
from scorpio.pipeline.reanalysis.offline_kalman import KF_KEYS, run_fast, run_step, theta_acc

MAPS_DIR = data_path("signal_maps")
PERIOD_NS = 5_000_000
#: The project's bus sends a tick's frames 0 to 3.125 ms after the tick
#: (``GenMsgStartDelayTime``); frames up to this late count for the tick they belong to.
SCORPIO_CAN_TOLERANCE_NS = 4_000_000
#: Quasi-static stretches for the batch offset: |ω̂| and |v̂| below these, after SETTLE_S.
QS_OMEGA = 0.05   # rad/s
QS_V = 0.05       # m/s
SETTLE_S = 2.0    # s after the start (filter transient) excluded
#: IMU signals of the project's DBC: (channel, message, signal), for MCAP value recovery.
_IMU_SIGNALS = (("acc_x", "IMU_Accel", "ImuAccX"), ("acc_z", "IMU_Accel", "ImuAccZ"),
                ("gyro_y", "IMU_Gyro", "ImuGyroY"), ("gyro_z", "IMU_Gyro", "ImuGyroZ"))
#: Canonical channels read from a log (besides every ``ctl_*``).
USED_CHANNELS = frozenset({
    "acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right", "heading", "support",
    "v_target", "yaw_rate_target", "fallen", "theta", "omega", "theta_eq", "v",
    "ref_pitch", "ref_roll"})
#: Ticks converted to Python floats at a time by the step-by-step replays.
REPLAY_BLOCK = 65536
CAN_SUFFIXES = (".blf", ".asc", ".log", ".trc", ".mf4", ".db")


@dataclass
class Source:
    """What a log is and how it is read (the choices are reported in ``metrics.json``).

    Attributes
    ----------
    path : Path
        The log file (or the run directory's ``timeseries.parquet``).
    kind : str
        ``"parquet"``, ``"mcap"``, ``"can"`` or ``"csv"``.
    project : bool
        A log the project wrote (run metadata found).
    signal_map, dbc : Path or None
        The map and DBC used.
    meta : dict
        The run's metadata (``run.json`` or the MCAP's ``scorpio.run``), or empty.
    notes : list of str
        Each choice made, in words.
    """

    path: Path
    kind: str
    project: bool = False
    signal_map: Path | None = None
    dbc: Path | None = None
    meta: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _mcap_meta(path: Path) -> dict:
    """The ``scorpio.run`` metadata record of an MCAP file (decoded), or empty."""
    try:
        from mcap.reader import make_reader

        with path.open("rb") as fh:
            for rec in make_reader(fh).iter_metadata():
                if rec.name == "scorpio.run":
                    out = {}
                    for k, v in rec.metadata.items():
                        try:
                            out[k] = json.loads(v)
                        except ValueError:
                            out[k] = v
                    return out
    except Exception:  # noqa: BLE001 - a damaged file: the reader reports it later
        return {}
    return {}


def _run_json(directory: Path) -> dict:
    p = directory / "run.json"
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return {}


def resolve_source(log: str | Path, dbc: str | Path | None = None,
                   signal_map: str | Path | None = None) -> Source:
    """Decide how to read ``log`` (defaults by suffix and a ``run.json`` beside it).

    Raises
    ------
    ConfigError
        A foreign CAN log without ``--dbc`` / ``--signal-map``, or a missing file.
    """
    p = Path(log)
    if p.is_dir():
        if not (p / "timeseries.parquet").is_file():
            raise ConfigError(f"{p}: a directory but not a run directory "
                              "(no timeseries.parquet)")
        src = Source(p / "timeseries.parquet", "parquet", True, meta=_run_json(p))
        src.notes.append("run directory: read timeseries.parquet (exact values)")
        return src
    if not p.exists():
        raise LogFormatError(f"{p}: no such file")
    suffix = p.suffix.lower()
    meta = _run_json(p.parent)
    sm = Path(signal_map) if signal_map else None
    if suffix == ".parquet":
        src = Source(p, "parquet", True, meta=meta)
        src.notes.append("Parquet timeseries (docs/interfaces.md): read directly")
        return src
    if suffix == ".mcap":
        if not meta:
            meta = _mcap_meta(p)
        project = bool(meta)
        if sm is None:
            sm = MAPS_DIR / "scorpio_mcap.toml"
            src = Source(p, "mcap", project, sm, meta=meta)
            src.notes.append(f"MCAP: signal map {sm.name} (default for MCAP)")
        else:
            src = Source(p, "mcap", project, sm, meta=meta)
        return src
    if suffix in CAN_SUFFIXES:
        project = bool(meta) or (dbc is None and sm is None)
        d = Path(dbc) if dbc else None
        if d is None:
            if not project:
                raise ConfigError(f"{p}: a foreign CAN log needs --dbc (and --signal-map)")
            d = SCORPIO_DBC
        if sm is None:
            if d.resolve() != SCORPIO_DBC.resolve():
                raise ConfigError(f"{p}: --dbc {d} needs --signal-map (which DBC signal "
                                  "is which channel)")
            sm = MAPS_DIR / "scorpio.toml"
        src = Source(p, "can", project and d.resolve() == SCORPIO_DBC.resolve(), sm, d,
                     meta=meta)
        src.notes.append(f"CAN log: DBC {d.name}, signal map {sm.name}"
                         + (" (run.json beside it)" if meta else
                            " (default: no --dbc given, taken as the project's bus)"
                            if dbc is None else ""))
        return src
    if suffix == ".csv":
        src = Source(p, "csv", bool(meta), sm, meta=meta)
        src.notes.append("CSV table: " + (f"signal map {sm.name}" if sm else
                                          "canonical column names (identity map)"))
        return src
    raise LogFormatError(f"{p}: unknown log suffix {p.suffix!r} (expected a run "
                         "directory, .parquet, .mcap, .csv or a CAN log "
                         f"{' '.join(CAN_SUFFIXES)})")


# ---------------------------------------------------------------------------- grid


@dataclass
class Grid:
    """Canonical channels on the 5 ms grid and what reading them found.

    Attributes
    ----------
    frame : DataFrame
        ``timestamp_ns``, ``t`` and one column per channel.
    fresh : dict of str to ndarray of bool
        Per online (``ctl_*``) channel: grid points holding a new sample (the CAN log's
        10 ms telemetry is held in between).
    read : dict
        The reader's report (``partial``, ``broke_at``, frames read / dropped).
    align : dict
        The alignment report (gaps, duplicates, alive counters), or empty.
    notes : list of str
    """

    frame: pd.DataFrame
    fresh: dict[str, np.ndarray] = field(default_factory=dict)
    read: dict = field(default_factory=dict)
    align: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _identity_csv_map(path: Path) -> Any:
    from scorpio.pipeline.logs.signal_map import CANONICAL, UNITS, ChannelSpec, SignalMap

    head = pd.read_csv(path, nrows=0).columns
    chans = {}
    for c in head:
        if c in CANONICAL or c.startswith("ctl_"):
            unit = CANONICAL.get(c, "1")
            chans[c] = ChannelSpec(c, "", c, unit, UNITS[unit][1], 0.0)
    if not {"acc_x", "acc_z", "gyro_y"} <= set(chans):
        raise ConfigError(f"{path}: a CSV table needs --signal-map, or columns named "
                          "acc_x, acc_z, gyro_y (SI units)")
    return SignalMap(str(path), "identity", "csv", "canonical columns", chans)


def _fresh(ts: np.ndarray, grid: np.ndarray, tol: int) -> np.ndarray:
    ts = np.sort(np.asarray(ts, np.int64))
    idx = np.searchsorted(ts, grid + tol, side="right") - 1
    out = idx >= 0
    out[1:] &= idx[1:] != idx[:-1]
    return out


def _snap_imu(frame: pd.DataFrame, notes: list[str]) -> None:
    """Restore the exact IMU doubles of a project MCAP (15 significant digits).

    The FMU quantises the IMU to the 16-bit grid of ``data/scorpio.dbc``; when every
    sample of a channel lies within 1e-13 (relative) of that grid, the nearest grid value
    ``round(v / scale) * scale`` (the decoder's expression) is the exact logged double.
    """
    from scorpio.pipeline.logs.decode import load_dbc

    db = load_dbc(SCORPIO_DBC)
    for ch, msg, sig in _IMU_SIGNALS:
        if ch not in frame:
            continue
        scale = db.get_message_by_name(msg).get_signal_by_name(sig).scale
        v = frame[ch].to_numpy()
        ok = np.isfinite(v)
        snapped = np.round(v / scale) * scale
        err = np.abs(snapped[ok] - v[ok])
        if err.size and np.all(err <= 1e-13 * np.maximum(np.abs(v[ok]), scale)):
            frame[ch] = np.where(ok, snapped, v)
            notes.append(f"{ch}: MCAP values snapped to the DBC's 16-bit grid "
                         f"(max change {err.max():.1e}): the exact logged doubles")
        else:
            notes.append(f"{ch}: not on the DBC grid (noise off?), MCAP values used as read")


def build_grid(src: Source, progress: Callable[[int], None] | None = None) -> Grid:
    """Read the log of ``src`` and put its canonical channels on the 5 ms grid."""
    from scorpio.pipeline.logs.align import DEFAULT_TOLERANCE_NS, align
    from scorpio.pipeline.logs.signal_map import load_channels

    if src.kind == "parquet":
        try:
            ts = pd.read_parquet(src.path)
        except Exception as exc:  # noqa: BLE001 - pyarrow raises many types
            raise LogFormatError(f"{src.path}: not a readable Parquet file "
                                 f"({type(exc).__name__})") from None
        if "t" not in ts or "acc_x" not in ts:
            raise LogFormatError(f"{src.path}: not a run timeseries (no 't', 'acc_x')")
        start = float(src.meta.get("start_epoch", 1_767_225_600.0))
        frame = ts.copy()
        frame.insert(0, "timestamp_ns",
                     int(round(start * 1e9)) + np.round(ts["t"].to_numpy() * 1e9)
                     .astype(np.int64))
        for c in frame.columns:
            if frame[c].dtype == bool:
                frame[c] = frame[c].astype(np.float64)
        size = src.path.stat().st_size
        read = {"format": "parquet", "frames_read": len(ts), "partial": False,
                "file_size": size, "broke_at": None}
        return Grid(frame, read=read)
    from scorpio.pipeline.logs.signal_map import load_signal_map

    smap: Any = src.signal_map
    if src.kind == "csv" and smap is None:
        smap = _identity_csv_map(src.path)
    elif smap is not None:
        smap = load_signal_map(smap)
    # only the channels the reanalysis uses (memory: an hour is 720,000 ticks)
    smap.channels = {k: v for k, v in smap.channels.items()
                     if k in USED_CHANNELS or k.startswith("ctl_")}
    data = load_channels(src.path, smap, dbc=src.dbc, progress=progress)
    tol = (SCORPIO_CAN_TOLERANCE_NS if (src.kind == "can" and src.project)
           else DEFAULT_TOLERANCE_NS)
    alive = {k: (t, c, smap.alive[k].modulo) for k, (t, c) in data.alive.items()}
    unknown = (data.decode_stats or {}).get("unknown_ids")
    frame, rep = align(data.channels, period_ns=PERIOD_NS, alive=alive,
                       unknown_ids=unknown, tolerance_ns=tol)
    g = Grid(frame, read=data.read_report.to_dict(), align=rep.to_dict())
    if tol != DEFAULT_TOLERANCE_NS:
        g.notes.append(f"aligned with a {tol / 1e6:g} ms tolerance: the project's bus "
                       "sends each tick's frames up to 3.125 ms after the tick")
    grid = frame["timestamp_ns"].to_numpy()
    for name, (t, _) in data.channels.items():
        if name.startswith("ctl_"):
            g.fresh[name] = _fresh(t, grid, tol)
    if src.kind == "mcap" and src.project:
        _snap_imu(frame, g.notes)
    return g


# ---------------------------------------------------------------------- parameters


def _parse_value(text: str) -> Any:
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--set: value {text!r} is not a number or true/false") from None


def parse_overrides(items: Sequence[str] | Mapping[str, Any] | None) -> dict[str, Any]:
    """``["kf.gate=0", "cog.c0=0.02"]`` (or a mapping) -> ``{"kf.gate": 0.0, ...}``."""
    if not items:
        return {}
    if isinstance(items, Mapping):
        return dict(items)
    out = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"--set {it!r}: expected KEY=VALUE (e.g. kf.gate=0)")
        k, v = it.split("=", 1)
        out[k.strip()] = _parse_value(v)
    return out


def resolve_params(meta: Mapping[str, Any], overrides: Mapping[str, Any]
                   ) -> tuple[dict, str]:
    """The controller parameters to replay with, and where they came from.

    ``kf.KEY`` overrides ``kalman.KEY``, ``cog.KEY`` overrides ``cog.KEY``.
    """
    from scorpio.controllers.params import load_params

    ctl = meta.get("controller") if isinstance(meta, Mapping) else None
    if isinstance(ctl, Mapping) and isinstance(ctl.get("params"), Mapping) \
            and "kalman" in ctl["params"]:
        params = copy.deepcopy(dict(ctl["params"]))
        where = f"the log's run metadata (controller {ctl.get('name', '?')!r})"
    else:
        params = load_params("anc")
        where = "data/controllers/anc.toml (the log has no run metadata)"
    for key, value in overrides.items():
        group, _, name = key.partition(".")
        table = {"kf": "kalman", "cog": "cog"}.get(group)
        if table is None or not name:
            raise ConfigError(f"--set {key}: expected kf.KEY or cog.KEY")
        allowed = params.get(table, {})
        if name not in allowed:
            raise ConfigError(f"--set {key}: unknown key {name!r} (allowed: "
                              f"{', '.join(sorted(allowed))})")
        old = allowed[name]
        allowed[name] = bool(value) if isinstance(old, bool) else (
            int(value) if isinstance(old, int) else float(value))
    if overrides:
        where += " + " + ", ".join(f"{k}={v}" for k, v in overrides.items())
    return params, where


# -------------------------------------------------------------------------- replays


def _inputs(frame: pd.DataFrame, delay: int) -> tuple[np.ndarray, int, int]:
    """Row index the controller saw at each row (delay), first usable row, filled rows."""
    need = frame[["acc_x", "acc_z", "gyro_y"]].to_numpy()
    ok = np.isfinite(need).all(axis=1)
    if not ok.any():
        raise ConfigError("the log has no complete IMU sample (acc_x, acc_z, gyro_y)")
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
                  fast: bool = True) -> tuple[dict[str, np.ndarray], dict]:
    """The online attitude filter on the logged IMU; also the vectorised one."""
    kp = dict(params["kalman"])
    dt = float(params["robot"]["dt"])
    src, first, filled = _inputs(frame, delay)
    ax = frame["acc_x"].to_numpy()[src][first:]
    az = frame["acc_z"].to_numpy()[src][first:]
    gy = frame["gyro_y"].to_numpy()[src][first:]
    n = len(frame)
    out = {k: np.full(n, np.nan) for k in ("theta_acc", "theta_off", "omega_off",
                                           "bias_off", "theta_fast")}
    info: dict[str, Any] = {"first_row": first, "filled_rows": filled, "delay_steps": delay}
    ta = theta_acc(ax, az)
    out["theta_acc"][first:] = ta
    if kp.get("acc_comp", False):
        if not {"enc_left", "enc_right"} <= set(frame):
            raise ConfigError("kalman.acc_comp = true needs the encoders in the log")
        from scorpio.controllers.base import Measurement
        from scorpio.controllers.frontend import FrontEnd

        fe = FrontEnd(params)
        cols = [frame[c].to_numpy()[src][first:].tolist() for c in
                ("acc_x", "acc_z", "gyro_y", "enc_left", "enc_right")]
        rows = []
        for a, b, c, el, er in zip(*cols, strict=True):
            fe.update(Measurement(0.0, a, b, c, 0.0, int(el), int(er), 0.0))
            rows.append((fe.kf.theta, fe.kf.omega, fe.kf.bias))
        res = np.asarray(rows).reshape(-1, 3)
        info["method"] = "online FrontEnd step by step (acc_comp)"
    else:
        res = run_step(ta, gy, dt, kp)
        info["method"] = "online AttitudeKalman step by step (math.atan2 like FrontEnd)"
    out["theta_off"][first:] = res[:, 0]
    out["omega_off"][first:] = res[:, 1]
    out["bias_off"][first:] = res[:, 2]
    if fast and not kp.get("acc_comp", False):
        fr = run_fast(ta, gy, dt, kp)
        out["theta_fast"][first:] = fr.theta
        info["fast"] = {"max_abs_diff_theta": float(np.max(np.abs(fr.theta - res[:, 0])))
                        if len(res) else 0.0, "stepped": fr.stepped, "gated": fr.gated,
                        "n_transient": fr.n_transient}
    return out, info


def replay_controller(frame: pd.DataFrame, params: Mapping[str, Any], delay: int = 0,
                      progress: Callable[[int], None] | None = None
                      ) -> dict[str, np.ndarray] | None:
    """The whole online ANC on the logged measurements and commands, or None if the log
    lacks them. Returns the replayed ``theta_hat``, ``theta_o``, ``u_I``, ``v_hat``."""
    need = ("acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right", "heading")
    if not set(need) <= set(frame) or "cog" not in params:
        return None
    from scorpio.controllers.anc import ANC
    from scorpio.controllers.base import Command, Measurement

    ctl = ANC(params)
    ctl.reset()
    n = len(frame)
    src, first, _ = _inputs(frame, delay)

    def col(name: str, default: float) -> np.ndarray:
        if name in frame:
            v = frame[name].to_numpy(dtype=np.float64)
            return np.where(np.isfinite(v), v, default)
        return np.full(n, default)

    meas = [col(c, 0.0)[src] for c in need]
    enc = [m.astype(np.int64) for m in meas[4:6]]
    cmd = [col("v_target", 0.0), col("yaw_rate_target", 0.0), col("support", 0.0) != 0.0]
    fallen = col("fallen", 0.0) != 0.0
    stop = int(np.argmax(fallen[first:])) + first if fallen[first:].any() else n
    names = ctl.telemetry_names
    j_th, j_to, j_ui, j_v = (names.index(k) for k in ("theta_hat", "theta_o", "u_I", "v_hat"))
    out = np.full((n, 4), np.nan)
    dt = ctl.dt
    step, tel = ctl.step, ctl.telemetry
    # in blocks: Python floats for the online code without lists of the whole log
    for a in range(first, stop, REPLAY_BLOCK):
        b = min(a + REPLAY_BLOCK, stop)
        ax, az, gy, gz, hd = (meas[i][a:b].tolist() for i in (0, 1, 2, 3, 6))
        el, er = enc[0][a:b].tolist(), enc[1][a:b].tolist()
        vt, wt, sup = (c[a:b].tolist() for c in cmd)
        rows = []
        for j in range(b - a):
            step(Measurement((a + j) * dt, ax[j], az[j], gy[j], gz[j], el[j], er[j], hd[j]),
                 Command(vt[j], wt[j], not sup[j]))
            t = tel()
            rows.append((t[j_th], t[j_to], t[j_ui], t[j_v]))
        out[a:b] = rows
        if progress is not None:
            progress(b - a)
    return {"theta_hat": out[:, 0], "theta_o": out[:, 1], "u_I": out[:, 2],
            "v_hat": out[:, 3]}


def replay_cog(theta: np.ndarray, u_i: np.ndarray | None, params: Mapping[str, Any],
               balance: np.ndarray | None = None, command: np.ndarray | None = None
               ) -> np.ndarray:
    """The online CoG identification (eqs. 29–30) on a pitch and ``u_I`` sequence.

    Parameters
    ----------
    theta : ndarray
        Pitch estimate per tick, rad (NaN ticks are skipped).
    u_i : ndarray or None
        The speed loop's integral output, rad; None: pitch only
        (``u_I := d0 (θ - θ_o)`` each tick, both of eq. 29's estimates are the pitch).
    balance : ndarray of bool, optional
        Ticks the robot balanced (the ANC runs the compensator only then and resets it
        when it comes to rest); default all.
    command : ndarray of bool, optional
        A remote command active (freezes the update); default none.

    Returns
    -------
    ndarray
        θ_o after each tick, rad (as the ANC records ``ctl_theta_o``).
    """
    from scorpio.controllers.cog import CoGCompensator

    c = params["cog"]
    cog = CoGCompensator(c["window"], c["d0"], c["mu"], c["h_max"], c["c0"],
                         c["threshold"], c["theta_o0"], c["theta_max"], enabled=c["enabled"])
    n = len(theta)
    th = np.asarray(theta, float).tolist()
    ui = None if u_i is None else np.asarray(u_i, float).tolist()
    bal = [True] * n if balance is None else np.asarray(balance, bool).tolist()
    cmd = [False] * n if command is None else np.asarray(command, bool).tolist()
    out = np.full(n, np.nan)
    res = []
    was = False
    d0 = cog.d0
    upd = cog.update
    start = -1
    for k in range(n):
        x = th[k]
        if x != x:  # NaN: not a tick of the controller
            if start >= 0:
                break
            continue
        if start < 0:
            start = k
        if not bal[k]:
            if was:
                cog.reset()
            was = False
            res.append(cog.theta_o)
            continue
        was = True
        u = ui[k] if ui is not None else d0 * (x - cog.theta_o)
        upd(u, x, cmd[k])
        res.append(cog.theta_o)
    if start >= 0:
        out[start:start + len(res)] = res
    return out


def batch_offset(theta: np.ndarray, omega: np.ndarray, t: np.ndarray,
                 v: np.ndarray | None = None, balance: np.ndarray | None = None
                 ) -> tuple[float, float, np.ndarray]:
    """Batch estimate of the balance offset from the whole log.

    ``θ̄ = median{θ̂_k : k ∈ S}``, ``S = {k : t_k ≥ SETTLE_S, |ω̂_k| < QS_OMEGA,
    |v̂_k| < QS_V (when the log has a speed), balancing (when known)}`` — the robust mean
    of the offline pitch over the quasi-static stretches, where a balancing robot's
    pitch averages its balance point (gravity torque zero) and a parked vehicle's its
    mounting offset.

    Returns
    -------
    median, mean : float
        Over S (NaN if S is empty).
    mask : ndarray of bool
        S.
    """
    m = np.isfinite(theta) & np.isfinite(omega) & (t >= SETTLE_S) & (np.abs(omega) < QS_OMEGA)
    if v is not None:
        m &= np.isfinite(v) & (np.abs(v) < QS_V)
    if balance is not None:
        m &= np.asarray(balance, bool)
    if not m.any():
        return math.nan, math.nan, m
    return float(np.median(theta[m])), float(np.mean(theta[m])), m


# ------------------------------------------------------------------------- compare


def agreement(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """RMS, max |a - b|, mean (bias), max relative |a - b| / |b| (where |b| > 1e-12) of
    ``a - b`` where both are finite; ``exact``: equal bit for bit."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    m = np.isfinite(a) & np.isfinite(b)
    if mask is not None:
        m &= mask
    if not m.any():
        return {"n": 0}
    d = a[m] - b[m]
    nz = np.abs(b[m]) > 1e-12
    rel = float(np.max(np.abs(d[nz]) / np.abs(b[m][nz]))) if nz.any() else None
    return {"n": int(m.sum()), "rms": float(np.sqrt(np.mean(d * d))),
            "max_abs": float(np.max(np.abs(d))), "bias": float(np.mean(d)),
            "max_rel": rel,
            "exact": bool(np.array_equal(a[m], b[m]))}


@dataclass
class Reanalysis:
    """Result of :func:`reanalyze`: the table and the metrics."""

    frame: pd.DataFrame
    metrics: dict
    source: Source


def reanalyze(log: str | Path, dbc: str | Path | None = None,
              signal_map: str | Path | None = None,
              overrides: Sequence[str] | Mapping[str, Any] | None = None,
              progress: Callable[[str, int], None] | None = None,
              fast: bool = True, controller: bool = True) -> Reanalysis:
    """Reanalyse one log (see the module docstring).

    Parameters
    ----------
    log : path
        Run directory, ``timeseries.parquet``, MCAP, CAN log or CSV table.
    dbc, signal_map : path, optional
        For foreign logs; defaults chosen by :func:`resolve_source`.
    overrides : list of "kf.KEY=VALUE" / "cog.KEY=VALUE", or a mapping
    progress : callable, optional
        ``progress(stage, count)`` as frames are read and ticks replayed.
    fast : bool
        Also run the vectorised Kalman and report its agreement.
    controller : bool
        Replay the whole online ANC where the log allows it.

    Returns
    -------
    Reanalysis
    """
    src = resolve_source(log, dbc, signal_map)
    ov = parse_overrides(overrides)
    grid = build_grid(src, None if progress is None else (lambda n: progress("read", n)))
    f = grid.frame
    if len(f) == 0:
        raise LogFormatError(f"{src.path}: no samples")
    for need in ("acc_x", "acc_z", "gyro_y"):
        if need not in f and src.kind == "can" and dbc is None:
            raise ConfigError(f"{src.path}: no frame of the project's bus "
                              "(data/scorpio.dbc) carries the IMU; a foreign CAN log "
                              "needs --dbc and --signal-map")
        if need not in f:
            raise ConfigError(f"{src.path}: the log has no channel {need!r} (the signal "
                              "map must map it)")
    params, params_from = resolve_params(src.meta, ov)
    scen = src.meta.get("scenario") if isinstance(src.meta.get("scenario"), Mapping) else {}
    delay = int(scen.get("delay_steps", 0) or 0)
    t = f["t"].to_numpy()
    kal, kinfo = replay_kalman(f, params, delay, fast=fast)
    out = pd.DataFrame({"timestamp_ns": f["timestamp_ns"].to_numpy(), "t": t})
    for c in ("acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right", "heading",
              "support", "v_target", "yaw_rate_target"):
        if c in f:
            out[c] = f[c].to_numpy(dtype=np.float64)
    for k, v in kal.items():
        out[k] = v
    balance = (f["support"].to_numpy() == 0) if "support" in f else None
    command = None
    if "v_target" in f or "yaw_rate_target" in f:
        vt = f["v_target"].to_numpy() if "v_target" in f else np.zeros(len(f))
        wt = f["yaw_rate_target"].to_numpy() if "yaw_rate_target" in f else np.zeros(len(f))
        command = (np.nan_to_num(vt) != 0.0) | (np.nan_to_num(wt) != 0.0)
    rep = None
    if controller and src.project and params.get("cog") is not None and \
            src.meta.get("controller", {}).get("name", "anc") == "anc":
        rep = replay_controller(f, params, delay, None if progress is None
                                else (lambda n: progress("replay", n)))
    if rep is not None:
        out["replay_theta_hat"] = rep["theta_hat"]
        out["replay_theta_o"] = rep["theta_o"]
        out["replay_u_I"] = rep["u_I"]
    # CoG identification: u_I logged > replayed > pitch only
    if "ctl_u_I" in f:
        u_i, ui_from = f["ctl_u_I"].to_numpy(), "logged ctl_u_I"
    elif rep is not None:
        u_i, ui_from = rep["u_I"], "u_I of the replayed online controller"
    else:
        u_i, ui_from = None, ("none in the log: pitch only (u_I := d0 (theta - theta_o), "
                              "theta_Sigma = window mean of the pitch)")
    theta_o = replay_cog(kal["theta_off"], u_i, params, balance, command)
    out["theta_o_off"] = theta_o
    if u_i is not None:
        out["u_I"] = u_i
    v = None
    for name in ("ctl_v_hat",):
        if name in f:
            v = f[name].to_numpy()
    if v is None and rep is not None:
        v = rep["v_hat"]
    b_med, b_mean, qs = batch_offset(kal["theta_off"], kal["omega_off"], t, v, balance)
    out["quasi_static"] = qs
    out["batch_offset"] = b_med
    for c in f.columns:
        if c.startswith("ctl_") or c in ("theta", "omega", "theta_eq", "ref_pitch",
                                          "ref_roll", "v", "fallen"):
            if c not in out:
                out[c] = f[c].to_numpy(dtype=np.float64)
    metrics = compare(out, grid, src)
    metrics["choices"] = {"log": str(src.path), "kind": src.kind, "project_log": src.project,
                          "signal_map": str(src.signal_map) if src.signal_map else None,
                          "dbc": str(src.dbc) if src.dbc else None,
                          "parameters": params_from, "kalman": params["kalman"],
                          "cog": params.get("cog"), "u_I": ui_from,
                          "notes": src.notes + grid.notes}
    metrics["kalman"] = kinfo
    metrics["batch_offset"] = {
        "median": b_med, "mean": b_mean, "samples": int(qs.sum()),
        "formula": (f"median of offline theta over t >= {SETTLE_S} s, |omega| < "
                    f"{QS_OMEGA} rad/s" + (f", |v| < {QS_V} m/s" if v is not None else "")
                    + (", balancing" if balance is not None else ""))}
    if "theta_eq" in out:
        teq = out["theta_eq"].to_numpy()
        metrics["batch_offset"]["theta_eq_mean_over_S"] = float(np.mean(teq[qs])) \
            if qs.any() else None
        metrics["batch_offset"]["error_vs_theta_eq"] = (
            b_med - metrics["batch_offset"]["theta_eq_mean_over_S"]) if qs.any() else None
    metrics["read"] = grid.read
    metrics["partial"] = bool(grid.read.get("partial"))
    if grid.align:
        a = grid.align
        metrics["align"] = {
            "samples": a["n_samples"],
            "gaps": {k: len(c["gaps"]) for k, c in a["channels"].items() if c["gaps"]},
            "duplicates": {k: c["duplicates"] for k, c in a["channels"].items()
                           if c["duplicates"]},
            "out_of_order": {k: c["out_of_order"] for k, c in a["channels"].items()
                             if c["out_of_order"]},
            "alive_dropped": {k: r["dropped"] for k, r in a["alive"].items() if r["dropped"]},
            "unknown_ids": a.get("unknown_ids", {})}
    return Reanalysis(out, metrics, src)


def compare(out: pd.DataFrame, grid: Grid, src: Source) -> dict:
    """Agreement of the offline estimates with the online ones, the truth, the reference."""
    m: dict[str, Any] = {}
    th = out["theta_off"].to_numpy()
    pairs = [("theta_off", "ctl_theta_hat"), ("omega_off", "ctl_omega_hat"),
             ("bias_off", "ctl_bias_hat"), ("theta_o_off", "ctl_theta_o"),
             ("replay_theta_hat", "ctl_theta_hat"), ("replay_theta_o", "ctl_theta_o"),
             ("theta_fast", "theta_off"), ("theta_off", "theta"),
             ("ctl_theta_hat", "theta"), ("theta_acc", "theta"),
             ("theta_off", "ref_pitch"), ("theta_acc", "ref_pitch"),
             ("theta_o_off", "theta_eq"), ("ctl_theta_o", "theta_eq")]
    for a, b in pairs:
        if a in out and b in out:
            mask = grid.fresh.get(b, grid.fresh.get(a))
            m[f"{a}_vs_{b}"] = agreement(out[a].to_numpy(), out[b].to_numpy(), mask)
    if "ref_pitch" in out:
        r = out["ref_pitch"].to_numpy()
        ok = np.isfinite(r)
        m["ref_pitch_summary"] = {"min": float(np.nanmin(r)), "max": float(np.nanmax(r)),
                                  "samples_on_grid": int(ok.sum())}
        m["offline_pitch_mean"] = float(np.nanmean(th))
        m["acc_pitch_mean"] = float(np.nanmean(out["theta_acc"].to_numpy()))
    if "theta_eq" in out:
        t = out["t"].to_numpy()
        end = t >= t[-1] - 2.0
        to = out["theta_o_off"].to_numpy()
        teq = out["theta_eq"].to_numpy()
        m["identified_offset_end"] = {
            "theta_o_off": float(np.nanmean(to[end])),
            "theta_eq": float(np.nanmean(teq[end])),
            "error": float(np.nanmean(to[end]) - np.nanmean(teq[end]))}
    return m


# -------------------------------------------------------------------------- output


def _figures(out: pd.DataFrame, tmp: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    step = max(1, len(out) // 20000)
    d = out.iloc[::step]
    t = d["t"].to_numpy()
    deg = 180 / math.pi

    def overlay(name: str, height: float, ylabel: str, lines: tuple) -> str:
        """One figure of the present columns of ``lines`` (column, label, style), in deg."""
        fig, ax = plt.subplots(figsize=(9, height))
        for col, label, kw in lines:
            if col in d:
                ax.plot(t, d[col].to_numpy() * deg, label=label, **kw)
        ax.set_xlabel("t, s")
        ax.set_ylabel(ylabel)
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(tmp / name, dpi=110)
        plt.close(fig)
        return name

    return [
        overlay("pitch.png", 4, "pitch, deg", (
            ("theta_acc", "accelerometer only", {"alpha": 0.35, "lw": 0.6}),
            ("theta_off", "offline", {"lw": 1.2}),
            ("ctl_theta_hat", "online", {"ls": "--", "lw": 1.0}),
            ("theta", "truth", {"ls": ":", "lw": 1.0}),
            ("ref_pitch", "device Pitch", {"marker": ".", "ls": "none"}))),
        overlay("theta_o.png", 3.5, "balance offset, deg", (
            ("theta_o_off", "offline θ_o", {"lw": 1.2}),
            ("ctl_theta_o", "online θ_o", {"ls": "--"}),
            ("theta_eq", "truth θ_eq", {"ls": ":"}),
            ("batch_offset", "batch offset", {"ls": "-.", "lw": 0.8}))),
    ]


def _fmt(x: Any, scale: float = 1.0, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x * scale:.3g}{unit}"


def _report(res: Reanalysis, figs: list[str]) -> str:
    m = res.metrics
    ch = m["choices"]
    lines = [f"# Reanalysis of `{ch['log']}`", "",
             f"- kind: {ch['kind']}" + (" (the project's own log)" if ch["project_log"] else ""),
             f"- signal map: {ch['signal_map']}, DBC: {ch['dbc']}",
             f"- parameters: {ch['parameters']}", f"- u_I for the CoG identification: "
             f"{ch['u_I']}", f"- Kalman: {m['kalman'].get('method')}"]
    lines += [f"- {n}" for n in ch["notes"]]
    if m.get("partial"):
        lines.append(f"- **partial log**: {m['read'].get('broke_at')}")
    lines += ["", "| comparison | n | RMS | max abs | bias | bit-exact |",
              "| --- | ---: | ---: | ---: | ---: | --- |"]
    for k, v in m.items():
        if "_vs_" in k and isinstance(v, dict) and v.get("n"):
            lines.append(f"| {k} | {v['n']} | {v['rms']:.3g} | {v['max_abs']:.3g} | "
                         f"{v['bias']:.3g} | {'yes' if v['exact'] else 'no'} |")
    b = m["batch_offset"]
    lines += ["", f"Batch offset: {_fmt(b['median'], 180 / math.pi, '°')} "
              f"({b['formula']}; {b['samples']} samples)"
              + (", truth θ_eq over the same samples "
                 f"{_fmt(b.get('theta_eq_mean_over_S'), 180 / math.pi, '°')}"
                 if b.get("theta_eq_mean_over_S") is not None else "") + "."]
    if "identified_offset_end" in m:
        e = m["identified_offset_end"]
        lines.append("Identified θ_o over the last 2 s: "
                     f"{_fmt(e['theta_o_off'], 180 / math.pi, '°')}"
                     f" vs θ_eq {_fmt(e['theta_eq'], 180 / math.pi, '°')}.")
    lines.append("")
    lines += [f"![{f}]({f})" for f in figs]
    return "\n".join(lines) + "\n"


def write_outputs(res: Reanalysis, out: str | Path) -> Path:
    """Write ``reanalysis.parquet``, ``metrics.json``, ``report.md`` and figures into
    ``out``, atomically: a temporary directory beside it renamed at the end (an
    interruption leaves nothing under the final name)."""
    from scorpio.pipeline.sim.rundir import write_json

    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the output directory ({exc.strerror})") \
            from None
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        res.frame.to_parquet(tmp / "reanalysis.parquet", index=False)
        figs = _figures(res.frame, tmp)
        (tmp / "report.md").write_text(_report(res, figs))
        write_json(tmp / "metrics.json", res.metrics)
        if out.exists():
            trash = out.parent / f".{out.name}.old-{os.getpid()}"
            os.replace(out, trash)
            shutil.rmtree(trash, ignore_errors=True)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


__all__ = ["KF_KEYS", "Reanalysis", "Source", "agreement", "batch_offset", "build_grid",
           "compare", "parse_overrides", "reanalyze", "replay_cog", "replay_controller",
           "replay_kalman", "resolve_params", "resolve_source", "write_outputs"]
