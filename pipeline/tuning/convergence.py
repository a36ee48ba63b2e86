"""When a tuning study has converged: the five criteria of ``scorpio tune``, checked by code.

A study is compared with another only once both have *converged* — equal budgets are not
enough (a search that stopped early understates its side). ``study.json`` carries the
report of this module under the key ``convergence``::

    "convergence": {
        "converged": true,                  # every criterion met
        "evaluations": 1840,                # closed-loop evaluations the study used
        "criteria": {                       # one entry per criterion, in this order
            "hypervolume":  {"met": true, "value": 0.004, "limit": 0.01, "detail": "..."},
            "refinement":   {...},
            "neighbours":   {...},
            "box_edges":    {...},
            "seeds":        {...}           # met: None until the second seed is compared
        },
        "reference_point": [40.0, 2.0],     # (effort A, rejection rad) of the hypervolume
        "hypervolume_history": [[n_evaluations, hv], ...],
        "boxes": [{"evaluations": 0, "space": {...}}, ...]   # every widening of the box
    }

A ``study.json`` without that key (a study run before the criteria existed) has not
converged: :func:`load_convergence` says so, and a claim that rests on it is *undecided*.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from scorpio.data import data_path
from scorpio.errors import ConfigError

#: A search box: key -> (low, high); hard limits: key -> (low or None, high or None).
Box = Mapping[str, tuple[float, float]]
Limits = Mapping[str, tuple[float | None, float | None]]

#: The criteria, in the order ``scorpio tune`` checks and prints them.
CRITERIA = ("hypervolume", "refinement", "neighbours", "box_edges", "seeds")


def load_convergence(study: str | Path) -> dict[str, Any]:
    """The convergence report of a study: a committed study's name (``anc``, read from
    ``data/tuning/NAME/study.json``) or a study directory.

    Returns the ``convergence`` block of ``study.json`` (schema in the module docstring);
    for a study without one, ``{"converged": False, "reason": ..., "criteria": {}}``.
    A missing or unreadable ``study.json`` is a one-line ConfigError naming the file.
    """
    p = Path(study)
    d = p if (p.is_dir() or p.suffix) else data_path("tuning", str(study))
    f = d / "study.json" if d.name != "study.json" else d
    try:
        info = json.loads(f.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{f}: not found (not a `scorpio tune` study)") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{f}: unreadable study ({type(exc).__name__})") from None
    conv = info.get("convergence") if isinstance(info, dict) else None
    if not isinstance(conv, dict) or not isinstance(conv.get("converged"), bool):
        return {"converged": False, "criteria": {},
                "evaluations": int(info.get("n_trials", 0)) if isinstance(info, dict) else 0,
                "reason": "no convergence report (a fixed-budget study, run before the "
                          "convergence criteria)"}
    return conv


# --- the criteria -------------------------------------------------------------------------

#: The hypervolume's reference point, (effort A, rejection rad), the same for every study:
#: the drivers' current limit (a start-up at the limit is the worst feasible effort) and
#: 1 rad of rejection (a run of the four scenarios that balances scores 0.06-1.2 rad; a fall
#: costs 10). A front point beyond it adds nothing.
REFERENCE_POINT = (40.0, 1.0)
#: Hypervolume growth over the last quarter of the evaluations below which the search has
#: converged (relative).
HV_GROWTH = 0.01
#: The smallest number of evaluations at which the hypervolume criterion is read (before,
#: TPE's random start-up and its first model fits make a flat hypervolume meaningless).
MIN_EVALUATIONS = 200
#: An improvement by more than this (relative, one objective, the other not worse) is one
#: that the refinement or a neighbour must not find.
IMPROVEMENT = 0.01
#: Factors of the one-parameter neighbours of the pick (each also inverted) and the box edges.
NEIGHBOUR_FACTORS = (1.5, 3.0)
#: A picked parameter within this fraction of its log-box of an edge is at the edge.
EDGE_FRACTION = 0.02
#: A box edge moves outwards by this factor when the pick sits at it (log-box: ×3 per step).
WIDEN_FACTOR = 3.0
#: Two seeds agree when their hypervolumes and their picks' two objectives are this close.
SEED_AGREEMENT = 0.03


def hypervolume(points, ref: tuple[float, float] = REFERENCE_POINT) -> float:
    """Area (A·rad) dominated by the (effort, rejection) ``points`` inside ``ref``, both
    objectives minimised.

    Two objectives need only a sweep: sorted by effort, each non-dominated point adds the
    rectangle between its rejection and the best rejection so far (optuna's hypervolume is
    private API, pymoo not a dependency; the 2-D case is these few lines).
    """
    import numpy as np

    p = np.asarray(points, float).reshape(-1, 2)
    p = p[(p[:, 0] < ref[0]) & (p[:, 1] < ref[1]) & np.isfinite(p).all(axis=1)]
    if not len(p):
        return 0.0
    p = p[np.lexsort((p[:, 1], p[:, 0]))]
    area, best = 0.0, ref[1]
    for k, (e, r) in enumerate(p):
        if r >= best:
            continue
        e_next = next((q[0] for q in p[k + 1:] if q[1] < r), ref[0])
        area += (e_next - e) * (ref[1] - r)
        best = r
    return float(area)


def feasible_points(trials) -> Any:
    """The (effort, rejection) of the feasible rows of a trials table, as an (n, 2) array."""
    ok = trials[trials["feasible"] > 0]
    return ok[["effort", "rejection"]].to_numpy(float)


def hypervolume_history(trials, step: int = 0) -> list[list[float]]:
    """``[[n, hv(first n evaluations)], ...]`` every ``step`` evaluations (and the last).

    ``trials`` is in evaluation order (its ``number``); only feasible rows count."""
    n = len(trials)
    step = step or max(1, n // 100)
    ns = sorted({*range(step, n + 1, step), n}) if n else []
    return [[int(k), hypervolume(feasible_points(trials.iloc[:k]))] for k in ns]


def hypervolume_criterion(trials, min_evaluations: int = MIN_EVALUATIONS) -> dict[str, Any]:
    """Criterion 1: the feasible front's hypervolume grew by less than :data:`HV_GROWTH`
    over the last quarter of the evaluations (and at least ``min_evaluations`` ran)."""
    n = len(trials)
    hv = hypervolume(feasible_points(trials))
    hv_q = hypervolume(feasible_points(trials.iloc[: (3 * n) // 4]))
    growth = (hv - hv_q) / hv if hv > 0 else float("inf")
    met = n >= min_evaluations and hv > 0 and growth < HV_GROWTH
    why = (f"{n} < {min_evaluations} evaluations" if n < min_evaluations else
           "no feasible point" if hv <= 0 else
           f"grew {growth:.2%} over the last {n - (3 * n) // 4} evaluations "
           f"({'<' if growth < HV_GROWTH else '≥'} {HV_GROWTH:.0%})")
    return {"met": bool(met), "value": None if hv <= 0 else float(growth),
            "limit": HV_GROWTH, "hypervolume": hv, "detail": why}


def improvement(p: tuple[float, float], q: tuple[float, float], q_feasible: bool = True) -> float:
    """How much ``q`` improves on ``p`` (effort, rejection): the larger relative gain of the
    two objectives when ``q`` is feasible and worse in neither, else 0 (≤ 0 is none)."""
    if not q_feasible or q[0] > p[0] or q[1] > p[1]:
        return 0.0
    return max(1.0 - q[0] / p[0], 1.0 - q[1] / p[1])


def refinement_score(p: tuple[float, float], q: tuple[float, float], feasible: bool) -> float:
    """What the refinement minimises from front point ``p``: ``-improvement`` when ``q`` is
    feasible and worse in neither objective; otherwise the larger relative worsening (plus 1
    when infeasible), so the search is pulled back into the cone below ``p``."""
    if not feasible:
        return 1.0 + max(0.0, q[0] / p[0] - 1.0, q[1] / p[1] - 1.0)
    worse = max(q[0] / p[0] - 1.0, q[1] / p[1] - 1.0)
    return worse if worse > 0 else -improvement(p, q)


def log_position(x: float, lo: float, hi: float) -> float:
    """Where ``x`` lies in the log-box ``[lo, hi]``: 0 at ``lo``, 1 at ``hi``."""
    return (math.log(x) - math.log(lo)) / (math.log(hi) - math.log(lo))


def neighbours(point: Mapping[str, float], space: Box,
               factors: tuple[float, ...] = NEIGHBOUR_FACTORS) -> list[tuple[str, str, dict]]:
    """The one-parameter neighbours of ``point``: each key moved alone to × and ÷ each
    factor (clipped to its box) and to both box edges; duplicates and the point itself
    left out. Returns ``(key, move, point)`` with ``move`` as ``"x1.5"``, ``"/3"``,
    ``"low"``, ``"high"``."""
    out, seen = [], set()
    for k, (lo, hi) in space.items():
        x = point[k]
        moves = [(f"x{f:g}", x * f) for f in factors] + [(f"/{f:g}", x / f) for f in factors]
        moves += [("low", lo), ("high", hi)]
        for name, v in moves:
            v = min(max(v, lo), hi)
            key = (k, v)
            if v == x or key in seen:
                continue
            seen.add(key)
            out.append((k, name, {**point, k: v}))
    return out


def edges(point: Mapping[str, float], space: Box,
          limits: Limits) -> list[dict[str, Any]]:
    """The picked parameters within :data:`EDGE_FRACTION` of their log-box's edges.

    Each is ``{"key", "side" ("low"/"high"), "position", "hard"}``: ``hard`` when the edge
    is the parameter's hard limit (``limits``, from ``spaces.toml``), where the box cannot
    widen (a physical bound, a stability limit); the criterion then holds with that reason.
    """
    out = []
    for k, (lo, hi) in space.items():
        pos = log_position(point[k], lo, hi)
        side = "low" if pos < EDGE_FRACTION else "high" if pos > 1 - EDGE_FRACTION else None
        if side is None:
            continue
        hlo, hhi = limits.get(k, (None, None))
        hard = (side == "low" and hlo is not None and lo <= hlo) or \
               (side == "high" and hhi is not None and hi >= hhi)
        out.append({"key": k, "side": side, "position": round(pos, 4), "hard": bool(hard)})
    return out


def widen(space: Box, at: list[dict[str, Any]],
          limits: Limits) -> dict[str, tuple[float, float]]:
    """``space`` with each soft edge of ``at`` moved out by :data:`WIDEN_FACTOR`, never past
    the parameter's hard limit."""
    new = dict(space)
    for e in at:
        if e["hard"]:
            continue
        lo, hi = new[e["key"]]
        hlo, hhi = limits.get(e["key"], (None, None))
        if e["side"] == "low":
            lo = lo / WIDEN_FACTOR if hlo is None else max(hlo, lo / WIDEN_FACTOR)
        else:
            hi = hi * WIDEN_FACTOR if hhi is None else min(hhi, hi * WIDEN_FACTOR)
        new[e["key"]] = (float(f"{lo:.4g}"), float(f"{hi:.4g}"))
    return new


def seeds_criterion(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    """Criterion 5 between two seeds' studies (``hypervolume`` and ``picked`` effort and
    rejection of each): hypervolumes and both objectives of the picks within
    :data:`SEED_AGREEMENT` (relative to the larger)."""
    def rel(x: float, y: float) -> float:
        return abs(x - y) / max(abs(x), abs(y)) if max(abs(x), abs(y)) > 0 else 0.0

    d = {"hypervolume": rel(a["hypervolume"], b["hypervolume"]),
         "effort": rel(a["picked"]["effort"], b["picked"]["effort"]),
         "rejection": rel(a["picked"]["rejection"], b["picked"]["rejection"])}
    worst = max(d, key=d.get)
    met = all(v <= SEED_AGREEMENT for v in d.values())
    return {"met": bool(met), "value": d[worst], "limit": SEED_AGREEMENT,
            "differences": d, "seeds": [a.get("seed"), b.get("seed")],
            "detail": (f"seeds {a.get('seed')} and {b.get('seed')}: hypervolume "
                       f"{d['hypervolume']:.1%}, picked effort {d['effort']:.1%}, rejection "
                       f"{d['rejection']:.1%} apart ({'all ≤' if met else worst + ' >'} "
                       f"{SEED_AGREEMENT:.0%})")}
