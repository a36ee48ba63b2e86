"""``scorpio tune``'s inputs and interruptions through the real CLI (issue 21, item 5):
budget ceiling, seed range, scheduler address, a damaged ``objectives.json`` on
``--resume``, Ctrl-C to the tune process alone, and the exit codes of docs/cli.md.

The refusals end before any run, so they run in-process through the CLI's ``main``;
one real study of one evaluation (four runs of the real FMU) serves the resume cases.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from proc_tools import (
    assert_one_line_exit_2,
    batch_workers,
    command_in_process,
    scorpio_cli,
    wait_until_python_catches_sigint,
)


def _cli(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str]:
    """``scorpio tune ARGS`` in-process: (exit code, stderr)."""
    return command_in_process(capsys, "tune", *args)


_one_line_exit_2 = assert_one_line_exit_2


@pytest.mark.parametrize(("args", "names"), [
    (["--budget", "100000"], ("--budget 100000", "--yes")),
    (["--budget", "100000000", "--yes"], ("--budget 100000000", "at most")),
    (["--budget", str(2**63)], ("--budget",)),
    (["--budget", "0"], ("--budget",)),
    (["--budget", "1", "--seed", str(2**32)], ("--seed", str(2**32))),
    (["--budget", "1", "--seed", "-1"], ("--seed", "-1")),
    (["--budget", "1", "--scheduler", "garbage"], ("--scheduler", "garbage")),
    (["--budget", "1", "--scheduler", "tcp://host:99999"], ("--scheduler", "99999")),
])
def test_bad_options_are_one_line_exit_2_before_any_work(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture,
                                                         args: list[str], names: tuple) -> None:
    code, err = _cli(capsys, "pid", *args, "--out", str(tmp_path / "s"))
    _one_line_exit_2(code, err, *names)
    assert not (tmp_path / "s").exists()


def test_a_long_study_says_its_estimated_time_first(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    # confirmed with --yes, then refused by the output policy: the estimate came first
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("user data")
    code, err = _cli(capsys, "pid", "--budget", "25000", "--yes", "--workers", "2",
                     "--out", str(full))
    assert code == 2 and "not empty" in err, err
    assert "at most 25000 evaluations x 2 seeds, about 18.8 h on 2 workers" \
        in err.splitlines()[0], err
    assert (full / "keep.txt").read_text() == "user data"


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tunein") / "s"
    p = scorpio_cli("tune", "pid", "--budget", "1", "--workers", "1", "--out", str(out))
    assert p.returncode == 0, p.stderr
    return out


@pytest.mark.parametrize("content", [None, "", "[]", '{"spec_hash": "x"}'])
def test_resume_on_a_damaged_objectives_json_names_it(study: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture,
                                                      content: str | None) -> None:
    out = tmp_path / "s"
    shutil.copytree(study, out)
    f = out / "batches" / "b000" / "objectives.json"
    f.write_text(f.read_text()[:40] if content is None else content)
    code, err = _cli(capsys, "pid", "--budget", "1", "--workers", "1", "--out", str(out),
                     "--resume")
    _one_line_exit_2(code, err, "objectives.json")
    assert f.read_text() == (content if content is not None else f.read_text())


def test_ctrl_c_to_the_tune_process_alone(tmp_path: Path) -> None:
    """SIGINT to the tune process only (not its group): its workers finish their runs,
    it prints one line ``interrupted...`` on stderr and exits 130; nobody prints a
    traceback, and --resume then completes the study."""
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "scorpio.pipeline", "tune", "pid", "--budget", "2",
           "--workers", "2", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until_python_catches_sigint(p)
    t0 = time.monotonic()
    while p.poll() is None and not batch_workers(p.pid) and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    so, err = p.communicate(timeout=300)
    if p.returncode == 0:
        pytest.skip("the study finished before the interrupt")  # a very fast machine
    assert p.returncode == 130, (p.returncode, err)
    assert "Traceback" not in err and "Traceback" not in so, err
    assert any(x.startswith("interrupted") for x in err.splitlines()), err
    assert "interrupted" not in so
    r = scorpio_cli(*cmd[3:], "--resume")
    assert r.returncode == 0, r.stderr
    _no_temporary_files(out)


def _no_temporary_files(out: Path) -> None:
    """Nothing but the study's files, the markers, the lock and an empty ``.tmp``."""
    left = [x for x in out.rglob("*") if x.name.startswith(".")
            and x.name not in (".scorpio-output", ".scorpio-batch.lock", ".tmp")]
    assert not left, left
    assert not any((out / ".tmp").iterdir())


def test_a_killed_study_keeps_its_temporary_files_inside_then_cleans_them(
        tmp_path: Path) -> None:
    """SIGKILL: the workers' forkserver directory (multiprocessing's ``pymp-*``) is in
    ``OUT/.tmp``, not in the system's temporary directory; --resume empties it."""
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "scorpio.pipeline", "tune", "pid", "--budget", "2",
           "--workers", "2", "--out", str(out)]
    # no pipes: the orphaned forkserver would hold them open after the kill
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while p.poll() is None and not batch_workers(p.pid) and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    p.kill()
    p.wait(timeout=60)
    assert [x.name[:5] for x in (out / ".tmp").iterdir()] == ["pymp-"]
    r = scorpio_cli(*cmd[3:], "--resume")
    assert r.returncode == 0, r.stderr
    _no_temporary_files(out)
