"""A batch on a real, separately started Dask cluster: a ``dask scheduler`` and two
``dask worker`` processes on 127.0.0.1 (subprocesses of this test, on free ports, torn
down at the end), reached with ``run_batch(scheduler=...)`` as ``--scheduler`` does.

The verdict is not timing-based: the cluster's results (lockstep blocks, one Dask task
each) must be bit-identical (without the timing columns) to the same batch run by one
local worker, and to the batch run one run at a time (``--no-lockstep``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scorpio.pipeline.batch import spec as batch_spec
from scorpio.pipeline.batch.engine import results_digest, run_batch

SPEC = """
description = "a batch for a separately started cluster"
scenarios = ["stand", "push_150N"]
controllers = ["pid", "anc"]
seeds = {count = 12}
logs = "none"

[grid]
"duration" = [1.0]
"plant.M" = [150.0, 170.0]
"""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask(*args: str, env: dict, log: Path) -> subprocess.Popen:
    """``dask ARGS`` of this interpreter's environment, its output to ``log``."""
    cmd = [sys.executable, "-m", "distributed.cli.dask_" + args[0], *args[1:]]
    fh = open(log, "wb")  # noqa: SIM115 - closed with the process in the fixture
    return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


@pytest.fixture
def cluster(tmp_path):
    """``tcp://127.0.0.1:PORT`` of a scheduler with two single-threaded workers."""
    from distributed import Client

    env = {**os.environ, "SCORPIO_CACHE": str(tmp_path / "cache"),
           "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs: list[subprocess.Popen] = []
    addr = None
    try:
        port = _free_port()
        addr = f"tcp://127.0.0.1:{port}"
        procs.append(_dask("scheduler", "--host", "127.0.0.1", "--port", str(port),
                           "--no-dashboard", env=env, log=tmp_path / "scheduler.log"))
        for k in (1, 2):
            procs.append(_dask("worker", addr, "--host", "127.0.0.1", "--nworkers", "1",
                               "--nthreads", "1", "--no-dashboard", "--name", f"w{k}",
                               env=env, log=tmp_path / f"worker{k}.log"))
        deadline = time.monotonic() + 90
        while True:  # the scheduler takes a moment to listen
            try:
                with Client(addr, timeout="5s") as client:
                    client.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
                break
            except OSError:
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                    logs = "\n".join((tmp_path / n).read_text(errors="replace")[-2000:]
                                     for n in ("scheduler.log", "worker1.log", "worker2.log"))
                    pytest.fail(f"the Dask cluster did not start:\n{logs}")
                time.sleep(0.5)
        yield addr
    finally:
        for p in reversed(procs):  # workers first, then the scheduler
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_a_batch_on_a_scheduler_and_two_workers_equals_the_local_batch(tmp_path, cluster):
    p = tmp_path / "small.toml"
    p.write_text(SPEC)
    spec = batch_spec.load(p)
    remote = run_batch(spec, tmp_path / "remote", scheduler=cluster)  # lockstep blocks
    local = run_batch(spec, tmp_path / "local", workers=1)
    one = run_batch(spec, tmp_path / "one", workers=2, lockstep=False)
    assert results_digest(one) == results_digest(local)
    assert len(remote) == len(spec.runs) == 96  # 24 runs per block: four lockstep blocks
    assert (remote["status"] == "complete").all()
    assert results_digest(remote) == results_digest(local)
    # the runs ran in the cluster's worker processes, not in this one
    assert not remote["worker"].str.endswith(f":{os.getpid()}").any()
    assert (tmp_path / "remote" / "summary.md").is_file()
    # every run directory is where the batch put it, written by the workers
    assert len(list((tmp_path / "remote" / "runs").iterdir())) == 96
