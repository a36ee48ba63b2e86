"""Figures overlaying runs in the layout of the paper's figures (matplotlib, Agg backend).

* ``fig4a`` — pitch and pitch rate (paper Fig. 4a, the mode switch);
* ``fig4b`` — displacement and motor current (Fig. 4b);
* ``fig6`` — displacement, motor current and pitch (Fig. 6, the push);
* ``fig8`` — pitch, displacement and the zero-offset angle against the true balance
  pitch (Fig. 8, the centre-of-gravity change).

Angles are drawn in degrees as in the paper; displacement is ``x − x(t_first)``; motor
current is the mean of the two wheels (equal unless the robot turns). Each event of the
runs gets one vertical marker, labelled with its kind.

Styles: one colour and one line style per controller (:data:`CONTROLLER_STYLES`: ANC
blue solid, PID orange dotted, LQR green and LQI olive dash-dot, each ANC ablation its own colour,
dashed), the same in ``scorpio paper`` and ``scorpio compare`` whatever the order of the
runs; a run's key is its batch variant (``run.json`` ``batch.variant``) or else its
controller name (:func:`style_key`). A second run of the same key (two seeds, two
scenarios) keeps the line style in a lighter, then darker shade of the colour.

Which figures: :data:`EVENT_FIGURES` maps a scenario event kind to the figures it calls
for (release → Figs. 4a, 4b; push → Fig. 6; a payload placed while balancing, i.e. a
centre-of-gravity change → Fig. 8); :func:`figures_for` applies it to the runs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from scorpio.pipeline.metrics import DEG_PER_RAD
from scorpio.pipeline.output import EVENT_STYLE, atomic_path
from scorpio.pipeline.sim.scenario import event_label

if TYPE_CHECKING:
    from scorpio.pipeline.sim.rundir import RunData

DEG = DEG_PER_RAD  # the one constant: scorpio.pipeline.metrics

#: Controller (or batch variant) -> (colour, line style): the one style of every figure
#: that overlays controllers (``scorpio paper``'s and ``scorpio compare``'s). The paper's
#: line styles (ANC solid, PID dotted), the LQR dash-dot, the ANC ablations dashed.
CONTROLLER_STYLES: dict[str, tuple[str, str]] = {
    "anc": ("tab:blue", "-"),
    "pid": ("tab:orange", ":"),
    "lqr": ("tab:green", "-."),
    "lqi": ("tab:olive", "-."),
    "anc_no_adapt": ("tab:red", "--"),
    "anc_no_cog": ("tab:purple", "--"),
    "anc_no_eso": ("tab:brown", "--"),
    "anc_linear": ("tab:pink", "--"),
}
#: Colours of keys :data:`CONTROLLER_STYLES` does not name, in order of appearance.
OTHER_COLOURS = ("tab:gray", "tab:cyan", "black")
#: Line style of keys :data:`CONTROLLER_STYLES` does not name.
OTHER_LINESTYLE = "--"

#: Scenario event kind (``run.json`` ``events``, :mod:`scorpio.pipeline.sim.scenario`)
#: -> the figures it calls for. ``payload`` counts only when placed while the robot
#: balances (after the release, or after the start without one): a weight on board from
#: the start is no centre-of-gravity change (the loaded mode switch, Fig. 9). Remote
#: commands call for none of the paper's figures.
EVENT_FIGURES: dict[str, tuple[str, ...]] = {
    "release": ("fig4a", "fig4b"),
    "push": ("fig6",),
    "payload": ("fig8",),
    "remote": (),
}
#: Figures of runs whose events call for none (standing, driving): the attitude and the
#: displacement and current over the whole run.
DEFAULT_FIGURES: tuple[str, ...] = ("fig4a", "fig4b")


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


def style_key(run: RunData) -> str:
    """The key of a run in :data:`CONTROLLER_STYLES`: its batch variant, else its controller.

    A ``scorpio paper`` / ``scorpio batch`` run records its variant (``run.json``
    ``batch.variant``: ``anc_no_cog`` is the ANC controller with a part switched off);
    a ``scorpio simulate`` run only its controller name.
    """
    batch = run.meta.get("batch") if isinstance(run.meta, dict) else None
    variant = batch.get("variant") if isinstance(batch, dict) else None
    return str(variant) if variant else run.controller


#: Shades of a controller's colour for its second, third … run: (blend, towards).
_SHADES = ((0.0, "white"), (0.45, "white"), (0.35, "black"), (0.7, "white"), (0.6, "black"))


def _shade(colour: str, k: int) -> tuple[float, float, float]:
    from matplotlib.colors import to_rgb

    amount, towards = _SHADES[k % len(_SHADES)]
    c, t = np.array(to_rgb(colour)), np.array(to_rgb(towards))
    return tuple(float(x) for x in (1.0 - amount) * c + amount * t)


def run_styles(runs: Sequence[RunData]) -> list[tuple[tuple[float, float, float], str]]:
    """The colour (RGB) and line style of each run, by :func:`style_key`, not by position.

    Keys of :data:`CONTROLLER_STYLES` get their colour and line style; other keys the
    colours of :data:`OTHER_COLOURS` in order of appearance, dashed. The n-th run of one
    key (n > 1) gets a lighter or darker shade of the key's colour, the same line style.
    """
    others: dict[str, str] = {}
    seen: dict[str, int] = {}
    out = []
    for run in runs:
        key = style_key(run)
        if key in CONTROLLER_STYLES:
            colour, ls = CONTROLLER_STYLES[key]
        else:
            if key not in others:
                others[key] = OTHER_COLOURS[len(others) % len(OTHER_COLOURS)]
            colour, ls = others[key], OTHER_LINESTYLE
        k = seen.get(key, 0)
        seen[key] = k + 1
        out.append((_shade(colour, k), ls))
    return out


def _cog_changes(events: Sequence[dict]) -> bool:
    """A payload placed while the robot balances (after the release, or after t = 0)."""
    releases = [float(ev["t"]) for ev in events if ev.get("kind") == "release"
                and ev.get("t") is not None]
    start = min(releases) if releases else 0.0
    return any(ev.get("kind") == "payload" and ev.get("t") is not None
               and float(ev["t"]) > start for ev in events)


def figures_for(runs: Sequence[RunData]) -> list[str]:
    """The figures the runs' scenarios call for (:data:`EVENT_FIGURES`), in paper order.

    The union over the runs of the figures of their event kinds (a payload only when it
    changes the centre of gravity while balancing); :data:`DEFAULT_FIGURES` when no event
    calls for one.

    Parameters
    ----------
    runs : sequence of RunData
        The runs (their ``events``).

    Returns
    -------
    list of str
        Keys of :data:`FIGURES`.
    """
    wanted: set[str] = set()
    for run in runs:
        for ev in run.events:
            kind = ev.get("kind")
            if kind == "payload" and not _cog_changes(run.events):
                continue
            wanted.update(EVENT_FIGURES.get(str(kind), ()))
    if not wanted:
        wanted = set(DEFAULT_FIGURES)
    return [name for name in FIGURES if name in wanted]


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

    :func:`draw_figure`, saved under a temporary name and renamed (see there for the
    parameters).

    Returns
    -------
    Path
        ``path``.
    """
    return _save(draw_figure(runs, name, title=title, panels=panels), path)


def draw_figure(runs: Sequence[RunData], name: str, *, title: str | None = None,
                panels: Sequence[Panel] | None = None):
    """Draw one of :data:`FIGURES` overlaying ``runs`` (styles: :func:`run_styles`).

    Parameters
    ----------
    runs : sequence of RunData
        The runs (label, controller name, timeseries, events).
    name : str
        A key of :data:`FIGURES` (any name when ``title`` and ``panels`` are given).
    title : str, optional
        Figure title instead of the one of :data:`FIGURES` (``scorpio paper``'s Fig. 9, 10).
    panels : sequence of Panel, optional
        Panels instead of those of :data:`FIGURES`.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (the caller saves and closes it).
    """
    if title is None or panels is None:
        default_title, default_panels = FIGURES[name]
        title = default_title if title is None else title
        panels = default_panels if panels is None else panels
    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False,
                             figsize=(8.0, 1.2 + 2.3 * len(panels)))
    axes = axes[:, 0]
    styles = run_styles(runs)
    events = _unique_events(runs)
    for ax, panel in zip(axes, panels, strict=True):
        drawn = False
        for k, run in enumerate(runs):
            y = panel.signal(run.ts)
            if y is None:
                continue
            t = run.ts["t"].to_numpy(dtype=float)
            label = run.label + (" (fell)" if run.fell else "")
            colour, ls = styles[k]
            ax.plot(t, y, ls, color=colour, linewidth=1.3, label=label,
                    zorder=2 + len(runs) - k)  # first on top
            if run.fell and len(t):
                ax.plot(t[-1], y[-1], "x", color=colour, markersize=7)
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
                            color=styles[k][0], linewidth=0.9, alpha=0.8,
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
        axes[0].annotate(event_label(ev), xy=(float(ev["t"]), 1.0),
                         xycoords=("data", "axes fraction"), xytext=(2, 2 + 9 * level),
                         textcoords="offset points", fontsize=7, color="0.3",
                         rotation=0, va="bottom")
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def write_figures(runs: Sequence[RunData], out: Path,
                  names: Sequence[str] | None = None) -> dict[str, Path]:
    """Write the figures the runs call for into ``out``.

    Parameters
    ----------
    runs : sequence of RunData
        The runs to overlay.
    out : Path
        Existing output directory.
    names : sequence of str, optional
        Keys of :data:`FIGURES` to draw (default: :func:`figures_for` the runs).

    Returns
    -------
    dict
        ``{name: path}`` of the PNG files, in paper order.
    """
    names = figures_for(runs) if names is None else list(names)
    return {name: plot_figure(runs, name, Path(out) / f"{name}.png") for name in names}


def _save(fig, path: Path) -> Path:
    """Write a figure as PNG under a temporary name and rename it."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=110)
    finally:
        plt.close(fig)
    return path


def plot_claim_map(x: Sequence[float], y: Sequence[float], holds: Sequence[bool], path: Path,
                   *, xlabel: str, ylabel: str, title: str,
                   nominal: tuple[float, float] | None = None) -> Path:
    """A claim's map over two conditions: each condition a point, held or not.

    Parameters
    ----------
    x, y : sequence of float
        The two conditions' values of each sampled condition (their units in the labels).
    holds : sequence of bool
        Whether the claim holds in each condition.
    path : Path
        PNG to write.
    xlabel, ylabel, title : str
        Axis labels (with units) and title.
    nominal : (float, float), optional
        The paper's point, marked with a star.

    Returns
    -------
    Path
        The PNG written.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    h = np.asarray(holds, dtype=bool)
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    ax.scatter(x[h], y[h], marker="o", s=28, color="tab:green", label=f"holds ({h.sum()})")
    ax.scatter(x[~h], y[~h], marker="x", s=32, color="tab:red",
               label=f"does not hold ({(~h).sum()})")
    if nominal is not None:
        ax.scatter([nominal[0]], [nominal[1]], marker="*", s=160, color="k", zorder=3,
                   label="paper's point")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    import textwrap

    ax.set_title("\n".join(textwrap.fill(line, 72) for line in title.splitlines()),
                 fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)
