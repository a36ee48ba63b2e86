"""The project's data files, shipped as package data of ``scorpio.data``.

The DBC, scenarios, controller parameters, batch specs, signal maps, claims and
baselines live in the repository's ``data/`` folder, which setuptools maps onto this
package (editable and regular installs alike). Every module finds them through
:func:`data_path`, so no module computes the folder from its own location.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

#: The data folder (``data/`` in a checkout).
DATA_DIR = Path(str(resources.files(__name__)))

#: The project's own CAN bus description, used by the CAN writer and the reanalysis.
SCORPIO_DBC = DATA_DIR / "scorpio.dbc"


def data_path(*parts: str) -> Path:
    """The path of a shipped data file, e.g. ``data_path("scenarios", "stand.toml")``."""
    return DATA_DIR.joinpath(*parts)
