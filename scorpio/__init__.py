"""Scorpio ANC: co-simulation and log analysis for the Scorpio self-balancing robot's
adaptive nonlinear controller (Su et al.).

Subpackages: :mod:`scorpio.fmu` (the plant FMU), :mod:`scorpio.controllers`
(ANC, PID, LQR) and :mod:`scorpio.pipeline` (runner, logs, reanalysis, metrics, CLI).
"""

__version__ = "0.1.0"
