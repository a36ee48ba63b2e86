"""Benchmark: the cost of ``scorpio tune``'s sampler itself, per trial, as a study grows.

Usage::

    .venv/bin/python benchmarks/bench_sampler.py [--trials 2000] [--dims 16] [--batch 96]

optuna's multi-objective TPE as ``pipeline/tuning/study.py`` configures it
(``multivariate=True, constant_liar=True``, 20 start-up trials, two objectives,
log-uniform parameters) asks and is told batches of ``--batch`` trials of a cheap
analytic function (no simulation), so what is timed is the sampler alone. The reference,
in the same process, is optuna's ``RandomSampler`` on the same loop. Printed: CPU ms
per trial (ask + tell) at each ~10 % of the study, the ratio TPE / random, and the
study's total CPU seconds in the sampler: the part of a study that runs in the main
process, one trial after the other, however many workers evaluate.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import optuna


def _loop(sampler, trials: int, dims: int, batch: int) -> list[tuple[int, float]]:
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=sampler)
    dist = {f"p{i}": optuna.distributions.FloatDistribution(0.1, 10.0, log=True)
            for i in range(dims)}
    marks, n, every = [], 0, max(batch, trials // 10)
    while n < trials:
        k = min(batch, trials - n)
        t0 = time.process_time()
        asked = [study.ask(dist) for _ in range(k)]
        for t in asked:
            v = np.log([t.params[f"p{i}"] for i in range(dims)])
            study.tell(t, [float(np.sum(v**2)), float(np.sum((v - 1.0) ** 2))])
        n += k
        if n % every < k or n == trials:
            marks.append((n, (time.process_time() - t0) / k * 1e3))
    return marks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--dims", type=int, default=16)
    ap.add_argument("--batch", type=int, default=96)
    a = ap.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    tpe = optuna.samplers.TPESampler(seed=0, multivariate=True, constant_liar=True,
                                     n_startup_trials=20)
    t0 = time.process_time()
    m_tpe = _loop(tpe, a.trials, a.dims, a.batch)
    total_tpe = time.process_time() - t0
    t0 = time.process_time()
    m_rnd = _loop(optuna.samplers.RandomSampler(seed=0), a.trials, a.dims, a.batch)
    total_rnd = time.process_time() - t0
    print(f"optuna {optuna.__version__}, {a.dims} parameters, batches of {a.batch}; "
          "CPU ms per trial (ask + tell)")
    print(f"{'trials':>7} {'TPE':>8} {'random':>8} {'ratio':>7}")
    for (n, x), (_, y) in zip(m_tpe, m_rnd, strict=True):
        print(f"{n:7d} {x:8.1f} {y:8.2f} {x / y:7.0f}")
    print(f"whole study: TPE {total_tpe:.1f} CPU-s, random {total_rnd:.1f} CPU-s "
          f"(ratio {total_tpe / total_rnd:.0f})")


if __name__ == "__main__":
    main()
