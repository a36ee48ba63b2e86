"""Run log writers: MCAP (``log.mcap``), CAN logs with ``data/scorpio.dbc``, Parquet.

See ``docs/logs.md``. Every writer writes under a temporary name and renames at the
end, so on an exception no file exists under the final name.

The writers are imported on first use (PEP 562): a run that writes only its Parquet
timeseries then does not import python-can, cantools and mcap, ~0.3 s of imports in
every fresh batch worker.
"""

from importlib import import_module

#: Start epoch (Unix s) of a run's logs when the run metadata gives none:
#: 2026-01-01T00:00:00Z. Fixed, so that the same run gives the same log bytes. The one
#: definition: the writers, run directories and the reanalysis of a Parquet timeseries
#: (which has no wall-clock time of its own) use it. The project's DBC is
#: :data:`scorpio.data.SCORPIO_DBC`.
DEFAULT_START_EPOCH = 1_767_225_600.0

_LAZY = {"write_can": "can_writer",
         "write_mcap": "mcap_writer", "write_parquet": "parquet_writer"}

__all__ = ["DEFAULT_START_EPOCH", "write_can", "write_mcap", "write_parquet"]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
