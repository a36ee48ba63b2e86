"""Tuning of the controllers' gains on the real plant FMU, one procedure for every controller.

- :mod:`~.study` — ``scorpio tune``: the search spaces (``data/tuning/spaces.toml``), the
  seeded multi-objective search (optuna), its evaluations as batches of the batch engine,
  the Pareto front and the pick rule;
- :mod:`~.objectives` — the two objectives (start-up effort, disturbance rejection) from
  the runs' time series;
- :mod:`~.fronts` — reading studies and drawing their fronts (:func:`~.fronts.plot_fronts`).

``scorpio tune CONTROLLER ...`` (:mod:`scorpio.pipeline.cli.tune`) runs a study; this
package knows no command line.

May import: :mod:`scorpio.pipeline.sim`, :mod:`scorpio.pipeline.batch`,
:mod:`scorpio.pipeline.metrics`, :mod:`scorpio.pipeline.output`, :mod:`scorpio.controllers`,
:mod:`scorpio.fmu`, :mod:`scorpio.config`, :mod:`scorpio.errors`, :mod:`scorpio.data`
(its ``__main__`` runs the command line's entry point, as ``python -m scorpio.pipeline``).
"""
