"""The public API at ``scorpio``: imported lazily, and every example of docs/api.md runs.

The page's ```python blocks are run in order in one fresh interpreter (as a notebook
runs its cells) started in an empty directory; any exception fails the test with the
block that raised it.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
API_MD = ROOT / "docs" / "api.md"

#: Every name issue 24 asks of ``scorpio``.
NAMES = ("simulate", "run_batch", "reanalyze", "decode", "open_log", "identify", "tune",
         "evaluate_claims", "check", "load_scenario", "make_controller", "RunResult",
         "RunDir")


def blocks() -> list[str]:
    """The page's ```python blocks, in order."""
    return re.findall(r"^```python\n(.*?)^```", API_MD.read_text(encoding="utf-8"),
                      flags=re.S | re.M)


def test_import_scorpio_loads_no_heavy_package() -> None:
    # -X importtime lists every module the import loads (on stderr)
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", "import scorpio"],
                         capture_output=True, text=True, check=True).stderr
    loaded = {line.rsplit("|", 1)[-1].strip().split(".")[0] for line in out.splitlines()
              if "|" in line}
    assert "scorpio" in loaded
    assert not loaded & {"numpy", "pandas", "fmpy", "pyarrow", "scipy", "typer"}, loaded


def test_every_api_name_is_listed_and_resolves_in_a_fresh_interpreter() -> None:
    code = ("import scorpio, sys\n"
            f"names = {NAMES!r}\n"
            "assert set(names) <= set(dir(scorpio)), set(names) - set(dir(scorpio))\n"
            "for n in names:\n"
            "    assert callable(getattr(scorpio, n)), n\n"
            "try:\n"
            "    scorpio.no_such_name\n"
            "except AttributeError as exc:\n"
            "    assert 'no_such_name' in str(exc)\n"
            "else:\n"
            "    raise SystemExit('scorpio.no_such_name resolved')\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_page_has_an_example_of_every_api_function() -> None:
    text = "\n".join(blocks())
    for n in NAMES:
        call = f"scorpio.{n}" + ("(" if n[0].islower() else "")
        assert call in text, f"docs/api.md: no example uses scorpio.{n}"


def test_every_example_of_docs_api_md_runs(tmp_path: Path) -> None:
    code = blocks()
    assert len(code) >= 10
    # one script, each block wrapped so a failure names its block (and its first line)
    script = ["import sys, traceback"]
    for i, block in enumerate(code, 1):
        first = block.strip().splitlines()[0]
        script.append(f"try:\n    exec(compile({block!r}, 'docs/api.md block {i}', 'exec'))\n"
                      "except BaseException:\n"
                      "    traceback.print_exc()\n"
                      f"    sys.exit({f'docs/api.md: block {i} ({first}) raised'!r})")
    p = subprocess.run([sys.executable, "-c", "\n".join(script)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    if p.returncode:
        pytest.fail(f"{p.stderr[-3000:]}\n{p.stdout[-1000:]}")
    assert (tmp_path / "runs" / "push" / "run.json").is_file()
    # files only where an example asked for them (out=, results=, a baseline, a study):
    # the calls without an output wrote nothing, not even a temporary directory
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "decoded", "reanalysis", "runs", "small-baseline.json", "small-results",
        "small.toml", "study"]
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["push", "sysid"]


def test_bad_input_is_one_line_error_naming_it(tmp_path: Path) -> None:
    import scorpio
    from scorpio.errors import EXIT_USAGE, ScorpioError

    cases = [
        (lambda: scorpio.run_batch("no_such_batch"), "unknown batch 'no_such_batch'"),
        (lambda: scorpio.load_scenario("no_such_scenario"), "no_such_scenario"),
        (lambda: scorpio.simulate("stand", "nope"), "unknown controller 'nope'"),
        (lambda: scorpio.evaluate_claims(tmp_path), f"{tmp_path}: not a batch directory"),
        (lambda: scorpio.check("no_such_batch"), "unknown batch 'no_such_batch'"),
        (lambda: scorpio.decode(tmp_path / "missing.blf"), "missing.blf"),
        (lambda: scorpio.RunDir(tmp_path).read(), f"{tmp_path}: not a run directory"),
    ]
    for call, needle in cases:
        with pytest.raises(ScorpioError) as exc:
            call()
        assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)
        assert exc.value.exit_code == EXIT_USAGE, str(exc.value)  # the CLI's exit 2
    assert list(tmp_path.iterdir()) == []  # nothing written by a refused call
