"""Reading and drawing the Pareto fronts of ``scorpio tune`` studies.

:func:`plot_fronts` draws effort against rejection, one curve per study (controller),
its shipped (picked) point marked; the paper report calls it with the committed studies
(``data/tuning/*/``). :func:`load_front` reads one study.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from scorpio.errors import ConfigError


def _study_dir(path: str | Path) -> Path:
    p = Path(path)
    return p.parent if p.suffix == ".parquet" or p.name == "study.json" else p


def load_front(path: str | Path) -> tuple[str, pd.DataFrame, dict]:
    """A study's (name, front table sorted by effort, study.json content).

    ``path`` is the study directory, or its ``front.parquet`` / ``study.json``.
    """
    d = _study_dir(path)
    try:
        info = json.loads((d / "study.json").read_text())
        front = pd.read_parquet(d / "front.parquet")
    except FileNotFoundError as exc:
        raise ConfigError(f"{exc.filename}: not found (not a `scorpio tune` study)") from None
    except (json.JSONDecodeError, OSError) as exc:
        raise ConfigError(f"{d}: unreadable study ({exc})") from None
    return info["name"], front.sort_values(["effort", "number"]), info


def plot_fronts(paths: Iterable[str | Path], out_png: str | Path,
                history: bool = False) -> Path:
    """Draw the fronts of the studies in ``paths`` into ``out_png``.

    x: effort, the RMS wheel current over the 0.5 s after the release, A; y: rejection,
    rad (``pipeline/tuning/objectives.py``). Each study's Pareto front is a step line
    (a front point dominates everything up and to its right), its picked point a star.
    With ``history``, a second panel draws each study's hypervolume (the convergence
    report's ``hypervolume_history``, reference point in its title) against the
    evaluations, with the evaluations where the box widened marked. Written atomically;
    returns the path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_png = Path(out_png)
    paths = list(paths)
    if history:
        fig, (ax, hx) = plt.subplots(1, 2, figsize=(12.0, 4.6))
    else:
        fig, ax = plt.subplots(figsize=(7.0, 4.6))
    for p in paths:
        name, front, info = load_front(p)
        c = info.get("convergence")
        if history and c:
            h = c.get("hypervolume_history") or []
            if h:
                hx.plot([x[0] for x in h], [x[1] for x in h],
                        label=f"{name} seed {info['seed']}"
                        f" ({'converged' if c.get('converged') else 'not converged'})")
            for b in c.get("boxes", [])[1:]:
                hx.axvline(b["evaluations"], color="grey", linestyle=":", linewidth=1)
            hx.set_title(f"hypervolume, reference {tuple(c.get('reference_point', ()))} "
                         "(dotted: box widened)", fontsize=9)
        if front.empty:
            continue
        line, = ax.step(front["effort"], front["rejection"], where="post", marker="o",
                        markersize=3, label=f"{name} ({info['n_trials']} evaluations)")
        pk = info["picked"]
        ax.plot([pk["effort"]], [pk["rejection"]], marker="*", markersize=14,
                color=line.get_color(), markeredgecolor="black", linestyle="none")
    ax.set_xlabel("start-up effort: RMS current over 0.5 s after release (A)")
    ax.set_ylabel("disturbance rejection cost (rad)")
    ax.set_title("Pareto fronts of `scorpio tune` (star: shipped point)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if history:
        hx.set_xlabel("evaluations")
        hx.set_ylabel("hypervolume of the feasible front (A rad)")
        hx.grid(True, alpha=0.3)
        if hx.lines:
            hx.legend(fontsize=8)
    fig.tight_layout()
    tmp = out_png.with_name(f".{out_png.stem}.{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, out_png)
    return out_png


def effort_at_rejection(front: pd.DataFrame, rejection: float) -> float:
    """The least effort (A) on ``front`` among points with rejection ≤ ``rejection`` (rad).

    The front's attainment curve read at one rejection level: how two fronts compare "at
    equal disturbance rejection" (claim C7). ``inf`` when no point of the front reaches
    that rejection.
    """
    ok = front[front["rejection"] <= rejection]
    return float(ok["effort"].min()) if len(ok) else float("inf")


def compare_fronts(a: pd.DataFrame, b: pd.DataFrame, levels: Iterable[float]) -> pd.DataFrame:
    """Effort of fronts ``a`` and ``b`` at each rejection level (:func:`effort_at_rejection`);
    columns ``rejection``, ``effort_a``, ``effort_b``, ``diff`` (a − b, A)."""
    rows = []
    for r in levels:
        ea, eb = effort_at_rejection(a, r), effort_at_rejection(b, r)
        rows.append({"rejection": float(r), "effort_a": ea, "effort_b": eb, "diff": ea - eb})
    return pd.DataFrame(rows)
