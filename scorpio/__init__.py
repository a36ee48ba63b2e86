"""Scorpio ANC: co-simulation and log analysis for the Scorpio self-balancing robot's
adaptive nonlinear controller (Su et al.).

The public API is here, as ``scorpio.NAME`` (``docs/api.md``): :func:`simulate`,
:func:`run_batch`, :func:`reanalyze`, :func:`decode`, :func:`open_log`, :func:`identify`,
:func:`tune`, :func:`evaluate_claims`, :func:`check`, :func:`load_scenario`,
:func:`make_controller` and the result types :class:`RunResult`, :class:`RunDir`,
:class:`RunData`, :class:`Reanalysis`, :class:`CheckResult`. They are defined in
:mod:`scorpio.api` and imported on first use (PEP 562), so ``import scorpio`` loads
neither numpy, pandas nor fmpy.

Subpackages: :mod:`scorpio.fmu` (the plant FMU), :mod:`scorpio.controllers`
(ANC, PID, LQR) and :mod:`scorpio.pipeline` (runner, logs, reanalysis, metrics, CLI).
"""


#: The names :mod:`scorpio.api` gives, loaded on first access.
_API = ("simulate", "run_batch", "reanalyze", "decode", "open_log", "identify", "tune",
        "evaluate_claims", "check", "load_scenario", "make_controller",
        "RunResult", "RunDir", "RunData", "Reanalysis", "CheckResult")


def __getattr__(name: str) -> object:
    """``scorpio.__version__`` and the API's names, each looked up on first use (PEP 562).

    ``__version__`` is the installed distribution's, so that ``pyproject.toml`` is the
    only place it is written (``importlib.metadata`` costs ~50 ms to import, which every
    ``import scorpio.errors`` — each command, each batch worker — would otherwise pay);
    an API name imports :mod:`scorpio.api`."""
    if name == "__version__":
        from importlib.metadata import version

        value: object = version("scorpio-anc")
    elif name in _API:
        import importlib

        value = getattr(importlib.import_module("scorpio.api"), name)
    else:
        raise AttributeError(f"module 'scorpio' has no attribute {name!r}")
    globals()[name] = value  # the next access is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API, "__version__"})
