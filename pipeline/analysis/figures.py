"""Figures overlaying runs in the layout of the paper's figures (matplotlib, Agg backend).

* ``fig4a`` — pitch and pitch rate (paper Fig. 4a, the mode switch);
* ``fig4b`` — displacement and motor current (Fig. 4b);
* ``fig6`` — displacement, motor current and pitch (Fig. 6, the push);
* ``fig8`` — pitch, displacement and the zero-offset angle against the true balance
  pitch (Fig. 8, the centre-of-gravity change).

Angles are drawn in degrees as in the paper; displacement is ``x − x(t_first)``; motor
current is the mean of the two wheels (equal unless the robot turns). As in the paper,
line style tells the controller (ANC solid, PID dotted, LQR dash-dot); colour tells the
run. Each event of the runs gets one vertical marker, labelled with its kind.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from scorpio.pipeline.output import atomic_path  # noqa: E402

if TYPE_CHECKING:
    from scorpio.pipeline.sim.rundir import RunData

DEG = 180.0 / np.pi
LINESTYLES = {"anc": "-", "pid": ":", "lqr": "-."}
EVENT_STYLE = {"color": "0.45", "linestyle": "--", "linewidth": 0.9, "zorder": 0}


@dataclass(frozen=True)
class Panel:
    """One subplot: what to draw from a run's timeseries.

    Attributes
    ----------
    ylabel : str
        Axis label with the unit.
    signal : callable
        ``ts -> ndarray or None`` (None: the run lacks the columns).
    truth : callable or None
        An optional reference drawn dashed (``theta_eq`` beside the zero-offset estimate).
    """

    ylabel: str
    signal: Callable[[pd.DataFrame], np.ndarray | None]
    truth: Callable[[pd.DataFrame], np.ndarray | None] | None = None


def _cols(ts: pd.DataFrame, *names: str) -> list[np.ndarray] | None:
    if not all(n in ts.columns for n in names):
        return None
    return [ts[n].to_numpy(dtype=float) for n in names]


def _pitch(ts: pd.DataFrame) -> np.ndarray | None:
    c = _cols(ts, "theta")
    return None if c is None else c[0] * DEG


def _pitch_rate(ts: pd.DataFrame) -> np.ndarray | None:
    c = _cols(ts, "omega")
    return None if c is None else c[0] * DEG


def _displacement(ts: pd.DataFrame) -> np.ndarray | None:
    c = _cols(ts, "x")
    return None if c is None or not len(c[0]) else c[0] - c[0][0]


def _current(ts: pd.DataFrame) -> np.ndarray | None:
    c = _cols(ts, "i_left", "i_right")
    return None if c is None else 0.5 * (c[0] + c[1])


def _theta_o(ts: pd.DataFrame) -> np.ndarray | None:
    c = _cols(ts, "ctl_theta_o")
    return None if c is None else c[0] * DEG


def _theta_eq(ts: pd.DataFrame) -> np.ndarray | None:
    c = _cols(ts, "theta_eq")
    return None if c is None else c[0] * DEG


PITCH = Panel("pitch θ (deg)", _pitch)
PITCH_RATE = Panel("pitch rate dθ/dt (deg/s)", _pitch_rate)
DISPLACEMENT = Panel("displacement x − x₀ (m)", _displacement)
CURRENT = Panel("motor current, mean of wheels (A)", _current)
ZERO_OFFSET = Panel("zero-offset angle θᵒ (deg)", _theta_o, truth=_theta_eq)

#: name -> (title, panels), in the paper's layout.
FIGURES: dict[str, tuple[str, tuple[Panel, ...]]] = {
    "fig4a": ("Fig. 4(a): attitude — pitch and pitch rate", (PITCH, PITCH_RATE)),
    "fig4b": ("Fig. 4(b): displacement and motor current", (DISPLACEMENT, CURRENT)),
    "fig6": ("Fig. 6: response to an external force — displacement, current, pitch",
             (DISPLACEMENT, CURRENT, PITCH)),
    "fig8": ("Fig. 8: centre-of-gravity change — pitch, displacement, zero-offset angle",
             (PITCH, DISPLACEMENT, ZERO_OFFSET)),
}


def _event_text(ev: dict) -> str:
    kind = str(ev.get("kind", "?"))
    if kind == "push" and ev.get("peak") is not None:
        return f"push {float(ev['peak']):g} N"
    if kind == "payload" and ev.get("mass") is not None:
        return f"payload {float(ev['mass']):g} kg"
    return kind


def _unique_events(runs: Sequence[RunData]) -> list[dict]:
    """One entry per distinct (kind, onset) over all runs: one marker per event."""
    seen: dict[tuple[str, float], dict] = {}
    for run in runs:
        for ev in run.events:
            try:
                key = (str(ev.get("kind")), round(float(ev["t"]), 6))
            except (KeyError, TypeError, ValueError):
                continue
            seen.setdefault(key, ev)
    return [seen[k] for k in sorted(seen, key=lambda k: k[1])]


def _same_truth(arrays: list[np.ndarray]) -> bool:
    first = arrays[0]
    return all(a.shape == first.shape and np.allclose(a, first, equal_nan=True)
               for a in arrays[1:])


def plot_figure(runs: Sequence[RunData], name: str, path: Path, *, title: str | None = None,
                panels: Sequence[Panel] | None = None) -> Path:
    """Draw one of :data:`FIGURES` overlaying ``runs`` and write it as a PNG.

    Parameters
    ----------
    runs : sequence of RunData
        The runs (label, controller name, timeseries, events).
    name : str
        A key of :data:`FIGURES` (any name when ``title`` and ``panels`` are given).
    path : Path
        PNG file; written under a temporary name, then renamed.
    title : str, optional
        Figure title instead of the one of :data:`FIGURES` (``scorpio paper``'s Fig. 9, 10).
    panels : sequence of Panel, optional
        Panels instead of those of :data:`FIGURES`.

    Returns
    -------
    Path
        ``path``.
    """
    if title is None or panels is None:
        default_title, default_panels = FIGURES[name]
        title = default_title if title is None else title
        panels = default_panels if panels is None else panels
    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False,
                             figsize=(8.0, 1.2 + 2.3 * len(panels)))
    axes = axes[:, 0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    events = _unique_events(runs)
    for ax, panel in zip(axes, panels, strict=True):
        drawn = False
        for k, run in enumerate(runs):
            y = panel.signal(run.ts)
            if y is None:
                continue
            t = run.ts["t"].to_numpy(dtype=float)
            label = run.label + (" (fell)" if run.fell else "")
            ax.plot(t, y, LINESTYLES.get(run.controller, "--"), color=colors[k % len(colors)],
                    linewidth=1.3, label=label, zorder=2 + len(runs) - k)  # first on top
            if run.fell and len(t):
                ax.plot(t[-1], y[-1], "x", color=colors[k % len(colors)], markersize=7)
            drawn = True
        if panel.truth is not None:
            truths = [(k, run, panel.truth(run.ts)) for k, run in enumerate(runs)]
            truths = [(k, run, y) for k, run, y in truths if y is not None]
            if truths and _same_truth([y for _, _, y in truths]):
                _, run, y = truths[0]
                ax.plot(run.ts["t"].to_numpy(dtype=float), y, "--", color="black",
                        linewidth=1.0, label="θ_eq, true balance pitch")
                drawn = True
            else:
                for k, run, y in truths:
                    ax.plot(run.ts["t"].to_numpy(dtype=float), y, "--",
                            color=colors[k % len(colors)], linewidth=0.9, alpha=0.8,
                            label=f"θ_eq truth, {run.label}")
                    drawn = True
        if not drawn:
            ax.text(0.5, 0.5, "no data in these runs", transform=ax.transAxes,
                    ha="center", va="center", color="0.4")
        for ev in events:
            ax.axvline(float(ev["t"]), **EVENT_STYLE)
        ax.set_ylabel(panel.ylabel)
        ax.grid(True, linewidth=0.4, alpha=0.5)
        # the runs' legend once (top panel), again only where a panel adds a truth curve
        if drawn and (ax is axes[0] or panel.truth is not None):
            ax.legend(loc="best", fontsize=7, framealpha=0.85).set_zorder(100)
    # event labels above the top panel; a label too close to the previous one (an
    # initial payload at 0 s and the release at 1 s) goes one line higher
    x0, x1 = axes[0].get_xlim()
    last, level = -1.0, 0
    for ev in events:
        frac = (float(ev["t"]) - x0) / ((x1 - x0) or 1.0)
        level = level + 1 if frac - last < 0.12 else 0
        last = frac
        axes[0].annotate(_event_text(ev), xy=(float(ev["t"]), 1.0),
                         xycoords=("data", "axes fraction"), xytext=(2, 2 + 9 * level),
                         textcoords="offset points", fontsize=7, color="0.3",
                         rotation=0, va="bottom")
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=110)
    finally:
        plt.close(fig)
    return path


def write_figures(runs: Sequence[RunData], out: Path) -> dict[str, Path]:
    """Write every figure of :data:`FIGURES` into ``out``.

    Parameters
    ----------
    runs : sequence of RunData
        The runs to overlay.
    out : Path
        Existing output directory.

    Returns
    -------
    dict
        ``{name: path}`` of the PNG files.
    """
    return {name: plot_figure(runs, name, Path(out) / f"{name}.png") for name in FIGURES}
