"""Every physical range of ``fmu/variables.toml`` is enforced by the FMU itself.

The table is the one source of the ranges: ``fmu/build.py`` generates them into the C
table, ``sm_check_value`` (``fmu/src/model.c``) refuses a value outside. Through fmpy
on the real built FMU, FMI 2.0 and 3.0: for each variable with a min or a max, a value
just outside the bound (the next double, or the bound itself when it is exclusive; the
next integer for an Integer) is refused with fmi2Error / fmi3Error, a message naming the
variable and the instance left in the error state with the value not stored; a value
just inside is accepted, and a parameter so set passes initialization. The pipeline's
own check (:meth:`~scorpio.fmu.variables.Variable.range_error`) agrees on every value,
and a variable without a range takes any finite value (no range hidden in the C code).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from scorpio.fmu.driver import FMUStatusError, Plant
from scorpio.fmu.variables import Variable, load_variables

ERROR = 3
VARIABLES = [v for v in load_variables() if v.causality != "output" and v.type != "Boolean"]
RANGED = [v for v in VARIABLES if v.min is not None or v.max is not None]
UNRANGED = [v for v in VARIABLES if v.min is None and v.max is None]


def edge_values(v: Variable) -> list[tuple[str, float | int, bool]]:
    """(bound, value, inside) just outside and just inside each of ``v``'s bounds."""
    out: list[tuple[str, float | int, bool]] = []
    integer = v.type == "Integer"
    if v.min is not None:
        lo = v.min
        if integer:
            outside, inside = (lo, lo + 1) if v.min_exclusive else (lo - 1, lo)
        elif v.min_exclusive:
            outside, inside = lo, math.nextafter(lo, math.inf)
        else:
            outside, inside = math.nextafter(lo, -math.inf), lo
        out += [("min", outside, False), ("min", inside, True)]
    if v.max is not None:
        hi = v.max
        outside = hi + 1 if integer else math.nextafter(hi, math.inf)
        out += [("max", outside, False), ("max", hi, True)]
    return [(b, int(x) if integer else x, inside) for b, x, inside in out]


def _set(plant: Plant, v: Variable, value: float | int) -> None:
    """Set ``v`` where it may be set: a parameter after instantiation, an input in step
    mode (after a reset, so that an earlier refusal's error state is left)."""
    plant.fmu.reset()
    plant.t = 0.0
    if v.causality == "input":
        plant.initialize()
    plant.set(**{v.name: value})


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def plant(request: pytest.FixtureRequest, fmu2: Path, fmu3: Path):
    """One instance of each FMU, reset before every case."""
    with Plant(fmu2 if request.param == 2 else fmu3, initialize=False) as p:
        yield p


def test_the_table_has_ranges_to_check() -> None:
    assert len(RANGED) >= 30
    names = {v.name for v in RANGED}
    assert {"M", "theta_fall", "enc_cpr", "payload_mass", "h_F"} <= names
    assert next(v for v in RANGED if v.name == "payload_mass").min == 0.0


@pytest.mark.parametrize("var", RANGED, ids=[v.name for v in RANGED])
def test_every_range_is_enforced_by_the_fmu(plant: Plant, var: Variable) -> None:
    for bound, value, inside in edge_values(var):
        # the pipeline's check (before the FMU is instantiated) says the same
        assert (var.range_error(value) is None) == inside, (var.name, bound, value)
        n = len(plant.messages)
        if inside:
            _set(plant, var, value)
            assert plant.get(var.name)[0] == value
            if var.causality == "parameter":
                plant.initialize()  # exitInitializationMode checks every parameter again
            else:
                plant.step()  # the step checks every input again
            continue
        with pytest.raises(FMUStatusError) as exc:
            _set(plant, var, value)
        assert exc.value.status == ERROR, (var.name, bound, value)
        new = [m for s, m in plant.messages[n:] if s == ERROR]
        assert any(f"{var.name} = " in m and "is not physical" in m for m in new), new
        assert plant.get(var.name)[0] == var.start  # not stored
        with pytest.raises(FMUStatusError, match="not allowed in the error state"):
            plant.set(**{var.name: var.start})


@pytest.mark.parametrize("var", UNRANGED, ids=[v.name for v in UNRANGED])
def test_a_variable_without_a_range_takes_any_finite_value(plant: Plant, var: Variable) -> None:
    extremes = (-(2**31), 2**31 - 1) if var.type == "Integer" else (-1e300, 1e300, -0.0)
    for value in extremes:
        _set(plant, var, value)
        assert plant.get(var.name)[0] == value
