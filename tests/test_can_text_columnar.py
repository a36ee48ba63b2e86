"""The columnar path of the text CAN readers (ASC, candump, CAN CSV, TRC) against their
per-line path.

Both paths read the same file: the chunks must be identical field by field (values,
dtypes, chunk boundaries) and so must the read reports. Files come from the project's
writer (``write_can``), from python-can's writers (TRC: versions 2.1 and 1.0), and from a
generator of odd lines
(headers, comments, remote / FD / error frames, extra spaces, odd data, CRLF, bytes
that are not UTF-8, time going back, damaged lines) mixed with canonical frame lines.
"""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from synthetic import synthetic_timeseries
from test_io_common import make_messages
from test_io_common import write_can as write_python_can

from scorpio.errors import LogFormatError
from scorpio.pipeline.logs.readers import can_text, read_all
from scorpio.pipeline.logs.writers.can_writer import write_can

FIELDS = ("timestamps_ns", "arbitration_id", "is_extended", "dlc", "length", "data",
          "channel", "is_remote")


def read_both(path: Path, chunk_frames: int = 500) -> tuple[list, dict, list, dict]:
    """(chunks, report) of the columnar path, then of the per-line path (a file either
    refuses: no chunks, the error's message as the report)."""
    out: list = []
    for flag in (True, False):
        saved = can_text.COLUMNAR
        can_text.COLUMNAR = flag
        try:
            chunks, report = read_all(path, chunk_frames=chunk_frames)
            out += [chunks, report.to_dict()]
        except LogFormatError as exc:
            out += [[], {"error": str(exc)}]
        finally:
            can_text.COLUMNAR = saved
    return tuple(out)


def assert_same(path: Path, chunk_frames: int = 500) -> tuple[list, dict]:
    fast, rep_fast, slow, rep_slow = read_both(path, chunk_frames)
    assert [len(c) for c in fast] == [len(c) for c in slow]
    for a, b in zip(fast, slow, strict=True):
        for f in FIELDS:
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and x.shape == y.shape, f
            assert np.array_equal(x, y), f
    assert rep_fast == rep_slow
    return fast, rep_fast


@pytest.mark.parametrize("fmt", ["asc", "log", "csv", "trc"])
def test_project_writer_logs_read_identically(tmp_path: Path, fmt: str) -> None:
    ts = synthetic_timeseries(1500, seed=3)
    path = tmp_path / f"can.{fmt}"
    n = write_can(path, ts, fmt)
    chunks, rep = assert_same(path, chunk_frames=777)
    assert sum(len(c) for c in chunks) == n == rep["frames_read"] and not rep["partial"]


@pytest.mark.parametrize("suffix", [".asc", ".log", ".csv", ".trc"])
@pytest.mark.parametrize("fd", [False, True])
def test_python_can_logs_read_identically(tmp_path: Path, suffix: str, fd: bool) -> None:
    if fd and suffix != ".asc":
        pytest.skip("python-can's candump writer: FD frames are read per line anyway; "
                    "its CSV and TRC writers do not write FD frames")
    msgs = make_messages(2000, seed=11, fd=fd)
    path = write_python_can(tmp_path / f"m{suffix}", msgs)
    chunks, rep = assert_same(path, chunk_frames=300)
    assert rep["frames_read"] == len(msgs) and not rep["partial"]


def test_a_long_log_crosses_blocks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # small blocks: runs of canonical lines cut by the block ends, lines cut in two
    monkeypatch.setattr(can_text, "BLOCK_BYTES", 997)
    for fmt in ("asc", "log", "csv", "trc"):
        path = tmp_path / f"b.{fmt}"
        write_can(path, synthetic_timeseries(300, seed=5), fmt)
        chunks, rep = assert_same(path, chunk_frames=64)
        assert rep["frames_read"] > 1500


# ------------------------------------------------------------------ odd lines, mixed

_HEX = "0123456789ABCDEFabcdef"


def _hexs(draw: st.DrawFn, n: int) -> str:
    return "".join(draw(st.sampled_from(_HEX)) for _ in range(n))


@st.composite
def candump_line(draw: st.DrawFn, t: float) -> str:
    kind = draw(st.integers(0, 11))
    ts = f"({t:.6f})"
    chan = draw(st.sampled_from(["vcan0", "can1", "0", "7", "can", "x12y"]))
    cid = _hexs(draw, draw(st.sampled_from([3, 8, 3, 8, 2, 5])))
    data = _hexs(draw, draw(st.integers(0, 17)))
    tail = draw(st.sampled_from(["", " R", " T", " r"]))
    if kind <= 5:  # canonical (or nearly)
        return f"{ts} {chan} {cid}#{data}{tail}"
    return draw(st.sampled_from([
        f"{ts} {chan} {cid}#R{tail}",               # remote
        f"{ts} {chan} {cid}##1{data}{tail}",        # FD
        f"{ts} {chan} 20000080#{tail}",             # error frame
        f"{ts}  {chan} {cid}#{data}",               # two spaces
        f" {ts} {chan} {cid}#{data} ",              # surrounding spaces
        "",                                          # blank
        f"{ts} {chan}",                              # damaged
        f"({t - 5:.6f}) {chan} {cid}#{data}",        # time goes back
        f"{ts} {chan} {cid}#{data}\r",               # CRLF
        f"{ts} {chan} {cid}#\xe9{data}",            # not ASCII
        f"{ts} can\udcff0 {cid}#{data}",            # not UTF-8, in the interface
    ]))


@st.composite
def asc_line(draw: st.DrawFn, t: float) -> str:
    kind = draw(st.integers(0, 9))
    ts = f"{t:9.6f}"
    chan = draw(st.sampled_from(["1", "2", "0", "12"]))
    cid = _hexs(draw, draw(st.integers(1, 8))) + draw(st.sampled_from(["", "", "x", "X"]))
    dlc = draw(st.sampled_from("0123456789ABCDEF"))
    data = " ".join(_hexs(draw, 2) for _ in range(draw(st.integers(0, 10))))
    dirn = draw(st.sampled_from(["Rx", "Tx"]))
    if kind <= 5:
        return f" {ts} {chan}  {cid:<15} {dirn:<4} d {dlc} {data}"
    return draw(st.sampled_from([
        f" {ts} {chan}  {cid:<15} {dirn:<4} r {dlc}",     # remote
        f" {ts} {chan}  ErrorFrame",                       # error frame
        f" {ts} {chan}  {cid:<15} {dirn:<4} D {dlc} {data}",
        f" {ts} {chan}  {cid:<15} {dirn:<4} d {dlc} 1 {data}",  # one-digit byte
        f" {ts} CANFD   1 Rx        12x   1 0 9 12 00 01 02 03 04 05 06 07 08 09 0A 0B "
        "0 0 3000 0 0 0 0 0",
        f" {ts} Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%",
        "// a comment",
        f" {t - 5:9.6f} {chan}  {cid:<15} {dirn:<4} d {dlc} {data}",  # time goes back
        f" {ts} {chan}  {cid:<15} {dirn:<4} d",          # damaged
        f" {ts} {chan}  {cid:<15} {dirn:<4} d {dlc} {data}\r",
    ]))


ASC_HEAD = ("date Wed Nov 15 10:00:00.000 2023\nbase hex  timestamps absolute\n"
            "internal events logged\nBegin Triggerblock Wed Nov 15 10:00:00.000 2023\n"
            " 0.000000 Start of measurement\n")


@st.composite
def text_log(draw: st.DrawFn, fmt: str) -> str:
    n = draw(st.integers(1, 120))
    t0 = 1_700_000_000.0 if fmt == "log" else 0.0
    make = candump_line if fmt == "log" else asc_line
    lines = [draw(make(t0 + 0.001 * i)) for i in range(n)]
    if fmt == "log":  # the reader takes a file whose first line is a frame
        lines.insert(0, f"({t0 - 0.001:.6f}) can0 123#00")
    body = "\n".join(lines) + "\n"
    if fmt == "asc":
        body = ASC_HEAD + body + draw(st.sampled_from(["End TriggerBlock\n", ""]))
    return body


@pytest.mark.parametrize("fmt", ["asc", "log"])
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_odd_lines_read_identically(tmp_path: Path, fmt: str, data: st.DataObject) -> None:
    text = data.draw(text_log(fmt))
    path = tmp_path / f"odd.{fmt}"
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    assert_same(path, chunk_frames=data.draw(st.integers(1, 50)))


def test_non_utf8_byte_keeps_the_lines_before(tmp_path: Path) -> None:
    # past the first 4 kB the reader sniffs: a damaged line, not a binary file
    lines = [f"({1_700_000_000 + i / 100:.6f}) can0 123#0011" for i in range(500)]
    raw = ("\n".join(lines[:300]) + "\n").encode() + b"(1700000003.0) can0 123#\xff\n" + \
        ("\n".join(lines[301:]) + "\n").encode()
    path = tmp_path / "bad.log"
    path.write_bytes(raw)
    chunks, rep = assert_same(path)
    assert rep["partial"] and rep["frames_read"] == 300


@pytest.mark.parametrize("fmt", ["asc", "log"])
def test_time_going_back_reported_at_the_same_place(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / f"two.{fmt}"
    write_can(path, synthetic_timeseries(400, seed=2), fmt)
    text = path.read_text()
    if fmt == "asc":  # a second log's frames appended inside the trigger block
        body = text[:text.rindex("End TriggerBlock")]
        frames = [ln for ln in body.splitlines() if " Rx " in ln]
        text = body + "\n".join(frames[:50]) + "\nEnd TriggerBlock\n"
    else:
        text = text + text[: len(text) // 3].rsplit("\n", 1)[0] + "\n"
    path.write_text(text)
    chunks, rep = assert_same(path, chunk_frames=1000)
    assert rep["partial"] and "time goes back" in rep["broke_at"]


@pytest.mark.parametrize("fmt", ["asc", "log"])
def test_odd_lines_spread_through_a_log(tmp_path: Path, fmt: str,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    # canonical runs cut every 37 lines (the scan window shrinks and grows again)
    monkeypatch.setattr(can_text, "BLOCK_BYTES", 1 << 14)
    path = tmp_path / f"spread.{fmt}"
    write_can(path, synthetic_timeseries(800, seed=9), fmt)
    lines = path.read_text().splitlines()
    odd = " 0.0 Statistic: D 0 R 0 XD 0" if fmt == "asc" else None
    out = []
    for i, ln in enumerate(lines):
        out.append(ln)
        if i % 37 == 36 and ("Rx" in ln if fmt == "asc" else "#" in ln):
            out.append(odd if odd else ln.replace(" ", "  ", 1))  # two blanks: per line
    path.write_text("\n".join(out) + "\n")
    chunks, rep = assert_same(path, chunk_frames=999)
    assert rep["frames_read"] > 5000 and not rep["partial"]


# ------------------------------------------------------- CAN CSV and TRC (1.0, 2.x)

def test_python_can_trc_1_0_reads_identically(tmp_path: Path) -> None:
    # python-can's TRCWriter writes 2.1 by default and 1.0 when told (no version line)
    msgs = make_messages(2000, seed=12)
    path = tmp_path / "v10.trc"
    writer = can.TRCWriter(str(path))
    writer.file_version = can.io.trc.TRCFileVersion.V1_0
    for m in msgs:
        writer.on_message_received(m)
    writer.stop()
    assert not path.read_text().startswith(";$FILEVERSION")
    chunks, rep = assert_same(path, chunk_frames=333)
    assert rep["frames_read"] == len(msgs) and not rep["partial"]


def _b64(draw: st.DrawFn, n: int) -> str:
    import base64

    return base64.b64encode(bytes(draw(st.integers(0, 255)) for _ in range(n))).decode()


@st.composite
def csv_line(draw: st.DrawFn, t: float) -> str:
    kind = draw(st.integers(0, 11))
    cid = hex(draw(st.integers(0, (1 << 29) - 1)))
    ext = draw(st.sampled_from("01"))
    dlc = draw(st.integers(0, 9))
    data = _b64(draw, draw(st.integers(0, 9)))
    if kind <= 5:  # canonical (or nearly: a 9-byte payload, DLC 9, 0X, no prefix)
        cid = draw(st.sampled_from([cid, cid.upper(), cid[2:]]))
        return f"{t!r},{cid},{ext},0,0,{dlc},{data}"
    return draw(st.sampled_from([
        f"{t!r},{cid},{ext},1,0,{dlc},{data}",        # remote
        f"{t!r},{cid},{ext},0,1,{dlc},{data}",        # error frame
        f"{t!r},{cid},2,0,0,{dlc},{data}",            # extended neither 0 nor 1
        f"{t!r},{cid},{ext},0,0,{dlc},{data[:-1]}",   # bad padding
        f"{t!r},{cid},{ext},0,0,{dlc},{data}==",
        f"{t!r},{cid},{ext},0,0,{dlc}",               # 6 fields
        f"{t!r},{cid},{ext},0,0,{dlc},{data},",       # 8 fields
        "",                                           # blank
        f" {t!r},{cid},{ext},0,0,{dlc},{data}",       # blank before the time
        f"{t:.3e},{cid},{ext},0,0,{dlc},{data}",      # exponent
        f"{t!r},0x1{cid[2:]:0>9},{ext},0,0,{dlc},{data}",  # 10 digits
        f"{t!r},{cid},{ext},0,0,-1,{data}",
        f"{t!r},{cid},{ext},0,0,{dlc},{data}\r",      # CRLF
        f"{t!r},{cid},{ext},0,0,{dlc},{data}\xe9",    # not ASCII
        f"{t - 5!r},{cid},{ext},0,0,{dlc},{data}",    # time goes back
        f"{t!r},{cid},{ext},0,0,{dlc},{_b64(draw, 12)}",  # 16 characters
    ]))


@st.composite
def trc2_line(draw: st.DrawFn, t: float) -> str:
    kind = draw(st.integers(0, 11))
    n = draw(st.integers(0, 99999))
    bus = draw(st.sampled_from(["1", "2", "16", "40000"]))
    cid = _hexs(draw, draw(st.sampled_from([4, 4, 7, 8, 3, 1])))
    dirn = draw(st.sampled_from(["Rx", "Tx"]))
    dlc = draw(st.integers(0, 8))
    data = " ".join(_hexs(draw, 2) for _ in range(draw(st.integers(0, 9))))
    ts = f"{t:13.3f}"
    if kind <= 5:
        return f"{n:>7} {ts} DT {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data}"
    return draw(st.sampled_from([
        f"{n:>7} {ts} RR {bus:>2} {cid:>8} {dirn} -  {dlc:<4}",       # remote
        f"{n:>7} {ts} FD {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data}",  # FD
        f"{n:>7} {ts} ST {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data}",  # status
        f"{n:>7} {ts} ER {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data}",  # unknown type
        f"{n:>7} {ts} DT {bus:>2} {cid:>8} {dirn} -  {dlc:<4} 1 {data}",  # one digit
        f"{n:>7} {ts} DT {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data.replace(' ', '')}",
        f"{n:>7} {ts} DT {bus:>2} {cid:>8} {dirn} -  5",                # DLC, no data
        f"{n:>7}\t{ts}\tDT\t{bus}\t{cid}\t{dirn}\t-\t{dlc}\t{data}",    # tabs
        "; a comment",
        "",
        f"{n:>7} {t - 5000:13.3f} DT {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data}",  # back
        f"{n:>7} {-t:13.3f} DT {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data}",
        f"{n:>7} {ts} DT {bus:>2} {cid:>8} {dirn} -  {dlc:<4} {data}\r",
        f"{n:>7} {ts} DT {bus:>2} {cid:>8}",                            # damaged
        f"{n:>7} {ts} DT {bus:>2} {cid:>8} {dirn} \xe9  {dlc:<4} {data}",
    ]))


@st.composite
def trc1_line(draw: st.DrawFn, t: float, version: str = "1.0") -> str:
    kind = draw(st.integers(0, 9))
    n = draw(st.integers(0, 99999))
    cid = _hexs(draw, draw(st.sampled_from([4, 4, 7, 8, 3])))
    dlc = draw(st.integers(0, 8))
    data = " ".join(_hexs(draw, 2) for _ in range(draw(st.integers(0, 9))))
    dirn = draw(st.sampled_from(["Rx", "Tx", "Rx", "Tx", "Warng"]))
    bus = draw(st.sampled_from(["1", "2", "40000"]))
    # the columns between the time and the ID, by version
    mid = {"1.0": "", "1.1": f"{dirn} ", "1.3": f"{bus} {dirn} "}[version]
    rsv = " -" if version == "1.3" else ""
    ts = f"{t:7.0f}" if version == "1.0" else f"{t:9.1f}"
    if kind <= 5:
        return f"{n:>6}) {ts} {mid}{cid:>8}{rsv} {dlc:<1} {data}"
    return draw(st.sampled_from([
        f"{n:>6}) {ts} {mid}FFFFFFFF{rsv} 4 00 00 00 00",     # 1.0: bus information
        f"{n:>6}) {ts} {mid}{cid:>8}{rsv} {dlc:<1} RTR",       # remote
        f"{n:>6}) {ts} {mid}{cid:>8}{rsv} {dlc:<1} 123 {data}",  # three digits
        f"{n:>6}) {ts} {mid}{cid:>8}{rsv} {dlc:<1} 1 {data}",
        f"{n:>6}) {t + 0.5:9.2f} {mid}{cid:>8}{rsv} {dlc:<1} {data}",
        f"{n:>6}) {t - 5000:7.0f} {mid}{cid:>8}{rsv} {dlc:<1} {data}",  # time goes back
        ";   a comment",
        "",
        f"{n:>6}) {ts} {mid}{cid:>8}",                           # damaged
        f"{n:>6}) {ts} {mid}{cid:>8}{rsv} {dlc:<1} {data}\r",
    ]))


TRC2_HEAD = (";$FILEVERSION=2.1\n;$STARTTIME=45245.4166666667\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n"
             ";\n;   Generated by hand\n")
TRC1_HEAD = ";##########\n;   Start time: 15.11.2023 10:00:00.000.0\n;---+-- ---+---\n"
TRC1X_HEAD = ";$FILEVERSION={}\n;$STARTTIME=45245.4166666667\n;\n;   Generated by hand\n"


@pytest.mark.parametrize("fmt", ["csv", "trc2", "trc1", "trc1.1", "trc1.3"])
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_odd_csv_trc_lines_read_identically(tmp_path: Path, fmt: str,
                                            data: st.DataObject) -> None:
    n = data.draw(st.integers(1, 120))
    if fmt == "csv":
        lines = [data.draw(csv_line(1_700_000_000.0 + 0.001 * i)) for i in range(n)]
        head = can_text.CAN_CSV_HEADER + "\n"
    else:
        version = {"trc1": "1.0", "trc1.1": "1.1", "trc1.3": "1.3"}.get(fmt)
        if fmt == "trc2":
            lines = [data.draw(trc2_line(1.0 * i)) for i in range(n)]
        else:
            lines = [data.draw(trc1_line(1.0 * i, version)) for i in range(n)]
        head = {"trc2": TRC2_HEAD, "trc1": TRC1_HEAD}.get(fmt) or TRC1X_HEAD.format(version)
    eol = data.draw(st.sampled_from(["\n", "\r\n"]))
    text = head + eol.join(lines) + eol
    path = tmp_path / f"odd.{fmt[:3]}"
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    assert_same(path, chunk_frames=data.draw(st.integers(1, 50)))


@pytest.mark.parametrize("fmt", ["csv", "trc"])
def test_csv_trc_time_going_back_reported_at_the_same_place(tmp_path: Path,
                                                            fmt: str) -> None:
    path = tmp_path / f"two.{fmt}"
    write_can(path, synthetic_timeseries(400, seed=2), fmt)
    raw = path.read_bytes()
    body = [ln for ln in raw.splitlines(keepends=True) if not ln.startswith((b";", b"time"))]
    path.write_bytes(raw + b"".join(body[:300]))  # the first frames again
    chunks, rep = assert_same(path, chunk_frames=1000)
    assert rep["partial"] and "time goes back" in rep["broke_at"]


@pytest.mark.parametrize("fmt", ["csv", "trc"])
def test_csv_trc_odd_lines_spread_through_a_log(tmp_path: Path, fmt: str,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    # canonical runs cut every 37 lines by a line python-can reads the same but the
    # columnar path leaves to it (CSV: no 0x prefix is still canonical, so a blank
    # before the time; TRC: tabs are canonical, so a form feed after the line)
    monkeypatch.setattr(can_text, "BLOCK_BYTES", 1 << 14)
    path = tmp_path / f"spread.{fmt}"
    write_can(path, synthetic_timeseries(800, seed=9), fmt)
    lines = path.read_bytes().splitlines(keepends=True)
    out = []
    for i, ln in enumerate(lines):
        out.append(ln)
        if i % 37 == 36 and not ln.startswith((b";", b"time")):
            out.append(b" " + ln if fmt == "csv" else ln.rstrip() + b"\x0c\r\n")
    path.write_bytes(b"".join(out))
    chunks, rep = assert_same(path, chunk_frames=999)
    assert rep["frames_read"] > 5000 and not rep["partial"]


@pytest.mark.parametrize("fmt", ["csv", "trc", "trc1.0"])
def test_csv_trc_frames_are_taken_in_columns(tmp_path: Path, fmt: str,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # every frame but the first (python-can's, past the header) goes through the columns
    cls = can_text.CanCsvReader if fmt == "csv" else can_text.TrcReader
    taken = []
    orig = cls._fast_fields

    def counting(self: can_text.PythonCanTextReader, rows: list, reader: object) -> tuple:
        taken.append(len(rows))
        return orig(self, rows, reader)

    monkeypatch.setattr(cls, "_fast_fields", counting)
    msgs = make_messages(1000, seed=4)
    path = tmp_path / f"c.{fmt[:3]}"
    writer = can.CSVWriter(str(path)) if fmt == "csv" else can.TRCWriter(str(path))
    if fmt == "trc1.0":
        writer.file_version = can.io.trc.TRCFileVersion.V1_0
    for m in msgs:
        writer.on_message_received(m)
    writer.stop()
    chunks, rep = read_all(path)
    assert rep.frames_read == len(msgs) and sum(taken) == len(msgs) - 1


@pytest.mark.parametrize("version", ["1.1", "1.3"])
def test_trc_1_1_and_1_3_taken_in_columns(tmp_path: Path, version: str,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # versions python-can reads but does not write (PEAK's layouts), written by hand
    taken = []
    orig = can_text.TrcReader._fast_fields

    def counting(self: can_text.TrcReader, rows: list, reader: object) -> tuple:
        taken.append(len(rows))
        return orig(self, rows, reader)

    monkeypatch.setattr(can_text.TrcReader, "_fast_fields", counting)
    lines = []
    for i in range(500):
        mid = "Rx " if version == "1.1" else f"{1 + i % 3} Tx "
        rsv = " -" if version == "1.3" else ""
        lines.append(f"{i + 1:>6}) {i * 1.5:9.1f} {mid}{0x100 + i % 7:04X}{rsv} 3 0A 0B "
                     f"{i % 256:02X}")
    path = tmp_path / f"v{version}.trc"
    path.write_text(TRC1X_HEAD.format(version) + "\r\n".join(lines) + "\r\n")
    chunks, rep = assert_same(path, chunk_frames=128)
    assert rep["frames_read"] == 500 and sum(taken) == 499
    c = can_text.CanChunk.concat(chunks)
    assert list(c.channel[:3]) == ([1, 1, 1] if version == "1.1" else [1, 2, 3])
    assert list(c.data[5, :4]) == [0x0A, 0x0B, 5, 0] and list(c.length[:2]) == [3, 3]
