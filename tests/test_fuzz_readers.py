"""Property-based damage of every log format the readers support, on logs the project wrote.

A short closed-loop run is simulated once (``simulate(..., out=...)``: ``can.blf`` and
``log.mcap``); its timeseries is written again with ``write_can`` in every other CAN
format the readers take and as a CSV IMU table. Hypothesis then damages copies of these
files — truncations, byte flips, inserted garbage, zero-length records (a record or block
length of 0, an empty line, an empty-payload row) — and each damaged copy is read by the
project's reader in a worker process (:mod:`fuzz_worker`) with a time bound.

Each case must end in time, raise only a project error (``LogFormatError`` /
``PartialLogError``, one line) or succeed with a report, and never return more frames than
the file holds. A read that returns fewer frames than written must say ``partial``, except
for a text log cut exactly at a line end (indistinguishable from a shorter log; ASC has a
footer and is checked).
"""

from __future__ import annotations

import re
import sqlite3
import struct
import time
from pathlib import Path

import pytest
from fuzz_worker import Worker
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest_plugins = ["fuzz_report"]


def record(*args: object) -> None:
    import fuzz_report  # loaded as a plugin (pytest_plugins) before any test runs

    fuzz_report.record(*args)


#: per-case time bound of a read, s (a read of these files takes ~10-100 ms)
CASE_TIMEOUT = 10.0
EXAMPLES = 60
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
#: format -> file name of the original
FILES = {"blf": "can.blf", "mcap": "log.mcap", "asc": "can.asc", "candump": "can.log",
         "can-csv": "can.csv", "trc": "can.trc", "mf4": "can.mf4", "sqlite": "can.db",
         "csv-table": "imu.csv"}
TEXT = {"asc", "candump", "can-csv", "trc", "csv-table"}


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    w.warm()
    yield w
    w.close()


def _freeze_mf4_clock(mp: pytest.MonkeyPatch) -> None:
    """python-can's MF4Writer and asammdf stamp the wall clock into an MF4 file (the
    header's start time, the frames' times relative to it, the file history), so its
    bytes, its size and hence the derandomized cases changed from run to run: one in
    three layouts put a flipped bit on the ID channel's byte offset (which crashed
    asammdf, see pipeline/logs/readers/mf4.py). Their clock is fixed while the originals are
    written."""
    import datetime as dt

    import can.io.mf4
    from asammdf.blocks import v4_blocks

    fixed = dt.datetime(2026, 1, 1)

    class FrozenDatetime(dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return fixed if tz is None else fixed.astimezone(tz)

    class Clock:
        def __getattr__(self, name: str):
            return getattr(time, name)

        @staticmethod
        def time() -> float:
            return fixed.timestamp()

    mp.setattr(can.io.mf4, "datetime", FrozenDatetime)
    mp.setattr(v4_blocks, "time", Clock())


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory, worker: Worker) -> dict:
    """format -> (path, bytes, frames): logs written by the project, read back intact."""
    from scorpio.pipeline.logs.writers.can_writer import write_can
    from scorpio.pipeline.sim.runner import simulate

    d = tmp_path_factory.mktemp("originals")
    res = simulate("push_150N", "pid", 0, {"duration": 0.6}, out=d / "run", logs="all",
                   can_format="blf")
    ts = res.timeseries
    with pytest.MonkeyPatch.context() as mp:
        _freeze_mf4_clock(mp)
        for fmt, name in (("asc", "can.asc"), ("log", "can.log"), ("csv", "can.csv"),
                          ("trc", "can.trc"), ("mf4", "can.mf4"), ("db", "can.db")):
            write_can(d / "run" / name, ts, fmt)
    ts[["t", "acc_x", "acc_z", "gyro_y", "gyro_z", "heading"]].to_csv(d / "run" / "imu.csv",
                                                                        index=False)
    # python-can's ASC and TRC writers put the wall-clock time and the (temporary) file
    # path in the header: fixed here so that the mutated bytes, hence the cases, are the
    # same on every run (derandomized hypothesis needs identical originals)
    for name, pattern, fixed in (
            ("can.asc", rb"^date [^\n]*", b"date Thu Jan 01 00:00:00.000 2026"),
            ("can.trc", rb";   [^\n]*\.trc", b";   can.trc")):
        p = d / "run" / name
        p.write_bytes(re.sub(pattern, fixed, p.read_bytes(), count=1, flags=re.M))
    out = {}
    for fmt, name in FILES.items():
        p = d / "run" / name
        status, value, _ = worker.call("fuzz_worker:read_case", str(p), timeout=60)
        assert status == "ok" and value["status"] == "read", value
        assert not value["partial"] and value["frames"] > 0, (fmt, value)
        out[fmt] = (p, p.read_bytes(), value["frames"])
    return out


# ------------------------------------------------------------------ mutations

def _blf_objects(raw: bytes) -> list[int]:
    """Offsets of the top-level objects of a BLF file."""
    if len(raw) < 8:
        return [len(raw)]
    header = struct.unpack_from("<L", raw, 4)[0]
    pos, out = header, []
    while pos + 16 <= len(raw) and raw[pos:pos + 4] == b"LOBJ":
        out.append(pos)
        size = struct.unpack_from("<L", raw, pos + 8)[0]
        if size < 16:
            break
        pos += size + size % 4
    return out or [header]


def _mcap_records(raw: bytes) -> list[int]:
    """Offsets of the records of an MCAP file (after the magic)."""
    pos, out = 8, []
    while pos + 9 <= len(raw):
        out.append(pos)
        length = struct.unpack_from("<Q", raw, pos + 1)[0]
        pos += 9 + length
    return out or [8]


def _mf4_blocks(raw: bytes) -> list[int]:
    return [m.start() for m in re.finditer(rb"##[A-Z]{2}", raw) if m.start() % 8 == 0] or [64]


def _line_starts(raw: bytes) -> list[int]:
    return [0] + [m.end() for m in re.finditer(rb"\n", raw)][:-1]


def zero_record(fmt: str, raw: bytes, index: int, variant: int) -> bytes:
    """Insert (or make) a zero-length record at the index-th record boundary."""
    if fmt == "blf":
        offs = _blf_objects(raw)
        k = offs[index % len(offs)]
        # a base header claiming size 0, or only a header (no body) for a container
        size, otype = (0, 1) if variant % 2 == 0 else (16, 10)
        return raw[:k] + struct.pack("<4sHHLL", b"LOBJ", 16, 1, size, otype) + raw[k:]
    if fmt == "mcap":
        offs = _mcap_records(raw)
        k = offs[index % len(offs)]
        return raw[:k] + bytes([variant % 256]) + struct.pack("<Q", 0) + raw[k:]
    if fmt == "mf4":
        offs = _mf4_blocks(raw)
        k = offs[index % len(offs)]
        return raw[:k + 8] + struct.pack("<Q", 0) + raw[k + 16:]
    if fmt in TEXT:
        offs = _line_starts(raw)
        k = offs[index % len(offs)]
        line = (b"\n", b"\r\n", b"   \n", b"\t\n")[variant % 4]
        return raw[:k] + line + raw[k:]
    raise AssertionError(fmt)


MUTATION = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("flip"), st.floats(0.0, 1.0), st.integers(1, 255)),
    st.tuples(st.just("insert"), st.floats(0.0, 1.0), st.binary(min_size=1, max_size=48)),
    st.tuples(st.just("zero"), st.integers(0, 10_000), st.integers(0, 255)),
)


def mutate(fmt: str, raw: bytes, ops: list[tuple]) -> tuple[bytes, int, set[str]]:
    """Apply ``ops``; return (bytes, frames the damage can have added, kinds applied)."""
    extra, kinds = 0, set()
    for op in ops:
        kind = op[0]
        if kind == "truncate":
            if len(raw) < 2:
                continue
            raw = raw[: max(1, int(op[1] * len(raw)))]
        elif kind == "flip":
            pos = min(len(raw) - 1, int(op[1] * len(raw)))
            b = bytearray(raw)
            b[pos] ^= op[2]
            raw = bytes(b)
        elif kind == "insert":
            pos = int(op[1] * len(raw))
            raw = raw[:pos] + op[2] + raw[pos:]
            if fmt in TEXT:
                extra += op[2].count(b"\n") + op[2].count(b"\r")
        elif kind == "zero":
            if fmt == "sqlite":
                continue  # done on the database itself, see _sqlite_zero_rows
            raw = zero_record(fmt, raw, op[1], op[2])
        kinds.add(kind)
    return raw, extra, kinds


def _sqlite_zero_rows(path: Path, ops: list[tuple]) -> int:
    """Rows with an empty payload (and a DLC that claims 8 bytes) added to a copy."""
    n = sum(1 for op in ops if op[0] == "zero")
    if n:
        con = sqlite3.connect(path)
        with con:
            for op in ops:
                if op[0] == "zero":
                    con.execute("INSERT INTO messages VALUES (?, ?, 0, 0, 0, ?, ?)",
                                (1.767225600e9 + op[1] * 1e-3, op[2], op[2] % 9, b""))
        con.close()
    return n


def _cut_at_line_end(fmt: str, original: bytes, damaged: bytes, ops: list[tuple]) -> bool:
    """A text log that is a prefix of the original ending at a line end."""
    return (fmt in TEXT and fmt != "asc" and original.startswith(damaged)
            and damaged.endswith(b"\n"))


def check_case(worker: Worker, fmt: str, path: Path, original: bytes, damaged: bytes,
               frames: int, extra: int, ops: list[tuple]) -> str:
    status, value, seconds = worker.call("fuzz_worker:read_case", str(path),
                                         timeout=CASE_TIMEOUT)
    assert status != "hang", f"{fmt}: the read did not end within {CASE_TIMEOUT} s: {ops}"
    assert status != "crash", f"{fmt}: the reader crashed the process ({value}): {ops}"
    assert status == "ok", f"{fmt}: not a project error: {value[0]}: {value[1]}\n{value[2]}"
    if value["status"] == "error":
        assert value["type"] in ("LogFormatError", "PartialLogError"), value
        assert "\n" not in value["message"] and str(path) in value["message"], value
        outcome = value["type"]
    else:
        n = value["frames"]
        assert n == value["frames_read"]
        assert n <= frames + extra, f"{fmt}: {n} frames from a file holding {frames}: {ops}"
        if value["partial"]:
            where = value["broke_at"]
            assert where and "\n" not in where and len(where) < 400, where
            outcome = "partial"
        elif n < frames:
            silent = _cut_at_line_end(fmt, original, damaged, ops)
            assert silent, f"{fmt}: {frames - n} frames lost, not reported partial: {ops}"
            outcome = "fewer frames, not flagged"
        else:
            outcome = "complete"
    record("readers", fmt, outcome, seconds)
    return outcome


def _fuzz(fmt: str, ops: list[tuple], originals: dict, worker: Worker, where: Path) -> None:
    path, raw, frames = originals[fmt]
    q = where / path.name
    extra = 0
    if fmt == "sqlite":  # empty-payload rows first, on the intact database
        q.write_bytes(raw)
        extra = _sqlite_zero_rows(q, ops)
        raw = q.read_bytes()
    damaged, more, _ = mutate(fmt, raw, ops)
    q.write_bytes(damaged)
    check_case(worker, fmt, q, raw, damaged, frames, extra + more, ops)


OPS = st.lists(MUTATION, min_size=1, max_size=3)


#: formats whose python-can reader skips unrecognised lines (pipeline/logs/readers/can_text.py
#: counts their event lines to report such a loss as partial)
SKIPS_LINES = ("asc", "trc")


@pytest.mark.parametrize("fmt", list(FILES))
def test_damaged_log_is_read_or_refused_in_time(fmt: str, originals: dict, worker: Worker,
                                                tmp_path: Path) -> None:
    @SETTINGS
    @given(ops=OPS)
    def case(ops: list[tuple]) -> None:
        _fuzz(fmt, ops, originals, worker, tmp_path)

    case()


#: a frame line made unparseable: (format, pattern of the 10th frame line, replacement)
DAMAGED_LINE = {"asc": (rb"(\n[ \d.]+ 1  [0-9A-F]+ +)Rx", rb"\1!x"),
                "trc": (rb"(\n +)(\d+ +[\d.]+ DT)", rb"\1! \2")}


@pytest.mark.parametrize("fmt", sorted(SKIPS_LINES))
def test_damaged_frame_line_is_reported(fmt: str, originals: dict, worker: Worker,
                                        tmp_path: Path) -> None:
    path, raw, frames = originals[fmt]
    pattern, repl = DAMAGED_LINE[fmt]
    matches = list(re.finditer(pattern, raw))
    m = matches[10]
    damaged = raw[:m.start()] + re.sub(pattern, repl, raw[m.start():m.end()]) + raw[m.end():]
    assert damaged != raw
    q = tmp_path / path.name
    q.write_bytes(damaged)
    assert check_case(worker, fmt, q, raw, damaged, frames, 0,
                      [("damaged frame line",)]) == "partial"


CUT_OR_ZERO = st.lists(st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("zero"), st.integers(0, 10_000), st.integers(0, 255))),
    min_size=1, max_size=3)


@pytest.mark.parametrize("fmt", sorted(SKIPS_LINES))
def test_cut_or_zero_length_lines(fmt: str, originals: dict, worker: Worker,
                                  tmp_path: Path) -> None:
    """The formats above, without flips and garbage: truncations and empty lines are
    still read or reported correctly."""

    @settings(SETTINGS, max_examples=25)
    @given(ops=CUT_OR_ZERO)
    def case(ops: list[tuple]) -> None:
        _fuzz(fmt, ops, originals, worker, tmp_path)

    case()


#: concatenations and appended bytes (issue 14): a second copy of the log, or bytes after
#: its end, must never become frames; a concatenation of a format that has time stamps
#: (time going back) must be reported
APPENDED = st.one_of(
    st.tuples(st.just("concatenated"), st.integers(2, 3)),
    st.tuples(st.just("appended"), st.binary(min_size=1, max_size=2000)),
    st.tuples(st.just("appended tail"), st.floats(0.0, 1.0)),
)
#: formats whose readers see a concatenation (time going back; BLF and MCAP: a second
#: file header after the first file's end); SQLite is a database file, whose pages after
#: its declared size are not part of it
SEES_CONCATENATION = {"asc", "candump", "trc", "can-csv", "blf", "mcap", "csv-table", "mf4"}


@pytest.mark.parametrize("fmt", list(FILES))
def test_concatenated_or_appended_log(fmt: str, originals: dict, worker: Worker,
                                      tmp_path: Path) -> None:
    path, raw, frames = originals[fmt]

    @settings(SETTINGS, max_examples=20)
    @given(op=APPENDED)
    def case(op: tuple) -> None:
        kind = op[0]
        if kind == "concatenated":
            damaged = raw * op[1]
        elif kind == "appended":
            damaged = raw + op[1]
        else:  # a piece of the log itself after its end: the most plausible garbage
            k = int(len(raw) * op[1])
            if fmt in TEXT:
                # from a line start: a fragment of a line can be a valid line of its own
                # (indistinguishable, like a text log cut at a line end)
                k = raw.find(b"\n", k) + 1 or len(raw)
            damaged = raw + raw[k:]
        q = tmp_path / path.name
        q.write_bytes(damaged)
        status, value, seconds = worker.call("fuzz_worker:read_case", str(q),
                                             timeout=CASE_TIMEOUT)
        assert status == "ok", (fmt, op[0], status, value)
        if value["status"] == "error":
            assert value["type"] in ("LogFormatError", "PartialLogError"), value
            outcome = value["type"]
        else:
            n = value["frames"]
            # never a frame beyond the original's: the rest is a copy or garbage
            assert n <= frames, f"{fmt}: {n} frames from a log of {frames} + {kind}"
            if value["partial"]:
                outcome = "partial"
            else:
                assert n == frames, f"{fmt}: {frames - n} frames lost silently ({kind})"
                assert not (kind == "concatenated" and fmt in SEES_CONCATENATION), (
                    f"{fmt}: a concatenation read as complete")
                outcome = "complete (the bytes after the end ignored)"
        record("readers", f"{fmt}: {kind}", outcome, seconds)

    case()


# ------------------------------------------- regressions of the bugs these tests found


def test_blf_of_a_failed_run_is_not_partial(tmp_path: Path, originals: dict) -> None:
    """The 'run failed' marker object is padded to 4 bytes; the padding at the end of the
    file was taken for an incomplete object (every failed/interrupted run read partial)."""
    import pandas as pd

    from scorpio.pipeline.logs.readers import read_all
    from scorpio.pipeline.logs.writers.can_writer import write_can

    ts = pd.read_parquet(originals["blf"][0].parent / "timeseries.parquet")
    for status in ("failed", "interrupted"):
        p = tmp_path / f"{status}.blf"
        n = write_can(p, ts.iloc[:50], "blf", status=status)
        chunks, rep = read_all(p)
        assert not rep.partial and sum(len(c) for c in chunks) == n, rep


def test_blf_cut_inside_its_header_is_partial(tmp_path: Path, originals: dict,
                                              worker: Worker) -> None:
    """A BLF cut between byte 72 and 144 read as a complete empty log."""
    path, raw, frames = originals["blf"]
    for cut in (80, 100, 143):
        q = tmp_path / "cut.blf"
        q.write_bytes(raw[:cut])
        assert check_case(worker, "blf", q, raw, raw[:cut], frames, 0,
                          [("truncate", cut)]) == "partial"


def test_blf_damage_report_is_short(tmp_path: Path, originals: dict, worker: Worker) -> None:
    """A container cut mid-way put the decompressed bytes into broke_at (a tuple repr)."""
    path, raw, frames = originals["blf"]
    q = tmp_path / "cut.blf"
    q.write_bytes(raw[:1000])
    status, value, _ = worker.call("fuzz_worker:read_case", str(q), timeout=CASE_TIMEOUT)
    assert status == "ok" and value["partial"], value
    assert value["broke_at"] == "byte 144: file ends inside a log container", value


def test_mf4_with_a_damaged_channel_block_is_partial(tmp_path: Path, originals: dict,
                                                     worker: Worker) -> None:
    """A zeroed block length lost the CAN_DataFrame.DataBytes channel: 0 frames, no
    'partial' (the reader took the group for one without data frames)."""
    path, raw, frames = originals["mf4"]
    damaged = zero_record("mf4", raw, 255, 0)
    q = tmp_path / path.name
    q.write_bytes(damaged)
    assert check_case(worker, "mf4", q, raw, damaged, frames, 0,
                      [("zero", 255, 0)]) in ("partial", "LogFormatError")
