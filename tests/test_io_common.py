"""Shared helpers of the log-reader tests (frames, writers, a hang-proof runner).

It holds no tests itself except a check of the helpers.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
import traceback
from pathlib import Path
from typing import Any

import can
import numpy as np

from scorpio.pipeline.logs.readers import CanChunk, read_all

#: suffix -> python-can writer class (every format python-can writes)
CAN_WRITERS = {
    ".blf": can.BLFWriter,
    ".asc": can.ASCWriter,
    ".log": can.CanutilsLogWriter,
    ".csv": can.CSVWriter,
    ".trc": can.TRCWriter,
    ".mf4": can.MF4Writer,
    ".db": can.SqliteWriter,
}
#: timestamp tolerance of a round trip, ns: the resolution python-can's writer keeps
#: (µs text formats; BLF truncates float offsets to ns; MF4 start time in µs; CSV float)
TS_TOLERANCE_NS = {".blf": 1000, ".asc": 1000, ".log": 1000, ".csv": 1000, ".trc": 1000,
                   ".mf4": 1000, ".db": 1000}
T0 = 1_700_000_000.0  # whole second: BLF keeps its start time in ms


def make_messages(n: int, seed: int = 0, fd: bool = False) -> list[can.Message]:
    """Random classic (or CAN FD) data frames, standard and extended IDs, 1.234 ms apart."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        ext = bool(rng.integers(0, 2))
        aid = int(rng.integers(0, 1 << 29)) if ext else int(rng.integers(0, 1 << 11))
        if fd and i % 3 == 0:
            size = int(rng.choice([12, 16, 20, 24, 32, 48, 64]))
            out.append(can.Message(timestamp=round(T0 + i * 0.001234, 6), arbitration_id=aid,
                                   is_extended_id=ext, is_fd=True, dlc=size,
                                   data=bytes(rng.integers(0, 256, size, dtype=np.uint8)),
                                   channel=0))
            continue
        dlc = int(rng.integers(0, 9))
        out.append(can.Message(timestamp=round(T0 + i * 0.001234, 6), arbitration_id=aid,
                               is_extended_id=ext, dlc=dlc,
                               data=bytes(rng.integers(0, 256, dlc, dtype=np.uint8)),
                               channel=0))
    return out


def write_can(path: Path, msgs: list[can.Message]) -> Path:
    """Write frames with python-can's writer for the path's suffix."""
    writer = CAN_WRITERS[path.suffix.lower()](str(path))
    for m in msgs:
        writer.on_message_received(m)
    if isinstance(writer, can.SqliteWriter):
        # python-can's SQLite writer commits from a thread and drops what it has not
        # committed when stopped: wait until it has written everything
        deadline = time.monotonic() + 30
        while writer.num_frames < len(msgs) and time.monotonic() < deadline:
            time.sleep(0.02)
    writer.stop()
    return path


def frames_of(path: Path, chunk_frames: int = 65536) -> tuple[CanChunk, Any]:
    """All frames of a CAN log as one chunk, and the report."""
    chunks, report = read_all(path, chunk_frames=chunk_frames)
    return CanChunk.concat(chunks), report


def _child(q: Any, fn: Any, args: tuple) -> None:
    try:
        q.put(("ok", fn(*args)))
    except BaseException as exc:  # noqa: BLE001  report everything to the parent
        q.put(("error", (type(exc).__name__, str(exc), traceback.format_exc())))


_CTX: Any = None


def _context() -> Any:
    # forkserver: children are forked from a clean single-threaded server process (a
    # plain fork of the test process could inherit locks held by other tests' threads)
    global _CTX
    if _CTX is None:
        _CTX = mp.get_context("forkserver")
        _CTX.set_forkserver_preload(["scorpio.pipeline.logs.readers.formats", "test_io_common"])
    return _CTX


def run_with_timeout(fn: Any, *args: Any, timeout: float = 20.0) -> tuple[str, Any]:
    """Run ``fn(*args)`` in a child process; ("ok", result), ("error", ...) or ("hang",)."""
    ctx = _context()
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q, fn, args))
    p.start()
    try:
        status, value = q.get(timeout=timeout)
    except queue.Empty:  # the child did not answer in time
        p.kill()
        p.join()
        return "hang", None
    p.join(timeout=5)
    return status, value


def read_summary(path: str) -> dict:
    """Read a log fully; return counts (picklable) for the damage tests."""
    chunks, report = read_all(path)
    n = sum(len(c) for c in chunks)
    return {"frames": n, "report": report.to_dict()}


def test_helpers_write_and_read(tmp_path: Path) -> None:
    msgs = make_messages(20)
    c, report = frames_of(write_can(tmp_path / "a.log", msgs))
    assert len(c) == 20 and not report.partial
    assert run_with_timeout(sum, [1, 2]) == ("ok", 3)
