"""``scorpio identify``: the whole identification of one log, its outputs and the
closed-loop validation of the identified plant.

Outputs (written into a temporary directory renamed to ``DIR`` at the end, so an
interruption leaves nothing under the final name):

- ``identified.toml`` — an FMU parameter file (``[plant]``) for ``scorpio simulate
  --plant`` and batch specs' ``plant = "FILE"``; a parameter the log cannot determine
  keeps its nominal value there, with a comment saying so;
- ``identify.json`` — everything below, for scripts;
- ``report.md`` and ``report.html`` — the parameter table with intervals, the fit per
  channel (NRMSE), identifiability, the figures (fit, residuals, correlation matrix).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.errors import ConfigError
from scorpio.fmu.variables import default_parameters, variables_by_name
from scorpio.pipeline.identify import axle
from scorpio.pipeline.identify import fit as fitmod
from scorpio.pipeline.identify.experiment import INPUTS, Experiment, load_experiment
from scorpio.pipeline.identify.model import DEFAULT_FREE, FITTABLE
from scorpio.pipeline.metrics import display_unit_of
from scorpio.pipeline.output import atomic_dir, embedded_png

UNITS = {n: v.unit for n, v in variables_by_name().items()} | {
    n: u for n, (_, u) in axle.DRIVE.items()}
#: What each fitted parameter is called in the report.
LABELS = {"imu_pitch_offset": "balance offset β − α (IMU frame)"}


def parse_known(items: Sequence[str]) -> dict[str, float]:
    """``["M=175,h_imu=0.5", "r=0.19"]`` -> ``{"M": 175.0, ...}``, FMU parameter names.

    Each value is checked like a plant file's (:func:`scorpio.pipeline.sim.scenario`'s
    plant check: a parameter of ``fmu/variables.toml``, its type, finite, inside its
    physical ``min``/``max``), so ``--known M=0`` is refused as ``plant.M = 0`` is. The
    same name given twice with two different values is an error (which one did the user
    mean?); given twice with one value it is accepted.

    Raises
    ------
    ConfigError
        Naming the item as typed (``--known M=1e400: ...``).
    """
    from scorpio.config import parse_assignment
    from scorpio.pipeline.sim.scenario import _validate_plant

    out: dict[str, float] = {}
    for item in items:
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                raise ConfigError(f"--known {part!r}: expected NAME=VALUE (e.g. M=175)")
            k, v = parse_assignment(part, source="--known")
            # the one check of plant values (names, types, finite, physical range)
            value = float(_validate_plant({k: v}, f"--known {part}")[k])
            if k in out and out[k] != value:
                raise ConfigError(f"--known {k}: given twice with different values "
                                  f"({out[k]:g} and {value:g})")
            out[k] = value
    return out


def choose_free(free: Sequence[str], known: Mapping[str, float],
                input: str = "current") -> list[str]:
    """The fitted parameters: the defaults of ``input``, plus ``--free`` names, minus
    ``--known``.

    A name both in ``--free`` and ``--known`` is an error (fitted or known, not both).
    ``--input torque``: ``K_m`` is no parameter (the torque is logged); a wheel command:
    :data:`.axle.FREE` (the body's ``L``, ``J_p``, the drive's gain and lag, the balance
    offset)."""
    if input not in INPUTS:
        raise ConfigError(f"--input {input}: expected one of {', '.join(INPUTS)}")
    fittable = list(axle.FREE) if input in axle.COMMANDS else [
        n for n in FITTABLE if not (input == "torque" and n == "K_m")]
    defaults = axle.FREE if input in axle.COMMANDS else DEFAULT_FREE
    if input == "torque" and "K_m" in known:
        raise ConfigError("--known K_m with --input torque: the logged torque already "
                          "holds K_m i")
    for n in free:
        if n not in fittable:
            raise ConfigError(f"--free {n}: not a parameter the identification fits with "
                              f"--input {input} (one of {', '.join(fittable)})")
        if n in known:
            raise ConfigError(f"--free {n} and --known {n}={known[n]:g}: a parameter is "
                              "either fitted or known, not both")
    out = [n for n in fittable if (n in defaults or n in free) and n not in known]
    if not out:
        raise ConfigError("--known: every fittable parameter is known: nothing to fit")
    return out


def _nrmse(pred: np.ndarray, meas: np.ndarray) -> float:
    ok = np.isfinite(pred) & np.isfinite(meas)
    s = float(np.std(meas[ok]))
    return float(np.sqrt(np.mean((pred[ok] - meas[ok]) ** 2)) / s) if s > 0 else math.nan


def channel_fit(exp: Experiment, fit: fitmod.OutputErrorFit, beta: float) -> dict:
    """NRMSE (RMS error over the logged signal's standard deviation) per channel."""
    win, pred = fit.windows, fit.pred
    idx = win.start[:, None] + np.arange(win.n)[None, :]
    out = {c: _nrmse(pred[c], win.meas[c]) for c in win.channels}
    out["pitch rate"] = out.pop("gyro")
    out["encoder angle"] = out.pop("enc")
    wheel_meas = np.gradient(win.meas["enc"], exp.dt, axis=1)
    wheel_pred = np.gradient(pred["enc"], exp.dt, axis=1)
    out["wheel speed"] = _nrmse(wheel_pred, wheel_meas)
    out["pitch (vs Kalman)"] = _nrmse(pred["theta"] + beta, exp.theta_kf[idx])
    if "theta" in exp.truth:
        out["pitch (vs truth)"] = _nrmse(pred["theta"], exp.truth["theta"][idx])
    return out


def identify(log: str | Path, dbc: str | Path | None = None,
             signal_map: str | Path | None = None, known: Mapping[str, float] | None = None,
             free: Sequence[str] = (), window_s: float | None = None, n_boot: int = 200,
             solver: str = "block", progress: Callable[[str], None] | None = None,
             input: str = "current", holdout: float | None = None,
             dt: float | None = None) -> dict:
    """Identify the plant from ``log`` (see :mod:`scorpio.pipeline.identify.fit`).

    Parameters
    ----------
    log : path
        Any log the pipeline reads.
    known : mapping, optional
        FMU parameters known (fixed at these values; default: ``fmu/variables.toml``).
    free : sequence of str
        Parameters to fit besides the defaults (``M``).
    window_s : float, optional
        Output-error window, s (:func:`~.fit.check_window`: in [0.2, 1.5] s and at most
        half the usable log). None: 1 s, or for a wheel command
        :func:`.axle.default_window` (a small robot falls faster).
    progress : callable, optional
        ``progress(stage)`` as each stage starts (the CLI prints one line per stage).
    input : str
        What drives the plant (``--input``, :data:`~.experiment.INPUTS`): the motor
        currents (the default), the motor torques, or the wheels' speed or acceleration
        command (:mod:`.axle`).
    holdout : float, optional
        Fit on the first ``1 − holdout`` of the usable log and report the prediction
        error on the rest (:func:`holdout_check`); None: fit on all of it.
    dt : float, optional
        The grid's period, s (``--dt``); None: the log's own rate.

    Returns
    -------
    dict
        What ``identify.json`` holds, plus the experiment and fit objects under ``_``.
    """
    say = progress or (lambda stage: None)
    t0 = time.perf_counter()
    known = dict(known or {})
    base = {k: v for k, v in default_parameters().items()}
    base.update(known)
    names = choose_free(free, known, input)
    wheel = input in axle.COMMANDS
    if wheel:
        base.update({n: v for n, (v, _) in axle.DRIVE.items()})
    if input == "torque":
        base["K_m"] = 1.0  # the logged torque is K_m i: the "current" in N.m
    check_holdout(holdout)
    auto_window = window_s is None
    if auto_window:
        window_s = 1.0
    fitmod.check_window(window_s)
    say(f"reading {log}")
    exp = load_experiment(log, dbc, signal_map, plant=base, input=input, dt=dt)
    held = None
    if holdout is not None:
        exp, held = split_holdout(exp, holdout)
    fitmod.check_window(window_s, exp)
    t_read = time.perf_counter() - t0
    say(f"equation error ({int(exp.usable.sum()) * exp.dt:.1f} s usable)")
    try:
        ee = (axle.equation_error if wheel else fitmod.equation_error)(exp, base, names)
        if wheel and auto_window:
            window_s = axle.default_window({**base, **ee["params"]})
            fitmod.check_window(window_s, exp)
        n_win = int(exp.usable.sum() * exp.dt // window_s)
        say(f"output error (about {n_win} windows of {window_s:g} s, at most 30 iterations)")
        fit = fitmod.output_error(exp, ee["params"], base, names, window_s=window_s,
                                  solver=solver)
        say(f"uncertainty (bootstrap, {n_boot} resamples) and identifiability")
        unc = fitmod.uncertainty(fit, n_boot=n_boot)
        idn = fitmod.identifiability(fit, base, exp.dt, unc["sigma2"])
    except ConfigError:
        raise
    except (np.linalg.LinAlgError, ValueError) as exc:
        # physical but extreme --known values (inside the table's wide ranges) can make
        # the model's matrices singular or its prediction overflow: the user's input,
        # said on one line, not a traceback
        given = ", ".join(f"{k}={v:g}" for k, v in known.items()) or "none"
        # a wrong sign in the map is the likeliest cause where the axis check found one
        axes = "; ".join(a.message() for a in exp.axis_findings)
        raise ConfigError(f"{exp.path}: the fit failed ({type(exc).__name__}: {exc}); "
                          f"--known values: {given}"
                          + (f"; axis check: {axes}" if axes else "")) from None
    params = {}
    for n in names:
        # the Fisher matrix's verdict, and the calibrated interval actually reported
        # agreeing (the error bars decide, not whether the fit stopped on its limit)
        calibrated = unc["se"][n] <= fitmod.SE_LIMIT * fit.windows.scales[n]
        if n == "imu_pitch_offset":
            ok = idn["balance_offset"]["identifiable"] and calibrated
        else:
            ok = idn["parameters"][n]["identifiable"] and calibrated
        params[n] = {"value": fit.params[n], "nominal": float(base[n]),
                     "se": unc["se"][n], "se_jacobian": unc["se_jac"][n],
                     "se_bootstrap": unc["se_boot"][n], "se_newey_west": unc["se_hac"][n],
                     "ci95": [unc["lo"][n], unc["hi"][n]],
                     "unit": UNITS.get(n, ""), "identifiable": bool(ok),
                     "equation_error": ee["params"][n]}
    bias = fit.locals[:, 4]
    beta = fit.params.get("imu_pitch_offset", base["imu_pitch_offset"])
    result = {
        "log": str(exp.path),
        "partial": exp.partial,
        "notes": exp.notes,
        # the axis and sign check (pipeline/reanalysis/axes.py): a wrong sign found here
        # makes every parameter wrong, so it is reported before them
        "axis_findings": [a.to_dict() for a in exp.axis_findings],
        "known": {k: base[k] for k in KNOWN[input] if k not in names},
        "known_from_user": known,
        "free": names,
        "method": {"grid": {"period_s": exp.dt, "from": exp.period_from},
                   "window_s": window_s, "windows": len(fit.windows.start),
                   "solver": solver, "iterations": fit.nfev, "status": fit.status,
                   "converged": fit.converged,
                   "residual_correlation_times": fit.correlation_times,
                   "samples_used": int(len(fit.windows.start) * fit.windows.n),
                   "samples_usable": int(exp.usable.sum()),
                   "noise_sigma": fit.windows.sigma, "residual_variance": unc["sigma2"],
                   "interval": {"quantile": unc["quantile"], "newey_west_lag": unc["hac_lag"],
                                "rule": "value +- t(0.975, windows - 1) x the largest of "
                                        "the Jacobian's, the bootstrap's and the Newey-West "
                                        "sandwich's standard errors"},
                   "equation_error_rows": ee["rows"], "bootstrap": n_boot,
                   # today's identify.json of a current-driven log stays byte-identical
                   **({} if input == "current" else {"input": input})},
        "parameters": params,
        "gyro_bias": {"first_window": float(bias[0]), "mean": float(np.mean(bias)),
                      "min": float(np.min(bias)), "max": float(np.max(bias)), "unit": "rad/s"},
        "correlation": {"names": names, "matrix": unc["corr"]},
        "identifiability": idn,
        "fit": channel_fit(exp, fit, beta),
        "time": {"read_s": t_read, "output_error_s": fit.wall_s,
                 "total_s": time.perf_counter() - t0},
    }
    if wheel:
        # the combination the log determines without M: the effective pendulum length
        # about the axle K_theta/(M L) (docs/identification.md)
        P = {**base, **fit.params}
        result["reduced"] = {"pendulum_length": (P["J_p"] + P["M"] * P["L"] ** 2)
                             / (P["M"] * P["L"]), "unit": "m"}
    if held is not None:
        say(f"holdout: prediction on the last {holdout:g} of the log")
        result["holdout"] = holdout_check(fit, held, base, holdout)
    result["_"] = {"exp": exp, "fit": fit, "base": base}
    return result


#: The known parameters reported, per input.
KNOWN = {"current": ("M", "m", "r", "J_W", "h_imu", "h_F", "g", "tau_i", "enc_cpr"),
         "torque": ("M", "m", "r", "J_W", "h_imu", "h_F", "g", "enc_cpr"),
         "wheel_velocity": ("M", "m", "r", "J_W", "h_imu", "g", "enc_cpr"),
         "wheel_acceleration": ("M", "m", "r", "J_W", "h_imu", "g", "enc_cpr")}
#: ``--holdout``'s range: at least a tenth of the log to predict, at least half to fit.
HOLDOUT_RANGE = (0.1, 0.5)


def check_holdout(holdout: float | None) -> None:
    """Refuse a ``--holdout`` fraction outside :data:`HOLDOUT_RANGE`.

    Raises
    ------
    ConfigError
        ``--holdout 0.9: expected 0.1 to 0.5 ...``.
    """
    if holdout is None:
        return
    lo, hi = HOLDOUT_RANGE
    if not (math.isfinite(holdout) and lo <= holdout <= hi):
        raise ConfigError(f"--holdout {holdout:g}: expected {lo:g} to {hi:g} (the last part "
                          "of the usable log that is predicted, not fitted)")


def split_holdout(exp: Experiment, holdout: float) -> tuple[Experiment, Experiment]:
    """The experiment cut in two at the usable sample ``1 − holdout`` of the way: the
    first part to fit, the last to predict (the same arrays, complementary ``usable``)."""
    from dataclasses import replace

    idx = np.flatnonzero(exp.usable)
    cut = int(idx[int(round((1.0 - holdout) * (len(idx) - 1)))])
    fit_part = exp.usable.copy()
    fit_part[cut:] = False
    held = exp.usable.copy()
    held[:cut] = False
    return replace(exp, usable=fit_part), replace(exp, usable=held)


def holdout_check(fit: fitmod.OutputErrorFit, held: Experiment, base: Mapping[str, float],
                  holdout: float) -> dict:
    """The identified model's prediction on the held-out part of the log.

    The parameters are those fitted on the first part, held fixed; the held-out part is
    cut into windows of the same length, each window's initial state (and gyro bias)
    alone fitted to its own samples (the open-loop plant is unstable, it cannot be
    predicted from one state over seconds), and the NRMSE of each channel reported
    beside the fit's own (a model that fits its data but not new data shows here).
    """
    win0 = fit.windows
    window_s = win0.n * held.dt
    p = {**base, **fit.params}
    try:
        win = fitmod.make_windows(held, window_s, p, win0.scales)
    except ConfigError:
        return {"fraction": holdout, "windows": 0,
                "note": f"fewer than two {window_s:g} s windows in the held-out part"}
    win.sigma = dict(win0.sigma)  # the fit's noise weights (incl. its correlation times)
    loc0 = fitmod.initial_locals(held, win, p)
    z0 = (loc0 / win.local_scale).ravel()
    lo = np.full(len(z0), -np.inf)
    z, _r, _it, msg = fitmod._block_lm(z0, [], p, win, held.dt, lo, 30)
    _, loc = fitmod._unpack(z, [], len(win.start), p, win)
    pred = fitmod._simulate(p, 0.0, loc, win, held.dt)
    nr = {c: _nrmse(pred[c], win.meas[c]) for c in win.channels}
    own = {c: _nrmse(fit.pred[c], win0.meas[c]) for c in win0.channels}
    return {"fraction": holdout, "windows": int(len(win.start)),
            "samples": int(len(win.start) * win.n), "nrmse": nr, "nrmse_fit": own,
            "status": msg}


def identified_plant(result: Mapping[str, Any]) -> dict[str, float]:
    """The FMU parameters of ``identified.toml``: fitted values where identifiable, the
    nominal ones elsewhere; the first window's gyro bias as ``gyro_bias0``."""
    out = {}
    wheel = result["method"].get("input") in axle.COMMANDS
    for n, p in result["parameters"].items():
        if n in axle.DRIVE:
            continue  # the drive's gain and lag are no FMU parameters (in a comment)
        if wheel and not p["identifiable"] and n != "imu_pitch_offset":
            # the nominal is Scorpio's (J_p 25.5 kg m² for a 1 kg robot): no value is
            # better than a confidently wrong one (a comment in identified.toml says so)
            continue
        out[n] = p["value"] if p["identifiable"] else p["nominal"]
    for k, v in result["known_from_user"].items():
        out.setdefault(k, v)
    out["gyro_bias0"] = result["gyro_bias"]["first_window"]
    return out


def _toml(result: Mapping[str, Any]) -> str:
    plant = identified_plant(result)
    lines = ["# Plant parameters identified by `scorpio identify` (docs/identification.md)",
             f"# from {result['log']}",
             "# Use with: scorpio simulate SCENARIO --plant identified.toml, or plant = "
             "\"identified.toml\" in a batch spec.",
             "# imu_pitch_offset holds the balance point as the IMU sees it (beta - alpha):",
             "# with the CoG on the body axis (no payload) the FMU then balances where the",
             "# robot did.", "", "[plant]"]
    for n, v in plant.items():
        p = result["parameters"].get(n)
        if p is None:
            note = "known (--known)" if n in result["known_from_user"] else \
                "first window's gyro bias, rad/s"
        elif p["identifiable"]:
            note = f"+- {1.96 * p['se']:.3g} (95 %) {p['unit']}"
        else:
            note = f"NOT IDENTIFIABLE from this log: nominal kept (fit gave {p['value']:.6g})"
        lines.append(f"{n} = {v!r}  # {note}")
    for n, p in result["parameters"].items():
        if n not in plant and n not in axle.DRIVE:
            lines.append(f"# {n} NOT IDENTIFIABLE from this log (fit gave {p['value']:.6g} "
                         f"{p['unit']}): not written, the FMU's nominal is another robot's")
    for n in axle.DRIVE:
        if n in result["parameters"]:
            p = result["parameters"][n]
            lines.append(f"# drive (not an FMU parameter): {n} = {p['value']:.6g} {p['unit']}"
                         f" +- {1.96 * p['se']:.3g} (95 %)"
                         + ("" if p["identifiable"] else ", NOT IDENTIFIABLE"))
    return "\n".join(lines) + "\n"


def _figures(result: Mapping[str, Any], tmp: Path) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fit: fitmod.OutputErrorFit = result["_"]["fit"]
    exp: Experiment = result["_"]["exp"]
    win = fit.windows
    t = exp.t[win.start[:, None] + np.arange(win.n)[None, :]]
    show = slice(0, min(len(win.start), 10))
    labels = {"acc_x": "a_x, m/s²", "acc_z": "a_z, m/s²", "gyro": "pitch rate, rad/s",
              "acc_pitch": "accelerometer angle, rad",
              "enc": "wheel angle rel. body, rad"}
    figs = []

    def channels_figure(name: str, title: str, height: float, draw) -> None:
        """One panel per channel, ``draw(ax, channel)``; saved as ``name``."""
        fig, axes = plt.subplots(len(win.channels), 1, figsize=(10, height), sharex=True)
        for ax, c in zip(axes, win.channels, strict=True):
            draw(ax, c)
            ax.grid(alpha=0.3)
        if axes[0].get_legend_handles_labels()[0]:
            axes[0].legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("t, s")
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(tmp / name, dpi=100)
        plt.close(fig)
        figs.append((name, title))

    def draw_fit(ax, c: str) -> None:
        for w in range(*show.indices(len(win.start))):
            ax.plot(t[w], win.meas[c][w], color="0.6", lw=0.6,
                    label="log" if w == 0 else None)
            ax.plot(t[w], fit.pred[c][w], color="C0", lw=1.0,
                    label="identified model (window re-started)" if w == 0 else None)
        ax.set_ylabel(labels[c])

    def draw_residual(ax, c: str) -> None:
        ax.plot(t.ravel(), (fit.pred[c] - win.meas[c]).ravel(), ".", ms=1, color="C3")
        ax.set_ylabel(f"{c} residual")

    channels_figure("fit.png", "Fit per channel: log and identified model, window by window",
                    9, draw_fit)
    channels_figure("residuals.png", "Residuals (model − log) per channel", 8, draw_residual)
    names = result["correlation"]["names"]
    C = np.asarray(result["correlation"]["matrix"])
    fig, ax = plt.subplots(figsize=(6, 5))
    im = ax.imshow(C, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
    ax.set_yticks(range(len(names)), names)
    for i in range(len(names)):
        for j in range(len(names)):
            ax.text(j, i, f"{C[i, j]:.2f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im)
    ax.set_title("Correlation matrix of the estimates")
    fig.tight_layout()
    fig.savefig(tmp / "correlation.png", dpi=100)
    plt.close(fig)
    figs.append(("correlation.png", "Correlation matrix of the estimates"))
    return figs


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def report_markdown(result: Mapping[str, Any], figs: Sequence[tuple[str, str]]) -> str:
    """``report.md``."""
    m = result["method"]
    lines = [f"# Identification of `{result['log']}`", ""]
    if result["partial"]:
        lines += [f"**Damaged log** ({result['partial']}): identified from the part read "
                  "before the damage.", ""]
    for a in result.get("axis_findings", ()):
        lines += [f"**Axis check:** {a['message']} — every parameter below rests on the "
                  "map as it is.", ""]
    g = m["grid"]
    lines += [f"- input: {m.get('input', 'current')}; grid {g['period_s'] * 1e3:g} ms "
              f"({g['from']})",
              f"- 95 % intervals: ± t(0.975, windows − 1) = {m['interval']['quantile']:.3g} × "
              "the largest of the Jacobian's, the bootstrap's and the Newey–West standard "
              "errors"]
    lines += [f"- fitted: {', '.join(result['free'])}; known: "
              + ", ".join(f"{k} = {v:g}" for k, v in result["known"].items()),
              f"- {m['windows']} windows of {m['window_s']:g} s ({m['samples_used']} of "
              f"{m['samples_usable']} usable samples), {m['solver']} solver, "
              f"{m['iterations']} iterations: {m['status']}",
              f"- residual variance {m['residual_variance']:.3g} (1 = the channels' noise)"]
    lines += [f"- {n}" for n in result["notes"]]
    lines += ["", "## Parameters", "",
              "| parameter | value | SE | 95 % interval | nominal | identifiable |",
              "| --- | ---: | ---: | --- | ---: | --- |"]
    for n, p in result["parameters"].items():
        # angles in degrees for a person (metrics.display_unit_of); identify.json and
        # identified.toml keep the FMU's SI units
        unit, k = display_unit_of(p["unit"])
        lines.append(f"| {LABELS.get(n, n)} ({unit}) | {_fmt(p['value'] * k)} | "
                     f"{p['se'] * k:.3g} | [{_fmt(p['ci95'][0] * k)}, "
                     f"{_fmt(p['ci95'][1] * k)}] | {_fmt(p['nominal'] * k)} | "
                     f"{'yes' if p['identifiable'] else '**no**'} |")
    gb = result["gyro_bias"]
    unit, k = display_unit_of(gb.get("unit", "rad/s"))
    lines += ["", f"Gyro bias (per window): first {gb['first_window'] * k:.5f} {unit}, mean "
              f"{gb['mean'] * k:.5f}, range [{gb['min'] * k:.5f}, {gb['max'] * k:.5f}].", "",
              "SE: the largest of the Jacobian's, the bootstrap's over windows "
              f"({m['bootstrap']} resamples) and the Newey–West sandwich's"
              + (f", × {axle.SE_FACTOR:g} for a wheel command (measured coverage)"
                 if m.get("input") in axle.COMMANDS else "")
              + "; all are in `identify.json`.", "",
              "## Identifiability", ""]
    idn = result["identifiability"]
    if not idn["converged"]:
        lines += ["The fit ended on its iteration limit: the cost is flat along some "
                  "direction (too little excitation), so **no parameter is determined** by "
                  "this log; the values above are where the search stopped.", ""]
    for n, v in idn["parameters"].items():
        what = "mounting offset β alone" if n == "imu_pitch_offset" else (
            "CoG angle α alone" if n == "alpha" else n)
        lines.append(f"- {what}: scaled SE {v['scaled_se']:.3g} — "
                     + ("identifiable" if v["identifiable"] else "**not identifiable**"))
    if "balance_offset" in idn:
        b = idn["balance_offset"]
        lines.append(f"- balance offset β − α: {b['value']:.6g} rad ± {b['se']:.2g} — "
                     + ("identifiable" if b["identifiable"] else "**not identifiable**"))
    for c in idn["combinations"]:
        comb = " ".join(f"{v:+.3f}·{k}" for k, v in c["components"].items())
        lines.append(f"- identifiable combination (scaled): {comb} (scaled SE "
                     f"{c['scaled_se']:.2g})")
    scales = ", ".join(f"{k} {v:g}" for k, v in idn["scales"].items())
    lines += ["", f"(scaled: divided by {scales}; not identifiable = scaled SE > "
              f"{idn['limit']})", "",
              "## Fit per channel (NRMSE)", "", "| channel | NRMSE |", "| --- | ---: |"]
    lines += [f"| {k} | {v:.4f} |" for k, v in result["fit"].items()]
    if "holdout" in result:
        h = result["holdout"]
        lines += ["", f"## Hold-out check (the last {h['fraction']:g} of the log, not fitted)",
                  ""]
        if h.get("windows"):
            lines += ["| channel | NRMSE held out | NRMSE fitted part |", "| --- | ---: | ---: |"]
            lines += [f"| {c} | {v:.4f} | {h['nrmse_fit'].get(c, math.nan):.4f} |"
                      for c, v in h["nrmse"].items()]
        else:
            lines.append(h["note"])
    if "validation" in result:
        v = result["validation"]
        lines += ["", "## Closed-loop validation", "",
                  f"Scenario `{v['scenario']}`, controller `{v['controller']}`, seed "
                  f"{v['seed']}; compared with the log's {v['pitch_from']} pitch and "
                  f"{v['x_from']} displacement.", "",
                  "| plant | pitch NRMSE | displacement NRMSE | fell |",
                  "| --- | ---: | ---: | --- |"]
        for k in ("identified", "nominal"):
            r = v[k]
            lines.append(f"| {k} | {r['pitch_nrmse']:.4f} | {r['x_nrmse']:.4f} | "
                         f"{'yes' if r['fell'] else 'no'} |")
        lines.append("")
        if v["pitch_ratio"] is None:
            lines.append(f"Pitch NRMSE ratio identified/nominal: {v['pitch_ratio_note']}.")
        else:
            lines.append(f"Pitch NRMSE ratio identified/nominal: {v['pitch_ratio']:.3f}.")
    lines.append("")
    for f, title in figs:
        lines += [f"### {title}", "", f"![{title}]({f})", ""]
    return "\n".join(lines)


def report_html(md: str, tmp: Path, figs: Sequence[tuple[str, str]]) -> str:
    """``report.html``: the Markdown's text and tables as HTML, the figures embedded."""
    import html

    out = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>scorpio identify</title>"
           "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
           "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
           "</style></head><body>"]
    table: list[str] = []

    def flush() -> None:
        if table:
            rows = [r.strip("|").split("|") for r in table if not set(r) <= set("|-: ")]
            out.append("<table>" + "".join(
                "<tr>" + "".join(f"<{'th' if i == 0 else 'td'}>{html.escape(c.strip())}"
                                 f"</{'th' if i == 0 else 'td'}>" for c in r) + "</tr>"
                for i, r in enumerate(rows)) + "</table>")
            table.clear()

    figmap = dict(figs)
    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if line.startswith("!["):
            name = line[line.rindex("(") + 1:-1]
            out.append(embedded_png(tmp / name, figmap.get(name, name)))
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("- "):
            out.append(f"<li>{html.escape(line[2:])}</li>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    flush()
    out.append("</body></html>")
    return "\n".join(out)


#: Keys of a result holding wall-clock times (``time``: read, output error, total;
#: ``validation.time_s``): kept in memory for the CLI's last line and the benchmark,
#: never written, so that ``identify.json`` is byte-identical between identical runs.
WALL_CLOCK = frozenset({"time", "time_s"})


def jsonable(x: Any) -> Any:
    """What ``identify.json`` holds of an :func:`identify` result: plain JSON values
    (NaN as None), without the experiment and fit objects under ``_`` and without the
    wall-clock times (:data:`WALL_CLOCK`)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items() if k != "_" and k not in WALL_CLOCK}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_outputs(result: Mapping[str, Any], out: str | Path) -> Path:
    """Write ``identified.toml``, ``identify.json``, ``report.md``, ``report.html`` and
    the figures into ``out`` (a temporary directory beside it, renamed at the end)."""
    # the output policy and atomic replacement of every command (pipeline/output.py):
    # a directory scorpio did not write is refused, never replaced
    with atomic_dir(Path(out), command="identify") as tmp:
        (tmp / "identified.toml").write_text(_toml(result))
        figs = _figures(result, tmp)
        md = report_markdown(result, figs)
        (tmp / "report.md").write_text(md)
        (tmp / "report.html").write_text(report_html(md, tmp, figs))
        (tmp / "identify.json").write_text(json.dumps(jsonable(result), indent=2) + "\n")
    return out


# ------------------------------------------------------------------------- validation


def _controller(meta: Mapping[str, Any], name: str | None):
    """The run's controller with its logged parameters, or ``name`` with its defaults."""
    from scorpio.controllers import make_controller

    if name:
        return make_controller(name), name, "data/controllers"
    ctl = meta.get("controller") if isinstance(meta, Mapping) else None
    if not isinstance(ctl, Mapping) or not isinstance(ctl.get("params"), Mapping):
        raise ConfigError("--validate: the log has no run metadata with the controller's "
                          "parameters (run.json): give --controller NAME")
    cname = ctl.get("name", "anc")
    from scorpio.controllers import CONTROLLERS, controller_class

    if cname not in CONTROLLERS:  # the one table of controller names (controllers/__init__)
        raise ConfigError(f"--validate: the log's controller {cname!r} is unknown: give "
                          "--controller NAME")
    return (controller_class(cname)(dict(ctl["params"])), cname,
            "the run's parameters (run.json)")


def validate(result: dict, controller: str | None = None,
             progress: Callable[[str], None] | None = None) -> dict:
    """Re-run the logged experiment closed loop with the identified and the nominal plant.

    The scenario (and seed: the same sensor-noise sequence) are the run's (``run.json``);
    the controller is the run's with its logged parameters, or ``controller``. Returns
    the pitch and displacement NRMSE of each against the log, and the time spent.
    """
    from scorpio.pipeline.sim.runner import simulate

    exp: Experiment = result["_"]["exp"]
    meta = exp.meta
    scen = meta.get("scenario") if isinstance(meta, Mapping) else None
    if not isinstance(scen, Mapping):
        raise ConfigError(f"{exp.path}: --validate needs the run's scenario (run.json "
                          "beside the log)")
    seed = int(meta.get("seed", 0))
    n = len(exp.t)
    log_pitch, pitch_from = (exp.truth["theta"], "true") if "theta" in exp.truth else (
        exp.theta_kf, "Kalman-estimated")
    if "x" in exp.truth:
        log_x, x_from = exp.truth["x"], "true"
    else:
        log_x = result["_"]["base"]["r"] * (exp.enc + np.nan_to_num(exp.theta_kf))
        x_from = "encoder-derived"
    plant = identified_plant(result)
    t0 = time.perf_counter()
    out: dict[str, Any] = {"scenario": meta.get("scenario_name", "?"), "seed": seed,
                           "pitch_from": pitch_from, "x_from": x_from}
    for label, table in (("identified", plant), ("nominal", {})):
        if progress:
            progress(f"validation: closed-loop run with the {label} plant")
        ctl, cname, ctl_from = _controller(meta, controller)
        sc = {**dict(scen), "plant": dict(table)}
        res = simulate(sc, ctl, seed, compute=False)
        ts = res.timeseries
        k = min(n, len(ts))
        ok = exp.usable[:k]
        th = ts["theta"].to_numpy()[:k]
        if pitch_from != "true":
            th = th + table.get("imu_pitch_offset", 0.0)
        x = ts["x"].to_numpy()[:k]
        out[label] = {"pitch_nrmse": _nrmse(th[ok], log_pitch[:k][ok]),
                      "x_nrmse": _nrmse(x[ok], log_x[:k][ok]),
                      "fell": bool(res.fell), "steps": int(len(ts))}
        out["controller"] = f"{cname} ({ctl_from})"
    # a log of the nominal plant itself is replayed exactly by the nominal plant (NRMSE
    # 0): the ratio is then undefined, said with its reason rather than divided by zero
    ni, nn = out["identified"]["pitch_nrmse"], out["nominal"]["pitch_nrmse"]
    if math.isfinite(ni) and math.isfinite(nn) and nn > 0:
        out["pitch_ratio"] = ni / nn
    else:
        out["pitch_ratio"] = None
        out["pitch_ratio_note"] = (
            "undefined: the nominal plant replays the log exactly (pitch NRMSE 0)"
            if nn == 0 else "undefined: a pitch NRMSE is not a number (constant pitch)")
    out["time_s"] = time.perf_counter() - t0
    return out
