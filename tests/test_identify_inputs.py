"""``scorpio identify``'s inputs through the real CLI: physical values, windows, time units,
``--validate`` on a perfect fit and byte-identical ``identify.json`` (issue 21, item 5).

One short sysid log of the nominal plant (the real FMU) per module; the refusals end
before the fit, so they run in-process through the CLI's own ``main`` (what the console
script calls: one line ``error: ...`` and the exit code), the fits as subprocesses.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from proc_tools import assert_one_line_exit_2, command_in_process

from scorpio.pipeline.sim.runner import simulate


@pytest.fixture(scope="module")
def nominal(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """8 s of the sysid experiment on the nominal plant (what the FMU's defaults are)."""
    out = tmp_path_factory.mktemp("idin") / "sysid"
    simulate("sysid", "anc", seed=0, out=out, logs="none", compute=False,
             overrides={"duration": 8.0})
    return out


def _cli(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str]:
    """``scorpio identify ARGS`` in-process: (exit code, stderr)."""
    return command_in_process(capsys, "identify", *args)


_one_line_exit_2 = assert_one_line_exit_2


@pytest.mark.parametrize(("known", "names"), [
    (["M=nan"], ("M=nan", "finite")),
    (["M=inf"], ("M=inf", "finite")),
    (["M=1e400"], ("M=1e400", "finite")),
    (["M=0"], ("plant.M", "must be > 0")),
    (["M=-5"], ("plant.M", "must be > 0")),
    (["M=1e308"], ("plant.M", "must be <=")),
    (["r=0"], ("plant.r", "must be > 0")),
    (["M=abc"], ("M=abc", "expected a number")),
    (["Q=1"], ("plant.Q", "unknown")),
    (["M=170", "M=180"], ("--known M", "twice", "170", "180")),
    (["M=170,M=180"], ("--known M", "twice")),
])
def test_bad_known_values_are_one_line_exit_2(nominal: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture,
                                              known: list[str], names: tuple) -> None:
    args = [a for k in known for a in ("--known", k)]
    code, err = _cli(capsys, str(nominal), "--out", str(tmp_path / "o"), *args)
    _one_line_exit_2(code, err, *names)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_free_and_known_of_one_name_is_an_error(nominal: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    code, err = _cli(capsys, str(nominal), "--out", str(tmp_path / "o"), "--free", "M",
                     "--known", "M=175")
    _one_line_exit_2(code, err, "--free M", "--known M=175", "not both")


@pytest.mark.parametrize("window", ["5", "0.1", "nan", "1e9"])
def test_window_out_of_range_is_one_line_exit_2(nominal: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture,
                                                window: str) -> None:
    code, err = _cli(capsys, str(nominal), "--out", str(tmp_path / "o"), "--window", window)
    _one_line_exit_2(code, err, f"--window {float(window):g}")


def test_time_column_in_ms_labelled_s_is_refused_naming_it(nominal: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture
                                                           ) -> None:
    ts = pd.read_parquet(nominal / "timeseries.parquet")
    cols = ["t", "acc_x", "acc_z", "gyro_y", "enc_left", "enc_right", "i_ref_left",
            "i_ref_right"]
    table = ts[cols].copy()
    table["t"] *= 1000.0  # milliseconds, under a header that says seconds
    csv = tmp_path / "ms.csv"
    table.rename(columns={"t": "t (s)"}).to_csv(csv, index=False)
    code, err = _cli(capsys, str(csv), "--out", str(tmp_path / "o"))
    _one_line_exit_2(code, err, "'t (s)'", "in ms?")


def _identify(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scorpio.pipeline", "identify", *args],
                          capture_output=True, text=True, timeout=600)


def test_validate_on_the_nominal_plant_and_identical_runs(nominal: Path,
                                                          tmp_path: Path) -> None:
    """The nominal plant replays its own log exactly: a zero error, a null ratio with its
    reason, exit 0 with every output; and two identical runs write identical files."""
    outs = [tmp_path / "a", tmp_path / "b"]
    for o in outs:
        p = _identify(str(nominal), "--out", str(o), "--validate")
        assert p.returncode == 0, p.stderr
        assert "Traceback" not in p.stderr
        # progress: one line per stage on stderr
        stages = [x for x in p.stderr.splitlines() if x.startswith("identify [")]
        assert len(stages) >= 5 and stages[-1].endswith("done"), p.stderr
    for f in ("identified.toml", "identify.json", "report.md", "report.html"):
        assert (outs[0] / f).is_file(), f
    v = json.loads((outs[0] / "identify.json").read_text())["validation"]
    assert v["nominal"]["pitch_nrmse"] == 0.0
    assert v["pitch_ratio"] is None and "exactly" in v["pitch_ratio_note"]
    assert "time" not in json.loads((outs[0] / "identify.json").read_text())
    for f in ("identify.json", "identified.toml", "report.md"):
        assert (outs[0] / f).read_bytes() == (outs[1] / f).read_bytes(), f


def test_torque_input_fits_without_k_m(nominal: Path, tmp_path: Path) -> None:
    """``--input torque``: the motors' torques logged instead of currents (``tau_left``,
    ``tau_right`` = K_m i, N·m): the body and frictions are fitted, K_m is no parameter."""
    from scorpio.fmu.variables import default_parameters
    from scorpio.pipeline.identify import report as rep

    ts = pd.read_parquet(nominal / "timeseries.parquet")
    km = default_parameters()["K_m"]
    table = ts[["t", "acc_x", "acc_z", "gyro_y", "enc_left", "enc_right"]].copy()
    table["tau_left"], table["tau_right"] = km * ts["i_left"], km * ts["i_right"]
    csv = tmp_path / "torque.csv"
    table.to_csv(csv, index=False)
    res = rep.identify(csv, input="torque", n_boot=50)
    assert "K_m" not in res["parameters"] and res["method"]["input"] == "torque"
    nominal_p = default_parameters()
    for n in ("L", "J_p"):
        assert abs(res["parameters"][n]["value"] / nominal_p[n] - 1) < 0.03, res["parameters"][n]
    with pytest.raises(Exception, match="--known K_m with --input torque"):
        rep.identify(csv, input="torque", known={"K_m": 1.6})
