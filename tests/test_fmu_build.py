"""Building, caching and validating ScorpioPlant.fmu (FMI 2.0 and 3.0)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from scorpio.errors import FMUError
from scorpio.fmu import build
from scorpio.fmu.variables import load_variables


def test_validate_fmu_reports_no_problem(fmu_any: Path) -> None:
    assert validate_fmu(str(fmu_any)) == []


@pytest.mark.parametrize("version", [2, 3])
def test_archive_layout(version: int, fmu2: Path, fmu3: Path) -> None:
    path = fmu2 if version == 2 else fmu3
    names = set(zipfile.ZipFile(path).namelist())
    plat = "linux64" if version == 2 else "x86_64-linux"
    assert f"binaries/{plat}/ScorpioPlant.so" in names
    assert {"modelDescription.xml", "sources/model.c", "sources/model.h",
            f"sources/fmi{version}.c", "sources/scorpio_vars.h",
            "documentation/index.html", "documentation/ScorpioPlant_ref.csv"} <= names
    assert ("sources/buildDescription.xml" in names) == (version == 3)


def test_model_description_is_the_table(fmu_any: Path) -> None:
    md = read_model_description(str(fmu_any))
    got = {v.name: (v.valueReference, v.causality) for v in md.modelVariables
           if v.name != "time"}
    want = {v.name: (v.vr, v.causality) for v in load_variables()}
    assert got == want
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    if md.fmiVersion.startswith("3"):
        time = md.modelVariables[0]
        assert (time.name, time.valueReference, time.causality) == ("time", 0, "independent")


def test_reference_result_is_reproduced(fmu_any: Path) -> None:
    """The shipped CSV is the open-loop run of build.REFERENCE_RUN, reproduced exactly."""
    with zipfile.ZipFile(fmu_any) as zf:
        text = zf.read("documentation/ScorpioPlant_ref.csv").decode()
    header = text.splitlines()[0].replace('"', "").split(",")
    assert header[0] == "time"
    ref = np.genfromtxt(text.splitlines(), delimiter=",", names=True, dtype=None,
                        encoding=None)
    run = build.REFERENCE_RUN
    res = simulate_fmu(str(fmu_any), start_values=dict(run["start_values"]),
                       stop_time=run["stop_time"], output_interval=run["output_interval"])
    for name in ("x", "theta", "acc_x", "enc_left"):
        np.testing.assert_allclose(ref[name], res[name], rtol=1e-12, atol=1e-12)
    assert ref["theta"][0] == pytest.approx(0.05)


def test_fmu_path_is_cached_and_keyed_by_content(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("SCORPIO_CACHE", str(tmp_path))
    first = build.fmu_path(2)
    assert first.is_file() and tmp_path in first.parents
    stamp = first.stat().st_mtime_ns
    assert build.fmu_path(2) == first and first.stat().st_mtime_ns == stamp  # no rebuild
    # no temporary files are left behind in the cache entry's directory
    assert [p.name for p in first.parent.iterdir()] == ["ScorpioPlant.fmu"]
    assert len(build.fmu_sha256(first)) == 64


def test_concurrent_processes_share_one_complete_cache_entry(tmp_path: Path) -> None:
    """Two processes asking for the FMU at once both get a complete, valid file."""
    code = "from scorpio.fmu.build import fmu_path; print(fmu_path(2))"
    env = {**__import__("os").environ, "SCORPIO_CACHE": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    paths = {o.strip() for o, _ in outs}
    assert len(paths) == 1
    path = Path(paths.pop())
    assert validate_fmu(str(path)) == []
    assert [p.name for p in path.parent.iterdir()] == ["ScorpioPlant.fmu"]


def test_content_hash_changes_with_the_sources(monkeypatch, tmp_path: Path) -> None:
    before = build.content_hash(2)
    src = tmp_path / "src"
    src.mkdir()
    for f in (*build.CORE_SOURCES, "fmi2.c"):
        (src / f).write_bytes((build.SRC_DIR / f).read_bytes())
    (src / "model.c").write_text((src / "model.c").read_text() + "\n/* edited */\n")
    monkeypatch.setattr(build, "SRC_DIR", src)
    assert build.content_hash(2) != before


def test_missing_compiler_is_a_one_line_error(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("CC", "no-such-cc-scorpio")
    with pytest.raises(FMUError, match=r"\$CC='no-such-cc-scorpio'") as exc:
        build.build_fmu(2, tmp_path / "x.fmu")
    assert "\n" not in str(exc.value)
    monkeypatch.delenv("CC")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(FMUError, match="looked for \\$CC, cc, gcc and clang"):
        build.find_compiler()


def test_cli_build_prints_the_path(tmp_path: Path) -> None:
    out = tmp_path / "plant3.fmu"
    proc = subprocess.run(
        [sys.executable, "-c", "from scorpio.pipeline.cli.app import main; main()",
         "fmu", "build", "--fmi-version", "3", "--out", str(out)],
        capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(out) and out.is_file()
    assert validate_fmu(str(out)) == []


def test_extraction_refuses_entries_outside_the_fmu(tmp_path: Path) -> None:
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("modelDescription.xml", "<x/>")
        zf.writestr("../evil.txt", "x")
    with pytest.raises(FMUError, match="refusing"):
        build.safe_extract(bad, tmp_path / "out")
    assert not (tmp_path / "evil.txt").exists()
