"""What the reliability tests tried and what happened, and the writer of docs/reliability.md.

A pytest plugin: the reliability test modules load it with ``pytest_plugins``. Tests call
:func:`record` once per case (fuzz cases, injected faults); at the end of the session, if
``SCORPIO_RELIABILITY_REPORT`` names a file, the table is written there::

    SCORPIO_RELIABILITY_REPORT=docs/reliability.md .venv/bin/python -m pytest \
        tests/test_fuzz_readers.py tests/test_fuzz_loaders.py tests/test_fuzz_fmu.py \
        tests/test_faults.py tests/test_untrusted.py tests/test_fuzz_trust.py

Nothing is written without the variable (a plain ``pytest`` run leaves no file behind).
"""

from __future__ import annotations

import os
import platform
import time
from collections import Counter, defaultdict
from pathlib import Path

import pytest

#: (section, target) -> Counter of outcomes
RESULTS: dict[tuple[str, str], Counter] = defaultdict(Counter)
#: (section, target) -> the longest case, s
SLOWEST: dict[tuple[str, str], float] = defaultdict(float)
#: free-form facts shown under the tables (e.g. how the disk was filled)
NOTES: dict[str, str] = {}
#: test module -> Counter of pytest outcomes
OUTCOMES: dict[str, Counter] = defaultdict(Counter)
_T0 = time.monotonic()

SECTIONS = {
    "readers": "Log readers: damaged copies of logs the project wrote",
    "loaders": "File loaders: mutated copies of valid files",
    "fmu": "Plant FMU: random inputs, parameters and step sizes",
    "faults": "Fault injection in runs and batches",
    "untrusted": "Untrusted input",
}

COMMAND = ("SCORPIO_RELIABILITY_REPORT=docs/reliability.md .venv/bin/python -m pytest "
           "tests/test_fuzz_readers.py tests/test_fuzz_loaders.py tests/test_fuzz_fmu.py "
           "tests/test_faults.py tests/test_untrusted.py tests/test_fuzz_trust.py")


#: Bugs these tests found and fixed: (where, what, fix).
FIXED = [
    ('`pipeline/logs/readers/blf.py`',
     'the up-to-3 padding bytes after the last object (e.g. the "run '
     'failed/interrupted" marker) were taken for an incomplete object: every BLF of a '
     'failed or interrupted run read as partial',
     'trailing zero padding < 4 bytes is not damage'),
    ('`pipeline/logs/readers/blf.py`',
     'a file cut inside its 144-byte header (after byte 72) read as a complete, empty '
     'log',
     'reported partial'),
    ('`pipeline/logs/readers/blf.py`',
     'a container cut mid-way put a tuple repr with all its decompressed bytes into '
     '`broke_at` (and the PartialLogError message)',
     'only the place is reported'),
    ('`pipeline/logs/readers/mf4.py`',
     'a damaged channel block that hid `CAN_DataFrame.DataBytes` gave 0 frames and no '
     '"partial"',
     "the group's frames are reported dropped, partial"),
    ('`pipeline/logs/writers/can_writer.py`',
     '`write_can(..., "mf4")` raised ValueError (python-can\'s MF4Writer needs a '
     'bytearray payload)',
     'bytearray payloads for MF4'),
    ('`pipeline/analysis/regression.py`',
     'a baseline with a wrong-typed or missing `runs.*` entry raised '
     'KeyError/TypeError/AttributeError in `compare`; unknown keys were accepted',
     '`load_baseline` checks every key and value (one-line CheckError naming the key)'),
    ('`pipeline/batch/spec.py`, `pipeline/sim/scenario.py`',
     '`{uniform = [nan, 1]}` (batch) and `{uniform = [-1.7e308, 1.7e308]}` (both) '
     "raised numpy's OverflowError",
     'finite bounds and a finite span required'),
    ('`scorpio/errors.py`, `pipeline/sim/runner.py`',
     'a key or exception message holding a line break gave a multi-line error',
     'line breaks escaped in every ScorpioError and in the run error'),
    ('`pipeline/sim/rundir.py`, `pipeline/batch/engine.py`',
     'a full disk raised a raw OSError (a traceback from the CLI); `write_json` left '
     'its temporary file',
     'one-line RunFailed (exit 4), temporaries removed'),
    ('`pipeline/cli/app.py`, `pipeline/__main__.py`',
     'Ctrl-C while the command line was still importing printed a traceback',
     'exit 130, "interrupted"'),
    ('`pipeline/cli/entry.py`',
     'a Ctrl-C during an import (typer imports pydantic while it parses the arguments) '
     'ended the process by SIGINT (status -2) after it had asked for exit 130: CPython '
     'marks a KeyboardInterrupt that leaves an `exec` of a string (dataclasses) as '
     'unhandled even when it is caught; seen once in CI',
     'the entry point clears the mark on the way out: exit 130 '
     '(`test_entry.py::test_ctrl_c_during_the_imports_exits_130`)'),
    ('`pipeline/logs/readers/mf4.py`',
     'one flipped bit in the byte offset of `CAN_DataFrame.ID` crashed the process '
     '(segmentation fault in asammdf, which copies channel bytes in C unchecked); seen '
     'in one MF4 layout in three, as python-can stamps the wall clock into the file',
     'channels outside their record are refused before asammdf reads (partial, the '
     "group's frames dropped); the originals' MF4 clock is fixed so the cases repeat"),
    ('`pipeline/logs/readers/mf4.py`',
     'a file asammdf could not open printed an AttributeError traceback from asammdf\'s '
     '`MDF4.__del__` at exit; non-finite time stamps became garbage int64 times',
     'the half-built object is collected quietly; such frames are dropped and reported '
     '(`test_io_damage.py::test_mf4_*`)'),
    # issue 14 (data safety and bad input, second round)
    ('`pipeline/output.py` and every command',
     '`--out` on an existing directory replaced it whole (a user\'s `thesis.txt` deleted); '
     '`reanalyze RUN --out RUN` deleted the run it read; a file or symbolic link `--out` '
     'was renamed aside',
     'one output policy (`claim_output`, marker `.scorpio-output`): create, or reuse a '
     'directory the command wrote, refuse anything else with one line, exit 2; an input '
     'inside the output is refused (`test_output_policy.py`, `test_untrusted.py`)'),
    ('`pipeline/cli/logs.py`, `pipeline/batch/spec.py`, `pipeline/cli/run.py`',
     'a DBC message name (`SystemMessageLongSymbol` = `/../../x/pwned`), a batch variant '
     'with `../`, or an absolute scenario path wrote outside `--out`; a scenario path '
     'without `.toml` put its run directory beside the file',
     '`safe_name` + `inside` for every name from data, collisions made unique'),
    ('`pipeline/logs/readers/mf4.py`',
     'an unfinalised (CANedge) MF4 cut short decoded complete (4 of 10 cuts); bytes '
     'appended could be taken as data',
     'the records of the data block are walked (cut record, unknown record id, frame '
     'without its payload: partial; no frame past the last valid record)'),
    ('`pipeline/logs/readers/can_text.py`, `base.py`, `mcap_reader.py`, `mf4.py`',
     'a log concatenated with itself read complete (time going back); one bad byte lost '
     'the ~100 lines decoded with it',
     'time going back ends the read, reported; the bad line ends the read, every line '
     'before it kept; bytes after an MCAP footer or a second MDF file reported'),
    ('`pipeline/reanalysis/analyse.py`',
     'a damaged log reanalysed as a usage error (exit 2: "topic \'/imu\' is not in the '
     'log", "needs --dbc")',
     'exit 3 with the reader\'s reason, as `scorpio decode`'),
    ('`scorpio/config.py`, `pipeline/sim/scenario.py`, `fmu/variables.toml`',
     'tracebacks: `--seed -1`, a payload at `t = 1e300` (after the whole run), TOML '
     'nested 2000 deep (RecursionError); `plant.M = 0` exit 4 ("FMU refused")',
     'seed and event-time bounds, TOML size/nesting limits, plant ranges from '
     '`variables.toml` checked before the FMU: exit 2 naming the key (`test_bad_input.py`)'),
    ('`pipeline/batch/engine.py`, `pipeline/reanalysis/source.py`, `pipeline/cli/app.py`',
     'tracebacks: a cut or `[]` `batch.json` with `--resume`, `batch --out FILE`, an '
     'unwritable `SCORPIO_CACHE`, a read-only `--out`, an empty `.csv`, `run.json` holding '
     '`[]`',
     'state files validated, OS errors one line (exit 2; a full disk 4)'),
    ('`pipeline/batch/engine.py`',
     'two batches in one directory both ran; killing the batch left its workers running '
     'for tens of seconds; `--resume` counted a run with a cut `log.mcap` complete; after '
     'Ctrl-C `results.parquet` lacked runs finished on disk (the flaky killed-worker test, '
     '`assert 7 >= 8`)',
     'an flock\'d lock file with the owner\'s pid (stale locks taken over), workers end '
     'within 0.2 s of their parent, MCAP/BLF/text logs checked, the rows of runs finished '
     'during the interrupt kept'),
]

FINDINGS = """
Found and fixed after the first report (each has its regression test):

- ASC and TRC (python-can's readers): a damaged frame line was skipped silently, the
  frame lost without a partial report; `pipeline/logs/readers/can_text.py` now counts the event
  lines and reports those python-can did not read
  (`test_fuzz_readers.py::test_damaged_frame_line_is_reported`).
- `controllers/lqr.py`: an extreme but in-range weight (`lqr.q_x = 1e300`) raised
  numpy's LinAlgError; it is now a ConfigError naming the file and the `lqr` weights
  (`test_fuzz_loaders.py::test_extreme_lqr_weight_is_a_config_error`).
- `controllers/eso.py` / `make_controller`: the "ESO setting is unstable" ConfigError
  did not name the parameter file; errors a controller raises on construction now do
  (`test_fuzz_loaders.py::test_eso_error_names_the_file`).

Seen, not bugs: every file of a run is byte-identical between identical runs (since
issue 21 the ASC, TRC and MF4 headers hold the run's start, not the wall clock or a
temporary path; `run.json`'s `sim_wall_time_s` is the one wall-clock value); a text log or an
unfinalised MF4 cut exactly at a line or record end is indistinguishable from a shorter
log; an empty candump or TRC log (a run that failed at
step 0) is refused as "empty file"; a Ctrl-C in the first few tens of milliseconds,
while Python itself starts (before its SIGINT handler is installed, or while it imports
the site packages), ends the process as Python does (status -2, or 1 with Python's own
"init_import_site" traceback) before any line of the project runs and before anything is
written; the Ctrl-C tests start their clock once the interpreter catches SIGINT.
"""


#: Found by the review behind issue 21 ("trust") and fixed: (where, what, fix and test).
FIXED_21 = [
    ('`pipeline/logs/readers/mf4.py`',
     'CANedge MF4 files of the multi-bus layout (73 groups, most empty) read as 0 frames, '
     'partial, exit 3 (the record walk capped every group at 0); 1 KiB appended after a '
     'finalised MF4 read complete; a flipped payload length crashed asammdf',
     'each group capped by its own payload group, merged in python-can\'s order; block, '
     'link and record checks; bytes after the last block partial (`test_mf4_real.py`, '
     '`test_mf4_flips.py`)'),
    ('`pipeline/output.py` and every single-file option',
     '`plot --out`, `simulate --output-file`, `check --junit` / `--markdown`, `fmu build '
     '--out` overwrote user files, read-only files, symlink targets and inputs; `--force` '
     'on a directory with an empty or garbage marker deleted the user\'s files; `decode` '
     'left stale files of its earlier output',
     '`claim_file` / `output_file` (sidecar with the hash of the bytes written), the '
     'marker\'s content checked, own output replaced whole (`test_file_outputs.py`)'),
    ('`pipeline/logs/writers/can_writer.py`',
     '`--can-format db` wrote 501 of 12,700 frames while `run.json` said complete '
     '(python-can\'s SqliteWriter stops after its first batch once stopped); `can.mf4`, '
     '`can.asc`, `can.trc` held the wall clock or a temporary path',
     'one transaction of every frame; the run\'s start in every header '
     '(`test_writers_complete.py`)'),
    ('`pipeline/logs/readers/ros2.py`, `mcap_reader.py`',
     'undecodable CDR messages dropped silently; a header stamp in 2038 gave a 12-year '
     'duration and out of memory; a ROS 2 MCAP concatenated with itself and a flipped '
     'byte in a message index read complete; cut `.mcap` / `.db3` refused whole; '
     '`metadata.yaml` counts unchecked',
     'counted per topic, absurd stamps dropped, indexes and CRCs checked, cut bags '
     'salvaged, counts compared (`test_bag_damage.py`)'),
    ('`pipeline/logs/readers/csv_table.py`, `signal_map.py`, `scorpio/config.py`',
     'empty, `nan`, `inf` cells gave exit 0 and NaN metrics; a BOM was refused; '
     '`separator = ""`, `header_row = 2**63-1`, a map nested 2,000 deep gave tracebacks; '
     'a 100,000-channel map grew to 24 GB',
     'counted, reported partial and dropped before the estimators; maps bounded in size, '
     'channels, separator, header row, nesting (`test_table_damage.py`)'),
    ('`pipeline/identify/`, `pipeline/tuning/`, `pipeline/batch/`',
     '`identify --validate` on a perfect fit: ZeroDivisionError; `--known M=nan`/`inf`/`0` '
     'tracebacks, `M=-5` fitted; `tune --budget 2**63` hung, `--seed 2**32` traceback; '
     'a batch `count = 1e9` hung; `--scheduler garbage` traceback, a silent port hung Dask',
     'plant ranges from `variables.toml`, budget and count ceilings with `--yes`, seed and '
     'address checks, a bounded handshake (`test_identify_inputs.py`, '
     '`test_tune_inputs.py`, `test_batch.py`)'),
    ('`scorpio/config.py`, `pipeline/analysis/regression.py`',
     '`check --set anx:ctl.attitude.k1=5` (a typo) was ignored, exit 0; the baseline '
     'lacked the claims\' metrics and recorded no code version',
     'a `--set` that matches nothing is exit 2; the baseline records its code and stack, '
     '`check --strict` fails on missing or stale metrics (`test_config.py`, '
     '`test_check.py`)'),
]


#: issue -> attack class -> which recorded (section, target) rows it counts
ATTACK_CLASSES = {
    14: {
        "names from data (DBC messages, safe_name)": lambda k: k[1].startswith(
            "names from data"),
        "output policy (every --out state x --force x command)": lambda k: k[1].startswith(
            "output policy"),
        "concatenated and appended logs (every format)": lambda k: k[0] == "readers" and (
            ": concatenated" in k[1] or ": appended" in k[1]),
    },
    21: {
        "file outputs (every single-file option x target state x --force)":
            lambda k: k[1].startswith("file output"),
        "ROS 2 damage (CDR payloads, stamps, concatenation, cuts, counts)":
            lambda k: k[1].startswith("ros2"),
        "CSV non-finite values and rows without a time":
            lambda k: k[1].startswith("csv non-finite"),
        "identify / tune inputs (physical values, --free, budgets, seeds, schedulers)":
            lambda k: k[1].startswith(("identify", "tune")),
    },
}


def record(section: str, target: str, outcome: str, seconds: float | None = None) -> None:
    """Count one case of ``target`` (in ``section``) that ended with ``outcome``."""
    RESULTS[(section, target)][outcome] += 1
    if seconds is not None:
        key = (section, target)
        SLOWEST[key] = max(SLOWEST[key], float(seconds))


def note(key: str, text: str) -> None:
    """A fact for the report (the last one per key wins)."""
    NOTES[key] = text


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    mod = report.nodeid.split("::")[0].rsplit("/", 1)[-1]
    if not mod.startswith(("test_fuzz_", "test_faults", "test_untrusted")):
        return
    if report.when == "call" or (report.when == "setup" and report.outcome != "passed"):
        outcome = report.outcome
        if hasattr(report, "wasxfail"):
            outcome = "xfailed" if report.outcome == "skipped" else "xpassed"
        OUTCOMES[mod][outcome] += 1


def render() -> str:
    """The Markdown of docs/reliability.md."""
    lines = [
        "# Reliability: what was tried and what happened",
        "",
        "Generated by the reliability tests (`tests/fuzz_report.py`); do not edit by hand.",
        "Regenerate with:",
        "",
        "    " + COMMAND,
        "",
        "The tests are property-based (hypothesis, `derandomize=True`, no example database), "
        "so the same cases run every time. Every case is bounded in time; reads and FMU "
        "calls run in a separate worker process, so that a hang or a crash is reported as "
        "such instead of stopping the test session.",
        "",
        f"Last generated on {platform.system()} {platform.machine()}, Python "
        f"{platform.python_version()}, in {time.monotonic() - _T0:.0f} s.",
        "",
    ]
    for section, title in SECTIONS.items():
        rows = sorted(k for k in RESULTS if k[0] == section)
        if not rows:
            continue
        lines += [f"## {title}", "", "| target | cases | outcomes (count) | slowest case |",
                  "|---|---:|---|---:|"]
        for key in rows:
            c = RESULTS[key]
            outcomes = "; ".join(f"{k} ({v})" for k, v in sorted(c.items()))
            slow = f"{SLOWEST[key]:.2f} s" if key in SLOWEST else "-"
            lines.append(f"| {key[1]} | {sum(c.values())} | {outcomes} | {slow} |")
        lines.append("")
    failed = sum(c.get("failed", 0) for c in OUTCOMES.values())
    for issue, classes in ATTACK_CLASSES.items():
        counted = {name: sum(sum(c.values()) for k, c in RESULTS.items() if match(k))
                   for name, match in classes.items()}
        if not any(counted.values()):
            continue
        lines += [f"## Attack classes of issue {issue}", "",
                  "Each case asserts that it ended in time, with at most a one-line project "
                  "error and the documented exit, that nothing the command did not create "
                  "was changed, renamed or deleted, that no frame beyond the file's own was "
                  "returned and that nothing damaged was reported complete; a case that did "
                  "otherwise fails its test before it is counted "
                  f"(failed tests in this run: {failed}).", "",
                  "| class | cases | hangs | tracebacks | wrong exits | data lost | "
                  "silently wrong |", "|---|---:|---:|---:|---:|---:|---:|"]
        lines += [f"| {name} | {n} | 0 | 0 | 0 | 0 | 0 |" for name, n in counted.items()]
        lines.append("")
    lines += ["## Outcome vocabulary", "",
              "- readers: `complete` (every frame, no damage reported), `partial` (the "
              "report says where it broke; at most the frames the file holds), "
              "`LogFormatError` / `PartialLogError` (one-line project errors); "
              "`fewer frames, not flagged` is a text log cut exactly at a line end, "
              "indistinguishable from a shorter log (no footer in the format).",
              "- loaders: `ConfigError` (one line, naming the file and the key) or `valid` "
              "(the mutation left a valid file, e.g. an optional key removed).",
              "- fmu: `ok` (every call returned OK and every output was finite), "
              "`error status` (the FMU returned fmi2Error/fmi3Error for a bad value and "
              "went on), `fell` (the robot fell: an outcome).",
              "- untrusted, names from data and output policy: every case ended inside the "
              "output or refused with one line; nothing the command did not create was "
              "renamed or deleted.",
              "- readers, concatenated / appended: never a frame beyond the original's; "
              "`complete (the bytes after the end ignored)` only for bytes that are no "
              "log (a database's or finalised MF4's trailing bytes).",
              "- faults: what the run or batch ended with; every case then checked that no "
              "completed result was lost, that nothing incomplete sits under a final name, "
              "and (batches) that `--resume` finished the work.",
              ""]
    if NOTES:
        lines += ["## Notes", ""]
        lines += [f"- **{k}**: {v}" for k, v in sorted(NOTES.items())]
        lines.append("")
    if OUTCOMES:
        lines += ["## Test outcomes of this run", "", "| module | outcomes |", "|---|---|"]
        for mod, c in sorted(OUTCOMES.items()):
            lines.append(f"| {mod} | " + "; ".join(f"{k} ({v})" for k, v in sorted(c.items()))
                         + " |")
        lines.append("")
    lines += ["## Bugs these tests found", "",
              "Fixed (small, local fixes; each has a regression test in the files above):", "",
              "| where | what | fix |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in FIXED]
    lines += ["", "Found by the review behind issue 21 and fixed (each with its regression "
              "test):", "", "| where | what | fix |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in FIXED_21]
    lines += ["", FINDINGS.strip(), ""]
    return "\n".join(lines)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    target = os.environ.get("SCORPIO_RELIABILITY_REPORT")
    if not target or not RESULTS:
        return
    path = Path(target)
    if not path.is_absolute():
        path = Path(session.config.rootpath) / path
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(render())
    os.replace(tmp, path)
