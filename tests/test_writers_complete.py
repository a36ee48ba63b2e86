"""Every writer writes everything it reports, and the same run gives the same bytes.

Part 1 writes one frame stream (a synthetic run of 2 s: 2,540 frames, more than the 501
python-can's SqliteWriter used to keep) through every ``--can-format`` and reads each
file back with python-can's own reader (``can.LogReader``) and with the project's
readers: every format holds the frames the writer counted, the same as the BLF, with the
same ids and payloads and times within the format's resolution.

Part 2 runs short simulations twice with every ``--can-format`` and every ``--logs``
option and compares every file of the two run directories byte for byte; ``run.json``
too, except for ``sim_wall_time_s`` (the simulation's wall-clock duration, a measurement
of the machine: ``docs/logs.md``), which is the one field excluded.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest
from synthetic import synthetic_timeseries

from scorpio.pipeline.logs.catalog import CAN_READ_FORMATS, CAN_WRITE_FORMATS
from scorpio.pipeline.logs.readers import read_all
from scorpio.pipeline.logs.writers import DEFAULT_START_EPOCH
from scorpio.pipeline.logs.writers.can_writer import encode_frames, write_can
from scorpio.pipeline.sim.runner import simulate

N_ROWS = 400  # 2 s of 5 ms rows -> 2,540 frames

#: Time resolution of each format as python-can writes it, s (plus float64 rounding of
#: a Unix time, ~2.4e-7 s at 1.7e9 s). ASC stores times from its start.
RESOLUTION = {"blf": 1e-9, "asc": 1e-6, "log": 1e-6, "csv": 1e-6, "trc": 1e-6,
              "mf4": 1e-9, "db": 1e-9, "txt": 1e-6}
RELATIVE = {"asc"}

#: One line of python-can's Printer (``.txt``), which neither python-can nor the
#: project reads back: ``Timestamp: 1767225600.000000  ID: 0100  S Rx  DL:  8  00 ..``
_TXT_LINE = re.compile(r"Timestamp:\s*([0-9.]+)\s+ID:\s*([0-9a-fA-F]+).*?DL:\s*(\d+)\s+"
                       r"((?:[0-9a-fA-F]{2} ?)*)")


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, tuple]:
    ts = synthetic_timeseries(N_ROWS, seed=11)
    out = tmp_path_factory.mktemp("can")
    counts = {fmt: write_can(out / f"can.{fmt}", ts, fmt) for fmt in CAN_WRITE_FORMATS}
    return out, counts, encode_frames(ts)


def _python_can(path: Path, fmt: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times s, ids, (n, 8) payloads) of a CAN log read with python-can's reader."""
    if fmt == "txt":
        rows = [_TXT_LINE.search(line) for line in path.read_text().splitlines()]
        rows = [m for m in rows if m]
        return (np.array([float(m[1]) for m in rows]),
                np.array([int(m[2], 16) for m in rows]),
                np.array([bytes.fromhex(m[4]) for m in rows if int(m[3]) == 8],
                         dtype=object))
    times, ids, data = [], [], []
    with can.LogReader(path) as reader:
        for msg in reader:
            times.append(msg.timestamp)
            ids.append(msg.arbitration_id)
            data.append(bytes(msg.data))
    return np.array(times), np.array(ids), np.array(data, dtype=object)


@pytest.mark.parametrize("fmt", CAN_WRITE_FORMATS)
def test_every_format_holds_every_frame(written: tuple, fmt: str) -> None:
    out, counts, (times, ids, data) = written
    assert len(times) > 2000
    assert counts[fmt] == len(times) == counts["blf"]
    got_t, got_id, got_data = _python_can(out / f"can.{fmt}", fmt)
    assert len(got_t) == counts[fmt], f"{fmt}: python-can reads {len(got_t)} frames"
    assert got_id.tolist() == ids.tolist()
    assert list(got_data) == [bytes(row) for row in data]
    want_t = times - times[0] if fmt in RELATIVE else times
    got = got_t - got_t[0] if fmt in RELATIVE else got_t
    assert np.abs(got - want_t).max() <= RESOLUTION[fmt] + 5e-7
    # the same frames as the BLF, read with python-can
    blf_t, blf_id, _ = _python_can(out / "can.blf", "blf")
    assert got_id.tolist() == blf_id.tolist()


@pytest.mark.parametrize("fmt", [f for f in CAN_WRITE_FORMATS if f in CAN_READ_FORMATS])
def test_project_readers_read_every_frame(written: tuple, fmt: str) -> None:
    out, counts, (times, ids, data) = written
    chunks, report = read_all(out / f"can.{fmt}", strict=True)
    got_id = np.concatenate([c.arbitration_id for c in chunks])
    got_data = np.concatenate([c.data[:, :8] for c in chunks])
    got_t = np.concatenate([c.timestamps_ns for c in chunks]) / 1e9
    assert len(got_id) == counts[fmt] == len(times)
    assert got_id.tolist() == ids.tolist()
    np.testing.assert_array_equal(got_data, data)
    if fmt not in RELATIVE:
        assert np.abs(got_t - times).max() <= RESOLUTION[fmt] + 5e-7


def test_sqlite_log_keeps_frames_past_one_writer_batch(tmp_path: Path) -> None:
    # python-can's SqliteWriter kept its first batch (501 frames) when stop() came
    # while frames were queued; a 12 s run makes 15,240 frames
    ts = synthetic_timeseries(2400, seed=3)
    n = write_can(tmp_path / "can.db", ts, "db")
    with can.SqliteReader(str(tmp_path / "can.db")) as reader:
        assert len(reader) == n == 15240
        assert sum(1 for _ in reader) == n


def test_mf4_header_is_the_run_start(tmp_path: Path) -> None:
    import asammdf

    ts = synthetic_timeseries(40, seed=1)
    write_can(tmp_path / "can.mf4", ts, "mf4", start_epoch=DEFAULT_START_EPOCH + 3600)
    mdf = asammdf.MDF(tmp_path / "can.mf4")
    try:
        assert mdf.header.start_time.timestamp() == DEFAULT_START_EPOCH + 3600
        assert [fh.time_stamp.timestamp() for fh in mdf.file_history] == [
            DEFAULT_START_EPOCH + 3600]
    finally:
        mdf.close()
    with can.LogReader(tmp_path / "can.mf4") as reader:
        assert next(iter(reader)).timestamp == pytest.approx(DEFAULT_START_EPOCH + 3600,
                                                            abs=1e-6)


# ------------------------------------------------------------------ identical runs

SHORT = {"description": "short push", "duration": 0.6,
         "push": [{"t": 0.2, "peak": 80.0, "duration": 0.1}]}

CASES = [("all", fmt) for fmt in CAN_WRITE_FORMATS] + [("mcap", "blf"), ("none", "blf")]


def _files(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(run.iterdir()) if p.is_file()}


@pytest.mark.parametrize(("logs", "fmt"), CASES)
def test_identical_runs_give_identical_files(tmp_path: Path, logs: str, fmt: str) -> None:
    for d in ("a", "b"):
        simulate(SHORT, "pid", seed=4, out=tmp_path / d, logs=logs, can_format=fmt)
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    want = {"run.json", "metrics.json", "timeseries.parquet", ".scorpio-output"}
    want |= {"log.mcap"} if logs != "none" else set()
    want |= {f"can.{fmt}"} if logs == "all" else set()
    assert set(a) == set(b) == want
    for name in sorted(a):
        if name == "run.json":
            continue
        assert a[name] == b[name], f"{name} differs between two identical runs"
    ma, mb = (json.loads(x["run.json"]) for x in (a, b))
    # the one wall-clock field: how long the simulation took on this machine
    assert isinstance(ma.pop("sim_wall_time_s"), float)
    mb.pop("sim_wall_time_s")
    assert ma == mb
    assert sorted(ma["logs"]) == sorted(want - {"run.json", "metrics.json",
                                                "timeseries.parquet", ".scorpio-output"})
    # each log holds what run.json counts, read with its own library
    run = tmp_path / "a"
    for name, count in ma["logs"].items():
        if name == "log.mcap":
            from mcap.reader import make_reader

            with open(run / name, "rb") as f:
                got = sum(1 for _ in make_reader(f).iter_messages())
        else:
            got = len(_python_can(run / name, name.rsplit(".", 1)[1])[0])
        assert got == count > 0, name
    assert len(pd.read_parquet(run / "timeseries.parquet")) == ma["steps"] > 0
