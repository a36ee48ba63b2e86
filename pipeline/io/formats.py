"""Fills the suffix registry of :mod:`scorpio.pipeline.io.base` with the built-in readers."""

from __future__ import annotations

from scorpio.pipeline.io.base import register_reader
from scorpio.pipeline.io.blf import BlfReader
from scorpio.pipeline.io.can_text import AscReader, CandumpReader, TrcReader
from scorpio.pipeline.io.csv_table import open_csv
from scorpio.pipeline.io.mcap_reader import McapReader
from scorpio.pipeline.io.mf4 import Mf4Reader
from scorpio.pipeline.io.sqlite import SqliteLogReader

register_reader(".blf", BlfReader)
register_reader(".asc", AscReader)
register_reader(".log", CandumpReader)
register_reader(".trc", TrcReader)
register_reader(".csv", open_csv)
register_reader(".mf4", Mf4Reader)
register_reader(".mcap", McapReader)
register_reader(".db", SqliteLogReader)
