"""The output policy and names from data (issue 14, items 1 and 2), through the CLI.

Every test here failed before the policy: ``--out`` on a directory of the user's replaced
it whole (``thesis.txt`` deleted), ``reanalyze RUN --out RUN`` deleted the run it read, a
file or symbolic link under ``--out`` was renamed aside, a DBC message name from
``SystemMessageLongSymbol`` wrote outside ``--out``, a batch variant with ``../`` put its
run directory outside the batch, and a scenario given by a path without ``.toml`` put the
default run directory beside that file.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from scorpio.pipeline.output import (
    MARKER,
    OutputError,
    claim_output,
    inside,
    marked_by,
    safe_name,
)

SHORT = 'description = "short"\nduration = 0.1\n'


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scorpio.pipeline", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def _one_line_error(p: subprocess.CompletedProcess, code: int = 2) -> str:
    assert p.returncode == code, (p.returncode, p.stderr)
    errors = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(errors) == 1 and errors[0].startswith("error: "), p.stderr
    assert "Traceback" not in p.stderr
    return errors[0]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("runs")
    scen = d / "short.toml"
    scen.write_text(SHORT)
    p = _cli("simulate", str(scen), "--controller", "pid", "--out", str(d / "r"))
    assert p.returncode == 0, p.stderr
    return d / "r"


# ------------------------------------------------------------------ the policy, unit


def test_claim_creates_marks_and_reuses(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b"
    claim_output(out, "compare")
    assert marked_by(out) == "compare"
    (out / "metrics.md").write_text("x")
    claim_output(out, "compare")                     # its own directory: reused
    assert (out / "metrics.md").exists()
    with pytest.raises(OutputError, match="scorpio compare"):
        claim_output(out, "decode")                  # another command's: refused
    claim_output(out, "decode", force=True)          # ... unless --force
    assert marked_by(out) == "decode" and not (out / "metrics.md").exists()


@pytest.mark.parametrize("force", [False, True])
def test_claim_never_touches_what_scorpio_did_not_write(tmp_path: Path, force: bool) -> None:
    user = tmp_path / "d"
    user.mkdir()
    (user / "thesis.txt").write_text("data")
    a_file = tmp_path / "f"
    a_file.write_text("data")
    link = tmp_path / "l"
    link.symlink_to(user)
    for out, why in ((user, "not empty"), (a_file, "not a directory"),
                     (link, "symbolic link")):
        with pytest.raises(OutputError, match=why):
            claim_output(out, "simulate", force=force)
    assert (user / "thesis.txt").read_text() == "data" and a_file.read_text() == "data"
    assert link.is_symlink() and sorted(p.name for p in tmp_path.iterdir()) == ["d", "f", "l"]


def test_an_input_inside_the_output_is_refused(tmp_path: Path) -> None:
    claim_output(tmp_path / "o", "reanalyze")
    (tmp_path / "o" / "log.mcap").write_bytes(b"x")
    with pytest.raises(OutputError, match="input inside the output"):
        claim_output(tmp_path / "o", "reanalyze", inputs=[tmp_path / "o" / "log.mcap"])
    with pytest.raises(OutputError, match="input inside the output"):
        claim_output(tmp_path, "reanalyze", inputs=[tmp_path / "o"])


@pytest.mark.parametrize("name", ["/../../x/pwned", "..", ".", "", "a/b\\c", "../" * 40,
                                  ".hidden", "x" * 400, "CON", "tab\there", "é" * 200])
def test_safe_name_stays_inside(tmp_path: Path, name: str) -> None:
    safe = safe_name(name)
    assert safe and "/" not in safe and "\\" not in safe and not safe.startswith(".")
    assert len(safe.encode()) <= 120
    p = inside(tmp_path, safe + ".parquet")
    assert p.parent == tmp_path


def test_safe_name_collisions_are_made_unique() -> None:
    taken: set[str] = set()
    names = [safe_name(n, taken) for n in ("a/b", "a_b", "A_B", "a..b")]
    assert len({n.casefold() for n in names}) == 4


def test_inside_refuses_a_symlink_out(tmp_path: Path) -> None:
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "esc").symlink_to(tmp_path)
    with pytest.raises(OutputError):
        inside(tmp_path / "o", "esc", "x")


# ------------------------------------------------------------------ through the CLI


def test_simulate_keeps_a_users_directory(tmp_path: Path) -> None:
    d = tmp_path / "d"
    d.mkdir()
    (d / "thesis.txt").write_text("data")
    line = _one_line_error(_cli("simulate", "stand", "--set", "duration=0.1", "--out",
                                str(d), "--force"))
    assert "not written by a scorpio command" in line
    assert sorted(p.name for p in d.iterdir()) == ["thesis.txt"]


def test_reanalyze_into_its_own_input_is_refused(run_dir: Path) -> None:
    before = sorted(p.name for p in run_dir.iterdir())
    line = _one_line_error(_cli("reanalyze", str(run_dir), "--out", str(run_dir)))
    assert "input inside the output" in line
    assert sorted(p.name for p in run_dir.iterdir()) == before


def test_file_and_symlink_out_are_refused_not_renamed(tmp_path: Path, run_dir: Path) -> None:
    f = tmp_path / "f"
    f.write_text("data")
    link = tmp_path / "l"
    link.symlink_to(tmp_path / "elsewhere")
    for out in (f, link):
        for args in (["simulate", "stand", "--set", "duration=0.1"],
                     ["compare", str(run_dir)], ["reanalyze", str(run_dir)]):
            _one_line_error(_cli(*args, "--out", str(out)))
    assert f.read_text() == "data" and link.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f", "l"]


def dbc_with_long_names(*names: str) -> str:
    """A DBC of messages 0x100, 0x101, ... whose SystemMessageLongSymbol attributes hold
    ``names`` (cantools then names the messages so)."""
    def esc(s: str) -> str:
        return s.replace("\\", "\\\\").replace('"', "'").replace("\n", " ")[:200]

    text = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n'
    for i, _ in enumerate(names):
        text += f'BO_ {256 + i} M{i}: 8 ECU\n SG_ S{i} : 0|8@1+ (1,0) [0|255] "" ECU\n\n'
    text += ('BA_DEF_ BO_ "SystemMessageLongSymbol" STRING ;\n'
             'BA_DEF_DEF_ "SystemMessageLongSymbol" "";\n')
    for i, name in enumerate(names):
        text += f'BA_ "SystemMessageLongSymbol" BO_ {256 + i} "{esc(name)}";\n'
    return text


def test_dbc_message_name_is_never_a_path(tmp_path: Path) -> None:
    dbc = tmp_path / "evil.dbc"
    dbc.write_text(dbc_with_long_names("/../../x/pwned"))
    log = tmp_path / "a.log"
    log.write_text("(1.000000) can0 100#0102030405060708\n(1.010000) can0 100#01\n")
    work = tmp_path / "w" / "v"
    work.mkdir(parents=True)
    p = _cli("decode", str(log), "--dbc", str(dbc), "--out", "o", cwd=work)
    assert p.returncode == 0, p.stderr
    files = sorted(x.name for x in (work / "o").iterdir())
    assert files == [MARKER, "_____x_pwned.parquet"]
    assert not (tmp_path / "x").exists() and not (tmp_path / "w" / "x").exists()


def test_batch_names_from_the_spec_stay_in_the_batch(tmp_path: Path) -> None:
    (tmp_path / "s").mkdir()
    scen = tmp_path / "s" / "short.toml"
    scen.write_text(SHORT)
    spec = tmp_path / "v.toml"
    spec.write_text(f'description = "t"\nscenarios = ["{scen}"]\n'
                    'controllers = ["../../evil"]\nseeds = [0]\nlogs = "none"\n'
                    '[variants."../../evil"]\ncontroller = "pid"\n')
    p = _cli("batch", str(spec), "--out", str(tmp_path / "b"), "--workers", "1")
    assert p.returncode == 0, p.stderr
    runs = sorted(x.name for x in (tmp_path / "b" / "runs").iterdir())
    assert len(runs) == 1 and runs[0].startswith("short-____evil-s0-")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["b", "s", "v.toml"]
    assert sorted(x.name for x in (tmp_path / "s").iterdir()) == ["short.toml"]


def test_scenario_by_path_without_suffix_runs_under_runs(tmp_path: Path) -> None:
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "myscen").write_text(SHORT)
    (tmp_path / "w").mkdir()
    p = _cli("simulate", "../cfg/myscen", "--controller", "pid", cwd=tmp_path / "w")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "w" / "runs" / "myscen-pid-s0" / "run.json").is_file()
    assert sorted(x.name for x in (tmp_path / "cfg").iterdir()) == ["myscen"]


def test_compare_into_a_read_only_directory_is_one_line(tmp_path: Path, run_dir: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() == 0:  # root writes anywhere: a read-only bind mount instead
        if subprocess.run(["mount", "--bind", str(ro), str(ro)]).returncode != 0:
            pytest.skip("cannot bind-mount")
        subprocess.run(["mount", "-o", "remount,ro,bind", str(ro)], check=True)
    else:
        ro.chmod(0o555)
    try:
        for args in (["compare", str(run_dir)], ["reanalyze", str(run_dir)],
                     ["simulate", "stand", "--set", "duration=0.1"]):
            p = _cli(*args, "--out", str(ro / "x"))
            assert p.returncode in (2, 4) and "Traceback" not in p.stderr, p.stderr
            assert [ln for ln in p.stderr.splitlines() if ln.startswith("error: ")]
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", str(ro)], check=True)
