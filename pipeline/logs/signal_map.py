"""Signal maps: which DBC signal, MCAP field or CSV column is which canonical channel.

A signal map is a TOML file under ``data/signal_maps/`` (format in
``docs/logs_reading.md``)::

    [map]
    name = "css_gnss_imu"
    source = "can"              # one of SOURCES: "can" | "mcap" | "csv" | "ros2"

    [channels.acc_x]
    message = "gnss_imu"        # CAN: DBC message name (or "0x9")
    signal = "AccelerationX"    #      and signal
    unit = "m/s^2"              # the source's unit; converted to the channel's unit
    sign = 1                    # axis sign (+1 / -1), applied after the conversion

    [alive.gnss_imu]            # optional alive counter of a message (dropped frames)
    signal = "Counter"
    modulo = 16

MCAP and ROS 2 channels name ``topic`` and ``field`` (dotted for nested fields), CSV
channels ``column`` (the whole header, ``"Gyroscope Y (deg/s)"``, or the name before its
unit, ``"Gyroscope Y"``). A CSV map may name its time column, its unit, the separator
and the header line in ``[map]`` (``time_column``, ``time_unit``, ``separator``,
``header_row``); a channel without ``unit`` takes it from a ``Name (unit)`` header (CSV) or
is SI (ROS 2, REP 103). Every channel's unit is converted to the canonical unit of the channel
(:data:`CANONICAL`), e.g. deg/s -> rad/s, g -> m/s², deg -> rad. A map that names a
message, signal, topic, field or column that does not exist is a one-line
:class:`~scorpio.errors.ConfigError` naming it (:meth:`SignalMap.check_dbc`,
:meth:`SignalMap.check_tables`, and :func:`load_channels` when the log is read).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.config import Field, load_toml, validate
from scorpio.errors import ConfigError
from scorpio.pipeline.logs.readers.base import DEFAULT_CHUNK_FRAMES, ReadReport, open_log
from scorpio.pipeline.logs.readers.csv_table import MAX_HEADER_ROW, TIME_UNITS, split_unit

#: Bounds of a signal map (``docs/logs_reading.md``): its file size, its channels and
#: alive counters. The shipped maps are 2-3 KiB with at most ~30 channels, 1,000
#: channels with notes fit in ~150 KiB; past these it is not a signal map (100,000
#: ``ctl_*`` channels made a grid of 100,000 columns: 24 GB). The size bounds the time
#: tomllib takes before the channels can be counted (~8,000 tables in 256 KiB: ~1 s).
MAX_MAP_BYTES = 1 << 18
MAX_CHANNELS = 1000

#: Canonical channels and their units (``docs/interfaces.md``); ``ctl_*`` channels
#: (online estimates) keep their unit (``unit = "1"`` or the canonical one of the
#: quantity they estimate) and are accepted by prefix.
CANONICAL: dict[str, str] = {
    # sensors
    "acc_x": "m/s^2", "acc_y": "m/s^2", "acc_z": "m/s^2",
    "gyro_x": "rad/s", "gyro_y": "rad/s", "gyro_z": "rad/s",
    "enc_left": "counts", "enc_right": "counts", "heading": "rad",
    "i_left": "A", "i_right": "A", "i_ref_left": "A", "i_ref_right": "A",
    # truth (simulated logs)
    "x": "m", "v": "m/s", "theta": "rad", "omega": "rad/s", "yaw": "rad",
    "yaw_rate": "rad/s", "theta_eq": "rad", "u_left": "V", "u_right": "V",
    "fallen": "1", "support": "1", "F_push": "N", "payload_mass": "kg",
    "v_target": "m/s", "yaw_rate_target": "rad/s",
    # a recorded device's own attitude, as a reference
    "ref_pitch": "rad", "ref_roll": "rad", "ref_heading": "rad",
}

#: The kinds of log a signal map can describe (``[map] source``): the one list the
#: CLI, its help and the docs use.
SOURCES: dict[str, str] = {
    "can": "CAN log decoded with a DBC: message + signal",
    "mcap": "MCAP with JSON messages (the project's own): topic + field",
    "csv": "CSV table: column (time column named in [map] or found by name)",
    "ros2": "ROS 2 bag (rosbag2 directory, .mcap or .db3, CDR): topic + field",
}

#: Source unit -> (canonical unit, factor): the one unit table of signal maps and of
#: ``Name (unit)`` CSV headers (spellings of the same unit are separate entries).
UNITS: dict[str, tuple[str, float]] = {
    "m/s^2": ("m/s^2", 1.0), "m/s2": ("m/s^2", 1.0), "m/s²": ("m/s^2", 1.0),
    "g": ("m/s^2", 9.80665), "mg": ("m/s^2", 9.80665e-3),
    "rad/s": ("rad/s", 1.0), "deg/s": ("rad/s", math.pi / 180), "dps": ("rad/s", math.pi / 180),
    "°/s": ("rad/s", math.pi / 180),
    "rpm": ("rad/s", 2 * math.pi / 60), "mrad/s": ("rad/s", 1e-3),
    "rad": ("rad", 1.0), "deg": ("rad", math.pi / 180), "°": ("rad", math.pi / 180),
    "mrad": ("rad", 1e-3),
    "counts": ("counts", 1.0), "count": ("counts", 1.0),
    "A": ("A", 1.0), "mA": ("A", 1e-3),
    "m": ("m", 1.0), "mm": ("m", 1e-3), "cm": ("m", 1e-2),
    "m/s": ("m/s", 1.0), "km/h": ("m/s", 1 / 3.6), "mm/s": ("m/s", 1e-3),
    "V": ("V", 1.0), "mV": ("V", 1e-3), "N": ("N", 1.0), "kg": ("kg", 1.0), "1": ("1", 1.0),
}

_MAP_SCHEMA = {
    "name": Field(str, doc="name of the map"),
    "description": Field(str, default="", doc="what the map is for"),
    "source": Field(str, choices=tuple(SOURCES), doc="kind of log"),
    "dbc": Field(str, default="", doc="the DBC the map was written for (information)"),
    "time_column": Field(str, default="", doc="CSV: the time column (default: by name)"),
    "time_unit": Field(str, default="", choices=("", *TIME_UNITS),
                       doc="CSV: unit of the time column (default: from its name)"),
    "separator": Field(str, default=",", doc="CSV: field separator (one character)"),
    "header_row": Field(int, default=1, min=1, max=MAX_HEADER_ROW,
                        doc="CSV: line number of the header"),
}
_CHANNEL_SCHEMA = {
    "message": Field(str, default="", doc="CAN: DBC message name or frame ID ('0x9')"),
    "signal": Field(str, default="", doc="CAN: DBC signal name"),
    "topic": Field(str, default="", doc="MCAP: topic"),
    "field": Field(str, default="", doc="MCAP: field (dotted for nested)"),
    "column": Field(str, default="", doc="CSV: column"),
    "unit": Field(str, default="", choices=("", *UNITS),
                  doc="unit of the source value (default: CSV header's, ROS 2: SI)"),
    "optional": Field(bool, default=False, doc="skip the channel if the log lacks it"),
    "sign": Field(int, default=1, choices=(1, -1), doc="axis sign, after conversion"),
    "scale": Field(float, default=1.0, doc="extra factor (e.g. counts per tick)"),
    "offset": Field(float, default=0.0, doc="added after conversion, canonical unit"),
    "unwrap": Field(int, default=0, min=0, doc="modulus of a wrapping counter (0: none)"),
    "note": Field(str, default="", doc="why this mapping"),
}
_ALIVE_SCHEMA = {
    "signal": Field(str, doc="the counter signal (CAN) or field (MCAP) / column (CSV)"),
    "modulo": Field(int, min=2, doc="the counter wraps at this value"),
}


@dataclass(frozen=True)
class ChannelSpec:
    """Where one canonical channel comes from and how it is converted."""

    name: str
    source: str   # message name / frame ID (CAN), topic (MCAP), file stem or "" (CSV)
    field: str    # signal (CAN), field (MCAP), column (CSV)
    unit: str
    factor: float  # unit factor * scale * sign
    offset: float
    unwrap: int = 0  # modulus of a wrapping source counter, 0 if none
    optional: bool = False  # the log may lack it (e.g. wheel joints of a ROS 2 bag)

    def convert(self, values: np.ndarray) -> np.ndarray:
        """Source values to the canonical unit (float64; unwrapping is done later)."""
        if self.unwrap:
            return np.asarray(values, dtype=np.float64)
        out = np.asarray(values, dtype=np.float64) * self.factor
        return out + self.offset if self.offset else out


@dataclass(frozen=True)
class AliveSpec:
    """An alive (rolling) counter of a message, to count dropped frames."""

    source: str
    field: str
    modulo: int


@dataclass
class SignalMap:
    """A validated signal map."""

    path: str
    name: str
    source: str
    description: str
    channels: dict[str, ChannelSpec]
    alive: dict[str, AliveSpec] = field(default_factory=dict)
    #: CSV reading options of ``[map]`` (time_column, time_unit, separator, header_row).
    csv: dict[str, Any] = field(default_factory=dict)

    def sources(self) -> set[str]:
        """The messages (CAN) or topics (MCAP) the map reads."""
        out = {c.source for c in self.channels.values()}
        out |= {a.source for a in self.alive.values()}
        return out

    def check_dbc(self, db: Any) -> None:
        """Raise :class:`ConfigError` naming the first message or signal the DBC lacks."""
        for spec in [*self.channels.values(), *self.alive.values()]:
            msgs = _find_messages(db, spec.source)
            what = spec.name if isinstance(spec, ChannelSpec) else f"alive.{spec.source}"
            if not msgs:
                raise ConfigError(f"{self.path}: channel '{what}': message "
                                  f"{spec.source!r} is not in the DBC")
            for m in msgs:
                if spec.field not in {s.name for s in m.signals}:
                    raise ConfigError(f"{self.path}: channel '{what}': signal "
                                      f"{spec.field!r} is not in message {m.name!r} "
                                      f"(0x{m.frame_id:X}) of the DBC")

    def check_tables(self, fields: dict[str, set[str]]) -> None:
        """Raise :class:`ConfigError` naming the first topic/field/column not in the log.

        ``fields`` maps each topic (MCAP) or the CSV stem to its column names.
        """
        for spec in [*self.channels.values(), *self.alive.values()]:
            what = spec.name if isinstance(spec, ChannelSpec) else f"alive.{spec.source}"
            if isinstance(spec, ChannelSpec) and spec.optional:
                continue
            if self.source == "csv":
                cols = set().union(*fields.values()) if fields else set()
                if find_column(spec.field, cols) is None:
                    raise ConfigError(f"{self.path}: channel '{what}': column "
                                      f"{spec.field!r} is not in the log")
                continue
            if spec.source not in fields:
                raise ConfigError(f"{self.path}: channel '{what}': topic {spec.source!r} "
                                  "is not in the log")
            if spec.field not in fields[spec.source]:
                raise ConfigError(f"{self.path}: channel '{what}': field {spec.field!r} "
                                  f"is not in topic {spec.source!r}")


def _find_messages(db: Any, ref: str) -> list[Any]:
    if ref.lower().startswith("0x"):
        try:
            fid = int(ref, 16)
        except ValueError:
            return []
        return [m for m in db.messages if m.frame_id == fid]
    return [m for m in db.messages if m.name == ref]


def find_column(name: str, columns: Any) -> str | None:
    """The column ``name`` names: itself, or a ``name (unit)`` header of the table."""
    if name in columns:
        return name
    for col in columns:
        if split_unit(col)[0] == name:
            return col
    return None


def resolve_map_path(ref: str | Path) -> Path:
    """A map file, or the name of a shipped map (``ros2_imu`` -> data/signal_maps/)."""
    p = Path(ref)
    if p.is_file() or p.suffix or len(p.parts) > 1:
        return p
    from scorpio.data import data_path

    shipped = data_path("signal_maps") / f"{p.name}.toml"
    return shipped if shipped.is_file() else p


def apply_overrides(raw: dict, overrides: dict[str, Any], src: str) -> None:
    """Apply ``--set map.…`` overrides (without the ``map.`` prefix) to a map's raw TOML.

    - ``CHANNEL.KEY=VALUE``: a key of a channel (``gyro_y.field=angular_velocity.x``);
    - ``topic.OLD=NEW``: every channel reading topic ``OLD`` reads ``NEW``
      (``topic./imu/data=/robot/imu``);
    - ``KEY=VALUE``: a key of ``[map]`` (``time_column="Zeit (s)"``, ``separator=";"``).

    The values are validated afterwards like the file's own.
    """
    chans = raw.setdefault("channels", {})
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        if head == "topic" and rest:
            hits = [c for c in chans.values() if isinstance(c, dict) and c.get("topic") == rest]
            if not hits:
                raise ConfigError(f"--set map.{key}: no channel of {src} reads topic {rest!r}")
            for c in hits:
                c["topic"] = value
        elif rest:
            if head not in chans and head not in CANONICAL and not head.startswith("ctl_"):
                raise ConfigError(f"--set map.{key}: {head!r} is not a channel of {src} "
                                  f"(channels: {', '.join(chans)})")
            if "." in rest:
                raise ConfigError(f"--set map.{key}: expected map.CHANNEL.KEY")
            chans.setdefault(head, {})[rest] = value
        else:
            raw.setdefault("map", {})[head] = value


def load_signal_map(path: str | Path, overrides: dict[str, Any] | None = None) -> SignalMap:
    """Load and validate a signal map TOML file (or a shipped map by name).

    ``overrides`` are ``--set map.…`` assignments without the prefix
    (:func:`apply_overrides`).

    Raises
    ------
    ConfigError
        Unknown or missing key, unknown channel or unit, a unit that does not fit
        the channel (one line naming the file and the key).
    """
    p = resolve_map_path(path)
    src = str(p)
    try:
        size = p.stat().st_size
    except OSError:
        size = 0  # missing or unreadable: load_toml says so in one line
    if size > MAX_MAP_BYTES:
        raise ConfigError(f"{src}: {size} bytes, larger than {MAX_MAP_BYTES // 1024} KiB: "
                          "not a signal map")
    raw = load_toml(p)
    if overrides:
        apply_overrides(raw, dict(overrides), src)
    for key in raw:
        if key not in ("map", "channels", "alive"):
            raise ConfigError(f"{src}: unknown key '{key}' (allowed: alive, channels, map)")
    head = validate(raw.get("map", {}), _MAP_SCHEMA, src, "map.")
    kind = head["source"]
    chans_raw = raw.get("channels", {})
    if not isinstance(chans_raw, dict) or not chans_raw:
        raise ConfigError(f"{src}: key 'channels': missing, expected a table of channels")
    for key, table in (("channels", chans_raw), ("alive", raw.get("alive", {}))):
        if isinstance(table, dict) and len(table) > MAX_CHANNELS:
            raise ConfigError(f"{src}: key '{key}': {len(table)} entries, more than "
                              f"{MAX_CHANNELS}")
    sep = head["separator"]
    if len(sep) != 1 or sep in "\"'\r\n\x00.+-" or sep.isalnum() or not (
            sep.isprintable() or sep == "\t"):
        raise ConfigError(f"{src}: key 'map.separator': expected one character that is "
                          f"not a quote, a newline, a letter, a digit or '.+-', got {sep!r}")
    channels: dict[str, ChannelSpec] = {}
    for name, body in chans_raw.items():
        prefix = f"channels.{name}."
        c = validate(body, _CHANNEL_SCHEMA, src, prefix)
        canonical = CANONICAL.get(name)
        if canonical is None and not name.startswith("ctl_"):
            raise ConfigError(f"{src}: key 'channels.{name}': not a canonical channel "
                              f"(expected one of {', '.join(CANONICAL)} or ctl_*)")
        unit = c["unit"]
        if not unit and kind == "ros2":
            unit = canonical or "1"  # ROS messages are SI (REP 103)
        if not unit and kind != "csv":
            raise ConfigError(f"{src}: key '{prefix}unit': missing, expected one of "
                              f"{', '.join(UNITS)}")
        factor = 1.0
        if unit:  # CSV without unit: taken from the column's "Name (unit)" header
            target, factor = UNITS[unit]
            if canonical is not None and target != canonical:
                raise ConfigError(f"{src}: key '{prefix}unit': {unit!r} cannot be "
                                  f"converted to {canonical} (channel {name})")
        source, fld = _source_field(c, kind, src, prefix)
        channels[name] = ChannelSpec(name, source, fld, unit,
                                     factor * c["scale"] * c["sign"], c["offset"],
                                     c["unwrap"], c["optional"])
    alive: dict[str, AliveSpec] = {}
    alive_raw = raw.get("alive", {})
    if not isinstance(alive_raw, dict):
        raise ConfigError(f"{src}: key 'alive': expected a table")
    for source, body in alive_raw.items():
        a = validate(body, _ALIVE_SCHEMA, src, f"alive.{source}.")
        alive[source] = AliveSpec(source, a["signal"], a["modulo"])
    csv_opts = {k: head[k] for k in ("time_column", "time_unit", "separator", "header_row")
                if head[k] != _MAP_SCHEMA[k].default}
    if csv_opts and kind != "csv":
        raise ConfigError(f"{src}: key 'map.{next(iter(csv_opts))}': only for a 'csv' map")
    return SignalMap(src, head["name"], kind, head["description"], channels, alive,
                     csv_opts)


def _source_field(c: dict, kind: str, src: str, prefix: str) -> tuple[str, str]:
    need = {"can": ("message", "signal"), "mcap": ("topic", "field"), "csv": ("column",),
            "ros2": ("topic", "field")}[kind]
    other = {"message", "signal", "topic", "field", "column"} - set(need)
    for k in need:
        if not c[k]:
            raise ConfigError(f"{src}: key '{prefix}{k}': missing, expected a string "
                              f"(map source is {kind!r})")
    for k in other:
        if c[k]:
            raise ConfigError(f"{src}: key '{prefix}{k}': not used by a {kind!r} map")
    if kind == "csv":
        return "", c["column"]
    return (c["message"], c["signal"]) if kind == "can" else (c["topic"], c["field"])


# ------------------------------------------------------------------------ extraction


@dataclass
class ChannelData:
    """Canonical channels read from a log, not yet resampled.

    Attributes
    ----------
    channels : dict of str to (timestamps_ns, values)
        Each canonical channel's own sample times (int64 ns) and values (float64,
        canonical unit), in file order (alignment sorts and checks them).
    alive : dict of str to (timestamps_ns, counter)
        Alive counters by message/topic.
    read_report : ReadReport
        The reader's report.
    decode_stats : dict or None
        The decoder's counts (CAN logs): frames, per-ID decoded, unknown IDs.
    """

    channels: dict[str, tuple[np.ndarray, np.ndarray]]
    alive: dict[str, tuple[np.ndarray, np.ndarray]]
    read_report: ReadReport
    decode_stats: dict | None = None


def load_channels(log: str | Path, signal_map: SignalMap | str | Path,
                  dbc: str | Path | Any | None = None,
                  chunk_frames: int = DEFAULT_CHUNK_FRAMES,
                  progress: Any | None = None) -> ChannelData:
    """Read a log and return its canonical channels (the entry point of reanalysis).

    Parameters
    ----------
    log : path
        Any log :func:`~scorpio.pipeline.logs.readers.open_log` reads.
    signal_map : SignalMap or path
        The map; its ``source`` must fit the log (CAN logs need ``dbc``).
    dbc : path or cantools Database, optional
        Required for CAN logs.
    progress : callable, optional
        Called with the number of frames of each chunk read.

    Raises
    ------
    ConfigError
        The map names something the DBC or the log does not have.
    LogFormatError
        The log cannot be read at all.
    """
    smap = signal_map if isinstance(signal_map, SignalMap) else load_signal_map(signal_map)
    options = smap.csv if Path(log).suffix.lower() == ".csv" else {}
    reader = open_log(log, chunk_frames=chunk_frames, **options)
    kind = "can" if reader.kind == "can" else {"csv-table": "csv", "ros2": "ros2"}.get(
        reader.format, "mcap")
    if kind != smap.source:
        raise ConfigError(f"{smap.path}: map source is {smap.source!r} but {log} is a "
                          f"{reader.format} log")
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    alive_parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    stats = None
    with reader:
        if kind == "can":
            if dbc is None:
                raise ConfigError(f"{log}: a CAN log needs a DBC (--dbc)")
            from scorpio.pipeline.logs.decode import Decoder, load_dbc

            db = load_dbc(dbc) if isinstance(dbc, (str, Path)) else dbc
            smap.check_dbc(db)
            from scorpio.pipeline.logs.decode import message_key

            def key(m: Any) -> int:
                return message_key(m.frame_id, m.is_extended_frame)

            wanted = {key(m) for ref in smap.sources() for m in _find_messages(db, ref)}
            decoder = Decoder(db, only=wanted)
            by_id = {k: [ref for ref in smap.sources()
                         if any(key(m) == k for m in _find_messages(db, ref))]
                     for k in wanted}
            for chunk in reader:
                if progress is not None:
                    progress(len(chunk))
                for fid, blk in decoder.decode_chunk(chunk).items():
                    for ref in by_id[fid]:
                        _collect(smap, ref, blk.timestamps_ns, blk.columns, parts,
                                 alive_parts)
            stats = decoder.stats.to_dict()
        else:
            seen: dict[str, set[str]] = {}
            for chunk in reader:
                if progress is not None:
                    progress(len(chunk))
                seen.setdefault(chunk.topic, set()).update(chunk.columns)
                ref = "" if kind == "csv" else chunk.topic
                cols = chunk.columns
                if kind == "csv":
                    cols = _csv_columns(smap, cols, chunk.units)
                _collect(smap, ref, chunk.timestamp_ns, cols, parts, alive_parts,
                         finite=kind == "csv")
            smap.check_tables(seen)
            if kind == "csv":
                _report_nonfinite(smap, reader)
    # the channels of one message share its chunks' timestamp arrays: concatenated once
    # and shared (an hour of the project's bus: 31 MB of timestamps instead of 63 MB,
    # and the alignment checks each message's times once); the pieces are released as
    # they are joined, so the log is not held twice
    joined: dict[tuple[int, ...], np.ndarray] = {}

    def times(lst: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        key = tuple(id(t) for t, _ in lst)
        t = joined.get(key)
        if t is None:
            t = joined[key] = np.concatenate([t for t, _ in lst])
        return t

    channels = {}
    for name in list(parts):
        lst = parts[name]
        t = times(lst)
        v = np.concatenate([v for _, v in lst])
        spec = smap.channels[name]
        if spec.unwrap:
            order = np.argsort(t, kind="stable")
            t, v = t[order], unwrap(v[order], spec.unwrap) * spec.factor + spec.offset
        channels[name] = (t, v)
        del lst[:]
    alive = {}
    for k, lst in alive_parts.items():
        alive[k] = (times(lst), np.concatenate([v for _, v in lst]))
        del lst[:]
    return ChannelData(channels, alive, reader.report, stats)


def _csv_columns(smap: SignalMap, cols: dict[str, np.ndarray],
                 units: dict[str, str]) -> dict[str, np.ndarray]:
    """The CSV columns under the names the map uses, each channel's unit resolved.

    A channel naming ``"Gyroscope Y"`` reads the column ``"Gyroscope Y (deg/s)"``; a
    channel without ``unit`` takes the header's unit (converted through :data:`UNITS`).
    """
    out = dict(cols)
    for name, spec in list(smap.channels.items()):
        col = find_column(spec.field, cols)
        if col is None:
            continue
        out[spec.field] = cols[col]
        if spec.unit:
            continue
        unit = units.get(col)
        if unit is None:
            raise ConfigError(f"{smap.path}: key 'channels.{name}.unit': missing, and "
                              f"column {col!r} names no unit (expected 'Name (unit)')")
        if unit not in UNITS:
            raise ConfigError(f"{smap.path}: column {col!r}: unknown unit {unit!r} "
                              f"(expected one of {', '.join(UNITS)})")
        target, factor = UNITS[unit]
        canonical = CANONICAL.get(name)
        if canonical is not None and target != canonical:
            raise ConfigError(f"{smap.path}: column {col!r}: {unit!r} cannot be "
                              f"converted to {canonical} (channel {name})")
        smap.channels[name] = replace(spec, unit=unit, factor=spec.factor * factor)
    for a in smap.alive.values():
        col = find_column(a.field, cols)
        if col is not None:
            out[a.field] = cols[col]
    return out


def _report_nonfinite(smap: SignalMap, reader: Any) -> None:
    """Report the non-finite values (``nan``, ``inf``, empty cells) of the CSV columns the
    map reads as damage: partial, first row and count per column (the samples themselves
    are dropped by :func:`_collect`). Columns the map does not read are not reported."""
    wanted = [(name, spec.field) for name, spec in smap.channels.items()]
    wanted += [(f"alive.{k}", a.field) for k, a in smap.alive.items()]
    for what, fld in wanted:
        col = find_column(fld, reader.nonfinite)
        if col is None:
            continue
        count, first = reader.nonfinite[col]
        reader.report.mark_partial(
            f"row {first}, column {col!r} (channel {what}): not a finite value; "
            f"{count} such samples of the column dropped, the rest read")
        reader.report.dropped_reasons[
            f"column {col!r}: non-finite samples dropped (first at row {first})"] = count


def _collect(smap: SignalMap, ref: str, ts: np.ndarray, cols: dict[str, np.ndarray],
             parts: dict, alive_parts: dict, finite: bool = False) -> None:
    """Append each channel's (times, values) of one chunk; ``finite``: drop the samples
    whose value is not finite (a CSV's empty, ``nan`` or ``inf`` cells: no sample, so
    the estimators never see them; the zero-order hold keeps the previous one)."""
    for name, spec in smap.channels.items():
        if spec.source == ref and spec.field in cols:
            t, v = ts, spec.convert(cols[spec.field])
            if finite and not (ok := np.isfinite(v)).all():
                t, v = t[ok], v[ok]
            parts.setdefault(name, []).append((t, v))
    for source, a in smap.alive.items():
        if a.source == ref and a.field in cols:
            t, v = ts, np.asarray(cols[a.field])
            if finite and v.dtype.kind == "f" and not (ok := np.isfinite(v)).all():
                t, v = t[ok], v[ok]
            alive_parts.setdefault(source, []).append((t, v.astype(np.int64)))


def unwrap(values: np.ndarray, modulus: int) -> np.ndarray:
    """Undo the wrapping of a counter (e.g. a signed 24-bit encoder count, modulus 2**24).

    Each step is taken as the representative of ``diff mod modulus`` nearest zero, so
    the result is continuous as long as the counter moves less than half the modulus
    between samples.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2:
        return v.copy()
    d = np.diff(v)
    d = np.mod(d + modulus / 2, modulus) - modulus / 2
    return np.concatenate([v[:1], v[0] + np.cumsum(d)])
