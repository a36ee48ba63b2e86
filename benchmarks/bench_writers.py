"""Benchmark the log writers: µs per 5 ms step for a 120 s run (24,000 rows).

Usage::

    .venv/bin/python benchmarks/bench_writers.py [--reps 7] [--seconds 120] [--out FILE]

Measures write_mcap, write_can (BLF, and the text formats once), write_parquet on a
synthetic timeseries with every column of docs/interfaces.md (and 10 ctl_* columns),
medians of ``--reps`` repetitions into fresh files; and, as the same-run reference,
fmpy's ``simulate_fmu`` on the plant FMU (``scorpio.fmu.build.fmu_path(2)``) for the
same duration and a 5 ms output interval. Prints a Markdown table (and writes it to
``--out`` if given).
"""

from __future__ import annotations

import argparse
import platform
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from scorpio.pipeline.logs.writers import write_can, write_mcap, write_parquet

# the synthetic run is a test helper (tests/synthetic.py), not part of the package
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from synthetic import synthetic_timeseries

EVENTS = [
    {"kind": "release", "t": 0.5},
    {"kind": "push", "t": 2.0, "peak": 150.0, "duration": 0.3, "height": 0.8},
]


def _median_us(fn: Callable[[Path], object], reps: int, steps: int) -> tuple[float, int]:
    times, size = [], 0
    for _ in range(reps):
        d = Path(tempfile.mkdtemp(prefix="bench_writers_"))
        try:
            t0 = time.perf_counter()
            out = fn(d)
            times.append(time.perf_counter() - t0)
            size = out.stat().st_size if isinstance(out, Path) else 0
        finally:
            shutil.rmtree(d)
    return statistics.median(times) / steps * 1e6, size


def _fmpy_us(seconds: float, reps: int, steps: int) -> tuple[float | None, str]:
    try:
        from fmpy import simulate_fmu

        from scorpio.fmu.build import fmu_path

        fmu = str(fmu_path(2))
    except Exception as exc:  # noqa: BLE001 - the FMU is built by another part of the project
        return None, f"unavailable ({type(exc).__name__}: {exc})"
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        simulate_fmu(fmu, stop_time=seconds, output_interval=0.005, step_size=0.005)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / steps * 1e6, fmu


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark and return the Markdown report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    steps = int(round(args.seconds / 0.005))
    ts = synthetic_timeseries(steps)
    meta = {"status": "complete", "seed": 0}

    def mcap(d: Path, compression: str = "zstd") -> Path:
        write_mcap(d / "log.mcap", ts, EVENTS, meta, compression=compression)
        return d / "log.mcap"

    def can_fmt(fmt: str) -> Callable[[Path], Path]:
        def run(d: Path) -> Path:
            write_can(d / f"can.{fmt}", ts)
            return d / f"can.{fmt}"

        return run

    def parquet(d: Path) -> Path:
        write_parquet(d / "timeseries.parquet", ts)
        return d / "timeseries.parquet"

    rows = []
    res = {}
    for name, fn, reps in [
        ("MCAP (zstd, default)", mcap, args.reps),
        ("MCAP (lz4)", lambda d: mcap(d, "lz4"), args.reps),
        ("MCAP (uncompressed)", lambda d: mcap(d, ""), args.reps),
        ("CAN BLF (default)", can_fmt("blf"), args.reps),
        ("CAN ASC", can_fmt("asc"), 1),
        ("CAN canutils .log", can_fmt("log"), 1),
        ("CAN CSV", can_fmt("csv"), 1),
        ("Parquet (zstd)", parquet, args.reps),
    ]:
        us, size = _median_us(fn, reps, steps)
        res[name] = us
        rows.append(f"| {name} | {us:.2f} | {size / 1e6:.1f} | {reps} |")
    fmpy_us, fmu = _fmpy_us(args.seconds, max(3, args.reps // 2), steps)
    total = res["MCAP (zstd, default)"] + res["CAN BLF (default)"] + res["Parquet (zstd)"]
    lines = [
        f"Writers on a {args.seconds:g} s run ({steps} rows of 5 ms), medians; "
        f"Python {platform.python_version()}, {platform.machine()}.",
        "",
        "| writer | µs per 5 ms step | file MB | reps |",
        "| --- | ---: | ---: | ---: |",
        *rows,
        f"| **all default logs (MCAP + BLF + Parquet)** | **{total:.2f}** | | |",
        "",
    ]
    if fmpy_us is not None:
        lines += [
            f"fmpy `simulate_fmu` on `{Path(fmu).name}` (FMI 2.0), same duration, 5 ms "
            f"output interval: **{fmpy_us:.2f} µs per step**.",
            f"Writers / simulate_fmu: MCAP + BLF = "
            f"{(res['MCAP (zstd, default)'] + res['CAN BLF (default)']) / fmpy_us:.2f}×, "
            f"all three logs = {total / fmpy_us:.2f}× (the issue's budget for the whole "
            f"loop with every log is 6×).",
        ]
    else:
        lines += [f"fmpy `simulate_fmu`: {fmu}; the ratio is pending."]
    report = "\n".join(lines) + "\n"
    print(report)
    if args.out:
        args.out.write_text(report)
    return report


if __name__ == "__main__":
    main()
