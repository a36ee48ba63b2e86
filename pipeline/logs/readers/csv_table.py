r"""CSV IMU tables (``.csv`` whose header is not python-can's CAN CSV header).

A numeric table with a time column, read with pandas in chunks of ``chunk_frames`` rows
(``pandas.read_csv(chunksize=...)``), so memory stays bounded. The time column is the
first header name among :data:`TIME_COLUMNS`; its unit follows its suffix (``_ns``,
``_us``, ``_ms``, otherwise seconds). ``true``/``false`` columns become booleans;
columns with no number at all are ignored. A UTF-8 byte order mark before the header is
accepted (``utf-8-sig``).

Damage (``docs/logs_reading.md``): text that is not a number, or a line with too many
fields, ends the read before its row; a row without a time (empty, ``nan``, not a
number) is dropped and reported (partial) while the read goes on; non-finite values of
the other columns are counted per column (:attr:`CsvTableReader.nonfinite`) for the
signal map to report and drop those of the columns it reads.

Real exports (phone IMU apps, data loggers) name their columns ``Name (unit)``
(``Time (s)``, ``Gyroscope X (deg/s)``): :func:`split_unit` takes the unit off a header,
the time column is also found by the name before its unit, and each column's unit is
handed on in ``TableChunk.units``. A signal map may name the time column and its unit
(``s``, ``ms``, ``us``, ``ns`` or ``iso`` for ISO 8601 timestamps), the separator and the
header line (``time_column``, ``time_unit``, ``separator``, ``header_row``), which reach
the reader as its options.

Tables as small robots write them over a serial port (``docs/logs_reading.md``,
"Headerless tables"): ``separator = " "`` is any run of spaces and tabs (pandas'
``sep=r"\s+"``), ``columns`` names the fields of a file without a header line (pandas'
``header=None, names=...``), ``comment`` is the character that starts a comment line or
the comment at the end of a line (pandas' ``comment=``). Such a file is read under any
suffix (``.dat``, ``.txt``, ``.tsv``) when a ``csv`` signal map is given
(:func:`open_table`).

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
    _head_text,
    is_can_csv,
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

#: Bounds of a table's layout (``docs/logs_reading.md``): the header line's number
#: (``header_row`` of a signal map), the columns of the header, the bytes of one line
#: before the header is found.
MAX_HEADER_ROW = 10_000
MAX_COLUMNS = 10_000
MAX_LINE_BYTES = 1 << 20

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
                 time_unit: str = "", separator: str = ",", header_row: int | None = None,
                 columns: list[str] | None = None, comment: str = "") -> None:
        super().__init__(path, chunk_frames)
        self.separator = separator
        #: pandas' separator: " " is any run of whitespace (columns aligned with several
        #: spaces, or tabs and spaces mixed, as printf-style logs are)
        self.sep = r"\s+" if separator == " " else separator
        self.comment = comment or None
        #: the file has no header line: ``columns`` names its fields
        self.names = list(columns) if columns else None
        rows = 1 if header_row is None else int(header_row)
        if not 1 <= rows <= MAX_HEADER_ROW:
            raise self.not_a_log(f"header_row {header_row}: expected 1 to {MAX_HEADER_ROW}")
        # lines before the header; with ``columns``, a header_row given is a header line
        # of the file that the columns replace (skipped with the lines before it)
        self.skip = (0 if header_row is None else rows) if self.names else rows - 1
        if self.names is not None:
            if _head_text(self.path) is None:
                raise self.not_a_log("binary content")
            header = self.names
        elif header is None:
            line = self._header_line()
            header = (line.split() if separator == " " else
                      [h.strip() for h in next(csv.reader([line], delimiter=separator), [])])
        if len(header) > MAX_COLUMNS:
            raise self.not_a_log(f"header of {len(header)} columns, more than "
                                 f"{MAX_COLUMNS}")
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
        #: a damaged line or value ended the read (rows without a time do not)
        self._stop = False
        #: per numeric column: [non-finite values (nan, inf, empty cells), first row]
        #: (1-based, rows after the header); which of them matter is the signal map's
        #: business (:func:`~scorpio.pipeline.logs.signal_map.load_channels`)
        self.nonfinite: dict[str, list[int]] = {}

    def _header_line(self) -> str:
        """The header line (line ``skip + 1``; without lines to skip, the first line that
        is not blank), decoded as UTF-8 without a byte order mark (``utf-8-sig``: Excel
        and Windows exports start with one).

        The lines are read one by one, each at most :data:`MAX_LINE_BYTES`, so a huge
        ``header_row`` or a file of one endless line costs that much memory at most.
        """
        if _head_text(self.path) is None:  # NUL bytes or no UTF-8 in the first 4 KiB
            raise self.not_a_log("binary content")
        with open(self.path, "rb") as fh:
            n = 0
            while True:
                raw = fh.readline(MAX_LINE_BYTES + 1)
                if not raw:
                    if self.skip:
                        raise self.not_a_log(f"header_row {self.skip + 1}: the file has "
                                             f"only {n} lines")
                    raise self.not_a_log("no header line")
                if len(raw) > MAX_LINE_BYTES:
                    raise self.not_a_log(f"line {n + 1} is longer than {MAX_LINE_BYTES} "
                                         "bytes: not a table")
                if b"\x00" in raw:
                    raise self.not_a_log(f"binary content in line {n + 1}")
                n += 1
                if n == 1:
                    raw = raw.removeprefix(b"\xef\xbb\xbf")
                text = raw.decode("utf-8", "replace")
                if self.comment:
                    text = text.split(self.comment, 1)[0]  # pandas skips these too
                if n > self.skip and (self.skip or text.strip()):
                    return text.strip()

    def _chunks(self) -> Iterator[TableChunk]:
        view = CompleteLines(self.path)
        self._position = lambda: view.consumed
        stream = io.BufferedReader(view, buffer_size=1 << 16)
        topic = self.path.stem
        row = 0
        try:
            reader = pd.read_csv(stream, chunksize=self.chunk_frames,
                                 skiprows=self.skip, on_bad_lines="error",
                                 **self._layout())
            for frame in reader:
                chunk = self._convert(frame, topic, row)
                row += len(frame)
                if chunk is not None and len(chunk):
                    yield chunk
                if self._stop:
                    return
        except pd.errors.ParserError as exc:
            # pandas refuses the whole block that holds a damaged line: read again the
            # rows of that block before the damaged line ("... in line N, saw M")
            self.report.mark_partial(f"after row {row}: {str(exc).strip()[:120]}")
            m = re.search(r"line (\d+)", str(exc))
            good = self._rows_before(int(m.group(1))) - row if m else 0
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

    def _layout(self) -> dict[str, object]:
        """pandas' options for this table's layout (separator, header, comments)."""
        out: dict[str, object] = {"sep": self.sep, "skipinitialspace": True,
                                  "low_memory": False, "encoding": "utf-8-sig",
                                  "encoding_errors": "replace"}
        if self.comment:
            out["comment"] = self.comment
        if self.names is not None:
            # index_col=False: a line with more fields than names is damage, not an index
            out.update(header=None, names=self.names, index_col=False)
        return out

    def _rows_before(self, line: int) -> int:
        """The data rows of the file before its (1-based) ``line``, as pandas counts
        them: lines skipped, the header, blank and comment lines are not rows.

        The file is scanned line by line up to ``line`` (only when pandas found a
        damaged line there), each line at most :data:`MAX_LINE_BYTES`.
        """
        comment = self.comment.encode() if self.comment else None
        rows = 0
        header = self.names is None
        with open(self.path, "rb") as fh:
            for n in range(1, line):
                raw = fh.readline(MAX_LINE_BYTES + 1)
                if not raw:
                    break
                if n <= self.skip:
                    continue
                if n == 1:
                    raw = raw.removeprefix(b"\xef\xbb\xbf")
                if comment is not None:
                    raw = raw.split(comment, 1)[0]
                if not raw.strip():
                    continue
                if header:
                    header = False
                    continue
                rows += 1
        return rows

    def _reread(self, skip: int, nrows: int, topic: str) -> TableChunk | None:
        """Rows ``skip + 1 ... skip + nrows`` again (those before a damaged line):
        pandas reads no further than the rows asked for, in chunks, so the damaged
        line is not reached and the memory stays one chunk's."""
        view = CompleteLines(self.path)
        got: list[pd.DataFrame] = []
        try:
            reader = pd.read_csv(io.BufferedReader(view), skiprows=self.skip,
                                 nrows=skip + nrows, chunksize=self.chunk_frames,
                                 on_bad_lines="skip", **self._layout())
            seen = 0
            for frame in reader:
                lo = max(0, skip - seen)
                seen += len(frame)
                if lo < len(frame):
                    got.append(frame.iloc[lo:])
        except (pd.errors.ParserError, ValueError):
            return None
        finally:
            view.close()
        if not got:
            return None
        return self._convert(pd.concat(got, ignore_index=True), topic, skip)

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
                # a time that is not a number is a row without a time (dropped, counted
                # in _make); text in another column is damage: the read ends there
                if name != self.time_column and num.notna().any() and bad.any():
                    first = int(np.flatnonzero(bad.to_numpy())[0])
                    self.report.mark_partial(
                        f"row {row0 + first + 1}, column {name!r}: not a number "
                        f"({str(s.iloc[first])[:20]!r})")
                    self.report.drop("rows from a damaged value on", len(frame) - first)
                    self._stop = True
                    return self._convert(frame.iloc[:first], topic, row0) if first else None
                if num.isna().all():
                    continue
                s = num
            cols[name] = s.to_numpy()
        return self._make(frame, cols, topic, row0)

    def _make(self, frame: pd.DataFrame, cols: dict[str, np.ndarray],
              topic: str, row0: int) -> TableChunk:
        """The chunk of ``frame`` (rows ``row0 + 1 ...``): rows without a time (empty,
        ``nan``, not a number, not a date-time) are dropped and reported as damage (the
        rest is read); non-finite values of the other columns are counted in
        :attr:`nonfinite` and handed on as they are."""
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
            first = int(np.argmin(ok))
            n = int((~ok).sum())
            self.report.mark_partial(
                f"row {row0 + first + 1}: no time in column {self.time_column!r} "
                f"({str(raw.iloc[first])[:20]!r}); rows without a time are dropped, the "
                "rest is read")
            self.report.drop(f"rows without a time in column {self.time_column!r}", n)
        for name, v in cols.items():
            if v.dtype.kind == "f" and name != self.time_column:
                bad = ~np.isfinite(v[ok])
                if bad.any():
                    rows = np.flatnonzero(ok)[bad]
                    entry = self.nonfinite.setdefault(name, [0, row0 + int(rows[0]) + 1])
                    entry[0] += int(bad.sum())
        cols = {k: v[ok] for k, v in cols.items()}
        units = {k: u for k, u in self.units.items() if k in cols}
        return TableChunk(topic, ts[ok], cols, units)


def open_csv(path: Path, chunk_frames: int, **options: object) -> LogReader:
    """Pick the CAN CSV or the table reader from the header line (``options``: the
    table reader's, from a CSV signal map)."""
    from scorpio.pipeline.logs.readers.base import _file_size

    if _file_size(path) == 0:
        return CanCsvReader(path, chunk_frames)  # raises the empty-file error
    if is_can_csv(path):
        return CanCsvReader(path, chunk_frames)
    return CsvTableReader(path, chunk_frames, **options)  # type: ignore[arg-type]


def open_table(path: str | Path, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
               **options: object) -> LogReader:
    """The reader of a file a ``csv`` signal map describes, whatever its suffix
    (``.dat``, ``.txt``, ``.tsv``, ``.log``, none): a ``.csv`` may still be python-can's
    CAN CSV (:func:`open_csv` tells them apart), any other file is read as a table."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        return open_csv(p, chunk_frames, **options)
    # the reader's own checks refuse a missing, empty or binary file in one line
    return CsvTableReader(p, chunk_frames, **options)  # type: ignore[arg-type]
