"""Benchmark: the array controllers (issue 22) beside the scalar step, µs per run-step.

Usage::

    .venv/bin/python benchmarks/bench_controllers_array.py [--ticks 400] [--repeat 5]
        [--controllers pid lqr] [--sizes 1 64 256 1024]

A closed-loop run of ``push_150N`` (push at 2 s) with the scalar controller is recorded
through the project's runner. In the same process, each controller is then stepped
through the recorded measurements and commands (``--ticks`` consecutive ticks from
1.5 s, so the push is inside):

- **scalar**: one scalar controller, ``step()`` + ``telemetry()`` per tick (what the
  runner calls);
- **array N**: one array controller of N runs (the recorded run repeated, every run's
  ``robot.r`` slightly different so the runs are not identical), ``step()`` +
  ``telemetry()`` per tick, for each N of ``--sizes``.

Figures are medians over ``--repeat`` repetitions (``timing.timed``), in µs per
run-step (wall time / ticks / N), with the ratio scalar / array (how many times faster
per run). The plant's own cost (``PlantBatch``, ~1.3 µs per run-step) is not included.
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

import numpy as np

from scorpio.controllers import build_controller
from scorpio.controllers.array import CommandArray, MeasurementArray, make_controller_array
from scorpio.controllers.base import Actuation, Command, Controller, Measurement
from scorpio.controllers.params import load_params
from scorpio.pipeline.sim.runner import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import timed


class _Recording(Controller):
    """A scalar controller that records the measurements and commands it is given."""

    def __init__(self, inner: Controller) -> None:
        self.inner, self.name, self.dt = inner, inner.name, inner.dt
        self.telemetry_names = inner.telemetry_names
        self.seen: list[tuple[Measurement, Command]] = []

    def reset(self) -> None:
        self.inner.reset()
        self.seen.clear()

    def step(self, meas: Measurement, cmd: Command) -> Actuation:
        self.seen.append((meas, cmd))
        return self.inner.step(meas, cmd)

    def telemetry(self) -> tuple[float, ...]:
        return self.inner.telemetry()


def record(name: str, start: int, ticks: int) -> list[tuple[Measurement, Command]]:
    """What the scalar controller ``name`` saw in closed loop on ``push_150N``."""
    rec = _Recording(build_controller(name, load_params(name, None, None)))
    simulate("push_150N", rec, seed=0, overrides={"duration": (start + ticks) * 0.005},
             logs="none", compute=False)
    return rec.seen[start:start + ticks]


def time_scalar(name: str, seen, reps: int) -> float:
    """µs per step of the scalar controller through the recorded ticks."""
    ctl = build_controller(name, load_params(name, None, None))
    step, telemetry = ctl.step, ctl.telemetry

    def run() -> None:
        ctl.reset()
        for m, c in seen:
            step(m, c)
            telemetry()

    return timed(run, reps)[0] / len(seen) * 1e6


def time_array(name: str, seen, n: int, reps: int) -> float:
    """µs per run-step of an array controller of ``n`` runs through the recorded ticks."""
    params = [load_params(name, None, {"robot.r": 0.19 + 1e-4 * (r % 7)}) for r in range(n)]
    ctl = make_controller_array(name, params)
    ones = np.ones(n)
    meas = [MeasurementArray(m.t, m.acc_x * ones, m.acc_z * ones, m.gyro_y * ones,
                             m.gyro_z * ones, np.full(n, m.enc_left, dtype=np.int64),
                             np.full(n, m.enc_right, dtype=np.int64), m.heading * ones)
            for m, _ in seen]
    cmds = [CommandArray(c.v_target * ones, c.yaw_rate_target * ones,
                         np.full(n, c.balance)) for _, c in seen]
    step, telemetry = ctl.step, ctl.telemetry

    def run() -> None:
        ctl.reset()
        for m, c in zip(meas, cmds, strict=True):
            step(m, c)
            telemetry()

    return timed(run, reps)[0] / len(seen) / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--controllers", nargs="+", default=["pid", "lqr"])
    ap.add_argument("--sizes", nargs="+", type=int, default=[1, 64, 256, 1024])
    args = ap.parse_args(argv)
    print(f"# {platform.python_implementation()} {platform.python_version()}, numpy "
          f"{np.__version__}, {platform.machine()}; {args.ticks} ticks, median of "
          f"{args.repeat}")
    print(f"{'controller':<11}{'form':<12}{'us/run-step':>12}{'scalar/array':>14}")
    for name in args.controllers:
        seen = record(name, 300, args.ticks)
        scalar = time_scalar(name, seen, args.repeat)
        print(f"{name:<11}{'scalar':<12}{scalar:>12.2f}{1.0:>14.2f}")
        for n in args.sizes:
            per_run = time_array(name, seen, n, args.repeat)
            print(f"{name:<11}{f'array {n}':<12}{per_run:>12.3f}{scalar / per_run:>14.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
