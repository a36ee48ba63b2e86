"""Text CAN log reading speed: the columnar path vs the per-line path vs python-can.

Usage::

    .venv/bin/python benchmarks/bench_text_logs.py [--duration 600] [--reps 3]
        [--ref-reps 1] [--dir DIR]

The logs: a ``stand`` run of ``--duration`` s (simulated with ``logs="none"``), its CAN
bus written by the project's writer (:func:`~scorpio.pipeline.logs.writers.can_writer.
write_can`, 1,270 frames/s: 762,000 frames for 10 minutes) as Vector ASC (``can.asc``)
candump -L (``can.log``), python-can's CAN CSV (``can.csv``) and PEAK TRC 2.1
(``can.trc``); ``--dir`` keeps them for the next run (``--formats`` picks some).

Measured in the same process on the same files (medians of ``--reps``; the per-line path
and python-can ``--ref-reps`` times, they are the slow ones):

- ``columnar``: :func:`~scorpio.pipeline.logs.readers.open_log` over every chunk (runs of
  canonical frame lines parsed in columns, ``can_text.COLUMNAR``);
- ``per-line``: the same reader with the columnar path off (every line through
  python-can, the reader before issue 16), whose chunks must be identical (checked,
  field by field);
- ``python-can``: iterating ``can.ASCReader`` / ``can.CanutilsLogReader`` /
  ``can.CSVReader`` / ``can.TRCReader`` (one ``can.Message`` per frame, nothing else).

Frames/s counts every frame of the log.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

import can
import numpy as np
from timing import timed

from scorpio.pipeline.logs.readers import can_text, open_log

FIELDS = ("timestamps_ns", "arbitration_id", "is_extended", "dlc", "length", "data",
          "channel", "is_remote")
FORMATS = {"asc": can.ASCReader, "log": can.CanutilsLogReader, "csv": can.CSVReader,
           "trc": can.TRCReader}


def make_logs(directory: Path, duration: float, formats: list[str]) -> dict[str, Path]:
    """Simulate ``stand`` for ``duration`` s; write its CAN bus in ``formats``."""
    import pandas as pd

    from scorpio.fmu.variables import default_parameters
    from scorpio.pipeline.logs.writers.can_writer import write_can
    from scorpio.pipeline.sim.runner import simulate

    run = directory / "run"
    logs = {fmt: run / f"can.{fmt}" for fmt in formats}
    if all(p.is_file() for p in logs.values()):
        return logs
    if not (run / "run.json").is_file():
        simulate("stand", "anc", seed=7, overrides={"duration": duration}, out=run,
                 logs="none", compute=False)
    ts = pd.read_parquet(run / "timeseries.parquet")
    meta = json.loads((run / "run.json").read_text())
    plant = {**default_parameters(), **meta.get("scenario", {}).get("plant", {})}
    for fmt, path in logs.items():
        if not path.is_file():
            write_can(path, ts, fmt, params=plant, start_epoch=meta["start_epoch"])
    return logs




def read_digest(log: Path, columnar: bool) -> tuple[int, list]:
    """Read every chunk; the frame count and per-chunk digests of every field."""
    saved = can_text.COLUMNAR
    can_text.COLUMNAR = columnar
    try:
        n, digest = 0, []
        with open_log(log) as reader:
            for c in reader:
                n += len(c)
                digest.append(tuple(hash(getattr(c, f).tobytes()) for f in FIELDS))
        return n, digest
    finally:
        can_text.COLUMNAR = saved


def python_can(log: Path, cls: type) -> int:
    n = 0
    for msg in cls(str(log)):
        n += not msg.is_error_frame
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--ref-reps", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=None, help="keep the logs here (reused)")
    ap.add_argument("--formats", default=",".join(FORMATS),
                    help=f"comma-separated, of {', '.join(FORMATS)}")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.dir or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        formats = [f.strip() for f in args.formats.split(",") if f.strip()]
        if unknown := sorted(set(formats) - set(FORMATS)):
            raise SystemExit(f"--formats: unknown {', '.join(unknown)}; choose of "
                             f"{', '.join(FORMATS)}")
        logs = make_logs(base, args.duration, formats)
        rows = []
        for fmt, log in logs.items():
            t_col, (frames, fast) = timed(lambda log=log: read_digest(log, True), args.reps)
            t_line, (frames_line, slow) = timed(lambda log=log: read_digest(log, False),
                                                args.ref_reps)
            if frames_line != frames or slow != fast:
                raise SystemExit(f"{log}: the columnar and per-line paths disagree")
            t_pc, n_pc = timed(lambda log=log, fmt=fmt: python_can(log, FORMATS[fmt]),
                               args.ref_reps)
            if n_pc != frames:
                raise SystemExit(f"{log}: {frames} frames read, python-can {n_pc}")
            rows.append((fmt, log, frames, t_col, t_line, t_pc))
        print(f"{args.duration:g} s stand; {platform.machine()}, Python "
              f"{platform.python_version()}, numpy {np.__version__}, python-can "
              f"{can.__version__}; medians of {args.reps} (per-line and python-can: "
              f"{args.ref_reps}); load average {os.getloadavg()[0]:.1f} on "
              f"{os.cpu_count()} CPUs")
        print("| log | MiB | frames | columnar s (frames/s) | per-line s | python-can s | "
              "columnar vs per-line | columnar vs python-can |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for _fmt, log, frames, t_col, t_line, t_pc in rows:
            print(f"| {log.name} | {log.stat().st_size / 2**20:.0f} | {frames:,} | "
                  f"{t_col:.2f} ({frames / t_col / 1e6:.2f} M) | {t_line:.2f} | {t_pc:.2f} | "
                  f"{t_line / t_col:.1f} x | {t_pc / t_col:.1f} x |")
        print("columnar and per-line chunks identical: yes")


if __name__ == "__main__":
    main()
