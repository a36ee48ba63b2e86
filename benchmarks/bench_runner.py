"""Closed-loop cost per 5 ms step against fmpy's ``simulate_fmu`` on the same FMU.

Runs, in one process and interleaved, ``repetitions`` times each:

- the reference: ``fmpy.simulate_fmu`` of the plant FMU for the same duration with a
  5 ms output interval (no controller, inputs at their start values);
- ``simulate("stand", "anc")`` recording into memory only (no files, no metrics);
- the same with every log written (``timeseries.parquet``, ``log.mcap``, ``can.blf``).

Prints µs per step (medians), the ratios to the reference (goals: memory ≤ 2×, all
logs ≤ 6×) and the real-time factor. Usage::

    .venv/bin/python benchmarks/bench_runner.py [--duration 120] [--reps 5]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from fmpy import simulate_fmu

from scorpio.fmu.build import fmu_path
from scorpio.pipeline.sim.runner import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated time, s")
    ap.add_argument("--reps", type=int, default=5, help="repetitions (medians reported)")
    args = ap.parse_args()
    fmu = fmu_path(2)
    steps = int(round(args.duration / 0.005))
    tmp = Path(tempfile.mkdtemp(prefix="bench-runner-"))
    ref, mem, logs = [], [], []
    over = {"duration": args.duration}
    simulate("stand", "anc", overrides={"duration": 1.0}, compute=False)  # warm caches
    try:
        for i in range(args.reps):
            t = time.perf_counter()
            simulate_fmu(str(fmu), stop_time=args.duration, step_size=0.005,
                         output_interval=0.005, fmi_type="CoSimulation")
            ref.append(time.perf_counter() - t)
            t = time.perf_counter()
            simulate("stand", "anc", seed=i, overrides=over, compute=False)
            mem.append(time.perf_counter() - t)
            t = time.perf_counter()
            simulate("stand", "anc", seed=i, overrides=over, compute=False,
                     out=tmp / f"run{i}", logs="all")
            logs.append(time.perf_counter() - t)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    us = {k: statistics.median(v) / steps * 1e6 for k, v in
          (("simulate_fmu", ref), ("closed loop, memory", mem), ("closed loop, all logs", logs))}
    base = us["simulate_fmu"]
    print(f"stand, ANC, {args.duration:g} s simulated = {steps} steps, medians of {args.reps}")
    print(f"{'':28s} {'us/step':>9s} {'ratio':>7s} {'real-time factor':>17s}")
    for k, v in us.items():
        print(f"{k:28s} {v:9.2f} {v / base:7.2f} {0.005 / (v * 1e-6):17.0f}x")
    print(f"goals: memory <= 2.0x ({us['closed loop, memory'] / base:.2f}x), "
          f"all logs <= 6.0x ({us['closed loop, all logs'] / base:.2f}x)")


if __name__ == "__main__":
    main()
