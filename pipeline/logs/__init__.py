"""Logs: reading, writing and decoding simulated or recorded logs.

- :mod:`~.readers` — one reader interface, the format chosen by suffix (MCAP, BLF, ASC,
  TRC, candump, MF4, SQLite, CSV, ROS 2 bags);
- :mod:`~.writers` — a run's ``log.mcap``, CAN log (with ``data/scorpio.dbc``) and Parquet;
- :mod:`~.decode` — CAN frames to signals through a DBC (cantools);
- :mod:`~.signal_map` — a log's signals onto the pipeline's canonical channels;
- :mod:`~.align` — canonical channels resampled onto the controller's 5 ms grid;
- :mod:`~.info` — what a log holds (IDs, rates, topics), :mod:`~.plot` — signals over
  time; :mod:`~.catalog` — the one list of formats, signal-map sources and units.

May import: :mod:`scorpio.config`, :mod:`scorpio.errors`, :mod:`scorpio.data`,
:mod:`scorpio.fmu` (variable table) and :mod:`scorpio.pipeline.output`; nothing else of
the pipeline.
"""
