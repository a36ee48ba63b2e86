"""Write a run's timeseries as the frames the robot's CAN bus would carry.

The bus layout (ids, rates, offsets, signals, scaling) is ``data/scorpio.dbc``; it is
read with cantools, and frames are written through python-can's log writers (BLF,
ASC, canutils ``.log``, CSV, TRC, MF4, the ``.txt`` printout) and python-can's SQLite
table. Every file is stamped with the run's ``start_epoch``, never the clock, so the same
run gives the same bytes in every format. See ``docs/logs.md``.

Encoding is vectorised with numpy over whole message columns (scale, offset, round,
clamp or wrap to the raw range, pack the bits into an ``(n, 8)`` byte matrix) instead
of calling ``cantools.Message.encode`` per frame: a 120 s run makes ~150,000 frames,
and per-frame encoding would cost more than the whole simulation step it logs.
cantools is used for the layout only, and the tests decode every frame with it.
"""

from __future__ import annotations

import errno
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

import can
import cantools
import numpy as np
import pandas as pd

from scorpio.data import SCORPIO_DBC
from scorpio.errors import ConfigError
from scorpio.pipeline.logs.readers.base import EARLY_END_EVENT
from scorpio.pipeline.logs.writers import DEFAULT_START_EPOCH
from scorpio.pipeline.output import atomic_path

LOG = logging.getLogger(__name__)

#: Spacing of frames due at the same instant: one 8-byte classic frame with stuffing
#: takes ~125 µs at 1 Mbit/s, so frames sharing a start delay follow each other.
FRAME_SLOT_S = 125e-6

#: Formats by name; the names are python-can's suffixes.
FORMATS = ("blf", "asc", "log", "csv", "trc", "mf4", "db", "txt")

_BLF_CAN_MESSAGE = 1  # BLF object type of a classic CAN frame
_BLF_TIME_ONE_NANS = 2  # BLF object flag: timestamps in ns


def _wheel_speeds(ts: pd.DataFrame, params: Mapping[str, float]) -> tuple[np.ndarray, ...]:
    r = float(params["r"])
    half_track = float(params["D"]) / 2.0
    v = _col(ts, "v")
    yaw_rate = _col(ts, "yaw_rate")
    omega = _col(ts, "omega")
    left = (v - yaw_rate * half_track) / r - omega
    right = (v + yaw_rate * half_track) / r - omega
    return left, right


def _col(ts: pd.DataFrame, name: str) -> np.ndarray:
    """A column as float64, zeros if the timeseries lacks it (e.g. a PID has no theta_o)."""
    if name in ts.columns:
        return ts[name].to_numpy(dtype=np.float64, na_value=np.nan)
    return np.zeros(len(ts))


def _mode(ts: pd.DataFrame) -> np.ndarray:
    support = _col(ts, "support") > 0.5
    fallen = _col(ts, "fallen") > 0.5
    return np.where(fallen, 2.0, np.where(support, 0.0, 1.0))


def _wrap_pi(x: np.ndarray) -> np.ndarray:
    return (x + np.pi) % (2.0 * np.pi) - np.pi


Source = Callable[[pd.DataFrame, Mapping[str, float]], np.ndarray]


def _column(name: str) -> Source:
    return lambda ts, _p: _col(ts, name)


#: Where each DBC signal's physical value comes from (a function of the timeseries and
#: the plant parameters). Signals ending in ``Alive`` are alive counters.
SIGNAL_SOURCES: dict[str, Source] = {
    "ImuAccX": _column("acc_x"),
    "ImuAccZ": _column("acc_z"),
    "ImuGyroY": _column("gyro_y"),
    "ImuGyroZ": _column("gyro_z"),
    "IRefLeft": _column("i_ref_left"),
    "IRefRight": _column("i_ref_right"),
    "CompassHeading": lambda ts, _p: _wrap_pi(_col(ts, "heading")),
    "DrvLCurrent": _column("i_left"),
    "DrvLSpeed": lambda ts, p: _wheel_speeds(ts, p)[0],
    "DrvLEncoder": _column("enc_left"),
    "DrvRCurrent": _column("i_right"),
    "DrvRSpeed": lambda ts, p: _wheel_speeds(ts, p)[1],
    "DrvREncoder": _column("enc_right"),
    "CtrlThetaHat": _column("ctl_theta_hat"),
    "CtrlThetaTarget": _column("ctl_theta_target"),
    "CtrlThetaO": _column("ctl_theta_o"),
    "CtrlMode": lambda ts, _p: _mode(ts),
    "CtrlFallen": _column("fallen"),
    "CtrlOmegaHat": _column("ctl_omega_hat"),
    "CtrlVHat": _column("ctl_v_hat"),
    "CtrlBiasHat": _column("ctl_bias_hat"),
    "RemoteVTarget": _column("v_target"),
    "RemoteYawRateTarget": _column("yaw_rate_target"),
    "RemoteMode": lambda ts, _p: 1.0 - (_col(ts, "support") > 0.5),
}

#: Signals that wrap modulo 2^length (rolling counters) instead of clamping.
WRAPPING_SIGNALS = frozenset({"DrvLEncoder", "DrvREncoder"})


@dataclass(frozen=True)
class _SignalLayout:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float


@dataclass(frozen=True)
class _MessageLayout:
    name: str
    frame_id: int
    length: int
    cycle_s: float
    delay_s: float
    signals: tuple[_SignalLayout, ...]


@lru_cache(maxsize=8)
def _layout(dbc: str) -> tuple[_MessageLayout, ...]:
    """Read the DBC with cantools; only the layout is used (see the module docstring)."""
    db = cantools.database.load_file(dbc)
    out = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        if msg.cycle_time is None:
            raise ConfigError(f"{dbc}: message {msg.name} has no GenMsgCycleTime")
        attrs = msg.dbc.attributes if msg.dbc is not None else {}
        delay = attrs["GenMsgStartDelayTime"].value if "GenMsgStartDelayTime" in attrs else 0
        sigs = []
        for s in msg.signals:
            if s.byte_order != "little_endian" or s.is_multiplexer or s.is_float:
                raise ConfigError(f"{dbc}: signal {s.name}: only little-endian integers")
            if s.name not in SIGNAL_SOURCES and not s.name.endswith("Alive"):
                raise ConfigError(f"{dbc}: signal {s.name} has no source in the timeseries")
            sigs.append(
                _SignalLayout(
                    s.name, s.start, s.length, s.is_signed, float(s.scale), float(s.offset)
                )
            )
        out.append(
            _MessageLayout(
                msg.name, msg.frame_id, msg.length, msg.cycle_time / 1000.0, delay / 1000.0,
                tuple(sigs),
            )
        )
    # Frames due at the same instant are serialised on the bus, in id order.
    slotted = []
    seen: dict[float, int] = {}
    for m in out:
        slot = seen.get(m.delay_s, 0)
        seen[m.delay_s] = slot + 1
        slotted.append(
            _MessageLayout(
                m.name, m.frame_id, m.length, m.cycle_s, m.delay_s + slot * FRAME_SLOT_S,
                m.signals,
            )
        )
    return tuple(slotted)


def _raw(sig: _SignalLayout, phys: np.ndarray) -> np.ndarray:
    """Physical values to raw integers: scale, offset, round, clamp (or wrap)."""
    with np.errstate(invalid="ignore"):
        raw = np.rint((phys - sig.offset) / sig.scale)
    raw = np.where(np.isfinite(raw), raw, 0.0)  # non-finite (failed run) -> raw 0
    lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.signed else (
        0, (1 << sig.length) - 1)
    if sig.name in WRAPPING_SIGNALS:
        span = 1 << sig.length
        return ((np.clip(raw, -2.0**62, 2.0**62).astype(np.int64) - lo) % span) + lo
    return np.clip(raw, lo, hi).astype(np.int64)


def encode_frames(
    ts: pd.DataFrame,
    dbc: Path = SCORPIO_DBC,
    params: Mapping[str, float] | None = None,
    start_epoch: float = DEFAULT_START_EPOCH,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Encode a run's timeseries into CAN frames, vectorised.

    Parameters
    ----------
    ts : pandas.DataFrame
        The run timeseries (``docs/interfaces.md``), on the controller grid.
    dbc : Path
        The bus description.
    params : Mapping[str, float], optional
        Plant parameters ``r`` and ``D`` (wheel speeds); defaults to the FMU's defaults.
    start_epoch : float
        Unix time (s) of run time 0.

    Returns
    -------
    timestamps : numpy.ndarray
        float64 Unix times, s, sorted.
    ids : numpy.ndarray
        uint32 arbitration ids.
    data : numpy.ndarray
        ``(n, 8)`` uint8 payloads.
    """
    if params is None:
        from scorpio.fmu.variables import default_parameters

        params = default_parameters()
    n = len(ts)
    t = _col(ts, "t") if "t" in ts.columns else np.arange(n) * 0.005
    if n == 0:
        return np.zeros(0), np.zeros(0, np.uint32), np.zeros((0, 8), np.uint8)
    dt = float(np.median(np.diff(t))) if n > 1 else 0.005
    cache: dict[str, np.ndarray] = {}
    times, ids, datas = [], [], []
    for m in _layout(str(dbc)):
        every = max(1, int(round(m.cycle_s / dt)))
        rows = np.arange(0, n, every)
        word = np.zeros(len(rows), dtype=np.uint64)
        for s in m.signals:
            if s.name.endswith("Alive"):
                raw = np.arange(len(rows), dtype=np.int64) % (1 << s.length)
            else:
                if s.name not in cache:
                    cache[s.name] = SIGNAL_SOURCES[s.name](ts, params)
                raw = _raw(s, cache[s.name][rows])
            mask = np.uint64((1 << s.length) - 1)
            word |= (raw.astype(np.uint64) & mask) << np.uint64(s.start)
        data = word.astype("<u8").view(np.uint8).reshape(-1, 8)[:, : m.length]
        times.append(start_epoch + t[rows] + m.delay_s)
        ids.append(np.full(len(rows), m.frame_id, dtype=np.uint32))
        datas.append(data)
    times_a = np.concatenate(times)
    ids_a = np.concatenate(ids)
    data_a = np.concatenate(datas)
    order = np.lexsort((ids_a, times_a))
    return times_a[order], ids_a[order], data_a[order]


class _BulkBLFWriter(can.BLFWriter):
    """python-can's BLFWriter with a bulk path for many classic CAN frames.

    Why: ``on_message_received`` costs ~1.7-2.2 µs per frame (struct packing and list
    appends in Python), ~10 µs per 5 ms step for the ~5 frames a step makes. Here the
    BLF objects (object header + CAN_MESSAGE body, 48 bytes each, the same bytes
    ``on_message_received`` would make) are built for all frames at once with numpy
    and handed to the writer's own container buffer, so compression, containers and
    the file header remain python-can's. It relies on the writer's ``_buffer``,
    ``_buffer_size``, ``_flush`` and timestamp attributes (python-can 4.x); if those
    are missing it falls back to the per-frame path.
    """

    _OBJ = np.dtype(
        [
            ("sig", "S4"), ("hsize", "<u2"), ("hver", "<u2"), ("osize", "<u4"),
            ("otype", "<u4"), ("flags", "<u4"), ("client", "<u2"), ("over", "<u2"),
            ("ts", "<u8"), ("channel", "<u2"), ("mflags", "u1"), ("dlc", "u1"),
            ("id", "<u4"), ("data", "u1", (8,)),
        ]
    )

    def write_frames(self, times: np.ndarray, ids: np.ndarray, data: np.ndarray) -> None:
        """Append classic frames (Unix times s, 11-bit ids, (n, 8) payloads) in bulk."""
        n = len(times)
        if n == 0:
            return
        if not all(hasattr(self, a) for a in ("_buffer", "_buffer_size", "_flush")):
            self._write_per_frame(times, ids, data)
            return
        if self.start_timestamp is None:
            # the same ms truncation as BLFWriter._add_object
            self.start_timestamp = int(float(times[0]) * 1000) / 1000
        rec = np.zeros(n, dtype=self._OBJ)
        rec["sig"] = b"LOBJ"
        rec["hsize"] = 32
        rec["hver"] = 1
        rec["osize"] = 48
        rec["otype"] = _BLF_CAN_MESSAGE
        rec["flags"] = _BLF_TIME_ONE_NANS
        rel = ((times - self.start_timestamp) * 1e9).astype(np.int64)
        rec["ts"] = np.maximum(rel, 0)
        rec["channel"] = self.channel
        rec["dlc"] = data.shape[1]
        rec["id"] = ids
        rec["data"][:, : data.shape[1]] = data
        blob = rec.tobytes()
        self.stop_timestamp = float(times[-1])
        self.object_count += n
        step = self.max_container_size
        for i in range(0, len(blob), step):
            piece = blob[i : i + step]
            self._buffer.append(piece)
            self._buffer_size += len(piece)
            if self._buffer_size >= self.max_container_size:
                self._flush()

    def _write_per_frame(self, times: np.ndarray, ids: np.ndarray, data: np.ndarray) -> None:
        msg = can.Message(is_extended_id=False, dlc=data.shape[1])
        for ts_, id_, d in zip(times.tolist(), ids.tolist(), data, strict=True):
            msg.timestamp, msg.arbitration_id, msg.data = ts_, id_, bytearray(d)
            self.on_message_received(msg)


class _BulkMF4Writer(can.MF4Writer):
    """python-can's MF4Writer stamped with the run's start and with a bulk path.

    Why: python-can stamps the MDF header with ``datetime.now()`` and stores the frame
    times relative to it, and asammdf's ``save`` adds a file-history block stamped with
    ``time.time()``, so two identical runs gave two different files. Here the header's
    start time and the history block's time are the run's ``start_epoch``
    (``run.json``), and the frames are appended to python-can's own ``CAN_DataFrame``
    group in one ``extend`` (the per-frame path calls asammdf's ``extend`` once per
    frame: 7.1 s for 15,240 frames against 0.19 s). The group layout, the source
    information and the saving stay python-can's and asammdf's.
    """

    def __init__(self, file: Path, start_epoch: float, compression_level: int = 2) -> None:
        super().__init__(file, compression_level=compression_level)
        start = datetime.fromtimestamp(start_epoch, tz=timezone.utc)
        self._mdf.header.start_time = start
        # the per-frame path stores times relative to this (python-can 4.x attributes)
        self._start_time = self.last_timestamp = start.timestamp()

    def stop(self) -> None:
        """Save the file: MF4Writer.stop, with the history block stamped by the run."""
        from asammdf import tool
        from asammdf.blocks.v4_blocks import FileHistory

        fh = FileHistory()
        fh.time_stamp = self._mdf.header.start_time
        # the comment asammdf's save writes for a new file
        fh.comment = (f"<FHcomment>\n    <TX>created</TX>\n    <tool_id>{tool.__tool__}"
                      f"</tool_id>\n    <tool_vendor>{tool.__vendor__}</tool_vendor>\n"
                      f"    <tool_version>{tool.__version__}</tool_version>\n</FHcomment>")
        self._mdf.file_history.append(fh)
        self._mdf.save(self.file, compression=self._compression_level,
                       add_history_block=False)
        self._mdf.close()
        can.io.generic.BinaryIOMessageWriter.stop(self)  # MF4Writer.stop would save again

    def write_frames(self, times: np.ndarray, ids: np.ndarray, data: np.ndarray) -> None:
        """Append classic frames (Unix times s, 11-bit ids, (n, <=8) payloads) in bulk."""
        if len(times) == 0:
            return
        from can.io.mf4 import STD_DTYPE

        rec = np.zeros(len(times), dtype=STD_DTYPE)
        rec["CAN_DataFrame.ID"] = ids
        rec["CAN_DataFrame.DLC"] = data.shape[1]
        rec["CAN_DataFrame.DataLength"] = data.shape[1]
        rec["CAN_DataFrame.DataBytes"][:, : data.shape[1]] = data
        # Dir stays 0 (received), as python-can writes a can.Message (is_rx=True)
        rel = np.asarray(times, dtype=np.float64) - self._start_time
        self._mdf.extend(0, [(rel, None), (rec, None)])
        self.last_timestamp = max(self.last_timestamp, float(times[-1]))


class _StampedASCWriter(can.ASCWriter):
    """python-can's ASCWriter with the file's ``date`` line at the run's start.

    Why: python-can writes ``date <datetime.now()>`` as the first line, so two identical
    runs gave two different files; the ``Begin Triggerblock`` line already carries the
    first frame's time. The ``date`` line is the one header date written while
    ``ASCWriter.__init__`` runs (python-can 4.x), so only that call is redirected.
    """

    def __init__(self, file: Path, start_epoch: float) -> None:
        self._run_start: datetime | None = datetime.fromtimestamp(start_epoch)
        super().__init__(file)
        self._run_start = None

    def _format_header_datetime(self, dt: datetime) -> str:
        return super()._format_header_datetime(self._run_start or dt)


def _write_sqlite(path: Path, times: np.ndarray, ids: np.ndarray, data: np.ndarray) -> None:
    """Write python-can's SQLite log (table ``messages``) in one transaction.

    Why not ``can.SqliteWriter``: its writer thread writes the queue in batches of 501
    and leaves its loop after the first batch once ``stop()`` has been called, so a log
    whose frames are all queued before ``stop()`` (a run's log, written after the run)
    kept the first 501 frames and silently dropped the rest (python-can 4.6). The table
    is created by python-can's own ``SqliteWriter._create_db`` and filled with the rows
    its writer makes (timestamp, id, extended, remote, error, dlc, data).
    """
    import sqlite3

    conn = None
    try:
        conn = can.SqliteWriter._create_db(str(path), "messages")  # private: its schema
        blob = np.ascontiguousarray(data).tobytes()
        w = data.shape[1]
        rows = ((t, i, False, False, False, w, blob[k * w : (k + 1) * w])
                for k, (t, i) in enumerate(zip(times.tolist(), ids.tolist(), strict=True)))
        with conn:
            conn.executemany("INSERT INTO messages VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
    except sqlite3.Error as exc:  # "database or disk is full": the writers' OSError
        code = errno.ENOSPC if "full" in str(exc) else errno.EIO
        raise OSError(code, f"SQLite: {exc}", str(path)) from None
    finally:
        if conn is not None:
            conn.close()


def _resolve_format(path: Path, fmt: str | None) -> str:
    suffix = path.suffix.lower().lstrip(".")
    if fmt is None:
        fmt = suffix if suffix in FORMATS else "blf"
    fmt = fmt.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ConfigError(f"unknown CAN log format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if suffix in FORMATS and suffix != fmt:
        raise ConfigError(f"{path}: suffix .{suffix} does not match --can-format {fmt}")
    return fmt


def write_can(
    path: Path,
    ts: pd.DataFrame,
    fmt: str | None = None,
    dbc: Path = SCORPIO_DBC,
    *,
    params: Mapping[str, float] | None = None,
    start_epoch: float = DEFAULT_START_EPOCH,
    status: str = "complete",
) -> int:
    """Write the run's CAN bus log.

    Parameters
    ----------
    path : Path
        Output file; written under a temporary name and renamed at the end.
    ts : pandas.DataFrame
        The run timeseries (may end early: fall, error, Ctrl-C).
    fmt : str, optional
        ``blf`` (default), ``asc``, ``log``, ``csv``, ``trc``, ``mf4``, ``db``, ``txt``;
        from ``path``'s suffix when omitted.
    dbc : Path
        The bus description (``data/scorpio.dbc``).
    params : Mapping[str, float], optional
        Plant parameters ``r``, ``D``; the FMU's defaults when omitted.
    start_epoch : float
        Unix time (s) of run time 0 (the run metadata's ``start_epoch``).
    status : str
        The run's status; if not ``"complete"``, BLF and ASC logs end with a marker
        event saying so (other formats have no place for it; ``run.json`` says it).

    Returns
    -------
    int
        Number of frames written.
    """
    path = Path(path)
    fmt = _resolve_format(path, fmt)
    times, ids, data = encode_frames(ts, dbc, params, start_epoch)
    with atomic_path(path) as tmp:
        if fmt == "db":
            _write_sqlite(tmp, times, ids, data)
            return int(len(times))
        if fmt == "blf":
            writer: can.io.generic.MessageWriter = _BulkBLFWriter(tmp, compression_level=1)
        elif fmt == "mf4":
            writer = _BulkMF4Writer(tmp, start_epoch)
        elif fmt == "asc":
            writer = _StampedASCWriter(tmp, start_epoch)
        else:
            writer = can.Logger(tmp)
        if isinstance(writer, can.TRCWriter):
            # python-can writes the file's absolute path into the header: the temporary
            # name (with this process's id) in a directory renamed afterwards; the final
            # name keeps the header true and the same run's bytes the same
            writer.filepath = path.name
        try:
            if fmt in ("blf", "mf4"):
                writer.write_frames(times, ids, data)
            else:
                # Text writers format a frame as soon as they receive it and keep no
                # reference, so one Message is reused
                blob = np.ascontiguousarray(data).tobytes()
                payloads = [blob[i : i + 8] for i in range(0, len(blob), 8)]
                msg = can.Message(is_extended_id=False, dlc=8)
                receive = writer.on_message_received
                for ts_, id_, d in zip(times.tolist(), ids.tolist(), payloads, strict=True):
                    msg.timestamp, msg.arbitration_id, msg.data = ts_, id_, d
                    receive(msg)
            if status != "complete" and hasattr(writer, "log_event") and fmt in ("blf", "asc"):
                t_end = float(times[-1]) if len(times) else start_epoch
                writer.log_event(EARLY_END_EVENT.format(status=status), t_end)
        finally:
            writer.stop()
    return int(len(times))
