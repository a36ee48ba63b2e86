"""Fault injection in runs and batches, at moments hypothesis chooses.

Builds on ``tests/test_runner.py`` (a controller that raises at a fixed step),
``tests/test_batch.py`` (one worker killed after two runs, then Ctrl-C, then resume) and
``tests/test_rundir.py`` (Ctrl-C during ``simulate`` after 4 s), adding:

- a real controller that raises at a random step, with a random exception (one with a
  multi-line message) and every CAN log format: the run is ``failed``, its files are
  valid and read back with exactly the steps that ran;
- the disk full while writing a run (a small tmpfs mounted for the test when that is
  possible, else ``RLIMIT_FSIZE`` in a subprocess), with and without a previous result
  under the same name, and a batch on a full disk finished by ``--resume``;
- workers killed at a random moment of a batch — one worker once, or every worker twice
  so that the runs in flight fail for good — optionally followed by Ctrl-C, then
  ``--resume``;
- Ctrl-C at a random moment of ``simulate`` (including its start-up) with every CAN
  format.

After each fault: no completed result is lost, nothing incomplete sits under a final
name (``run.json``, ``results.parquet``), errors are one-line project errors, and
``--resume`` (or running again) finishes the work.
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st
from proc_tools import batch_workers, wait_until_python_catches_sigint

from scorpio.controllers import make_controller
from scorpio.controllers.base import Controller
from scorpio.errors import LogFormatError, RunFailed
from scorpio.pipeline.logs.readers import read_all
from scorpio.pipeline.sim.runner import simulate

pytest_plugins = ["fuzz_report"]

FORMATS = ("blf", "asc", "log", "csv", "trc")
SLOW = settings(deadline=None, derandomize=True, database=None,
                phases=(Phase.explicit, Phase.generate),  # no shrinking of minute-long cases
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def record(*args: object) -> None:
    import fuzz_report

    fuzz_report.record(*args)


def note(key: str, text: str) -> None:
    import fuzz_report

    fuzz_report.note(key, text)


class Cli:
    """``python -m scorpio.pipeline ARGS`` with its output in files (a pipe nobody reads
    would fill up with the progress bar and stall the command)."""

    def __init__(self, logs: Path, *args: str, limit_bytes: int | None = None) -> None:
        def limit() -> None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit: EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

        logs.mkdir(parents=True, exist_ok=True)
        n = len(list(logs.glob("*.err")))
        self.out_path, self.err_path = logs / f"{n}.out", logs / f"{n}.err"
        with open(self.out_path, "w") as out, open(self.err_path, "w") as err:
            self.proc = subprocess.Popen([sys.executable, "-m", "scorpio.pipeline", *args],
                                         stdout=out, stderr=err, text=True,
                                         preexec_fn=limit if limit_bytes else None)
        self.pid = self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def send_signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait_until_python_catches_sigint(self) -> None:
        wait_until_python_catches_sigint(self.proc)

    def communicate(self, timeout: float) -> tuple[str, str]:
        self.proc.wait(timeout=timeout)
        self.returncode = self.proc.returncode
        return self.out_path.read_text(), self.err_path.read_text()


def scorpio(*args: str, logs: Path, limit_bytes: int | None = None) -> Cli:
    return Cli(logs, *args, limit_bytes=limit_bytes)


# ------------------------------------------------------------------ checks

def check_run_dir(d: Path) -> dict:
    """A run directory under its final name is complete and valid; return its run.json."""
    meta = json.loads((d / "run.json").read_text())
    assert meta["status"] in ("complete", "failed", "interrupted"), meta["status"]
    if "steps" in meta:  # a batch run that could not even start has only run.json
        ts = pd.read_parquet(d / "timeseries.parquet")
        assert len(ts) == meta["steps"]
        json.loads((d / "metrics.json").read_text())
        for log in d.iterdir():
            if log.name.startswith(("can.", "log.")):
                try:
                    _, rep = read_all(log)
                except LogFormatError as exc:  # an empty text log (no step ran)
                    assert meta["steps"] == 0 and "empty" in str(exc), exc
                    continue
                assert not rep.partial, (log, rep)
    return meta


def no_partial_under_final_names(folder: Path) -> None:
    """Only hidden names (``.x.partial-PID``, ``.x.tmp-PID``) may hold incomplete data."""
    for p in folder.iterdir():
        if p.name.startswith("."):
            continue
        if p.is_dir():
            check_run_dir(p)


def check_batch_dir(out: Path) -> dict[str, dict]:
    """Every run directory valid; results.parquet readable; label -> run.json."""
    runs = {}
    if (out / "runs").exists():
        no_partial_under_final_names(out / "runs")
        for d in (out / "runs").iterdir():
            if not d.name.startswith("."):
                meta = json.loads((d / "run.json").read_text())
                runs[meta["batch"]["label"]] = meta
    if (out / "results.parquet").exists():
        df = pd.read_parquet(out / "results.parquet")
        for _, row in df[df.status == "complete"].iterrows():
            assert runs[row["label"]]["status"] == "complete", row["label"]
    return runs


def one_line_error(err: str) -> None:
    """No traceback; exactly one line besides the batch's progress bar (rich, stderr)."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip() and "━" not in ln]
    assert len(lines) == 1 and lines[0].startswith("error: "), err


# ------------------------------------------------------------------ a raising controller

class RaiseAt(Controller):
    """A real controller that raises at step ``at``."""

    def __init__(self, inner: Controller, at: int, exc: BaseException) -> None:
        self.inner, self.at, self.exc, self.k = inner, at, exc, 0
        self.name, self.dt = f"{inner.name}-raises", inner.dt
        self.telemetry_names = inner.telemetry_names
        self.params = getattr(inner, "params", {})

    def reset(self) -> None:
        self.k = 0
        self.inner.reset()

    def step(self, meas, cmd):
        if self.k == self.at:
            raise self.exc
        self.k += 1
        return self.inner.step(meas, cmd)

    def telemetry(self):
        return self.inner.telemetry()


EXCEPTIONS = st.sampled_from([RuntimeError("injected"), ZeroDivisionError("float division"),
                              ValueError("bad\nsecond line"), KeyError("gain"),
                              FloatingPointError("overflow")])


@settings(SLOW, max_examples=8)
@given(at=st.integers(0, 199), exc=EXCEPTIONS, fmt=st.sampled_from(FORMATS),
       name=st.sampled_from(["pid", "anc", "lqr"]))
def test_controller_raising_at_a_random_step(tmp_path: Path, at: int, exc: BaseException,
                                             fmt: str, name: str) -> None:
    out = tmp_path / f"run-{name}-{at}-{fmt}"
    ctl = RaiseAt(make_controller(name), at, exc)
    r = simulate(_short_push(), ctl, 0, None, out=out, logs="all", can_format=fmt)
    assert r.status == "failed" and len(r.timeseries) == at
    assert f"raised at t = {at * 0.005:.3f} s" in r.error and type(exc).__name__ in r.error
    assert "\n" not in r.error
    meta = check_run_dir(out)
    assert meta["status"] == "failed" and meta["steps"] == at and meta["error"] == r.error
    no_partial_under_final_names(tmp_path)
    record("faults", "controller raises at a random step (simulate)", "failed, files valid")


def _short_push() -> dict:
    """push_150N cut to 1 s (200 steps), as a scenario dict."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    doc = tomllib.loads((root / "data" / "scenarios" / "push_150N.toml").read_text())
    doc["duration"] = 1.0
    for p in doc.get("push", []):
        p["t"] = 0.5
    return doc


# ------------------------------------------------------------------ the disk full

@contextlib.contextmanager
def small_disk(where: Path, size_kb: int) -> Iterator[tuple[Path, object]]:
    """A tmpfs of ``size_kb`` at ``where``; yields (mount point, resize(size_kb))."""
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs",
                        str(where)], capture_output=True, text=True)
    if r.returncode != 0:
        raise OSError(r.stderr.strip())

    def resize(kb: int) -> None:
        subprocess.run(["mount", "-o", f"remount,size={kb}k", str(where)], check=True,
                       capture_output=True)

    try:
        yield where, resize
    finally:
        if subprocess.run(["umount", str(where)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(where)], capture_output=True)


@pytest.fixture(scope="module")
def disk_method(tmp_path_factory: pytest.TempPathFactory) -> str:
    """'tmpfs' if a tmpfs can be mounted here (root), else 'rlimit' (RLIMIT_FSIZE)."""
    probe = tmp_path_factory.mktemp("mount-probe") / "m"
    try:
        with small_disk(probe, 64):
            pass
    except OSError:
        note("disk full", "no tmpfs could be mounted: RLIMIT_FSIZE in a subprocess "
             "(a write past the limit fails with EFBIG)")
        return "rlimit"
    note("disk full", "a tmpfs of a hypothesis-chosen size mounted inside the test's "
         "tmp_path (`mount -t tmpfs -o size=...`, as root), then remounted larger to finish")
    return "tmpfs"


@settings(SLOW, max_examples=6)
@given(free_kb=st.integers(0, 400), fmt=st.sampled_from(FORMATS))
def test_disk_full_while_writing_a_run(tmp_path: Path, disk_method: str, free_kb: int,
                                       fmt: str) -> None:
    """A full disk leaves the previous result of that name intact and nothing partial;
    the error is a one-line RunFailed; with space again the run completes."""
    if disk_method != "tmpfs":
        pytest.skip("needs a tmpfs; the RLIMIT_FSIZE variant is test_disk_full_cli")
    sc = _short_push()
    with small_disk(tmp_path / f"disk{free_kb}{fmt}", 2048) as (mnt, _resize):
        first = simulate(sc, "pid", 0, out=mnt / "run", logs="all", can_format=fmt)
        before = (mnt / "run" / "run.json").read_text()
        st_ = os.statvfs(mnt)
        fill = max(0, st_.f_bavail * st_.f_frsize - free_kb * 1024)
        with open(mnt / "filler", "wb") as fh:
            fh.write(b"\0" * fill)
        try:
            simulate(sc, "pid", 1, out=mnt / "run", logs="all", can_format=fmt)
            outcome = "fitted"
        except RunFailed as exc:
            assert "\n" not in str(exc) and "cannot write" in str(exc), exc
            assert (mnt / "run" / "run.json").read_text() == before  # old result kept
            outcome = "RunFailed, previous result intact"
        assert sorted(p.name for p in mnt.iterdir()) == ["filler", "run"]  # no leftovers
        check_run_dir(mnt / "run")
        (mnt / "filler").unlink()
        again = simulate(sc, "pid", 1, out=mnt / "run", logs="all", can_format=fmt)
        assert check_run_dir(mnt / "run")["status"] == "complete"
        assert len(again.timeseries) == len(first.timeseries)
    record("faults", "disk full while writing a run (simulate)", outcome)


def test_disk_full_cli(tmp_path: Path, disk_method: str) -> None:
    """`scorpio simulate` on a full disk: exit 4, one line, no Traceback, nothing partial."""
    out_args = ["simulate", "stand", "--set", "duration=2", "--controller", "pid"]
    if disk_method == "tmpfs":
        with small_disk(tmp_path / "disk", 100) as (mnt, resize):
            p = scorpio(*out_args, "--out", str(mnt / "run"), logs=tmp_path / "cli")
            _, err = p.communicate(timeout=120)
            assert p.returncode == 4, err
            one_line_error(err)
            assert "error:" in err and "cannot write" in err, err
            assert not any(mnt.iterdir()), list(mnt.iterdir())
            resize(4096)
            p = scorpio(*out_args, "--out", str(mnt / "run"), logs=tmp_path / "cli")
            _, err = p.communicate(timeout=120)
            assert p.returncode == 0, err
            check_run_dir(mnt / "run")
    else:
        p = scorpio(*out_args, "--out", str(tmp_path / "run"), limit_bytes=50_000,
                    logs=tmp_path / "cli")
        _, err = p.communicate(timeout=120)
        assert p.returncode == 4, err
        one_line_error(err)
        assert not (tmp_path / "run").exists()
    record("faults", "disk full while writing a run (scorpio simulate)",
           "exit 4, one line; rerun complete")


BATCH_SPEC = """
description = "fault-injection batch"
scenarios = ["stand"]
controllers = ["pid", "lqr"]
seeds = {{count = {seeds}}}
logs = "none"

[grid]
"duration" = [{duration}]
"""


def _spec(tmp_path: Path, seeds: int, duration: float) -> Path:
    p = tmp_path / "faults.toml"
    p.write_text(BATCH_SPEC.format(seeds=seeds, duration=duration))
    return p


def _complete(runs: dict[str, dict]) -> set[str]:
    return {k for k, m in runs.items() if m["status"] == "complete"}


def _resume_and_check(spec: Path, out: Path, before: set[str], n: int) -> pd.DataFrame:
    p = scorpio("batch", str(spec), "--out", str(out), "--workers", "2", "--resume",
                logs=spec.parent / "cli")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    runs = check_batch_dir(out)
    assert len(_complete(runs)) == n, runs.keys()
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == n and (df.status == "complete").all()
    kept = df[df.label.isin(before)]
    assert (kept.worker == "resumed").all()  # completed before the fault: not run again
    return df


def test_disk_full_during_a_batch_then_resume(tmp_path: Path, disk_method: str) -> None:
    """Runs that do not fit fail (recorded) or the batch stops with one line; the
    results already on disk are kept, and --resume with space again finishes."""
    if disk_method != "tmpfs":
        pytest.skip("needs a tmpfs (a per-file RLIMIT_FSIZE does not fill a directory)")
    spec = _spec(tmp_path, 3, 2.0)  # 6 runs of ~115 kB each
    with small_disk(tmp_path / "disk", 420) as (mnt, resize):
        out = mnt / "batch"
        p = scorpio("batch", str(spec), "--out", str(out), "--workers", "2",
                    logs=tmp_path / "cli")
        _, err = p.communicate(timeout=300)
        # 4: runs failed (recorded, the batch went on), or the batch stopped because
        # it could not write its results; one line either way
        assert p.returncode == 4, err
        one_line_error(err)
        assert "cannot write" in err or "runs failed" in err, err
        runs = check_batch_dir(out)
        before = _complete(runs)
        assert 0 < len(before) < 6, runs
        failed = {k for k, m in runs.items() if m["status"] == "failed"}
        assert all("cannot write" in (runs[k].get("error") or "") for k in failed), runs
        resize(8192)
        _resume_and_check(spec, out, before, 6)
    record("faults", "disk full during a batch (scorpio batch, then --resume)",
           f"{len(before)}/6 complete on the full disk, exit {p.returncode}; resume 6/6")


# ------------------------------------------------------------------ killed workers, Ctrl-C

def _workers(pid: int) -> list[int]:
    return batch_workers(pid)


def _wait(cond, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, "batch made no progress"
        time.sleep(0.02)


def _done(out: Path) -> int:
    runs = out / "runs"
    if not runs.exists():
        return 0
    return sum((d / "run.json").exists() for d in runs.iterdir() if not d.name.startswith("."))


@settings(SLOW, max_examples=2)
@example(after=2, delay=0.1, mode="every worker twice", interrupt=False)
@given(after=st.integers(0, 3), delay=st.floats(0.0, 0.6),
       mode=st.sampled_from(["one worker once", "every worker twice"]),
       interrupt=st.booleans())
def test_workers_killed_at_a_random_moment_then_resume(tmp_path: Path, after: int,
                                                       delay: float, mode: str,
                                                       interrupt: bool) -> None:
    case = tmp_path / f"{after}-{delay:.2f}-{mode[:3]}-{interrupt}"
    shutil.rmtree(case, ignore_errors=True)  # hypothesis may run an example again
    case.mkdir()
    spec = _spec(case, 3, 80.0)  # 6 runs of ~0.4 s
    out = case / "batch"
    p = scorpio("batch", str(spec), "--out", str(out), "--workers", "2", logs=case / "cli")
    _wait(lambda: (_done(out) >= after and _workers(p.pid)) or p.poll() is not None)
    time.sleep(delay)
    killed = 0
    for _ in range(2 if mode == "every worker twice" else 1):
        _wait(lambda: _workers(p.pid) or p.poll() is not None)
        kids = _workers(p.pid)
        for k in kids if mode == "every worker twice" else kids[:1]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(k, signal.SIGKILL)
                killed += 1
        # wait for the pool to be started again (new worker pids)
        _wait(lambda k=set(kids): p.poll() is not None
              or (set(_workers(p.pid)) - k) != set(), timeout=60)
    if interrupt and p.poll() is None:
        time.sleep(0.3)
        p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=300)
    assert p.returncode in (0, 4, 130), err
    assert "Traceback" not in err, err
    runs = check_batch_dir(out)
    before = _complete(runs)
    df = pd.read_parquet(out / "results.parquet")
    if not len(df):
        df = pd.DataFrame({"label": [], "status": [], "error": []})
    if p.returncode in (0, 4):  # the batch finished: every completed run is in the table
        assert before <= set(df[df.status == "complete"].label)
        # exit 4 exactly when a run failed (a worker died twice under it)
        assert (p.returncode == 4) == (df.status == "failed").any(), (p.returncode, df)
    # (after Ctrl-C the table holds the rows the batch had received; a run that finished
    # while the batch was being interrupted is on disk and kept by --resume, checked below)
    failed = df[df.status == "failed"]
    assert all("worker process died" in e for e in failed.error), failed.error.tolist()
    _resume_and_check(spec, out, before, 6)
    record("faults", "workers killed at a random moment of a batch, then --resume",
           f"{mode}{', then Ctrl-C' if interrupt else ''}: {len(before)}/6 kept, "
           f"{len(failed)} failed; resume 6/6")


@settings(SLOW, max_examples=3)
@example(delay=1.3, fmt="asc")  # in the step loop on this machine
@example(delay=3.5, fmt="csv")  # after the end
@given(delay=st.floats(0.3, 3.5), fmt=st.sampled_from(FORMATS))
def test_ctrl_c_at_a_random_moment_of_simulate(tmp_path: Path, delay: float,
                                               fmt: str) -> None:
    """A 60 s run takes ~2 s with start-up and writing: the signal lands in start-up,
    the step loop, the writing of the run directory or after the end."""
    runs = tmp_path / "runs"
    runs.mkdir(exist_ok=True)
    out = runs / f"run-{delay:.2f}-{fmt}"
    p = scorpio("simulate", "stand", "--set", "duration=60", "--controller", "pid",
                "--can-format", fmt, "--out", str(out), logs=tmp_path / "cli")
    p.wait_until_python_catches_sigint()
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    stdout, err = p.communicate(timeout=120)
    assert "Traceback" not in err, err
    finished = "run directory:" in stdout
    # -2: the signal came after the interpreter had put back the default handler while
    # exiting from a finished command; the run is complete
    assert p.returncode in (0, 130) or (p.returncode == -2 and finished), (p.returncode, err)
    if p.returncode in (0, -2):
        assert check_run_dir(out)["status"] == "complete"
        outcome = ("finished before the signal: complete" if p.returncode == 0 else
                   "signal during interpreter shutdown (-2) after the run: complete")
    elif out.exists():
        meta = check_run_dir(out)
        if meta["status"] == "complete":  # the signal came after the directory was written
            assert meta["steps"] == meta["steps_planned"]
            outcome = "exit 130 after the run was written: complete"
        else:  # interrupted in the loop: what ran is written and flagged
            assert meta["status"] == "interrupted" and meta["steps"] < meta["steps_planned"]
            outcome = "exit 130, run flagged interrupted, logs valid"
    else:  # interrupted in start-up or while writing: nothing under the final name
        outcome = "exit 130, nothing written"
    no_partial_under_final_names(runs)
    assert not [q for q in runs.iterdir() if q.name.startswith(".")]  # no temporary left
    record("faults", "Ctrl-C at a random moment of scorpio simulate", outcome)


@pytest.fixture(scope="module")
def long_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reanalyze") / "run"
    simulate("push_150N", "anc", 0, {"duration": 60.0}, out=out, logs="all")
    return out


def _has_reanalyze() -> bool:
    help_ = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "--help"],
                           capture_output=True, text=True, timeout=60).stdout
    return "reanalyze" in help_


@settings(SLOW, max_examples=3)
@given(delay=st.floats(0.5, 3.2), log=st.sampled_from(["run", "can.blf", "log.mcap"]))
def test_ctrl_c_at_a_random_moment_of_reanalyze(tmp_path: Path, long_run: Path, delay: float,
                                                log: str) -> None:
    """`scorpio reanalyze` (~3 s on a 60 s run) interrupted: exit 130 (or 0 if it had
    finished), no traceback, and whatever is under the final names is complete."""
    if not _has_reanalyze():
        pytest.skip("`scorpio reanalyze` does not exist (yet)")
    src = long_run if log == "run" else long_run / log
    out = tmp_path / f"re-{delay:.2f}-{log}"
    p = scorpio("reanalyze", str(src), "--out", str(out), logs=tmp_path / "cli")
    p.wait_until_python_catches_sigint()
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    stdout, err = p.communicate(timeout=120)
    assert "Traceback" not in err, err
    finished = f"-> {out}" in stdout  # the summary line, printed once the outputs are written
    # -2 only after the command had finished (see the simulate test above)
    assert p.returncode in (0, 130) or (p.returncode == -2 and finished), (p.returncode, err)
    if p.returncode in (0, -2):
        assert (out / "reanalysis.parquet").exists() and (out / "metrics.json").exists()
    if out.exists():
        names = {q.name for q in out.iterdir()}
        if "reanalysis.parquet" in names:
            assert len(pd.read_parquet(out / "reanalysis.parquet")) > 0
        if "metrics.json" in names:
            json.loads((out / "metrics.json").read_text())
        hidden = sorted(n for n in names if n.startswith("."))
        assert not hidden, f"temporary files left behind: {hidden}"
    outcome = {0: "finished before the signal", 130: "exit 130",
               -2: "signal while exiting after the command had finished (-2)"}[p.returncode]
    if out.exists() and p.returncode == 130:
        outcome += ", complete outputs only" if any(out.iterdir()) else ", nothing written"
    record("faults", "Ctrl-C at a random moment of scorpio reanalyze", outcome)
