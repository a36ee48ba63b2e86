"""Batch jobs on real runs: local processes and a real Dask LocalCluster, failures, resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from proc_tools import batch_workers, dask_workers

from scorpio.errors import ConfigError
from scorpio.pipeline.batch import spec as batch_spec
from scorpio.pipeline.batch.engine import (
    _chunks,
    _expected_costs,
    prepare,
    results_digest,
    run_batch,
    status,
)

SPEC = """
description = "test batch"
scenarios = ["stand", "push_150N"]
controllers = ["pid", "anc_no_cog"]
seeds = [0, 1]
logs = "none"

[variants.anc_no_cog]
controller = "anc"
set = { "cog.enabled" = false }

[grid]
"duration" = [1.5]
"""


def write_spec(tmp_path, text=SPEC, name="small.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_spec_expansion_and_labels(tmp_path):
    spec = batch_spec.load(write_spec(tmp_path))
    assert len(spec.runs) == 2 * 2 * 2
    labels = [r.label for r in spec.runs]
    assert "push_150N/anc_no_cog/s1/duration=1.5" in labels
    r = next(r for r in spec.runs if r.variant == "anc_no_cog")
    assert r.controller == "anc" and r.overrides["ctl.cog.enabled"] is False


def test_spec_errors_name_file_and_key(tmp_path):
    with pytest.raises(ConfigError, match=r"small\.toml: key 'controllers\[0\]'"):
        batch_spec.load(write_spec(tmp_path, SPEC.replace('"pid", ', '"pdi", ')))
    with pytest.raises(ConfigError, match=r"small\.toml: unknown key 'scenario'"):
        batch_spec.load(write_spec(tmp_path, SPEC.replace("scenarios =", "scenario =")))
    bad = SPEC.replace('"duration" = [1.5]', '"plant.Mass" = [1.0]')
    with pytest.raises(ConfigError, match=r"plant\.Mass"):
        batch_spec.load(write_spec(tmp_path, bad))


def test_random_draws_follow_the_seed(tmp_path):
    text = SPEC.replace('[grid]\n"duration" = [1.5]',
                        '[random]\ncount = 3\n"plant.M" = {uniform = [160.0, 190.0]}')
    a = batch_spec.load(write_spec(tmp_path, text))
    b = batch_spec.load(write_spec(tmp_path, text))
    assert len(a.runs) == 2 * 2 * 2 * 3
    assert [r.overrides for r in a.runs] == [r.overrides for r in b.runs]
    ms = {r.overrides["plant.M"] for r in a.runs}
    assert len(ms) == 6 and all(160 <= m <= 190 for m in ms)


def test_local_and_dask_give_identical_results_and_failures_are_recorded(tmp_path):
    # a run that fails while it runs (the FMU's step refuses): a plant value outside its
    # physical range (plant.M = -1) is now refused when the batch is planned
    text = SPEC.replace('"duration" = [1.5]',
                        '"duration" = [1.5]\n"plant.tau_i" = [0.0015, 1e-300]')
    spec = batch_spec.load(write_spec(tmp_path, text))
    local = run_batch(spec, tmp_path / "local", workers=2)
    dask = run_batch(spec, tmp_path / "dask", dask_local=2)
    assert len(local) == len(spec.runs) == 16
    failed = local[local.status == "failed"]
    assert len(failed) == 8 and failed["label"].str.contains("plant.tau_i=1e-300").all()
    assert failed["error"].str.contains("RK4 sub-steps").all()
    complete = local[local.status == "complete"]
    assert complete["label"].str.contains("plant.tau_i=0.0015").all()
    assert results_digest(local) == results_digest(dask)
    assert (tmp_path / "local" / "summary.md").exists()
    assert status(tmp_path / "local")["counts"]["failed"] == 8


def test_cli_batch_with_a_failed_run_writes_everything_and_exits_4(tmp_path):
    text = (SPEC.replace('["stand", "push_150N"]', '["stand"]')
            .replace('["pid", "anc_no_cog"]', '["pid"]').replace("[0, 1]", "[0]")
            .replace('"duration" = [1.5]', '"duration" = [1.0]\n"plant.tau_i" = [0.0015, 1e-300]'))
    out = tmp_path / "b"
    p = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "batch",
                        str(write_spec(tmp_path, text)), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 4, p.stderr
    assert "1/2 runs complete, 1 failed" in p.stdout, p.stdout
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error: ")]
    assert errors == [f"error: 1 of 2 runs failed; `scorpio batch status {out}` lists "
                      "them, `--resume` retries them"], p.stderr
    df = pd.read_parquet(out / "results.parquet")  # the outputs are complete all the same
    assert sorted(df.status) == ["complete", "failed"] and (out / "summary.md").exists()
    st = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "batch", "status",
                         str(out)], capture_output=True, text=True, timeout=60)
    assert st.returncode == 0 and "failed  stand/pid/s0/" in st.stdout, st.stdout
    st = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "batch", "status",
                         str(out), "--json"], capture_output=True, text=True, timeout=60)
    status = json.loads(st.stdout)
    assert status["counts"]["complete"] == status["counts"]["failed"] == 1
    assert [f["label"] for f in status["failures"]] == \
        list(df.loc[df.status == "failed", "label"])


def test_resume_skips_complete_runs_and_existing_dir_needs_resume(tmp_path):
    spec = batch_spec.load(write_spec(tmp_path))
    first = run_batch(spec, tmp_path / "b", workers=1)
    with pytest.raises(ConfigError, match="--resume"):
        run_batch(spec, tmp_path / "b", workers=1)
    again = run_batch(spec, tmp_path / "b", workers=1, resume=True)
    assert (again["worker"] == "resumed").all()
    assert results_digest(first) == results_digest(again)


def test_resume_reruns_a_run_whose_parquet_was_cut_short(tmp_path):
    spec = batch_spec.load(write_spec(tmp_path))
    first = run_batch(spec, tmp_path / "b", workers=1)
    victim = sorted((tmp_path / "b" / "runs").iterdir())[0] / "timeseries.parquet"
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])  # power cut
    again = run_batch(spec, tmp_path / "b", workers=1, resume=True)
    assert (again["worker"] != "resumed").sum() == 1
    assert results_digest(first) == results_digest(again)


def test_dask_chunks_shrink_to_single_runs_and_hold_every_run_once(tmp_path):
    text = SPEC.replace("seeds = [0, 1]", "seeds = {count = 10}").replace(
        '"duration" = [1.5]', '"duration" = [1.5, 3.0, 6.0]')
    spec = batch_spec.load(write_spec(tmp_path, text))
    tasks, _, _ = prepare(spec, tmp_path / "b", False, None)
    chunks = _chunks(tasks, 2)
    assert sorted(t.run_id for c in chunks for t in c) == sorted(t.run_id for t in tasks)
    costs = [sum(_expected_costs(c)) for c in chunks]
    assert costs == sorted(costs, reverse=True)       # large chunks first
    assert len(chunks[0]) > 1 and len(chunks[-1]) == 1 == len(chunks[-2])
    assert len(chunks) < len(tasks) / 2              # far fewer Dask tasks than runs


def _scorpio(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "scorpio.pipeline", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _wait_for_runs(out: Path, n: int, timeout: float = 120.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        runs = out / "runs"
        if runs.exists() and sum((d / "run.json").exists() for d in runs.iterdir()) >= n:
            return
        time.sleep(0.05)
    raise AssertionError("batch made no progress")


LONG = SPEC.replace("seeds = [0, 1]", "seeds = {count = 6}").replace("[1.5]", "[30.0]")


def _kill_a_worker_mid_batch(tmp_path, executor: list[str], workers_of):
    """A reference batch, then the same batch by the CLI with one worker killed after
    the first runs; returns (spec path, reference results, batch dir, CLI process)."""
    spec_path = write_spec(tmp_path, LONG)
    reference = run_batch(batch_spec.load(spec_path), tmp_path / "ref", workers=2)
    out = tmp_path / "b"
    p = _scorpio("batch", str(spec_path), "--out", str(out), *executor)
    _wait_for_runs(out, 2)
    kids = workers_of(p.pid)
    assert len(kids) == 2, kids
    os.kill(kids[0], signal.SIGKILL)       # a worker dies mid-batch
    return spec_path, reference, out, p


def test_killed_worker_loses_nothing_and_interrupted_batch_resumes_identically(tmp_path):
    spec_path, reference, out, p = _kill_a_worker_mid_batch(
        tmp_path, ["--workers", "2"], batch_workers)
    _wait_for_runs(out, 8)
    p.send_signal(signal.SIGINT)           # then the whole batch is interrupted
    _, err = p.communicate(timeout=120)
    assert p.returncode in (0, 130), err
    df = pd.read_parquet(out / "results.parquet")
    done = df[df.status == "complete"]
    assert len(done) >= 8                  # no completed result lost
    p = _scorpio("batch", str(spec_path), "--out", str(out), "--workers", "2", "--resume")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    final = pd.read_parquet(out / "results.parquet")
    assert (final.status == "complete").all()
    assert results_digest(final) == results_digest(reference)


def test_dask_worker_killed_mid_batch_is_restarted_and_the_batch_completes(tmp_path):
    _, reference, out, p = _kill_a_worker_mid_batch(
        tmp_path, ["--dask-local", "2"], dask_workers)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    final = pd.read_parquet(out / "results.parquet")
    # Dask reruns the lost worker's chunk on the other worker or on its restarted one
    assert (final.status == "complete").all(), final[final.status != "complete"]
    assert results_digest(final) == results_digest(reference)


@pytest.mark.parametrize("change", ["cut", "grown"])
def test_resume_counts_a_run_complete_only_with_its_recorded_file_sizes(
        tmp_path: Path, change: str) -> None:
    # a candump log that lost or gained whole lines still ends with a newline, so the
    # structural check passes; run.json's file sizes see it
    from scorpio.pipeline.batch.engine import completed_row
    from scorpio.pipeline.sim.runner import simulate

    run = tmp_path / "r"
    simulate("stand", "anc", overrides={"duration": 0.5}, out=run, can_format="log",
             compute=False, extra_meta={"batch": {"run_id": "rid"}})
    meta = json.loads((run / "run.json").read_text())
    assert meta["file_sizes"]["can.log"] == (run / "can.log").stat().st_size
    assert completed_row(run, "rid") is not None
    log = run / "can.log"
    lines = log.read_bytes().splitlines(keepends=True)
    log.write_bytes(b"".join(lines[:-3] if change == "cut" else lines + lines[-2:]))
    assert completed_row(run, "rid") is None


# ------------------------------------------------- spec limits and scheduler addresses

BIG = ('scenarios = ["stand"]\ncontrollers = ["pid"]\n[random]\ncount = {count}\n'
       '"plant.M" = {{uniform = [160.0, 190.0]}}\n')


def _cli_batch(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "scorpio.pipeline", "batch", *args],
                          capture_output=True, text=True, timeout=300, cwd=cwd)


def _one_line_error(p, *words):
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
    assert "Traceback" not in p.stderr + p.stdout
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_random_count_above_the_ceiling_is_refused_before_expansion(tmp_path):
    spec = write_spec(tmp_path, BIG.format(count=1_000_000_000), "huge.toml")
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=r"huge\.toml: key 'random\.count': 1000000000 "
                                          r"draws .* above the limit of 2000000"):
        batch_spec.load(spec, allow_large=True)  # above the hard limit even with --yes
    spec = write_spec(tmp_path, BIG.format(count=200_000), "big.toml")
    with pytest.raises(ConfigError, match=r"big\.toml: key 'random\.count': 200000 draws "
                                          r"\(200000 runs\) is above the ceiling of "
                                          r"100000 runs .*--yes"):
        batch_spec.load(spec)
    assert time.monotonic() - t0 < 5.0  # nothing was expanded
    assert batch_spec.MAX_RUNS == 100_000  # the number `scorpio batch --help` gives
    # --yes lifts the ceiling (the check alone: expanding 200,000 runs takes ~25 s)
    batch_spec._check_size(str(spec), 200_000, 1, [], allow_large=True)
    # the product of the keys counts too: 4 seeds x 2 grid values x 20,000 draws
    with pytest.raises(ConfigError, match=r"keys 'scenarios' x 'controllers' x 'seeds' x "
                                          r"'grid' x 'random.count': 160000 runs"):
        batch_spec._check_size("s.toml", 20_000, 4, [2], allow_large=False)


def test_cli_refuses_a_huge_spec_in_one_line_and_writes_nothing(tmp_path):
    spec = write_spec(tmp_path, BIG.format(count=1_000_000_000), "huge.toml")
    out = tmp_path / "out"
    p = _cli_batch(str(spec), "--out", str(out))
    _one_line_error(p, "huge.toml", "random.count", "1000000000")
    p = _cli_batch(str(write_spec(tmp_path, BIG.format(count=3_000_000), "big.toml")),
                   "--out", str(out), "--yes")
    _one_line_error(p, "big.toml", "random.count", "limit of 2000000")
    assert not out.exists()


@pytest.mark.parametrize(("random", "match"), [
    ('count = -3\n"plant.M" = {uniform = [160.0, 190.0]}', r"random\.count.*got -3"),
    ('count = 2.5\n"plant.M" = {uniform = [160.0, 190.0]}', r"random\.count.*got 2\.5"),
    ('count = true\n"plant.M" = {uniform = [160.0, 190.0]}', r"random\.count.*got True"),
    ("count = 5", r"random\.count': 5 draws of nothing"),
    ('count = 2\n"plant.M" = {uniform = [0.0, 1e300]}',
     r"random\.plant\.M': the range's end 0\.0 .*must be > 0"),
    ('count = 2\n"duration" = {uniform = [1.0, 1e12]}',
     r"key 'duration': expected a number in \[0\.005, 86400\.0\]"),
    ('count = 2\n"plant.M" = {normal = [175.0, -1.0]}', r"std >= 0"),
    ('count = 2\n"plant.M" = {uniform = [nan, 1.0]}', r"two finite numbers"),
])
def test_absurd_random_values_are_one_line_errors(tmp_path, random, match):
    text = f'scenarios = ["stand"]\ncontrollers = ["pid"]\n[random]\n{random}\n'
    with pytest.raises(ConfigError, match=r"bad\.toml: .*" + match) as exc:
        batch_spec.load(write_spec(tmp_path, text, "bad.toml"))
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("address", [
    "garbage", "tcp://", "host:notaport", "tcp://127.0.0.1:70000", "tcp://127.0.0.1:0",
    "tcp://127.0.0.1:-1", "tcp:// :8786", "foo://127.0.0.1:8786", "inproc://x", ""])
def test_malformed_scheduler_addresses_are_config_errors(address):
    from scorpio.pipeline.batch.engine import check_scheduler

    with pytest.raises(ConfigError, match=r"--scheduler .*expected tcp://HOST:PORT") as exc:
        check_scheduler(address)
    assert "\n" not in str(exc.value)


def test_scheduler_addresses_are_normalised():
    from scorpio.pipeline.batch.engine import check_scheduler

    assert check_scheduler("127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    assert check_scheduler(" tcp://localhost:8786 ") == "tcp://localhost:8786"
    assert check_scheduler("tcp://[::1]:8786") == "tcp://[::1]:8786"


def test_cli_malformed_scheduler_is_one_line_before_anything_starts(tmp_path):
    out = tmp_path / "out"
    p = _cli_batch(str(write_spec(tmp_path)), "--scheduler", "host:notaport",
                   "--out", str(out))
    _one_line_error(p, "--scheduler 'host:notaport'", "notaport")
    assert not out.exists()


def _closed_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_and_silent_schedulers_fail_within_the_timeout():
    import socket

    from scorpio.pipeline.batch.engine import probe_scheduler

    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=r"--scheduler tcp://127\.0\.0\.1:\d+: no Dask "
                                          r"scheduler answered within 1 s"):
        probe_scheduler(f"tcp://127.0.0.1:{_closed_port()}", timeout_s=1.0)
    assert time.monotonic() - t0 < 4.0
    # a port that accepts and never answers: Dask's own Client would wait forever
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)
        t0 = time.monotonic()
        with pytest.raises(ConfigError, match=r"no Dask scheduler answered within 1 s"):
            probe_scheduler(f"tcp://127.0.0.1:{srv.getsockname()[1]}", timeout_s=1.0)
        assert time.monotonic() - t0 < 4.0
    # a port that answers with another protocol (Dask read an HTTP reply as a frame
    # length of 3 EiB and raised MemoryError)
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)

        def answer() -> None:
            conn, _ = srv.accept()
            with conn:
                conn.sendall(b"HTTP/1.1 200 OK\r\n\r\nhello" * 100)
                time.sleep(3)

        import threading

        threading.Thread(target=answer, daemon=True).start()
        with pytest.raises(ConfigError, match=r"not a Dask scheduler|no Dask scheduler"):
            probe_scheduler(f"tcp://127.0.0.1:{srv.getsockname()[1]}", timeout_s=1.0)


def test_a_real_local_scheduler_answers_the_probe():
    from distributed import LocalCluster

    from scorpio.pipeline.batch.engine import check_scheduler, probe_scheduler

    with LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        probe_scheduler(check_scheduler(cluster.scheduler_address), timeout_s=5.0)


def test_cli_unreachable_scheduler_is_one_line_after_the_timeout(tmp_path):
    out = tmp_path / "out"
    t0 = time.monotonic()
    p = _cli_batch(str(write_spec(tmp_path)), "--scheduler",
                   f"tcp://127.0.0.1:{_closed_port()}", "--out", str(out))
    _one_line_error(p, "--scheduler tcp://127.0.0.1:", "no Dask scheduler answered within 10 s")
    assert time.monotonic() - t0 < 120  # 10 s of trying, plus the start on a busy machine
    assert not out.exists()


def test_a_reduction_is_only_the_projects_own_function():
    import pandas as pd

    from scorpio.pipeline.batch.engine import reduction

    for name in ("os:system", "scorpio", "builtins:eval"):
        with pytest.raises(ValueError, match="not a scorpio module:function"):
            reduction(name, pd.DataFrame())
