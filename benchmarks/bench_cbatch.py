"""The batch step of the plant FMU: µs per instance-step of one ``scorpio_batch_step``
call for N instances, against N separate DoSteps through the existing driver.

Run::

    .venv/bin/python benchmarks/bench_cbatch.py [--reps 5] [--work 50000] [--fmi 2]

For N = 1, 64, 256, 1024 FMU instances (each its own seed, noise on, standing exactly
upright with zero current, so that every step evaluates the full dynamics and the
sensor model, as in ``bench_fmu.py``), reported as medians (wall time, and this
process's CPU time beside it) of ``--reps`` repetitions
of about ``--work`` instance-steps each:

- **batch**: :meth:`PlantBatch.step` (one C call: set the 6 Real inputs, 5 ms step, read
  the 16 Real outputs, the encoders and ``fallen`` of every instance) / (N steps);
- **separate**: :meth:`Plant.step` of each of another N instances (what the runner does
  per run today: set the inputs, DoStep, get the outputs, three ctypes calls);
- **model**: the C model alone per 5 ms step (``bench_fmu.c_model_ns_per_step``, a C
  timing loop with the FMU's flags), measured in the same run: the floor.

Batch and separate repetitions are interleaved so that the machine's load weighs on
both; the ratios are the figures to trust. Goal (issue 22): batch ≤ 1.5 µs per
instance-step at large N, where the model alone costs 1.35 µs on an idle machine; the
last lines print it with ``pass`` / ``FAIL`` and the batch cost over the model's, which
does not move with the load as much as the µs do.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_fmu import c_model_ns_per_step

from scorpio.fmu.build import fmu_path
from scorpio.fmu.driver import PlantBatch, open_plant

H = 0.005
SIZES = (1, 64, 256, 1024)
GOAL_US = 1.5


def _params(k: int) -> dict:
    return {"seed": k, "noise": True, "theta0": 0.0}


def _wall_and_cpu(fn) -> tuple[float, float]:
    """Wall and process CPU time (s) of one call of ``fn``. timing.timed gives the wall
    time only; on this shared machine the CPU time is the steadier of the two."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def measure(fmu: Path, n: int, reps: int, work: int) -> tuple[float, float, float, float]:
    """Median µs per instance-step of the batch call and of separate steps, N = ``n``:
    (batch wall, separate wall, batch CPU, separate CPU)."""
    steps = max(10, work // n)
    batch = PlantBatch.open(fmu, [_params(k) for k in range(n)], H)
    plants = [open_plant(fmu, _params(k), H) for k in range(n)]
    try:
        def run_batch() -> None:
            for _ in range(steps):
                batch.step()

        def run_separate() -> None:
            for _ in range(steps):
                for p in plants:
                    p.step()

        run_batch()  # warm-up (caches, branch predictors, first-call binding)
        run_separate()
        tb, ts = [], []
        for _ in range(reps):
            tb.append(_wall_and_cpu(run_batch))
            ts.append(_wall_and_cpu(run_separate))
        assert (batch.status == 0).all(), batch.failed()
        theta = batch.column("theta")
        assert (theta == 0.0).all(), theta  # upright: every step did the full dynamics
    finally:
        batch.close()
        for p in plants:
            p.close()
    per = steps * n / 1e6
    med = lambda xs, i: statistics.median(x[i] for x in xs) / per  # noqa: E731
    return med(tb, 0), med(ts, 0), med(tb, 1), med(ts, 1)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--work", type=int, default=50_000,
                    help="instance-steps per repetition (default 50000)")
    ap.add_argument("--fmi", type=int, choices=(2, 3), default=2)
    args = ap.parse_args(argv)
    fmu = fmu_path(args.fmi)
    print(f"FMU: {fmu} (FMI {args.fmi}.0); medians of {args.reps} repetitions; "
          f"load average {os.getloadavg()[0]:.1f}")
    model_before = c_model_ns_per_step() / 1000
    rows = [(n, *measure(fmu, n, args.reps, args.work)) for n in SIZES]
    model = statistics.median([model_before, c_model_ns_per_step() / 1000])
    print(f"C model alone per 5 ms step: {model:.3f} us (before and after, median)")
    print("us per instance-step, wall (CPU of this process)")
    print(f"{'N':>6} {'batch':>17} {'separate':>17} {'separate/batch':>15} {'batch/model':>12}")
    for n, b, s, bc, sc in rows:
        print(f"{n:>6} {b:>8.3f} ({bc:>6.3f}) {s:>8.3f} ({sc:>6.3f}) {s / b:>15.1f} "
              f"{b / model:>12.2f}")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    best = min(b for n, b, *_ in rows if n >= 256)
    ok = best <= GOAL_US
    print(f"goal batch <= {GOAL_US} us per instance-step at N >= 256: {best:.3f} us "
          f"({'pass' if ok else 'FAIL'}; {best / model:.2f} x the model alone)")


if __name__ == "__main__":
    main()
