"""Fills the suffix registry of :mod:`scorpio.pipeline.logs.readers.base` with the built-in
readers."""

from __future__ import annotations

from scorpio.pipeline.logs.readers import base
from scorpio.pipeline.logs.readers.base import register_reader
from scorpio.pipeline.logs.readers.blf import BlfReader
from scorpio.pipeline.logs.readers.can_text import AscReader, CandumpReader, TrcReader
from scorpio.pipeline.logs.readers.csv_table import open_csv
from scorpio.pipeline.logs.readers.mf4 import Mf4Reader
from scorpio.pipeline.logs.readers.ros2 import Ros2Reader, is_rosbag_dir, open_mcap
from scorpio.pipeline.logs.readers.sqlite import SqliteLogReader

register_reader(".blf", BlfReader)
register_reader(".asc", AscReader)
register_reader(".log", CandumpReader)
register_reader(".trc", TrcReader)
register_reader(".csv", open_csv)
register_reader(".mf4", Mf4Reader)
register_reader(".mcap", open_mcap)  # the project's JSON MCAP or a ROS 2 bag's
register_reader(".db", SqliteLogReader)
register_reader(".db3", Ros2Reader)
base.DIRECTORY_READER = (is_rosbag_dir, Ros2Reader)
