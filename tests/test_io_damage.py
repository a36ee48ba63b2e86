"""Damaged input: truncated and byte-flipped copies of every format, empty and non-log files.

Every read runs in a forked process with a timeout: a reader must never hang. It either
raises a one-line LogFormatError, or returns at most the frames written; returning fewer
frames than written is only allowed when the report says ``partial``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest
from test_io_common import make_messages, read_summary, run_with_timeout, write_can
from test_io_roundtrip import write_mcap

from scorpio.errors import LogFormatError
from scorpio.pipeline.logs.readers import open_log, read_all

N_FRAMES = 6000  # BLF: three log containers
TEXT = {".asc", ".log", ".csv", ".trc", "table.csv"}


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, int]]:
    d = tmp_path_factory.mktemp("orig")
    msgs = make_messages(N_FRAMES, seed=3)
    out = {s: (write_can(d / f"x{s}", msgs), N_FRAMES)
           for s in (".blf", ".asc", ".log", ".csv", ".trc", ".mf4", ".db")}
    write_mcap(d / "x.mcap", n=2000)
    out[".mcap"] = (d / "x.mcap", 2000 + 400)  # the protobuf messages are not rows
    k = np.arange(3000)
    pd.DataFrame({"t": k * 0.005, "acc_x": np.sin(k)}).to_csv(d / "imu.csv", index=False)
    out["table.csv"] = (d / "imu.csv", 3000)
    return out


def _check(status: str, value: object, written: int, must_be_partial: bool) -> None:
    assert status != "hang", "reader hung"
    if status == "error":
        name, message, tb = value
        assert name == "LogFormatError", tb
        assert "\n" not in message
        return
    assert value["frames"] <= written
    rep = value["report"]
    if must_be_partial:
        assert rep["partial"], rep
    if value["frames"] < written:
        assert rep["partial"], f"{written - value['frames']} frames lost silently: {rep}"
    if rep["partial"]:
        assert rep["broke_at"]


KINDS = [".blf", ".asc", ".log", ".csv", ".trc", ".mf4", ".db", ".mcap", "table.csv"]


@pytest.mark.parametrize("kind", KINDS)
def test_truncated(tmp_path: Path, originals: dict, kind: str) -> None:
    path, written = originals[kind]
    raw = path.read_bytes()
    for frac in (0.1, 0.5, 0.9, 0.999):
        cut = int(len(raw) * frac)
        if kind in TEXT:
            # a text log cut exactly after a newline is indistinguishable from a shorter
            # log (no footer; ASC excepted): cut inside a line
            while raw[cut - 1:cut] == b"\n" or raw[cut:cut + 1] == b"\n":
                cut -= 1
        q = tmp_path / path.name
        q.write_bytes(raw[:cut])
        status, value = run_with_timeout(read_summary, str(q))
        _check(status, value, written, must_be_partial=True)


@pytest.mark.parametrize("kind", KINDS)
def test_byte_flipped(tmp_path: Path, originals: dict, kind: str) -> None:
    path, written = originals[kind]
    raw = path.read_bytes()
    rng = np.random.default_rng(sum(map(ord, kind)))
    for pos in rng.integers(0, len(raw), 8):
        b = bytearray(raw)
        b[int(pos)] ^= 0xFF
        q = tmp_path / path.name
        q.write_bytes(bytes(b))
        status, value = run_with_timeout(read_summary, str(q))
        _check(status, value, written, must_be_partial=False)


# ------------------------------------------------- python-can issue #1584 (obj_size 0)


def _blf_with_zero_size_object(path: Path, header_version: int | None = None) -> int:
    """An uncompressed BLF whose 11th inner object claims obj_size 0."""
    writer = can.BLFWriter(str(path), compression_level=0)
    for m in make_messages(50, seed=1):
        writer.on_message_received(m)
    writer.stop()
    raw = bytearray(path.read_bytes())
    k = -1
    for _ in range(11):
        k = raw.index(b"LOBJ", k + 1 + (0 if k < 0 else 3))
        if k == 144:  # the container itself
            k = raw.index(b"LOBJ", k + 4)
    struct.pack_into("<L", raw, k + 8, 0)
    if header_version is not None:
        struct.pack_into("<H", raw, k + 6, header_version)
    path.write_bytes(bytes(raw))
    return 50


def _python_can_count(path: str) -> int:
    return sum(1 for _ in can.BLFReader(path))


@pytest.mark.parametrize("version", [None, 0])
def test_blf_zero_size_object_does_not_hang(tmp_path: Path, version: int | None) -> None:
    path = tmp_path / "zero.blf"
    written = _blf_with_zero_size_object(path, version)
    status, value = run_with_timeout(read_summary, str(path), timeout=20)
    _check(status, value, written, must_be_partial=True)
    assert value["frames"] == 10  # the 10 frames before the damaged object


def test_python_can_blf_reader_hangs_on_it(tmp_path: Path) -> None:
    """The reason for our own BLF parser (python-can#1584): python-can loops forever."""
    path = tmp_path / "zero.blf"
    _blf_with_zero_size_object(path, 0)
    status, _ = run_with_timeout(_python_can_count, str(path), timeout=3)
    assert status == "hang"


# -------------------------------------------------------------- empty / not a log


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv", ".trc", ".mf4", ".mcap",
                                    ".db"])
def test_empty_file(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"empty{suffix}"
    p.write_bytes(b"")
    with pytest.raises(LogFormatError) as err:
        read_all(p)
    msg = str(err.value)
    assert "\n" not in msg and str(p) in msg and "empty" in msg and "expected" in msg


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv", ".trc", ".mf4", ".mcap",
                                    ".db"])
def test_text_file_is_not_a_log(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"notes{suffix}"
    p.write_text("These are my notes.\nNothing to see here, 1, 2, 3\n")
    with pytest.raises(LogFormatError) as err:
        read_all(p)
    msg = str(err.value)
    assert "\n" not in msg and str(p) in msg and "expected" in msg


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".trc", ".mf4", ".mcap", ".db"])
def test_binary_garbage_is_not_a_log(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"noise{suffix}"
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(LogFormatError) as err:
        read_all(p)
    assert "\n" not in str(err.value) and str(p) in str(err.value)


def test_unknown_suffix_missing_file_directory(tmp_path: Path) -> None:
    p = tmp_path / "x.xyz"
    p.write_bytes(b"abc")
    with pytest.raises(LogFormatError, match=r"unknown log suffix '.xyz', expected one of"):
        open_log(p)
    with pytest.raises(LogFormatError, match="file not found"):
        open_log(tmp_path / "missing.blf")
    d = tmp_path / "dir.blf"
    d.mkdir()
    with pytest.raises(LogFormatError, match="not a regular file"):
        open_log(d)


def test_partial_error_carries_report(tmp_path: Path, originals: dict) -> None:
    from scorpio.errors import PartialLogError

    path, _ = originals[".blf"]
    q = tmp_path / "t.blf"
    q.write_bytes(path.read_bytes()[:40000])
    with pytest.raises(PartialLogError) as err:
        read_all(q, strict=True)
    assert err.value.report.partial and err.value.report.frames_read > 0
    assert err.value.exit_code == 3


# ------------------------------------------------- MF4: damage asammdf does not catch


def _plain_mf4(path: Path, n: int = 50) -> tuple[bytes, int]:
    """An uncompressed MF4 of ``n`` frames; its bytes and the offset of its DT data."""
    writer = can.io.MF4Writer(str(path), compression_level=0)
    for m in make_messages(n, seed=3):
        writer.on_message_received(m)
    writer.stop()
    raw = path.read_bytes()
    k = raw.index(b"##DT")
    assert struct.unpack_from("<Q", raw, k + 8)[0] == 24 + n * 84  # 84-byte records
    return raw, k + 24


def test_mf4_channel_outside_its_record_is_partial_not_a_crash(tmp_path: Path) -> None:
    """A channel block whose byte offset points past the record made asammdf copy
    bytes from beyond its buffer in C: a segmentation fault (found by the fuzz tests)."""
    from asammdf import MDF

    q = tmp_path / "x.mf4"
    raw, _ = _plain_mf4(q)
    mdf = MDF(str(q), process_bus_logging=False)
    cn = next(c for c in mdf.groups[0].channels if c.name == "CAN_DataFrame.ID")
    address = cn.address
    mdf.close()
    links = struct.unpack_from("<Q", raw, address + 16)[0]
    field = address + 24 + 8 * links + 4  # cn_type, sync, data type, bit offset: 4 bytes
    assert struct.unpack_from("<I", raw, field)[0] == cn.byte_offset
    b = bytearray(raw)
    struct.pack_into("<I", b, field, cn.byte_offset | 1 << 24)
    q.write_bytes(bytes(b))
    status, value = run_with_timeout(read_summary, str(q))
    assert status == "ok", value
    rep = value["report"]
    assert rep["partial"] and "outside its 84-byte record" in rep["broke_at"], rep
    assert rep["dropped_reasons"] == {"frames of a damaged channel group": 50}


def test_mf4_time_stamps_that_are_not_finite_are_dropped_and_said(tmp_path: Path) -> None:
    q = tmp_path / "x.mf4"
    raw, data = _plain_mf4(q)
    b = bytearray(raw)
    for k in (7, 8, 30):  # the master time channel: bytes 0-7 of each record
        struct.pack_into("<d", b, data + 84 * k, float("nan") if k < 30 else 1e300)
    q.write_bytes(bytes(b))
    frames, rep = read_all(q)
    assert sum(len(c) for c in frames) == 47
    assert rep.partial and rep.broke_at.startswith("group 0, record 7: 3 time stamp(s)")
    assert rep.dropped_reasons == {"frames without a valid time stamp": 3}


def test_mf4_asammdf_cannot_open_prints_no_traceback(tmp_path: Path) -> None:
    """asammdf's half-built MDF4 object, collected at exit, printed an AttributeError
    traceback from its __del__ after the one-line error."""
    import subprocess
    import sys

    q = tmp_path / "x.mf4"
    raw, _ = _plain_mf4(q)
    q.write_bytes(raw[: len(raw) * 3 // 4])
    dbc = Path(__file__).resolve().parents[1] / "data" / "scorpio.dbc"
    p = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "decode", str(q), "--dbc",
                        str(dbc), "--out", str(tmp_path / "d")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr
    assert "asammdf cannot open the file" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr, p.stderr
