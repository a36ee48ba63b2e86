"""Replay of the online estimators on a log: the parameters, the attitude filter, the ANC.

The online code (:mod:`scorpio.controllers`) is a deterministic function of the logged
measurements and commands, so running it again on them reproduces what ran online.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pandas as pd

from scorpio.config import Field, check_value
from scorpio.errors import ConfigError
from scorpio.pipeline.reanalysis.offline_kalman import run_fast, run_step, theta_acc

#: Ticks converted to Python floats at a time by the step-by-step replays.
REPLAY_BLOCK = 65536


def resolve_params(meta: Mapping[str, Any], overrides: Mapping[str, Any]
                   ) -> tuple[dict, str]:
    """The controller parameters to replay with, and where they came from.

    ``kf.KEY`` overrides ``kalman.KEY``, ``cog.KEY`` overrides ``cog.KEY``.
    """
    from scorpio.controllers.params import ANC_SCHEMA, load_params

    ctl = meta.get("controller") if isinstance(meta, Mapping) else None
    if isinstance(ctl, Mapping) and isinstance(ctl.get("params"), Mapping) \
            and "kalman" in ctl["params"]:
        params = copy.deepcopy(dict(ctl["params"]))
        where = f"the log's run metadata (controller {ctl.get('name', '?')!r})"
        missing = [t for t, v in load_params("anc").items() if t not in params]
        if missing:
            # a PID or LQR run logs its Kalman filter but no CoG identification: the
            # ANC's defaults fill the tables it lacks (a KeyError traceback before)
            defaults = load_params("anc")
            params.update({t: copy.deepcopy(defaults[t]) for t in missing})
            where += f" + {', '.join(missing)} from data/controllers/anc.toml"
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
