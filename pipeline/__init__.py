"""The co-simulation and log-analysis pipeline (``scorpio.pipeline``).

Subpackages, lowest first; each may import only those below it (``docs/architecture.md``,
checked by ``tests/test_architecture.py``):

- :mod:`~scorpio.pipeline.metrics` and :mod:`~scorpio.pipeline.output` — metrics of a run's
  time series; how every command writes its files (atomic writes, directory replacement,
  tables);
- :mod:`~scorpio.pipeline.logs` — log readers, writers, DBC decoding, signal maps, alignment;
- :mod:`~scorpio.pipeline.sim` — the co-simulation runner, scenarios, run directories;
- :mod:`~scorpio.pipeline.reanalysis` — offline replay of the estimators on a recorded log;
- :mod:`~scorpio.pipeline.batch` — batch specs, local and Dask executors, batch summary;
- :mod:`~scorpio.pipeline.tuning` — ``scorpio tune``: one multi-objective tuning procedure
  for every controller;
- :mod:`~scorpio.pipeline.identify` — ``scorpio identify``: the plant fitted to a robot's log;
- :mod:`~scorpio.pipeline.analysis` — claims, run comparison, figures, the paper report,
  the metric regression check;
- :mod:`~scorpio.pipeline.cli` — the ``scorpio`` command line, one module per command group.

``scorpio.pipeline.simulate`` is :func:`scorpio.pipeline.sim.runner.simulate`, kept here
for scripts.
"""

# Nothing is imported here at module level: the console script's entry point
# (scorpio.pipeline.cli.entry) is imported through this package before it installs its
# Ctrl-C handling, and a KeyboardInterrupt in an import here would print a traceback.

__all__ = ["simulate"]


def __getattr__(name: str) -> object:
    # lazy, so that ``import scorpio.pipeline.logs`` does not load the runner and fmpy
    if name == "simulate":
        from scorpio.pipeline.sim.runner import simulate

        return simulate
    raise AttributeError(f"module 'scorpio.pipeline' has no attribute {name!r}")
