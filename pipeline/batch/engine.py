"""Batch execution: local worker processes by default, a Dask cluster on request.

Layout of a batch directory::

    OUT/batch.json         the spec, its hash, the code version, every run's label and id
    OUT/runs/<run>/        one run directory per run (as ``simulate`` writes them)
    OUT/results.parquet    one row per run: configuration, metrics, status, timings
    OUT/summary.md, summary.csv, figures/*.png

Each run is executed by :func:`execute_run` in a worker, which writes its run directory
atomically and returns its results row. A run that raises is recorded as failed with its
error and the batch goes on. With Dask, scheduling, retries and the loss of a worker are
Dask's (``retries`` and the scheduler's ``allowed-failures``); a run whose workers keep
dying ends as failed with Dask's ``KilledWorker`` error. With local processes
(``concurrent.futures.ProcessPoolExecutor``), a dead worker breaks the pool: the pool is
started again and the runs that were in flight are retried once, then recorded as failed.

``--resume`` skips every run whose directory holds a complete result with the same run
id (same configuration, same code and FMU), so a batch interrupted by Ctrl-C or a dead
machine finishes where it stopped and gives the same results as an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.errors import ConfigError, RunFailed
from scorpio.pipeline.batch.spec import BatchSpec, RunSpec, code_version, run_id
from scorpio.pipeline.output import (
    MARKER,
    atomic_dir,
    atomic_path,
    claim_output,
    to_jsonable,
    write_bytes_atomic,
)
from scorpio.pipeline.sim.rundir import RunDir, disk_error, write_json

_LOG = logging.getLogger(__name__)

#: What a batch worker imports, loaded once where the workers are forked from (the
#: local executor's forkserver, this process before a Dask LocalCluster forks): in
#: each new worker these imports took ~0.7 s before its first run, on batches of a
#: few seconds. Logs other than Parquet add their writers (:func:`worker_imports`).
WORKER_IMPORTS = (
    "scorpio.pipeline.batch.engine", "scorpio.pipeline.sim.runner", "scorpio.fmu.driver",
    "scorpio.pipeline.metrics", "scorpio.pipeline.logs.writers.parquet_writer",
    "scorpio.controllers.anc", "scorpio.controllers.pid", "scorpio.controllers.lqr",
    "scorpio.pipeline.sim.lockstep", "scorpio.controllers.array", "scorpio.controllers.vmath",
    "fmpy.fmi2", "fmpy.fmi3", "pyarrow.parquet", "scipy.linalg", "threadpoolctl",
)
_LOG_WRITERS = {"none": (), "mcap": ("scorpio.pipeline.logs.writers.mcap_writer",),
                "all": ("scorpio.pipeline.logs.writers.mcap_writer",
                        "scorpio.pipeline.logs.writers.can_writer")}


def worker_imports(logs: str) -> list[str]:
    """The modules a worker needs to run a batch that writes ``logs``."""
    return [*WORKER_IMPORTS, *_LOG_WRITERS.get(logs, _LOG_WRITERS["all"])]


TIMING_COLUMNS = ("start_time", "wall_time_s", "cpu_time_s", "worker")


@dataclass
class Task:
    """What a worker needs for one run (picklable)."""

    run: RunSpec
    run_id: str
    run_dir: str
    logs: str
    fmu: str | bytes
    fmu_sha256: str
    #: ``module:function`` of the project applied to the run's time series in the worker
    #: (:func:`reduction`): its values go into the row as ``r.KEY`` columns
    reduce: str | None = None


def reduction(name: str, ts: pd.DataFrame) -> dict[str, float]:
    """``name`` (``scorpio.…:function``, a function of a time series returning a flat dict
    of numbers) applied to ``ts``, as ``{"r.KEY": value}``. Only the project's own
    functions: the name comes from the calling code (``scorpio tune``), never from data."""
    import importlib

    module, _, func = name.partition(":")
    if not module.startswith("scorpio.") or not func:
        raise ValueError(f"reduce: {name!r} is not a scorpio module:function")
    f = getattr(importlib.import_module(module), func)
    return {f"r.{k}": float(v) for k, v in f(ts).items()}


def _fmu_file(fmu: str | bytes, sha: str) -> str:
    """The FMU as a local file: a path as given, or bytes written once to this worker's cache."""
    if isinstance(fmu, str):
        return fmu
    from scorpio.fmu.build import cache_dir

    path = cache_dir().parent / "fmu-by-hash" / f"{sha}.fmu"
    if not path.exists():
        write_bytes_atomic(path, fmu, parents=True)
    return str(path)


@cache
def _one_thread_per_worker() -> None:
    """Keep a worker to one core (once per worker process: the call is cached).

    Its libraries' own thread pools would otherwise run beside the run and take the
    core of the other worker: pyarrow's (Parquet encoding and compression), and above
    all OpenBLAS's, whose helper thread busy-waits after each call (scipy's BLAS,
    called when an LQR gain is computed, kept a second thread at ~20 % of a core while
    a worker ran the paper batch). ``threadpoolctl`` sets the limit in the libraries
    already loaded, which environment variables cannot do after the import.
    """
    import pyarrow
    import scipy.linalg  # noqa: F401 - loads scipy's BLAS now, so that the limit reaches it
    from threadpoolctl import threadpool_limits

    pyarrow.set_cpu_count(1)
    pyarrow.set_io_thread_count(1)
    threadpool_limits(limits=1)


def _row(run: RunSpec, rid: str, status: str, *, error: str | None = None,
         fell: bool | None = None, t_fall: float | None = None, worker: str | None = None,
         start_time: float | None = None, wall_time_s: float | None = None) -> dict:
    """A results row's configuration, outcome and timing columns (metrics are added)."""
    return {**run.config(), "run_id": rid, "status": status, "error": error, "fell": fell,
            "t_fall": t_fall, "worker": worker, "start_time": start_time,
            "wall_time_s": wall_time_s, "cpu_time_s": None}


def execute_run(task: Task) -> dict:
    """Run one batch member in this process; return its results row (never raises)."""
    from scorpio.pipeline.sim.runner import simulate

    _one_thread_per_worker()
    start, t0, c0 = time.time(), time.perf_counter(), time.process_time()
    row = _row(task.run, task.run_id, "failed", worker=f"{os.uname().nodename}:{os.getpid()}",
               start_time=start)
    try:
        fmu = _fmu_file(task.fmu, task.fmu_sha256)
        # the batch's identity goes into run.json as the run is written: one write, so a
        # run directory that exists is a complete, stamped result
        result: Any = simulate(task.run.scenario, task.run.controller, task.run.seed,
                               task.run.overrides, out=task.run_dir, fmu=fmu,
                               logs=task.logs, extra_meta={"batch": _batch_stamp(task)})
    except Exception as exc:  # noqa: BLE001 - one bad run must not stop the batch
        result = exc
    _record(task, row, result)
    row["wall_time_s"] = time.perf_counter() - t0
    row["cpu_time_s"] = time.process_time() - c0
    return to_jsonable(row)


def execute_block(tasks: list[Task]) -> list[dict]:
    """Run batch members together in this process, lockstep
    (:func:`scorpio.pipeline.sim.lockstep.simulate_many`); return their results rows,
    in order (never raises). Each run's directory and row are those
    :func:`execute_run` gives it; a run's wall and CPU times are its share of the
    block's."""
    from scorpio.pipeline.sim.lockstep import RunRequest, simulate_many

    _one_thread_per_worker()
    start, t0, c0 = time.time(), time.perf_counter(), time.process_time()
    worker = f"{os.uname().nodename}:{os.getpid()}"
    rows = [_row(t.run, t.run_id, "failed", worker=worker, start_time=start) for t in tasks]
    recorded: set[int] = set()

    def on_result(i: int, result: Any) -> None:
        recorded.add(i)
        _record(tasks[i], rows[i], result)

    try:
        fmu = _fmu_file(tasks[0].fmu, tasks[0].fmu_sha256)
        requests = [RunRequest(t.run.scenario, t.run.controller, t.run.seed, t.run.overrides,
                               out=t.run_dir, extra_meta={"batch": _batch_stamp(t)})
                    for t in tasks]
        # each row as its run finishes; the runs' time series are not kept
        simulate_many(requests, fmu=fmu, logs=tasks[0].logs, keep=False,
                      on_result=on_result)
    except Exception as exc:  # noqa: BLE001 - one bad block must not stop the batch
        for i, (task, row) in enumerate(zip(tasks, rows, strict=True)):
            if i not in recorded:
                _record(task, row, exc)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    for row in rows:
        row["wall_time_s"] = wall / len(tasks)
        row["cpu_time_s"] = cpu / len(tasks)
    return [to_jsonable(r) for r in rows]


def _record(task: Task, row: dict, result: Any) -> None:
    """A run's outcome into its results row (an exception: the run failed to start)."""
    if isinstance(result, Exception):
        row["error"] = f"{type(result).__name__}: {result}"
        _write_failed(Path(task.run_dir), task, row["error"])
        return
    row.update(status=result.status, error=result.error, fell=result.fell,
               t_fall=result.t_fall)
    row.update({f"m.{k}": v for k, v in result.metrics.items()})
    if task.reduce and result.status == "complete":
        try:
            row.update(reduction(task.reduce, result.timeseries))
        except Exception as exc:  # noqa: BLE001 - the row says so; the batch goes on
            row.update(status="failed", error=f"reduce {task.reduce}: "
                       f"{type(exc).__name__}: {exc}")


def execute_unit(tasks: list[Task], lockstep: bool) -> list[dict]:
    """A unit of work of a worker: its runs lockstep (:func:`execute_block`), or one
    after the other (:func:`execute_run`, ``--no-lockstep``)."""
    if lockstep:
        return execute_block(tasks)
    return [execute_run(t) for t in tasks]


def _batch_stamp(task: Task) -> dict:
    """The batch's identity of a run (label, run id), kept in its run.json."""
    return {"label": task.run.label, "run_id": task.run_id, "variant": task.run.variant,
            "overrides": task.run.overrides}


def _write_failed(run_dir: Path, task: Task, error: str) -> None:
    """A run that failed before its results were written still gets a run directory:
    its run.json flags it failed with the error. Written under a temporary name and
    renamed, like every run directory; if even that cannot be written (a full disk),
    nothing is left under the run's name and the batch's table records the failure."""
    try:
        with atomic_dir(run_dir, kind="failed", command="simulate") as tmp:
            write_json(tmp / "run.json", {"status": "failed", "error": error,
                                          "batch": _batch_stamp(task)}, durable=False)
    except (OSError, RunFailed):
        pass


def _failed(task: Task, error: str) -> dict:
    """Record a run that its executor lost (its worker died): flagged run.json, row."""
    _write_failed(Path(task.run_dir), task, error)
    return to_jsonable(_row(task.run, task.run_id, "failed", error=error))


def completed_row(run_dir: Path, rid: str) -> tuple[dict, dict] | None:
    """``(run.json, metrics.json)`` of a run already complete with this run id, else None
    (:meth:`scorpio.pipeline.sim.rundir.RunDir.completed`)."""
    return RunDir(run_dir).completed(rid)


def _row_from_disk(run: RunSpec, rid: str, meta: dict, metrics: dict,
                   run_dir: Path | None = None, reduce: str | None = None) -> dict:
    row = _row(run, rid, meta["status"], error=meta.get("error"), fell=meta.get("fell"),
               t_fall=meta.get("t_fall"), worker="resumed",
               wall_time_s=meta.get("sim_wall_time_s"))
    row.update({f"m.{k}": v for k, v in metrics.items()})
    if reduce and run_dir is not None and meta["status"] == "complete":
        # a resumed run's reduction from the time series it wrote (the same function)
        row.update(reduction(reduce, RunDir(run_dir).timeseries()))
    return to_jsonable(row)


def _expected_costs(tasks: list[Task]) -> list[float]:
    """Each run's simulated duration, s (its cost is about proportional to it)."""
    from scorpio.pipeline.sim import scenario as scenario_mod
    from scorpio.pipeline.sim.runner import split_overrides

    durations: dict[str, float] = {}
    out = []
    for t in tasks:
        sc_over, _ = split_overrides(t.run.overrides)
        if "duration" in sc_over:
            out.append(float(sc_over["duration"]))
            continue
        if t.run.scenario not in durations:
            durations[t.run.scenario] = float(
                scenario_mod.load(t.run.scenario).get("duration", 0.0))
        out.append(durations[t.run.scenario])
    return out


def _longest_first(tasks: list[Task]) -> list[tuple[Task, float]]:
    """The runs with their expected costs, longest first (stable for equal costs)."""
    pairs = list(zip(tasks, _expected_costs(tasks), strict=True))
    return sorted(pairs, key=lambda tc: tc[1], reverse=True)


def _group_key(task: Task, duration: float) -> tuple:
    """What runs that may share a lockstep block have in common, read from the spec and
    the run's simulated ``duration`` (s, :func:`_expected_costs`) alone (cheap: nothing
    is resolved). Runs of different scenarios with one timeline share a block (a tuning
    batch's ``mode_switch`` and ``push_150N`` runs, both 10 s: one block of twice the
    runs, so the array controller's fixed per-tick cost is paid once for both). The
    worker groups a unit again by the exact key (:func:`scorpio.controllers.array
    .block_key`, the scenario's timeline, its FMU), so this decides only how full the
    blocks are, never a result."""
    r = task.run
    over = r.overrides or {}
    # (a block takes each run's own measurement delay: delay_steps does not split it)
    timeline = tuple(sorted((k, repr(v)) for k, v in over.items()
                            if k in ("dt", "fmi_version")))
    structure = tuple(sorted((k, repr(v)) for k, v in over.items()
                             if k.startswith("ctl.") and not isinstance(v, float)))
    return (r.controller, task.fmu_sha256, duration, timeline, structure)


def plan_units(tasks: list[Task], workers: int, lockstep: bool = True,
               max_block: int | None = None) -> list[list[Task]]:
    """The units of work of a batch, longest first.

    Without lockstep, one run per unit. With lockstep, the runs are grouped by
    :func:`_group_key`; a group of fewer than
    :data:`~scorpio.pipeline.sim.lockstep.MIN_BLOCK` runs goes one run per unit, a larger
    one is cut into equal blocks of about ``ceil(runs / (2 * workers))`` runs (at least
    ``MIN_BLOCK``, at most :data:`~scorpio.pipeline.sim.lockstep.MAX_BLOCK`): large
    blocks step many runs per call, and two units per worker keep every worker busy.
    """
    if not lockstep:
        return [[t] for t, _ in _longest_first(tasks)]
    from scorpio.pipeline.sim.lockstep import MAX_BLOCK, MIN_BLOCK

    cap = max_block or MAX_BLOCK
    size = max(MIN_BLOCK, min(cap, -(-len(tasks) // (2 * max(1, workers)))))
    groups: dict[tuple, list[tuple[Task, float]]] = {}
    for t, c in _longest_first(tasks):
        groups.setdefault(_group_key(t, c), []).append((t, c))
    units: list[tuple[float, list[Task]]] = []
    for members in groups.values():
        if len(members) < MIN_BLOCK:
            # too few for a block to pay off: one at a time (lockstep.MIN_BLOCK)
            units.extend((c, [t]) for t, c in members)
            continue
        n_blocks = max(1, len(members) // size)
        per = -(-len(members) // n_blocks)  # equal blocks: 50 in 25 + 25, not 24 + 24 + 2
        for b in range(0, len(members), per):
            part = members[b:b + per]
            # a block's cost: its duration times its runs plus the per-step cost all
            # runs share (numpy's per-call overhead, ~64 runs' worth: bench_lockstep.py)
            units.append((max(c for _, c in part) * (64 + len(part)), [t for t, _ in part]))
    units.sort(key=lambda u: u[0], reverse=True)
    return [u for _, u in units]


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold a Ctrl-C until the block has ended, then raise it as the handler would.

    ``pool.submit`` may start a worker: the forkserver forks it on request and the pid
    comes back after. A KeyboardInterrupt between the two (a SIGINT to the batch or
    tune process alone, `scorpio tune` starting a pool per ask-batch) left a worker the
    pool did not know: the parent ended, the pool's semaphores were unlinked, and the
    orphan printed a FileNotFoundError traceback as it unpickled them."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    prev = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, prev)
        if got and prev is not signal.SIG_IGN:
            if callable(prev):
                prev(signal.SIGINT, None)  # the entry point's handler: remember, raise
            raise KeyboardInterrupt


def _end_with_parent(parent: int) -> None:
    """Worker initializer: end this worker soon after the batch process is gone.

    The workers are children of the forkserver, not of the batch process, and block in
    their run: a batch process killed (SIGKILL, a closed terminal) left them running
    for tens of seconds. A daemon thread checks every 0.2 s that the batch process is
    alive (``kill(pid, 0)``; Linux's PR_SET_PDEATHSIG would watch the forkserver) and
    ends the worker when it is not; its run directory is written under a temporary
    name, so nothing incomplete is left under a final name.
    """
    import threading

    def watch() -> None:
        while True:
            time.sleep(0.2)
            try:
                os.kill(parent, 0)
            except ProcessLookupError:
                os._exit(1)
            except OSError:
                pass
            if os.getppid() == 1:  # the forkserver is gone too (orphaned)
                os._exit(1)

    threading.Thread(target=watch, name="end-with-parent", daemon=True).start()


#: the lock file of a batch directory: one batch (or --resume) at a time
LOCK_NAME = ".scorpio-batch.lock"


@contextmanager
def batch_lock(out: Path) -> Iterator[None]:
    """Hold ``OUT/.scorpio-batch.lock`` while a batch runs in ``out``.

    The lock is an ``flock`` on the file, which also holds the owner's pid: the kernel
    releases it when its owner dies, so a lock file left by a killed batch is stale and
    is taken over (a warning of this module's logger: on stderr unless the caller
    configured logging). A second batch or a ``--resume`` started while one
    runs is refused with one line naming the owner's pid.
    """
    import fcntl

    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ConfigError(f"{out}: exists and is not a directory") from None
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create ({exc.strerror})") from None
    path = out / LOCK_NAME
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise ConfigError(f"{path}: cannot create the batch lock ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise ConfigError(f"{out}: another batch (pid {owner}) is running in it; "
                              "wait for it to end, or use another --out") from None
        # the file may have been removed by its previous owner between our open and
        # our lock: then the lock is on a file no one else sees; take it again
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    stale = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    if stale:
        # logging, not print: the library does not write to the terminal itself; with no
        # logging configured, Python's last-resort handler prints the line on stderr
        _LOG.warning("note: %s: stale lock of pid %s (no longer running) taken over",
                     path, stale)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    try:
        yield
    finally:
        try:
            path.unlink()
        except OSError:
            pass
        os.close(fd)


class _LocalExecutor:
    """Local worker processes with bounded in-flight work and pool restarts."""

    def __init__(self, workers: int, lockstep: bool = True) -> None:
        self.workers = max(1, int(workers))
        self.lockstep = lockstep

    def run(self, tasks: list[Task], on_row: Callable[[dict], None],
            on_start: Callable[[], None]) -> None:
        import multiprocessing as mp

        # units of work (lockstep blocks, or single runs), longest first, so the batch
        # does not end with one worker busy on a long unit while the others idle;
        # `pending` pops from its end
        pending = list(reversed(plan_units(tasks, self.workers, self.lockstep)))
        tries: dict[str, int] = {}
        # forkserver: workers fork from a clean server process (no threads, unlike this
        # one with its progress bar) that has imported the runner once, so a worker
        # starts in milliseconds with everything loaded instead of re-importing it all
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(worker_imports(tasks[0].logs))
        on_start()
        while pending:
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                       initializer=_end_with_parent, initargs=(os.getpid(),))
            inflight: dict = {}
            broken = False
            interrupted = True
            try:
                while pending or inflight:
                    # two units per worker in flight: a worker never waits for the parent
                    while pending and len(inflight) < 2 * self.workers:
                        u = pending.pop()
                        with _sigint_deferred():
                            inflight[pool.submit(execute_unit, u, self.lockstep)] = u
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    for fut in done:
                        u = inflight.pop(fut)
                        try:
                            rows = fut.result()
                        except BrokenProcessPool:
                            broken = True
                            self._retry_or_fail(u, tries, pending, on_row)
                            continue
                        for row in rows:
                            on_row(row)
                    if broken:
                        for fut, u in list(inflight.items()):
                            # a unit that finished before the pool broke keeps its result
                            if fut.done() and not fut.cancelled() and fut.exception() is None:
                                for row in fut.result():
                                    on_row(row)
                            else:
                                self._retry_or_fail(u, tries, pending, on_row)
                        inflight.clear()
                        break
                interrupted = False
            finally:
                pool.shutdown(wait=not broken, cancel_futures=True)
                if interrupted:
                    # Ctrl-C (or an error) while units were in flight: the workers finish
                    # them and write their run directories; their rows go into the table
                    # too, so that results.parquet lists every run complete on disk (the
                    # killed-worker test saw 8 run directories and 7 rows)
                    for fut in inflight:
                        if fut.done() and not fut.cancelled() and fut.exception() is None:
                            for row in fut.result():
                                on_row(row)

    @staticmethod
    def _retry_or_fail(unit: list[Task], tries: dict, pending: list, on_row) -> None:
        """A unit whose worker died: each of its runs once more, alone in its own unit
        (one run that kills its worker then takes no other run with it), then failed."""
        for t in unit:
            n = tries.get(t.run_id, 0) + 1
            tries[t.run_id] = n
            if n <= 1:
                pending.append([t])
                continue
            err = "worker process died (twice) while running this run"
            on_row(_failed(t, err))


#: How long reaching a ``--scheduler`` may take (TCP connect with Dask's retries, then
#: Dask's handshake) before the batch ends with a one-line error, s.
SCHEDULER_TIMEOUT_S = 10.0


def check_scheduler(address: str) -> str:
    """Validate a Dask scheduler address; return it as ``scheme://host:port``.

    The address is parsed by Dask's own parser (``distributed.comm.addressing``; no
    scheme means ``tcp://``) and its transport looked up in Dask's registry; the host
    must be non-empty and the port in 1..65535. Anything else is a one-line
    :class:`~scorpio.errors.ConfigError` naming the address. Nothing is contacted.
    """
    from distributed.comm.addressing import parse_address, parse_host_port, unparse_host_port
    from distributed.comm.registry import get_backend

    where = f"--scheduler {address!r}"
    expected = "expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786"
    try:
        scheme, loc = parse_address(address.strip())
        get_backend(scheme)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}; {expected}") from None
    if scheme == "inproc":
        raise ConfigError(f"{where}: an in-process address cannot be reached; {expected}")
    try:
        host, port = parse_host_port(loc)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}; {expected}") from None
    if not host or host != host.strip() or any(c.isspace() for c in host):
        raise ConfigError(f"{where}: no host name; {expected}")
    if not 1 <= port <= 65535:
        raise ConfigError(f"{where}: port {port} is not in 1..65535; {expected}")
    return f"{scheme}://{unparse_host_port(host, port)}"


def probe_scheduler(address: str, timeout_s: float = SCHEDULER_TIMEOUT_S) -> None:
    """Reach the Dask scheduler at ``address`` (checked by :func:`check_scheduler`) and
    complete Dask's handshake within ``timeout_s`` seconds, or raise a one-line
    :class:`~scorpio.errors.ConfigError`.

    Why before ``distributed.Client``: Dask bounds the TCP connect by its timeout but
    not the handshake read after it, so a port that accepts and stays silent (not a
    Dask scheduler) made ``Client`` wait forever, and one that answers with other bytes
    ended in Dask's deserialisation errors (a MemoryError for an HTTP reply).
    """
    import asyncio

    from distributed.comm import connect

    async def reach() -> None:
        comm = await connect(address, timeout=timeout_s)
        await comm.close()

    try:
        asyncio.run(asyncio.wait_for(reach(), timeout_s))
    except Exception as exc:  # noqa: BLE001 - refused, silent, not Dask's protocol, ...
        msg = " ".join(str(exc).split())[:200] or type(exc).__name__
        if isinstance(exc, TimeoutError) or msg.startswith("Timed out"):
            # ours (a silent port) or Dask's (refused until the end): the same words
            raise ConfigError(f"--scheduler {address}: no Dask scheduler answered within "
                              f"{timeout_s:g} s") from None
        raise ConfigError(f"--scheduler {address}: not a Dask scheduler, or it broke the "
                          f"connection ({msg})") from None


class _DaskExecutor:
    """Runs on a Dask cluster: an existing scheduler, or a LocalCluster we start."""

    def __init__(self, scheduler: str | None = None, local_workers: int | None = None,
                 lockstep: bool = True) -> None:
        self.scheduler = scheduler
        self.local_workers = local_workers
        self.lockstep = lockstep

    def run(self, tasks: list[Task], on_row: Callable[[dict], None],
            on_start: Callable[[], None]) -> None:
        from distributed import Client, as_completed

        cluster = None
        if self.scheduler:
            try:
                client = Client(self.scheduler, timeout=SCHEDULER_TIMEOUT_S)
            except Exception as exc:  # noqa: BLE001 - it answered the probe, then not
                msg = " ".join(str(exc).split())[:200] or type(exc).__name__
                raise ConfigError(f"--scheduler {self.scheduler}: cannot connect "
                                  f"({msg})") from None
        else:
            # run_batch asks for a LocalCluster with its size, or names a scheduler
            assert self.local_workers is not None
            cluster = _start_local_cluster(self.local_workers, tasks[0].logs)
            client = Client(cluster)
        on_start()
        try:
            # the FMU goes to the workers once as bytes; each writes it to its own cache
            fmu_bytes = {}
            for t in tasks:
                if t.fmu_sha256 not in fmu_bytes:
                    data = Path(t.fmu).read_bytes() if isinstance(t.fmu, str) else t.fmu
                    fmu_bytes[t.fmu_sha256] = client.scatter(data, broadcast=True)
            # Runs are grouped into chunks, a Dask task each: lockstep blocks
            # (plan_units, as for local workers), or without lockstep runs in chunks
            # that shrink towards the end of the batch (_chunks): a run takes ~0.05-1 s
            # and Dask's per-task cost (scheduling, transfers) would otherwise be a
            # visible share of it. A chunk is retried (retries=1) or reported failed as
            # a whole by Dask.
            n_workers = max(1, len(client.scheduler_info().get("workers", {})) or 1)
            chunks = (plan_units(tasks, n_workers, True) if self.lockstep
                      else _chunks(tasks, n_workers))
            futures = {}
            for i, chunk in enumerate(chunks):
                remote = [Task(t.run, t.run_id, t.run_dir, t.logs, b"", t.fmu_sha256,
                               t.reduce) for t in chunk]
                fut = client.submit(_execute_chunk, remote, fmu_bytes[chunk[0].fmu_sha256],
                                    self.lockstep, key=f"runs-{i}-{chunk[0].run_id}",
                                    retries=1, pure=False)
                futures[fut] = chunk
            for fut in as_completed(list(futures)):
                chunk = futures[fut]
                try:
                    rows = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker and the like
                    err = f"{type(exc).__name__}: {exc}"
                    rows = [_failed(t, err) for t in chunk]
                for row in rows:
                    on_row(row)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def _start_local_cluster(workers: int, logs: str = "none"):
    """A ``LocalCluster`` of ``workers`` single-threaded worker processes on this machine.

    The workers are forked from this process (Dask's ``multiprocessing-method``
    ``fork``) instead of spawned, when Dask's default (``spawn``) is in effect: a
    spawned worker starts a new interpreter and imports Dask and then the runner
    (pandas, pyarrow, fmpy), ~1.6 s before the first run on this machine against
    ~0.3 s forked, on batches that take seconds (benchmarks/bench_batch.py). What the
    workers need (:func:`worker_imports`) is imported here first, so they inherit it.
    Forking is safe here because nothing but Dask's own threads runs in this process
    while the cluster starts (``scorpio batch`` starts its progress display only once
    the workers are up). A worker that Dask restarts later (after its process died) is
    spawned as usual.
    """
    import importlib

    import dask
    from distributed import LocalCluster

    for name in worker_imports(logs):
        importlib.import_module(name)

    settings = {
        # Dask's statistical profiler samples every thread's stack every 10 ms; on
        # these CPU-bound pure-Python runs that costs ~10 % of a run (measured in
        # benchmarks/bench_batch.py), so the cluster we start runs without it
        "distributed.worker.profile.enabled": False,
        # A worker's event loop wakes ~100 times a second by default, and each
        # wake-up takes the GIL from the thread running the batch's runs (or the core
        # of the other worker): runs took 10-25 % longer in a worker's task thread
        # than in its event-loop thread (medians of 16 pairs, three times each). The
        # three most frequent timers are slowed: the check that the loop is not
        # blocked (20 ms; only its "unresponsive" warnings depend on it), the memory
        # monitor (100 ms; it still pauses or restarts a worker near its memory limit,
        # a second later at most) and the system monitor (500 ms; it feeds only the
        # dashboard, which this cluster does not start). Runs then took 0-5 % longer.
        "distributed.admin.tick.interval": "1s",
        "distributed.worker.memory.monitor-interval": "1s",
        "distributed.admin.system-monitor.interval": "2s",
    }
    if dask.config.get("distributed.worker.multiprocessing-method") == "spawn":
        settings["distributed.worker.multiprocessing-method"] = "fork"
    with dask.config.set(settings):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=None)


def _chunks(tasks: list[Task], workers: int, per_worker: int = 2) -> list[list[Task]]:
    """Group the runs, longest first, into chunks of shrinking cost ("guided" scheduling).

    Each chunk takes about ``1 / (per_worker * workers)`` of the cost still to
    group, so the first chunks are large (few Dask tasks, little per-task cost) and the
    last are single runs that even out the workers' finishing times: with equal chunks,
    one worker still busy on its last chunk left the other idle for up to 1.5 s of a
    6 s batch on this machine. Dask hands the chunks out in the order they are
    submitted, as workers free up.
    """
    ordered = _longest_first(tasks)
    remaining = sum(c for _, c in ordered)
    chunks: list[list[Task]] = []
    i = 0
    while i < len(ordered):
        target = remaining / (per_worker * max(1, workers))
        chunk: list[Task] = []
        cost = 0.0
        while i < len(ordered) and (not chunk or cost + ordered[i][1] <= target):
            cost += ordered[i][1]
            chunk.append(ordered[i][0])
            i += 1
        remaining -= cost
        chunks.append(chunk)
    return chunks


def _execute_chunk(tasks: list[Task], fmu: bytes, lockstep: bool = False) -> list[dict]:
    """Run a chunk of batch members in a Dask worker (the FMU arrives as bytes): a
    lockstep block, or one run after the other."""
    for task in tasks:
        task.fmu = fmu
    return execute_unit(tasks, lockstep)


def prepare(spec: BatchSpec, out: Path, resume: bool, logs: str | None,
            fmu: Path | None = None,
            reduce: str | None = None) -> tuple[list[Task], list[dict], dict]:
    """Plan a batch: (tasks to run, rows already complete, batch.json content)."""
    from scorpio.fmu.build import fmu_path
    from scorpio.fmu.driver import extracted

    out = Path(out)
    fmu = Path(fmu) if fmu else fmu_path(2)
    _, sha = extracted(fmu)
    version = code_version(sha)
    info_path = out / "batch.json"
    if info_path.exists():
        old = load_batch_info(out)
        if old.get("spec_hash") != spec.spec_hash():
            raise ConfigError(f"{out}: holds another batch ({old.get('name')}); "
                              f"use another --out")
        if not resume:
            raise ConfigError(f"{out}: a batch is already there; add --resume to finish "
                              f"it or choose another --out")
    elif out.exists() and any(p.name not in (LOCK_NAME, MARKER) for p in out.iterdir()):
        raise ConfigError(f"{out}: exists and is not a batch directory")
    logs = logs or spec.data["logs"]
    tasks, done = [], []
    ids = {}
    for r in spec.runs:
        rid = run_id(r, version)
        ids[r.label] = rid
        run_dir = out / "runs" / r.dirname()
        prev = completed_row(run_dir, rid) if resume else None
        if prev is not None:
            done.append(_row_from_disk(r, rid, *prev, run_dir=run_dir, reduce=reduce))
        else:
            tasks.append(Task(r, rid, str(run_dir), logs, str(fmu), sha, reduce))
    info = {"name": spec.name, "source": spec.source, "spec": spec.data,
            "spec_hash": spec.spec_hash(), "code_version": version, "fmu_sha256": sha,
            "runs": [{"label": r.label, "run_id": ids[r.label], "dir": r.dirname()}
                     for r in spec.runs]}
    return tasks, done, info


_LEADING = ("label", "scenario", "controller", "variant", "seed", "run_id", "status", "error",
            "fell", "t_fall")


def _column_order(columns: Iterable[str]) -> list[str]:
    """A fixed column order (configuration, overrides, outcome, metrics, timings), so the
    table does not depend on the order in which runs happened to finish."""
    cols = list(columns)
    lead = [c for c in _LEADING if c in cols]
    sets = sorted(c for c in cols if c.startswith("set."))
    metrics = sorted(c for c in cols if c.startswith("m."))
    rest = sorted(set(cols) - set(lead) - set(sets) - set(metrics))
    return lead + sets + metrics + rest


def write_results(out: Path, rows: Iterable[dict]) -> pd.DataFrame:
    """Write ``results.parquet`` atomically, one row per run sorted by label, columns in
    a fixed order."""
    df = pd.DataFrame(list(rows))
    if len(df):
        df = df.sort_values("label", kind="stable").reset_index(drop=True)
        df = df[_column_order(df.columns)]
    try:
        with atomic_path(out / "results.parquet") as tmp:
            df.to_parquet(tmp, index=False)
    except OSError as exc:  # disk full: the previous results.parquet stays as it was
        raise disk_error(out / "results.parquet", exc) from None
    return df


def run_batch(spec: BatchSpec, out: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, dask_local: int | None = None,
              resume: bool = False, logs: str | None = None, fmu: Path | None = None,
              progress: Callable[[int, int, dict | None], None] | None = None,
              summary: bool = True, force: bool = False,
              lockstep: bool = True, reduce: str | None = None) -> pd.DataFrame:
    """Run (or finish) a batch and write its directory; return the results table.

    Parameters
    ----------
    spec : BatchSpec
    out : path
        Batch directory.
    workers : int, optional
        Local worker processes (default: the core count).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); a malformed one
        (:func:`check_scheduler`), or one that does not answer within
        :data:`SCHEDULER_TIMEOUT_S` (:func:`probe_scheduler`), is a one-line ConfigError
        before anything is written.
    dask_local : int, optional
        Start a Dask ``LocalCluster`` with this many single-threaded worker processes.
    resume : bool
        Skip runs already complete with the same run id; retry failed and missing ones.
    logs : {"all", "mcap", "none"}, optional
        Logs each run writes (default: the spec's ``logs``).
    progress : callable, optional
        ``progress(done, total, None)`` once the workers are up, then
        ``progress(done, total, row)`` after each run.
    summary : bool
        Write ``summary.md``, ``summary.csv`` and the figures (``scorpio tune`` does not:
        its batches of ten trials spent a third of their time drawing them).
    force : bool
        Let the batch replace a directory another scorpio command wrote (the output
        policy, :func:`scorpio.pipeline.output.claim_output`).
    lockstep : bool
        Step the runs that share a timeline together in blocks (the default,
        :mod:`scorpio.pipeline.sim.lockstep`); False runs them one at a time
        (``--no-lockstep``). The results are the same.
    reduce : str, optional
        ``scorpio.MODULE:FUNCTION`` applied in the worker to each complete run's time
        series (:func:`reduction`), its values added to the run's row as ``r.KEY``:
        how ``scorpio tune`` gets its objectives without reading every time series back
        in the calling process. A resumed run's is computed from its directory.
    """
    out = Path(out)
    if sum(x is not None for x in (scheduler, dask_local)) + (workers is not None) > 1:
        raise ConfigError("choose one of --workers, --scheduler, --dask-local")
    if scheduler is not None:
        # before anything is written: a wrong address leaves no batch directory behind
        scheduler = check_scheduler(scheduler)
        probe_scheduler(scheduler)
    claim_output(out, "batch", force=force, inputs=[spec.source] if spec.source else ())
    with batch_lock(out):
        return _run_locked(spec, out, workers, scheduler, dask_local, resume, logs, fmu,
                           progress, summary, lockstep, reduce)


def _run_locked(spec: BatchSpec, out: Path, workers: int | None, scheduler: str | None,
                dask_local: int | None, resume: bool, logs: str | None, fmu: Path | None,
                progress: Callable[[int, int, dict | None], None] | None,
                summary: bool = True, lockstep: bool = True,
                reduce: str | None = None) -> pd.DataFrame:
    """:func:`run_batch` once the batch directory's lock is held."""
    t_start = time.perf_counter()
    tasks, rows, info = prepare(spec, out, resume, logs, fmu, reduce)
    t_prepared = time.perf_counter()
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise disk_error(out / "runs", exc) from None
    write_json(out / "batch.json", info)
    total = len(spec.runs)
    last_write = [time.monotonic()]
    last_row = [time.perf_counter()]

    def on_row(row: dict) -> None:
        last_row[0] = time.perf_counter()
        rows.append(row)
        if progress is not None:
            progress(len(rows), total, row)
        if time.monotonic() - last_write[0] > 10.0:
            write_results(out, rows)
            last_write[0] = time.monotonic()

    def on_start() -> None:
        # called once the workers are up: a caller's progress display (and its thread)
        # starts only then (see _start_local_cluster)
        if progress is not None:
            progress(len(rows), total, None)

    if tasks:
        ex: _DaskExecutor | _LocalExecutor
        if scheduler or dask_local:
            ex = _DaskExecutor(scheduler, dask_local, lockstep)
        else:
            ex = _LocalExecutor(workers or os.cpu_count() or 1, lockstep)
        try:
            ex.run(tasks, on_row, on_start)
        finally:
            write_results(out, rows)
    else:
        on_start()
    df = write_results(out, rows)
    t_executed = time.perf_counter()
    from scorpio.pipeline.batch.summary import write_summary

    try:
        if summary:
            write_summary(out, df)
    except OSError as exc:
        raise disk_error(Path(exc.filename) if exc.filename else out, exc) from None
    # phase timings, for the benchmark (benchmarks/bench_batch.py): executing ends with
    # the last run's result; stopping the workers or the cluster is the teardown
    t_last = max(last_row[0], t_prepared)
    df.attrs["timings"] = {"prepare_s": t_prepared - t_start,
                           "execute_s": t_last - t_prepared,
                           "teardown_s": t_executed - t_last,
                           "summary_s": time.perf_counter() - t_executed}
    return df


def load_batch_info(out: Path) -> dict:
    """``OUT/batch.json``, checked: a one-line ConfigError when it is missing, cut short,
    not JSON or not the batch's table (``[]``, runs without label, id or dir)."""
    path = Path(out) / "batch.json"
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{out}: not a batch directory (no batch.json)") from None
    except NotADirectoryError:
        raise ConfigError(f"{out}: not a directory") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc}); the file is damaged, "
                          "start the batch again in another --out") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    runs = info.get("runs") if isinstance(info, dict) else None
    if (not isinstance(runs, list) or not isinstance(info.get("spec_hash"), str)
            or not all(isinstance(r, dict) and all(isinstance(r.get(k), str)
                                                   for k in ("label", "run_id", "dir"))
                       for r in runs)):
        raise ConfigError(f"{path}: not a batch table (expected an object with "
                          "'spec_hash' and 'runs' [{label, run_id, dir}]); the file is "
                          "damaged, start the batch again in another --out")
    return info


def status(out: str | Path) -> dict:
    """Progress of a batch directory: counts per status and the failures."""
    out = Path(out)
    info = load_batch_info(out)
    counts = {"complete": 0, "failed": 0, "interrupted": 0, "missing": 0}
    failures = []
    for r in info["runs"]:
        try:
            meta = RunDir(out / "runs" / r["dir"]).meta()
        except ConfigError:
            meta = None
        if meta is None:
            counts["missing"] += 1
            continue
        st = str(meta.get("status", "missing"))
        if meta.get("batch", {}).get("run_id") != r["run_id"]:
            st = "missing"  # a result of other code or configuration
        counts[st] = counts.get(st, 0) + 1
        if st in ("failed", "interrupted"):
            failures.append((r["label"], meta.get("error")))
    return {"name": info["name"], "total": len(info["runs"]), "counts": counts,
            "failures": failures}


def results_digest(df: pd.DataFrame) -> str:
    """A hash of a results table without its timing columns (for equality checks)."""
    keep = df.drop(columns=[c for c in TIMING_COLUMNS if c in df.columns])
    keep = keep.sort_values("label").reset_index(drop=True)
    return hashlib.sha256(pd.util.hash_pandas_object(keep, index=False).values.tobytes()
                          ).hexdigest()
