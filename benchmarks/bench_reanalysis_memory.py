"""A 1-hour log of the project's own CAN traffic reanalysed end to end: wall time and
peak memory.

Usage::

    .venv/bin/python benchmarks/bench_reanalysis_memory.py [--duration 3600] [--reps 3]
        [--dir DIR] [--out FILE]

The log: a ``stand`` run of ``--duration`` s simulated with ``logs="none"`` and
``compute=False`` (``run.json`` + ``timeseries.parquet``, 720,000 rows for an hour),
then its CAN bus written with :func:`scorpio.pipeline.logs.writers.can_writer.write_can` as
``can.blf`` beside ``run.json`` (1,270 frames/s: 4.57 M frames per hour). Each
repetition runs ``scorpio reanalyze DIR/can.blf --out ...`` in a fresh subprocess
(read + decode + align, the online Kalman, the whole ANC replayed, the CoG
identification, the vectorised Kalman, Parquet + figures + report) and reads that
child's peak resident set (``os.wait4`` -> ``ru_maxrss``, KiB on Linux); the log is
made in a separate child so that this process stays small (a child inherits its
parent's high-water mark). Wall time and peak memory: medians (and max) over
``--reps``. Goals: peak < 1.5 GB (issue 5); wall ≤ 12 s and peak ≤ 500 MiB (issue 16).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def make_log(directory: Path, duration: float) -> Path:
    """Simulate ``stand`` for ``duration`` s and write its CAN log as ``can.blf``."""
    import pandas as pd

    from scorpio.fmu.variables import default_parameters
    from scorpio.pipeline.logs.writers.can_writer import write_can
    from scorpio.pipeline.sim.runner import simulate

    run = directory / "run"
    log = run / "can.blf"
    if log.is_file():
        return log
    simulate("stand", "anc", seed=7, overrides={"duration": duration}, out=run,
             logs="none", compute=False)
    ts = pd.read_parquet(run / "timeseries.parquet")
    meta = json.loads((run / "run.json").read_text())
    plant = {**default_parameters(), **meta.get("scenario", {}).get("plant", {})}
    write_can(log, ts, "blf", params=plant, start_epoch=meta["start_epoch"])
    return log


def run_once(log: Path, out: Path) -> tuple[float, float, int]:
    """One reanalysis in a subprocess: (wall s, peak RSS MiB, exit code)."""
    cmd = [sys.executable, "-m", "scorpio.pipeline", "reanalyze", str(log), "--out",
           str(out), "--no-progress"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_maxrss / 1024.0, code


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--dir", type=Path, default=None, help="keep the log here (reused)")
    ap.add_argument("--out", type=Path, default=None, help="append a Markdown line here")
    ap.add_argument("--make-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.make_only:
        make_log(args.dir, args.duration)
        return
    with tempfile.TemporaryDirectory() as tmp:
        base = args.dir or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        # the log is made in a child of its own: a child started by this process
        # inherits its peak RSS (vfork + exec keeps the parent's high-water mark in
        # ru_maxrss), so a log simulated here made every repetition report ~1.4 GB
        subprocess.run([sys.executable, __file__, "--make-only", "--duration",
                        str(args.duration), "--dir", str(base)], check=True)
        log = base / "run" / "can.blf"
        t_make = time.perf_counter() - t0
        size = log.stat().st_size
        walls, peaks = [], []
        for i in range(args.reps):
            wall, peak, code = run_once(log, base / f"reanalysis_{i}")
            if code != 0:
                raise SystemExit(f"reanalyze exited {code}")
            walls.append(wall)
            peaks.append(peak)
            print(f"rep {i}: wall {wall:.1f} s, peak RSS {peak:.0f} MiB", flush=True)
        m = json.loads((base / "reanalysis_0" / "metrics.json").read_text())
        ticks = m["align"]["samples"]
        frames = m["read"]["frames_read"]
        line = (f"| {args.duration:g} s stand, can.blf {size / 2**20:.0f} MiB, {frames:,} "
                f"frames, {ticks:,} ticks | wall {statistics.median(walls):.1f} s "
                f"(median of {args.reps}) | peak RSS {statistics.median(peaks):.0f} MiB "
                f"(max {max(peaks):.0f}) | log made in {t_make:.0f} s |")
        print(line)
        print("offline theta vs CtrlThetaHat:", m["theta_off_vs_ctl_theta_hat"])
        if args.out:
            with args.out.open("a") as fh:
                fh.write(line + "\n")


if __name__ == "__main__":
    main()
