"""Controllers of the Scorpio robot: the paper's ANC, its PID baseline, an LQR and an LQI.

``make_controller("anc")`` builds a controller from its parameter file
(``data/controllers/<name>.toml``) with optional dotted-key overrides.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from scorpio.controllers.base import Actuation, Command, Controller, Measurement
from scorpio.errors import ConfigError

#: Names accepted by :func:`make_controller`.
CONTROLLERS: tuple[str, ...] = ("anc", "pid", "lqr", "lqi")

__all__ = ["CONTROLLERS", "Actuation", "Command", "Controller", "Measurement",
           "build_controller", "make_controller"]


def controller_class(name: str) -> type[Controller]:
    """The class of controller ``name`` (``anc``, ``pid``, ``lqr`` or ``lqi``)."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
    if name == "anc":
        from scorpio.controllers.anc import ANC

        return ANC
    if name == "pid":
        from scorpio.controllers.pid import PID

        return PID
    if name == "lqr":
        from scorpio.controllers.lqr import LQR

        return LQR
    from scorpio.controllers.lqr import LQI

    return LQI


def build_controller(name: str, params: Mapping[str, Any]) -> Controller:
    """Controller ``name`` from a complete, validated parameter set.

    ``params`` is what :func:`scorpio.controllers.params.load_params` returns, or what a
    run recorded (``run.json["controller"]["params"]``): the reanalysis rebuilds a
    run's controller from it to replay it.
    """
    return controller_class(name)(params)


def make_controller(name: str, overrides: Mapping[str, Any] | None = None,
                    params_file: str | Path | None = None) -> Controller:
    """Build controller ``name`` from its parameters.

    Parameters
    ----------
    name : {"anc", "pid", "lqr", "lqi"}
    overrides : mapping, optional
        Dotted keys, e.g. ``{"attitude.k1": 40.0, "eso.enabled": False}``.
    params_file : path, optional
        Parameter file instead of ``data/controllers/<name>.toml``.

    Raises
    ------
    ConfigError
        Unknown name, or an invalid parameter file or override.
    """
    controller_class(name)  # an unknown name fails before its file is looked for
    from scorpio.controllers.params import default_file, load_params

    params = load_params(name, params_file, overrides)
    try:
        return build_controller(name, params)
    except ConfigError as exc:
        # a setting valid key by key but refused as a whole (an unstable ESO, an LQR
        # without solution) is reported against the file it came from
        source = Path(params_file) if params_file is not None else default_file(name)
        where = f"{source}" + (" (with overrides)" if overrides else "")
        raise ConfigError(f"{where}: {exc}") from None
