"""The ANC's estimates replayed through ``ANC.step_estimates`` equal the whole ``step``.

``step_estimates`` skips the attitude law, the ESO and the steering loop (they only
shape the currents): on real closed-loop runs — resting and balancing (mode switches),
remote commands, a CoG change, a push — the replayed θ̂, θ_o, u_I and v̂ must be those
of the full step, bit for bit, tick by tick; and so must the replay pipelined in two
processes (the front end in a forked child), also when that child fails.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from scorpio.controllers import build_controller
from scorpio.controllers.base import Command, Measurement
from scorpio.pipeline.reanalysis import replay
from scorpio.pipeline.reanalysis.source import build_grid, resolve_source
from scorpio.pipeline.sim.runner import simulate

SCENARIOS = {"mode_switch": 12.0, "drive": 10.0, "cog_change": 12.0, "push_150N": 4.0}


@pytest.fixture(scope="module")
def grids(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("est")
    out = {}
    for name, duration in SCENARIOS.items():
        run = root / name
        simulate(name, "anc", seed=4, overrides={"duration": duration}, out=run,
                 compute=False)
        src = resolve_source(run)
        params, _ = replay.resolve_params(src.meta, {})
        ctl_name, ctl_params = replay.run_controller(src.meta)
        out[name] = (build_grid(src).frame, ctl_name, {k: params[k] for k in ctl_params})
    return out


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_replay_equals_the_full_step(grids: dict, scenario: str,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    frame, name, params = grids[scenario]
    monkeypatch.setattr(replay, "ESTIMATES_ONLY", True)
    fast = replay.replay_controller(frame, name, params)
    monkeypatch.setattr(replay, "ESTIMATES_ONLY", False)
    full = replay.replay_controller(frame, name, params)
    assert list(fast) == list(full) == list(replay.REPLAYED)
    for k in fast:
        assert fast[k].tobytes() == full[k].tobytes(), k
    assert np.isfinite(full["theta_o"]).sum() > 0.9 * len(frame)


def test_step_estimates_tick_by_tick(grids: dict) -> None:
    frame, name, params = grids["mode_switch"]
    a, b = build_controller(name, params), build_controller(name, params)
    a.reset()
    b.reset()
    names = a.telemetry_names
    idx = [names.index(k) for k in a.ESTIMATES]
    col = {c: frame[c].to_numpy() for c in frame.columns}
    sup = col["support"]
    assert (sup != 0).any() and (sup == 0).any()  # rests and balances
    for i in range(len(frame)):
        m = Measurement(i * a.dt, col["acc_x"][i], col["acc_z"][i], col["gyro_y"][i],
                        col["gyro_z"][i], int(col["enc_left"][i]), int(col["enc_right"][i]),
                        col["heading"][i])
        c = Command(col["v_target"][i], col["yaw_rate_target"][i], not sup[i])
        a.step(m, c)
        got = b.step_estimates(m, c)
        want = tuple(a.telemetry()[j] for j in idx)
        assert got == want, i


@pytest.mark.skipif(not replay._two_cpus(), reason="the pipeline needs Linux and 2 CPUs")
@pytest.mark.parametrize("scenario", ["mode_switch", "cog_change"])
def test_pipelined_replay_equals_one_process(grids: dict, scenario: str,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    frame, name, params = grids[scenario]
    monkeypatch.setattr(replay, "PIPELINE_MIN", 100)
    monkeypatch.setattr(replay, "REPLAY_BLOCK", 333)  # many blocks through the pipe
    calls = []
    real = replay._replay_pipelined
    monkeypatch.setattr(replay, "_replay_pipelined",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    two = replay.replay_controller(frame, name, params)
    assert calls  # it did run in two processes
    monkeypatch.setattr(replay, "PIPELINE", False)
    one = replay.replay_controller(frame, name, params)
    for k in one:
        assert two[k].tobytes() == one[k].tobytes(), k


@pytest.mark.skipif(not replay._two_cpus(), reason="the pipeline needs Linux and 2 CPUs")
def test_a_failing_front_end_process_falls_back(grids: dict,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    frame, name, params = grids["mode_switch"]
    monkeypatch.setattr(replay, "PIPELINE_MIN", 100)
    monkeypatch.setattr(replay, "REPLAY_BLOCK", 500)
    parent = os.getpid()
    real = replay._replay_pipelined

    def broken(ctl, blocks, measurements, *rest):
        def meas(a, b):
            if os.getpid() != parent and a > blocks[1][0]:
                raise RuntimeError("the child dies after two blocks")
            return measurements(a, b)
        return real(ctl, blocks, meas, *rest)

    monkeypatch.setattr(replay, "_replay_pipelined", broken)
    got = replay.replay_controller(frame, name, params)
    monkeypatch.setattr(replay, "PIPELINE", False)
    want = replay.replay_controller(frame, name, params)
    for k in want:
        assert got[k].tobytes() == want[k].tobytes(), k
