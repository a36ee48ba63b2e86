"""Lockstep co-simulation: the runs of a block stepped together (issue 22).

Runs that share a timeline (number of steps, period), an FMU and a controller structure
(:func:`scorpio.controllers.array.block_key`) form a lockstep block. Every controller
period the block

1. records every run's plant outputs (one array copy for the block),
2. takes each run's measurement, delayed by the run's own ``delay_steps``, and its own
   remote command, and steps the array controller once for all runs
   (:mod:`scorpio.controllers.array`),
3. writes every run's inputs (currents, push, payload, support) into the plant batch and
   steps every instance still running in one C call
   (:class:`scorpio.fmu.driver.PlantBatch`).

Each run keeps its own scenario events and inputs, seed, plant parameters and controller
parameters. A run that falls stops being integrated (its instance is masked) while the
others go on. Each run's record then goes through the same
:func:`scorpio.pipeline.sim.runner.finish_run` as a run simulated alone, so its
``timeseries.parquet``, ``metrics.json`` and logs are the same bytes as those of
:func:`scorpio.pipeline.sim.runner.simulate` (``tests/test_lockstep.py``).

The rare paths are not re-implemented: when the plant refuses a step of one run (an FMU
error) or the controller raises, the runs concerned are simulated again alone with
:func:`~scorpio.pipeline.sim.runner.simulate`, which records the error exactly as it
does for any run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.config import check_seed
from scorpio.controllers import controller_class
from scorpio.controllers.array import (
    CommandArray,
    ControllerArray,
    MeasurementArray,
    block_key,
    make_controller_array,
)
from scorpio.controllers.params import load_params
from scorpio.fmu.driver import BATCH_OUTPUTS, REAL_INPUTS, REAL_OUTPUTS, PlantBatch
from scorpio.pipeline.sim import scenario as scenario_mod
from scorpio.pipeline.sim.runner import (
    Recorder,
    RunResult,
    _fmu_for,
    _resolve_scenario,
    check_period,
    fall_threshold,
    finish_run,
    plant_parameters,
    simulate,
    split_overrides,
)

#: Largest block: beyond ~1,000 runs the per-step numpy work is far above its fixed cost
#: and the record of a block only grows.
MAX_BLOCK = 1024
#: Smallest block: below it the runs go one at a time. An array step costs a fixed
#: ~0.4-0.9 ms per tick (a few hundred numpy calls) plus little per run; a scalar run
#: costs ~50-100 us per tick with its plant calls, so a block pays off from ~12 runs
#: (PID) or ~20 (ANC) on this machine (benchmarks/bench_lockstep.py, docs/performance.md).
MIN_BLOCK = 24
#: Memory the record of one block may take, bytes (outputs, encoders, currents and
#: telemetry of every step of every run; a run's DataFrame is built from it at the end).
BLOCK_MEMORY = 768 * 2**20


@dataclass
class RunRequest:
    """One run of :func:`simulate_many`: the arguments of
    :func:`~scorpio.pipeline.sim.runner.simulate` that differ from run to run."""

    scenario: Any
    controller: str = "anc"
    seed: int = 0
    overrides: Mapping[str, Any] | None = None
    out: str | Path | None = None
    extra_meta: Mapping[str, Any] | None = None


@dataclass
class _Run:
    """A request resolved: its scenario, controller parameters, profiles and FMU."""

    index: int
    request: RunRequest
    sc: scenario_mod.Scenario
    name: str
    tel_names: tuple[str, ...]
    params: Mapping[str, Any]
    seed: int
    version: int
    fmu: str | Path
    prof: scenario_mod.InputProfiles
    key: tuple = field(default=())


def block_size(n_steps: int, n_tel: int, runs: int) -> int:
    """How many runs one block takes: all of ``runs`` up to :data:`MAX_BLOCK`, fewer
    when their record of ``n_steps`` steps would exceed :data:`BLOCK_MEMORY`; blocks of
    a group are then made equal (11 runs in blocks of at most 8: 6 + 5, not 8 + 3)."""
    per_run = n_steps * (8 * (len(REAL_OUTPUTS) + 2 + n_tel) + 4 * 2 + 1)
    cap = max(1, min(MAX_BLOCK, BLOCK_MEMORY // max(1, per_run)))
    blocks = -(-runs // cap)
    return -(-runs // blocks)


def simulate_many(
    requests: Sequence[RunRequest],
    *,
    fmi_version: int | None = None,
    fmu: str | Path | None = None,
    logs: str = "all",
    can_format: str = "blf",
    compute: bool = True,
    lockstep: bool = True,
    max_block: int | None = None,
    min_block: int = MIN_BLOCK,
    keep: bool = True,
    on_result: Callable[[int, RunResult | Exception], None] | None = None,
) -> list[RunResult | Exception]:
    """Simulate many runs, stepping those that share a timeline together.

    Parameters
    ----------
    requests : sequence of RunRequest
        The runs: scenario, controller name, seed, overrides, run directory, extra
        ``run.json`` entries, as :func:`~scorpio.pipeline.sim.runner.simulate` takes them.
    fmi_version, fmu, logs, can_format, compute
        As for :func:`~scorpio.pipeline.sim.runner.simulate`, the same for every run.
    lockstep : bool
        False: each run alone with :func:`~scorpio.pipeline.sim.runner.simulate` (the
        reference; the results are the same). Runs of a group smaller than
        :data:`MIN_BLOCK` go alone in any case.
    max_block : int, optional
        At most this many runs per block (default :func:`block_size`).
    min_block : int
        Groups of fewer runs go one at a time (default :data:`MIN_BLOCK`; 1: every
        group is a block, as the tests do to step small blocks).
    on_result : callable, optional
        Called as ``on_result(i, result)`` as soon as run ``i``'s result is there (with
        the exception instead for a run that could not be set up).
    keep : bool
        False: hand each result to ``on_result`` only and keep none (the list holds
        None): a block's time series then never all sit in memory at once (a batch
        needs each run's metrics and run directory, not its DataFrame).

    Returns
    -------
    list
        One entry per request, in order: its :class:`RunResult`, or the exception
        (:class:`~scorpio.errors.ConfigError`, ...) that stopped it before it ran (a bad
        scenario or parameter); a run that starts and then fails is a result with status
        ``"failed"``, as for :func:`simulate`.
    """
    results: list[RunResult | Exception | None] = [None] * len(requests)

    def done(i: int, res: RunResult | Exception) -> None:
        if keep:
            results[i] = res
        if on_result is not None:
            on_result(i, res)

    common = {"logs": logs, "can_format": can_format, "compute": compute}
    if not lockstep:
        for i, rq in enumerate(requests):
            done(i, _alone(rq, fmi_version, fmu, common))
        return results  # type: ignore[return-value]
    groups: dict[tuple, list[_Run]] = {}
    fmus: dict[int, str | Path] = {}
    for i, rq in enumerate(requests):
        try:
            run = _resolve(i, rq, fmi_version, fmu, fmus)
        except Exception as exc:  # noqa: BLE001 - reported per run, the others go on
            done(i, exc)
            continue
        groups.setdefault(run.key, []).append(run)
    for runs in groups.values():
        if len(runs) < min_block:
            # too few to gain from a block: each alone (the same results, faster)
            for run in runs:
                done(run.index, _alone(run.request, run.version, run.fmu, common))
            continue
        size = block_size(runs[0].sc.n_steps, len(runs[0].tel_names), len(runs))
        if max_block is not None:
            size = min(size, max(1, int(max_block)))
        for b in range(0, len(runs), size):
            _block(runs[b:b + size], common, done)
    return results  # type: ignore[return-value]


def _alone(rq: RunRequest, fmi_version: int | None, fmu: str | Path | None,
           common: Mapping[str, Any]) -> RunResult | Exception:
    try:
        return simulate(rq.scenario, rq.controller, rq.seed, rq.overrides, rq.out,
                        fmi_version=fmi_version, fmu=fmu, extra_meta=rq.extra_meta,
                        **common)
    except Exception as exc:  # noqa: BLE001 - as simulate_many documents
        return exc


def _resolve(i: int, rq: RunRequest, fmi_version: int | None,
             fmu: str | Path | None, fmus: dict[int, str | Path] | None = None) -> _Run:
    """A request's scenario, parameters and FMU (``fmus``: the project's FMU of each
    FMI version, found once per call: its lookup hashes the C sources)."""
    seed = check_seed(rq.seed, "seed")
    if not isinstance(rq.controller, str):
        raise TypeError("simulate_many takes controllers by name")
    # the scenario and the controller's parameters as simulate resolves them; the
    # controller itself is built once for the block, as its array form (a setting
    # refused as a whole, an LQR without solution, then fails the block, whose runs
    # are simulated alone and report it as simulate does)
    sc_over, ctl_over = split_overrides(rq.overrides)
    sc = _resolve_scenario(rq.scenario, seed, sc_over)
    cls = controller_class(rq.controller)
    params = load_params(rq.controller, None, ctl_over or None)
    check_period(sc, float(params["robot"]["dt"]))
    version = int(fmi_version or sc.data["fmi_version"])
    if fmu is None and fmus is not None:
        if version not in fmus:
            fmus[version] = _fmu_for(sc, version, None)[1]
        fmu = fmus[version]
    version, path = _fmu_for(sc, version, fmu)
    run = _Run(i, rq, sc, cls.name, tuple(cls.telemetry_names), params, seed, version, path,
               scenario_mod.profiles(sc))
    run.key = (str(path), version, sc.n_steps, sc.dt, block_key(cls.name, params))
    return run


def _block(runs: list[_Run], common: Mapping[str, Any],
           done: Callable[[int, RunResult | Exception], None]) -> None:
    """Simulate one block and hand each run's result to ``done``."""
    t0 = time.perf_counter()
    try:
        recorder, status, error, sha, redo = _step_block(runs)
    except KeyboardInterrupt:
        raise
    except Exception:  # noqa: BLE001 - the controller raised: every run alone instead
        recorder, redo = None, list(range(len(runs)))
    wall = (time.perf_counter() - t0) / len(runs)
    for j, run in enumerate(runs):
        rq = run.request
        if recorder is None or j in redo:
            done(run.index, _alone(rq, run.version, run.fmu, common))
            continue
        done(run.index, finish_run(
            run.sc, run.name, run.tel_names, run.params, run.seed, run.version, sha,
            run.prof, recorder(j), status[j], error[j], wall, out=rq.out,
            extra_meta=rq.extra_meta, **common))


def _stack(runs: list[_Run], name: str) -> np.ndarray:
    """A profile of every run as one (n_steps, n_runs) array; each run's profile then
    becomes its column of it (a view: the block holds its inputs once, not twice)."""
    a = np.ascontiguousarray(np.stack([getattr(r.prof, name) for r in runs], axis=1),
                             dtype=np.float64)
    for j, r in enumerate(runs):
        if getattr(r.prof, name).dtype == np.float64:
            setattr(r.prof, name, a[:, j])
    return a


def _step_block(runs: list[_Run]):
    """The block's step loop (the hot path, kept flat like ``runner._loop``).

    Returns ``recorder(r)`` (run r's record), the statuses and errors, the FMU's hash
    and the runs to simulate again alone (an FMU error).
    """
    n_runs = len(runs)
    sc0 = runs[0].sc
    n, dt = sc0.n_steps, sc0.dt
    ctl: ControllerArray = make_controller_array(runs[0].name, [r.params for r in runs])
    ctl.reset()
    n_tel = len(ctl.telemetry_names)
    n_out = len(REAL_OUTPUTS)
    # the record, laid out so that a step writes contiguous rows: outputs and currents
    # by (step, variable, run), telemetry by (step, run, name) as the controller gives it
    out = np.zeros((n, n_out, n_runs))
    enc = np.zeros((n, 2, n_runs), dtype=np.int32)
    act = np.zeros((n, 2, n_runs))
    tel = np.full((n, n_runs, n_tel), np.nan)
    rows = np.full(n_runs, n, dtype=np.int64)
    fell_at = np.full(n_runs, -1, dtype=np.int64)
    inputs = (*REAL_INPUTS, "support")
    pb = PlantBatch.open(runs[0].fmu, [plant_parameters(r.sc, r.seed) for r in runs], dt,
                         inputs=inputs, outputs=BATCH_OUTPUTS)
    try:
        return _loop(runs, ctl, pb, out, enc, act, tel, rows, fell_at)
    finally:
        pb.close()


def _loop(runs, ctl, pb, out, enc, act, tel, rows, fell_at):
    n_runs = len(runs)
    sc0 = runs[0].sc
    n, dt = sc0.n_steps, sc0.dt
    n_out = len(REAL_OUTPUTS)
    o = {name: j for j, name in enumerate(BATCH_OUTPUTS)}
    ia, iz, igy, igz, ih = (o[k] for k in ("acc_x", "acc_z", "gyro_y", "gyro_z", "heading"))
    ith, ifl, iel, ier = o["theta"], o["fallen"], o["enc_left"], o["enc_right"]
    fall_check = np.array([fall_threshold(r.sc) for r in runs])
    delay = np.array([r.sc.data["delay_steps"] for r in runs], dtype=np.int64)
    same_delay = bool(np.all(delay == delay[0]))
    cols = np.arange(n_runs)
    force, pm = _stack(runs, "F_push"), _stack(runs, "payload_mass")
    px, pz = _stack(runs, "payload_x"), _stack(runs, "payload_z")
    support = _stack(runs, "support")
    balance = support == 0.0
    v_t, w_t = _stack(runs, "v_target"), _stack(runs, "yaw_rate_target")
    y = pb.outputs  # (n_runs, n_outputs), written by the C step
    x = pb.inputs   # (n_runs, n_inputs), read by the C step
    active = pb.active
    running = np.ones(n_runs, dtype=bool)
    # the measured columns of the record, as (step, run) arrays, for the delayed reads
    acc_x, acc_z, gyro_y = out[:, ia], out[:, iz], out[:, igy]
    gyro_z, heading = out[:, igz], out[:, ih]
    enc_l, enc_r = enc[:, 0], enc[:, 1]
    status = ["complete"] * n_runs
    error: list[str | None] = [None] * n_runs
    redo: list[int] = []
    step = ctl.step
    k = 0
    with np.errstate(all="ignore"):  # runs that fell are stepped on and ignored
        try:
            for k in range(n):
                yt = y.T
                out[k] = yt[:n_out]
                enc[k, 0] = yt[iel]
                enc[k, 1] = yt[ier]
                fallen = running & (np.abs(yt[ith]) >= fall_check) & (yt[ifl] != 0.0)
                if fallen.any():
                    for r in np.flatnonzero(fallen):
                        fell_at[r] = k
                        rows[r] = k + 1
                    running &= ~fallen
                    active[fallen] = 0
                    if not running.any():
                        break
                if same_delay:
                    kd = k - int(delay[0]) if k >= delay[0] else 0
                    m = MeasurementArray(kd * dt, acc_x[kd], acc_z[kd], gyro_y[kd],
                                         gyro_z[kd], enc_l[kd].astype(np.int64),
                                         enc_r[kd].astype(np.int64), heading[kd])
                else:
                    kd = np.maximum(k - delay, 0)
                    m = MeasurementArray(k * dt, acc_x[kd, cols], acc_z[kd, cols],
                                         gyro_y[kd, cols], gyro_z[kd, cols],
                                         enc_l[kd, cols].astype(np.int64),
                                         enc_r[kd, cols].astype(np.int64), heading[kd, cols])
                i_l, i_r = step(m, CommandArray(v_t[k], w_t[k], balance[k]))
                act[k, 0] = i_l
                act[k, 1] = i_r
                if ctl.telemetry_names:
                    tel[k] = ctl.telemetry()
                x[:, 0] = i_l
                x[:, 1] = i_r
                x[:, 2] = force[k]
                x[:, 3] = pm[k]
                x[:, 4] = px[k]
                x[:, 5] = pz[k]
                x[:, 6] = support[k]
                st = pb.step()
                if st.max() > 0:
                    # an instance refused its step: that run again alone, which records
                    # the FMU's error as simulate does
                    for r in np.flatnonzero(st > 0):
                        redo.append(int(r))
                        running[r] = False
                        active[r] = 0
                    if not running.any():
                        break
        except KeyboardInterrupt:
            for r in np.flatnonzero(running):
                rows[r] = k
                status[r] = "interrupted"
                error[r] = "interrupted by the user (SIGINT)"
    def recorder(r: int) -> Recorder:
        """Run ``r``'s record: views into the block's arrays, made when the run is
        finished (copies of every run's currents and telemetry at once would double
        the block's memory)."""
        rec = Recorder(n, len(ctl.telemetry_names), allocate=False)
        m_rows = int(rows[r])
        rec.rows = m_rows
        rec.out = out[:, :, r]
        rec.enc = enc[:, :, r]
        rec.fallen = np.zeros(n, dtype=bool)
        a = act[:m_rows, :, r].copy()
        t = tel[:m_rows, r, :].copy()
        if fell_at[r] >= 0:
            # the tick it fell on is recorded without a controller step (runner._loop)
            rec.fallen[fell_at[r]] = True
            a[fell_at[r]] = 0.0
            t[fell_at[r]] = np.nan
        rec.act_rows, rec.tel_rows = a, t
        return rec

    return recorder, status, error, pb.plants[0].sha256, redo
