"""Watching the processes that tests signal or kill: a batch's workers, a command's
SIGINT handler."""

import signal
import subprocess
import time
from pathlib import Path


def _children(pid: int) -> list[tuple[int, str]]:
    out = subprocess.run(["ps", "-ww", "-o", "pid=,args=", "--ppid", str(pid)],
                         capture_output=True, text=True).stdout
    return [(int(line.split(None, 1)[0]), line.split(None, 1)[1] if " " in line.strip()
             else "") for line in out.splitlines() if line.strip()]


def batch_workers(pid: int) -> list[int]:
    """Worker processes of the local executor of the batch process ``pid``.

    The executor's workers are forked by a multiprocessing forkserver, itself a child of
    the batch process; they are the forkserver's children.
    """
    workers = []
    for child, args in _children(pid):
        if "forkserver" in args:
            workers += [w for w, _ in _children(child)]
    return workers


def dask_workers(pid: int) -> list[int]:
    """Worker processes of a Dask ``LocalCluster`` that the batch process ``pid`` started.

    They are the batch process's own children (forked, or spawned when restarted),
    besides any multiprocessing helper (forkserver, resource tracker).
    """
    return [child for child, args in _children(pid)
            if "forkserver" not in args and "resource_tracker" not in args]


def wait_until_python_catches_sigint(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Wait until the interpreter ``proc`` runs has installed its SIGINT handler (bit 2
    of ``SigCgt`` in ``/proc/PID/status``), or has ended.

    Before that a Ctrl-C kills the process the kernel's way (status -2, nothing printed,
    nothing written), which no program can change; on a loaded 2-core CI machine that
    moment came more than 0.3 s after ``Popen`` returned.
    """
    status = Path(f"/proc/{proc.pid}/status")
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        try:
            caught = next(int(line.split()[1], 16) for line in status.read_text().splitlines()
                          if line.startswith("SigCgt:"))
        except (OSError, StopIteration):  # the process is just ending
            return
        if caught & (1 << (signal.SIGINT - 1)):
            return
        time.sleep(0.002)


def scorpio_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``python -m scorpio.pipeline ARGS`` (the CLI, as a user runs it) to completion."""
    import sys

    return subprocess.run([sys.executable, "-m", "scorpio.pipeline", *args],
                          capture_output=True, text=True, timeout=timeout)


def command_in_process(capsys, command: str, *args: str) -> tuple[int, str]:
    """``scorpio COMMAND ARGS`` in this process (the CLI's ``main``): (exit code, stderr).
    ``capsys`` is pytest's fixture; the command must end with ``SystemExit``."""
    import pytest

    from scorpio.pipeline.cli.app import main

    with pytest.raises(SystemExit) as exc:
        main([command, *args])
    return int(exc.value.code or 0), capsys.readouterr().err


def assert_one_line_exit_2(code: int, err: str, *names: str) -> None:
    """Exit 2 with exactly one ``error:`` line naming each of ``names``, no traceback."""
    lines = [x for x in err.splitlines() if x.startswith("error: ")]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in names:
        assert n in lines[0], (n, err)


def wait_until_the_plant_is_loaded(proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Wait until the process ``proc`` runs has the plant FMU's shared library mapped
    (``ScorpioPlant.so`` in ``/proc/PID/maps``): its imports are done and its
    simulation loop starts, or it has ended.

    A fixed sleep before a Ctrl-C that must land inside the loop is not enough on a loaded
    machine: the command's imports alone took more than 4 s there, and the Ctrl-C then
    interrupted the imports (exit 130, nothing written) instead of the run.
    """
    maps = Path(f"/proc/{proc.pid}/maps")
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        try:
            if "ScorpioPlant" in maps.read_text():
                return
        except OSError:  # the process is just ending
            return
        time.sleep(0.01)
