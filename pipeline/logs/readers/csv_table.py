"""CSV IMU tables (``.csv`` whose header is not python-can's CAN CSV header).

A numeric table with a time column, read with pandas in chunks of ``chunk_frames`` rows
(``pandas.read_csv(chunksize=...)``), so memory stays bounded. The time column is the
first header name among :data:`TIME_COLUMNS`; its unit follows its suffix (``_ns``,
``_us``, ``_ms``, otherwise seconds). ``true``/``false`` columns become booleans;
columns with no number at all are ignored.

Real exports (phone IMU apps, data loggers) name their columns ``Name (unit)``
(``Time (s)``, ``Gyroscope X (deg/s)``): :func:`split_unit` takes the unit off a header,
the time column is also found by the name before its unit, and each column's unit is
handed on in ``TableChunk.units``. A signal map may name the time column and its unit
(``s``, ``ms``, ``us``, ``ns`` or ``iso`` for ISO 8601 timestamps), the separator and the
header line (``time_column``, ``time_unit``, ``separator``, ``header_row``), which reach
the reader as its options.

``.csv`` files are told apart by their header: python-can's CAN CSV starts with
``timestamp,arbitration_id,extended,remote,error,dlc,data``
(:class:`~scorpio.pipeline.logs.readers.can_text.CanCsvReader`); anything else must be a table
with a time column.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from scorpio.pipeline.logs.readers.base import (
    DEFAULT_CHUNK_FRAMES,
    CompleteLines,
    LogReader,
    TableChunk,
)
from scorpio.pipeline.logs.readers.can_text import (
    CAN_CSV_HEADER,
    CanCsvReader,
    _first_line,
    _head_text,
)

#: Accepted time-column names, in order of preference, with their factor to ns.
TIME_COLUMNS: dict[str, int] = {
    "timestamp_ns": 1, "time_ns": 1, "t_ns": 1,
    "timestamp_us": 1000, "time_us": 1000, "t_us": 1000,
    "timestamp_ms": 1_000_000, "time_ms": 1_000_000, "t_ms": 1_000_000,
    "t": 1_000_000_000, "time": 1_000_000_000, "time_s": 1_000_000_000,
    "t_s": 1_000_000_000, "timestamp": 1_000_000_000, "timestamp_s": 1_000_000_000,
}


#: Units of a time column -> factor to ns (``iso``: ISO 8601 date-time strings).
TIME_UNITS: dict[str, int | None] = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1000,
                                     "µs": 1000, "ns": 1, "iso": None}

_UNIT_RE = re.compile(r"^(.*?)\s*[\(\[]\s*([^()\[\]]+?)\s*[\)\]]$")


def split_unit(header: str) -> tuple[str, str | None]:
    """``"Gyroscope X (deg/s)"`` -> ``("Gyroscope X", "deg/s")``; no unit -> ``(h, None)``.

    Square brackets (``Time [s]``) are accepted too.
    """
    m = _UNIT_RE.match(str(header).strip())
    if m is None or not m.group(1):
        return str(header).strip(), None
    return m.group(1), m.group(2)


class CsvTableReader(LogReader):
    """A numeric CSV table with a time column."""

    format = "csv-table"
    time_ordered = True  # a concatenation (time going back) is reported (base.py)
    kind = "table"
    expected = ("python-can's CAN CSV (header '" + CAN_CSV_HEADER + "') or a numeric "
                "table with a time column (" + ", ".join(TIME_COLUMNS) + ")")

    def __init__(self, path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
                 header: list[str] | None = None, time_column: str = "",
                 time_unit: str = "", separator: str = ",", header_row: int = 1) -> None:
        super().__init__(path, chunk_frames)
        self.separator = separator
        self.skip = max(0, int(header_row) - 1)  # lines before the header
        if header is None:
            head = _head_text(self.path, 4096 + 4096 * self.skip)
            if head is None:
                raise self.not_a_log("binary content")
            lines = head.splitlines()
            line = lines[self.skip] if self.skip < len(lines) else ""
            if not self.skip:
                line = _first_line(head)
            header = [h.strip() for h in next(csv.reader([line], delimiter=separator), [])]
        self.header = header
        self.units = {h: u for h in header if (u := split_unit(h)[1]) is not None}
        if time_column:
            col = time_column if time_column in header else next(
                (h for h in header if split_unit(h)[0] == time_column), None)
            if col is None:
                raise self.not_a_log(f"time column {time_column!r} is not in the header "
                                     f"{separator.join(header)[:60]!r}")
            self.time_column = col
            factor = TIME_COLUMNS.get(col.lower(), 1_000_000_000)
        else:
            for name, factor in TIME_COLUMNS.items():  # noqa: B007 (factor used below)
                col = next((h for h in header if h.lower() == name
                            or split_unit(h)[0].lower() == name), None)
                if col is not None:
                    self.time_column = col
                    break
            else:
                raise self.not_a_log(f"header {separator.join(header)[:60]!r} has no time "
                                     "column (name it with time_column in the signal map)")
        unit = time_unit or self.units.get(self.time_column, "")
        if unit:
            if unit not in TIME_UNITS:
                raise self.not_a_log(f"time column {self.time_column!r}: unit {unit!r} is "
                                     f"not one of {', '.join(TIME_UNITS)}")
            factor = TIME_UNITS[unit]
        self.time_factor = factor

    def _chunks(self) -> Iterator[TableChunk]:
        view = CompleteLines(self.path)
        self._position = lambda: view.consumed
        stream = io.BufferedReader(view, buffer_size=1 << 16)
        topic = self.path.stem
        row = 0
        try:
            reader = pd.read_csv(stream, chunksize=self.chunk_frames, skipinitialspace=True,
                                 sep=self.separator, skiprows=self.skip,
                                 on_bad_lines="error", low_memory=False,
                                 encoding_errors="replace")
            for frame in reader:
                chunk = self._convert(frame, topic, row)
                row += len(frame)
                if chunk is not None and len(chunk):
                    yield chunk
                if self.report.partial:
                    return
        except pd.errors.ParserError as exc:
            # pandas refuses the whole block that holds a damaged line: read again the
            # rows of that block before the damaged line ("... in line N, saw M")
            self.report.mark_partial(f"after row {row}: {str(exc).strip()[:120]}")
            m = re.search(r"line (\d+)", str(exc))
            good = int(m.group(1)) - 2 - self.skip - row if m else 0
            if good > 0:
                chunk = self._reread(row, good, topic)
                if chunk is not None and len(chunk):
                    yield chunk
                row += good
        except (ValueError, UnicodeDecodeError) as exc:
            self.report.mark_partial(f"after row {row}, near byte {view.consumed}: "
                                     f"{type(exc).__name__}: {str(exc)[:120]}")
        except pd.errors.EmptyDataError:
            raise self.not_a_log("no header line") from None
        finally:
            self.report.bytes_read = view.consumed
            stream.close()
        if not self.report.partial and view.tail_bytes:
            self.report.mark_partial(f"byte {view.limit}: file ends with an unterminated "
                                     f"line ({view.tail_bytes} bytes not read)")
            self.report.drop("unterminated last line", 1)

    def _reread(self, skip: int, nrows: int, topic: str) -> TableChunk | None:
        view = CompleteLines(self.path)
        try:
            lead = list(range(self.skip))
            frame = pd.read_csv(io.BufferedReader(view), sep=self.separator,
                                skiprows=lead + list(range(self.skip + 1,
                                                           self.skip + skip + 1)),
                                nrows=nrows, skipinitialspace=True, low_memory=False,
                                encoding_errors="replace", on_bad_lines="skip")
        except (pd.errors.ParserError, ValueError):
            return None
        finally:
            view.close()
        return self._convert(frame, topic, skip)

    def _convert(self, frame: pd.DataFrame, topic: str, row0: int) -> TableChunk | None:
        cols: dict[str, np.ndarray] = {}
        for name in frame.columns:
            s = frame[name]
            if s.dtype == bool:
                cols[name] = s.to_numpy()
                continue
            if not pd.api.types.is_numeric_dtype(s):  # object or pandas' str dtype
                low = s.astype(str).str.strip().str.lower()
                if low.isin(["true", "false"]).all():
                    cols[name] = (low == "true").to_numpy()
                    continue
                num = pd.to_numeric(s, errors="coerce")
                bad = num.isna() & s.notna()
                if num.notna().any() and bad.any():
                    first = int(np.flatnonzero(bad.to_numpy())[0])
                    self.report.mark_partial(
                        f"row {row0 + first + 1}, column {name!r}: not a number "
                        f"({str(s.iloc[first])[:20]!r})")
                    self.report.drop("rows from a damaged value on", len(frame) - first)
                    return self._convert(frame.iloc[:first], topic, row0) if first else None
                if num.isna().all():
                    continue
                s = num
            cols[name] = s.to_numpy()
        return self._make(frame, cols, topic)

    def _make(self, frame: pd.DataFrame, cols: dict[str, np.ndarray],
              topic: str) -> TableChunk:
        raw = frame[self.time_column]
        if self.time_factor is None:  # ISO 8601 date-times, to ns since the epoch (UTC)
            when = pd.to_datetime(raw, utc=True, errors="coerce", format="ISO8601")
            ok = when.notna().to_numpy()
            ts = np.where(ok, when.to_numpy(dtype="datetime64[ns]").view(np.int64), 0)
            cols.pop(self.time_column, None)
        else:
            t = pd.to_numeric(raw, errors="coerce").to_numpy(np.float64)
            ok = np.isfinite(t)
            if self.time_factor == 1 and raw.dtype.kind in "iu":
                ts = raw.to_numpy(np.int64)
            else:
                ts = np.round(np.where(ok, t, 0.0) * self.time_factor).astype(np.int64)
        if not ok.all():
            self.report.drop("rows without a time", int((~ok).sum()))
        cols = {k: v[ok] for k, v in cols.items()}
        units = {k: u for k, u in self.units.items() if k in cols}
        return TableChunk(topic, ts[ok], cols, units)


def open_csv(path: Path, chunk_frames: int, **options: object) -> LogReader:
    """Pick the CAN CSV or the table reader from the header line (``options``: the
    table reader's, from a CSV signal map)."""
    from scorpio.pipeline.logs.readers.base import _file_size

    if _file_size(path) == 0:
        return CanCsvReader(path, chunk_frames)  # raises the empty-file error
    head = _head_text(path)
    if head is not None and _first_line(head).replace(" ", "") == CAN_CSV_HEADER:
        return CanCsvReader(path, chunk_frames)
    return CsvTableReader(path, chunk_frames, **options)  # type: ignore[arg-type]
