"""A lockstep run's setup and finish, apart from its step loop (issue 22).

``lockstep.simulate_many(..., logs="none")`` on N runs of ``push_150N`` (each its own seed
and plant mass, as a tuning or conditions batch varies them) spends its CPU time in
three phases: ``_resolve`` (each request's scenario resolved, its profiles, its
controller parameters validated), the block's step loop, and ``runner.finish_run`` (each
run's record into its result: columns, metrics). This measures the CPU time of each
phase, in µs per run-step, as the median of ``--reps`` repetitions (goals: finish
≤ 1.0, resolve ≤ 0.3 µs per run-step for 10 s runs, i.e. ≤ 2 ms and ≤ 0.6 ms per run),
and what reading a result's ``timeseries`` costs afterwards (the DataFrame is built
then, not in ``finish_run``). Usage::

    .venv/bin/python benchmarks/bench_finish.py [--n 256] [--controllers anc,pid]
        [--duration 10] [--reps 3]

The phases are timed by wrapping the lockstep module's references to them (this
script's own instrumentation; the library is not changed).
"""

from __future__ import annotations

import argparse
import statistics
import time

import scorpio.pipeline.sim.lockstep as ls
from scorpio.pipeline.sim.lockstep import RunRequest, simulate_many

PHASES = ("_resolve", "_step_block", "finish_run")


def _requests(controller: str, n: int, duration: float) -> list[RunRequest]:
    return [RunRequest("push_150N", controller, seed,
                       {"duration": duration, "plant.M": 150.0 + 0.05 * seed})
            for seed in range(n)]


def _timed(spent: dict[str, float]) -> None:
    """Wrap the lockstep module's phases so that each adds its CPU time to ``spent``."""
    for name in PHASES:
        fn = getattr(ls, name)

        def wrapper(*a, _fn=fn, _name=name, **k):
            c0 = time.process_time()
            try:
                return _fn(*a, **k)
            finally:
                spent[_name] = spent.get(_name, 0.0) + time.process_time() - c0

        setattr(ls, name, wrapper)


def measure(controller: str, n: int, duration: float, reps: int,
            spent: dict[str, float]) -> dict[str, float]:
    """Median µs per run-step of each phase and of the whole call, and of reading a
    result's time series (the DataFrame built), over ``reps`` repetitions."""
    steps = n * int(round(duration / 0.005))
    req = _requests(controller, n, duration)
    simulate_many(req[:24], logs="none")  # warm: the FMU built, unpacked, imported
    rows: dict[str, list[float]] = {k: [] for k in (*PHASES, "total", "frame")}
    for _ in range(reps):
        spent.clear()
        c0 = time.process_time()
        results = simulate_many(req, logs="none")
        rows["total"].append((time.process_time() - c0) / steps * 1e6)
        for name in PHASES:
            rows[name].append(spent.get(name, 0.0) / steps * 1e6)
        c0 = time.process_time()
        for res in results:
            res.timeseries  # noqa: B018 - the read builds the DataFrame
        rows["frame"].append((time.process_time() - c0) / steps * 1e6)
    return {k: statistics.median(v) for k, v in rows.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--controllers", default="anc,pid")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    spent: dict[str, float] = {}
    _timed(spent)
    print(f"N = {args.n} runs of push_150N, {args.duration:g} s each; CPU us per run-step, "
          f"median of {args.reps}")
    print(f"{'controller':10s} {'total':>7s} {'resolve':>8s} {'loop':>7s} {'finish':>7s} "
          f"{'frame read':>11s}")
    for ctl in args.controllers.split(","):
        m = measure(ctl, args.n, args.duration, args.reps, spent)
        print(f"{ctl:10s} {m['total']:7.2f} {m['_resolve']:8.2f} "
              f"{m['_step_block']:7.2f} {m['finish_run']:7.2f} {m['frame']:11.2f}")
    print("goals: finish <= 1.0, resolve <= 0.3 us per run-step (10 s runs)")


if __name__ == "__main__":
    main()
