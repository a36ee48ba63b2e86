"""Intervals that mean what they say (issue 25, item 6): over 20 perturbed robots, every
identifiable parameter's 95 % interval covers the truth in at least 90 % of them.

- **current input**: the real FMU's ``sysid`` experiment, 20 seeds of plants whose ``L``,
  ``J_p``, ``K_m``, ``b_motor``, ``b_roll`` are drawn within about ±15 % of
  ``fmu/variables.toml`` and whose IMU offset within ±5 mrad; 5 s logs (five 1 s windows).
- **wheel acceleration command**: the reduced model of ``tests/small_robot.py``, 20 seeds
  of robots whose ``L``, ``J_p``, drive gain and lag are drawn within ±20 %, offset within
  ±10 mrad; 6 s logs at 200 Hz, steps of ±2 rad/s.

Short logs, in-process fits, 50 bootstrap resamples each (the interval's width rests on
the Newey–West sandwich and the t quantile, not on the resample count). A parameter the
log cannot identify (its calibrated error bar above 10 %) is not counted: it is reported
so, which the tests of ``test_identify.py`` check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import small_robot as robot

from scorpio.pipeline.identify import report as rep
from scorpio.pipeline.sim.runner import simulate

SEEDS = range(20)
COVERAGE = 0.9


def _coverage(rows: list[dict], names: tuple[str, ...]) -> dict[str, tuple[int, int]]:
    """Per parameter: (identifiable seeds whose interval covers the truth, identifiable)."""
    out = {}
    for n in names:
        hits = [r[n]["ci95"][0] <= r[n]["truth"] <= r[n]["ci95"][1] for r in rows
                if r[n]["identifiable"]]
        out[n] = (sum(hits), len(hits))
    return out


def _check(cov: dict[str, tuple[int, int]], need_identified: tuple[str, ...]) -> None:
    for n, (hit, count) in cov.items():
        if count:
            assert hit >= COVERAGE * count, (n, cov)
    for n in need_identified:  # the well-excited ones must be identified on most seeds
        assert cov[n][1] >= 15, (n, cov)


def test_current_input_coverage_on_the_fmu(tmp_path: Path) -> None:
    rows = []
    for seed in SEEDS:
        rng = np.random.default_rng(1000 + seed)
        truth = {"L": 0.21 * rng.uniform(0.85, 1.15), "J_p": 25.5 * rng.uniform(0.85, 1.15),
                 "K_m": 1.59 * rng.uniform(0.9, 1.15), "b_motor": 0.5 * rng.uniform(0.8, 1.25),
                 "b_roll": 5.0 * rng.uniform(0.8, 1.25),
                 "imu_pitch_offset": rng.uniform(-0.005, 0.005)}
        run = tmp_path / f"s{seed}"
        simulate("sysid", "anc", seed=seed, out=run, logs="none", compute=False,
                 overrides={"duration": 5.0, **{f"plant.{k}": v for k, v in truth.items()}})
        res = rep.identify(run, n_boot=50)
        rows.append({n: {**p, "truth": truth[n]} for n, p in res["parameters"].items()})
    cov = _coverage(rows, ("L", "J_p", "K_m", "b_motor", "b_roll", "imu_pitch_offset"))
    print("current input coverage (covered, identifiable):", cov)
    _check(cov, ("L", "J_p", "K_m"))


def test_wheel_acceleration_coverage_on_the_reduced_model(tmp_path: Path) -> None:
    rows = []
    known = rep.parse_known([robot.KNOWN_ARG])
    smap = robot.write_map(tmp_path / "robot.toml")
    for seed in SEEDS:
        rng = np.random.default_rng(2000 + seed)
        truth = dict(robot.TRUTH)
        for n in ("L", "J_p", "input_gain", "input_lag"):
            truth[n] *= rng.uniform(0.8, 1.2)
        truth["imu_pitch_offset"] = rng.uniform(-0.01, 0.01)
        rec = robot.simulate(6.0, seed=seed, truth=truth, rate_hz=200, speed=2.0)
        log = robot.write_log(rec, tmp_path / f"s{seed}.dat")
        res = rep.identify(log, signal_map=smap, known=known, input="wheel_acceleration",
                           n_boot=50)
        rows.append({n: {**p, "truth": truth[n]} for n, p in res["parameters"].items()})
    cov = _coverage(rows, ("L", "J_p", "input_gain", "input_lag", "imu_pitch_offset"))
    print("wheel_acceleration coverage (covered, identifiable):", cov)
    _check(cov, ("L", "input_gain", "input_lag"))

