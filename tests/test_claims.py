"""The claims file and the verdicts computed from a results table (no simulation here).

The results tables are built by hand with the columns of ``run_batch``'s table, so each
verdict has a known answer; changing one metric value must flip it.
"""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest

from scorpio.errors import ConfigError
from scorpio.pipeline import metrics as M
from scorpio.pipeline.analysis import claims as C

SCENARIOS = ("mode_switch", "push_150N", "cog_change", "mode_switch_loaded", "push_loaded",
             "push_loaded_late")
VARIANTS = ("anc", "pid", "lqr", "anc_no_adapt", "anc_no_cog", "anc_no_eso", "anc_linear")


def table(values: dict[tuple[str, str], dict[str, object]], seeds=(0, 1, 2)) -> pd.DataFrame:
    """A results table: every scenario × variant × seed, ``fell`` False, other metrics
    None unless given in ``values[(scenario, variant)]`` (a value or a list per seed)."""
    rows = []
    for scen in SCENARIOS:
        for var in VARIANTS:
            for k, seed in enumerate(seeds):
                row = {"label": f"{scen}/{var}/s{seed}", "scenario": scen,
                       "controller": var.split("_")[0], "variant": var, "seed": seed,
                       "status": "complete", "fell": False, "m.fell": False}
                for name, v in values.get((scen, var), {}).items():
                    row[f"m.{name}"] = v[k] if isinstance(v, list) else v
                rows.append(row)
    return pd.DataFrame(rows)


def evaluate(results, *args, **kw) -> list[dict]:
    """``evaluate_claims`` with no tuned studies (every claim decided), unless given."""
    kw.setdefault("convergence", {})
    return C.evaluate_claims(results, *args, **kw)


def by_id(results: list[dict]) -> dict[str, dict]:
    return {c["id"]: c for c in results}


def write(tmp_path, text: str, name: str = "claims.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


ONE = """
[[claim]]
id = "X1"
claim = "ANC lower pitch rate"
[[claim.tests]]
scenario = "mode_switch"
metric = "peak_pitch_rate"
relation = "less"
a = "anc"
b = "pid"
"""


# --------------------------------------------------------------------------------------
# The shipped file
# --------------------------------------------------------------------------------------

def test_shipped_claims_cover_c1_to_c8_with_known_metrics():
    claims = C.load_claims()
    ids = [c.id for c in claims]
    assert {f"C{i}" for i in range(1, 9)} <= set(ids)
    assert len(ids) == len(set(ids))
    for c in claims:
        assert c.claim and c.tests
        for t in c.tests:
            assert M.metric_info(t.metric) is not None
            assert t.relation in C.RELATIONS
    c4 = next(c for c in claims if c.id == "C4")
    pid, anc = c4.tests
    assert pid.relation == "all" and pid.a.variant == "pid" and pid.expect == "fails"
    assert anc.a.variant == "anc" and anc.expect == "holds"
    # "does not hold the weight" = a fall, a drive-off or a drift
    assert [x.metric for x in pid.nested] == ["fell", "payload2_final_speed",
                                              "payload2_final_displacement"]
    c2 = next(c for c in claims if c.id == "C2")
    assert "rebound_travel" in {t.metric for t in c2.tests}
    c6 = next(c for c in claims if c.id == "C6")
    assert {t.scenario for t in c6.tests} == {"push_loaded_late"}
    assert any(t.b is not None and t.b.variant == "pid" for t in c6.tests)
    # C5 read as the paper ran it (the estimate carried over), C5r with the shipped reset
    c5 = next(c for c in claims if c.id == "C5")
    assert c5.tests[0].b == C.Side("anc", "mode_switch")
    assert c5.tests[0].a == C.Side("anc_carried", "mode_switch_loaded")
    c5r = next(c for c in claims if c.id == "C5r")
    assert c5r.tests[0].a == C.Side("anc", "mode_switch_loaded")
    assert [t.relation for t in c5r.tests] == [t.relation for t in c5.tests]


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("old, new, match", [
    ('relation = "less"', 'relation = "less"\ncolour = 3',
     r"claims\.toml: unknown key 'claim\[0\]\.tests\[0\]\.colour'"),
    ('metric = "peak_pitch_rate"', 'metric = "peak_pitch_rat"',
     r"claims\.toml: key 'claim\[0\]\.tests\[0\]\.metric': unknown metric 'peak_pitch_rat'"),
    ('metric = "peak_pitch_rate"', 'metric = "payload9x_rebound"',
     r"key 'claim\[0\]\.tests\[0\]\.metric': unknown metric"),
    ('relation = "less"', 'relation = "smaller"',
     r"key 'claim\[0\]\.tests\[0\]\.relation': expected one of"),
    ('b = "pid"\n', '', r"key 'claim\[0\]\.tests\[0\]\.b': missing"),
    ('relation = "less"', 'relation = "similar"', r"key 'claim\[0\]\.tests\[0\]\.band'"),
    ('scenario = "mode_switch"', 'scenario = "mode_swich"',
     r"key 'claim\[0\]\.tests\[0\]\.scenario'"),
    ('id = "X1"\n', '', r"key 'claim\[0\]\.id': missing"),
    ('[[claim]]', 'title = "x"\n[[claim]]', r"claims\.toml: unknown key 'title'"),
    ('metric = "peak_pitch_rate"\nrelation = "less"',
     'metric = "fell"\nrelation = "less"', r"'fell' is true/false"),
    ('b = "pid"', 'b = { variant = "pid", scenario = "nowhere" }',
     r"key 'claim\[0\]\.tests\[0\]\.b\.scenario'"),
])
def test_claims_file_errors_name_the_file_and_the_key(tmp_path, old, new, match):
    assert old in ONE
    with pytest.raises(ConfigError, match=match):
        C.load_claims(write(tmp_path, ONE.replace(old, new, 1)))


def test_claims_file_syntax_and_duplicates(tmp_path):
    with pytest.raises(ConfigError, match=r"claims\.toml: not valid TOML"):
        C.load_claims(write(tmp_path, "[[claim]\n"))
    with pytest.raises(ConfigError, match=r"key 'claim\[1\]\.id': duplicate id 'X1'"):
        C.load_claims(write(tmp_path, ONE + ONE))
    with pytest.raises(ConfigError, match=r"nofile\.toml: file not found"):
        C.load_claims(tmp_path / "nofile.toml")
    C.load_claims(write(tmp_path, ONE))  # the base text itself is valid


# --------------------------------------------------------------------------------------
# Verdicts
# --------------------------------------------------------------------------------------

def test_verdict_is_computed_and_flips_with_one_metric_value():
    vals = {("mode_switch", "anc"): {"peak_pitch_rate": [0.50, 0.52, 0.51]},
            ("mode_switch", "pid"): {"peak_pitch_rate": [0.80, 0.79, 0.81]}}
    df = table(vals)
    c1 = by_id(evaluate(df))["C1"]
    t = c1["tests"][0]
    assert t["metric"] == "peak_pitch_rate" and t["verdict"] == "holds"
    assert t["a"]["median"] == pytest.approx(0.51) and t["b"]["median"] == pytest.approx(0.80)
    assert t["a"]["min"] == 0.50 and t["a"]["max"] == 0.52 and t["seeds_agree"] == "3/3"
    assert c1["anc"]["peak_pitch_rate"]["median"] == pytest.approx(0.51)
    assert c1["pid"]["peak_pitch_rate"]["text"] == "0.8 [0.79–0.81]"
    # C1's other tests have no values: undefined, so the claim does not hold
    assert {x["verdict"] for x in c1["tests"][1:]} == {"undefined"} and not c1["holds"]

    # one cell changed: the PID's median now below the ANC's -> the verdict flips
    df2 = df.copy()
    df2.loc[(df2.scenario == "mode_switch") & (df2.variant == "pid") & (df2.seed == 1),
            "m.peak_pitch_rate"] = 0.30
    df2.loc[(df2.scenario == "mode_switch") & (df2.variant == "pid") & (df2.seed == 2),
            "m.peak_pitch_rate"] = 0.31
    t2 = by_id(evaluate(df2))["C1"]["tests"][0]
    assert t2["verdict"] == "fails" and not t2["holds"] and t2["seeds_agree"] == "1/3"


def test_whole_claims_hold_and_fail_from_the_numbers():
    vals = {
        ("mode_switch", "anc"): {"peak_pitch_rate": 0.5, "peak_current": 30.0,
                                 "max_displacement": 0.05, "pitch_crossings": 1},
        ("mode_switch", "pid"): {"peak_pitch_rate": 0.8, "peak_current": 40.0,
                                 "max_displacement": 0.10, "pitch_crossings": 4},
        ("mode_switch", "anc_no_adapt"): {"peak_current": 38.0},
        ("cog_change", "pid"): {"payload2_final_speed": [0.05, 0.05, 0.05],
                                "payload2_final_displacement": [0.3, 0.2, 0.4]},
    }
    df = table(vals)
    res = by_id(evaluate(df))
    assert res["C1"]["holds"] and res["C1"]["verdict"] == "reproduced"
    assert res["C7"]["holds"]
    # C4's first test: the PID holds the weight (no fall, slow, no drift) -> fails
    div = res["C4"]["tests"][0]
    assert div["relation"] == "all" and div["outcome"] is True and div["verdict"] == "fails"
    assert [x["verdict"] for x in div["nested"]] == ["holds", "holds", "holds"]

    # a fall on one seed: the PID no longer holds it, so C4's first test holds
    df.loc[(df.scenario == "cog_change") & (df.variant == "pid") & (df.seed == 2),
           "m.fell"] = True
    div = by_id(evaluate(df))["C4"]["tests"][0]
    assert div["verdict"] == "holds" and div["nested"][0]["detail"] == "1/3 seeds fell: fails"

    # a tie (both at the same current limit) is not "lower"
    df.loc[(df.scenario == "mode_switch") & (df.variant == "anc"), "m.peak_current"] = 40.0
    c1 = by_id(evaluate(df))["C1"]
    assert not c1["holds"] and "tie" in c1["tests"][1]["detail"]
    df.loc[(df.scenario == "mode_switch") & (df.variant == "anc_no_adapt"),
           "m.peak_current"] = 40.0 + 1e-9
    assert not by_id(evaluate(df))["C7"]["holds"]


def test_saturated_sides_are_marked_and_decided_by_the_robust_metric():
    # both peaks at the 40 A limit: without time_at_limit a tie (fails); with it both
    # sides are saturated and C1's current test is decided by initial_rms_current
    vals = {("mode_switch", "anc"): {"peak_current": 40.0, "time_at_limit": 0.025,
                                     "initial_rms_current": 18.0},
            ("mode_switch", "pid"): {"peak_current": 40.0, "time_at_limit": 0.040,
                                     "initial_rms_current": 20.0}}
    df = table(vals)
    t = by_id(evaluate(df))["C1"]["tests"][1]
    assert t["metric"] == "peak_current" and t["saturated"]
    assert t["a"]["saturated"] and t["b"]["saturated"] and "saturated (25 ms" in t["a"]["text"]
    assert t["verdict"] == "holds" and "decided by initial_rms_current" in t["detail"]
    df.loc[(df.variant == "anc"), "m.initial_rms_current"] = 21.0
    assert by_id(evaluate(df))["C1"]["tests"][1]["verdict"] == "fails"
    # one side below the limit: the peaks compare as usual
    df.loc[(df.variant == "anc"), "m.time_at_limit"] = 0.0
    df.loc[(df.variant == "anc"), "m.peak_current"] = 35.0
    t = by_id(evaluate(df))["C1"]["tests"][1]
    assert not t["saturated"] and not t["a"]["saturated"] and t["b"]["saturated"]
    assert t["verdict"] == "holds" and t["detail"] == "35 < 40: holds"


def test_similar_band_cross_scenario_and_factor():
    vals = {("mode_switch", "anc"): {"max_displacement": 0.10},
            ("mode_switch_loaded", "anc"): {"max_displacement": 0.12},
            ("mode_switch", "pid"): {"max_displacement": 0.10},
            ("mode_switch_loaded", "pid"): {"max_displacement": 0.35}}
    res = by_id(evaluate(table(vals)))["C5r"]  # C5 read with the reset: the variant anc
    assert [t["verdict"] for t in res["tests"]] == ["holds", "holds", "holds"]
    assert res["holds"]
    assert res["tests"][0]["b"]["scenario"] == "mode_switch"
    vals[("mode_switch_loaded", "anc")] = {"max_displacement": 0.13}  # 30 % > 25 % band
    vals[("mode_switch_loaded", "pid")] = {"max_displacement": 0.19}  # < 2 x 0.10
    res = by_id(evaluate(table(vals)))["C5r"]
    assert [t["verdict"] for t in res["tests"]] == ["fails", "fails", "holds"]


def test_per_seed_relations_and_failed_runs(tmp_path):
    df = table({("push_loaded_late", "anc"): {"settling_time": [2.0, None, 2.1],
                                         "final_speed": 0.01}})
    c6 = by_id(evaluate(df))["C6"]
    assert c6["tests"][0]["verdict"] == "holds"  # fell on no seed
    assert c6["tests"][1]["verdict"] == "fails"  # settled on 2 of 3 seeds
    assert c6["tests"][1]["detail"] == "defined on 2/3 seeds: fails"
    # a failed run is left out and counted
    df.loc[(df.scenario == "push_loaded_late") & (df.variant == "anc") & (df.seed == 1),
           "status"] = "failed"
    c6 = by_id(evaluate(df))["C6"]
    assert c6["tests"][1]["verdict"] == "holds"
    assert c6["tests"][1]["a"]["failed"] == 1 and c6["tests"][1]["a"]["runs"] == 2
    assert "(1 failed)" in c6["anc"]["settling_time"]["text"]
    # no runs at all: undefined, does not hold
    assert by_id(evaluate(df[df.scenario != "push_loaded_late"]))["C6"]["holds"] is False


def test_output_objects_are_json_and_substitution_tests_an_ablation():
    vals = {("cog_change", "anc"): {"payload2_final_speed": 0.01,
                                    "payload2_final_displacement": 0.1},
            ("cog_change", "anc_no_cog"): {"payload2_final_speed": 0.3,
                                           "payload2_final_displacement": 4.0}}
    df = table(vals)
    res = evaluate(df)
    for c in res:
        assert {"id", "claim", "metric", "anc", "pid", "holds", "would_hold", "decided",
                "verdict", "tests"} <= set(c)
        assert isinstance(c["holds"], bool)
    json.dumps(res, allow_nan=False)
    c4 = by_id(res)["C4"]
    assert c4["tests"][1]["verdict"] == "holds"  # the ANC holds the weight
    sub = by_id(evaluate(df, substitute={"anc": "anc_no_cog"}))["C4"]
    assert sub["tests"][1]["verdict"] == "fails"
    assert [x["verdict"] for x in sub["tests"][1]["nested"]] == ["holds", "fails", "fails"]
    assert sub["tests"][1]["a"]["variant"] == "anc_no_cog"


def test_custom_claims_file(tmp_path):
    p = write(tmp_path, ONE)
    df = table({("mode_switch", "anc"): {"peak_pitch_rate": 1.0},
                ("mode_switch", "pid"): {"peak_pitch_rate": 2.0}})
    (res,) = evaluate(df, p)
    assert res["id"] == "X1" and res["holds"] and res["metric"] == "peak_pitch_rate"


def test_tables_show_degrees_and_the_data_keeps_radians():
    """C3's zero-offset test: a threshold in rad (data/claims.toml) shown in degrees."""
    from scorpio.pipeline.analysis import paper

    vals = {("cog_change", "anc"): {"payload1_zero_offset_error": [0.004, 0.0045, 0.006]},
            ("push_150N", "anc"): {"peak_pitch_error": [0.077, 0.078, 0.079]},
            ("push_150N", "pid"): {"peak_pitch_error": [0.134, 0.134, 0.134]}}
    claims = evaluate(table(vals))
    c3 = by_id(claims)["C3"]
    t = next(x for x in c3["tests"] if x["metric"] == "payload1_zero_offset_error")
    # the data (claims.json) in the metric's SI unit
    assert t["test"] == "anc < 0.005 rad" and t["detail"] == "0.0045 < 0.005: holds"
    assert c3["anc"]["payload1_zero_offset_error"]["text"] == "0.0045 [0.004–0.006]"
    # the tables in degrees, through metrics.display_unit
    assert C.describe(t, display=True) == "anc < 0.286 deg"
    assert C.detail(t, display=True) == f"{math.degrees(0.0045):.3g} < 0.286: holds"
    c2 = by_id(claims)["C2"]
    p = next(x for x in c2["tests"] if x["metric"] == "peak_pitch_error")
    assert C.detail(p, display=True) == \
        f"{math.degrees(0.078):.3g} < {math.degrees(0.134):.3g}: holds"
    summary = {r["id"]: r for r in paper.claim_summary(claims)}
    assert "payload1_zero_offset_error (deg)" in summary["C3"]["metrics"]
    assert f"{math.degrees(0.0045):.3g} [{math.degrees(0.004):.3g}–" \
           f"{math.degrees(0.006):.3g}]" in summary["C3"]["anc"]
    rows = paper.verdict_rows(claims)
    assert any(r[3] == "anc < 0.286 deg" for r in rows)
    assert not any("rad" in cell for r in rows for cell in r)


# --------------------------------------------------------------------------------------
# Issue 23: one hold test for both sides, "significantly", undecided, out of sample
# --------------------------------------------------------------------------------------

def test_one_hold_test_is_applied_to_both_sides():
    """C4 and C8 use the same [define] for the ANC and for the side compared with it:
    the same nested tests and thresholds, only the side and the expected outcome differ."""
    by = {c.id: c for c in C.load_claims()}
    sides = [t for cid in ("C4", "C8") for t in by[cid].tests
             if t.use == "holds_second_weight"]
    assert {t.a.variant for t in sides} == {"pid", "anc", "anc_no_cog"}
    assert {t.expect for t in sides if t.a.variant != "anc"} == {"fails"}
    shapes = {tuple((x.metric, x.relation, x.value) for x in t.nested) for t in sides}
    assert shapes == {(("fell", "all_false", None), ("payload2_final_speed", "below", 0.1),
                       ("payload2_final_displacement", "below", 1.0))}

    def c4(pid: dict) -> dict:
        vals = {("cog_change", "anc"): {"payload2_final_speed": 0.01,
                                        "payload2_final_displacement": 0.1},
                ("cog_change", "pid"): pid}
        return by_id(evaluate(table(vals)))["C4"]

    # the PID: no fall, driving off at 0.13-0.25 m/s for 2.4-5.3 m: not held
    off = c4({"payload2_final_speed": [0.13, 0.18, 0.25],
              "payload2_final_displacement": [2.4, 3.5, 5.3]})
    assert off["holds"] and [t["verdict"] for t in off["tests"]] == ["holds", "holds"]
    assert "⇒ pid does not meet holds_second_weight: holds" in off["tests"][0]["detail"]
    # a creep under the speed bound that drifts 1.6 m: not held either (the drift)
    creep = c4({"payload2_final_speed": 0.08, "payload2_final_displacement": 1.6})
    assert creep["holds"]
    assert [x["verdict"] for x in creep["tests"][0]["nested"]] == ["holds", "holds", "fails"]
    # a PID that stops within 0.3 m holds it by the ANC's own test: C4 fails
    held = c4({"payload2_final_speed": 0.01, "payload2_final_displacement": 0.3})
    assert not held["holds"] and held["tests"][0]["verdict"] == "fails"
    # the PID's values missing: undefined, never "does not hold"
    assert c4({})["tests"][0]["verdict"] == "undefined"


def c7_table(delta: list[float], base: float = 13.5) -> pd.DataFrame:
    """C7 with both sides saturated: the start-up RMS current of anc and anc_no_adapt
    over 10 seeds, anc_no_adapt = anc + delta (A) seed by seed."""
    seeds = list(range(101, 111))
    anc = [base + 0.01 * k for k in range(10)]
    vals = {("mode_switch", "anc"): {"peak_current": 40.0, "time_at_limit": 0.03,
                                     "initial_rms_current": anc},
            ("mode_switch", "anc_no_adapt"): {
                "peak_current": 40.0, "time_at_limit": 0.03,
                "initial_rms_current": [a + d for a, d in zip(anc, delta, strict=True)]}}
    return table(vals, seeds=seeds)


def test_significantly_is_a_paired_interval_and_a_practical_size():
    from scipy import stats

    def c7(delta):
        return by_id(evaluate(c7_table(delta)))["C7"]["tests"][0]["decided_by"]

    # +5 % on every seed, a little spread: the interval excludes 0, 5 % > 3 %: holds
    up = [0.675 + 0.02 * (k % 3 - 1) for k in range(10)]
    t = c7(up)
    p = t["paired_difference"]
    ci = stats.ttest_1samp(up, 0.0).confidence_interval(0.95)
    assert p["n"] == 10 and p["ci_low"] == pytest.approx(ci.low)
    assert p["ci_high"] == pytest.approx(ci.high) and p["excludes_zero"]
    assert t["verdict"] == "holds" and "excludes 0" in t["detail"]
    assert t["detail"].endswith("> 3 % practical size: holds")
    # +2.4 % (the C7): excludes 0 but under the practical size: fails
    t = c7([0.324] * 10)
    assert t["paired_difference"]["excludes_zero"] and t["verdict"] == "fails"
    assert "≤ 3 % practical size: fails" in t["detail"]
    # a 5 % median difference but a paired difference of either sign: fails
    t = c7([2.0, -1.5, 2.0, -1.5, 2.0, -1.5, 2.0, -1.5, 2.0, 0.0])
    assert not t["paired_difference"]["excludes_zero"] and t["verdict"] == "fails"
    assert "does not exclude 0" in t["detail"]
    # one seed only: no interval, undefined
    one = c7_table([0.675] * 10)
    one = one[one.seed == 101]
    t = by_id(evaluate(one))["C7"]["tests"][0]
    assert t["verdict"] == "undefined" and "fewer than 2 seeds" in t["detail"]


def test_a_claim_on_an_unconverged_study_is_undecided(tmp_path):
    vals = {("mode_switch", "anc"): {"peak_pitch_rate": 0.5},
            ("mode_switch", "pid"): {"peak_pitch_rate": 0.8}}
    df = table(vals)
    p = write(tmp_path, ONE)

    def study(name: str, convergence: dict | None) -> str:
        d = tmp_path / name
        d.mkdir()
        info = {"name": name, "n_trials": 200}
        if convergence is not None:
            info["convergence"] = convergence
        (d / "study.json").write_text(json.dumps(info))
        return str(d)

    old = study("old", None)  # a study from before the convergence criteria
    done = study("done", {"converged": True, "evaluations": 900, "criteria": {}})
    # the ANC's study has no convergence report: undecided, the would-be verdict kept
    (r,) = C.evaluate_claims(df, p, convergence={"anc": old, "pid": done})
    assert r["verdict"] == "undecided" and not r["decided"] and not r["holds"]
    assert r["would_hold"] and r["would"] == "reproduced"
    assert r["studies"]["anc"]["converged"] is False and r["studies"]["pid"]["converged"]
    assert "study anc has not converged (no convergence report" in r["undecided_reason"]
    assert C.verdict_text(r).startswith("undecided (would be reproduced: study anc")
    # both converged: decided; a controller with no study is not tuned and needs none
    (r,) = C.evaluate_claims(df, p, convergence={"anc": done})
    assert r["decided"] and r["holds"] and r["verdict"] == "reproduced"
    assert set(r["studies"]) == {"anc"}
    # a report given as a mapping, criteria unmet: the reason names them
    rep = {"converged": False, "criteria": {"hypervolume": {"met": True},
                                            "neighbours": {"met": False}}}
    (r,) = C.evaluate_claims(df, p, convergence={"pid": rep})
    assert r["verdict"] == "undecided" and "criteria not met: neighbours" in r["undecided_reason"]
    # an ablation variant runs the ANC's gains: it rests on the anc study
    assert C.study_of(df, "anc_no_cog") == "anc"
    # the committed studies (default) have no convergence report today
    assert all(c["verdict"] == "undecided" for c in C.evaluate_claims(df))


def test_detail_states_the_relation_the_numbers_satisfy():
    vals = {("cog_change", "anc"): {"payload1_zero_offset_error": 0.00886},
            ("mode_switch", "anc"): {"max_displacement": 0.125},
            ("mode_switch", "pid"): {"max_displacement": 0.104},
            ("mode_switch_loaded", "anc"): {"max_displacement": 0.604}}
    res = by_id(evaluate(table(vals)))
    zo = next(t for t in res["C3"]["tests"] if t["metric"] == "payload1_zero_offset_error")
    assert zo["detail"] == "0.00886 ≥ 0.005: fails"
    disp = next(t for t in res["C1"]["tests"] if t["metric"] == "max_displacement")
    assert disp["detail"] == "0.125 ≥ 0.104: fails"
    c5 = res["C5r"]["tests"][0]
    assert c5["detail"].startswith("0.604 ≉ 0.125 (differ by 383 %") and \
        c5["detail"].endswith(": fails")


@pytest.mark.parametrize("old, new, match", [
    ('relation = "less"', 'relation = "less"\npaired = true', r"\.practical': missing"),
    ('relation = "less"', 'relation = "less"\npractical = 0.03',
     r"\.practical': only with 'paired = true'"),
    ('relation = "less"', 'relation = "less"\npaired = true\npractical = 0.03\nfactor = 2.0',
     r"\.factor': not with 'paired'"),
    ('[[claim.tests]]\nscenario = "mode_switch"', '[[claim.tests]]\nuse = "nothing"\na = "pid"'
     '\n[[claim.tests]]\nscenario = "mode_switch"', r"\.use': no \[define\.nothing\]"),
])
def test_new_keys_are_validated(tmp_path, old, new, match):
    assert old in ONE
    with pytest.raises(ConfigError, match=match):
        C.load_claims(write(tmp_path, ONE.replace(old, new, 1)))


def test_claims_are_judged_out_of_sample(tmp_path):
    from scorpio.pipeline.analysis import conditions as K
    from scorpio.pipeline.analysis import paper

    # the shipped seeds and conditions against the committed studies: disjoint
    spec = paper.paper_spec()
    cs = K.load_conditions()
    paper.check_out_of_sample(spec.data["seeds"], cs)
    assert 0 not in spec.data["seeds"] and cs.run_seed != 0
    # studies recording one seed, a list, and a conditions seed
    for name, info in (("a", {"scenario_seed": 0}), ("b", {"scenario_seeds": [5, 7]}),
                       ("seed2/a", {"scenario_seed": 0, "conditions_seed": 15})):
        (tmp_path / name).mkdir(parents=True)
        (tmp_path / name / "study.json").write_text(json.dumps({"name": name, **info}))
    used = paper.tuning_seeds(tmp_path)
    assert sorted(used["scenario"]) == [0, 5, 7] and list(used["conditions"]) == [15]
    paper.check_out_of_sample([1, 2, 3], tuning_dir=tmp_path)
    with pytest.raises(ConfigError, match=r"key 'seeds': seed 7 is a tuning scenario seed "
                                          r"\(.*b/study\.json\)"):
        paper.check_out_of_sample([1, 7], tuning_dir=tmp_path)
    # the conditions' noise seed and Latin-hypercube seed are checked too
    clash = type(cs)(cs.source, cs.count, cs.seed, 5, cs.conditions)
    with pytest.raises(ConfigError, match=r"conditions\.toml: key 'run_seed': seed 5"):
        paper.check_out_of_sample([1], clash, tuning_dir=tmp_path)
    with pytest.raises(ConfigError, match=r"key 'seed': seed 15 is a tuning conditions seed"):
        paper.check_out_of_sample([1], cs, tuning_dir=tmp_path / "seed2")
    # scorpio paper refuses before anything is written
    bad = tmp_path / "bad"
    (bad / "x").mkdir(parents=True)
    (bad / "x" / "study.json").write_text(json.dumps({"scenario_seed": 101}))
    with pytest.raises(ConfigError, match="seed 101"):
        paper.check_out_of_sample(spec.data["seeds"], tuning_dir=bad)
    with pytest.raises(ConfigError, match=r"paper\.toml: key 'seeds': seed 101"):
        paper.run_paper(tmp_path / "out", seeds=1, conditions=0, tuning_dir=bad)
    assert not (tmp_path / "out").exists()
