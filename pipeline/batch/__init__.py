"""Batch co-simulation: specs, executors and the batch summary.

- :mod:`~.spec` — a batch file (``data/batches/*.toml``) expanded into run specs;
- :mod:`~.engine` — runs them in local worker processes or on a Dask cluster, resumable;
- :mod:`~.summary` — ``summary.md`` of a batch's results.

May import: :mod:`scorpio.pipeline.sim`, :mod:`scorpio.pipeline.logs`,
:mod:`scorpio.pipeline.metrics`, :mod:`scorpio.pipeline.output`, :mod:`scorpio.controllers`,
:mod:`scorpio.fmu`, :mod:`scorpio.config`, :mod:`scorpio.errors`, :mod:`scorpio.data`.
"""
