"""BLF reading speed: the columnar reader vs its per-object parser vs python-can's
``BLFReader``, and read + decode + align, on the 1-hour log of ``docs/performance.md``.

Usage::

    .venv/bin/python benchmarks/bench_blf.py [--duration 3600] [--reps 3] [--ref-reps 1]
        [--dir DIR]

The log: a ``stand`` run of ``--duration`` s and its CAN bus written as ``can.blf`` by
the project's writer (``bench_reanalysis_memory.make_log``: 1,270 frames/s, 4.57 M frames
and 54 MiB for an hour); ``--dir`` keeps it for the next run.

Measured in the same process on the same file (medians of ``--reps``; python-can's
reader and the per-object parser ``--ref-reps`` times, they are the slow ones):

- ``read``: :func:`~scorpio.pipeline.logs.readers.open_log` over every chunk (columnar
  runs of classic CAN records);
- ``read, per-object``: the same reader with the columnar runs switched off (the parser
  before issue 16), whose chunks must be identical (checked, field by field);
- ``python-can BLFReader``: iterating ``can.BLFReader`` (one ``can.Message`` per frame);
- ``read + decode + align``: the reanalysis's first stage on the file,
  ``build_grid(resolve_source(log))`` (``load_channels`` with ``scorpio.toml`` and the
  project's DBC, then ``align`` onto the 5 ms grid).

Frames/s counts every frame of the log. Targets (issue 16): read + decode + align
≥ 1.5 M frames/s and ≥ 5 × python-can's ``BLFReader``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
from pathlib import Path

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_reanalysis_memory import make_log
from timing import timed

from scorpio.pipeline.logs.readers import blf as blf_mod
from scorpio.pipeline.logs.readers import open_log
from scorpio.pipeline.reanalysis.source import build_grid, resolve_source


def read_digest(log: Path) -> tuple[int, list]:
    """Read every chunk; the frame count and per-chunk digests of every field."""
    n, digest = 0, []
    with open_log(log) as reader:
        for c in reader:
            n += len(c)
            digest.append(tuple(hash(getattr(c, f).tobytes()) for f in (
                "timestamps_ns", "arbitration_id", "is_extended", "dlc", "length", "data",
                "channel", "is_remote")))
    return n, digest


def read_per_object(log: Path) -> tuple[int, list]:
    saved = blf_mod._CAN_RECORDS
    blf_mod._CAN_RECORDS = {}
    try:
        return read_digest(log)
    finally:
        blf_mod._CAN_RECORDS = saved


def python_can(log: Path) -> int:
    n = 0
    with can.BLFReader(str(log)) as reader:
        for _ in reader:
            n += 1
    return n


def read_decode_align(log: Path) -> int:
    grid = build_grid(resolve_source(log))
    return int(grid.read["frames_read"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--ref-reps", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=None, help="keep the log here (reused)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.dir or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        log = make_log(base, args.duration)
        size = log.stat().st_size
        t_read, (frames, fast) = timed(lambda: read_digest(log), args.reps)
        t_obj, (frames_obj, slow) = timed(lambda: read_per_object(log), args.ref_reps)
        if frames_obj != frames or slow != fast:
            raise SystemExit("the columnar and per-object readers disagree")
        t_rda, n_rda = timed(lambda: read_decode_align(log), args.reps)
        t_pc, n_pc = timed(lambda: python_can(log), args.ref_reps)
        if n_pc != frames or n_rda != frames:
            raise SystemExit(f"frame counts differ: ours {frames}, python-can {n_pc}, "
                             f"read+decode+align {n_rda}")
        print(f"log: {log} ({size / 2**20:.1f} MiB, {frames:,} frames, "
              f"{args.duration:g} s); {platform.machine()}, Python "
              f"{platform.python_version()}, numpy {np.__version__}, python-can "
              f"{can.__version__}; medians of {args.reps} (python-can and per-object: "
              f"{args.ref_reps}); load average {os.getloadavg()[0]:.1f} on "
              f"{os.cpu_count()} CPUs")
        print("| stage | s | frames/s | vs python-can BLFReader |")
        print("| --- | ---: | ---: | ---: |")
        for name, t in (("read (columnar)", t_read), ("read, per-object parser", t_obj),
                        ("python-can BLFReader", t_pc), ("read + decode + align", t_rda)):
            print(f"| {name} | {t:.2f} | {frames / t / 1e6:.2f} M | {t_pc / t:.1f} x |")
        print(f"columnar vs per-object: {t_obj / t_read:.1f} x, identical chunks: yes")


if __name__ == "__main__":
    main()
