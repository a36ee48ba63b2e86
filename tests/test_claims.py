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
    c5 = next(c for c in claims if c.id == "C5")
    assert c5.tests[0].b == C.Side("anc", "mode_switch")
    assert c5.tests[0].a == C.Side("anc", "mode_switch_loaded")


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
    res = by_id(evaluate(table(vals)))["C5"]
    assert [t["verdict"] for t in res["tests"]] == ["holds", "holds", "holds"]
    assert res["holds"]
    assert res["tests"][0]["b"]["scenario"] == "mode_switch"
    vals[("mode_switch_loaded", "anc")] = {"max_displacement": 0.13}  # 30 % > 25 % band
    vals[("mode_switch_loaded", "pid")] = {"max_displacement": 0.19}  # < 2 x 0.10
    res = by_id(evaluate(table(vals)))["C5"]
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
