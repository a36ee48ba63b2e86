"""Write the run timeseries as Parquet (pyarrow, zstd)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from scorpio.pipeline.output import atomic_path


def write_parquet(path: Path, ts: pd.DataFrame, meta: dict[str, str] | None = None) -> int:
    """Write ``timeseries.parquet``; under a temporary name, renamed at the end.

    Parameters
    ----------
    path : Path
        Output file.
    ts : pandas.DataFrame
        The run timeseries (may end early).
    meta : dict[str, str], optional
        Extra key-value metadata for the Parquet footer (e.g. ``{"status": ...}``).

    Returns
    -------
    int
        Rows written.
    """
    table = pa.Table.from_pandas(ts, preserve_index=False)
    if meta:
        table = table.replace_schema_metadata(
            {**(table.schema.metadata or {}), **{k.encode(): v.encode() for k, v in meta.items()}}
        )
    with atomic_path(Path(path)) as tmp:
        # no dictionary encoding: the columns are measured floats with few repeated
        # values, and pyarrow's default dictionary pass made the file larger (583 vs
        # 501 kB for a 10 s run) and the write 2.3x slower (13.8 vs 5.9 ms)
        pq.write_table(table, tmp, compression="zstd", use_dictionary=False)
    return table.num_rows
