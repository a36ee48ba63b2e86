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

import hashlib
import json
from collections.abc import Mapping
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


def plant_hash(values: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of a plant's values as canonical JSON (sorted keys): the identity of
    a plant, independent of the file's comments, layout or path (a copied or re-commented
    ``identified.toml`` is the same plant)."""
    blob = json.dumps({k: values[k] for k in sorted(values)}, sort_keys=True,
                      allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def plant_record(path: str | Path) -> dict[str, Any]:
    """What a command that ran on a plant file records of it (``study.json``'s ``plant``,
    the paper report's plant section): ``path`` as given, ``values`` (``{name: value}``,
    SI units of ``fmu/variables.toml``), ``sha256`` (:func:`plant_hash` of the values) and
    ``differs`` (``{name: [FMU default, value]}`` for every value that is not the FMU's
    default).

    Raises
    ------
    ConfigError
        As :func:`load_plant_file`.
    """
    from scorpio.fmu.variables import default_parameters

    values = load_plant_file(path)
    defaults = default_parameters()
    return {"path": str(path), "values": values, "sha256": plant_hash(values),
            "differs": {k: [defaults[k], v] for k, v in values.items()
                        if defaults.get(k) != v}}


def plant_text(record: Mapping[str, Any] | None, limit: int | None = None) -> str:
    """One line naming a plant of :func:`plant_record`: ``identified.toml (sha256
    1a2b3c4d5e6f; differs from the FMU defaults: L 0.21 -> 0.2522, ...)``; ``the FMU's
    default plant`` for None. ``limit``: at most this many differing values listed."""
    if record is None:
        return "the FMU's default plant (fmu/variables.toml)"
    diff = list(record["differs"].items())
    shown = diff if limit is None else diff[:limit]
    text = ", ".join(f"{k} {a:.6g} -> {b:.6g}" if isinstance(b, float) else f"{k} {a} -> {b}"
                     for k, (a, b) in shown)
    if len(shown) < len(diff):
        text += f", and {len(diff) - len(shown)} more"
    return (f"{record['path']} (sha256 {record['sha256'][:12]}; "
            + (f"differs from the FMU defaults: {text})" if diff else
               "every value equals the FMU default)"))
