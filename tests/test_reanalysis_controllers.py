"""``scorpio reanalyze`` on any controller's run: ANC, PID, LQR and an ANC ablation.

Each run's own controller is replayed on its logged measurements (bit-exact on the
run directory and MCAP, to the DBC's quantisation on the CAN log), and the ANC's
offline estimators (Kalman filter, CoG identification) run on every log — with the
ANC's ``[cog]`` where the run's controller has none.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scorpio.pipeline.sim.runner import simulate

#: (label, controller, overrides): the ablation switches the ANC's adaptive regulator off
RUNS = {"pid": ("pid", {}), "lqr": ("lqr", {}),
        "anc_no_adapt": ("anc", {"ctl.adaptive.enabled": False})}
#: max |replayed θ̂ − logged θ̂| (rad) per log: the CAN log carries the IMU quantised
TOL = {"dir": 0.0, "mcap": 1e-12, "blf": 1e-4}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for label, (ctl, ov) in RUNS.items():
        out[label] = root / label
        simulate("push_150N", ctl, seed=2, overrides={"duration": 3.0, **ov},
                 out=out[label], compute=False)
    return out


def _log(run: Path, kind: str) -> Path:
    return {"dir": run, "mcap": run / "log.mcap", "blf": run / "can.blf"}[kind]


@pytest.mark.parametrize("kind", list(TOL))
@pytest.mark.parametrize("label", list(RUNS))
def test_reanalyze_any_controller(runs: dict[str, Path], label: str, kind: str,
                                  tmp_path: Path) -> None:
    out = tmp_path / "re"
    p = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "reanalyze",
                        str(_log(runs[label], kind)), "--out", str(out)],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    m = json.loads((out / "metrics.json").read_text())
    ctl = RUNS[label][0]
    assert f"controller {ctl!r}" in m["choices"]["parameters"]
    if ctl != "anc":
        assert "[cog] from data/controllers/anc.toml" in m["choices"]["parameters"]
    # the run's own controller, replayed
    rep = m["replay_theta_hat_vs_ctl_theta_hat"]
    assert rep["n"] > 200  # the CAN log sends the telemetry at 100 Hz
    assert rep["max_abs"] <= TOL[kind]
    assert m["replay_theta_o_vs_ctl_theta_o"]["max_abs"] <= TOL[kind] + 1e-12
    # the ANC's offline CoG identification ran on the log
    frame = pd.read_parquet(out / "reanalysis.parquet")
    theta_o = frame["theta_o_off"].to_numpy()
    assert np.isfinite(theta_o).sum() > 500
    assert (out / "report.md").is_file()


def test_u_i_of_the_replayed_controller_where_it_has_one(runs: dict[str, Path],
                                                         tmp_path: Path) -> None:
    # the CAN log carries no ctl_u_I: the PID's replayed speed integral feeds eq. 29,
    # the LQR has none, so its CoG identification runs on the pitch alone
    from scorpio.pipeline.reanalysis import reanalyze

    pid = reanalyze(runs["pid"] / "can.blf")
    lqr = reanalyze(runs["lqr"] / "can.blf")
    assert pid.metrics["choices"]["u_I"] == "u_I of the replayed online controller"
    assert lqr.metrics["choices"]["u_I"].startswith("none in the log: pitch only")
    assert "replay_u_I" in pid.frame and "replay_u_I" not in lqr.frame
