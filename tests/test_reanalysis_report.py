"""The reanalysis's report (pipeline/reanalysis/outputs.py): ``report.html`` beside
``report.md``, titled figures, the run's event markers, the agreement in degrees.

Real parts: short runs of the real FMU (cog_change with the ANC, push_150N with the PID)
read back from their own logs (MCAP, BLF, Parquet, a CSV export), and the real CSS
Electronics MF4 recording (no events). Marker times are checked from
:func:`event_times` against the scenario's events in ``run.json``, not from pixels.
"""

from __future__ import annotations

import base64
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from real_data import REAL

from scorpio.pipeline.reanalysis import reanalyze, write_outputs
from scorpio.pipeline.reanalysis.outputs import event_markers, event_times, figure_titles
from scorpio.pipeline.sim.runner import simulate

CSS_MAP = Path(__file__).parents[1] / "data/signal_maps/css_gnss_imu.toml"


@pytest.fixture(scope="module")
def cog_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 8 s: the first payload (drawn in 3-6 s) is inside the run, the second (18-22 s)
    # after its end, so the run's events hold one the log never reaches
    out = tmp_path_factory.mktemp("rr") / "cog"
    simulate("cog_change", "anc", seed=1, overrides={"duration": 8.0}, out=out,
             compute=False)
    return out


@pytest.fixture(scope="module")
def push_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rr") / "push"
    simulate("push_150N", "pid", seed=1, overrides={"duration": 3.0}, out=out,
             compute=False)
    return out


def _scenario_events(run: Path) -> list[dict]:
    return json.loads((run / "run.json").read_text())["events"]


def _inside(run: Path, events: list[dict]) -> list[float]:
    dur = json.loads((run / "run.json").read_text())["scenario"]["duration"]
    return [float(e["t"]) for e in events if float(e["t"]) <= dur - 0.005]


@pytest.mark.parametrize("log", ["", "log.mcap", "can.blf"])
def test_cog_event_times_match_the_scenario(cog_run: Path, log: str) -> None:
    evs = _scenario_events(cog_run)
    assert [e["kind"] for e in evs] == ["payload", "payload"]
    assert 3.0 <= evs[0]["t"] <= 6.0 and evs[1]["t"] > 8.0
    res = reanalyze(cog_run / log if log else cog_run, controller=False)
    # every event is carried (the second after the log's end), only the first is drawn
    assert [e["t_scenario"] for e in res.events] == [e["t"] for e in evs]
    times = event_times(res)
    assert len(times) == 1
    assert times == pytest.approx(_inside(cog_run, evs), abs=1e-9)
    assert event_markers(res)[0][1] == "payload 5 kg"
    # the marker sits where the truth steps: the payload acts from the first tick at or
    # after it, and θ_eq (an output after that tick's step) shows it one row later
    f = res.frame if log != "can.blf" else reanalyze(cog_run, controller=False).frame
    step = f["t"].to_numpy()[f["theta_eq"].diff().abs().to_numpy() > 1e-9]
    assert times[0] < step[0] <= times[0] + 0.0101  # (the CAN log has no truth)
    origin = res.metrics["choices"]["events"]
    assert origin == ("the log's /events channel" if log == "log.mcap"
                      else "run.json beside the log")
    assert res.metrics["events"][0]["kind"] == "payload"


def test_mcap_alone_has_its_events(tmp_path: Path, cog_run: Path) -> None:
    shutil.copy(cog_run / "log.mcap", tmp_path / "alone.mcap")  # no run.json beside
    res = reanalyze(tmp_path / "alone.mcap", controller=False)
    assert event_times(res) == pytest.approx(_inside(cog_run, _scenario_events(cog_run)),
                                             abs=1e-9)


def test_csv_export_time_origin(tmp_path: Path, cog_run: Path) -> None:
    """A CSV export of the run (run.json beside) whose first second was cut: its clock is
    the scenario time, the frame's t starts at 0 on its first row — the marker moves
    with the origin (1 s earlier on the frame's t axis)."""
    ts = pd.read_parquet(cog_run / "timeseries.parquet")
    d = tmp_path / "exp"
    d.mkdir()
    shutil.copy(cog_run / "run.json", d / "run.json")
    ts[ts["t"] >= 1.0 - 1e-9][["t", "acc_x", "acc_z", "gyro_y"]].to_csv(
        d / "imu.csv", index=False, float_format="%.17g")
    res = reanalyze(d / "imu.csv", controller=False)
    assert res.frame["t"].iloc[0] == 0.0
    ev = _inside(cog_run, _scenario_events(cog_run))
    assert event_times(res) == pytest.approx([t - 1.0 for t in ev], abs=1e-6)
    assert "scenario time" in res.metrics["choices"]["events"]


def test_push_run_report(tmp_path: Path, push_run: Path) -> None:
    res = reanalyze(push_run / "log.mcap")
    assert event_markers(res) == [(pytest.approx(2.0, abs=1e-9), "push 150 N")]
    write_outputs(res, tmp_path / "o")
    o = tmp_path / "o"
    assert sorted(p.name for p in o.iterdir()) == [
        ".scorpio-output", "metrics.json", "pitch.png", "reanalysis.parquet", "report.html",
        "report.md", "theta_o.png"]
    page = (o / "report.html").read_text()
    md = (o / "report.md").read_text()
    titles = figure_titles(res)
    assert titles["pitch.png"] == "Pitch: offline Kalman vs online estimate, truth — log.mcap"
    assert titles["theta_o.png"].startswith("Balance offset θ_o: offline CoG identification "
                                            "vs online θ_o, truth θ_eq")
    for title in titles.values():
        assert title in md and title in page.replace("&amp;", "&")
    # one self-contained file: every image embedded, nothing fetched
    srcs = re.findall(r'(?:src|href)\s*=\s*"([^"]*)"', page)
    assert len(srcs) == 2 and all(s.startswith("data:image/png;base64,") for s in srcs)
    for s, name in zip(srcs, ("pitch.png", "theta_o.png"), strict=True):
        assert base64.b64decode(s.split(",", 1)[1]) == (o / name).read_bytes()
    assert "<link" not in page and "<script" not in page
    # the event in both reports, in the events table
    assert "| 2.000 | push 150 N | yes |" in md
    assert "<td>2.000</td><td>push 150 N</td><td>yes</td>" in page
    assert "![" + titles["pitch.png"] + "](pitch.png)" in md


def _table_rows(md: str) -> dict[str, list[str]]:
    return {cells[0]: cells for cells in
            ([c.strip() for c in line.strip("|").split("|")] for line in md.splitlines()
             if line.startswith("| ") and "_vs_" in line)}


def test_agreement_in_degrees(tmp_path: Path, cog_run: Path) -> None:
    res = reanalyze(cog_run)
    write_outputs(res, tmp_path / "o")
    md = (tmp_path / "o" / "report.md").read_text()
    page = (tmp_path / "o" / "report.html").read_text()
    saved = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert "| comparison | n | RMS, deg | max abs, deg | bias, deg | bit-exact |" in md
    assert "<th>RMS, deg/s</th>" in page
    rows = _table_rows(md)
    checked = 0
    for name, cells in rows.items():
        m = saved[name]  # metrics.json stays in radians
        assert int(cells[1]) == m["n"]
        for cell, key in zip(cells[2:5], ("rms", "max_abs", "bias"), strict=True):
            assert float(cell) == pytest.approx(math.degrees(m[key]), rel=5e-3, abs=1e-300)
            checked += 1
        assert f"<td>{name}</td><td>{cells[1]}</td><td>{cells[2]}</td>" in page
    assert {"theta_off_vs_theta", "omega_off_vs_ctl_omega_hat"} <= set(rows)
    assert saved["theta_off_vs_theta"]["rms"] < 0.05 < float(rows["theta_off_vs_theta"][2])
    assert checked >= 30
    e = saved["identified_offset_end"]
    assert f"{math.degrees(e['theta_o_off']):.3g}°" in md


def test_real_mf4_no_markers(tmp_path: Path) -> None:
    res = reanalyze(REAL / "gnss_imu.MF4", dbc=REAL / "gnss.dbc", signal_map=CSS_MAP)
    assert res.events == [] and event_times(res) == []
    assert res.metrics["choices"]["events"].startswith("none")
    titles = figure_titles(res)
    # the figures claim nothing the log lacks: no online estimate, no truth
    assert titles["pitch.png"] == "Pitch: offline Kalman vs device pitch — gnss_imu.MF4"
    assert "online" not in titles["theta_o.png"] and "truth" not in titles["theta_o.png"]
    for out in ("a", "b"):
        write_outputs(res, tmp_path / out)
    md = (tmp_path / "a" / "report.md").read_text()
    assert "No event markers: not the project's own log" in md
    assert "| t, s | event |" not in md
    # deterministic: the same result gives the same bytes
    for name in ("report.md", "report.html", "pitch.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_partial_log_warning(tmp_path: Path, cog_run: Path) -> None:
    """A BLF cut in half: the warning heads both reports; the payload after the cut is
    listed, not drawn."""
    d = tmp_path / "cut"
    shutil.copytree(cog_run, d)
    data = (d / "can.blf").read_bytes()
    (d / "can.blf").write_bytes(data[: len(data) // 2])
    res = reanalyze(d / "can.blf", controller=False)
    assert res.metrics["partial"]
    end = float(res.frame["t"].iloc[-1])
    ev = [e["t"] for e in _scenario_events(cog_run)]
    assert event_times(res) == pytest.approx([t for t in ev if t <= end], abs=1e-9)
    write_outputs(res, tmp_path / "o")
    md = (tmp_path / "o" / "report.md").read_text()
    page = (tmp_path / "o" / "report.html").read_text()
    assert md.splitlines()[2].startswith("**Partial log**: it breaks at ")
    assert '<p class="warn"><b>Partial log</b>: it breaks at ' in page
    assert "no: after the log's end" in md


# ------------------------------------------------------- the Kalman gate's rejections

PHONE = Path(__file__).parent / "data" / "phone_imu.csv"
PHONE_MAP = Path(__file__).parent / "data" / "phone_imu.toml"


def test_rejection_stats_counts_the_longest_stretch() -> None:
    from scorpio.pipeline.reanalysis.offline_kalman import rejection_stats

    r = [False, True, True, False, True, True, True, False, True]
    st = rejection_stats(np.array(r), 0.005, np.arange(9) * 0.005 + 1.0)
    assert st == {"ticks": 9, "rejected": 6, "fraction": 6 / 9, "longest_ticks": 3,
                  "longest_s": 0.015, "longest_start_s": 1.02}
    none = rejection_stats(np.zeros(4, bool), 0.005)
    assert none["rejected"] == 0 and none["longest_start_s"] is None


def test_rejection_bookkeeping_changes_no_estimate() -> None:
    """The same real phone IMU, its gyro left un-inverted (the gate acts on half the
    ticks): the estimates with the bookkeeping are bit for bit those without it, and the
    vectorised filter's rejected ticks are the step filter's."""
    from scorpio.pipeline.reanalysis.offline_kalman import run_fast, run_step, theta_acc

    df = pd.read_csv(PHONE)
    g = 9.80665
    ta = theta_acc(df["Accelerometer Y (g)"].to_numpy() * g,
                   df["Accelerometer Z (g)"].to_numpy() * g)
    gy = np.radians(df["Gyroscope X (deg/s)"].to_numpy())  # the wrong sign
    p = {"gate": 3.0}
    flags = np.zeros(len(ta), bool)
    with_flags = run_step(ta, gy, 0.005, p, rejected=flags)
    assert np.array_equal(with_flags, run_step(ta, gy, 0.005, p))
    fast = run_fast(ta, gy, 0.005, p)
    assert fast.rejected is not None and np.array_equal(fast.rejected, flags)
    assert fast.gated == int(flags.sum()) > 100


def test_phone_csv_rejections_as_measured(tmp_path: Path) -> None:
    """The real phone IMU with its signal map: the gate never acts (measured: 0 of
    1,199 ticks), no warning; the report says so in its section."""
    res = reanalyze(PHONE, signal_map=PHONE_MAP)
    rej = res.metrics["kalman"]["rejections"]
    for run in ("replayed", "offline"):
        assert rej[run]["ticks"] == 1199 and rej[run]["rejected"] == 0
        assert rej[run]["longest_ticks"] == 0 and rej[run]["longest_start_s"] is None
    assert rej["warnings"] == []
    write_outputs(res, tmp_path / "o")
    md = (tmp_path / "o" / "report.md").read_text()
    assert "## Rejected accelerometer updates" in md and "Kalman gate" not in md
    assert "| 0 | 0.0 % | 0.000 | 0 | – |" in md


def test_phone_csv_with_a_wrong_gyro_sign_warns(tmp_path: Path) -> None:
    """The same recording with the mounting error the warning is for (the phone's x
    rate taken without its sign flip, ``--set map.gyro_y.sign=1``): the gate rejects the
    accelerometer on 588 of 1,199 ticks (49.0 %), 264 ticks (1.32 s) in a row from
    t = 2.36 s — a warning on stderr, at the top of both reports, in metrics.json."""
    out = tmp_path / "o"
    cp = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "reanalyze", str(PHONE),
                         "--signal-map", str(PHONE_MAP), "--set", "map.gyro_y.sign=1",
                         "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert cp.returncode == 0, cp.stderr
    warn = [ln for ln in cp.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 2, cp.stderr  # the replayed filter and the vectorised one
    assert "replayed Kalman filter" in warn[0] and "offline Kalman filter" in warn[1]
    for w in warn:
        assert "49.0 % of the ticks" in w and "1.32 s in a row (264 ticks from t = 2.360 s" in w
    m = json.loads((out / "metrics.json").read_text())["kalman"]["rejections"]
    for run in ("replayed", "offline"):
        st = m[run]
        assert (st["ticks"], st["rejected"], st["longest_ticks"]) == (1199, 588, 264)
        assert st["fraction"] == pytest.approx(0.4904, abs=1e-4)
        assert st["longest_s"] == pytest.approx(1.32)
        assert st["longest_start_s"] == pytest.approx(2.36, abs=1e-3)
    assert m["thresholds"] == {"fraction": 0.05, "total_s": 1.0, "longest_s": 1.0}
    md = (out / "report.md").read_text()
    # the warning comes before the choices, where a reader starts
    assert md.index("**Kalman gate**: the replayed") < md.index("## Choices")
    assert "| 588 | 49.0 % | 1.320 | 264 | 2.360 |" in md
    page = (out / "report.html").read_text()
    assert '<p class="warn"><b>Kalman gate</b>: the replayed' in page


def test_simulated_push_has_no_rejection_warning(push_run: Path) -> None:
    """A push rejects the accelerometer for a fraction of a second: in this 3 s run
    that is 7 % of the ticks, but 0.22 s in all and at most 0.22 s in a row — no
    warning (the fraction needs more than 1 s of rejected ticks to count)."""
    res = reanalyze(push_run, controller=False)
    rej = res.metrics["kalman"]["rejections"]
    st = rej["replayed"]
    assert st == {**rej["offline"], "filter": st["filter"]}
    assert st["fraction"] > 0.05 and st["rejected"] * 0.005 < 1.0
    assert 1.9 < st["longest_start_s"] < 2.3 and st["longest_s"] < 0.5  # the push at 2 s
    assert rej["warnings"] == []
