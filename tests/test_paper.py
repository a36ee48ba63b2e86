"""``scorpio paper --seeds 1 --conditions 3`` end to end: the paper batch on the real FMU,
the claims over three sampled conditions, the claims table, the ablation and metrics
tables, the figures, the claim maps and the index page.

One reduced run (42 paper runs, one seed, and 3 × 12 condition runs) is shared by the
tests of this module (~40 s on two cores); the verdicts are then recomputed from its
results table with one value changed.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from pathlib import Path

import pandas as pd
import pytest

from scorpio.data import data_path
from scorpio.errors import ConfigError
from scorpio.pipeline.analysis import claims as C
from scorpio.pipeline.analysis import paper

PNG = b"\x89PNG\r\n\x1a\n"
CONDITIONS = 3
STUDIES = sorted(data_path("tuning").glob("*/front.parquet"))


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory) -> Path:
    from scorpio.pipeline.cli.app import main

    out = tmp_path_factory.mktemp("paper") / "report"
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            main(["paper", "--seeds", "1", "--conditions", str(CONDITIONS), "--workers", "2",
                  "--out", str(out), "--json"])
    except SystemExit as exc:  # typer exits 0 after a command
        assert exc.code in (0, None)
    (out.parent / "stdout.json").write_text(printed.getvalue())
    return out


def test_paper_json_summary_is_the_report(report_dir):
    # --json: stdout is one JSON document, the claims as claims.json holds them
    summary = json.loads((report_dir.parent / "stdout.json").read_text())
    claims = json.loads((report_dir / "claims.json").read_text())
    assert [c["id"] for c in summary["claims"]] == [c["id"] for c in claims]
    assert summary["claims_held"] == sum(c["holds"] for c in claims)
    assert summary["claims_undecided"] == sum(not c["decided"] for c in claims)
    # every experiment x every controller and ablation, and C5's carried-over run
    n_ctl = len(paper.paper_spec(1).data["controllers"])
    assert summary["runs"] == summary["runs_complete"] == len(paper.EXPERIMENTS) * n_ctl + 1
    assert summary["condition_runs"] == summary["condition_runs_complete"] > 0
    assert Path(summary["files"]["index.html"]) == report_dir / "index.html"


def test_paper_writes_the_claims_table_with_computed_verdicts(report_dir, capsys):
    claims = json.loads((report_dir / "claims.json").read_text())
    ids = [c["id"] for c in claims]
    assert {f"C{i}" for i in range(1, 9)} <= set(ids)
    for c in claims:
        assert {"id", "claim", "metric", "anc", "pid", "holds", "would_hold", "decided",
                "tests"} <= set(c)
        assert isinstance(c["holds"], bool)
        assert c["would_hold"] == all(t["holds"] for t in c["tests"])
        assert c["holds"] == (c["decided"] and c["would_hold"])
        # the committed studies have no convergence report: every claim is undecided
        assert c["verdict"] == "undecided" and c["undecided_reason"]
        for t in c["tests"]:
            assert t["verdict"] in ("holds", "fails", "undefined")
            assert t["detail"].endswith(f": {t['verdict']}") or "decided by" in t["detail"]
    # front readings next to C1, C2, C7 (anc against pid, anc_no_adapt)
    fronts = {c["id"]: c["front_reading"] for c in claims if c.get("front_reading")}
    if STUDIES:
        assert set(fronts) == {"C1", "C2", "C7"}
        assert fronts["C7"]["b"] == "anc_no_adapt" and "at equal rejection" in \
            fronts["C7"]["text"]
    # the verdicts are those computed from the batch's results table
    df = pd.read_parquet(report_dir / "batch" / "results.parquet")
    first = paper.paper_spec().data["seeds"][0]
    n_ctl = len(paper.paper_spec(1).data["controllers"])
    assert len(df) == len(paper.EXPERIMENTS) * n_ctl and set(df["seed"]) == {first}
    assert (df["status"] == "complete").all()
    # with C5's carried-over run (OUT/carried, a batch of its own)
    carried = pd.read_parquet(report_dir / "carried" / "results.parquet")
    assert list(carried["variant"]) == [paper.CARRIED_VARIANT]
    again = C.evaluate_claims(pd.concat([df, carried], ignore_index=True))
    assert [c["holds"] for c in again] == [c["holds"] for c in claims]
    assert [[t["verdict"] for t in c["tests"]] for c in again] == \
        [[t["verdict"] for t in c["tests"]] for c in claims]
    # the Markdown table: one row per test, each with its claim's verdict
    md = (report_dir / "claims.md").read_text()
    assert "| id | claim | metric | test | A | B | A − B | result | holds |" in md
    assert "docs/controllers.md" in md and "computed" in md
    table = md.split("## The tests behind the verdicts", 1)[0]
    for c in claims:
        rows = [line for line in table.splitlines() if line.startswith(f"| {c['id']} |")]
        assert len(rows) == len(c["tests"])
        for row in rows:
            assert row.rstrip().endswith(f"| **undecided** (would: "
                                         f"{'yes' if c['would_hold'] else 'no'}) |")
    assert "## Undecided claims and front readings" in md and "front reading" in md
    # angles in degrees in the tables (claims.json keeps radians): C2's peak pitch error
    c2 = next(c for c in claims if c["id"] == "C2")
    rad = c2["anc"]["peak_pitch_error"]["median"]
    row = next(line for line in table.splitlines() if line.startswith("| C2 |")
               and "peak_pitch_error (deg)" in line)
    assert f"anc: {C._fmt(math.degrees(rad))}" in row
    assert C._fmt(rad) not in row
    assert "anc < 0.286 deg" in md and "0.005 rad" not in md  # C3's threshold
    for name in ("metrics.md", "ablation.md", "conditions.md"):
        text = (report_dir / name).read_text()
        assert "| rad" not in text and "| deg" in text, name


def test_a_changed_metric_value_flips_the_verdict(report_dir):
    df = pd.read_parquet(report_dir / "batch" / "results.parquet")
    sel = (df.scenario == "mode_switch") & (df.variant == "anc")
    pid = float(df.loc[(df.scenario == "mode_switch") & (df.variant == "pid"),
                       "m.peak_pitch_rate"].iloc[0])
    low, high = df.copy(), df.copy()
    low.loc[sel, "m.peak_pitch_rate"] = 0.5 * pid
    high.loc[sel, "m.peak_pitch_rate"] = 2.0 * pid
    t_low = next(c for c in C.evaluate_claims(low) if c["id"] == "C1")["tests"][0]
    c_high = next(c for c in C.evaluate_claims(high) if c["id"] == "C1")
    assert t_low["metric"] == "peak_pitch_rate" and t_low["holds"]
    assert not c_high["tests"][0]["holds"] and not c_high["holds"]


def test_paper_writes_every_file_atomically(report_dir):
    for name in ("claims.md", "claims.json", "metrics.md", "ablation.md", "index.html"):
        assert (report_dir / name).stat().st_size > 500, name
    figs = sorted(p.stem for p in (report_dir / "figures").glob("*.png"))
    # every claim the conditions map (not C5, read on an estimate another run carried over)
    maps = [f"claim_map_{c.id}" for c in paper.mappable(C.load_claims())]
    # the tuning fronts, drawn from the committed studies (data/tuning/*/front.parquet)
    fronts = ["fronts"] if STUDIES else []
    assert figs == sorted([*paper.PAPER_FIGURES, *maps, *fronts])
    for p in (report_dir / "figures").glob("*.png"):
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 20_000
    assert not [p for p in report_dir.rglob(".*tmp*")]
    page = (report_dir / "index.html").read_text()
    links = set(re.findall(r'(?:href|src)="([^"]+)"', page))
    for target in ("claims.md", "claims.json", "metrics.md", "ablation.md",
                   "batch/summary.md", *(f"figures/{s}.png" for s in paper.PAPER_FIGURES)):
        assert target in links, target
        assert (report_dir / target).is_file()
    metrics = (report_dir / "metrics.md").read_text()
    for scen, _ in paper.EXPERIMENTS:
        assert f"`{scen}`" in metrics
    assert "| metric | unit | anc | pid | lqr | anc_no_adapt |" in metrics
    ablation = (report_dir / "ablation.md").read_text()
    assert "| claim | anc | anc_no_adapt | anc_no_cog | anc_no_eso | anc_linear |" in ablation
    assert "**C7**" in ablation and "**C8**" in ablation


def test_resume_reuses_the_runs_and_rewrites_the_report(report_dir):
    before = json.loads((report_dir / "claims.json").read_text())
    ids = pd.concat([pd.read_parquet(report_dir / d / "results.parquet")
                     for d in ("batch", "carried")]).set_index("label")["run_id"]
    from scorpio.pipeline.cli.analysis import draw_fronts

    rep = paper.run_paper(report_dir, seeds=1, workers=2, resume=True,
                          conditions=CONDITIONS, fronts=draw_fronts)
    after = rep.results.set_index("label")
    same = after["run_id"] == ids.reindex(after.index)
    # runs of the same code and configuration are kept; a source file edited meanwhile
    # (another change landing) changes the run ids, and those runs are redone
    assert (after.loc[same, "worker"] == "resumed").all()
    assert (after.loc[~same, "worker"] != "resumed").all()
    if same.all():
        assert [c["holds"] for c in rep.claims] == [c["holds"] for c in before]
    assert rep.files["index.html"] == report_dir / "index.html"


def test_paper_option_and_directory_errors(tmp_path):
    with pytest.raises(ConfigError, match="--seeds"):
        paper.paper_spec(0)
    assert {r.seed for r in paper.paper_spec(2).runs} == {101, 102}
    other = tmp_path / "out" / "batch"
    other.mkdir(parents=True)
    (other / "something.txt").write_text("mine")
    # OUT holds a directory scorpio did not write: the output policy refuses OUT itself
    with pytest.raises(ConfigError, match="not written by a scorpio command"):
        paper.run_paper(tmp_path / "out", seeds=1)
    assert (other / "something.txt").is_file()  # never deleted
    bad = tmp_path / "claims.toml"
    bad.write_text('[[claim]]\nid = "X"\nclaim = "x"\n[[claim.tests]]\nscenario = '
                   '"mode_switch"\nmetric = "nope"\nrelation = "less"\na = "anc"\nb = "pid"\n')
    with pytest.raises(ConfigError, match=r"claims\.toml: key 'claim\[0\]\.tests\[0\]\.metric'"):
        paper.run_paper(tmp_path / "out2", seeds=1, claims_file=bad)
    assert not (tmp_path / "out2" / "batch").exists()  # fails before anything runs


def test_claims_over_the_conditions_are_counted_from_the_condition_runs(report_dir):
    from scorpio.pipeline.analysis import conditions as K

    claims = json.loads((report_dir / "claims.json").read_text())
    cdf = pd.read_parquet(report_dir / "conditions" / "results.parquet")
    table = pd.read_parquet(report_dir / "conditions" / "conditions.parquet")
    cs = K.load_conditions()
    assert len(table) == CONDITIONS
    assert len(cdf) == CONDITIONS * len(K.claim_pairs(paper.mappable(C.load_claims())))
    # the sample is the seeded hypercube: drawn again, bit for bit the same
    pd.testing.assert_frame_equal(table, K.sample(cs, CONDITIONS))
    v = K.verdicts(cdf, C.load_claims())
    mapped = {c.id for c in paper.mappable(C.load_claims())}
    for c in claims:
        if c["id"] not in mapped:  # C5: no map (its start value comes from another run)
            assert "conditions" not in c
            continue
        k = c["conditions"]
        assert set(k) == {"n", "holds", "fraction", "ci_low", "ci_high", "half_width"}
        assert k["half_width"] == pytest.approx(0.5 * (k["ci_high"] - k["ci_low"]))
        assert k["n"] == CONDITIONS and k["holds"] == int(v[c["id"]].sum())
        assert k["ci_low"] <= k["fraction"] <= k["ci_high"]
        assert set(c["sensitivity"]) == set(cs.names())
    # one condition's runs alone give that condition's verdicts
    j = 1
    sub = cdf[cdf["label"].str.endswith(f"/c{j}")]
    assert {r["id"]: r["would_hold"] for r in C.evaluate_claims(sub)} == v.loc[j].to_dict()
    assert "half-width" in (report_dir / "conditions.md").read_text()


def test_index_tells_the_story_in_order(report_dir):
    page = (report_dir / "index.html").read_text()
    heads = re.findall(r"<h2>([^<]+)</h2>", page)
    assert heads[0] == "Claims" and heads[1] == "Tuning fronts"
    assert heads[2].startswith("Where each claim holds") and heads[3].startswith("Figures")
    assert heads.index("Method") > 3
    story = page.split("<h2>Claims</h2>", 1)[1].split("<h2>", 1)[0]
    for col in ("nominal verdict", "holds in conditions", "metric (unit)", "A − B"):
        assert col in story
    assert "(deg/s)" in story and "(rad" not in story  # angles in degrees
    # the mode switch's 40 A peaks are marked, and the metric that decides is shown
    assert "initial_rms_current (A), deciding: peak_current saturated on both" in story
    assert "claim_map_C1.png" in page and "conditions.md" in page
    fronts = page.split("<h2>Tuning fronts</h2>", 1)[1].split("<h2>", 1)[0]
    assert ('src="figures/fronts.png"' in fronts) == bool(STUDIES)


# -------------------------------------------- the claims table from a small claims result

def small_results() -> pd.DataFrame:
    """A results table of one seed for every scenario × variant the claims name: the
    mode switch's peak currents all at the drivers' 40 A limit (saturated), the start-up
    RMS current deciding; the PID's final displacement after the first weight near zero
    (0.3 mm against the ANC's 18 mm)."""
    scen = {s for c in C.load_claims() for t in c.tests for s in
            [t.scenario, t.a.scenario, *(() if t.b is None else (t.b.scenario,))]
            if s is not None}
    values = {
        ("mode_switch", "anc"): {"peak_current": 40.0, "time_at_limit": 0.035,
                                 "initial_rms_current": 13.5, "peak_pitch_rate": 0.5},
        ("mode_switch", "pid"): {"peak_current": 40.0, "time_at_limit": 0.030,
                                 "initial_rms_current": 13.7, "peak_pitch_rate": 0.9},
        ("mode_switch", "anc_no_adapt"): {"peak_current": 40.0, "time_at_limit": 0.040,
                                          "initial_rms_current": 15.1},
        ("mode_switch_loaded", "anc"): {"peak_current": 40.0, "time_at_limit": 0.045,
                                        "initial_rms_current": 16.0},
        ("cog_change", "anc"): {"payload1_final_displacement": 0.018},
        ("cog_change", "pid"): {"payload1_final_displacement": 0.0003},
        ("push_150N", "anc"): {"peak_pitch_error": 0.077},
        ("push_150N", "pid"): {"peak_pitch_error": 0.134},
    }
    rows = []
    for s in sorted(scen):
        for v in ("anc", "pid", "lqr", "anc_no_adapt", "anc_no_cog", "anc_no_eso",
                  "anc_linear"):
            for seed in (101, 102):  # two seeds: the paired tests (C7, C9) have an interval
                row = {"label": f"{s}/{v}/s{seed}", "scenario": s, "variant": v,
                       "seed": seed, "status": "complete", "m.fell": False}
                row.update({f"m.{k}": x for k, x in values.get((s, v), {}).items()})
                rows.append(row)
    return pd.DataFrame(rows)


def test_claims_table_has_one_row_per_test_with_the_deciding_metric():
    claims = C.evaluate_claims(small_results(), convergence={})
    story = {r["id"]: r for r in paper.story_rows(claims)}
    for c in claims:  # one row per test, in order
        assert [t["test"] for t in story[c["id"]]["tests"]] == \
            [C.describe(t, True) for t in c["tests"]]
    # C7 and C9: both sides at the 40 A limit; the start-up RMS current decides and is
    # what the row shows, not two equal 40 A values
    for cid, a, b in (("C7", "anc_no_adapt: 15.1", "anc: 13.5"),
                      ("C9", "anc: 16", "anc@mode_switch: 13.5")):
        (row,) = story[cid]["tests"]
        assert row["metric"].startswith("initial_rms_current (A), deciding: peak_current "
                                        "saturated on both sides (40 A;")
        assert row["a"].startswith(a) and row["b"].startswith(b), row
        assert "40" not in row["a"] + row["b"]
        assert row["verdict"] == "holds" and row["diff"] in ("+12 %", "+19 %")
    c1 = story["C1"]["tests"][1]
    assert "deciding: peak_current saturated" in c1["metric"]
    assert c1["a"].startswith("anc: 13.5") and c1["b"].startswith("pid: 13.7")
    # a reference near zero: the difference in the unit, not -5932 %
    c3 = next(t for t in story["C3"]["tests"] if t["metric"].startswith(
        "payload1_final_displacement"))
    assert c3["diff"] == "+0.0177 m" and "%" not in c3["diff"]
    pe = next(t for t in story["C2"]["tests"] if t["metric"].startswith("peak_pitch_error"))
    assert pe["diff"] == "-43 %" and pe["a"].startswith("anc: 4.41")  # degrees
    # the Markdown table: one row per test, id and verdict on every row
    md = paper.claims_md_rows(claims)
    assert md[0] == ["id", "claim", "metric", "test", "A", "B", "A − B", "result", "holds"]
    assert len(md) == 1 + sum(len(c["tests"]) for c in claims)
    c7 = [r for r in md if r[0] == "C7"]
    assert len(c7) == 1 and c7[0][4].startswith("anc_no_adapt: 15.1")


def test_difference_pct_only_where_a_percentage_means_something():
    def side(med, lo=None, hi=None):
        return {"median": med, "min": med if lo is None else lo,
                "max": med if hi is None else hi}

    assert paper.difference_pct(side(0.9), side(1.0)) == pytest.approx(-10.0)
    assert paper.difference_pct(side(0.018), side(0.0003)) is None   # near zero
    assert paper.difference_pct(side(-0.5), side(0.6)) is None       # signs differ
    assert paper.difference_pct(side(0.0), side(0.6)) == pytest.approx(-100.0)
    assert paper.difference_text(side(-0.5), side(0.6), "final_speed") == "-1.1 m/s"
    assert paper.difference_text(side(0.5), None, "final_speed") == "–"


def test_front_reading_compares_the_fronts_at_equal_rejection(tmp_path):
    """Two studies per side (sampler seeds 1 and 2, the second under seed2/): paired by
    seed, compared at equal rejection by the tuning package's compare_fronts."""
    def study(path: Path, name: str, seed: int, efforts: list[float]) -> None:
        path.mkdir(parents=True)
        (path / "study.json").write_text(json.dumps({"name": name, "seed": seed}))
        pd.DataFrame({"number": range(4), "effort": efforts,
                      "rejection": [0.20, 0.15, 0.12, 0.10],
                      "feasible": True}).to_parquet(path / "front.parquet")

    study(tmp_path / "fast", "fast", 1, [10.0, 11.0, 12.0, 13.0])
    study(tmp_path / "slow", "slow", 1, [11.0, 12.0, 13.0, 14.0])
    study(tmp_path / "seed2" / "fast", "fast", 2, [12.0, 13.0, 14.0, 15.0])
    study(tmp_path / "seed2" / "slow", "slow", 2, [11.0, 12.0, 13.0, 14.0])
    r = paper.front_reading("fast", "slow", tmp_path, convergence={})
    assert [(p["seed_a"], p["seed_b"]) for p in r["pairs"]] == [(1, 1), (2, 2)]
    assert r["pairs"][0]["diff"] == [-1.0] * paper.FRONT_LEVELS
    assert r["pairs"][1]["diff"] == [1.0] * paper.FRONT_LEVELS
    assert r["less"] == paper.FRONT_LEVELS and r["n"] == 2 * paper.FRONT_LEVELS
    assert "the fronts cross" in r["text"] and "seeds 1/1: -1.00 to -1.00 A" in r["text"]
    assert "undecided" not in r["text"] and r["converged"]
    # the seed-2 studies alone: the slow front needs less effort everywhere
    r = paper.front_reading("fast", "slow", tmp_path / "seed2", convergence={})
    assert r["less"] == 0 and "slow's front needs less effort at every level" in r["text"]
    # an unconverged study marks the reading undecided
    r = paper.front_reading("fast", "slow", tmp_path,
                            convergence={"fast": {"converged": False}})
    assert r["text"].endswith("undecided: the studies have not converged")
