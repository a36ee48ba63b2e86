"""The ScorpioPlant FMU's variables, read from the one table ``fmu/variables.toml``.

Everything that lists the FMU's variables (both ``modelDescription.xml`` files, the C
header of value references, the runner's input/output lists) derives from this table.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from scorpio.config import Field, load_toml, validate
from scorpio.errors import ConfigError

TABLE = Path(__file__).with_name("variables.toml")

_SCHEMA = {
    "name": Field(str),
    "type": Field(str, choices=("Real", "Integer", "Boolean")),
    "causality": Field(str, choices=("parameter", "input", "output")),
    "variability": Field(str, choices=("fixed", "tunable", "continuous", "discrete")),
    "unit": Field(str, default=""),
    "start": Field((float, int, bool)),
    "description": Field(str),
    "source": Field(str, choices=("paper", "chosen", "derived")),
    "min": Field(float, default=None, doc="smallest physical value (SI)"),
    "min_exclusive": Field(bool, default=False, doc="the value must exceed min"),
    "max": Field(float, default=None, doc="largest physical value (SI)"),
}


@dataclass(frozen=True)
class Variable:
    """One FMU variable (a row of ``variables.toml``); ``vr`` is its value reference."""

    name: str
    type: str
    causality: str
    variability: str
    unit: str
    start: float | int | bool
    description: str
    source: str
    vr: int
    min: float | None = None
    min_exclusive: bool = False
    max: float | None = None

    def range_error(self, value: float) -> str | None:
        """Why ``value`` is outside the physical range, or None when it is inside."""
        if self.min is not None and (value <= self.min if self.min_exclusive
                                     else value < self.min):
            return f"must be {'>' if self.min_exclusive else '>='} {self.min:g}"
        if self.max is not None and value > self.max:
            return f"must be <= {self.max:g}"
        return None


@lru_cache(maxsize=1)
def load_variables(path: str | Path = TABLE) -> tuple[Variable, ...]:
    """Read and validate the variable table; value references follow table order from 1."""
    raw = load_toml(path)
    rows = raw.get("variable")
    if not isinstance(rows, list) or not rows:
        raise ConfigError(f"{path}: expected a list of [[variable]] tables")
    out = []
    seen = set()
    for i, row in enumerate(rows):
        v = validate(row, _SCHEMA, f"{path}", prefix=f"variable[{i}].")
        if v["name"] in seen:
            raise ConfigError(f"{path}: key 'variable[{i}].name': duplicate name {v['name']!r}")
        seen.add(v["name"])
        out.append(Variable(vr=i + 1, **v))
    return tuple(out)


def variables_by_name() -> dict[str, Variable]:
    """The table as ``{name: Variable}``."""
    return {v.name: v for v in load_variables()}


def default_parameters() -> dict[str, float | int | bool]:
    """Start values of every parameter, ``{name: value}`` in SI units."""
    return {v.name: v.start for v in load_variables() if v.causality == "parameter"}


def names(causality: str) -> tuple[str, ...]:
    """Names of the variables of one causality (``"input"``, ``"output"``, ``"parameter"``)."""
    return tuple(v.name for v in load_variables() if v.causality == causality)
