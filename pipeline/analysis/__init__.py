"""Analysis of runs: claims, run comparison, figures, the paper report, regression checks.

- :mod:`~.claims` — the paper's claims tested on metrics (``data/claims.toml``);
- :mod:`~.compare` — ``scorpio compare``: side-by-side metrics of run directories;
- :mod:`~.conditions` — the claims over the conditions the paper leaves open
  (``data/conditions.toml``): the sample, its batch, fractions and sensitivities;
- :mod:`~.figures` — the paper-layout figures;
- :mod:`~.paper` — ``scorpio paper``: the paper's experiments through the batch engine;
- :mod:`~.regression` — ``scorpio check``: metrics against a baseline with tolerances.

May import: :mod:`scorpio.pipeline.metrics`, :mod:`scorpio.pipeline.output`,
:mod:`scorpio.pipeline.sim`, :mod:`scorpio.pipeline.logs`, :mod:`scorpio.pipeline.batch`
(the paper report runs its experiments as a batch), :mod:`scorpio.config`,
:mod:`scorpio.errors`, :mod:`scorpio.data`.
"""
