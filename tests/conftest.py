"""Shared test fixtures (keep this file minimal; each part adds only what it shares)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu2() -> Path:
    """Path of the up-to-date FMI 2.0 ``ScorpioPlant.fmu`` (built into the cache if needed)."""
    from scorpio.fmu.build import fmu_path

    return fmu_path(2)


@pytest.fixture(scope="session")
def fmu3() -> Path:
    """Path of the up-to-date FMI 3.0 ``ScorpioPlant.fmu`` (built into the cache if needed)."""
    from scorpio.fmu.build import fmu_path

    return fmu_path(3)


@pytest.fixture(scope="session", params=[2, 3], ids=["fmi2", "fmi3"])
def fmu_any(request: pytest.FixtureRequest, fmu2: Path, fmu3: Path) -> Path:
    """Each of the two FMUs in turn."""
    return fmu2 if request.param == 2 else fmu3
