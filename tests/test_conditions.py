"""The conditions of the claim maps (``data/conditions.toml``): the file, the seeded sample,
how a condition sets a scenario, the batch, the fraction's interval and the sensitivity."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from scorpio.errors import ConfigError
from scorpio.pipeline.analysis import claims as C
from scorpio.pipeline.analysis import conditions as K
from scorpio.pipeline.analysis import paper


def test_shipped_conditions_cover_what_the_paper_leaves_open():
    cs = K.load_conditions()
    names = set(cs.names())
    assert {"theta0", "push_peak", "push_duration", "push_height", "push_time",
            "payload_mass", "payload_x", "current_limit", "can_delay", "mass_error",
            "cog_height_error", "inertia_error", "torque_constant_error",
            "friction_error"} <= names
    by = {c.name: c for c in cs.conditions}
    assert (by["theta0"].low, by["theta0"].high) == (0.02, 0.15)
    assert (by["current_limit"].low, by["current_limit"].high) == (20.0, 60.0)
    assert by["can_delay"].mode == "integer" and by["mass_error"].mode == "scale"


def test_the_sample_is_a_seeded_latin_hypercube():
    cs = K.load_conditions()
    a, b = K.sample(cs, 16), K.sample(cs, 16)
    pd.testing.assert_frame_equal(a, b)  # same seed: bit-identical
    for c in cs.conditions:
        u = a[f"u.{c.name}"].to_numpy()
        # a Latin hypercube: exactly one point in each of the 16 strata of every axis
        assert sorted(np.floor(u * 16).astype(int)) == list(range(16))
        v = a[c.name]
        assert v.min() >= c.low and v.max() <= c.high
    assert set(a["can_delay"]) <= {0.0, 1.0, 2.0}
    other = K.load_conditions()
    other = type(other)(other.source, other.count, other.seed + 1, other.run_seed,
                        other.conditions)
    assert not K.sample(other, 16).equals(a)
    with pytest.raises(ConfigError, match="--conditions"):
        K.sample(cs, 0)


def test_a_condition_sets_its_keys_by_mode():
    cs = K.load_conditions()
    row = {c.name: c.nominal for c in cs.conditions}
    row.update(theta0=0.05, push_time=1.5, payload_mass=7.0, current_limit=25.0,
               can_delay=2.0, mass_error=1.1)
    ms = K.overrides_for(cs, row, "mode_switch", 0)
    assert ms["initial.theta"] == 0.05 and "push.0.peak" not in ms
    assert ms["plant.I_max"] == 25.0 and ms["ctl.robot.i_max"] == 25.0
    assert ms["delay_steps"] == 2 and isinstance(ms["delay_steps"], int)
    assert ms["plant.M"] == pytest.approx(175.0 * 1.1)  # scale of Table 1's mass
    push = K.overrides_for(cs, row, "push_150N", 0)
    assert push["push.0.t"] == pytest.approx(2.0 + 1.5)  # offset from the scenario's 2 s
    assert "initial.theta" not in push and "payload.0.mass" not in push
    cog = K.overrides_for(cs, row, "cog_change", 0)
    assert cog["payload.0.mass"] == cog["payload.1.mass"] == 7.0  # every weight


def test_the_conditions_batch_is_every_claim_pair_times_every_condition():
    # the mapped claims: not C5, read on the estimate another run carried over
    claims = paper.mappable(C.load_claims())
    assert "C5" not in {c.id for c in claims} and "C5r" in {c.id for c in claims}
    cs = K.load_conditions()
    spec, table = K.conditions_spec(claims, paper.paper_spec(), cs, 5)
    pairs = K.claim_pairs(claims)
    assert ("mode_switch", "anc_no_adapt") in pairs and ("cog_change", "anc_no_cog") in pairs
    assert len(spec.runs) == 5 * len(pairs) and len(table) == 5
    labels = [r.label for r in spec.runs]
    assert len(set(labels)) == len(labels)
    r = next(r for r in spec.runs
             if r.label == f"mode_switch/anc_no_adapt/s{cs.run_seed}/c3")
    assert r.seed == cs.run_seed == 100  # out of sample: not the tuning's seed 0
    assert r.controller == "anc" and r.overrides["ctl.adaptive.enabled"] is False
    assert r.overrides["initial.theta"] == table.loc[3, "theta0"]
    assert K.condition_of(r.label) == 3
    spec2, _ = K.conditions_spec(claims, paper.paper_spec(), cs, 5)
    assert spec2.spec_hash() == spec.spec_hash()


def test_wilson_interval_and_sensitivity():
    lo, hi = K.wilson_interval(0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.35  # Wilson: 0/10 -> [0, 0.278]
    lo, hi = K.wilson_interval(5, 10)
    assert lo < 0.5 < hi and lo == pytest.approx(1 - hi)
    cs = K.load_conditions()
    table = K.sample(cs, 64)
    # a verdict decided by one condition alone: that condition gets the largest index
    holds = table["current_limit"] > 35.0
    s = K.sensitivity(table, holds, cs.names())
    assert max(s, key=s.get) == "current_limit" and s["current_limit"] > 0.5
    assert K.sensitivity(table, pd.Series(True, index=table.index), cs.names()) == \
        dict.fromkeys(cs.names(), 0.0)


@pytest.mark.parametrize("text, match", [
    ("count = 4\nseed = 1\n[[condition]]\nname = 'a'\nrange = [1.0, 0.0]\nnominal = 0.5\n"
     "keys = ['initial.theta']\n", r"key 'condition\[0\]\.range'"),
    ("count = 4\nseed = 1\n[[condition]]\nname = 'a'\nrange = [0.0, 1.0]\nnominal = 0.5\n"
     "keys = ['initial.theta']\nmode = 'log'\n", r"key 'condition\[0\]\.mode'"),
    ("count = 4\nseed = 1\n[[condition]]\nname = 'a'\nrange = [0.0, 1.0]\nnominal = 0.5\n"
     "keys = ['initial.theta']\nscenarios = ['nope']\n", r"key 'condition\[0\]\.scenarios'"),
    ("count = 4\nseed = 1\ncolour = 2\n[[condition]]\nname = 'a'\nrange = [0.0, 1.0]\n"
     "nominal = 0.5\nkeys = ['initial.theta']\n", r"colour"),
])
def test_bad_conditions_files_name_the_key(tmp_path, text, match):
    p = tmp_path / "conditions.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        K.load_conditions(p)


def test_a_bad_override_key_fails_before_anything_runs(tmp_path):
    p = tmp_path / "conditions.toml"
    p.write_text("count = 2\nseed = 1\n[[condition]]\nname = 'a'\nrange = [0.0, 1.0]\n"
                 "nominal = 0.5\nkeys = ['plant.nope']\n")
    with pytest.raises(ConfigError, match=r"conditions\.toml: scenario mode_switch: .*nope"):
        K.conditions_spec(C.load_claims(), paper.paper_spec(), K.load_conditions(p))


def test_cli_rejects_a_negative_number_of_conditions(tmp_path, capsys):
    from scorpio.pipeline.cli.app import main

    with pytest.raises(SystemExit) as exc:
        main(["paper", "--conditions", "-1", "--out", str(tmp_path / "r")])
    assert exc.value.code == 2
    assert "error: --conditions: expected a number >= 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # nothing written


def test_default_maps_are_tight_enough_to_read():
    """Issue 23: the committed report's maps need >= 200 conditions, a 95 % Wilson
    half-width <= 7 points whatever the fraction."""
    cs = K.load_conditions()
    assert cs.count >= 200
    assert max(K.wilson_half_width(k, cs.count) for k in range(cs.count + 1)) <= 0.07
    assert K.wilson_half_width(20, 40) > 0.07  # the former 40 were not
