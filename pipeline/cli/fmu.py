"""``scorpio fmu``: build the plant FMU."""

from __future__ import annotations

from pathlib import Path

import typer

fmu_app = typer.Typer(no_args_is_help=True, help="The plant FMU (ScorpioPlant.fmu).")


@fmu_app.command("build")
def build(
    fmi_version: int = typer.Option(2, "--fmi-version", help="FMI version: 2 or 3."),
    out: Path | None = typer.Option(
        None, "--out", help="Where to write the FMU (default: the FMU cache)."
    ),
) -> None:
    """Compile and zip ScorpioPlant.fmu with the system C compiler; print its path."""
    from scorpio.errors import ConfigError
    from scorpio.fmu.build import build_fmu

    if fmi_version not in (2, 3):
        raise ConfigError(f"--fmi-version: expected 2 or 3, got {fmi_version}")
    print(build_fmu(fmi_version, out))


def register(app: typer.Typer) -> None:
    """Add the ``fmu`` command group to the ``scorpio`` app."""
    app.add_typer(fmu_app, name="fmu")
