"""``scorpio identify``: the plant fitted to a log of the real FMU (short sysid logs)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scorpio.config import load_toml
from scorpio.fmu.variables import default_parameters
from scorpio.pipeline.sim.runner import simulate

#: A perturbed robot (values the identifier is not told).
TRUTH = {"L": 0.23, "J_p": 22.0, "K_m": 1.75, "b_motor": 0.6, "b_roll": 4.0,
         "imu_pitch_offset": 0.008}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scorpio.pipeline", "identify", *args],
                          capture_output=True, text=True, timeout=300)


def _messages(stderr: str) -> list[str]:
    """stderr without the progress lines (``identify [  1.2 s]: stage``)."""
    return [x for x in stderr.strip().splitlines() if not x.startswith("identify [")]


@pytest.fixture(scope="module")
def sysid_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("identify") / "sysid"
    simulate("sysid", "anc", seed=2, out=out, logs="mcap", compute=False,
             overrides={"duration": 15.0, **{f"plant.{k}": v for k, v in TRUTH.items()}})
    return out


@pytest.fixture(scope="module")
def identified(sysid_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("identify") / "id"
    p = _cli(str(sysid_run), "--out", str(out), "--validate", "--json")
    assert p.returncode == 0, (p.stdout, p.stderr)
    # --json: stdout is one JSON document, the parameters identify.json holds
    printed = json.loads(p.stdout)
    written = json.loads((out / "identify.json").read_text())
    assert printed["parameters"] == written["parameters"] and printed["out"] == str(out)
    assert {k: v for k, v in printed.items() if k != "out"} == written
    assert "validation" in printed
    return out


def test_perturbed_plant_is_recovered(identified: Path) -> None:
    res = json.loads((identified / "identify.json").read_text())
    pars = res["parameters"]
    for name in ("L", "J_p", "K_m"):
        p = pars[name]
        assert p["identifiable"], name
        assert abs(p["value"] / TRUTH[name] - 1) < 0.03, (name, p["value"])
        # one seed, 15 s: the truth within 4 standard errors (the 95 % coverage over
        # seeds on 60 s logs is the benchmark's)
        assert abs(p["value"] - TRUTH[name]) <= 4 * p["se"], (name, p)
    off = pars["imu_pitch_offset"]
    assert abs(off["value"] - TRUTH["imu_pitch_offset"]) < 5e-4
    # only the difference beta - alpha is determined: each alone is flagged
    idn = res["identifiability"]
    assert not idn["parameters"]["alpha"]["identifiable"]
    assert not idn["parameters"]["imu_pitch_offset"]["identifiable"]
    assert idn["balance_offset"]["identifiable"]
    assert any(set(c["parameters"]) == {"alpha", "imu_pitch_offset"}
               for c in idn["combinations"])
    # correlation matrix: symmetric, unit diagonal
    C = np.asarray(res["correlation"]["matrix"])
    assert np.allclose(C, C.T) and np.allclose(np.diag(C), 1.0)
    # the identified plant replays the log better than the nominal one
    v = res["validation"]
    assert v["identified"]["pitch_nrmse"] <= 0.5 * v["nominal"]["pitch_nrmse"]


def test_outputs_and_plant_file(identified: Path, tmp_path: Path) -> None:
    for f in ("identified.toml", "identify.json", "report.md", "report.html", "fit.png",
              "residuals.png", "correlation.png"):
        assert (identified / f).is_file(), f
    html = (identified / "report.html").read_text()
    assert "Correlation matrix" in html and "data:image/png;base64" in html
    # the parameter table shows the balance offset in degrees; identify.json keeps rad
    res = json.loads((identified / "identify.json").read_text())
    off = res["parameters"]["imu_pitch_offset"]
    assert off["unit"] == "rad"
    row = next(ln for ln in (identified / "report.md").read_text().splitlines()
               if ln.startswith("| balance offset"))
    assert "(deg)" in row
    assert float(row.split("|")[2]) == pytest.approx(math.degrees(off["value"]), rel=1e-5)
    plant = load_toml(identified / "identified.toml")["plant"]
    assert set(TRUTH) <= set(plant)
    # scorpio simulate --plant takes it
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "simulate", "stand",
                        "--plant", str(identified / "identified.toml"), "--set",
                        "duration=1", "--logs", "none", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    meta = json.loads((out / "run.json").read_text())
    assert meta["scenario"]["plant"]["L"] == pytest.approx(plant["L"])
    # and a batch spec's plant key, relative to the spec; a grid value wins over it
    from scorpio.pipeline.batch import spec as batch_spec

    (tmp_path / "id.toml").write_text((identified / "identified.toml").read_text())
    (tmp_path / "b.toml").write_text('scenarios = ["stand"]\ncontrollers = ["anc"]\n'
                                     'plant = "id.toml"\n[grid]\n"plant.L" = [0.2]\n')
    run = batch_spec.load(tmp_path / "b.toml").runs[0]
    assert run.overrides["plant.L"] == 0.2
    assert run.overrides["plant.J_p"] == pytest.approx(plant["J_p"])


def test_no_excitation_is_not_identifiable(tmp_path: Path) -> None:
    """The robot parked on its support: nothing moves, nothing can be told."""
    run = tmp_path / "parked"
    simulate("stand", "anc", seed=1, out=run, logs="none", compute=False,
             overrides={"duration": 6.0, "initial.release_time": 100.0})
    p = _cli(str(run), "--out", str(tmp_path / "o"))
    assert p.returncode == 2, (p.stdout, p.stderr)
    msg = _messages(p.stderr)
    assert len(msg) == 1 and msg[0].startswith("error: ") and "usable" in msg[0]


def test_damaged_log_exit_3(sysid_run: Path, tmp_path: Path) -> None:
    data = (sysid_run / "log.mcap").read_bytes()
    f = tmp_path / "cut.mcap"
    f.write_bytes(data[: len(data) * 2 // 3])
    p = _cli(str(f), "--out", str(tmp_path / "o"))
    assert p.returncode == 3, (p.stdout, p.stderr)
    msg = _messages(p.stderr)
    assert len(msg) == 1 and msg[0].startswith("error: ") and "damaged" in msg[0]
    res = json.loads((tmp_path / "o" / "identify.json").read_text())
    assert res["partial"]
    assert 0 < res["method"]["samples_usable"] < 15.0 / 0.005
    assert abs(res["parameters"]["L"]["value"] / TRUTH["L"] - 1) < 0.05


def test_missing_signal_exit_2(sysid_run: Path, tmp_path: Path) -> None:
    ts = pd.read_parquet(sysid_run / "timeseries.parquet")
    f = tmp_path / "no_enc.csv"
    ts.drop(columns=["enc_left"]).to_csv(f, index=False)
    p = _cli(str(f), "--out", str(tmp_path / "o"))
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = _messages(p.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: ") and "'enc_left'" in lines[0]
    assert not (tmp_path / "o").exists()


def test_default_offset_leaves_the_fmu_unchanged() -> None:
    """imu_pitch_offset = 0 is the default: an explicit 0 gives the same bits, and an
    offset turns the accelerometer's tilt by exactly that angle."""
    a = simulate("stand", "anc", seed=4, overrides={"duration": 0.5}, compute=False)
    b = simulate("stand", "anc", seed=4, compute=False,
                 overrides={"duration": 0.5, "plant.imu_pitch_offset": 0.0})
    pd.testing.assert_frame_equal(a.timeseries, b.timeseries)
    assert default_parameters()["imu_pitch_offset"] == 0.0
    c = simulate("stand", "anc", seed=4, compute=False,
                 overrides={"duration": 0.5, "plant.imu_pitch_offset": 0.02, "noise": False})
    ts = c.timeseries
    tilt = np.arctan2(-ts["acc_x"], ts["acc_z"])[0]
    assert tilt == pytest.approx(ts["theta"][0] + 0.02, abs=1e-12)
