"""Batch throughput: the paper batch on 1 and 2 local workers and a 2-worker Dask cluster.

For each executor, ``repetitions`` times, the ``paper`` batch (105 runs) is run into a
fresh directory. Reported, as medians:

- the time to plan and execute the batch (``prepare_s + execute_s`` of ``run_batch``:
  from the start to the last run's result, including starting the workers or the
  cluster) and its throughput (runs/s); the speed-ups of 2 local workers and of a
  2-worker Dask ``LocalCluster`` over 1 local worker. Stopping
  the workers or the cluster afterwards (``teardown_s``) and the batch's summary and
  figures, written after the runs in the client whatever the executor, are reported
  apart;
- the executor's per-run overhead: ``1 - Σ run time / (workers × busy time)``, where a
  run's time is what ``execute_run`` measured inside the worker (the whole run: FMU,
  controller, files) and the busy time is the execution time minus the executor's
  one-time start-up (starting the worker processes or the cluster, measured
  separately and reported). Goal: under 5 % of a run's time;
- what one run costs under each executor: the median run time (``wall_time_s``) and CPU
  time (``cpu_time_s``) measured inside the workers, and the CPU time the hypervisor
  took from this machine's vCPUs while the executor ran (``steal`` in ``/proc/stat``,
  as a share of the CPU time that passed). A run that takes longer with two workers
  than with one, at the same CPU time, waited for a CPU; at a longer CPU time, the
  CPU itself ran slower for it (shared caches, memory bandwidth, a busy host);
- the machine's own two-core scaling, measured in the same repetitions: as many
  pure-Python loop tasks as the batch has runs (no memory traffic, no files, no FMU),
  each about as long as a run, on a forkserver pool of 1 and of 2 processes. It is the
  ceiling that any two-process job reaches on this machine at that moment (a shared,
  virtualised host: two busy vCPUs do not each run as fast as one).

**Goals, against that reference.** A fixed speed-up goal (such as 1.8×) passes or fails
with the host's load, not with the executors; so each executor's speed-up is divided by
the machine reference *of the same repetition*, and the median of those ratios is judged:
2 local workers ≥ 0.95 × the reference's speed-up, a 2-worker Dask cluster ≥ 0.9 ×, and
a per-run overhead under 5 %. The last lines print each goal with ``pass`` / ``FAIL``.

Usage::

    .venv/bin/python benchmarks/bench_batch.py [--reps 5] [--spec paper]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from scorpio.pipeline.batch import spec as batch_spec
from scorpio.pipeline.batch.engine import run_batch, worker_imports


def _noop(x: int) -> int:
    return x


def _cpu_ticks() -> tuple[int, int]:
    """(steal, all) CPU ticks of this machine since boot, from ``/proc/stat``."""
    with open("/proc/stat") as fh:
        fields = [int(v) for v in fh.readline().split()[1:]]
    # user nice system idle iowait irq softirq steal guest guest_nice; guest time is
    # already counted in user
    return fields[7], sum(fields[:8])


def startup_local(workers: int) -> float:
    """Seconds to start the local executor's pool (a forkserver that has imported the
    runner, as pipeline/batch/engine.py starts it) and get a result from each worker."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(worker_imports("none"))
    t = time.perf_counter()
    with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        list(pool.map(_noop, range(workers)))
        list(pool.map(_warm, range(workers)))
    return time.perf_counter() - t


def _spin(n: int) -> int:
    x = 0
    for k in range(n):
        x += k * k % 7
    return x


def machine_reference(tasks: int, loop: int) -> tuple[float, float]:
    """Seconds for ``tasks`` pure-Python loops of ``loop`` iterations on a forkserver
    pool of 1 and of 2 processes (the machine's two-core scaling, no batch code)."""
    ctx = mp.get_context("forkserver")
    out = []
    for workers in (1, 2):
        with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            list(pool.map(_noop, range(workers)))
            t = time.perf_counter()
            list(pool.map(_spin, [loop] * tasks, chunksize=1))
            out.append(time.perf_counter() - t)
    return out[0], out[1]


def _warm(x: int) -> int:
    import scorpio.pipeline.sim.runner  # noqa: F401

    return x


def startup_dask(workers: int) -> float:
    """Seconds to start the LocalCluster that ``run_batch(dask_local=workers)`` starts
    and get a result from each worker."""
    from distributed import Client

    from scorpio.pipeline.batch.engine import _start_local_cluster

    t = time.perf_counter()
    with _start_local_cluster(workers, "none") as cluster, Client(cluster) as client:
        client.gather(client.map(_warm, range(workers)))
        return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--spec", default="paper")
    ap.add_argument("--seeds", type=int, default=None,
                    help="run the spec with this many seeds (a larger batch)")
    args = ap.parse_args()
    spec = batch_spec.load(args.spec)
    if args.seeds:
        import dataclasses

        from scorpio.pipeline.batch.spec import RunSpec

        base = [r for r in spec.runs if r.seed == spec.runs[0].seed]
        runs = [RunSpec(r.label.replace(f"/s{r.seed}", f"/s{s}"), r.scenario, r.controller,
                        r.variant, s, r.overrides) for s in range(args.seeds) for r in base]
        spec = dataclasses.replace(spec, runs=tuple(runs))
    n = len(spec.runs)
    cases = {"local, 1 worker": dict(workers=1), "local, 2 workers": dict(workers=2),
             "dask LocalCluster, 2 workers": dict(dask_local=2)}
    nworkers = {"local, 1 worker": 1, "local, 2 workers": 2, "dask LocalCluster, 2 workers": 2}
    walls: dict[str, list[float]] = {k: [] for k in cases}
    over: dict[str, list[float]] = {k: [] for k in cases}
    starts: dict[str, list[float]] = {k: [] for k in cases}
    runs_ms: dict[str, list[float]] = {k: [] for k in cases}
    cpus_ms: dict[str, list[float]] = {k: [] for k in cases}
    steals: dict[str, list[float]] = {k: [] for k in cases}
    summaries: list[float] = []
    teardowns: dict[str, list[float]] = {k: [] for k in cases}
    root = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    names = list(cases)
    ref: list[float] = []
    t = time.perf_counter()
    _spin(200_000)
    loop = int(200_000 * 0.08 / (time.perf_counter() - t))  # ~80 ms, about one run
    try:
        for rep in range(args.reps):
            # the order turns each repetition, so that no executor always runs first
            # (or always after another one's teardown) on this noisy shared machine
            for name in names[rep % len(names):] + names[:rep % len(names)]:
                w = nworkers[name]
                s = startup_dask(w) if "dask" in name else startup_local(w)
                out = root / f"{rep}-{name.replace(' ', '_').replace(',', '')}"
                st0, all0 = _cpu_ticks()
                df = run_batch(spec, out, **cases[name])
                st1, all1 = _cpu_ticks()
                steals[name].append((st1 - st0) / max(all1 - all0, 1))
                runs_ms[name].append(1e3 * float(df["wall_time_s"].median()))
                cpus_ms[name].append(1e3 * float(df["cpu_time_s"].median()))
                tm = df.attrs["timings"]
                wall = tm["prepare_s"] + tm["execute_s"]
                summaries.append(tm["summary_s"])
                teardowns[name].append(tm["teardown_s"])
                assert (df["status"] == "complete").all(), df[df.status != "complete"]
                busy = max(tm["execute_s"] - s, 1e-9)
                over[name].append(1.0 - df["wall_time_s"].sum() / (w * busy))
                walls[name].append(wall)
                starts[name].append(s)
                shutil.rmtree(out, ignore_errors=True)
            one, two = machine_reference(n, loop)
            ref.append(one / two)
            print(f"repetition {rep + 1}: " + ", ".join(
                f"{k} {walls[k][-1]:.2f} s" for k in names)
                + f"; machine reference {ref[-1]:.2f}x", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    base = statistics.median(walls["local, 1 worker"])
    print(f"batch {spec.name}: {n} runs, medians of {args.reps} repetitions")
    print(f"{'executor':30s} {'run s':>8s} {'runs/s':>7s} {'speed-up':>9s} "
          f"{'per rep (min-max)':>18s} {'start-up s':>11s} {'per-run overhead':>17s} "
          f"{'teardown s':>11s}")
    for name in names:
        wall = statistics.median(walls[name])
        # speed-up within each repetition (against that repetition's 1-worker run)
        per_rep = [b / x for b, x in zip(walls["local, 1 worker"], walls[name], strict=True)]
        print(f"{name:30s} {wall:8.2f} {n / wall:7.2f} {base / wall:8.2f}x "
              f"{statistics.median(per_rep):6.2f}x ({min(per_rep):.2f}-{max(per_rep):.2f}) "
              f"{statistics.median(starts[name]):11.2f} "
              f"{100 * statistics.median(over[name]):16.1f}% "
              f"{statistics.median(teardowns[name]):11.2f}")
    print(f"{'one run, inside the workers':30s} {'run ms':>8s} {'cpu ms':>7s} "
          f"{'run time vs 1 worker':>21s} {'steal':>7s}")
    for name in names:
        ratio = [x / b for b, x in zip(runs_ms["local, 1 worker"], runs_ms[name],
                                        strict=True)]
        print(f"{name:30s} {statistics.median(runs_ms[name]):8.1f} "
              f"{statistics.median(cpus_ms[name]):7.1f} "
              f"{statistics.median(ratio):20.2f}x {100 * statistics.median(steals[name]):6.1f}%")
    print(f"machine reference (pure-Python loops, 1 vs 2 processes, same repetitions): "
          f"{statistics.median(ref):.2f}x ({min(ref):.2f}-{max(ref):.2f})")
    print(f"summary table and figures after the runs (any executor): "
          f"{statistics.median(summaries):.2f} s")
    # the goals, each speed-up against the machine reference of the same repetition
    goals = {"local, 2 workers": 0.95, "dask LocalCluster, 2 workers": 0.90}
    for name, goal in goals.items():
        rel = [(b / x) / r for b, x, r in zip(walls["local, 1 worker"], walls[name], ref,
                                                strict=True)]
        med = statistics.median(rel)
        print(f"goal: {name} speed-up >= {goal:.2f} x machine reference: "
              f"{med:.2f} x ({min(rel):.2f}-{max(rel):.2f}) "
              f"{'pass' if med >= goal else 'FAIL'}")
    for name in names:
        o = statistics.median(over[name])
        print(f"goal: {name} per-run overhead < 5 %: {100 * o:.1f} % "
              f"{'pass' if o < 0.05 else 'FAIL'}")


if __name__ == "__main__":
    main()
