"""Decoding throughput: the vectorised decoder vs cantools per frame vs asammdf.

Usage::

    .venv/bin/python benchmarks/bench_decode.py [--copies 50] [--reps 5] [--out FILE]

Data: the real log ``tests/data/real/gnss_imu.MF4`` (5,588 frames) with ``gnss.dbc``,
and a larger MF4 written in a temporary directory with python-can's ``MF4Writer``: the
real frames repeated ``--copies`` times, each copy shifted by the log's duration.

Measured on the same frames in the same run (medians of ``--reps`` repetitions):

- ``scorpio decode-only``: :class:`scorpio.pipeline.logs.decode.Decoder` on the frames
  already in memory (one CanChunk per 65,536 frames);
- ``scorpio read+decode``: :func:`scorpio.pipeline.logs.readers.open_log` + the decoder, from the
  file (what ``scorpio decode`` does, without writing Parquet);
- ``cantools loop``: ``db.decode_message(id, data, decode_choices=False)`` per frame on
  the payloads already in memory (frames of unknown IDs skipped, as we do);
- ``asammdf extract_bus_logging``: ``MDF(file).extract_bus_logging({"CAN": [(dbc, 0)]})``,
  asammdf's vectorised bus-logging decode, from the file.

Frames/s counts every frame of the log (described or not) for every method.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np

from scorpio.pipeline.logs.decode import Decoder, load_dbc
from scorpio.pipeline.logs.readers import CanChunk, read_all

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT / "tests" / "data" / "real"


def median_time(fn: Callable[[], object], reps: int) -> float:
    """Median wall time of ``reps`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def write_large(src: Path, dst: Path, copies: int) -> int:
    """The real frames ``copies`` times, each copy after the previous one."""
    msgs = list(can.LogReader(str(src)))
    span = msgs[-1].timestamp - msgs[0].timestamp + 0.01
    writer = can.MF4Writer(str(dst))
    n = 0
    for k in range(copies):
        for m in msgs:
            writer.on_message_received(can.Message(
                timestamp=m.timestamp + k * span, arbitration_id=m.arbitration_id,
                is_extended_id=m.is_extended_id, dlc=m.dlc, data=m.data, channel=m.channel))
            n += 1
    writer.stop()
    return n


def bench(path: Path, dbc: Path, reps: int, cantools_reps: int) -> dict[str, float]:
    db = load_dbc(dbc)
    chunks, _ = read_all(path)
    chunk = CanChunk.concat(chunks)
    n = len(chunk)
    blocks = [chunk.take(slice(a, a + 65536)) for a in range(0, n, 65536)]

    def ours_decode() -> None:
        dec = Decoder(db)
        for b in blocks:
            dec.decode_chunk(b)

    def ours_read_decode() -> None:
        from scorpio.pipeline.logs.readers import open_log

        dec = Decoder(db)
        for b in open_log(path):
            dec.decode_chunk(b)

    ids = chunk.arbitration_id.tolist()
    payloads = [bytes(chunk.data[i, : chunk.length[i]]) for i in range(n)]
    known = {m.frame_id for m in db.messages}

    def cantools_loop() -> None:
        decode = db.decode_message
        for fid, data in zip(ids, payloads, strict=True):
            if fid in known:
                decode(fid, data, decode_choices=False)

    def asammdf_extract() -> None:
        import logging

        from asammdf import MDF

        logging.getLogger("asammdf").setLevel(logging.ERROR)
        mdf = MDF(str(path))
        out = mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]})
        out.close()
        mdf.close()

    res = {"frames": float(n)}
    for name, fn, r in (("scorpio decode-only", ours_decode, reps),
                        ("scorpio read+decode", ours_read_decode, reps),
                        ("cantools loop", cantools_loop, cantools_reps),
                        ("asammdf extract_bus_logging", asammdf_extract, reps)):
        res[name] = n / median_time(fn, r)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copies", type=int, default=50)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="write a Markdown fragment")
    args = ap.parse_args()
    dbc = REAL / "gnss.dbc"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / f"gnss_imu_x{args.copies}.mf4"
        n_big = write_large(REAL / "gnss_imu.MF4", big, args.copies)
        for label, path, reps, creps in (
                ("real gnss_imu.MF4", REAL / "gnss_imu.MF4", args.reps, args.reps),
                (f"real frames x{args.copies} ({n_big} frames, MF4)", big, args.reps, 3)):
            res = bench(path, dbc, reps, creps)
            rows.append((label, res))
            print(label)
            for k, v in res.items():
                if k != "frames":
                    print(f"  {k:30s} {v:14,.0f} frames/s")
    lines = ["## Decoding throughput (`benchmarks/bench_decode.py`)", "",
             f"Command: `.venv/bin/python benchmarks/bench_decode.py --copies {args.copies} "
             f"--reps {args.reps}`; {platform.processor() or platform.machine()}, "
             f"Python {platform.python_version()}, numpy {np.__version__}. Medians of "
             f"{args.reps} repetitions (cantools on the large log: 3), frames/s over all "
             "frames of the log. The machine (2 cores) is shared with other jobs: repeated "
             "runs vary by about ±30 %; the ratios are what matters.", "",
             "| log | scorpio decode-only | scorpio read+decode | cantools loop | "
             "asammdf extract_bus_logging | decode-only / cantools | read+decode / asammdf |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label, r in rows:
        lines.append(
            f"| {label} | {r['scorpio decode-only']:,.0f} | {r['scorpio read+decode']:,.0f} "
            f"| {r['cantools loop']:,.0f} | {r['asammdf extract_bus_logging']:,.0f} | "
            f"{r['scorpio decode-only'] / r['cantools loop']:.0f}× | "
            f"{r['scorpio read+decode'] / r['asammdf extract_bus_logging']:.1f}× |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
