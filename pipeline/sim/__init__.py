"""Co-simulation: the runner, scenarios and run directories.

:mod:`~.runner` steps the plant FMU (:mod:`scorpio.fmu.driver`) and a controller
(:mod:`scorpio.controllers`) at the controller period, applying a scenario's events
(:mod:`~.scenario`); :mod:`~.rundir` writes and reads a run's directory (``run.json``,
``timeseries.parquet``, logs).

May import: :mod:`scorpio.controllers`, :mod:`scorpio.fmu`, :mod:`scorpio.config`,
:mod:`scorpio.errors`, :mod:`scorpio.data`, :mod:`scorpio.pipeline.metrics`,
:mod:`scorpio.pipeline.output` and :mod:`scorpio.pipeline.logs` (the writers).
"""
