"""``scorpio compare`` on run directories: the table (terminal, Markdown, HTML) and figures.

The run directories are built here from synthetic timeseries with the exact columns of
``docs/interfaces.md`` (a release, a push and a payload in one run, so every figure has
something to show); a last test uses two real short co-simulation runs when the runner
can run on this machine.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scorpio.errors import ConfigError, ScorpioError
from scorpio.pipeline import metrics as M
from scorpio.pipeline.analysis import compare as compare_mod
from scorpio.pipeline.analysis.figures import FIGURES
from scorpio.pipeline.sim import rundir

DT = 0.005
PNG = b"\x89PNG\r\n\x1a\n"
EVENTS = [
    {"kind": "release", "t": 1.0},
    {"kind": "push", "t": 4.0, "peak": 150.0, "duration": 0.3, "height": 0.8},
    {"kind": "payload", "t": 7.0, "mass": 5.0, "x": 0.3, "z": 0.4},
]
COLUMNS = ["t", "x", "v", "theta", "omega", "yaw", "yaw_rate", "i_left", "i_right", "u_left",
           "u_right", "theta_eq", "fallen", "acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left",
           "enc_right", "heading", "i_ref_left", "i_ref_right", "F_push", "payload_mass",
           "payload_x", "payload_z", "support", "v_target", "yaw_rate_target"]


def lobe(t: np.ndarray, t0: float, amp: float, sigma: float, w: float) -> np.ndarray:
    tau = np.clip(t - t0, 0.0, None)
    return np.where(t >= t0, amp * np.exp(-sigma * tau) * np.sin(w * tau), 0.0)


def synthetic_ts(gain: float, t_end: float = 12.0, fall_at: float | None = None,
                 theta_o: bool = True) -> pd.DataFrame:
    """A release from 0.10 rad at 1 s, a 150 N push at 4 s, a 5 kg payload at 7 s.

    ``gain`` > 1 makes a livelier, more oscillating response (the PID-like run).
    """
    t = DT * np.arange(int(round(t_end / DT)) + 1)
    n = t.size
    theta_eq = np.where(t >= 7.0, -0.035, 0.0)
    rest = np.where(t < 1.0, 0.10, 0.0)
    release = np.where(t >= 1.0, 0.10 * np.exp(-1.5 * (t - 1.0)) * np.cos(
        2.0 * gain * (t - 1.0)), 0.0)
    push = lobe(t, 4.0, 0.04 * gain, 2.0 / gain, 5.0)
    theta = theta_eq + rest + release + push + lobe(t, 7.0, 0.02, 1.0, 3.0)
    x = (0.08 * gain * (1 - np.exp(-np.clip(t - 1.0, 0, None)))
         + 0.3 * lobe(t, 4.0, 1.0, 0.6 * gain, 1.2)
         + np.where(t >= 7.0, (0.05 * gain - 0.04) * (1 - np.exp(-(t - 7.0))), 0.0))
    current = 10.0 * gain * (lobe(t, 1.0, 1.0, 2.0, 4.0 * gain) + lobe(t, 4.0, 1.5, 2.0, 5.0))
    df = pd.DataFrame({
        "t": t, "x": x, "v": np.gradient(x, t), "theta": theta,
        "omega": np.gradient(theta, t), "yaw": 0.0003 * t, "yaw_rate": np.full(n, 3e-4),
        "i_left": current, "i_right": current * 0.97, "u_left": 0.37 * current + 2.0,
        "u_right": 0.37 * current * 0.97 + 2.0, "theta_eq": theta_eq,
        "fallen": np.zeros(n, dtype=bool), "acc_x": -9.81 * np.sin(theta),
        "acc_z": 9.81 * np.cos(theta), "gyro_y": np.gradient(theta, t), "gyro_z": np.zeros(n),
        "enc_left": (x * 1000).astype(np.int64), "enc_right": (x * 1000).astype(np.int64),
        "heading": 0.0003 * t, "i_ref_left": current, "i_ref_right": current,
        "F_push": np.where((t >= 4.0) & (t < 4.3), 150 * np.sin(np.pi * (t - 4.0) / 0.3), 0.0),
        "payload_mass": np.where(t >= 7.0, 5.0, 0.0), "payload_x": np.full(n, 0.3),
        "payload_z": np.full(n, 0.4), "support": t < 1.0, "v_target": np.zeros(n),
        "yaw_rate_target": np.zeros(n),
    })
    df["ctl_theta_hat"] = theta
    if theta_o:
        df["ctl_theta_o"] = np.where(t >= 7.0, -0.035 * (1 - np.exp(-(t - 7.0) / 0.8)), 0.0)
    if fall_at is not None:
        df = df[df["t"] <= fall_at + 1e-9].copy()
        df.loc[df.index[-1], "fallen"] = True
    return df


def make_run_dir(path: Path, controller: str, seed: int, gain: float, *,
                 fall_at: float | None = None, theta_o: bool = True,
                 with_metrics: bool = True) -> Path:
    ts = synthetic_ts(gain, fall_at=fall_at, theta_o=theta_o)
    assert list(ts.columns[: len(COLUMNS)]) == COLUMNS
    path.mkdir(parents=True)
    ts.to_parquet(path / "timeseries.parquet", index=False)
    fell = fall_at is not None
    meta = {"status": "complete", "scenario": {"duration": 12.0}, "scenario_name": "synthetic",
            "controller": {"name": controller, "params": {}}, "seed": seed,
            "fmi_version": 2, "fmu_sha256": "0" * 64, "events": EVENTS, "fell": fell,
            "t_fall": fall_at, "error": None, "versions": {}, "git_revision": None,
            "wall_time_s": 0.1}
    (path / "run.json").write_text(json.dumps(meta))
    if with_metrics:
        m = M.compute_metrics(ts, EVENTS, fell=fell)
        (path / "metrics.json").write_text(json.dumps(m, allow_nan=False))
    return path


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[list[Path], Path]:
    root = tmp_path_factory.mktemp("runs")
    anc = make_run_dir(root / "anc", "anc", 1, 1.0)
    # the PID-like run: no metrics.json (recomputed) and no zero-offset telemetry
    pid = make_run_dir(root / "pid", "pid", 1, 1.8, theta_o=False, with_metrics=False)
    return [anc, pid], root


def test_compare_two_runs_writes_the_table_and_every_figure(two_runs):
    dirs, root = two_runs
    out = root / "cmp"
    res = compare_mod.compare_runs(dirs, out)
    assert set(res.figures) == set(FIGURES) == {"fig4a", "fig4b", "fig6", "fig8"}
    for name, path in res.figures.items():
        assert path == out / f"{name}.png"
        assert path.read_bytes()[:8] == PNG and path.stat().st_size > 20_000
    # nothing left under a temporary name (the output policy's marker names the command)
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [".scorpio-output"]

    labels = ["anc/synthetic/s1", "pid/synthetic/s1"]
    assert [r.label for r in res.runs] == labels
    assert [r.recomputed for r in res.runs] == [False, True]

    md = res.markdown.read_text()
    assert all(lab in md for lab in labels)
    for name in ("peak_pitch_error", "settling_time", "rebound", "fell",
                 "payload1_zero_offset_error", "release1_pitch_crossings"):
        assert f"| {name} |" in md, name
    assert all(f"({name}.png)" in md for name in FIGURES)

    page = res.html.read_text()
    assert page.count("data:image/png;base64,") == len(FIGURES)
    assert "<table>" in page and all(lab in page for lab in labels)

    data = json.loads(res.json.read_text())
    pid_metrics = data["metrics"]["pid/synthetic/s1"]
    expected = M.compute_metrics(pd.read_parquet(dirs[1] / "timeseries.parquet"), EVENTS,
                                 fell=False)
    assert pid_metrics == expected
    assert pid_metrics["payload1_zero_offset_error"] is None  # no ctl_theta_o
    assert data["metrics"]["anc/synthetic/s1"]["payload1_zero_offset_error"] is not None


def test_table_rows_values_and_best_marks(two_runs):
    dirs, _ = two_runs
    runs = rundir.load_runs(dirs)
    rows = compare_mod.table(runs)
    assert rows[0] == ["metric", "unit", "better", "anc/synthetic/s1", "pid/synthetic/s1",
                       "difference (B − A)", "relative (%)"]
    by_name = {r[0]: r for r in rows[1:]}
    # primary event is the push; the PID-like run (gain 1.8) draws more current
    anc_i, pid_i = (runs[k].metrics["peak_current"] for k in (0, 1))
    assert anc_i < pid_i
    assert by_name["peak_current"][3] == f"**{anc_i:.4g}**"
    assert by_name["peak_current"][4] == f"{pid_i:.4g}"
    assert by_name["peak_current"][1:3] == ["A", "lower"]
    assert by_name["fell"][3:] == ["no", "no", "–", "–"]  # a tie is not marked, no difference
    # unprefixed + run rows come first, then the per-event rows
    names = [r[0] for r in rows[1:]]
    assert names.index("run_final_displacement") < names.index("release1_event_t")
    assert compare_mod.fmt(None) == "–" and compare_mod.fmt(0.000123456) == "0.0001235"


def test_cli_compare_prints_the_table(two_runs, capsys):
    from scorpio.pipeline.cli.app import main

    dirs, root = two_runs
    out = root / "cli-out"
    with pytest.raises(SystemExit) as exc:
        main(["compare", *map(str, dirs), "--out", str(out)])
    assert exc.value.code in (0, None)
    text = capsys.readouterr().out
    assert "peak_pitch_rate" in text and "anc/synthetic/s1" in text and "pid/synthetic/s1" in text
    assert "release1_peak_current" not in text  # per-event rows only with --all
    assert (out / "index.html").is_file() and (out / "fig8.png").is_file()


def test_not_a_run_directory_is_a_one_line_config_error(tmp_path, two_runs, capsys):
    from scorpio.pipeline.cli.app import main

    dirs, _ = two_runs
    bogus = tmp_path / "not-a-run"
    bogus.mkdir()
    (bogus / "notes.txt").write_text("hello")
    with pytest.raises(ConfigError, match="not-a-run: not a run directory"):
        compare_mod.compare_runs([dirs[0], bogus], tmp_path / "o")
    with pytest.raises(ConfigError, match="not a run directory"):
        rundir.read_run_dir(tmp_path / "missing")
    with pytest.raises(SystemExit) as exc:
        main(["compare", str(dirs[0]), str(bogus), "--out", str(tmp_path / "o2")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not-a-run" in err and err.startswith("error:")


def test_damaged_run_json_is_named(tmp_path):
    d = make_run_dir(tmp_path / "r", "anc", 0, 1.0)
    (d / "run.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"run\.json: not valid JSON"):
        rundir.read_run_dir(d)


def test_compare_with_a_run_that_fell(tmp_path):
    anc = make_run_dir(tmp_path / "anc", "anc", 2, 1.0)
    pid = make_run_dir(tmp_path / "pid", "pid", 2, 1.8, fall_at=8.5, theta_o=False)
    res = compare_mod.compare_runs([anc, pid], tmp_path / "out")
    fallen = res.runs[1]
    assert fallen.fell and fallen.metrics["t_fall"] == pytest.approx(8.5)
    # the fall is 1.5 s after the payload at 7 s, not in the primary (push) window
    assert fallen.metrics["payload1_time_to_fall"] == pytest.approx(1.5)
    assert fallen.metrics["time_to_fall"] is None
    assert fallen.metrics["payload1_iae_pitch"] is None and fallen.metrics["iae_pitch"] > 0
    assert "pid/synthetic/s2" in res.markdown.read_text()
    assert all(p.is_file() for p in res.figures.values())


def test_compare_two_real_short_runs(tmp_path):
    """Two real co-simulation runs (3 s of the push scenario) if the runner can run here."""
    from scorpio.pipeline.sim import runner
    dirs = []
    for ctl in ("anc", "pid"):
        try:
            runner.simulate("push_150N", ctl, seed=0, overrides={"duration": 3.0},
                            out=tmp_path / ctl, logs="none")
        except ScorpioError as exc:
            pytest.skip(f"the co-simulation runner cannot run here yet: {exc}")
        dirs.append(tmp_path / ctl)
    res = compare_mod.compare_runs(dirs, tmp_path / "out")
    assert all(p.read_bytes()[:8] == PNG for p in res.figures.values())
    for r in res.runs:
        assert not r.recomputed
        assert r.metrics["peak_current"] is not None
        assert not math.isnan(r.metrics["peak_pitch_error"])


def test_stale_metrics_json_is_recomputed(tmp_path):
    d = make_run_dir(tmp_path / "r", "anc", 0, 1.0)
    (d / "metrics.json").write_text(json.dumps({"peak_current": 1.0}))  # an older version's
    run = rundir.read_run_dir(d)
    assert run.recomputed and run.metrics["peak_current"] != 1.0
    assert set(M.METRICS) <= set(run.metrics)
