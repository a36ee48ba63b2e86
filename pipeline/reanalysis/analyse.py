"""The reanalysis of one log: :func:`reanalyze`, its result :class:`Reanalysis`, and the
agreement of the offline estimates with the online ones, the truth and the reference
(:func:`agreement_table`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scorpio.config import parse_assignments
from scorpio.errors import ConfigError, LogFormatError, PartialLogError
from scorpio.pipeline.reanalysis.axes import check_axes
from scorpio.pipeline.reanalysis.cog import (
    QS_OMEGA,
    QS_V,
    SETTLE_S,
    batch_offset,
    cog_at_period,
    replay_cog,
)
from scorpio.pipeline.reanalysis.offline_kalman import pitch_source
from scorpio.pipeline.reanalysis.replay import (
    replay_controller,
    replay_kalman,
    resolve_params,
    run_controller,
)
from scorpio.pipeline.reanalysis.source import (
    Grid,
    Source,
    build_grid,
    check_period,
    log_damage,
    log_events,
    resolve_source,
)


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
    """Result of :func:`reanalyze`: the table, the metrics and the run's events.

    ``events``: the scenario's events (release, push, payload, remote) with ``t`` on the
    frame's ``t`` axis (:func:`~scorpio.pipeline.reanalysis.source.log_events`); empty
    for a foreign log."""

    frame: pd.DataFrame
    metrics: dict
    source: Source
    events: list[dict] = field(default_factory=list)


def reanalyze(log: str | Path, dbc: str | Path | None = None,
              signal_map: str | Path | None = None,
              overrides: Sequence[str] | Mapping[str, Any] | None = None,
              progress: Callable[[str, int], None] | None = None,
              fast: bool = True, controller: bool = True,
              dt: float | None = None) -> Reanalysis:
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
        Replay the whole online ANC where the log allows it (at the controller's own
        period only: on a grid of another period the replay is skipped, and
        ``metrics["choices"]["controller_replay"]`` says why).
    dt : float, optional
        The grid's period, s (``--dt``); default the log's own rate
        (:func:`~scorpio.pipeline.reanalysis.source.median_period`; the project's logs:
        5 ms). Reported in ``metrics["grid"]``.

    The axis and sign check (:func:`~scorpio.pipeline.reanalysis.axes.check_axes`) runs
    on the grid; its findings are ``metrics["axes"]`` (JSON-ready, with their message).

    Returns
    -------
    Reanalysis
    """
    period_ns = None if dt is None else check_period(dt, None, "the log")
    src = resolve_source(log, dbc, signal_map)
    ov = parse_assignments(overrides)
    map_ov = {k[4:]: ov.pop(k) for k in list(ov) if k.startswith("map.")}  # signal map
    try:
        grid = build_grid(src, None if progress is None else (lambda n: progress("read", n)),
                          map_overrides=map_ov, period_ns=period_ns)
        f = grid.frame
        if len(f) == 0:
            raise LogFormatError(f"{src.path}: no samples")
        acc = pitch_source(f) or ("acc_x", "acc_z")  # or the accelerometer's angle
        for need in (*acc, "gyro_y"):
            if need not in f and src.kind == "can" and dbc is None:
                raise ConfigError(f"{src.path}: no frame of the project's bus "
                                  "(data/scorpio.dbc) carries the IMU; a foreign CAN log "
                                  "needs --dbc and --signal-map")
            if need not in f:
                raise ConfigError(f"{src.path}: the log has no channel {need!r} (the "
                                  "signal map must map it" + (
                                      ", or the accelerometer's angle as acc_pitch"
                                      if need != "gyro_y" else "") + ")")
    except (ConfigError, LogFormatError) as exc:
        # a log damaged so early that what is missing is missing because of the damage
        # ("topic '/imu' is not in the log", "needs --dbc") is a damaged log (exit 3,
        # the reader's reason, as `scorpio decode` says), not a usage error
        damage = log_damage(src.path, src.signal_map if src.kind == "csv" else None)
        if damage is None:
            raise
        raise PartialLogError(f"{src.path}: damaged log, {damage}; nothing usable was "
                              f"salvaged ({exc})") from None
    params, params_from = resolve_params(src.meta, ov)
    scen_meta = src.meta.get("scenario")
    scen = scen_meta if isinstance(scen_meta, Mapping) else {}
    delay = int(scen.get("delay_steps", 0) or 0)
    t = f["t"].to_numpy()
    # the filters step at the grid's period; the controller's own dt (the same float the
    # online code used) where the grid is at its period, so the project's logs replay
    # bit for bit
    ctl_dt = float(params["robot"]["dt"])
    same = grid.period_ns == int(round(ctl_dt * 1e9))
    grid_dt = ctl_dt if same else grid.dt
    kal, kinfo = replay_kalman(f, params, delay, fast=fast, dt=grid_dt)
    # the output's columns collected as arrays and made one frame at the end without a
    # copy (pd.DataFrame(copy=False): one block per column, which pyarrow also takes
    # without a copy): assigning them one by one copied each and consolidated the blocks
    # (~160 MiB more on an hour's log); the grid's float64 columns are shared, not copied
    cols: dict[str, np.ndarray] = {"timestamp_ns": f["timestamp_ns"].to_numpy(), "t": t}
    for c in ("acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right", "heading",
              "support", "v_target", "yaw_rate_target"):
        if c in f:
            cols[c] = f[c].to_numpy(dtype=np.float64)
    for k, v in kal.items():
        cols[k] = v
    balance = (f["support"].to_numpy() == 0) if "support" in f else None
    command = None
    if "v_target" in f or "yaw_rate_target" in f:
        vt = f["v_target"].to_numpy() if "v_target" in f else np.zeros(len(f))
        wt = f["yaw_rate_target"].to_numpy() if "yaw_rate_target" in f else np.zeros(len(f))
        command = (np.nan_to_num(vt) != 0.0) | (np.nan_to_num(wt) != 0.0)
    rep = None
    ctl_name, ctl_params = run_controller(src.meta)
    replay_why = "replayed at the controller's period"
    if not (controller and src.project and ctl_name is not None and ctl_params is not None):
        replay_why = "not replayed: " + ("not asked" if not controller else
                                         "no run metadata with the controller")
    elif not same:
        # the controller is a function of its ticks: on another grid its every time
        # constant would be off; replayed only where it ran
        replay_why = (f"not replayed: the grid is {grid.period_ns / 1e6:g} ms, the run's "
                      f"controller ran every {ctl_dt * 1e3:g} ms (--dt {ctl_dt:g} "
                      "replays it)")
        grid.notes.append(f"online controller {replay_why}")
    else:
        # the run's own controller, with the --set overrides of the sections it has
        rep = replay_controller(f, ctl_name, {k: params[k] for k in ctl_params}, delay,
                                None if progress is None
                                else (lambda n: progress("replay", n)))
    if rep is not None:
        for k, v in rep.items():
            cols[f"replay_{k}"] = v
    # CoG identification: u_I logged > replayed > pitch only
    if "ctl_u_I" in f:
        u_i, ui_from = f["ctl_u_I"].to_numpy(), "logged ctl_u_I"
    elif rep is not None and "u_I" in rep:
        u_i, ui_from = rep["u_I"], "u_I of the replayed online controller"
    else:
        u_i, ui_from = None, ("none in the log: pitch only (u_I := d0 (theta - theta_o), "
                              "theta_Sigma = window mean of the pitch)")
    cog_params = params
    if not same:
        cog_params = {**params, "cog": cog_at_period(params["cog"], ctl_dt, grid_dt)}
        grid.notes.append(f"CoG identification at the grid's {grid_dt * 1e3:g} ms: window "
                          f"{cog_params['cog']['window']} samples, c0, h_max, mu scaled to "
                          f"the same time constants as at {ctl_dt * 1e3:g} ms")
    theta_o = replay_cog(kal["theta_off"], u_i, cog_params, balance, command)
    cols["theta_o_off"] = theta_o
    if u_i is not None:
        cols["u_I"] = u_i
    v_hat: np.ndarray | None = None
    for name in ("ctl_v_hat",):
        if name in f:
            v_hat = f[name].to_numpy()
    if v_hat is None and rep is not None:
        v_hat = rep.get("v_hat")
    b_med, b_mean, qs = batch_offset(kal["theta_off"], kal["omega_off"], t, v_hat, balance)
    cols["quasi_static"] = qs
    cols["batch_offset"] = np.full(len(t), b_med)
    for c in f.columns:
        if c.startswith("ctl_") or c in ("theta", "omega", "theta_eq", "ref_pitch",
                                          "ref_roll", "v", "fallen"):
            if c not in cols:
                cols[c] = f[c].to_numpy(dtype=np.float64)
    out = pd.DataFrame(cols, copy=False)
    del cols
    metrics = agreement_table(out, grid, src)
    events, events_from = log_events(src, f)
    metrics["choices"] = {"log": str(src.path), "kind": src.kind, "project_log": src.project,
                          "signal_map": str(src.signal_map) if src.signal_map else None,
                          "dbc": str(src.dbc) if src.dbc else None,
                          "parameters": params_from, "kalman": params["kalman"],
                          "cog": cog_params.get("cog"), "u_I": ui_from,
                          "controller_replay": replay_why,
                          "events": events_from, "notes": src.notes + grid.notes}
    metrics["events"] = events
    metrics["grid"] = {"period_s": grid.dt, "from": grid.period_from}
    metrics["axes"] = [a.to_dict() for a in check_axes(f, grid.dt)]
    metrics["kalman"] = kinfo
    metrics["batch_offset"] = {
        "median": b_med, "mean": b_mean, "samples": int(qs.sum()),
        "formula": (f"median of offline theta over t >= {SETTLE_S} s, |omega| < "
                    f"{QS_OMEGA} rad/s" + (f", |v| < {QS_V} m/s" if v_hat is not None else "")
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
    return Reanalysis(out, metrics, src, events)


def agreement_table(out: pd.DataFrame, grid: Grid, src: Source) -> dict:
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
