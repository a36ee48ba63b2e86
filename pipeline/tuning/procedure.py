"""Repeatable tuning of the controllers' gains on the real plant FMU.

``python -m scorpio.pipeline.tuning pid`` (or ``anc``, ``lqr``) runs a bounded search and
prints the best parameters (as dotted overrides and a TOML fragment) and their cost.

Procedure (the same for every controller, so no baseline is favoured or crippled):

1. Scenarios (unloaded, sensor noise on, seed 0): the project's shipped scenario files
   :data:`SCENARIO_FILES`, run on the real plant FMU by ``scorpio.pipeline.sim.runner.simulate``:
   ``mode_switch`` (resting on the tracks at 0.1 rad, released at 1 s, 10 s) and
   ``push_150N`` (150 N half-sine push for 0.3 s at 0.8 m, at 2 s, 10 s).
2. Cost per scenario: ``∫|θ - θ_eq| dt + W_X ∫|x - x_0| dt + W_I ∫ (|i_L|+|i_R|)/2 dt``
   with ``W_X = 0.1 rad/m`` and ``W_I = 0.002 rad/A``, plus ``FALL_PENALTY + 100 (T -
   t_fall)`` if the robot falls (``T`` the scenario's duration); a run that fails (the
   controller raises, the FMU errors) or asks for a non-finite current costs infinity.
   The total is the sum over both scenarios.
3. Search in log-space over the bounded box of :data:`SPACES`: ``n_random`` random points
   (seeded), then a coordinate search from the best one (factors 1.5, 1.25, 1.1: each
   parameter multiplied and divided in turn, kept when the cost drops).

The PID's integral limit is not searched: it follows the paper's rule (holds one 5 kg
weight, not two; docs/controllers.md). The ANC's ESO gains are searched through one
bandwidth ``eso.omega0`` (β01..β03 from :func:`scorpio.controllers.eso.bandwidth_gains`
divided by the fal slopes), settings the ESO refuses cost infinity.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from scorpio.controllers import make_controller
from scorpio.controllers.eso import bandwidth_gains
from scorpio.controllers.fal import fal_slope0
from scorpio.controllers.params import load_params
from scorpio.errors import ConfigError
from scorpio.pipeline.sim.runner import RunResult, simulate

W_X = 0.1
W_I = 0.002
FALL_PENALTY = 1000.0

#: Shipped scenarios the cost is summed over (run with seed 0).
SCENARIO_FILES: tuple[str, ...] = ("mode_switch", "push_150N")

#: Search boxes (dotted key: (low, high)), log-uniform.
SPACES: dict[str, dict[str, tuple[float, float]]] = {
    "pid": {
        "attitude.kp": (60.0, 3000.0),
        "attitude.kd": (10.0, 600.0),
        "speed.kp": (0.02, 0.6),
        "speed.ki": (0.005, 0.3),
    },
    "anc": {
        "attitude.k1": (20.0, 2000.0),
        "attitude.k2": (5.0, 600.0),
        "speed.k0": (0.02, 0.6),
        "speed.k1": (0.005, 0.3),
        "speed.w0": (0.05, 3.0),
        "eso.omega0": (5.0, 60.0),
        "adaptive.theta_max": (0.05, 0.6),
        "adaptive.omega2": (0.01, 3.0),
        "adaptive.kB_max": (1.0, 3.0),
    },
    "lqr": {
        "lqr.q_x": (0.01, 100.0),
        "lqr.q_v": (0.01, 1e4),
        "lqr.q_theta": (1.0, 1e5),
        "lqr.q_omega": (0.01, 100.0),
    },
}


def expand(name: str, point: Mapping[str, float]) -> dict[str, float]:
    """Turn a search point into controller overrides (``eso.omega0`` → β01..β03)."""
    out = {k: v for k, v in point.items() if k != "eso.omega0"}
    if "eso.omega0" in point:
        e = load_params(name)["eso"]
        b1, b2, b3 = bandwidth_gains(point["eso.omega0"])
        out["eso.beta01"] = b1
        out["eso.beta02"] = b2 / fal_slope0(e["lambda1"], e["delta"])
        out["eso.beta03"] = b3 / fal_slope0(e["lambda2"], e["delta"])
    return out


def scenario_cost(res: Mapping[str, np.ndarray], t_end: float, dt: float) -> float:
    """Cost of one run (see the module docstring)."""
    th = res["theta"] - res["theta_eq"]
    x = res["x"] - res["x"][0]
    cur = 0.5 * (np.abs(res["i_left"]) + np.abs(res["i_right"]))
    c = dt * (np.abs(th).sum() + W_X * np.abs(x).sum() + W_I * cur.sum())
    if res["fallen"].any():
        t_fall = float(res["t"][np.argmax(res["fallen"])])
        c += FALL_PENALTY + 100.0 * (t_end - t_fall)
    return float(c)


def run_cost(res: RunResult) -> float:
    """Cost of one runner result: :func:`scenario_cost`, or infinity for a failed run."""
    ts = res.timeseries
    refs = ts[["i_ref_left", "i_ref_right"]].to_numpy()
    if res.status != "complete" or not np.isfinite(refs).all():
        return math.inf
    dt = res.meta["scenario"]["dt"]
    arr = {k: ts[k].to_numpy() for k in ("t", "theta", "theta_eq", "x", "i_left",
                                          "i_right", "fallen")}
    return scenario_cost(arr, res.meta["steps_planned"] * dt, dt)


def evaluate(name: str, overrides: Mapping[str, Any] | None = None,
             scenarios: tuple = SCENARIO_FILES) -> tuple[float, dict[str, float]]:
    """Total cost of controller ``name`` with ``overrides`` over ``scenarios``.

    ``scenarios`` are anything ``scorpio.pipeline.sim.runner.simulate`` takes (shipped names,
    files, scenario dicts, resolved scenarios); each runs with seed 0. Returns the total
    and the cost per scenario name.
    """
    try:
        ctl = make_controller(name, dict(overrides or {}))
    except ConfigError:
        return math.inf, {}
    parts = {}
    for sc in scenarios:
        res = simulate(sc, ctl, seed=0, logs="none", compute=False)
        parts[res.meta["scenario_name"]] = run_cost(res)
    return sum(parts.values()), parts


def search(name: str, n_random: int = 40, seed: int = 0, start: Mapping[str, float] | None = None,
           verbose: bool = True) -> tuple[dict[str, float], float]:
    """Random + coordinate search over :data:`SPACES` ``[name]``; returns (best point, cost)."""
    space = SPACES[name]
    rng = random.Random(seed)

    def cost(pt: Mapping[str, float]) -> float:
        return evaluate(name, expand(name, pt))[0]

    best = dict(start) if start else {k: math.sqrt(lo * hi) for k, (lo, hi) in space.items()}
    best_c = cost(best)
    for _ in range(n_random):
        pt = {k: math.exp(rng.uniform(math.log(lo), math.log(hi)))
              for k, (lo, hi) in space.items()}
        c = cost(pt)
        if c < best_c:
            best, best_c = pt, c
            if verbose:
                print(f"random: {best_c:.4f} {fmt(best)}", file=sys.stderr)
    for factor in (1.5, 1.25, 1.1):
        improved = True
        while improved:
            improved = False
            for k, (lo, hi) in space.items():
                for f in (factor, 1.0 / factor):
                    pt = dict(best)
                    pt[k] = min(max(best[k] * f, lo), hi)
                    if pt[k] == best[k]:
                        continue
                    c = cost(pt)
                    if c < best_c:
                        best, best_c, improved = pt, c, True
                        if verbose:
                            print(f"coord x{factor}: {best_c:.4f} {fmt(best)}",
                                  file=sys.stderr)
    return best, best_c


def fmt(pt: Mapping[str, float]) -> str:
    """Point as ``key=value`` pairs with 4 significant digits."""
    return " ".join(f"{k}={v:.4g}" for k, v in pt.items())


def current_point(name: str) -> dict[str, float]:
    """The shipped parameter file's values of the searched keys."""
    p = load_params(name)
    out = {}
    for k in SPACES[name]:
        if k == "eso.omega0":
            out[k] = p["eso"]["beta01"] / 3.0
            continue
        t, key = k.split(".")
        out[k] = p[t][key]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m scorpio.pipeline.tuning",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("controller", choices=sorted(SPACES))
    ap.add_argument("--random", type=int, default=40, help="random points (default 40)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--from-file", action="store_true",
                    help="start from the shipped parameter file instead of the box centre")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    start = current_point(a.controller) if a.from_file else None
    c0, parts0 = evaluate(a.controller, expand(a.controller, start) if start else None)
    print(f"shipped parameters: cost {c0:.4f} {parts0}")
    best, c = search(a.controller, a.random, a.seed, start, verbose=not a.quiet)
    total, parts = evaluate(a.controller, expand(a.controller, best))
    print(f"best cost {total:.4f} ({', '.join(f'{k} {v:.4f}' for k, v in parts.items())})")
    print("overrides: " + fmt(expand(a.controller, best)))
    print("# TOML")
    for k, v in expand(a.controller, best).items():
        print(f"{k} = {v:.4g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
