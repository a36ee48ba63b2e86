"""Plant parameter files: an FMU parameter set written as TOML (``scorpio identify``'s
``identified.toml``), read by ``scorpio simulate --plant FILE`` and a batch spec's
``plant = "FILE"``.

Format: a ``[plant]`` table of FMU parameter names (``fmu/variables.toml``) and values;
any other top-level table (``[identified]``: where the values came from) is information
and ignored::

    [plant]
    L = 0.2231        # m
    J_p = 27.1        # kg.m2
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from scorpio.config import load_toml
from scorpio.errors import ConfigError


def load_plant_file(path: str | Path) -> dict[str, Any]:
    """The FMU parameter values of a plant file, ``{name: value}``, checked against the
    FMU's variable table (names, types; ``seed``, ``noise``, ``theta0`` are the run's).

    Raises
    ------
    ConfigError
        Missing file, no ``[plant]`` table, an unknown parameter or a wrong type.
    """
    from scorpio.pipeline.sim.scenario import _validate_plant

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: plant file not found")
    raw = load_toml(p)
    if "plant" not in raw:
        raise ConfigError(f"{p}: no [plant] table (a plant file holds FMU parameters "
                          "under [plant])")
    return _validate_plant(raw["plant"], str(p))


def plant_overrides(path: str | Path) -> dict[str, Any]:
    """The plant file as run overrides, ``{"plant.NAME": value}``."""
    return {f"plant.{k}": v for k, v in load_plant_file(path).items()}
