"""``scorpio reanalyze LOG... [--dbc] [--signal-map] [--set] [--out]``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from real_data import REAL

from scorpio.pipeline.sim.runner import simulate

MAP = Path(__file__).parents[1] / "data" / "signal_maps" / "css_gnss_imu.toml"


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scorpio.pipeline", "reanalyze", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "stand"
    simulate("stand", "anc", seed=3, overrides={"duration": 6.0}, out=out, compute=False)
    return out


def test_outputs_of_several_logs(tmp_path: Path, run_dir: Path) -> None:
    p = _cli(str(run_dir), str(run_dir / "log.mcap"), str(run_dir / "can.blf"),
             "--out", str(tmp_path / "o"))
    assert p.returncode == 0, p.stderr
    assert "bit-exact" in p.stdout
    for name in ("stand", "stand_log", "stand_can"):
        d = tmp_path / "o" / name
        assert sorted(x.name for x in d.iterdir()) == [
            ".scorpio-output", "metrics.json", "pitch.png", "reanalysis.parquet", "report.html",
            "report.md",
            "theta_o.png"]
        m = json.loads((d / "metrics.json").read_text())
        assert m["theta_off_vs_ctl_theta_hat"]["n"] > 0
    # no temporary name left; the marker of the output policy (docs/cli.md) names the
    # command
    assert [x.name for x in (tmp_path / "o").iterdir()
            if x.name.startswith(".")] == [".scorpio-output"]
    assert (tmp_path / "o" / ".scorpio-output").read_text() == "scorpio reanalyze\n"


def test_default_out_and_real_log(tmp_path: Path) -> None:
    p = _cli(str(REAL / "gnss_imu.MF4"), "--dbc", str(REAL / "gnss.dbc"),
             "--signal-map", str(MAP), "--set", "kf.gate=3", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "vs device pitch RMS" in p.stdout
    assert (tmp_path / "reanalysis" / "gnss_imu" / "report.md").is_file()


@pytest.mark.parametrize("case", ["empty", "foreign", "badset", "missing"])
def test_bad_input_one_line_exit_2(tmp_path: Path, run_dir: Path, case: str) -> None:
    if case == "empty":
        f = tmp_path / "x.blf"
        f.write_bytes(b"")
        args = [str(f)]
    elif case == "foreign":
        args = [str(REAL / "gnss_imu.MF4")]
    elif case == "badset":
        args = [str(run_dir), "--set", "kf.nope=1"]
    else:
        args = [str(tmp_path / "nothing.mcap")]
    p = _cli(*args, "--out", str(tmp_path / "o"))
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert not (tmp_path / "o").exists()


def test_truncated_log_exit_3(tmp_path: Path, run_dir: Path) -> None:
    data = (run_dir / "log.mcap").read_bytes()
    f = tmp_path / "cut.mcap"
    f.write_bytes(data[: len(data) * 2 // 3])
    p = _cli(str(f), "--out", str(tmp_path / "o"))
    assert p.returncode == 3, (p.stdout, p.stderr)
    assert p.stderr.strip().startswith("error: ") and "damaged" in p.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["partial"] is True and m["theta_off_vs_ctl_theta_hat"]["n"] > 0


def test_ctrl_c_exit_130_nothing_written(tmp_path: Path, run_dir: Path,
                                         monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture) -> None:
    import scorpio.pipeline.reanalysis.outputs as ra_outputs
    from scorpio.pipeline.cli.app import main

    def interrupt(*a: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(ra_outputs, "_figures", interrupt)   # Ctrl-C while writing the outputs
    with pytest.raises(SystemExit) as exc:
        main(["reanalyze", str(run_dir), "--out", str(tmp_path / "o")])
    assert exc.value.code == 130
    assert capsys.readouterr().err.strip() == "interrupted"
    assert list(tmp_path.iterdir()) == []
