"""Tuning of the controllers' gains on the real plant FMU, one procedure for every controller.

:mod:`~.procedure` holds the scenarios, the cost and the bounded search;
``python -m scorpio.pipeline.tuning pid`` runs it.

May import: :mod:`scorpio.pipeline.sim`, :mod:`scorpio.pipeline.batch`,
:mod:`scorpio.pipeline.metrics`, :mod:`scorpio.pipeline.output`, :mod:`scorpio.controllers`,
:mod:`scorpio.fmu`, :mod:`scorpio.config`, :mod:`scorpio.errors`, :mod:`scorpio.data`.
"""
