"""Identification of the plant from a recorded log (``scorpio identify``).

- :mod:`~.experiment` — a log (any format the pipeline reads) as the channels and inputs
  the plant's equations need, on the 5 ms grid, with the offline Kalman filter's states;
- :mod:`~.model` — the pitch-plane equations of ``docs/model.md``, vectorised over windows;
- :mod:`~.fit` — equation error, output error over short windows re-started from the
  estimated state, uncertainty (Jacobian, bootstrap over windows) and identifiability;
- :mod:`~.report` — ``identified.toml``, ``identify.json``, ``report.md`` /
  ``report.html`` and the closed-loop validation (``--validate``).

See ``docs/identification.md``.

May import: :mod:`scorpio.pipeline.sim`, :mod:`scorpio.pipeline.logs`,
:mod:`scorpio.pipeline.reanalysis`, :mod:`scorpio.pipeline.batch`,
:mod:`scorpio.pipeline.metrics`, :mod:`scorpio.pipeline.output` (if present),
:mod:`scorpio.fmu`, :mod:`scorpio.controllers`, :mod:`scorpio.config`,
:mod:`scorpio.errors`, :mod:`scorpio.data`.
"""
