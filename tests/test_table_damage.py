"""Damage of CAN text logs and CSV tables through the real CLI (``scorpio reanalyze``,
``scorpio decode``, ``scorpio info``): a cut text log is partial through both commands,
a CSV's rows without a time and non-finite samples are counted, reported and dropped
(never NaN metrics), a UTF-8 BOM is accepted, and signal maps are bounded.

The CSV is the first 3 s of ``tests/data/phone_imu.csv`` (a real phone IMU export)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pandas as pd
import pytest

from scorpio.pipeline.cli.app import main
from scorpio.pipeline.logs.writers.can_writer import write_can
from scorpio.pipeline.sim.runner import simulate

ROOT = Path(__file__).parents[1]
DATA = Path(__file__).parent / "data"
PHONE = DATA / "phone_imu.csv"
PHONE_MAP = DATA / "phone_imu.toml"
DBC = ROOT / "data" / "scorpio.dbc"


def _cli(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """``scorpio ARGS`` in this process: (exit code, stdout, stderr)."""
    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def _errors(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("error: ")]


# ------------------------------------------------------------------- CAN text logs


@pytest.fixture(scope="module")
def run_ts(tmp_path_factory: pytest.TempPathFactory) -> pd.DataFrame:
    out = tmp_path_factory.mktemp("run") / "stand"
    simulate("stand", "anc", seed=3, overrides={"duration": 2.0}, out=out, compute=False,
             logs="none")
    return pd.read_parquet(out / "timeseries.parquet")


@pytest.mark.parametrize("fmt", ["log", "asc", "csv", "trc"])
def test_cut_can_text_log_partial_through_reanalyze_as_decode(
        tmp_path: Path, run_ts: pd.DataFrame, capsys: pytest.CaptureFixture,
        fmt: str) -> None:
    full = tmp_path / f"full.{fmt}"
    write_can(full, run_ts, fmt)
    data = full.read_bytes()
    k = data.rfind(b"\n", 0, len(data) // 2) + 12  # cut at 50 %, mid-line
    cut = tmp_path / f"can.{fmt}"
    cut.write_bytes(data[:k])
    code, _, err = _cli(capsys, "decode", cut, "--dbc", DBC, "--out", tmp_path / "dec")
    assert code == 3, err
    decoded = _errors(err)
    code, _, err = _cli(capsys, "reanalyze", cut, "--out", tmp_path / "re")
    assert code == 3, err
    lines = _errors(err)
    assert len(lines) == 1 and "damaged log" in lines[0] and "unterminated line" in lines[0]
    # the same damage as decode reports, and the salvaged half analysed
    assert lines[0].split(" up to ")[1].split(";")[0] == \
        decoded[0].split(" up to ")[1].split(";")[0]
    m = json.loads((tmp_path / "re" / "metrics.json").read_text())
    assert m["partial"] is True and m["choices"]["kind"] == "can"
    assert m["read"]["frames_read"] > 1000
    assert m["theta_off_vs_ctl_theta_hat"]["n"] >= 90  # 1 s of 10 ms estimates


def test_intact_can_csv_reanalysed_as_can(tmp_path: Path, run_ts: pd.DataFrame,
                                          capsys: pytest.CaptureFixture) -> None:
    # a python-can CSV was taken for a table ("needs --signal-map", exit 2)
    log = tmp_path / "can.csv"
    write_can(log, run_ts, "csv")
    code, out, err = _cli(capsys, "reanalyze", log, "--out", tmp_path / "re")
    assert code == 0, err
    assert "can.csv: can ->" in out


# ------------------------------------------------------------------------ CSV tables


def _phone(tmp_path: Path, name: str, edit: dict[tuple[int, int], str] | None = None,
           rows: int = 600, tail: str = "", bom: bool = False) -> Path:
    """The first ``rows`` rows of the phone export with cells replaced: ``edit`` maps
    (row index from 0, column index) to the new cell text."""
    lines = PHONE.read_text().splitlines()
    body = [line.split(",") for line in lines[1:rows + 1]]
    for (i, j), text in (edit or {}).items():
        body[i][j] = text
    p = tmp_path / name
    text = "\n".join([lines[0], *(",".join(r) for r in body)]) + "\n" + tail
    p.write_text(text, encoding="utf-8-sig" if bom else "utf-8")
    return p


def _nonfinite(obj: object, path: str = "") -> list[str]:
    """The paths of the NaN / inf floats in a nested dict / list."""
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in _nonfinite(v, f"{path}.{k}")]
    if isinstance(obj, (list, tuple)):
        return [p for i, v in enumerate(obj) for p in _nonfinite(v, f"{path}[{i}]")]
    if isinstance(obj, float) and not math.isfinite(obj):
        return [path]
    return []


def test_csv_rows_without_time_and_nonfinite_samples(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    # columns: 0 Time (s), 1 Gyroscope X (gyro_y), 2 Gyroscope Y (not mapped),
    # 3 Gyroscope Z (gyro_z), 4 Accelerometer X (acc_y), 5 .. Y (acc_x), 6 .. Z (acc_z)
    edit = {(100, 0): "", (150, 0): "nan", (160, 0): "abc",
            (200, 1): "nan", (210, 1): "inf", (211, 1): "-inf", (220, 5): "",
            (230, 6): "-inf", (240, 2): "nan"}
    csv = _phone(tmp_path, "damaged.csv", edit, tail="\n")  # a blank last line is no damage
    code, _, err = _cli(capsys, "reanalyze", csv, "--signal-map", PHONE_MAP,
                        "--out", tmp_path / "re")
    assert code == 3, err
    lines = _errors(err)
    assert len(lines) == 1 and "row 101: no time in column 'Time (s)'" in lines[0]
    m = json.loads((tmp_path / "re" / "metrics.json").read_text())
    rd = m["read"]
    assert m["partial"] is True and rd["frames_read"] == 597
    assert rd["dropped_reasons"] == {
        "rows without a time in column 'Time (s)'": 3,
        "column 'Gyroscope X (deg/s)': non-finite samples dropped (first at row 201)": 3,
        "column 'Accelerometer Y (g)': non-finite samples dropped (first at row 221)": 1,
        "column 'Accelerometer Z (g)': non-finite samples dropped (first at row 231)": 1}
    # the samples are dropped before the estimators: no NaN metric (metrics.json writes
    # NaN as null, so the result is checked before it is written) ...
    from scorpio.pipeline.reanalysis import reanalyze

    res = reanalyze(csv, signal_map=PHONE_MAP)
    assert _nonfinite(res.metrics) == []
    assert res.frame[["acc_x", "acc_z", "gyro_y", "theta_off"]].notna().all().all()
    # ... and what metrics.json says is a number
    assert math.isfinite(m["batch_offset"]["median"]) and m["batch_offset"]["samples"] > 0
    assert m["theta_fast_vs_theta_off"]["n"] == len(res.frame)


def test_csv_intact_with_blank_last_line_complete(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    csv = _phone(tmp_path, "intact.csv", tail="\n")
    code, _, err = _cli(capsys, "reanalyze", csv, "--signal-map", PHONE_MAP,
                        "--out", tmp_path / "re")
    assert code == 0, err
    m = json.loads((tmp_path / "re" / "metrics.json").read_text())
    assert m["partial"] is False and m["read"]["frames_read"] == 600
    assert m["read"]["dropped_reasons"] == {}


def test_csv_utf8_bom_accepted(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    csv = _phone(tmp_path, "bom.csv", bom=True)
    assert csv.read_bytes()[:3] == b"\xef\xbb\xbf"
    code, out, err = _cli(capsys, "info", csv)
    assert code == 0, err
    assert "Time (s)" in out or "600" in out
    code, _, err = _cli(capsys, "reanalyze", csv, "--signal-map", PHONE_MAP,
                        "--out", tmp_path / "re")
    assert code == 0, err
    m = json.loads((tmp_path / "re" / "metrics.json").read_text())
    assert m["read"]["frames_read"] == 600 and m["partial"] is False


# ---------------------------------------------------------------------- signal maps

_HEAD = '[map]\nname = "m"\nsource = "csv"\ntime_column = "Time (s)"\n'
_CHANNELS = ('[channels.acc_x]\ncolumn = "Accelerometer Y"\n'
             '[channels.acc_z]\ncolumn = "Accelerometer Z"\n'
             '[channels.gyro_y]\ncolumn = "Gyroscope X"\n')


@pytest.mark.parametrize(("case", "text", "says"), [
    ("empty_sep", _HEAD + 'separator = ""\n' + _CHANNELS, "key 'map.separator'"),
    ("long_sep", _HEAD + 'separator = ";;"\n' + _CHANNELS, "key 'map.separator'"),
    ("quote_sep", _HEAD + "separator = '\"'\n" + _CHANNELS, "key 'map.separator'"),
    ("huge_row", _HEAD + f"header_row = {2**63 - 1}\n" + _CHANNELS, "key 'map.header_row'"),
    ("deep", _HEAD + _CHANNELS + "[channels." + ".".join(f"a{i}" for i in range(2000))
     + "]\nk = 1\n", "key 'channels.a0.a1...'"),
    ("many", _HEAD + _CHANNELS + "".join(f'[channels.ctl_{i}]\ncolumn = "c"\n'
                                         for i in range(1001)), "key 'channels'"),
])
def test_bad_signal_map_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture,
                                        case: str, text: str, says: str) -> None:
    smap = tmp_path / f"{case}.toml"
    smap.write_text(text)
    csv = _phone(tmp_path, "imu.csv", rows=50)
    code, _, err = _cli(capsys, "reanalyze", csv, "--signal-map", smap,
                        "--out", tmp_path / "re")
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {smap}: ") and says in lines[0]
    assert not (tmp_path / "re").exists()


def test_header_row_past_the_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    smap = tmp_path / "m.toml"
    smap.write_text(_HEAD + "header_row = 9000\n" + _CHANNELS)
    csv = _phone(tmp_path, "imu.csv", rows=50)
    code, _, err = _cli(capsys, "reanalyze", csv, "--signal-map", smap,
                        "--out", tmp_path / "re")
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "header_row 9000: the file has only 51 lines" in lines[0]


def test_huge_map_fails_fast_in_little_memory(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    # 100,000 channels, 3 MB: grew to 24 GB before; now refused by its size before it is
    # parsed (measured in this process: the memory Python allocates meanwhile)
    import tracemalloc

    smap = tmp_path / "huge.toml"
    smap.write_text(_HEAD + "".join(f'[channels.ctl_c{i:06d}]\ncolumn = "Gyroscope X"\n'
                                    for i in range(100_000)))
    assert smap.stat().st_size > 3_000_000
    csv = _phone(tmp_path, "imu.csv", rows=50)
    tracemalloc.start()
    t0 = time.monotonic()
    try:
        code, _, err = _cli(capsys, "reanalyze", csv, "--signal-map", smap,
                            "--out", tmp_path / "re")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"{smap}: " in lines[0] and "larger than 256 KiB" in lines[0]
    assert time.monotonic() - t0 < 10 and peak < 20 * 2**20
