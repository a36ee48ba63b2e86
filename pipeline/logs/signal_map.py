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
is SI (ROS 2, REP 103). A CSV map reads tables as robots write them too: ``separator = " "``
(any run of whitespace), ``columns = ["t", "rate", ...]`` (a file without a header line),
``comment = "#"``, under any suffix (``.dat``, ``.txt``, ``.tsv``). A channel of a CSV map
may be derived, ``expr = "radians(pitch_deg)"``: an expression over the table's columns and
the map's other channels (:func:`parse_expression`, :func:`evaluate_expression`; its
``unit`` is the unit of the expression's value, converted after evaluation as a column's,
default the channel's canonical unit). Every channel's unit is converted to the canonical
unit of the channel (:data:`CANONICAL`), e.g. deg/s -> rad/s, g -> m/s², deg -> rad. A
map that names a message, signal, topic, field or column that does not exist is a one-line
:class:`~scorpio.errors.ConfigError` naming it (:meth:`SignalMap.check_dbc`,
:meth:`SignalMap.check_tables`, and :func:`load_channels` when the log is read).
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.config import Field, load_toml, validate
from scorpio.errors import ConfigError
from scorpio.pipeline.logs.readers.base import DEFAULT_CHUNK_FRAMES, ReadReport
from scorpio.pipeline.logs.readers.csv_table import (
    MAX_COLUMNS,
    MAX_HEADER_ROW,
    TIME_COLUMNS,
    TIME_UNITS,
    open_table,
    split_unit,
)

#: Bounds of a signal map (``docs/logs_reading.md``): its file size, its channels and
#: alive counters. The shipped maps are 2-3 KiB with at most ~30 channels, 1,000
#: channels with notes fit in ~150 KiB; past these it is not a signal map (100,000
#: ``ctl_*`` channels made a grid of 100,000 columns: 24 GB). The size bounds the time
#: tomllib takes before the channels can be counted (~8,000 tables in 256 KiB: ~1 s).
MAX_MAP_BYTES = 1 << 18
MAX_CHANNELS = 1000
#: Names of ``map.columns`` (the table reader's own bound on a header).
MAX_COLUMNS_MAP = MAX_COLUMNS

#: Canonical channels and their units (``docs/interfaces.md``); ``ctl_*`` channels
#: (online estimates) keep their unit (``unit = "1"`` or the canonical one of the
#: quantity they estimate) and are accepted by prefix.
CANONICAL: dict[str, str] = {
    # sensors
    "acc_x": "m/s^2", "acc_y": "m/s^2", "acc_z": "m/s^2",
    "gyro_x": "rad/s", "gyro_y": "rad/s", "gyro_z": "rad/s",
    "enc_left": "counts", "enc_right": "counts", "heading": "rad",
    "i_left": "A", "i_right": "A", "i_ref_left": "A", "i_ref_right": "A",
    # actuation other than currents (scorpio identify --input): each motor's torque, the
    # wheels' commanded speed / acceleration relative to the body (pipeline/identify/axle.py)
    "tau_left": "N.m", "tau_right": "N.m",
    "wheel_velocity_cmd": "rad/s", "wheel_acceleration_cmd": "rad/s^2",
    # truth (simulated logs)
    "x": "m", "v": "m/s", "theta": "rad", "omega": "rad/s", "yaw": "rad",
    "yaw_rate": "rad/s", "theta_eq": "rad", "u_left": "V", "u_right": "V",
    "fallen": "1", "support": "1", "F_push": "N", "payload_mass": "kg",
    "v_target": "m/s", "yaw_rate_target": "rad/s",
    # the accelerometer's pitch as a robot logs it (instead of acc_x, acc_z): the
    # offline attitude filters take it directly (pipeline/reanalysis/offline_kalman.py)
    "acc_pitch": "rad",
    # a recorded device's own attitude, as a reference
    "ref_pitch": "rad", "ref_roll": "rad", "ref_heading": "rad",
}

#: The kinds of log a signal map can describe (``[map] source``): the one list the
#: CLI, its help and the docs use.
SOURCES: dict[str, str] = {
    "can": "CAN log decoded with a DBC: message + signal",
    "mcap": "MCAP with JSON messages (the project's own): topic + field",
    "csv": "table (CSV, or whitespace/tab-separated with or without a header, any "
           "suffix): column or expr (time column named in [map] or found by name)",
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
    "rad/s^2": ("rad/s^2", 1.0), "rad/s2": ("rad/s^2", 1.0), "rad/s²": ("rad/s^2", 1.0),
    "deg/s^2": ("rad/s^2", math.pi / 180), "deg/s2": ("rad/s^2", math.pi / 180),
    "N.m": ("N.m", 1.0), "Nm": ("N.m", 1.0), "mN.m": ("N.m", 1e-3),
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
    "separator": Field(str, default=",", doc="CSV: field separator (one character; "
                                             "' ': any run of spaces and tabs)"),
    "header_row": Field(int, default=1, min=1, max=MAX_HEADER_ROW,
                        doc="CSV: line number of the header (with columns: a header "
                            "line to skip)"),
    "columns": Field(list, default=[], doc="CSV: names of the fields of a file without a "
                                           "header line"),
    "comment": Field(str, default="", doc="CSV: character starting a comment ('#')"),
}
#: ``[map]`` keys handed to the table reader (CSV maps only).
_CSV_KEYS = ("time_column", "time_unit", "separator", "header_row", "columns", "comment")
_CHANNEL_SCHEMA = {
    "message": Field(str, default="", doc="CAN: DBC message name or frame ID ('0x9')"),
    "signal": Field(str, default="", doc="CAN: DBC signal name"),
    "topic": Field(str, default="", doc="MCAP: topic"),
    "field": Field(str, default="", doc="MCAP: field (dotted for nested)"),
    "column": Field(str, default="", doc="CSV: column"),
    "expr": Field(str, default="", doc="CSV: derived channel, an expression over "
                                       "columns and channels"),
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
    #: a derived channel's expression (``field`` is then empty), else None
    expr: Expression | None = None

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
    #: CSV reading options of ``[map]`` (time_column, time_unit, separator, header_row,
    #: columns, comment).
    csv: dict[str, Any] = field(default_factory=dict)

    def derived(self) -> list[str]:
        """The derived channels, each after the channels its expression reads."""
        return _topological(self)

    def select(self, keep: Any) -> None:
        """Keep only the channels ``keep(name)`` accepts and those the derived ones
        among them read (their values are needed to evaluate them)."""
        wanted = {k for k in self.channels if keep(k)}
        todo = list(wanted)
        while todo:
            spec = self.channels[todo.pop()]
            if spec.expr is not None:
                for n in spec.expr.names:
                    if n in self.channels and n != spec.name and n not in wanted:
                        wanted.add(n)
                        todo.append(n)
        self.channels = {k: v for k, v in self.channels.items() if k in wanted}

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
            if isinstance(spec, ChannelSpec) and spec.expr is not None:
                cols = set().union(*fields.values()) if fields else set()
                self.check_names(spec, cols)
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


    def check_names(self, spec: ChannelSpec, columns: Any) -> None:
        """Raise :class:`ConfigError` naming the first name of a derived channel's
        expression that is neither a channel of the map nor a column of the table."""
        assert spec.expr is not None
        for n in sorted(spec.expr.names):
            if (n in self.channels and n != spec.name) or find_column(n, columns):
                continue
            raise ConfigError(f"{self.path}: channel '{spec.name}': expression "
                              f"{spec.expr.text!r}: {n!r} is neither a column of the "
                              "table nor another channel of the map")


def _topological(smap: SignalMap) -> list[str]:
    """The derived channels of ``smap`` in an order where each comes after the derived
    channels it reads; a cycle is a one-line :class:`ConfigError` naming it."""
    order: list[str] = []
    state: dict[str, int] = {}  # 1: being visited, 2: done

    def visit(name: str, path: list[str]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            cycle = " -> ".join(path[path.index(name):] + [name])
            raise ConfigError(f"{smap.path}: channel '{name}': its expression depends on "
                              f"itself through other channels ({cycle})")
        state[name] = 1
        spec = smap.channels[name]
        assert spec.expr is not None
        for n in sorted(spec.expr.names):
            dep = smap.channels.get(n)
            if dep is not None and n != name and dep.expr is not None:
                visit(n, [*path, name])
        state[name] = 2
        order.append(name)

    for name, spec in smap.channels.items():
        if spec.expr is not None:
            visit(name, [])
    return order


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
        if c["expr"]:
            if kind != "csv":
                raise ConfigError(f"{src}: key '{prefix}expr': derived channels are read "
                                  "from tables only (a 'csv' map)")
            unit = unit or canonical or "1"  # the expression's value: canonical by default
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
        expr = None
        if c["expr"]:
            if c["column"]:
                raise ConfigError(f"{src}: key '{prefix}column': a derived channel "
                                  "(expr) reads no column of its own")
            expr = parse_expression(c["expr"], f"{src}: channel '{name}'")
            source, fld = "", ""
        else:
            source, fld = _source_field(c, kind, src, prefix)
        channels[name] = ChannelSpec(name, source, fld, unit,
                                     factor * c["scale"] * c["sign"], c["offset"],
                                     c["unwrap"], c["optional"], expr)
    alive: dict[str, AliveSpec] = {}
    alive_raw = raw.get("alive", {})
    if not isinstance(alive_raw, dict):
        raise ConfigError(f"{src}: key 'alive': expected a table")
    for source, body in alive_raw.items():
        a = validate(body, _ALIVE_SCHEMA, src, f"alive.{source}.")
        alive[source] = AliveSpec(source, a["signal"], a["modulo"])
    csv_opts = {k: head[k] for k in _CSV_KEYS if head[k] != _MAP_SCHEMA[k].default}
    if csv_opts and kind != "csv":
        raise ConfigError(f"{src}: key 'map.{next(iter(csv_opts))}': only for a 'csv' map")
    _check_layout(head, src)
    smap = SignalMap(src, head["name"], kind, head["description"], channels, alive,
                     csv_opts)
    smap.derived()  # a cycle between derived channels is refused now, not when read
    for spec in channels.values():
        for n in sorted(spec.expr.names if spec.expr is not None else ()):
            if n != spec.name and n in channels and channels[n].unwrap:
                raise ConfigError(f"{src}: channel '{spec.name}': expression reads "
                                  f"channel {n!r}, which is unwrapped (read its column "
                                  "instead)")
    if head["columns"]:
        for spec in channels.values():
            if spec.expr is not None:
                if not spec.optional:
                    smap.check_names(spec, head["columns"])
            elif (kind == "csv" and not spec.optional
                  and find_column(spec.field, head["columns"]) is None):
                raise ConfigError(f"{src}: channel '{spec.name}': column {spec.field!r} "
                                  f"is not in map.columns")
    return smap


def _check_layout(head: dict, src: str) -> None:
    """The table layout keys of ``[map]``: ``columns`` a list of distinct names,
    ``comment`` one character that is not the separator (one-line ConfigError)."""
    cols = head["columns"]
    if not all(isinstance(c, str) and c.strip() for c in cols):
        raise ConfigError(f"{src}: key 'map.columns': expected a list of column names "
                          "(non-empty strings)")
    if len(cols) > MAX_COLUMNS_MAP:
        raise ConfigError(f"{src}: key 'map.columns': {len(cols)} names, more than "
                          f"{MAX_COLUMNS_MAP}")
    dup = next((c for i, c in enumerate(cols) if c in cols[:i]), None)
    if dup is not None:
        raise ConfigError(f"{src}: key 'map.columns': {dup!r} named twice")
    if cols and not head["time_column"] and not any(
            c.lower() in TIME_COLUMNS or split_unit(c)[0].lower() in TIME_COLUMNS
            for c in cols):
        raise ConfigError(f"{src}: key 'map.columns': no time column among "
                          f"{', '.join(cols[:8])} (name one t, time, t_ms, ... or set "
                          "map.time_column)")
    if head["time_column"] and cols and find_column(head["time_column"], cols) is None:
        raise ConfigError(f"{src}: key 'map.time_column': {head['time_column']!r} is not "
                          "in map.columns")
    com = head["comment"]
    if com and (len(com) != 1 or com in "\"'\r\n\x00.+-" or com.isalnum()
                or com.isspace() or com == head["separator"]):
        raise ConfigError(f"{src}: key 'map.comment': expected one character that is not "
                          "a quote, a space, a letter, a digit, '.+-' or the separator, "
                          f"got {com!r}")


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


# ---------------------------------------------------------------- derived channels

#: Functions of a derived channel's expression -> numexpr's name, or None for those the
#: AST pass computes itself (numexpr has no radians, degrees, diff or cumsum).
EXPR_FUNCTIONS: dict[str, str | None] = {
    "sin": "sin", "cos": "cos", "tan": "tan", "asin": "arcsin", "acos": "arccos",
    "atan": "arctan", "atan2": "arctan2", "sqrt": "sqrt", "abs": "abs", "exp": "exp",
    "log": "log", "radians": None, "degrees": None, "diff": None, "cumsum": None}
#: Named constants of an expression.
EXPR_CONSTANTS: dict[str, float] = {"pi": math.pi}
#: Bounds of an expression: its text and its AST nodes (a map is a user's file).
MAX_EXPR_CHARS = 1000
MAX_EXPR_NODES = 400
_EXPR_NODES = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Call, ast.Name, ast.Constant,
               ast.Load, ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.Mod, ast.USub,
               ast.UAdd)


@dataclass(frozen=True)
class Expression:
    """A derived channel's validated expression (:func:`parse_expression`)."""

    text: str
    tree: ast.Expression
    #: the columns and channels it reads (not its functions or constants)
    names: frozenset[str]


def parse_expression(text: str, where: str) -> Expression:
    """Parse and validate a derived channel's expression (nothing is evaluated).

    Why ``ast`` and not ``eval``: the map is a user's file, so the text is only parsed
    (``ast.parse``, mode ``eval``) and every node checked against a whitelist —
    arithmetic (``+ - * / ** %``, unary ``-``), numbers, names, and calls of
    :data:`EXPR_FUNCTIONS` by name with positional arguments. Nothing else (attributes,
    subscripts, keywords, comparisons, lambdas, strings) reaches the evaluation.

    Raises
    ------
    ConfigError
        ``where`` (the map file and the channel) and what is wrong, in one line: a
        syntax error, an unknown function, a wrong number of arguments, a node that is
        not allowed.
    """
    if len(text) > MAX_EXPR_CHARS:
        raise ConfigError(f"{where}: expression of {len(text)} characters, more than "
                          f"{MAX_EXPR_CHARS}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ConfigError(f"{where}: expression {text!r}: syntax error "
                          f"({exc.msg}, at character {exc.offset})") from None
    except (RecursionError, MemoryError, ValueError):
        raise ConfigError(f"{where}: expression {text!r}: too deeply nested") from None
    names: set[str] = set()
    nodes = list(ast.walk(tree))
    if len(nodes) > MAX_EXPR_NODES:
        raise ConfigError(f"{where}: expression {text!r}: {len(nodes)} terms, more than "
                          f"{MAX_EXPR_NODES}")
    calls = {id(n.func) for n in nodes if isinstance(n, ast.Call)}
    for node in nodes:
        if not isinstance(node, _EXPR_NODES):
            raise ConfigError(f"{where}: expression {text!r}: "
                              f"{type(node).__name__.lower()} is not allowed (numbers, "
                              "names, + - * / ** %, and calls of "
                              f"{', '.join(EXPR_FUNCTIONS)})")
        if isinstance(node, ast.Constant) and (
                isinstance(node.value, bool) or not isinstance(node.value, int | float)):
            raise ConfigError(f"{where}: expression {text!r}: {node.value!r} is not a "
                              "number")
        if isinstance(node, ast.Call):
            fname = node.func.id if isinstance(node.func, ast.Name) else None
            if fname not in EXPR_FUNCTIONS:
                what = fname or ast.unparse(node.func)
                raise ConfigError(f"{where}: expression {text!r}: unknown function "
                                  f"{what!r} (expected one of {', '.join(EXPR_FUNCTIONS)})")
            want = 2 if fname == "atan2" else 1
            if node.keywords or len(node.args) != want:
                raise ConfigError(f"{where}: expression {text!r}: {fname}() takes {want} "
                                  f"argument{'s' if want > 1 else ''}")
        if isinstance(node, ast.Name) and id(node) not in calls:
            if node.id in EXPR_FUNCTIONS:
                raise ConfigError(f"{where}: expression {text!r}: function {node.id!r} "
                                  "is not called")
            if node.id.startswith("__"):
                raise ConfigError(f"{where}: expression {text!r}: name {node.id!r}: "
                                  "names starting with '__' are not allowed")
            if node.id not in EXPR_CONSTANTS:
                names.add(node.id)
    return Expression(text, tree, frozenset(names))


def evaluate_expression(expr: Expression, values: Mapping[str, np.ndarray],
                        t_s: np.ndarray) -> np.ndarray:
    """The value of ``expr`` per row (float64).

    ``values``: each name of ``expr.names`` -> its row values (a column as read, or a
    channel in its canonical unit); ``t_s``: each row's time, s. The elementwise part is
    numexpr's (its own parser, on the text that :func:`ast.unparse` writes back from the
    validated tree); the AST pass computes what numexpr lacks, in numpy, and hands the
    result to numexpr as a variable: ``radians(x)``, ``degrees(x)`` (a factor),
    ``diff(x)`` = dx/dt (``numpy.gradient`` over the row times: second-order central
    differences, one-sided at the ends) and ``cumsum(x)`` = ∫x dt from the first row
    (``scipy.integrate.cumulative_trapezoid``). Non-finite samples of a diff's or
    cumsum's argument are left out of it (NaN there, so a sample is not made up).
    """
    import numexpr
    from scipy.integrate import cumulative_trapezoid

    n = len(t_s)
    local: dict[str, np.ndarray] = {}
    for k in expr.names:
        local[k] = np.asarray(values[k], dtype=np.float64)

    def run(node: ast.AST) -> np.ndarray:
        text = ast.unparse(lower(node))
        with np.errstate(all="ignore"):
            out = numexpr.evaluate(text, local_dict=local, global_dict={})
        return np.broadcast_to(np.asarray(out, dtype=np.float64), (n,)).copy()

    def lower(node: ast.AST) -> ast.AST:
        if isinstance(node, ast.Expression):
            return lower(node.body)
        if isinstance(node, ast.Constant):
            return ast.Constant(float(node.value))  # true division, float64 throughout
        if isinstance(node, ast.Name):
            if node.id in EXPR_CONSTANTS:
                return ast.Constant(EXPR_CONSTANTS[node.id])
            return ast.Name(node.id, ast.Load())
        if isinstance(node, ast.UnaryOp):
            return ast.UnaryOp(node.op, lower(node.operand))
        if isinstance(node, ast.BinOp):
            return ast.BinOp(lower(node.left), node.op, lower(node.right))
        assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        fname = node.func.id
        if fname in ("radians", "degrees"):
            f = math.pi / 180 if fname == "radians" else 180 / math.pi
            return ast.BinOp(lower(node.args[0]), ast.Mult(), ast.Constant(f))
        if fname in ("diff", "cumsum"):
            x = run(node.args[0])
            y = np.full(n, np.nan)
            ok = np.isfinite(x) & np.isfinite(t_s)
            if ok.sum() >= 2:
                with np.errstate(all="ignore"):  # repeated times: inf, dropped later
                    y[ok] = (np.gradient(x[ok], t_s[ok]) if fname == "diff"
                             else cumulative_trapezoid(x[ok], t_s[ok], initial=0.0))
            elif ok.any() and fname == "cumsum":
                y[ok] = 0.0
            key = f"_v{len(local)}"
            while key in local:  # a column of that name
                key += "_"
            local[key] = y
            return ast.Name(key, ast.Load())
        name = EXPR_FUNCTIONS[fname]
        assert name is not None
        return ast.Call(ast.Name(name, ast.Load()), [lower(a) for a in node.args], [])

    return run(expr.tree)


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
    reader = open_mapped(log, smap, chunk_frames)
    kind = "can" if reader.kind == "can" else {"csv-table": "csv", "ros2": "ros2"}.get(
        reader.format, "mcap")
    if kind != smap.source:
        raise ConfigError(f"{smap.path}: map source is {smap.source!r} but {log} is a "
                          f"{reader.format} log")
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    alive_parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    # derived channels: the rows' times and the values of what their expressions read
    rows: dict[str, list[np.ndarray]] = {}
    needs = _derived_inputs(smap)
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
                if needs:
                    _collect_rows(smap, needs, chunk.timestamp_ns, cols, rows)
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
    if needs:
        columns = set().union(*seen.values()) if kind == "csv" and seen else set()
        channels.update(_evaluate_derived(smap, rows, reader.report, columns))
    return ChannelData(channels, alive, reader.report, stats)


#: Suffixes of binary logs a ``csv`` map does not read as a table (their own readers
#: say what they are); every other file a ``csv`` map is given for is a table.
_NOT_TABLES = (".blf", ".mf4", ".mcap", ".db", ".db3")


def open_mapped(log: str | Path, smap: SignalMap,
                chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> Any:
    """The reader of ``log`` as ``smap`` describes it: a ``csv`` map's file is a table
    whatever its suffix (``.dat``, ``.txt``, ``.tsv``, ``.log``: robots name their
    serial-port logs so), read with the map's layout (``[map]`` keys); any other map's
    log is opened by its suffix (:func:`~scorpio.pipeline.logs.readers.open_log`)."""
    p = Path(log)
    if smap.source == "csv" and not p.is_dir() and p.suffix.lower() not in _NOT_TABLES:
        return open_table(p, chunk_frames, **smap.csv)
    # the registry loads every format's module: imported when a log is opened
    from scorpio.pipeline.logs.readers.formats import open_log

    return open_log(p, chunk_frames=chunk_frames)


def _derived_inputs(smap: SignalMap) -> dict[str, str]:
    """What the derived channels of ``smap`` read: name -> ``"channel"`` (another
    channel of the map, in its canonical unit) or ``"column"`` (a column as read)."""
    out: dict[str, str] = {}
    for spec in smap.channels.values():
        if spec.expr is None:
            continue
        for n in spec.expr.names:
            other = smap.channels.get(n)
            if other is not None and n != spec.name:
                if other.expr is None:
                    out[n] = "channel"
            else:
                out.setdefault(f"column:{n}", "column")
    if out:
        out["time:"] = "time"
    return out


def _collect_rows(smap: SignalMap, needs: dict[str, str], ts: np.ndarray,
                  cols: dict[str, np.ndarray], rows: dict[str, list[np.ndarray]]) -> None:
    """Append one chunk's row times and the row values the derived channels read
    (non-finite values kept: they are dropped from each result, not from the rows)."""
    rows.setdefault("time:", []).append(ts)
    for key, what in needs.items():
        if what == "channel":
            spec = smap.channels[key]
            col = find_column(spec.field, cols)
            v = (spec.convert(cols[col]) if col is not None and not spec.unwrap
                 else np.full(len(ts), np.nan))
        elif what == "column":
            col = find_column(key[7:], cols)
            v = (np.asarray(cols[col], dtype=np.float64) if col is not None
                 else np.full(len(ts), np.nan))
        else:
            continue
        rows.setdefault(key, []).append(v)


def _evaluate_derived(smap: SignalMap, rows: dict[str, list[np.ndarray]],
                      report: ReadReport, columns: set[str]
                      ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The derived channels of ``smap`` on the table's rows, in dependency order: each
    expression's value in its unit, converted to the canonical one (``unit``, ``scale``,
    ``sign``, ``offset``, ``unwrap`` as a column's); non-finite results are dropped and
    counted in the report's ``dropped_reasons`` (an expression's NaN is not damage of
    the file: ``sqrt`` of a negative value, or a sample its inputs lack). An optional
    derived channel whose columns or channels the table lacks is left out, as an
    optional column is; a required one is a one-line ConfigError naming it."""
    t_ns = np.concatenate(rows.pop("time:")) if rows.get("time:") else np.zeros(0, np.int64)
    joined = {k: np.concatenate(v) for k, v in rows.items()}
    rows.clear()
    t_s = (t_ns - (t_ns[0] if t_ns.size else 0)) / 1e9  # relative: full float precision
    done: dict[str, np.ndarray] = {}
    out = {}
    absent: set[str] = {k for k, c in smap.channels.items() if c.expr is None
                         and find_column(c.field, columns) is None}
    for name in smap.derived():
        spec = smap.channels[name]
        assert spec.expr is not None
        lacks = sorted(n for n in spec.expr.names
                       if (n in absent and n != name) or (
                           (n not in smap.channels or n == name)
                           and find_column(n, columns) is None))
        if lacks:
            if spec.optional:
                absent.add(name)
                continue
            raise ConfigError(f"{smap.path}: channel '{name}': expression "
                              f"{spec.expr.text!r}: {lacks[0]!r} is not in the log")
        values = {}
        for n in spec.expr.names:
            if n in done and n != name:
                values[n] = done[n]
            elif n in smap.channels and n != name:
                values[n] = joined[n]
            else:
                values[n] = joined[f"column:{n}"]
        try:
            raw = evaluate_expression(spec.expr, values, t_s)
        except (ValueError, KeyError, TypeError, SyntaxError) as exc:  # numexpr's own
            raise ConfigError(f"{smap.path}: channel '{name}': expression "
                              f"{spec.expr.text!r} cannot be evaluated "
                              f"({type(exc).__name__}: {str(exc)[:80]})") from None
        v = (unwrap(raw, spec.unwrap) * spec.factor + spec.offset if spec.unwrap
             else spec.convert(raw))
        done[name] = v
        ok = np.isfinite(v)
        if not ok.all():
            report.dropped_reasons[f"channel {name}: non-finite values of its expression "
                                   "dropped"] = int((~ok).sum())
        out[name] = (t_ns[ok], v[ok])
    return out


def _csv_columns(smap: SignalMap, cols: dict[str, np.ndarray],
                 units: dict[str, str]) -> dict[str, np.ndarray]:
    """The CSV columns under the names the map uses, each channel's unit resolved.

    A channel naming ``"Gyroscope Y"`` reads the column ``"Gyroscope Y (deg/s)"``; a
    channel without ``unit`` takes the header's unit (converted through :data:`UNITS`).
    """
    out = dict(cols)
    for name, spec in list(smap.channels.items()):
        if spec.expr is not None:  # a derived channel's unit is its map's (or canonical)
            continue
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
    wanted = [(name, spec.field) for name, spec in smap.channels.items()
              if spec.expr is None]
    wanted += [(f"alive.{k}", a.field) for k, a in smap.alive.items()]
    # the columns the derived channels read are read too
    wanted += [(name, n) for name, spec in smap.channels.items() if spec.expr is not None
               for n in sorted(spec.expr.names)
               if n not in smap.channels or n == name]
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
        if spec.expr is None and spec.source == ref and spec.field in cols:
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
