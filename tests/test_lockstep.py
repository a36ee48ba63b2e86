"""Lockstep blocks (issue 22): each run of a block gives what it gives simulated alone.

Every shipped scenario with each controller and two seeds runs as lockstep blocks and
alone (``runner.simulate``, the reference); the time series, metrics and outcome must be
equal bit for bit. Blocks mix what a run keeps of its own: plant parameters, controller
parameters, seeds, measurement delays, runs that fall early while the others go on, and
a run the plant refuses (simulated again alone). Written run directories are compared
byte for byte, and a batch lockstep equals the same batch ``--no-lockstep``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scorpio.controllers.array import array_class
from scorpio.pipeline.batch import spec as batch_spec
from scorpio.pipeline.batch.engine import plan_units, prepare, results_digest, run_batch
from scorpio.pipeline.sim import lockstep
from scorpio.pipeline.sim import scenario as scenario_mod
from scorpio.pipeline.sim.lockstep import RunRequest, block_size, simulate_many
from scorpio.pipeline.sim.runner import simulate

SCENARIOS = sorted(scenario_mod.available())


def _same_metrics(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        (a[k] == b[k]) or (a[k] != a[k] and b[k] != b[k]) for k in a)  # NaN == NaN


def _assert_same(alone, many) -> None:
    assert not isinstance(many, Exception), many
    pd.testing.assert_frame_equal(alone.timeseries, many.timeseries, check_exact=True)
    assert _same_metrics(alone.metrics, many.metrics)
    assert (alone.status, alone.fell, alone.t_fall, alone.error, alone.events) == \
        (many.status, many.fell, many.t_fall, many.error, many.events)
    strip = lambda m: {k: v for k, v in m.items() if k != "sim_wall_time_s"}  # noqa: E731
    assert strip(alone.meta) == strip(many.meta)


@pytest.mark.parametrize("controller", ["anc", "pid", "lqr"])
def test_every_shipped_scenario_lockstep_equals_alone(controller):
    # 3 s of each scenario (its events in the first seconds), two seeds, one block per
    # scenario: every run's record equals the run alone, bit for bit
    requests = [RunRequest(s, controller, seed, {"duration": 3.0})
                for s in SCENARIOS for seed in (0, 1)]
    many = simulate_many(requests, logs="none", min_block=1)
    for rq, m in zip(requests, many, strict=True):
        _assert_same(simulate(rq.scenario, rq.controller, rq.seed, rq.overrides), m)


def test_a_block_keeps_each_runs_own_parameters_delays_and_falls():
    # one timeline, one controller structure: one block, whose runs differ in plant
    # parameters, controller gains, seeds and measurement delays; two fall early (no
    # attitude gain) while the others go on
    over = [
        {"duration": 4.0},
        {"duration": 4.0, "plant.M": 150.0, "ctl.attitude.kp": 180.0},
        {"duration": 4.0, "delay_steps": 2},
        {"duration": 4.0, "ctl.attitude.kp": 0.0, "ctl.attitude.kd": 0.0},
        {"duration": 4.0, "delay_steps": 1, "plant.m": 12.0},
        {"duration": 4.0, "ctl.speed.ki": 0.3, "ctl.attitude.kp": 1.0, "ctl.attitude.kd": 0.0},
    ]
    requests = [RunRequest("push_150N", "pid", i, o) for i, o in enumerate(over)]
    groups = {lockstep._resolve(i, rq, None, None).key for i, rq in enumerate(requests)}
    assert len(groups) == 1  # all in one block
    many = simulate_many(requests, logs="none", min_block=1)
    fell = [m.fell for m in many]
    assert fell[3] and fell[5] and not fell[0]  # masked runs, the others went on
    for rq, m in zip(requests, many, strict=True):
        _assert_same(simulate(rq.scenario, rq.controller, rq.seed, rq.overrides), m)


def test_a_run_the_plant_refuses_is_recorded_as_alone_and_spares_its_block():
    # tau_i = 1e-300 s: the plant's step refuses (too many RK4 sub-steps) at once
    requests = [RunRequest("stand", "anc", 0, {"duration": 1.0}),
                RunRequest("stand", "anc", 0, {"duration": 1.0, "plant.tau_i": 1e-300}),
                RunRequest("stand", "anc", 1, {"duration": 1.0})]
    many = simulate_many(requests, logs="none", min_block=1)
    assert [m.status for m in many] == ["complete", "failed", "complete"]
    assert "RK4 sub-steps" in many[1].error
    for rq, m in zip(requests, many, strict=True):
        _assert_same(simulate(rq.scenario, rq.controller, rq.seed, rq.overrides), m)


def test_a_run_that_cannot_be_set_up_is_its_own_error():
    requests = [RunRequest("stand", "pid", 0, {"duration": 0.5}),
                RunRequest("no_such_scenario", "pid", 0),
                RunRequest("stand", "pid", 0, {"ctl.attitude.nope": 1.0})]
    many = simulate_many(requests, logs="none", min_block=1)
    assert many[0].status == "complete"
    assert "no_such_scenario" in str(many[1])
    assert "attitude.nope" in str(many[2])


def _files(run_dir: Path) -> dict[str, bytes]:
    out = {}
    for p in sorted(run_dir.iterdir()):
        data = p.read_bytes()
        if p.name == "run.json":
            meta = json.loads(data)
            meta.pop("sim_wall_time_s")  # a wall-clock time, the one field that differs
            data = json.dumps(meta, sort_keys=True).encode()
        out[p.name] = data
    return out


def test_written_run_directories_are_the_same_bytes(tmp_path):
    # timeseries.parquet, metrics.json, log.mcap and can.blf of a block's runs equal
    # those of the runs simulated alone, byte for byte
    over = [{"duration": 2.0}, {"duration": 2.0, "plant.M": 140.0}]
    requests = [RunRequest("mode_switch", "anc", i, o, out=tmp_path / "ls" / f"r{i}")
                for i, o in enumerate(over)]
    simulate_many(requests, logs="all", min_block=1)
    for i, o in enumerate(over):
        simulate("mode_switch", "anc", i, o, tmp_path / "alone" / f"r{i}", logs="all")
        a, b = _files(tmp_path / "alone" / f"r{i}"), _files(tmp_path / "ls" / f"r{i}")
        assert set(a) >= {"timeseries.parquet", "metrics.json", "log.mcap", "can.blf",
                          "run.json"}
        assert a == b


def test_the_shipped_controllers_step_as_arrays_in_a_block():
    # the lockstep path uses each controller's array form, not the scalar fallback
    for name in ("anc", "pid", "lqr"):
        cls = array_class(name)
        if cls is None:
            pytest.skip(f"{name} has no array form yet")
        assert cls.__name__.endswith("Array")


def test_block_sizes_fill_blocks_evenly_within_the_memory_cap():
    assert block_size(1000, 12, 10) == 10
    assert block_size(1000, 12, 5000) <= lockstep.MAX_BLOCK
    # a long timeline: the record of a block stays within BLOCK_MEMORY
    n = block_size(200_000, 22, 1000)
    assert n * 200_000 * (8 * 40) <= lockstep.BLOCK_MEMORY * 1.01
    assert block_size(1000, 12, 11) == 11
    # small groups go one at a time: a block of 3 runs steps no run lockstep
    rq = [RunRequest("stand", "pid", s, {"duration": 0.2}) for s in range(3)]
    assert all(m.status == "complete" for m in simulate_many(rq, logs="none"))
    assert lockstep.MIN_BLOCK > 3


SPEC = """
description = "lockstep against one at a time"
scenarios = ["push_150N", "mode_switch"]
controllers = ["pid", "anc"]
seeds = {count = 13}
logs = "none"

[grid]
"duration" = [1.5]
"plant.M" = [150.0, 170.0]
"""


def test_a_batch_lockstep_equals_the_batch_one_at_a_time(tmp_path):
    p = tmp_path / "spec.toml"
    p.write_text(SPEC)
    spec = batch_spec.load(p)
    tasks, _, _ = prepare(spec, tmp_path / "plan", False, None)
    units = plan_units(tasks, 2)
    assert sorted(t.run_id for u in units for t in u) == sorted(t.run_id for t in tasks)
    # 26 runs per controller and scenario: one block each (lockstep.MIN_BLOCK = 24)
    assert sorted(len(u) for u in units) == [26, 26, 26, 26]
    ls = run_batch(spec, tmp_path / "ls", workers=2)
    one = run_batch(spec, tmp_path / "one", workers=2, lockstep=False)
    assert len(ls) == 104 and (ls["status"] == "complete").all()
    assert results_digest(ls) == results_digest(one)
    for d in sorted((tmp_path / "one" / "runs").iterdir()):
        assert _files(d) == _files(tmp_path / "ls" / "runs" / d.name)
    # --resume per run: a run removed from the lockstep batch is run again (alone: one
    # run is below MIN_BLOCK), and the batch equals the one-at-a-time batch again
    victim = sorted((tmp_path / "ls" / "runs").iterdir())[5]
    (victim / "metrics.json").unlink()
    again = run_batch(spec, tmp_path / "ls", workers=2, resume=True)
    assert results_digest(again) == results_digest(one)
    assert (again["worker"] != "resumed").sum() == 1
    assert np.array_equal(pd.read_parquet(victim / "timeseries.parquet").to_numpy(),
                          pd.read_parquet(tmp_path / "one" / "runs" / victim.name
                                          / "timeseries.parquet").to_numpy())
