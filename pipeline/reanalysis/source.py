"""The log a reanalysis reads and its canonical channels on a uniform grid.

:func:`resolve_source` decides how a log is read (kind, signal map, DBC, run metadata);
:func:`build_grid` reads it (:func:`~scorpio.pipeline.logs.signal_map.load_channels`)
and aligns the channels onto a grid at the log's own rate (the median sample interval of
its IMU, :func:`median_period`: the controller's 5 ms for the project's logs) or at a
given ``--dt`` (:func:`~scorpio.pipeline.logs.align.align`); :func:`log_period` says
which.
"""

from __future__ import annotations

import io
import json
import math
import sys
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scorpio.data import SCORPIO_DBC, data_path
from scorpio.errors import ConfigError, LogFormatError
from scorpio.pipeline.logs.writers import DEFAULT_START_EPOCH

MAPS_DIR = data_path("signal_maps")
PERIOD_NS = 5_000_000
#: The project's bus sends a tick's frames 0 to 3.125 ms after the tick
#: (``GenMsgStartDelayTime``); frames up to this late count for the tick they belong to.
SCORPIO_CAN_TOLERANCE_NS = 4_000_000
#: IMU signals of the project's DBC: (channel, message, signal), for MCAP value recovery.
_IMU_SIGNALS = (("acc_x", "IMU_Accel", "ImuAccX"), ("acc_z", "IMU_Accel", "ImuAccZ"),
                ("gyro_y", "IMU_Gyro", "ImuGyroY"), ("gyro_z", "IMU_Gyro", "ImuGyroZ"))
#: Canonical channels read from a log (besides every ``ctl_*``).
USED_CHANNELS = frozenset({
    "acc_x", "acc_z", "acc_pitch", "gyro_x", "gyro_y", "gyro_z", "enc_left", "enc_right",
    "heading", "support",
    "v_target", "yaw_rate_target", "fallen", "theta", "omega", "theta_eq", "v",
    "ref_pitch", "ref_roll"})
CAN_SUFFIXES = (".blf", ".asc", ".log", ".trc", ".mf4", ".db")


@dataclass
class Source:
    """What a log is and how it is read (the choices are reported in ``metrics.json``).

    Attributes
    ----------
    path : Path
        The log file (or the run directory's ``timeseries.parquet``).
    kind : str
        ``"parquet"``, ``"mcap"``, ``"can"`` or ``"csv"``.
    project : bool
        A log the project wrote (run metadata found).
    signal_map, dbc : Path or None
        The map and DBC used.
    meta : dict
        The run's metadata (``run.json`` or the MCAP's ``scorpio.run``), or empty.
    notes : list of str
        Each choice made, in words.
    """

    path: Path
    kind: str
    project: bool = False
    signal_map: Path | None = None
    dbc: Path | None = None
    meta: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _mcap_meta(path: Path) -> dict:
    """The ``scorpio.run`` metadata record of an MCAP file (decoded), or empty."""
    try:
        from mcap.reader import make_reader

        with path.open("rb") as fh:
            for rec in make_reader(fh).iter_metadata():
                if rec.name == "scorpio.run":
                    out = {}
                    for k, v in rec.metadata.items():
                        try:
                            out[k] = json.loads(v)
                        except ValueError:
                            out[k] = v
                    return out
    except Exception:  # noqa: BLE001 - a damaged file: the reader reports it later
        return {}
    return {}


def log_damage(path: Path, signal_map: str | Path | None = None) -> str | None:
    """Where ``path`` is damaged, as its reader reports it (``read N frames up to
    WHERE``), or None for an intact file or one no reader takes. ``signal_map``: the
    map the log is read with (a ``csv`` map's table under any suffix is read as the map
    lays it out)."""
    from scorpio.errors import ScorpioError
    from scorpio.pipeline.logs.readers import open_log
    from scorpio.pipeline.logs.signal_map import load_signal_map, open_mapped

    try:
        reader = (open_log(path) if signal_map is None
                  else open_mapped(path, load_signal_map(signal_map)))
        with reader:
            for _ in reader:
                pass
    except ScorpioError:
        return None
    rep = reader.report
    return f"read {rep.frames_read} frames up to {rep.broke_at}" if rep.partial else None


def _run_json(directory: Path) -> dict:
    p = directory / "run.json"
    if not p.is_file():
        return {}
    try:
        meta = json.loads(p.read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(meta, dict):
        raise ConfigError(f"{p}: expected a JSON object, got {type(meta).__name__}")
    return meta


def resolve_source(log: str | Path, dbc: str | Path | None = None,
                   signal_map: str | Path | None = None) -> Source:
    """Decide how to read ``log`` (defaults by suffix and a ``run.json`` beside it).

    Raises
    ------
    ConfigError
        A foreign CAN log without ``--dbc`` / ``--signal-map``, or a missing file.
    """
    from scorpio.pipeline.logs.readers.can_text import is_can_csv
    from scorpio.pipeline.logs.readers.ros2 import is_ros2_mcap, is_rosbag_dir
    from scorpio.pipeline.logs.signal_map import resolve_map_path

    p = Path(log)
    sm = resolve_map_path(signal_map) if signal_map else None  # a file or a shipped name
    if sm is not None and p.is_file() and p.suffix.lower() not in (".parquet", ".mcap",
                                                                   ".db3"):
        from scorpio.pipeline.logs.signal_map import load_signal_map

        if load_signal_map(sm).source == "csv":
            # a table under any suffix (a robot's .dat, .txt, .tsv, .log): the map says
            # what it is (pipeline/logs/signal_map.py open_mapped)
            src = Source(p, "csv", bool(_run_json(p.parent)), sm, meta=_run_json(p.parent))
            src.notes.append(f"table ({p.suffix or 'no suffix'}): signal map {sm.name}")
            return src
    if is_rosbag_dir(p) or p.suffix.lower() == ".db3" or (
            p.suffix.lower() == ".mcap" and p.is_file() and is_ros2_mcap(p)):
        sm = sm or MAPS_DIR / "ros2_imu.toml"
        src = Source(p, "ros2", False, sm)
        src.notes.append(f"ROS 2 bag: signal map {sm.name}")
        return src
    if p.is_dir():
        if not (p / "timeseries.parquet").is_file():
            raise ConfigError(f"{p}: a directory but not a run directory "
                              "(no timeseries.parquet)")
        src = Source(p / "timeseries.parquet", "parquet", True, meta=_run_json(p))
        src.notes.append("run directory: read timeseries.parquet (exact values)")
        return src
    if not p.exists():
        raise LogFormatError(f"{p}: no such file")
    suffix = p.suffix.lower()
    meta = _run_json(p.parent)
    if suffix == ".parquet":
        src = Source(p, "parquet", True, meta=meta)
        src.notes.append("Parquet timeseries (docs/interfaces.md): read directly")
        return src
    if suffix == ".mcap":
        if not meta:
            meta = _mcap_meta(p)
        project = bool(meta)
        if sm is None:
            sm = MAPS_DIR / "scorpio_mcap.toml"
            src = Source(p, "mcap", project, sm, meta=meta)
            src.notes.append(f"MCAP: signal map {sm.name} (default for MCAP)")
        else:
            src = Source(p, "mcap", project, sm, meta=meta)
        return src
    # the format of a .csv is its header's (python-can's CAN CSV or a table), as the
    # reader registry decides it: a CAN CSV read as a table lost its frames and its
    # damage report (cut mid-line: "needs --signal-map", nothing analysed)
    if suffix in CAN_SUFFIXES or (suffix == ".csv" and p.is_file() and is_can_csv(p)):
        project = bool(meta) or (dbc is None and sm is None)
        d = Path(dbc) if dbc else None
        if d is None:
            if not project:
                raise ConfigError(f"{p}: a foreign CAN log needs --dbc (and --signal-map)")
            d = SCORPIO_DBC
        if sm is None:
            if d.resolve() != SCORPIO_DBC.resolve():
                raise ConfigError(f"{p}: --dbc {d} needs --signal-map (which DBC signal "
                                  "is which channel)")
            sm = MAPS_DIR / "scorpio.toml"
        src = Source(p, "can", project and d.resolve() == SCORPIO_DBC.resolve(), sm, d,
                     meta=meta)
        src.notes.append(f"CAN log: DBC {d.name}, signal map {sm.name}"
                         + (" (run.json beside it)" if meta else
                            " (default: no --dbc given, taken as the project's bus)"
                            if dbc is None else ""))
        return src
    if suffix == ".csv":
        src = Source(p, "csv", bool(meta), sm, meta=meta)
        src.notes.append("CSV table: " + (f"signal map {sm.name}" if sm else
                                          "canonical column names (identity map)"))
        return src
    raise LogFormatError(f"{p}: unknown log suffix {p.suffix!r} (expected a run "
                         "directory, .parquet, .mcap, .csv or a CAN log "
                         f"{' '.join(CAN_SUFFIXES)}; a table under another suffix needs "
                         "--signal-map with source = \"csv\": see docs/logs_reading.md)")


# ---------------------------------------------------------------------------- memory


def release_memory() -> None:
    """Give the C heap's free pages back to the system (glibc ``malloc_trim``; nothing
    elsewhere).

    Why: a stage of an hour's reanalysis frees hundreds of MB of arrays and Python
    floats that the heap keeps (fragmented by what is still alive), so the next stage's
    arrays come on top of them: ~200 MB of the peak resident memory. Called between
    the stages; costs a few ms.
    """
    global _TRIM
    if _TRIM is None:
        _TRIM = False
        if sys.platform.startswith("linux"):
            try:
                import ctypes

                _TRIM = ctypes.CDLL("libc.so.6").malloc_trim
            except (OSError, AttributeError):  # not glibc
                _TRIM = False
    if _TRIM:
        _TRIM(0)


_TRIM: Any = None


# ---------------------------------------------------------------------------- grid


@dataclass
class Grid:
    """Canonical channels on the grid and what reading them found.

    Attributes
    ----------
    frame : DataFrame
        ``timestamp_ns``, ``t`` and one column per channel.
    fresh : dict of str to ndarray of bool
        Per online (``ctl_*``) channel: grid points holding a new sample (the CAN log's
        10 ms telemetry is held in between).
    read : dict
        The reader's report (``partial``, ``broke_at``, frames read / dropped).
    align : dict
        The alignment report (gaps, duplicates, alive counters), or empty.
    notes : list of str
    period_ns : int
        The grid's period, ns (:func:`log_period`).
    period_from : str
        Where it came from, in words ("median sample interval of gyro_y: 2.000 ms",
        "--dt 0.004").
    """

    frame: pd.DataFrame
    fresh: dict[str, np.ndarray] = field(default_factory=dict)
    read: dict = field(default_factory=dict)
    align: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    period_ns: int = PERIOD_NS
    period_from: str = "the controller's 5 ms"

    @property
    def dt(self) -> float:
        """The grid's period, s."""
        return self.period_ns / 1e9


#: The channels whose median sample interval is the log's rate, in order of preference
#: (the gyro first: the attitude filter integrates it).
RATE_CHANNELS = ("gyro_y", "acc_x", "acc_z", "acc_pitch")
#: A ``--dt`` more than this factor away from the log's own rate is refused (a typo: a
#: grid that holds each sample 10 times, or drops 9 of 10).
MAX_DT_FACTOR = 10.0


def median_period(channels: Mapping[str, tuple[np.ndarray, Any]]
                  ) -> tuple[int, str] | None:
    """The log's own rate: the median sample interval of its first IMU channel
    (:data:`RATE_CHANNELS`), ns, rounded to the microsecond (why: timestamps kept as
    float seconds since the epoch carry ~0.2 µs of rounding noise, and a 2.000 ms loop
    must give a 2 ms grid, not 1.9999998 ms; a 333 Hz one keeps its 3.003 ms), and in
    words. None: no IMU channel with two distinct sample times."""
    for name in RATE_CHANNELS:
        if name not in channels:
            continue
        t = np.asarray(channels[name][0], np.int64)
        if t.size < 2:
            continue
        d = np.diff(np.sort(t))
        d = d[d > 0]  # duplicated stamps are no interval
        if not d.size:
            continue
        ns = int(round(float(np.median(d)), -3))
        if ns <= 0:  # under 0.5 µs: no rate a grid can take (check_period's floor)
            continue
        return ns, f"median sample interval of {name}: {ns / 1e6:.3f} ms"
    return None


def check_period(period_s: float, own_ns: int | None, what: str) -> int:
    """``--dt`` (s) as a grid period in ns, checked: > 0, and within
    :data:`MAX_DT_FACTOR` of the log's own rate ``own_ns`` where known.

    Raises
    ------
    ConfigError
        One line naming the value (exit 2).
    """
    if not (isinstance(period_s, int | float) and math.isfinite(period_s) and period_s > 0):
        raise ConfigError(f"--dt {period_s!r}: the grid's period must be a number of "
                          "seconds > 0")
    ns = int(round(period_s * 1e9))
    if ns < 1000:
        raise ConfigError(f"--dt {period_s:g}: under 1 µs, no log's rate")
    if own_ns is not None and not (own_ns / MAX_DT_FACTOR <= ns <= own_ns * MAX_DT_FACTOR):
        raise ConfigError(f"--dt {period_s:g}: {what} samples every {own_ns / 1e6:.3g} ms; "
                          f"a grid more than {MAX_DT_FACTOR:g}x finer or coarser is refused")
    return ns


def log_period(grid: Grid) -> tuple[float, str]:
    """The period the grid was built at, s, and where it came from, in words:
    ``(0.002, "median sample interval of gyro_y: 2.000 ms")`` for a log's own rate,
    ``(0.004, "--dt 0.004")`` for one given to :func:`build_grid`."""
    return grid.period_ns / 1e9, grid.period_from


def _identity_csv_map(path: Path) -> Any:
    from scorpio.pipeline.logs.readers import open_log
    from scorpio.pipeline.logs.signal_map import CANONICAL, UNITS, ChannelSpec, SignalMap

    # the reader refuses an empty, binary or non-table file with one line (pandas raised
    # EmptyDataError); only the first line is parsed, whatever the file's size
    with open_log(path):
        pass
    with open(path, "rb") as fh:
        first = fh.readline(1 << 16)
    head = pd.read_csv(io.BytesIO(first), nrows=0).columns
    chans = {}
    for c in head:
        if c in CANONICAL or c.startswith("ctl_"):
            unit = CANONICAL.get(c, "1")
            chans[c] = ChannelSpec(c, "", c, unit, UNITS[unit][1], 0.0)
    if not {"acc_x", "acc_z", "gyro_y"} <= set(chans):
        raise ConfigError(f"{path}: a CSV table needs --signal-map, or columns named "
                          "acc_x, acc_z, gyro_y (SI units)")
    return SignalMap(str(path), "identity", "csv", "canonical columns", chans)


def _fresh(ts: np.ndarray, grid: np.ndarray, tol: int) -> np.ndarray:
    ts = np.sort(np.asarray(ts, np.int64))
    idx = np.searchsorted(ts, grid + tol, side="right") - 1
    out = idx >= 0
    out[1:] &= idx[1:] != idx[:-1]
    return out


def _snap_imu(frame: pd.DataFrame, notes: list[str]) -> None:
    """Restore the exact IMU doubles of a project MCAP (15 significant digits).

    The FMU quantises the IMU to the 16-bit grid of ``data/scorpio.dbc``; when every
    sample of a channel lies within 1e-13 (relative) of that grid, the nearest grid value
    ``round(v / scale) * scale`` (the decoder's expression) is the exact logged double.
    """
    from scorpio.pipeline.logs.decode import load_dbc

    db = load_dbc(SCORPIO_DBC)
    for ch, msg, sig in _IMU_SIGNALS:
        if ch not in frame:
            continue
        scale = db.get_message_by_name(msg).get_signal_by_name(sig).scale
        v = frame[ch].to_numpy()
        ok = np.isfinite(v)
        snapped = np.round(v / scale) * scale
        err = np.abs(snapped[ok] - v[ok])
        if err.size and np.all(err <= 1e-13 * np.maximum(np.abs(v[ok]), scale)):
            frame[ch] = np.where(ok, snapped, v)
            notes.append(f"{ch}: MCAP values snapped to the DBC's 16-bit grid "
                         f"(max change {err.max():.1e}): the exact logged doubles")
        else:
            notes.append(f"{ch}: not on the DBC grid (noise off?), MCAP values used as read")


def build_grid(src: Source, progress: Callable[[int], None] | None = None,
               map_overrides: dict[str, Any] | None = None,
               channels: Collection[str] | None = None,
               period_ns: int | None = None) -> Grid:
    """Read the log of ``src`` and put its canonical channels on a uniform grid.

    ``map_overrides``: ``--set map.…`` assignments for the signal map
    (:func:`~scorpio.pipeline.logs.signal_map.apply_overrides`). ``channels``: the
    canonical channels to keep (default: those the reanalysis uses and every ``ctl_*``;
    ``scorpio identify`` asks for the motor currents too). ``period_ns``: the grid's
    period, ns (``--dt``, checked against the log's rate by :func:`check_period`); None:
    the log's own rate, :func:`median_period` of its IMU channels (5 ms for the
    project's logs, whose samples sit on the controller's grid: today's grid, bit for
    bit). The period used and its origin are ``Grid.period_ns`` / ``Grid.period_from``
    (:func:`log_period`).

    Raises
    ------
    ConfigError
        ``period_ns`` ≤ 0 or more than :data:`MAX_DT_FACTOR` away from the log's rate.
    """
    if period_ns is not None and period_ns <= 0:
        raise ConfigError(f"{src.path}: grid period {period_ns} ns: must be > 0")
    from scorpio.pipeline.logs.align import DEFAULT_TOLERANCE_NS, align
    from scorpio.pipeline.logs.signal_map import load_channels

    if src.kind == "parquet":
        try:
            ts = pd.read_parquet(src.path)
        except Exception as exc:  # noqa: BLE001 - pyarrow raises many types
            raise LogFormatError(f"{src.path}: not a readable Parquet file "
                                 f"({type(exc).__name__})") from None
        if "t" not in ts or "acc_x" not in ts:
            raise LogFormatError(f"{src.path}: not a run timeseries (no 't', 'acc_x')")
        start = float(src.meta.get("start_epoch", DEFAULT_START_EPOCH))
        frame = ts.copy()
        frame.insert(0, "timestamp_ns",
                     int(round(start * 1e9)) + np.round(ts["t"].to_numpy() * 1e9)
                     .astype(np.int64))
        for c in frame.columns:
            if frame[c].dtype == bool:
                frame[c] = frame[c].astype(np.float64)
        size = src.path.stat().st_size
        read = {"format": "parquet", "frames_read": len(ts), "partial": False,
                "file_size": size, "broke_at": None}
        stamps = frame["timestamp_ns"].to_numpy()
        own = median_period({"gyro_y": (stamps, None)})
        own_ns = own[0] if own else None
        how = (f"median sample interval of the timeseries: {own_ns / 1e6:.3f} ms"
               if own_ns else f"the controller's {PERIOD_NS / 1e6:g} ms (one sample)")
        if period_ns is None or period_ns == own_ns:
            return Grid(frame, read=read, period_ns=own_ns or PERIOD_NS,
                        period_from=how if period_ns is None
                        else f"--dt {period_ns / 1e9:g}")
        from scorpio.pipeline.logs.align import align

        check_period(period_ns / 1e9, own_ns, str(src.path))
        cols = {c: (stamps, frame[c].to_numpy(dtype=np.float64)) for c in frame.columns
                if c not in ("timestamp_ns", "t")}
        out, rep = align(cols, period_ns=period_ns, consume=True)
        return Grid(out, read=read, align=rep.to_dict(), period_ns=period_ns,
                    period_from=f"--dt {period_ns / 1e9:g}")
    from scorpio.pipeline.logs.signal_map import load_signal_map

    smap: Any = src.signal_map
    if src.kind == "csv" and smap is None:
        smap = _identity_csv_map(src.path)
    elif smap is not None:
        smap = load_signal_map(smap, map_overrides)
    # only the channels asked for (memory: an hour is 720,000 ticks), and those the
    # derived ones among them read
    smap.select(lambda k: (k in channels if channels is not None
                           else k in USED_CHANNELS or k.startswith("ctl_")))
    data = load_channels(src.path, smap, dbc=src.dbc, progress=progress)
    tol = (SCORPIO_CAN_TOLERANCE_NS if (src.kind == "can" and src.project)
           else DEFAULT_TOLERANCE_NS)
    alive = {k: (t, c, smap.alive[k].modulo) for k, (t, c) in data.alive.items()}
    unknown = (data.decode_stats or {}).get("unknown_ids")
    # the ctl_* channels' sample times, for their freshness on the grid below; the
    # samples themselves are consumed by align (freed channel by channel)
    times = {k: t for k, (t, _) in data.channels.items() if k.startswith("ctl_")}
    release_memory()  # what reading and decoding freed, before the grid is built
    own = median_period(data.channels)
    if period_ns is not None:
        check_period(period_ns / 1e9, own[0] if own else None, str(src.path))
        period, how = period_ns, f"--dt {period_ns / 1e9:g}"
    elif own is not None:
        period, how = own
    else:  # no IMU channel: the reanalysis refuses the log, naming what is missing
        period, how = PERIOD_NS, f"the controller's {PERIOD_NS / 1e6:g} ms (no IMU channel)"
    frame, rep = align(data.channels, period_ns=period, alive=alive,
                       unknown_ids=unknown, tolerance_ns=tol, consume=True)
    g = Grid(frame, read=data.read_report.to_dict(), align=rep.to_dict(),
             period_ns=period, period_from=how)
    if tol != DEFAULT_TOLERANCE_NS:
        g.notes.append(f"aligned with a {tol / 1e6:g} ms tolerance: the project's bus "
                       "sends each tick's frames up to 3.125 ms after the tick")
    grid = frame["timestamp_ns"].to_numpy()
    for name, t in times.items():
        g.fresh[name] = _fresh(t, grid, tol)
    if src.kind == "mcap" and src.project:
        _snap_imu(frame, g.notes)
    del data, alive
    release_memory()
    return g


# -------------------------------------------------------------------------- events


def _mcap_events(path: Path) -> list[tuple[int, dict]] | None:
    """The ``/events`` messages of an MCAP file as (log time in ns, decoded JSON), or None
    when the file has no such channel or cannot be read to its end (then the run
    metadata's list, the same events, is used)."""
    try:
        from mcap.reader import make_reader

        with path.open("rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is None or not any(c.topic == "/events"
                                          for c in summary.channels.values()):
                return None
            # the chunk indexes name their channels: only the chunks with an event are read
            out = [(int(msg.log_time), json.loads(msg.data))
                   for _, _, msg in reader.iter_messages(topics=["/events"])]
    except Exception:  # noqa: BLE001 - a damaged file: its reader reports it elsewhere
        return None
    return [(t, e) for t, e in out if isinstance(e, dict)]


def log_events(src: Source, frame: pd.DataFrame) -> tuple[list[dict], str]:
    """The run's events (release, push, payload, remote; ``pipeline/sim/scenario.py``
    ``profiles``) on the time axis of the reanalysis frame, and where they came from.

    Only the project's own logs have events: an MCAP's ``/events`` channel (log times),
    else the run metadata's ``events`` (``run.json`` beside the log, or the MCAP's
    ``scorpio.run`` record; scenario times, placed on the log by its ``start_epoch``).
    A foreign log has none.

    Parameters
    ----------
    src : Source
    frame : DataFrame
        The grid (``timestamp_ns``: absolute log time in ns, ``t``: s).

    Returns
    -------
    events : list of dict
        Each scenario event's fields, with ``t`` (s) on the frame's ``t`` axis and
        ``t_scenario`` (s) the scenario's own time (equal for a log that starts at the
        scenario's t = 0), in time order.
    origin : str
        The source, in words (reported in ``metrics.json`` ``choices``).
    """
    from scorpio.pipeline.logs.writers import DEFAULT_START_EPOCH

    if not src.project or len(frame) == 0:
        return [], "none: not the project's own log (no scenario events)"
    ns0 = int(frame["timestamp_ns"].iloc[0])
    t0 = float(frame["t"].iloc[0])
    found: list[tuple[float, dict]] = []
    origin = ""
    if src.kind == "mcap":
        evs = _mcap_events(src.path)
        if evs is not None:
            origin = "the log's /events channel"
            found = [((lt - ns0) / 1e9 + t0, e) for lt, e in evs]
    if not origin:
        listed = src.meta.get("events")
        if not isinstance(listed, list):
            return [], "none: the run metadata lists no events"
        origin = ("run.json beside the log" if (src.path.parent / "run.json").is_file()
                  else "the MCAP's scorpio.run metadata")
        try:
            epoch_ns = int(round(float(src.meta.get("start_epoch", DEFAULT_START_EPOCH))
                                 * 1e9))
        except (TypeError, ValueError):
            raise ConfigError(f"{src.path}: run metadata 'start_epoch' is not a number: "
                              f"{src.meta.get('start_epoch')!r}") from None
        scen = src.meta.get("scenario")
        dur = scen.get("duration") if isinstance(scen, dict) else None
        dur_ns = int(float(dur) * 1e9) if isinstance(dur, int | float) else \
            int(frame["timestamp_ns"].iloc[-1]) - ns0
        # the log's clock: the run's wall clock (scenario t = 0 at start_epoch: the
        # writers' logs), or the scenario time itself (a CSV export with a t column);
        # in integer ns first, so that a log starting at its origin puts an event at
        # exactly its t
        if -PERIOD_NS <= ns0 - epoch_ns <= dur_ns:
            origin_ns = epoch_ns
        elif -PERIOD_NS <= ns0 <= dur_ns:
            origin_ns, origin = 0, origin + " (the log's clock: scenario time)"
        else:
            return [], (f"none placed: the log's clock (first sample {ns0} ns) is neither "
                        f"the run's start_epoch nor its scenario time ({origin})")
        shift = t0 - (ns0 - origin_ns) / 1e9
        found = [(float(e["t"]) + shift, e) for e in listed
                 if isinstance(e, dict) and isinstance(e.get("t"), int | float)]
    out = []
    for t, e in sorted(found, key=lambda x: x[0]):
        ev = dict(e)
        ev["t_scenario"] = float(e["t"]) if isinstance(e.get("t"), int | float) else None
        ev["t"] = float(t)
        out.append(ev)
    return out, origin
