"""``scorpio fmu``: build the plant FMU."""

from __future__ import annotations

from pathlib import Path

import typer

from scorpio.pipeline.cli._common import Json, print_json

fmu_app = typer.Typer(no_args_is_help=True, help="The plant FMU (ScorpioPlant.fmu).")


@fmu_app.command("build")
def build(
    fmi_version: int = typer.Option(2, "--fmi-version", help="FMI version: 2 or 3."),
    out: Path | None = typer.Option(
        None, "--out", help="Where to write the FMU (default: the FMU cache)."
    ),
    json_out: Json = False,
) -> None:
    """Compile and zip ScorpioPlant.fmu with the system C compiler; print its path."""
    from scorpio.errors import ConfigError
    from scorpio.fmu.build import build_fmu

    if fmi_version not in (2, 3):
        raise ConfigError(f"--fmi-version: expected 2 or 3, got {fmi_version}")
    if out is not None:
        _claim_fmu_out(out)
    path = build_fmu(fmi_version, out)
    if json_out:
        print_json({"fmu": path, "fmi_version": fmi_version})
    else:
        print(path)


def _claim_fmu_out(out: Path) -> None:
    """The output policy for ``--out``: a ``.fmu`` file path may replace only an FMU
    (a zip archive) and never a symbolic link; any other path is a directory claimed
    like every command's output (:func:`scorpio.pipeline.output.claim_output`)."""
    import os
    import zipfile

    from scorpio.pipeline.output import OutputError, claim_output

    if out.suffix.lower() == ".fmu" and not out.is_dir():
        if os.path.islink(out):
            raise OutputError(f"{out}: is a symbolic link; nothing was changed")
        if out.exists() and not zipfile.is_zipfile(out):
            raise OutputError(f"{out}: exists and is not an FMU; nothing was changed")
        return
    claim_output(out, "fmu")


def register(app: typer.Typer) -> None:
    """Add the ``fmu`` command group to the ``scorpio`` app."""
    app.add_typer(fmu_app, name="fmu")
