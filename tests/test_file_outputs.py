"""The output policy for single files and ``--force``'s check of what it replaces (issue
21, item 2), through the real CLI on real files.

Every case here lost data before: ``plot --out`` replaced a user's file, a read-only one
and a symbolic link's target; ``simulate --output-file`` overwrote a user's file, the
scenario it read, its own ``run.json`` and another run's ``timeseries.parquet``;
``check --junit`` / ``--markdown`` overwrote a user's file or a link's target;
``identify --force`` onto a directory with an empty or garbage ``.scorpio-output``
deleted the user's files; ``decode --format csv`` into its own Parquet output left the
old files beside the new ones.

The commands run in-process (:func:`scorpio.pipeline.cli.app.main`, the console
script's own entry): a refusal comes before any work, so each case costs milliseconds.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import pytest
from test_cli_decode import _imu_log

from scorpio.data import SCORPIO_DBC
from scorpio.pipeline.cli.app import main
from scorpio.pipeline.output import (
    MARKER,
    OutputError,
    claim_file,
    claim_output,
    file_written_by,
    marked_by,
    sidecar,
    write_output_file,
)

PHONE = Path(__file__).parent / "data" / "phone_imu.csv"
SHORT = 'description = "short"\nduration = 0.1\n'
USER = b"my thesis, three years of work\n"


def _run(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    """Run ``scorpio ARGV``; its exit status and its stderr."""
    capsys.readouterr()
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    return code, capsys.readouterr().err


def _refused(argv: list[str], capsys: pytest.CaptureFixture, *needles: str) -> str:
    """Run ``scorpio ARGV``; assert exit 2 and one line ``error: ...`` holding
    ``needles``; return the line."""
    code, err = _run(argv, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, (code, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _user_file(path: Path, data: bytes = USER) -> tuple[bytes, int]:
    """A file of the user's, with an mtime in the past (a rewrite would change it)."""
    path.write_bytes(data)
    os.utime(path, ns=(1_600_000_000_000_000_000, 1_600_000_000_000_000_000))
    return _state(path)


def _state(path: Path) -> tuple[bytes, int]:
    return path.read_bytes(), path.stat().st_mtime_ns


def _plot(out: Path, log: Path = PHONE) -> list[str]:
    return ["plot", str(log), "Gyroscope X", "--out", str(out)]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real run directory (0.1 s of the PID controller)."""
    d = tmp_path_factory.mktemp("runs")
    scen = d / "short.toml"
    scen.write_text(SHORT)
    try:
        main(["simulate", str(scen), "--controller", "pid", "--logs", "none",
              "--out", str(d / "r")])
    except SystemExit as exc:
        assert not exc.code
    return d / "r"


# ------------------------------------------------------------------ plot --out FILE


def test_plot_refuses_a_users_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "thesis.png"
    before = _user_file(f)
    _refused(_plot(f), capsys, str(f), "not written by scorpio")
    assert _state(f) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis.png"]


def test_plot_refuses_a_read_only_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "fig.png"
    assert _run(_plot(f), capsys)[0] == 0           # scorpio's own file ...
    f.chmod(0o444)                                  # ... that the user protected
    before = _state(f)
    _refused(_plot(f), capsys, str(f), "read-only")
    assert _state(f) == before


@pytest.mark.parametrize("dangling", [False, True])
def test_plot_refuses_a_symlink(tmp_path: Path, capsys: pytest.CaptureFixture,
                                dangling: bool) -> None:
    target = tmp_path / "thesis.pdf"
    if not dangling:
        before = _user_file(target)
    link = tmp_path / "fig.pdf"
    link.symlink_to(target)
    _refused(_plot(link), capsys, str(link), "symbolic link")
    assert link.is_symlink() and os.readlink(link) == str(target)
    if dangling:
        assert not os.path.lexists(target)
    else:
        assert _state(target) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == (
        ["fig.pdf"] if dangling else ["fig.pdf", "thesis.pdf"])


def test_plot_refuses_a_path_inside_a_run_directory(run_dir: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    before = {p.name: _state(p) for p in run_dir.iterdir() if p.is_file()}
    for name in ("timeseries.parquet", "fig.png"):
        _refused(_plot(run_dir / name), capsys, str(run_dir / name), "inside")
    (run_dir / "sub").mkdir()
    try:
        _refused(_plot(run_dir / "sub" / "fig.png"), capsys, "inside")
    finally:
        (run_dir / "sub").rmdir()
    assert {p.name: _state(p) for p in run_dir.iterdir() if p.is_file()} == before


def test_a_run_directory_without_its_marker_is_still_one(
        tmp_path: Path, run_dir: Path, capsys: pytest.CaptureFixture) -> None:
    copy = tmp_path / "copied_run"
    copy.mkdir()
    for name in ("run.json", "timeseries.parquet"):
        (copy / name).write_bytes((run_dir / name).read_bytes())
    _refused(_plot(copy / "fig.png"), capsys, "inside")
    assert sorted(p.name for p in copy.iterdir()) == ["run.json", "timeseries.parquet"]
    # a user's folder that merely holds a run.json of its own is not a run directory
    (tmp_path / "project").mkdir()
    (tmp_path / "project" / "run.json").write_text("{}")
    assert _run(_plot(tmp_path / "project" / "fig.png"), capsys)[0] == 0


def test_plot_refuses_its_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log = tmp_path / "imu.csv"
    before = _user_file(log, PHONE.read_bytes())
    _refused(_plot(log, log), capsys, str(log), "is the input")
    (tmp_path / "via").symlink_to(tmp_path)          # the same file by another path
    _refused(_plot(tmp_path / "via" / "imu.csv", log), capsys, "is the input")
    os.link(log, tmp_path / "hard.csv")              # ... or a hard link to it
    _refused(_plot(tmp_path / "hard.csv", log), capsys, "is the input")
    assert _state(log) == before


def test_plot_replaces_its_own_file_until_the_user_edits_it(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "fig.svg"
    assert _run(_plot(f), capsys)[0] == 0
    assert file_written_by(f) == "plot" and sidecar(f).is_file()
    assert _run(_plot(f), capsys)[0] == 0           # its own earlier output: replaced
    assert not list(tmp_path.glob(".*partial*"))
    f.write_text(f.read_text() + "<!-- my notes -->")  # edited: the user's file now
    before = _state(f)
    _refused(_plot(f), capsys, "not written by scorpio")
    assert _state(f) == before


# ------------------------------------------------------------------ simulate --output-file


def test_simulate_output_file_refusals(tmp_path: Path, run_dir: Path,
                                       capsys: pytest.CaptureFixture) -> None:
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    user = tmp_path / "data.csv"
    states = {scen: _state(scen), user: _user_file(user),
              run_dir / "timeseries.parquet": _state(run_dir / "timeseries.parquet"),
              run_dir / "run.json": _state(run_dir / "run.json")}
    base = ["simulate", str(scen), "-c", "pid", "--logs", "none", "--output-variables", "x"]
    new_out = tmp_path / "new_run"
    cases = [
        (user, "not written by scorpio"),                      # a user's file
        (scen, "is the input"),                                # the scenario it reads
        (new_out / "run.json", "inside this command's output"),  # its own run.json
        (run_dir / "timeseries.parquet", "inside"),            # another run's file
    ]
    for target, why in cases:
        for force in ([], ["--force"]):
            _refused([*base, "--out", str(new_out), "--output-file", str(target), *force],
                     capsys, str(target), why)
    assert not new_out.exists()                                # refused before the run
    assert {p: _state(p) for p in states} == states


def test_simulate_output_file_own_earlier_output(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture) -> None:
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    csv = tmp_path / "out.csv"
    base = ["simulate", str(scen), "-c", "pid", "--logs", "none", "--out",
            str(tmp_path / "r"), "--output-file", str(csv)]
    assert _run([*base, "--output-variables", "x"], capsys)[0] == 0
    assert csv.read_text().splitlines()[0] == "time,x"
    assert _run([*base, "--output-variables", "theta", "--force"], capsys)[0] == 0
    assert csv.read_text().splitlines()[0] == "time,theta"
    assert file_written_by(csv) == "simulate"
    # the default, inside the run directory it has just written
    assert _run([*base[:-2], "--output-variables", "x"], capsys)[0] == 0
    assert (tmp_path / "r" / "outputs.csv").read_text().startswith("time,x")


# ------------------------------------------------------------------ check, fmu build


def test_check_reports_refuse_users_files_and_links(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    user = tmp_path / "report.xml"
    target = tmp_path / "notes.md"
    states = {user: _user_file(user), target: _user_file(target)}
    link = tmp_path / "summary.md"
    link.symlink_to(target)
    _refused(["check", "--junit", str(user)], capsys, str(user), "not written by scorpio")
    _refused(["check", "--markdown", str(link)], capsys, str(link), "symbolic link")
    from scorpio.pipeline.batch.spec import BATCH_DIR

    baseline = BATCH_DIR.parent / "baselines" / "ci.json"
    b = _state(baseline)
    _refused(["check", "--junit", str(baseline)], capsys, "is the input")
    both = tmp_path / "both.txt"
    _refused(["check", "--junit", str(both), "--markdown", str(tmp_path / "." / "both.txt")],
             capsys, "both --junit and --markdown")
    assert not both.exists()
    assert _state(baseline) == b
    assert {p: _state(p) for p in states} == states and link.is_symlink()


def test_fmu_build_refuses_an_fmu_it_did_not_write(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    fmu = tmp_path / "Mine.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
    before = _state(fmu)
    _refused(["fmu", "build", "--out", str(fmu)], capsys, str(fmu), "not written by scorpio")
    link = tmp_path / "link.fmu"
    link.symlink_to(fmu)
    _refused(["fmu", "build", "--out", str(link)], capsys, "symbolic link")
    assert _state(fmu) == before


# ------------------------------------------------------------------ --force on directories


@pytest.mark.parametrize("marker", [b"", b"garbage\x00\xff", b"scorpio rm-rf\n",
                                    b"scorpio identify extra words\n", None])
def test_force_refuses_a_marker_scorpio_did_not_write(
        tmp_path: Path, run_dir: Path, capsys: pytest.CaptureFixture,
        marker: bytes | None) -> None:
    d = tmp_path / "user"
    d.mkdir()
    thesis = d / "thesis.txt"
    before = _user_file(thesis)
    if marker is None:                      # a link under the marker's name
        (d / MARKER).symlink_to(tmp_path / "elsewhere")
    else:
        (d / MARKER).write_bytes(marker)
    assert marked_by(d) is None
    for argv in (["identify", str(PHONE), "--signal-map", str(PHONE.with_suffix(".toml"))],
                 ["compare", str(run_dir)]):
        _refused([*argv, "--out", str(d), "--force"], capsys, str(d),
                 "not written by scorpio")
    assert _state(thesis) == before
    assert sorted(p.name for p in d.iterdir()) == sorted([MARKER, "thesis.txt"])


def test_decode_replaces_its_own_output_whole(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    log = _imu_log(tmp_path)
    out = tmp_path / "dec"
    base = ["decode", str(log), "--dbc", str(SCORPIO_DBC), "--out", str(out)]
    assert _run(base, capsys)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "IMU_Accel.parquet",
                                                     "IMU_Gyro.parquet"]
    assert _run([*base, "--format", "csv"], capsys)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "IMU_Accel.csv", "IMU_Gyro.csv"]
    assert _run([*base, "--signals", "ImuGyroY", "--force"], capsys)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "IMU_Gyro.parquet"]
    assert marked_by(out) == "decode"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dec", log.name]


def test_compare_replaces_its_own_output_whole(tmp_path: Path, run_dir: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cmp"
    assert _run(["compare", str(run_dir), "--out", str(out)], capsys)[0] == 0
    first = sorted(p.name for p in out.iterdir())
    (out / "figure_of_an_earlier_compare.png").write_bytes(b"x")
    assert _run(["compare", str(run_dir), "--out", str(out)], capsys)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == first


def test_force_on_its_own_directory_leaves_nothing_stale(tmp_path: Path) -> None:
    out = tmp_path / "o"
    claim_output(out, "compare")
    (out / "old_figure.png").write_bytes(b"x")
    claim_output(out, "compare")                    # reused: its files stay ...
    assert (out / "old_figure.png").exists()
    claim_output(out, "compare", force=True)        # ... --force replaces it whole
    assert sorted(p.name for p in out.iterdir()) == [MARKER]


# ------------------------------------------------------------------ the policy, unit


def test_file_provenance_is_the_hash_of_the_bytes(tmp_path: Path) -> None:
    f = tmp_path / "a.md"
    write_output_file(f, "one\n", "check")
    assert file_written_by(f) == "check"
    with pytest.raises(OutputError, match="`scorpio check`"):
        claim_file(f, "plot", force=False)          # another command's file ...
    write_output_file(f, "two\n", "plot", force=True)  # ... replaced with --force
    assert f.read_text() == "two\n" and file_written_by(f) == "plot"
    # a sidecar copied beside a user's file does not make it scorpio's
    user = tmp_path / "b.md"
    user.write_text("mine\n")
    sidecar(user).write_bytes(sidecar(f).read_bytes())
    with pytest.raises(OutputError, match="not written by scorpio"):
        claim_file(user, "plot", force=True)
    # a foreign file under the sidecar's name is not overwritten either
    (tmp_path / ".c.md.scorpio-output").write_text("my notes\n")
    with pytest.raises(OutputError, match="not written by scorpio"):
        write_output_file(tmp_path / "c.md", "x", "check")
    assert not (tmp_path / "c.md").exists()
    with pytest.raises(OutputError, match="markers"):
        claim_file(tmp_path / MARKER, "check")
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match="not a regular file"):
        claim_file(tmp_path / "d", "check")


def test_a_failed_write_leaves_the_old_file(tmp_path: Path) -> None:
    from scorpio.pipeline.output import output_file

    f = tmp_path / "a.csv"
    write_output_file(f, "old\n", "simulate")
    with pytest.raises(RuntimeError), output_file(f, "simulate") as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert f.read_text() == "old\n" and file_written_by(f) == "simulate"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".a.csv.scorpio-output", "a.csv"]
