"""Run log writers: MCAP (``log.mcap``), CAN logs with ``data/scorpio.dbc``, Parquet.

See ``docs/logs.md``. Every writer writes under a temporary name and renames at the
end, so on an exception no file exists under the final name.
"""

from scorpio.pipeline.writers.can_writer import DEFAULT_DBC, DEFAULT_START_EPOCH, write_can
from scorpio.pipeline.writers.mcap_writer import write_mcap
from scorpio.pipeline.writers.parquet_writer import write_parquet

__all__ = ["DEFAULT_DBC", "DEFAULT_START_EPOCH", "write_can", "write_mcap", "write_parquet"]
