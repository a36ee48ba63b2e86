"""`scorpio tune`: the multi-objective tuning study, end to end on the real FMU, and the
committed studies behind the shipped parameter files."""

import json

import numpy as np
import pandas as pd
import pytest
from proc_tools import scorpio_cli

from scorpio.controllers.params import load_params
from scorpio.data import data_path
from scorpio.pipeline.tuning import objectives as obj
from scorpio.pipeline.tuning.fronts import plot_fronts
from scorpio.pipeline.tuning.study import expand, load_space, pick, tunable

FILES = ("trials.parquet", "front.parquet", "study.json")
TUNING = data_path("tuning")
SHIPPED = ("anc", "pid", "lqr")


scorpio = scorpio_cli


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    for name in ("a", "b"):
        p = scorpio("tune", "pid", "--budget", "6", "--seed", "1", "--seeds", "1",
                    "--out", str(d / name))
        assert p.returncode == 0, p.stderr
    return d


def test_tiny_study_writes_its_files(tiny):
    for f in (*FILES, "selected.toml", "front.png"):
        assert (tiny / "a" / f).is_file(), f
    trials = pd.read_parquet(tiny / "a" / "trials.parquet")
    assert len(trials) == 6 and list(trials["number"]) == list(range(6))
    assert {"effort", "rejection", "feasible", "pareto", "picked", "p.speed.i_limit"} \
        <= set(trials.columns)
    front = pd.read_parquet(tiny / "a" / "front.parquet")
    assert len(front) == int(trials["pareto"].sum()) >= 1


def test_a_tiny_study_reports_that_it_has_not_converged(tiny):
    info = json.loads((tiny / "a" / "study.json").read_text())
    c = info["convergence"]
    assert c["converged"] is False and c["evaluations"] == 6
    assert list(c["criteria"]) == ["hypervolume", "box_edges", "refinement", "neighbours",
                                   "seeds"] or set(c["criteria"]) == {
        "hypervolume", "refinement", "neighbours", "box_edges", "seeds"}
    assert "6 < 200 evaluations" in c["criteria"]["hypervolume"]["detail"]


def test_same_seed_same_study_bit_for_bit(tiny):
    for f in FILES:
        assert (tiny / "a" / f).read_bytes() == (tiny / "b" / f).read_bytes(), f


def test_resume_of_a_finished_study_gives_the_same_files(tiny):
    before = {f: (tiny / "a" / f).read_bytes() for f in FILES}
    p = scorpio("tune", "pid", "--budget", "6", "--seed", "1", "--seeds", "1",
                "--out", str(tiny / "a"), "--resume", "--json")
    assert p.returncode == 0, p.stderr
    assert {f: (tiny / "a" / f).read_bytes() for f in FILES} == before
    # --json: the summary is the study's own record
    printed = json.loads(p.stdout)
    study = json.loads((tiny / "a" / "study.json").read_text())
    assert printed["picked"] == study["picked"] and printed["n_trials"] == 6


def test_picked_point_is_on_the_front_by_the_rule(tiny):
    trials = pd.read_parquet(tiny / "a" / "trials.parquet")
    info = json.loads((tiny / "a" / "study.json").read_text())
    n = info["picked"]["number"]
    assert pick(trials) == n
    row = trials.set_index("number").loc[n]
    assert row["pareto"] and row["picked"] and int(trials["picked"].sum()) == 1
    # no trial dominates the picked one
    dom = ((trials["effort"] <= row["effort"]) & (trials["rejection"] <= row["rejection"])
           & ((trials["effort"] < row["effort"]) | (trials["rejection"] < row["rejection"]))
           & (trials["feasible"] >= row["feasible"]))
    assert not dom.any()
    sel = load_params("pid", overrides=None)  # the schema accepts the selected file's keys
    assert set(info["picked"]["overrides"]) <= {f"{t}.{k}" for t in sel for k in sel[t]}


def test_bad_input_is_one_line_with_exit_2(tmp_path):
    p = scorpio("tune", "nope", "--budget", "1", "--out", str(tmp_path / "x"))
    assert p.returncode == 2 and "error: " in p.stderr and "nope" in p.stderr
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("user data")
    p = scorpio("tune", "pid", "--budget", "1", "--out", str(tmp_path / "full"))
    assert p.returncode == 2 and "not empty" in p.stderr
    assert (tmp_path / "full" / "keep.txt").read_text() == "user data"
    assert "Traceback" not in p.stderr


def _ts(n=400, fall_at=None, theta=0.01):
    t = np.arange(n) * 0.005
    fallen = np.zeros(n, bool) if fall_at is None else t >= fall_at
    return pd.DataFrame({"t": t, "x": np.zeros(n), "theta": np.full(n, theta),
                         "theta_eq": np.zeros(n), "i_left": np.full(n, 3.0),
                         "i_right": np.full(n, 4.0), "i_ref_left": np.full(n, 3.0),
                         "i_ref_right": np.full(n, 40.0), "fallen": fallen,
                         "support": t < 0.5, "F_push": np.zeros(n),
                         "payload_mass": np.zeros(n)})


def test_objectives_and_fall_penalty():
    ok = {s: (_ts(), 2.0) for s in obj.SCENARIOS}
    o = obj.evaluate_runs(ok)
    assert o["effort"] == pytest.approx(np.sqrt((9 + 16) / 2))  # RMS over 0.5 s after release
    assert o["startup.t_limit"] == pytest.approx(0.5)          # right set-point at 40 A
    assert o["rejection"] == pytest.approx(len(obj.SCENARIOS) * 0.01) and o["feasible"] == 1.0
    fell = dict(ok, push_150N=(_ts(fall_at=1.0), 2.0))
    f = obj.evaluate_runs(fell)
    assert f["feasible"] == 0.0 and f["effort"] > obj.I_MAX
    assert f["rejection"] > o["rejection"] + obj.FALL_PENALTY
    # the earlier the fall, the worse
    assert obj.evaluate_runs(dict(ok, push_150N=(_ts(fall_at=0.7), 2.0)))["rejection"] \
        > f["rejection"]
    failed = obj.evaluate_runs(dict(ok, cog_change=(None, 2.0)))
    assert (failed["effort"], failed["rejection"]) == obj.FAILED


def test_every_paper_controller_has_a_space_with_valid_keys():
    from scorpio.config import load_toml
    from scorpio.controllers import make_controller

    paper = load_toml(data_path("batches", "paper.toml"))
    assert set(paper["controllers"]) <= set(tunable())
    for name in tunable():
        s = load_space(name)
        assert s["space"], name
        centre = {k: float(np.sqrt(lo * hi)) for k, (lo, hi) in s["space"].items()}
        make_controller(s["base"], {**s["set"], **expand(s["base"], centre)})
    assert "speed.i_limit" in load_space("pid")["space"]
    anc = load_space("anc")["space"]
    assert {"speed.k2", "speed.w1", "speed.w2", "adaptive.theta_max", "eso.omega0",
            "cog.mu"} <= set(anc)


def test_shipped_parameter_files_are_pareto_points_picked_by_the_rule():
    budgets = set()
    for name in SHIPPED:
        d = TUNING / name
        info = json.loads((d / "study.json").read_text())
        trials = pd.read_parquet(d / "trials.parquet")
        budgets.add(len(trials))
        n = pick(trials)
        assert n == info["picked"]["number"], name
        row = trials.set_index("number").loc[n]
        assert row["pareto"] and row["feasible"] > 0, name
        front = pd.read_parquet(d / "front.parquet")
        assert n in set(front["number"]), name
        params = load_params(name)
        for key, value in info["picked"]["overrides"].items():
            table, k = key.split(".")
            assert params[table][k] == value, f"{name}: {key}"
    assert len(budgets) == 1  # equal evaluation counts


def test_ablation_studies_have_the_same_budget():
    n = {p.name: len(pd.read_parquet(p / "trials.parquet"))
         for p in TUNING.iterdir() if (p / "trials.parquet").is_file()}
    assert {"anc", "pid", "lqr", "anc_no_adapt"} <= set(n) and len(set(n.values())) == 1


def test_plot_fronts_of_the_committed_studies(tmp_path):
    out = plot_fronts([TUNING / name for name in SHIPPED], tmp_path / "fronts.png")
    assert out.stat().st_size > 10_000


def test_settling_is_a_constraint():
    n = 1400  # 7 s: released at 0.5 s, settled from 3.5 s unless the pitch error says not
    ok = {s: (_ts(n), 7.0) for s in obj.SCENARIOS}
    assert obj.evaluate_runs(ok)["feasible"] == 1.0
    swing = _ts(n)
    swing.loc[swing["t"] > 5.0, "theta"] = 0.05  # still 0.05 rad off 4.5 s after release
    o = obj.evaluate_runs(dict(ok, mode_switch=(swing, 7.0)))
    assert o["feasible"] == 0.0 and o["falls"] == 0.0
    assert o["unsettled"] == pytest.approx(0.02) and o["settle.mode_switch"] == 0.05
    # before 3 s after the release the error does not count
    early = _ts(n)
    early.loc[early["t"] < 3.4, "theta"] = 0.2
    assert obj.evaluate_runs(dict(ok, mode_switch=(early, 7.0)))["feasible"] == 1.0


def test_objectives_from_the_workers_equal_those_of_the_written_time_series(tmp_path):
    """The batch engine's reduction (run_terms in the worker) gives the objectives that
    evaluate_runs gives from the runs' timeseries.parquet, bit for bit, and a resumed
    batch gives them again from its directory."""
    from scorpio.pipeline.sim import scenario as scenario_mod
    from scorpio.pipeline.tuning.study import _run_batch

    d = load_space("pid")
    pts = [{k: float(np.sqrt(lo * hi)) * f for k, (lo, hi) in d["space"].items()}
           for f in (0.7, 1.3)]
    trials = [{"number": i, "point": p, "overrides": expand("pid", p)}
              for i, p in enumerate(pts)]
    out = tmp_path / "b"
    res = _run_batch("chk", d, trials, out, {"workers": 2}, False, True, None)
    durations = {s: float(scenario_mod.load(sh, so)["duration"])
                 for s, (sh, so) in obj.SCENARIO_RUNS.items()}
    dirs = {json.loads((p / "run.json").read_text())["batch"]["label"]: p
            for p in (out / "runs").iterdir()}
    for tr, r in zip(trials, res, strict=True):
        parts = {s: (pd.read_parquet(dirs[f"{s}/pid/t{tr['number']:04d}"]
                                     / "timeseries.parquet"), durations[s])
                 for s in obj.SCENARIOS}
        assert obj.evaluate_runs(parts) == r
    (out / "objectives.json").unlink()  # resume the batch itself, from its run directories
    again = _run_batch("chk", d, trials, out, {"workers": 2}, True, True, None)
    assert again == res
