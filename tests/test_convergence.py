"""The convergence criteria of `scorpio tune` (pipeline/tuning/convergence.py), each
against a case built by hand or an independent computation."""

import itertools
import json

import numpy as np
import pandas as pd
import pytest

from scorpio.pipeline.tuning import convergence as conv
from scorpio.pipeline.tuning.study import load_space


def _union_area(points, ref):
    """The dominated area by brute force: the union of the rectangles [e, ref_e] x
    [r, ref_r], summed over the grid cells that every coordinate cuts the box into."""
    p = [(e, r) for e, r in points if e < ref[0] and r < ref[1]]
    xs = sorted({e for e, _ in p} | {ref[0]})
    ys = sorted({r for _, r in p} | {ref[1]})
    area = 0.0
    cells = itertools.product(itertools.pairwise(xs), itertools.pairwise(ys))
    for (x0, x1), (y0, y1) in cells:
        if any(e <= x0 and r <= y0 for e, r in p):
            area += (x1 - x0) * (y1 - y0)
    return area


def test_hypervolume_equals_the_union_of_rectangles():
    rng = np.random.default_rng(3)
    for _ in range(50):
        pts = rng.uniform([5, 0.05], [45, 1.2], size=(rng.integers(1, 30), 2))
        assert conv.hypervolume(pts) == pytest.approx(_union_area(pts, conv.REFERENCE_POINT))
    assert conv.hypervolume([(10, 0.5), (20, 0.2), (30, 0.1), (15, 0.6)]) == pytest.approx(22.0)
    assert conv.hypervolume(np.empty((0, 2))) == 0.0
    assert conv.hypervolume([(50, 0.1), (10, 2.0)]) == 0.0  # beyond the reference point


def _trials(objs, feasible=None):
    n = len(objs)
    return pd.DataFrame({"number": range(n), "effort": [o[0] for o in objs],
                         "rejection": [o[1] for o in objs],
                         "feasible": feasible if feasible is not None else [1.0] * n})


def test_hypervolume_criterion_reads_the_last_quarter():
    flat = [(20.0, 0.5)] * 300 + [(19.99, 0.5)] * 100
    c = conv.hypervolume_criterion(_trials(flat))
    assert c["met"] and c["value"] < conv.HV_GROWTH
    growing = [(20.0, 0.5)] * 300 + [(12.0, 0.3)] * 100
    c = conv.hypervolume_criterion(_trials(growing))
    assert not c["met"] and c["value"] > 0.3 and "grew" in c["detail"]
    # too few evaluations, or nothing feasible: not met whatever the growth
    assert not conv.hypervolume_criterion(_trials(flat[:100]))["met"]
    assert not conv.hypervolume_criterion(_trials(flat, [0.0] * 400))["met"]
    # infeasible rows do not count
    tr = _trials(flat + [(1.0, 0.01)] * 10, [1.0] * 400 + [0.0] * 10)
    assert conv.hypervolume_criterion(tr)["met"]


def test_improvement_is_one_objective_better_the_other_not_worse():
    p = (10.0, 0.2)
    assert conv.improvement(p, (9.0, 0.2)) == pytest.approx(0.1)
    assert conv.improvement(p, (10.0, 0.19)) == pytest.approx(0.05)
    assert conv.improvement(p, (9.0, 0.21)) == 0.0          # worse rejection
    assert conv.improvement(p, (5.0, 0.1), q_feasible=False) == 0.0
    # the refinement's score: negative gain inside the cone, worsening outside
    assert conv.refinement_score(p, (9.0, 0.2), True) == pytest.approx(-0.1)
    assert conv.refinement_score(p, (9.0, 0.22), True) == pytest.approx(0.1)
    assert conv.refinement_score(p, (9.0, 0.2), False) >= 1.0


def test_neighbours_move_one_key_each_within_the_box():
    space = {"a": (0.5, 10.0), "b": (1.0, 2.0)}
    nb = conv.neighbours({"a": 1.0, "b": 2.0}, space)
    for key, _move, q in nb:
        other = "b" if key == "a" else "a"
        assert q[other] == {"a": 1.0, "b": 2.0}[other]
        assert space[key][0] <= q[key] <= space[key][1]
    moves = {(k, m) for k, m, _ in nb}
    assert {("a", "x1.5"), ("a", "x3"), ("a", "/1.5"), ("a", "/3"), ("a", "high")} <= moves
    assert ("a", "low") not in moves  # /3 reaches the low edge: the same point once
    assert not any(k == "b" and m in ("x1.5", "x3", "high") for k, m in moves)  # at the edge
    assert len(conv.neighbours({k: float(np.sqrt(lo * hi)) for k, (lo, hi) in space.items()},
                               space)) == 6 + 2  # b: x1.5, x3 clip to high; /1.5, /3 to low


def test_edges_and_widening_stop_at_hard_limits():
    space = {"a": (0.5, 10.0), "b": (1.0, 2.0), "c": (1.0, 100.0)}
    limits = {"b": (None, 2.0)}
    at = conv.edges({"a": 0.51, "b": 2.0, "c": 10.0}, space, limits)
    assert {(e["key"], e["side"], e["hard"]) for e in at} == {("a", "low", False),
                                                              ("b", "high", True)}
    wide = conv.widen(space, at, limits)
    assert wide["a"] == (0.1667, 10.0)  # 0.5 / 3 to 4 digits and wide["b"] == (1.0, 2.0)
    assert wide["c"] == space["c"]
    # never past a hard limit
    assert conv.widen({"a": (0.5, 10.0)}, [{"key": "a", "side": "low", "hard": False}],
                      {"a": (0.3, None)})["a"] == (0.3, 10.0)


def test_seed_agreement():
    a = {"seed": 0, "hypervolume": 20.0, "picked": {"effort": 10.0, "rejection": 0.1}}
    b = {"seed": 1, "hypervolume": 20.5, "picked": {"effort": 10.2, "rejection": 0.101}}
    assert conv.seeds_criterion(a, b)["met"]
    c = {**b, "picked": {"effort": 10.2, "rejection": 0.086}}
    r = conv.seeds_criterion(a, c)
    assert not r["met"] and "rejection >" in r["detail"] and r["value"] == pytest.approx(0.14)


def test_every_shipped_space_keeps_inside_its_hard_limits():
    from scorpio.pipeline.tuning.study import tunable

    for name in tunable():
        s = load_space(name)
        for k, (lo, hi) in s["limits"].items():
            assert k in s["space"] and s["limit_reasons"][k]
            assert lo is None or s["space"][k][0] >= lo
            assert hi is None or s["space"][k][1] <= hi


def test_a_study_without_a_report_has_not_converged():
    c = conv.load_convergence("pid")
    assert c["converged"] is False and "no convergence report" in c["reason"]


# --- the procedure, on a function whose front and pick are known ------------------------

def _objective(p):
    """Two objectives of (kp, kd) with a known front: effort least at kp = 495, kd = 552,
    rejection least at kp = 182, kd = 1500 - outside the PID's kd box [10, 600], so the
    pick (least effort within 10 % of the best rejection) lies past the box's high edge
    (at kp ~ 211, kd ~ 1290, where the 10 % disc around the rejection optimum is nearest
    the effort optimum)."""
    x = np.log(p["attitude.kp"] / 300.0)
    y = np.log(p["attitude.kd"] / 1500.0)
    return {"effort": 10 + 4 * (x - 0.5) ** 2 + 2 * (y + 1) ** 2,
            "rejection": 0.1 + 0.2 * (x + 0.5) ** 2 + 0.2 * y ** 2,
            "feasible": 1.0, "falls": 0.0, "unsettled": 0.0}


KEYS = ["attitude.kp", "attitude.kd"]


@pytest.fixture(scope="module")
def converged(tmp_path_factory):
    from scorpio.pipeline.tuning.study import run_study

    out = tmp_path_factory.mktemp("conv") / "pid"
    lines = []
    # ask-batches of 24, not the closed-loop studies' 96: a 2-parameter function needs no
    # lockstep blocks, and 700 evaluations leave TPE ~30 sequential updates
    info = run_study("pid", 700, 0, out, keys=KEYS, min_evaluations=48,
                     objective=_objective, say=lines.append, start={}, batch_size=24)
    return out, info, lines


def test_the_procedure_converges_to_the_known_pick(converged):
    out, info, lines = converged
    c = info["convergence"]
    assert c["converged"], c["criteria"]
    assert all(c["criteria"][k]["met"] is True for k in conv.CRITERIA)
    assert c["evaluations"] == info["n_trials"] < 700
    # the box widened past the rejection optimum's kd, the history says when
    assert len(c["boxes"]) >= 2 and c["boxes"][-1]["space"]["attitude.kd"][1] > 1300
    assert info["space"]["attitude.kd"][1] > 600 and info["initial_space"]["attitude.kd"] \
        == [10.0, 600.0]
    pk = info["picked"]["params"]
    assert pk["attitude.kp"] == pytest.approx(211, rel=0.1)
    assert pk["attitude.kd"] == pytest.approx(1290, rel=0.1)
    # the readings were said as the study went, and the second seed is in OUT/seed1
    assert any("box widened" in x for x in lines) and any("refinement" in x for x in lines)
    second = json.loads((out / "seed1" / "study.json").read_text())
    assert info["sampler"]["batch_size"] == 24 == second["sampler"]["batch_size"]
    assert second["seed"] == 1 and second["convergence"]["criteria"]["seeds"] \
        == c["criteria"]["seeds"]
    trials = pd.read_parquet(out / "trials.parquet")
    assert {"tpe", "refine", "neighbour"} <= set(trials["phase"])
    assert (out / "front.png").stat().st_size > 20_000


def test_the_report_is_what_the_reader_gives(converged):
    out, info, _ = converged
    assert conv.load_convergence(out) == info["convergence"]


def test_a_spent_budget_is_not_converged_and_says_why(tmp_path):
    from scorpio.pipeline.tuning.study import run_study

    info = run_study("pid", 60, 0, tmp_path / "s", keys=KEYS, min_evaluations=48,
                     objective=_objective, seeds=1, start={"attitude.kp": 200.0,
                                                         "attitude.kd": 5000.0})
    trials = pd.read_parquet(tmp_path / "s" / "trials.parquet")
    # the start is the first trial, clipped into the box
    assert (trials.loc[0, "p.attitude.kp"], trials.loc[0, "p.attitude.kd"]) == (200.0, 600.0)
    c = info["convergence"]
    assert not c["converged"] and c["evaluations"] == 60
    assert c["criteria"]["seeds"]["met"] is None and "one seed" in \
        c["criteria"]["seeds"]["detail"]
    # what was not reached is said, not left out
    assert all(k in c["criteria"] for k in conv.CRITERIA)
    assert any(c["criteria"][k]["met"] is not True for k in conv.CRITERIA[:4])


def test_same_seed_same_procedure_bit_for_bit(tmp_path):
    from scorpio.pipeline.tuning.study import run_study

    for d in ("a", "b"):
        run_study("pid", 150, 4, tmp_path / d, keys=KEYS, min_evaluations=48,
                  objective=_objective, seeds=1)  # from [pid.start]
    for f in ("trials.parquet", "study.json", "selected.toml"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def _gentle_kd(p):
    """A bowl in kp; in kd a slope so gentle that each × 1.5 of kd gains ~0.4 % rejection
    (within criterion 4's 1 %), down to a floor at kd = 300 e (~815, inside the box)."""
    x = np.log(p["attitude.kp"] / 300.0)
    y = np.log(p["attitude.kd"] / 300.0)
    return {"effort": 10 + 4 * x ** 2 + 0.01 * y ** 2,
            "rejection": 0.101 + 0.2 * x ** 2 - 0.001 * min(y, 1.0),
            "feasible": 1.0, "falls": 0.0, "unsettled": 0.0}


def test_a_pick_moved_within_one_percent_is_rechecked_in_its_round(tmp_path):
    """A neighbour better by at most 1 % that becomes the pick has its own box edges and
    neighbours read in the same round (PICK_RECHECKS): the round ends there instead of
    beginning again with TPE (which, on the LQR's real study, never ended)."""
    from scorpio.pipeline.tuning.study import run_study

    lines: list[str] = []
    info = run_study("pid", 800, 0, tmp_path / "s", keys=KEYS, min_evaluations=48,
                     objective=_gentle_kd, say=lines.append, start={}, batch_size=24,
                     seeds=1)
    seq = [x.split("] ")[1].split(":")[0] for x in lines if "] " in x]
    last_refine = len(seq) - 1 - seq[::-1].index("refinement")
    # the last round: refinement, the neighbours moving the pick, its edges and
    # neighbours re-read, the hypervolume: no TPE stretch in between
    assert seq[last_refine:] == ["refinement", "neighbours", "box_edges", "neighbours",
                                 "hypervolume"], seq
    crit = info["convergence"]["criteria"]
    assert all(crit[k]["met"] is True for k in conv.CRITERIA[:4]), crit
    assert info["n_trials"] < 800
