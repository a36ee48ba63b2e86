"""Lockstep blocks against the one-at-a-time loop, in the same process (issue 22).

Measures, as medians of ``--reps`` repetitions, interleaved:

1. **closed loop, metrics in memory**: N runs of ``push_150N`` (each its own seed and
   plant mass) with controller C, one at a time (``runner.simulate``) and as one lockstep
   block (``lockstep.simulate_many``): µs per run-step and the ratio (goal ≤ 3 µs per
   run-step at N ≥ 256, ≥ 5x the one-at-a-time loop);
2. **a tuning evaluation** (the four scenarios of ``scorpio tune``, ``objectives
   .SCENARIO_RUNS``): CPU seconds of one core per evaluation, one at a time and with
   ``--trials`` evaluations (each its own gains) lockstep (goal ≤ 0.07 s);
3. **memory of a block**: the peak resident memory of a child process that runs one
   block of ``--mem-runs`` runs of ``push_150N`` (goal: 1,024 runs ≤ 1 GiB).

It also prints which elementwise functions run in numpy and which in ``math``
(:func:`scorpio.controllers.vmath.report`) and whether each controller has its array
form. Usage::

    .venv/bin/python benchmarks/bench_lockstep.py [--n 256] [--controllers anc,pid,lqr]
        [--duration 2] [--reps 3] [--trials 64] [--mem-runs 1024]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import numpy as np

from scorpio.controllers import vmath
from scorpio.controllers.array import array_class
from scorpio.pipeline.sim.lockstep import RunRequest, simulate_many
from scorpio.pipeline.sim.runner import simulate
from scorpio.pipeline.tuning.objectives import SCENARIO_RUNS


def _requests(controller: str, n: int, duration: float) -> list[RunRequest]:
    return [RunRequest("push_150N", controller, seed,
                       {"duration": duration, "plant.M": 150.0 + 0.05 * seed})
            for seed in range(n)]


def _cpu(fn) -> float:
    c0 = time.process_time()
    fn()
    return time.process_time() - c0


def closed_loop(controller: str, n: int, duration: float, reps: int, alone_runs: int
                ) -> dict:
    steps = int(round(duration / 0.005))
    req = _requests(controller, n, duration)
    one, block = [], []
    for _ in range(reps):
        # one at a time: `alone_runs` of the N runs (the loop's cost per run-step does not
        # depend on N), so that a repetition stays short
        t = _cpu(lambda: [simulate(r.scenario, r.controller, r.seed, r.overrides)
                          for r in req[:alone_runs]])
        one.append(t / (alone_runs * steps) * 1e6)
        t = _cpu(lambda: simulate_many(req, logs="none"))
        block.append(t / (n * steps) * 1e6)
    a, b = statistics.median(one), statistics.median(block)
    return {"controller": controller, "n": n, "alone_us": a, "lockstep_us": b,
            "ratio": a / b}


def tuning_evaluation(controller: str, trials: int, reps: int) -> dict:
    rng = np.random.default_rng(0)
    key = {"anc": "attitude.k1", "pid": "attitude.kp", "lqr": "lqr.q_theta"}[controller]
    from scorpio.controllers.params import load_params

    base = load_params(controller, None, None)
    section, name = key.split(".")
    value = float(base[section][name])
    sets = [{f"ctl.{key}": value * float(f)} for f in rng.uniform(0.9, 1.1, trials)]

    def reqs(sets_):
        return [RunRequest(shipped, controller, 0, {**sc_over, **s})
                for s in sets_ for shipped, sc_over in SCENARIO_RUNS.values()]

    one, block = [], []
    for _ in range(reps):
        one.append(_cpu(lambda: [simulate(r.scenario, r.controller, r.seed, r.overrides)
                                 for r in reqs(sets[:1])]))
        block.append(_cpu(lambda: simulate_many(reqs(sets), logs="none")) / trials)
    a, b = statistics.median(one), statistics.median(block)
    return {"controller": controller, "trials": trials, "alone_s": a, "lockstep_s": b,
            "ratio": a / b}


_CHILD = """
import resource, sys, json
from scorpio.pipeline.sim.lockstep import RunRequest, simulate_many
n, duration, ctl = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
simulate_many([RunRequest("push_150N", ctl, s, {"duration": duration}) for s in range(n)],
              logs="none", max_block=n, keep=False)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"before_kib": before, "after_kib": after}))
"""


def block_memory(n: int, duration: float, controller: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, str(n), str(duration), controller],
                         capture_output=True, text=True, check=True)
    m = json.loads(out.stdout.strip().splitlines()[-1])
    return {"runs": n, "duration_s": duration, "peak_mib": m["after_kib"] / 1024,
            "imports_mib": m["before_kib"] / 1024}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256, help="runs per block")
    ap.add_argument("--controllers", default="anc,pid,lqr")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated s per run")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--alone-runs", type=int, default=8,
                    help="runs of the one-at-a-time reference per repetition")
    ap.add_argument("--trials", type=int, default=64, help="evaluations of a tuning block")
    ap.add_argument("--mem-runs", type=int, default=1024)
    ap.add_argument("--mem-duration", type=float, default=10.0)
    ap.add_argument("--skip", default="", help="comma list of: loop, tune, memory")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    ctls = args.controllers.split(",")
    print("elementwise functions:", vmath.report())
    print("array forms:", {c: getattr(array_class(c), "__name__", "none (scalar fallback)")
                           for c in ctls})
    if "loop" not in skip:
        print(f"\nclosed loop, metrics in memory, push_150N {args.duration} s, "
              f"CPU µs per run-step (medians of {args.reps})")
        for c in ctls:
            r = closed_loop(c, args.n, args.duration, args.reps, args.alone_runs)
            print(f"  {c:4s} N={r['n']:5d}: one at a time {r['alone_us']:7.2f}   lockstep "
                  f"{r['lockstep_us']:7.2f}   ratio {r['ratio']:5.2f}x")
    if "tune" not in skip:
        print(f"\ntuning evaluation (4 scenarios), CPU s per evaluation, {args.trials} "
              f"evaluations per block (medians of {args.reps})")
        for c in ctls:
            r = tuning_evaluation(c, args.trials, args.reps)
            print(f"  {c:4s}: one at a time {r['alone_s']:.3f}   lockstep "
                  f"{r['lockstep_s']:.3f}   ratio {r['ratio']:5.2f}x")
    if "memory" not in skip:
        r = block_memory(args.mem_runs, args.mem_duration, ctls[0])
        print(f"\nmemory: one block of {r['runs']} runs x {r['duration_s']} s ({ctls[0]}): "
              f"peak RSS {r['peak_mib']:.0f} MiB (after imports {r['imports_mib']:.0f} MiB)")


if __name__ == "__main__":
    main()
