"""`scorpio check` end to end through the CLI, on real runs of a small batch."""

import json
import math
import xml.etree.ElementTree as ET

import pandas as pd
import pytest
from proc_tools import scorpio_cli

from scorpio.pipeline.analysis import regression as chk

SPEC = """
description = "check test batch"
scenarios = ["push_150N"]
controllers = ["anc", "pid"]
seeds = [0]
logs = "none"

[grid]
"duration" = [4.0]
"""


scorpio = scorpio_cli


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("check")
    spec = d / "small.toml"
    spec.write_text(SPEC)
    base = d / "small.json"
    p = scorpio("check", "--batch", str(spec), "--baseline", str(base), "--update-baseline",
                "--results", str(d / "res"))
    assert p.returncode == 0, p.stderr
    return d, spec, base


def test_baseline_format(setup):
    _, _, base = setup
    data = json.loads(base.read_text())
    assert data["format"] == "scorpio-baseline" and data["version"] == 1
    assert set(data["runs"]) == {"push_150N/anc/s0/duration=4.0", "push_150N/pid/s0/duration=4.0"}
    m = data["runs"]["push_150N/anc/s0/duration=4.0"]["metrics"]
    assert m["fell"] == {"value": False, "direction": "equal"}
    assert m["peak_pitch_error"]["direction"] == "lower" and m["peak_pitch_error"]["rel_tol"] > 0


def test_unchanged_tree_passes_and_is_deterministic(setup):
    d, spec, base = setup
    p = scorpio("check", "--batch", str(spec), "--baseline", str(base),
                "--results", str(d / "fresh"), "--junit", str(d / "ok.xml"))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "0 regressions" in p.stdout and "0 moved" in p.stdout
    assert "0 missing from the baseline, 0 stale" in p.stdout
    a = pd.read_parquet(d / "res" / "results.parquet").filter(like="m.")
    b = pd.read_parquet(d / "fresh" / "results.parquet").filter(like="m.")
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_worsened_controller_fails_naming_metric_and_scenario(setup):
    d, spec, base = setup
    junit = d / "bad.xml"
    md = d / "bad.md"
    p = scorpio("check", "--batch", str(spec), "--baseline", str(base),
                "--results", str(d / "worse"), "--set", "anc:ctl.attitude.k1=60.0",
                "--junit", str(junit), "--markdown", str(md))
    assert p.returncode == 1, p.stdout + p.stderr
    from scorpio.pipeline.metrics import METRICS

    out = p.stdout.splitlines()
    # "REGRESSION LABEL METRIC:" and, on the next line, "B UNIT -> N UNIT (...)"
    reg = [ln.split() + out[i + 1].split() for i, ln in enumerate(out)
           if ln.startswith("REGRESSION")]
    assert reg and all(r[1] == "push_150N/anc/s0/duration=4.0" for r in reg)  # scenario named
    assert all(r[2].rstrip(":") in METRICS for r in reg)  # metric named
    assert "run_max_displacement" in {r[2].rstrip(":") for r in reg}
    root = ET.parse(junit).getroot()
    suite = root.find("testsuite")
    failures = suite.findall("testcase/failure")
    assert int(suite.get("failures")) == len(failures) > 0
    assert int(suite.get("tests")) == len(suite.findall("testcase"))
    assert "REGRESSION" in md.read_text() and "peak_pitch_error" in md.read_text()
    # the tables a person reads show angles in degrees; the baseline holds radians
    base_runs = json.loads(base.read_text())["runs"]
    ppe = base_runs["push_150N/anc/s0/duration=4.0"]["metrics"]["peak_pitch_error"]["value"]
    row = next(ln for ln in md.read_text().splitlines()
               if "push_150N/anc" in ln and "| peak_pitch_error |" in ln)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == "deg" and float(cells[3]) == pytest.approx(math.degrees(ppe), rel=1e-4)
    from scorpio.pipeline.metrics import display_unit

    for r in reg:  # each regression line in the metric's shown unit
        assert (r[4] == "deg") == (display_unit(r[2].rstrip(":"))[0] == "deg"), r
    assert all(len(ln) <= 80 for ln in out), [ln for ln in out if len(ln) > 80]


def test_baseline_of_another_batch_exits_2(setup):
    d, spec, base = setup
    other = d / "other.toml"
    other.write_text(SPEC.replace('"pid"]', '"lqr"]'))
    p = scorpio("check", "--batch", str(other), "--baseline", str(base))
    assert p.returncode == 2
    assert "not of 'other'" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    p = scorpio("check", "--batch", str(spec), "--baseline", str(d / "absent.json"))
    assert p.returncode == 2 and "absent.json: baseline file not found" in p.stderr
    (d / "garbage.json").write_text("{not json")
    p = scorpio("check", "--batch", str(spec), "--baseline", str(d / "garbage.json"))
    assert p.returncode == 2 and "garbage.json: not a valid JSON baseline" in p.stderr


def test_missing_runs_exit_2(setup):
    d, spec, base = setup
    data = json.loads(base.read_text())
    df = pd.read_parquet(d / "res" / "results.parquet")
    with pytest.raises(chk.CheckError, match="missing from the results"):
        chk.check_against_baseline(df[df.variant == "pid"], data)


def test_judgement_rules():
    spec = {"value": 1.0, "direction": "lower", "abs_tol": 0.01, "rel_tol": 0.05}
    assert chk._judge("r", "m", spec, 1.04).verdict == "ok"
    assert chk._judge("r", "m", spec, 1.06).verdict == "regression"
    assert chk._judge("r", "m", spec, 0.90).verdict == "improvement"
    spec["direction"] = "higher"
    assert chk._judge("r", "m", spec, 0.90).verdict == "regression"
    assert chk._judge("r", "fell", {"value": False, "direction": "equal"}, True).verdict \
        == "regression"
    assert chk._judge("r", "m", {"value": 2.0, "direction": "lower"}, None).verdict \
        == "regression"
