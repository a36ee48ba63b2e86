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
    if out is not None and _is_fmu_file(out):
        from scorpio.pipeline.output import output_file

        # the output policy for one file: never a file scorpio did not write, a link or a
        # path inside a run directory; the FMU is zipped into a temporary file beside it
        with output_file(out, "fmu") as tmp:
            build_fmu(fmi_version, tmp)
        path = out
    else:
        if out is not None:
            from scorpio.pipeline.output import claim_output

            claim_output(out, "fmu")
        path = build_fmu(fmi_version, out)
    if json_out:
        print_json({"fmu": path, "fmi_version": fmi_version})
    else:
        print(path)


def _is_fmu_file(out: Path) -> bool:
    """``--out FILE.fmu`` names the FMU file itself (a file, or a link, under the output
    policy for one file); any other path is a directory claimed like every command's
    output (:func:`scorpio.pipeline.output.claim_output`)."""
    import os

    return out.suffix.lower() == ".fmu" and (os.path.islink(out) or not out.is_dir())


def register(app: typer.Typer) -> None:
    """Add the ``fmu`` command group to the ``scorpio`` app."""
    app.add_typer(fmu_app, name="fmu")
