"""Build ``ScorpioPlant.fmu`` (FMI 2.0 or 3.0 co-simulation) from ``fmu/src`` and the table.

Everything that describes the FMU's variables is generated here from the one table
``fmu/variables.toml``: the C header of value references, start values and physical
ranges (``scorpio_vars.h``, written into the build directory only; the ranges are the
ones the FMU's setters enforce, ``sm_check_value`` in ``model.c``) and both
``modelDescription.xml`` files. The FMI headers are those of the installed fmpy package
(``fmpy/c-code``); nothing is vendored.

The archive holds::

    modelDescription.xml
    binaries/<platform>/ScorpioPlant.so
    sources/            model.c model.h instance.c instance.h batch.c batch.h
                        fmi<v>.c scorpio_vars.h
                        (+ buildDescription.xml, FMI 3)
    documentation/      index.html, ScorpioPlant_ref.csv (the reference result)

Beside the FMI functions the shared library exports one more symbol, the batch step
``scorpio_batch_step`` (:data:`EXTRA_EXPORTS`; docs/model.md, "Batch step").

The reference result follows the FMI cross-check convention ``<model>_ref.csv`` (first
column ``time``, then the outputs) and is placed in ``documentation/``, where FMI tools
and users look for it; ``documentation/index.html`` states the run's settings.

Users never build by hand: :func:`fmu_path` returns an up-to-date FMU from a cache keyed
by a content hash of the sources, the table and this file.
"""

from __future__ import annotations

import hashlib
import html
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Sequence
from pathlib import Path

from scorpio.errors import ConfigError, FMUError
from scorpio.fmu.variables import TABLE, Variable, load_variables

MODEL_NAME = "ScorpioPlant"
SRC_DIR = Path(__file__).with_name("src")
#: The C files compiled into every FMU beside the FMI version's file (fmi2.c or fmi3.c,
#: which maps its API onto the instance layer): the model core, the instance layer shared
#: by both versions, and the batch step (an extra entry point, docs/model.md "Batch step").
C_SOURCES = ("model.c", "instance.c", "batch.c")
CORE_SOURCES = (*C_SOURCES, "model.h", "instance.h", "batch.h")
#: What the shared library exports beside the FMI functions (batch.h).
EXTRA_EXPORTS = ("scorpio_batch_step",)
CFLAGS = ("-Wall", "-Wextra", "-Werror", "-fvisibility=hidden", "-O2", "-fPIC", "-shared")

#: Settings of the reference run shipped in the FMU (noise off, so it is exact).
REFERENCE_RUN = {"start_values": {"theta0": 0.05, "noise": False}, "stop_time": 1.0,
                 "output_interval": 0.005}

_ZIP_DATE = (2020, 1, 1, 0, 0, 0)  # fixed timestamps: equal builds give equal archives


def _check_version(fmi_version: int) -> int:
    if fmi_version not in (2, 3):
        raise FMUError(f"fmi_version: expected 2 or 3, got {fmi_version!r}")
    return int(fmi_version)


def glue_source(fmi_version: int) -> str:
    """File name of the FMI glue layer for ``fmi_version`` (``fmi2.c`` or ``fmi3.c``)."""
    return f"fmi{_check_version(fmi_version)}.c"


def fmi_headers_dir() -> Path:
    """The FMI C headers shipped with the installed fmpy (``fmpy/c-code``)."""
    import fmpy

    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file() or not (d / "fmi3Functions.h").is_file():
        raise FMUError(f"FMI headers not found in {d} (is fmpy installed completely?)")
    return d


def find_compiler() -> str:
    """The system C compiler: ``$CC`` if set, else the first of cc, gcc, clang on PATH."""
    cc = os.environ.get("CC")
    if cc:
        exe = shutil.which(cc.split()[0])
        if exe:
            return cc
        raise FMUError(f"no C compiler: $CC={cc!r} is not an executable on PATH")
    for name in ("cc", "gcc", "clang"):
        exe = shutil.which(name)
        if exe:
            return exe
    raise FMUError("no C compiler found: looked for $CC, cc, gcc and clang on PATH")


def content_hash(fmi_version: int) -> str:
    """SHA-256 over the C sources, the variable table, this file and the FMI version."""
    h = hashlib.sha256()
    files = [*(SRC_DIR / f for f in (*CORE_SOURCES, glue_source(fmi_version))), TABLE,
             Path(__file__)]
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    h.update(f"fmi{fmi_version}".encode())
    return h.hexdigest()


def token(fmi_version: int) -> str:
    """The FMU's GUID (FMI 2) / instantiation token (FMI 3), derived from the content."""
    return "{" + str(uuid.UUID(content_hash(fmi_version)[:32])) + "}"


# ---------------------------------------------------------------------- generation


def _c_start(v: Variable) -> str:
    if v.type == "Boolean":
        return "1.0" if v.start else "0.0"
    return repr(float(v.start))


def _c_range(v: Variable) -> str:
    """The range fields of a table row: has_min, min_exclusive, has_max, min, max.

    ``repr`` of a float is its shortest round-trip form, so the C double is the same
    double Python compares with in :meth:`Variable.range_error`.
    """
    lo = 0.0 if v.min is None else float(v.min)
    hi = 0.0 if v.max is None else float(v.max)
    return (f"{int(v.min is not None)}, {int(v.min_exclusive)}, {int(v.max is not None)}, "
            f"{lo!r}, {hi!r}")


def generate_header(variables: Sequence[Variable], tok: str) -> str:
    """C header with ``SM_VR_<name>`` value references, the token and the table rows
    (name, type, causality, start value and physical range: ``SmVarInfo`` of model.h)."""
    lines = [
        "/* Generated by fmu/build.py from fmu/variables.toml: do not edit. */",
        "#ifndef SCORPIO_VARS_H",
        "#define SCORPIO_VARS_H",
        f'#define SM_TOKEN "{tok}"',
        f"#define SM_NVARS {len(variables)}",
    ]
    lines += [f"#define SM_VR_{v.name} {v.vr}" for v in variables]
    rows = ['    {"time", \'R\', \'x\', 0.0, 0, 0, 0, 0.0, 0.0}']
    for v in variables:
        rows.append(f'    {{"{v.name}", \'{v.type[0]}\', \'{v.causality[0]}\', {_c_start(v)}, '
                    f'{_c_range(v)}}}')
    lines.append("#define SM_VAR_TABLE { \\")
    lines.append(", \\\n".join(rows) + " \\")
    lines.append("}")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def _xml_start(v: Variable) -> str:
    if v.type == "Boolean":
        return "true" if v.start else "false"
    if v.type == "Integer":
        return str(int(v.start))
    return repr(float(v.start))


def _attr(text: str) -> str:
    return html.escape(str(text), quote=True)


def _units(variables: Sequence[Variable]) -> list[str]:
    units = sorted({v.unit for v in variables if v.unit and v.type == "Real"})
    if not units:
        return []
    out = ["  <UnitDefinitions>"]
    out += [f'    <Unit name="{_attr(u)}"/>' for u in units]
    out.append("  </UnitDefinitions>")
    return out


_DESCRIPTION = ("Scorpio robot in self-balancing mode: planar wheel-pendulum with decoupled "
                "yaw, current-controlled hub-motor drivers, IMU, encoders and compass "
                "(Su et al., corrected; see docs/model.md)")


def model_description_fmi2(variables: Sequence[Variable], tok: str) -> str:
    """``modelDescription.xml`` for FMI 2.0 co-simulation."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{MODEL_NAME}" guid="{tok}"',
        f'  description="{_attr(_DESCRIPTION)}" generationTool="scorpio.fmu.build"',
        '  variableNamingConvention="flat" numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{MODEL_NAME}" needsExecutionTool="false"',
        '    canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false"',
        '    maxOutputDerivativeOrder="0" canRunAsynchronuously="false"',
        '    canBeInstantiatedOnlyOncePerProcess="false"',
        '    canNotUseMemoryManagementFunctions="true"',
        '    canGetAndSetFMUstate="true" canSerializeFMUstate="true"',
        '    providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *[f'      <File name="{f}"/>' for f in C_SOURCES],
        '      <File name="fmi2.c"/>',
        "    </SourceFiles>",
        "  </CoSimulation>",
        *_units(variables),
        '  <DefaultExperiment startTime="0.0" stopTime="1.0" stepSize="0.005"/>',
        "  <ModelVariables>",
    ]
    for v in variables:
        out.append(
            f'    <ScalarVariable name="{_attr(v.name)}" valueReference="{v.vr}" '
            f'causality="{v.causality}" variability="{v.variability}" '
            f'description="{_attr(v.description)}">'
        )
        attrs = []
        if v.type == "Real" and v.unit:
            attrs.append(f'unit="{_attr(v.unit)}"')
        if v.causality != "output":
            attrs.append(f'start="{_xml_start(v)}"')
        out.append(f"      <{v.type} {' '.join(attrs)}/>".replace(" />", "/>"))
        out.append("    </ScalarVariable>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [v for v in variables if v.causality == "output"]
    out.append("    <Outputs>")
    out += [f'      <Unknown index="{v.vr}"/>' for v in outputs]  # index = vr (table order)
    out.append("    </Outputs>")
    out.append("    <InitialUnknowns>")
    out += [f'      <Unknown index="{v.vr}"/>' for v in outputs]
    out.append("    </InitialUnknowns>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


_FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def model_description_fmi3(variables: Sequence[Variable], tok: str) -> str:
    """``modelDescription.xml`` for FMI 3.0 co-simulation (``time`` at value reference 0)."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName="{MODEL_NAME}" '
        f'instantiationToken="{tok}"',
        f'  description="{_attr(_DESCRIPTION)}" generationTool="scorpio.fmu.build"',
        '  variableNamingConvention="flat">',
        f'  <CoSimulation modelIdentifier="{MODEL_NAME}" needsExecutionTool="false"',
        '    canBeInstantiatedOnlyOncePerProcess="false"',
        '    canGetAndSetFMUState="true" canSerializeFMUState="true"',
        '    providesDirectionalDerivatives="false" providesAdjointDerivatives="false"',
        '    canHandleVariableCommunicationStepSize="true" maxOutputDerivativeOrder="0"',
        '    providesIntermediateUpdate="false" mightReturnEarlyFromDoStep="false"',
        '    hasEventMode="false"/>',
        *_units(variables),
        '  <DefaultExperiment startTime="0.0" stopTime="1.0" stepSize="0.005"/>',
        "  <ModelVariables>",
        '    <Float64 name="time" valueReference="0" causality="independent" '
        'variability="continuous" description="Simulation time" unit="s"/>',
    ]
    for v in variables:
        attrs = [f'name="{_attr(v.name)}"', f'valueReference="{v.vr}"',
                 f'causality="{v.causality}"', f'variability="{v.variability}"',
                 f'description="{_attr(v.description)}"']
        if v.type == "Real" and v.unit:
            attrs.append(f'unit="{_attr(v.unit)}"')
        if v.causality != "output":
            attrs.append(f'start="{_xml_start(v)}"')
        out.append(f"    <{_FMI3_TYPES[v.type]} {' '.join(attrs)}/>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [v for v in variables if v.causality == "output"]
    out += [f'    <Output valueReference="{v.vr}"/>' for v in outputs]
    out += [f'    <InitialUnknown valueReference="{v.vr}"/>' for v in outputs]
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    # "s" for time is a unit too
    text = "\n".join(out) + "\n"
    if '<Unit name="s"/>' not in text:
        text = text.replace("  <UnitDefinitions>\n", '  <UnitDefinitions>\n    <Unit name="s"/>\n')
    return text


def build_description_fmi3() -> str:
    """``sources/buildDescription.xml`` (FMI 3.0): how to compile ``sources/``."""
    files = (*C_SOURCES, "fmi3.c")
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiBuildDescription fmiVersion="3.0">',
        f'  <BuildConfiguration modelIdentifier="{MODEL_NAME}">',
        '    <SourceFileSet language="C99">',
        *[f'      <SourceFile name="{f}"/>' for f in files],
        "    </SourceFileSet>",
        '    <Library name="m"/>',
        "  </BuildConfiguration>",
        "</fmiBuildDescription>",
    ]
    return "\n".join(lines) + "\n"


def documentation_html(variables: Sequence[Variable], fmi_version: int) -> str:
    """``documentation/index.html``: what the model is and its variables."""
    rows = "\n".join(
        f"<tr><td>{html.escape(v.name)}</td><td>{v.causality}</td><td>{v.type}</td>"
        f"<td>{html.escape(v.unit)}</td><td>{'' if v.causality == 'output' else v.start}"
        f"</td><td>{v.source}</td><td>{html.escape(v.description)}</td></tr>"
        for v in variables
    )
    ref = REFERENCE_RUN
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{MODEL_NAME}</title></head><body>
<h1>{MODEL_NAME} (FMI {fmi_version}.0 co-simulation)</h1>
<p>{html.escape(_DESCRIPTION)}.</p>
<p>Integration: fixed-step RK4 sub-steps of at most min(1 ms, tau_i) inside each doStep;
any communication step size is accepted. Sensors are sampled at every communication
point. The derivation and every parameter's source are in the project's
<code>docs/model.md</code>.</p>
<p>Reference result: <code>{MODEL_NAME}_ref.csv</code> in this folder, an open-loop run
of {ref['stop_time']} s with output interval {ref['output_interval']} s, no inputs, and
start values {html.escape(str(ref['start_values']))} (all others default).</p>
<table border="1"><tr><th>name</th><th>causality</th><th>type</th><th>unit</th>
<th>start</th><th>source</th><th>description</th></tr>
{rows}
</table></body></html>
"""


# ---------------------------------------------------------------------- build


def _platform(fmi_version: int) -> str:
    import fmpy

    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


def _shared_suffix() -> str:
    if sys.platform == "darwin":
        return ".dylib"
    if sys.platform.startswith("win"):
        return ".dll"
    return ".so"


def _compile(stage: Path, fmi_version: int) -> Path:
    cc = find_compiler()
    bindir = stage / "binaries" / _platform(fmi_version)
    bindir.mkdir(parents=True)
    lib = bindir / (MODEL_NAME + _shared_suffix())
    src = stage / "sources"
    cmd = [*cc.split(), *CFLAGS, "-std=c99", f"-I{src}", f"-I{fmi_headers_dir()}",
           *(str(src / f) for f in (*C_SOURCES, glue_source(fmi_version))), "-o", str(lib),
           "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise FMUError(f"cannot run the C compiler {cc!r}: {exc.strerror}") from None
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        raise FMUError(f"compiling {MODEL_NAME} failed ({cc}): {first}")
    return lib


def _reference_csv(stage: Path, dest: Path) -> None:
    """Simulate the staged (unzipped) FMU with fmpy and write the reference CSV."""
    import fmpy
    from fmpy.util import write_csv

    ref = REFERENCE_RUN
    result = fmpy.simulate_fmu(str(stage), start_values=dict(ref["start_values"]),
                               stop_time=ref["stop_time"],
                               output_interval=ref["output_interval"], fmi_type="CoSimulation")
    write_csv(str(dest), result)


def _zip_dir(stage: Path, out: Path) -> None:
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(stage.rglob("*")):
            if p.is_file():
                info = zipfile.ZipInfo(p.relative_to(stage).as_posix(), date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, p.read_bytes())


def build_fmu(fmi_version: int = 2, out: Path | None = None) -> Path:
    """Compile and zip ``ScorpioPlant.fmu``.

    Parameters
    ----------
    fmi_version : {2, 3}
        FMI version of the archive (FMI 2.0 or FMI 3.0 co-simulation).
    out : Path, optional
        Where to write the FMU; default: this version's entry in the cache
        (see :func:`fmu_path`). The file is written under a temporary name in the same
        directory and renamed, so no reader ever sees a half-written FMU.

    Returns
    -------
    Path
        The FMU written.

    Raises
    ------
    FMUError
        No C compiler, missing FMI headers, or a compilation error (one line).
    """
    v = _check_version(fmi_version)
    out = Path(out) if out is not None else _cache_entry(v)
    if out.is_dir():
        out = out / f"{MODEL_NAME}.fmu"
    out.parent.mkdir(parents=True, exist_ok=True)
    variables = load_variables()
    tok = token(v)
    with tempfile.TemporaryDirectory(prefix="scorpio-fmu-") as tmp:
        stage = Path(tmp) / MODEL_NAME
        src = stage / "sources"
        src.mkdir(parents=True)
        for f in (*CORE_SOURCES, glue_source(v)):
            shutil.copy2(SRC_DIR / f, src / f)
        (src / "scorpio_vars.h").write_text(generate_header(variables, tok))
        md = model_description_fmi2 if v == 2 else model_description_fmi3
        (stage / "modelDescription.xml").write_text(md(variables, tok), encoding="utf-8")
        if v == 3:
            (src / "buildDescription.xml").write_text(build_description_fmi3())
        _compile(stage, v)
        doc = stage / "documentation"
        doc.mkdir()
        (doc / "index.html").write_text(documentation_html(variables, v), encoding="utf-8")
        _reference_csv(stage, doc / f"{MODEL_NAME}_ref.csv")
        fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
        os.close(fd)
        try:
            _zip_dir(stage, Path(tmp_name))
            os.replace(tmp_name, out)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise
    return out


# ---------------------------------------------------------------------- cache


def cache_dir() -> Path:
    """Root of the FMU cache: ``$SCORPIO_CACHE/fmu`` if set, else ``~/.cache/scorpio/fmu``."""
    root = os.environ.get("SCORPIO_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "scorpio"
    return base / "fmu"


def _cache_entry(fmi_version: int) -> Path:
    key = content_hash(fmi_version)[:16]
    return cache_dir() / f"{key}-fmi{fmi_version}-{_platform(fmi_version)}" / f"{MODEL_NAME}.fmu"


def fmu_path(fmi_version: int = 2) -> Path:
    """Path of an up-to-date ``ScorpioPlant.fmu``, built into the cache only when needed.

    The cache entry is keyed by a content hash of the C sources, ``variables.toml`` and
    this file, so editing any of them gives a new build; an existing entry is complete
    (it was renamed into place after being written).
    """
    v = _check_version(fmi_version)
    entry = _cache_entry(v)
    if entry.is_file():
        return entry
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        # an unwritable SCORPIO_CACHE was a traceback: one line naming it (exit 2)
        raise ConfigError(f"SCORPIO_CACHE={os.environ.get('SCORPIO_CACHE', '~/.cache/scorpio')}"
                          f": cannot create the FMU cache {entry.parent} "
                          f"({exc.strerror or exc})") from None
    return build_fmu(v, entry)


def fmu_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of an FMU file, for the run records."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def safe_extract(fmu: str | Path, dest: str | Path) -> Path:
    """Unpack an FMU into ``dest``, refusing any entry that would land outside it.

    Raises
    ------
    FMUError
        An entry is absolute, has a drive letter or backslashes, or contains ``..``.
    """
    from pathlib import PurePosixPath

    dest = Path(dest)
    with zipfile.ZipFile(fmu) as zf:
        for name in zf.namelist():
            parts = PurePosixPath(name).parts
            if (name.startswith("/") or "\\" in name or ":" in name or ".." in parts
                    or not (dest / name).resolve().is_relative_to(dest.resolve())):
                raise FMUError(f"{fmu}: refusing to extract entry {name!r} (outside the FMU)")
        zf.extractall(dest)
    return dest
