"""Benchmark: one ``ANC.step`` (all parts on) beside one fmpy FMU step, same run.

Usage::

    .venv/bin/python benchmarks/bench_controllers.py [--steps 2000] [--repeat 15] [--out FILE]

A balanced closed-loop run of the ANC on the plant FMU (``push_150N`` through the
project's runner, so every block is active) is recorded first. Then, in the same process:

- **FMU step**: the recorded currents are replayed into a fresh FMU instance, timing
  ``setReal(i_ref_left, i_ref_right) + doStep(5 ms) + getReal(sensor outputs)``;
- **ANC step**: a fresh ANC (``data/controllers/anc.toml``, ESO, adaptation, CoG on) is
  stepped through the recorded measurements, timing ``step()`` only.

Each is timed over ``--steps`` consecutive steps, ``--repeat`` times, the two blocks
interleaved so that both see the same machine load; the figures are medians per step
and the median of the per-repetition ratios. The ratio ANC / FMU is the figure of
merit (goal <= 1.5).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

from scorpio.controllers import make_controller
from scorpio.controllers.base import Command, Measurement
from scorpio.fmu.build import fmu_path
from scorpio.fmu.driver import open_plant
from scorpio.fmu.variables import variables_by_name
from scorpio.pipeline.sim.runner import simulate

SENSORS = ("acc_x", "acc_z", "gyro_y", "gyro_z", "heading")


def record(n: int) -> tuple[list[Measurement], list[tuple[float, float]], list[float]]:
    """Closed-loop ANC run of ``push_150N`` (push at 2 s) through the project's runner:
    the measurements the controller saw, its currents and the push force, per tick."""
    res = simulate("push_150N", "anc", seed=0, overrides={"duration": n * 0.005},
                   logs="none", compute=False)
    ts = res.timeseries
    meas = [Measurement(float(r.t), float(r.acc_x), float(r.acc_z), float(r.gyro_y),
                        float(r.gyro_z), int(r.enc_left), int(r.enc_right), float(r.heading))
            for r in ts.itertuples()]
    acts = list(zip(ts["i_ref_left"].tolist(), ts["i_ref_right"].tolist(), strict=True))
    return meas, acts, ts["F_push"].tolist()


def time_fmu_once(acts: list[tuple[float, float]], pushes: list[float]) -> float:
    """Seconds per fmpy ``setReal + doStep + getReal`` over one replay of the recorded run
    (fmpy's own per-call methods, as a user of fmpy would step the FMU)."""
    table = variables_by_name()
    plant = open_plant(fmu_path(2), {"seed": 0}, 0.005)
    fmu = plant.fmu
    vr_in = [table[n].vr for n in ("i_ref_left", "i_ref_right", "F_push")]
    vr_out = [table[n].vr for n in SENSORS]
    setReal, doStep, getReal = fmu.setReal, fmu.doStep, fmu.getReal
    dt = 0.005
    t = 0.0
    try:
        t0 = time.perf_counter()
        for (il, ir), F in zip(acts, pushes, strict=True):
            setReal(vr_in, [il, ir, F])
            doStep(t, dt)
            getReal(vr_out)
            t += dt
        return (time.perf_counter() - t0) / len(acts)
    finally:
        plant.close()


def time_anc_once(ctl, meas: list[Measurement]) -> float:
    """Seconds per ``ANC.step`` over the recorded measurements."""
    cmd = Command()
    ctl.reset()
    step = ctl.step
    t0 = time.perf_counter()
    for m in meas:
        step(m, cmd)
    return (time.perf_counter() - t0) / len(meas)


def measure(meas, acts, pushes, repeat: int) -> tuple[float, float, float]:
    """Interleaved repetitions (FMU block, then ANC block, so both see the same machine
    load); returns the medians of the FMU step, the ANC step and the per-pair ratio."""
    ctl = make_controller("anc")
    f, a, r = [], [], []
    for _ in range(repeat):
        tf = time_fmu_once(acts, pushes)
        ta = time_anc_once(ctl, meas)
        f.append(tf)
        a.append(ta)
        r.append(ta / tf)
    return statistics.median(f), statistics.median(a), statistics.median(r)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--out", type=Path, default=None, help="write a Markdown fragment")
    a = ap.parse_args(argv)
    meas, acts, pushes = record(a.steps)
    t_fmu, t_anc, ratio = measure(meas, acts, pushes, a.repeat)
    cmd = "benchmarks/bench_controllers.py " + " ".join(argv if argv is not None
                                                         else sys.argv[1:])
    lines = [
        f"- FMU step (setReal + doStep + getReal, fmpy, FMI 2.0): {t_fmu * 1e6:.1f} µs",
        f"- ANC.step (all parts on): {t_anc * 1e6:.1f} µs",
        f"- ratio ANC / FMU: {ratio:.2f} (median of the per-repetition ratios; goal <= 1.5)",
        f"- medians of {a.repeat} interleaved repetitions x {a.steps} steps; Python "
        f"{platform.python_version()}, {platform.machine()}; command: "
        f"`.venv/bin/python {cmd.strip()}`",
    ]
    print("\n".join(lines))
    if a.out:
        a.out.write_text("## Controllers: ANC step vs FMU step\n\n" + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
