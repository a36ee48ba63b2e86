"""timeseries.parquet: the exact timeseries, written atomically."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from synthetic import synthetic_timeseries

from scorpio.pipeline.logs.writers import parquet_writer, write_parquet


def test_roundtrip_exact_with_status(tmp_path: Path) -> None:
    ts = synthetic_timeseries(500).iloc[:321]
    path = tmp_path / "timeseries.parquet"
    assert write_parquet(path, ts, meta={"status": "interrupted"}) == 321
    pd.testing.assert_frame_equal(pd.read_parquet(path), ts.reset_index(drop=True))
    assert pq.read_schema(path).metadata[b"status"] == b"interrupted"
    assert pq.ParquetFile(path).metadata.row_group(0).column(0).compression == "ZSTD"


def test_no_file_on_error(tmp_path: Path, monkeypatch) -> None:
    def boom(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr(parquet_writer.pq, "write_table", boom)
    with pytest.raises(OSError, match="disk full"):
        write_parquet(tmp_path / "timeseries.parquet", synthetic_timeseries(10))
    assert list(tmp_path.iterdir()) == []
