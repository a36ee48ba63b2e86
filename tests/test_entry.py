"""The ``scorpio`` entry point (``pipeline/cli/entry.py``): Ctrl-C while the command line is
still importing ends with the documented message and status 130, through the console
script and through ``python -m scorpio.pipeline``.

The imports take a few hundred milliseconds; before the fix one interrupt in about
twenty that landed there printed "interrupted" and then ended the process by SIGINT
(status -2), because CPython marks a KeyboardInterrupt that leaves an ``exec`` of a
string (``dataclasses`` builds methods that way) as unhandled even when it is caught.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from proc_tools import wait_until_python_catches_sigint

from scorpio.errors import EXIT_INTERRUPTED

ROOT = Path(__file__).resolve().parents[1]
OUR_CODE = tuple(str(ROOT / d) for d in ("scorpio", "pipeline", "controllers", "fmu"))
COMMANDS = ([sys.executable, "-m", "scorpio.pipeline"],       # python -m
            [str(Path(sys.executable).parent / "scorpio")])  # the console script


def _python_start_up(err: str) -> bool:
    """A traceback in which no line of ours but the import of the entry point is: the
    interrupt came while Python itself was starting (site packages, runpy importing
    the packages), before the entry point's ``try``; Python prints that itself.

    Or CPython's own fatal error with no Python frame at all: its SIGINT handler is
    installed (what ``wait_until_python_catches_sigint`` waits for) before it opens
    the standard streams, and an interrupt that lands in between ends the interpreter
    with "Fatal Python error: init_sys_streams: ..." and status 1 (seen once, in one of
    this test's 24 interrupts, in a full-suite run on a loaded machine)."""
    if ("Fatal Python error" in err and "KeyboardInterrupt" in err
            and "<no Python frame>" in err):
        return True
    frames = [line for line in err.splitlines() if line.strip().startswith("File ")
              and not line.strip().startswith(f'File "{ROOT / "pipeline" / "__main__.py"}"')]
    return "Traceback" in err and not any(code in f for f in frames for code in OUR_CODE)


def _lost_by_python(err: str) -> bool:
    """CPython's "Exception ignored in ..." report of a KeyboardInterrupt raised inside
    one of its own callbacks, with no frame of ours (before the entry point ran)."""
    frames = [line for line in err.splitlines() if line.strip().startswith("File ")]
    return ("Exception ignored in" in err and "KeyboardInterrupt" in err
            and not any(code in f for f in frames for code in OUR_CODE))


def test_ctrl_c_during_the_imports_exits_130(tmp_path: Path) -> None:
    outcomes: Counter[str] = Counter()
    for i in range(24):
        out = tmp_path / f"run-{i}"
        cmd = COMMANDS[i % 2] + ["simulate", "stand", "--set", "duration=60",
                                 "--controller", "pid", "--out", str(out)]
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_until_python_catches_sigint(p)
        time.sleep(0.3 * (i // 2) / 12)  # 0 to 0.3 s: Python's start-up, then our imports
        p.send_signal(signal.SIGINT)
        stdout, err = p.communicate(timeout=120)
        if _lost_by_python(err) and p.returncode == 0:
            # CPython ran a callback of its own (an import lock's weakref callback) when
            # the interrupt came, before the entry point's handler was installed, and
            # printed "Exception ignored" instead of raising it: the interrupt is lost
            # and the command runs as if never interrupted — to a complete run
            outcomes["lost by Python"] += 1
            assert json.loads((out / "run.json").read_text())["status"] == "complete", err
            continue
        if _python_start_up(err):
            outcomes["Python start-up"] += 1
            assert not out.exists(), err
            continue
        assert "Traceback" not in err, err
        assert p.returncode == EXIT_INTERRUPTED, (cmd, p.returncode, stdout, err)
        outcomes["130"] += 1
    # most interrupts must land in our code, else the test tests nothing
    assert outcomes["130"] >= 16, outcomes


SWALLOWED = """
import os, signal
from scorpio.pipeline.cli import app, entry

command = app.main

def swallowing(argv):
    try:  # Ctrl-C while the command runs, in code that swallows the interrupt
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10_000):
            pass
    except KeyboardInterrupt:
        pass
    command(argv)

app.main = swallowing
entry.main(["scenarios"])
"""


def test_an_interrupt_swallowed_while_the_command_runs_still_exits_130() -> None:
    # a library that loses the KeyboardInterrupt lets the command finish (its output is
    # complete); the entry point's handler remembered the Ctrl-C: status 130, one line
    p = subprocess.run([sys.executable, "-c", SWALLOWED], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == EXIT_INTERRUPTED, (p.stdout, p.stderr)
    assert p.stderr == "interrupted (the command had finished: its output is complete)\n"
    assert "push_150N" in p.stdout  # the command ran to its end


IN_A_CALLBACK = """
import os, signal
from scorpio.pipeline.cli import app, entry

command = app.main

class Collected:
    def __del__(self):  # CPython runs it as a callback: an exception here is unraisable
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10_000):
            pass

def interrupted_in_a_callback(argv):
    x = Collected()
    del x
    command(argv)

app.main = interrupted_in_a_callback
entry.main(["scenarios"])
"""


def test_an_interrupt_in_a_cpython_callback_is_one_line_not_a_traceback() -> None:
    # CPython prints "Exception ignored in ... Traceback" for an exception raised in its
    # own callbacks; the entry point's unraisable hook keeps it quiet: the interrupt is
    # remembered and reported by the one line (a CI failure of test_faults)
    p = subprocess.run([sys.executable, "-c", IN_A_CALLBACK], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == EXIT_INTERRUPTED, (p.stdout, p.stderr)
    assert p.stderr == "interrupted (the command had finished: its output is complete)\n"
