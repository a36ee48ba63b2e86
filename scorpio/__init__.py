"""Scorpio ANC: co-simulation and log analysis for the Scorpio self-balancing robot's
adaptive nonlinear controller (Su et al.).

Subpackages: :mod:`scorpio.fmu` (the plant FMU), :mod:`scorpio.controllers`
(ANC, PID, LQR) and :mod:`scorpio.pipeline` (runner, logs, reanalysis, metrics, CLI).
"""


def __getattr__(name: str) -> str:
    """``scorpio.__version__``: the installed distribution's version, so that
    ``pyproject.toml`` is the only place it is written. Looked up on first use:
    ``importlib.metadata`` costs ~50 ms to import, which every ``import scorpio.errors``
    (each command, each batch worker) would otherwise pay."""
    if name == "__version__":
        from importlib.metadata import version

        value: str = version("scorpio-anc")
        globals()["__version__"] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
