"""The one source of every list of formats, signal-map sources and units that the CLI,
its help and the docs show (``tests/test_cli_docs.py`` checks the docs against it).

- :data:`CAN_READ_FORMATS` — CAN log formats the readers take, by suffix;
- :data:`CAN_WRITE_FORMATS` — CAN log formats a run can write
  (``scorpio simulate --can-format``; the writers' own tuple);
- :data:`TABLE_FORMATS` — logs of tables (MCAP, ROS 2 bags, CSV);
- :data:`SIGNAL_MAP_SOURCES`, :data:`UNITS` and :data:`CANONICAL_CHANNELS` (each
  canonical channel's unit, ``acc_pitch`` the accelerometer's angle among them) —
  re-exported from :mod:`~scorpio.pipeline.logs.signal_map`.
"""

from __future__ import annotations

from scorpio.pipeline.logs.signal_map import CANONICAL as CANONICAL_CHANNELS
from scorpio.pipeline.logs.signal_map import SOURCES as SIGNAL_MAP_SOURCES
from scorpio.pipeline.logs.signal_map import UNITS

#: CAN log formats read by :func:`~scorpio.pipeline.logs.readers.open_log`, by suffix.
CAN_READ_FORMATS: dict[str, str] = {
    "blf": "Vector BLF",
    "asc": "Vector ASC",
    "log": "candump -L (can-utils)",
    "csv": "python-can CAN CSV",
    "trc": "PEAK TRC",
    "mf4": "ASAM MDF 4 bus logging",
    "db": "python-can SQLite",
}

#: Logs of tables read by :func:`~scorpio.pipeline.logs.readers.open_log`.
TABLE_FORMATS: dict[str, str] = {
    "mcap": "MCAP with JSON messages (the project's own), or a ROS 2 bag's MCAP",
    "db3": "ROS 2 bag, SQLite3 storage",
    "csv": "numeric table with a time column",
    "(any, with a csv signal map)": "table separated by whitespace, tabs or a character, "
                                    "with or without a header line (.dat, .txt, .tsv)",
    "(directory)": "rosbag2 bag (metadata.yaml)",
}


def _write_formats() -> tuple[str, ...]:
    from scorpio.pipeline.logs.writers.can_writer import FORMATS

    return tuple(FORMATS)


#: CAN log formats the writers write (``scorpio simulate --can-format``).
CAN_WRITE_FORMATS: tuple[str, ...] = _write_formats()

__all__ = ["CANONICAL_CHANNELS", "CAN_READ_FORMATS", "CAN_WRITE_FORMATS", "SIGNAL_MAP_SOURCES",
           "TABLE_FORMATS", "UNITS"]
