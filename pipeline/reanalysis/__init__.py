"""Offline reanalysis of a log: attitude filter, CoG identification, batch balance offset.

Given a log — a project run directory or its ``timeseries.parquet`` / ``log.mcap`` /
``can.blf``, a foreign CAN log with its DBC and a signal map, or a CSV IMU table — the
canonical channels are built on a grid at the log's own rate (the project's: the 5 ms
controller grid)
(:func:`~scorpio.pipeline.logs.signal_map.load_channels`,
:func:`~scorpio.pipeline.logs.align.align`)
and then, with the **online code** (``scorpio.controllers``):

1. the attitude Kalman filter (:class:`~scorpio.controllers.kalman.AttitudeKalman`) is run
   on the logged ``acc_x``, ``acc_z``, ``gyro_y`` with the logged parameters (``run.json``
   or the MCAP's ``scorpio.run`` metadata; ``data/controllers/anc.toml`` otherwise) and
   ``kf.KEY=VALUE`` overrides; the vectorised filter
   (:mod:`scorpio.pipeline.reanalysis.offline_kalman`) is run beside it and compared;
2. for the project's ANC logs the whole online controller is replayed on the logged
   measurements and remote commands (the controller is a deterministic function of
   them): it reproduces ``ctl_theta_hat`` and ``ctl_theta_o``;
3. the centre-of-gravity identification (:class:`~scorpio.controllers.cog.CoGCompensator`,
   eqs. 29–30) is re-run on the offline pitch and the speed loop's integral ``u_I``: the
   logged ``ctl_u_I`` (Parquet, MCAP), else the replayed controller's (project CAN logs),
   else — a foreign log has no speed loop — on the pitch alone (``u_I := d0 (θ̂ - θ_o)``,
   so that both of eq. 29's estimates are the pitch and ``θ_Σ`` is its window mean);
4. a batch estimate of the balance offset over the whole log (:func:`batch_offset`).

Everything is compared with the online estimates, the truth and the device's reference
attitude where the log has them (:func:`agreement_table`). See ``docs/reanalysis.md``.

Modules:

- :mod:`~.source` — the log and its channels on a grid at its own rate or ``--dt``
  (:class:`Source`, :func:`resolve_source`, :class:`Grid`, :func:`build_grid`,
  :func:`log_period`);
- :mod:`~.axes` — the axis and sign check (:func:`check_axes`, :class:`AxisFinding`);
- :mod:`~.replay` — replay of the online estimators (:func:`resolve_params`,
  :func:`replay_kalman`, :func:`replay_controller`);
- :mod:`~.offline_kalman` — the vectorised attitude filter;
- :mod:`~.cog` — CoG identification (:func:`replay_cog`, :func:`batch_offset`);
- :mod:`~.analyse` — the reanalysis itself (:func:`reanalyze`, :class:`Reanalysis`,
  :func:`agreement`, :func:`agreement_table`);
- :mod:`~.outputs` — what it writes (:func:`write_outputs`: data, figures with event markers,
  ``report.md`` and ``report.html``).

May import: :mod:`scorpio.pipeline.sim`, :mod:`scorpio.pipeline.logs`,
:mod:`scorpio.pipeline.metrics`, :mod:`scorpio.pipeline.output`,
:mod:`scorpio.controllers`, :mod:`scorpio.errors`, :mod:`scorpio.config` (the ``--set``
rule) and :mod:`scorpio.data`.
"""

from scorpio.pipeline.reanalysis.analyse import Reanalysis, agreement, agreement_table, reanalyze
from scorpio.pipeline.reanalysis.axes import AxisError, AxisFinding, check_axes
from scorpio.pipeline.reanalysis.cog import batch_offset, replay_cog
from scorpio.pipeline.reanalysis.offline_kalman import KF_KEYS
from scorpio.pipeline.reanalysis.outputs import write_outputs
from scorpio.pipeline.reanalysis.replay import replay_controller, replay_kalman, resolve_params
from scorpio.pipeline.reanalysis.source import (
    Grid,
    Source,
    build_grid,
    log_period,
    resolve_source,
)

__all__ = ["KF_KEYS", "AxisError", "AxisFinding", "Grid", "Reanalysis", "Source",
           "agreement", "agreement_table", "batch_offset", "build_grid", "check_axes",
           "log_period", "reanalyze", "replay_cog", "replay_controller", "replay_kalman",
           "resolve_params", "resolve_source", "write_outputs"]
