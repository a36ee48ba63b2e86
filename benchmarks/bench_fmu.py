"""Benchmark of the plant FMU: fmpy's per-step cost vs the C model's own cost.

Run::

    .venv/bin/python benchmarks/bench_fmu.py

Reports, as the median of several repetitions:

1. µs per 5 ms step of ``setReal(i_ref_left, i_ref_right) + doStep + getReal(all Real
   outputs)`` through fmpy's ``FMU2Slave`` (what a co-simulation pays per tick);
2. the C model's own cost per 5 ms step (5 RK4 sub-steps + sensor sampling), from a C
   timing loop compiled against ``fmu/src/model.c`` with the same flags as the FMU;
3. the same model cost estimated through fmpy as the difference between a 50 ms and a
   1 ms ``doStep`` (50 vs 1 sub-steps), as a cross-check;

and the ratio model cost / fmpy overhead (overhead = 1. minus 2.), which must stay < 0.5
so that the plant is never what slows a co-simulation. The robot stands exactly upright
(theta0 = 0, zero current), so every step evaluates the full dynamics, with noise on.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from scorpio.fmu import build
from scorpio.fmu.build import fmu_path
from scorpio.fmu.driver import Plant
from scorpio.fmu.variables import load_variables

REPEATS = 7
STEPS = 2000
H = 0.005

C_BENCH = r"""
#include <stdio.h>
#include <time.h>
#include "model.h"
int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 200000;
    SmModel m; char msg[256];
    sm_reset(&m);
    if (sm_initialize(&m, 0.0, msg, sizeof msg) != SM_OK) { puts(msg); return 1; }
    struct timespec a, b;
    double t = 0.0, h = 0.005;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long k = 0; k < n; k++) {
        m.v[SM_VR_i_ref_left] = 0.0; m.v[SM_VR_i_ref_right] = 0.0;
        if (sm_do_step(&m, t, h, msg, sizeof msg) != SM_OK) { puts(msg); return 1; }
        t += h;
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    double ns = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / n;
    printf("%.3f %g\n", ns, m.v[SM_VR_theta]);
    return 0;
}
"""


def c_model_ns_per_step(reps: int = REPEATS) -> float:
    """Median ns per 5 ms sm_do_step of the C core alone (same flags as the FMU)."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "scorpio_vars.h").write_text(build.generate_header(load_variables(), "{bench}"))
        (d / "bench.c").write_text("#include <stdlib.h>\n" + C_BENCH)
        exe = d / "bench"
        flags = [f for f in build.CFLAGS if f not in ("-shared", "-fvisibility=hidden")]
        cc = build.find_compiler().split()
        subprocess.run([*cc, *flags, "-std=c99", "-D_POSIX_C_SOURCE=199309L",
                        f"-I{build.SRC_DIR}", f"-I{d}", str(build.SRC_DIR / "model.c"),
                        str(d / "bench.c"), "-o", str(exe), "-lm"], check=True)
        runs = [float(subprocess.run([str(exe), "200000"], capture_output=True, text=True,
                                     check=True).stdout.split()[0]) for _ in range(reps)]
    return statistics.median(runs)


def fmpy_us_per_step(plant: Plant, h: float = H, steps: int = STEPS) -> float:
    """µs per setReal + doStep(h) + getReal(all Real outputs) through fmpy's FMU2Slave."""
    fmu = plant.fmu
    vr_in = [plant.vr["i_ref_left"], plant.vr["i_ref_right"]]
    vr_out = [plant.vr[n] for n in plant.output_names if plant.type[n] == "Real"]
    zeros = [0.0, 0.0]
    t = plant.t
    t0 = time.perf_counter()
    for _ in range(steps):
        fmu.setReal(vr_in, zeros)
        fmu.doStep(t, h)
        t += h
        fmu.getReal(vr_out)
    dt = time.perf_counter() - t0
    plant.t = t
    return dt / steps * 1e6


def main() -> None:
    path = fmu_path(2)
    start = {"theta0": 0.0, "noise": True}
    with Plant(path, start) as plant:
        fmpy_us_per_step(plant, steps=200)  # warm-up
        total = statistics.median(fmpy_us_per_step(plant) for _ in range(REPEATS))
        one = statistics.median(fmpy_us_per_step(plant, 0.001) for _ in range(REPEATS))
        fifty = statistics.median(fmpy_us_per_step(plant, 0.050) for _ in range(REPEATS))
        theta = plant.get("theta")[0]
    assert theta == 0.0, theta  # upright throughout: every step did the full dynamics
    sub_us = (fifty - one) / 49  # one RK4 sub-step, through the difference
    model_us = c_model_ns_per_step() / 1000
    overhead = total - model_us
    print(f"FMU: {path}")
    print(f"fmpy setReal+doStep+getReal per 5 ms step: {total:.2f} us (median of {REPEATS})")
    print(f"C model per 5 ms step (5 RK4 sub-steps + sensors, C loop): {model_us:.3f} us")
    print(f"C model per RK4 sub-step via fmpy (50 vs 1 sub-steps): {sub_us:.3f} us "
          f"-> 5 sub-steps {5 * sub_us:.3f} us")
    print(f"fmpy overhead per step: {overhead:.2f} us")
    ratio = model_us / overhead
    print(f"ratio model cost / fmpy overhead: {ratio:.4f} (must be < 0.5)")
    if ratio >= 0.5:
        sys.exit(1)


if __name__ == "__main__":
    main()
