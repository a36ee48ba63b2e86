"""Damage is always seen (issue 14, item 3): a cut or extended unfinalised MF4, text logs
concatenated with themselves, and one bad byte in a text log.

Each test fails on the readers before the fix: the real CANedge MF4 cut inside a record
decoded as complete, bytes appended to it were taken as data, a text log doubled was
complete with time going backwards, and a bad byte lost the ~100 lines decoded with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from real_data import REAL
from test_io_common import make_messages, write_can

from scorpio.pipeline.logs.readers import open_log

MF4 = REAL / "gnss_imu.MF4"
MF4_FRAMES = 5588


def _read(path: Path) -> tuple[int, object]:
    reader = open_log(path)
    with reader:
        n = sum(len(c) for c in reader)
    return n, reader.report


@pytest.mark.parametrize("frac", [0.1, 0.35, 0.55, 0.9])
def test_unfinalised_mf4_cut_inside_a_record_is_partial(tmp_path: Path, frac: float) -> None:
    raw = MF4.read_bytes()
    q = tmp_path / "cut.MF4"
    q.write_bytes(raw[: int(len(raw) * frac)])
    n, report = _read(q)
    assert report.partial and "cut short" in report.broke_at
    assert 0 < n < MF4_FRAMES * frac


@pytest.mark.parametrize("seed", range(4))
def test_bytes_appended_to_an_unfinalised_mf4_are_never_frames(tmp_path: Path,
                                                                seed: int) -> None:
    rng = np.random.default_rng(seed)
    garbage = rng.integers(0, 256, 1000, dtype=np.uint8)
    garbage[0] = 1  # the record id of CAN_DataFrame: a garbage "frame" first
    q = tmp_path / "long.MF4"
    q.write_bytes(MF4.read_bytes() + garbage.tobytes())
    n, report = _read(q)
    assert report.partial
    assert n == MF4_FRAMES


def test_intact_unfinalised_mf4_is_complete() -> None:
    n, report = _read(MF4)
    assert n == MF4_FRAMES and not report.partial


@pytest.fixture(scope="module")
def text_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("text")
    msgs = make_messages(800, seed=5)
    return {s: write_can(d / f"x{s}", msgs) for s in (".asc", ".log", ".trc")}


@pytest.mark.parametrize("suffix", [".asc", ".log", ".trc"])
def test_text_log_concatenated_with_itself_is_partial(tmp_path: Path, text_logs: dict,
                                                      suffix: str) -> None:
    raw = text_logs[suffix].read_bytes()
    q = tmp_path / f"twice{suffix}"
    q.write_bytes(raw + raw)
    n, report = _read(q)
    assert report.partial and "time goes back" in report.broke_at
    assert n == 800  # the first copy, whole; nothing of the second


@pytest.mark.parametrize("suffix", [".asc", ".log", ".trc"])
def test_frames_before_a_bad_byte_are_kept(tmp_path: Path, text_logs: dict,
                                           suffix: str) -> None:
    raw = bytearray(text_logs[suffix].read_bytes())
    i = len(raw) // 2
    while raw[i:i + 1] in (b"\n", b"\r"):
        i += 1
    raw[i] = 0xFF
    q = tmp_path / f"bad{suffix}"
    q.write_bytes(bytes(raw))
    n, report = _read(q)
    assert report.partial and "not UTF-8" in report.broke_at
    # every frame wholly before the bad byte is read: as many as in the file cut at
    # the end of the line before it
    head = tmp_path / f"head{suffix}"
    head.write_bytes(bytes(raw[: raw.rindex(b"\n", 0, i) + 1]))
    assert n == _read(head)[0] > 100
