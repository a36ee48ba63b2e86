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


def test_worsened_controller_fails_naming_metric_and_scenario(setup, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")  # an 80-column terminal or CI log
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


def test_baseline_records_the_code_that_wrote_it_and_check_says_what_differs(setup):
    import numpy
    import scipy

    d, spec, base = setup
    data = json.loads(base.read_text())
    stack = data["stack"]
    assert stack["numpy"] == numpy.__version__ and stack["scipy"] == scipy.__version__
    assert {"scorpio", "code_version", "fmu_sha256", "fmpy", "pandas", "compiler"} <= set(stack)
    info = json.loads((d / "res" / "batch.json").read_text())
    assert stack["code_version"] == data["code_version"] == info["code_version"]
    older = d / "older.json"
    data["stack"] = {**stack, "numpy": "1.26.0"}
    older.write_text(json.dumps(data))
    p = scorpio("check", "--batch", str(spec), "--baseline", str(older),
                "--results", str(d / "res"))
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"numpy 1.26.0 -> {numpy.__version__}" in p.stdout
    p = scorpio("check", "--batch", str(spec), "--baseline", str(base),
                "--results", str(d / "res"))
    assert "baseline written by other code" not in p.stdout


def test_a_baseline_that_does_not_cover_the_code_fails_strict(setup):
    d, spec, base = setup
    data = json.loads(base.read_text())
    label = "push_150N/anc/s0/duration=4.0"
    assert "rebound_travel" in data["runs"][label]["metrics"]  # the claims' metrics
    assert "payload2_speed_trend" not in data["runs"][label]["metrics"]  # no payload here
    del data["runs"][label]["metrics"]["rebound_travel"]
    data["runs"][label]["metrics"]["no_such_metric"] = {"value": 1.0, "direction": "lower"}
    old = d / "old.json"
    old.write_text(json.dumps(data))
    args = ["check", "--batch", str(spec), "--baseline", str(old), "--results", str(d / "res")]
    p = scorpio(*args, "--markdown", str(d / "old.md"), "--junit", str(d / "old.xml"))
    assert p.returncode == 0, p.stdout + p.stderr  # not strict: said, not failed
    assert "1 metric(s) in the code, not in the baseline: rebound_travel" in p.stdout
    assert "1 metric(s) in the baseline, no longer computed: no_such_metric" in p.stdout
    assert "--update-baseline" in p.stdout and "--update-baseline" in (d / "old.md").read_text()
    suite = ET.parse(d / "old.xml").getroot().find("testsuite")
    assert int(suite.get("skipped")) == 2 and int(suite.get("failures")) == 0
    p = scorpio(*args, "--strict")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "--strict fails until then" in p.stdout
    p = scorpio("check", "--batch", str(spec), "--baseline", str(base), "--results",
                str(d / "res"), "--strict")
    assert p.returncode == 0, p.stdout + p.stderr


def _comp(metric, base, now, verdict, label="push_150N/anc/s0/duration=4.0"):
    return chk.Comparison(label, metric, base, now, "lower", 0.0005, verdict)


def test_terminal_table_fits_80_columns_with_every_number_whole():
    comps = [_comp("zero_offset_convergence_time", 123456.789, 9876543.21, "regression"),
             _comp("peak_pitch_error", 0.0123456, 1.23456e-7, "improvement"),
             _comp("ise_pitch", 1.5e-9, 2.5e-3, "regression",
                   label="cog_change/anc_no_adapt/s0"),
             _comp("energy", 34.8, 34.8, "ok")]  # not moved: not shown
    lines = chk.terminal_lines(comps)
    assert all(len(ln) <= 80 for ln in lines), [ln for ln in lines if len(ln) > 80]
    text = "\n".join(lines)
    assert "energy" not in text
    for c in comps[:3]:
        for value in c.shown()[:4]:  # baseline, now, change, tolerance as shown
            assert value in text, value
    assert "  peak_pitch_error [deg]" in lines and "  ise_pitch [deg²·s]" in lines
    assert lines.index("cog_change/anc_no_adapt/s0") < lines.index("  ise_pitch [deg²·s]")


def test_failure_messages_carry_units_and_update_is_suggested_only_without_regression(
        tmp_path):
    reg = _comp("peak_pitch_error", 0.05, 0.06, "regression")
    imp = _comp("peak_current", 6.0, 5.0, "improvement")
    assert "deg" in reg.text() and "2.8648 deg" in reg.text() and " A" in imp.text()
    chk.write_junit(tmp_path / "j.xml", [reg, imp], "t")
    failure = ET.parse(tmp_path / "j.xml").getroot().find("testsuite/testcase/failure")
    assert "baseline 2.8648 deg, now 3.4377 deg" in failure.get("message")
    assert "tolerance 0.0286 deg" in failure.text
    with_reg = chk.markdown_summary([reg, imp], "t")
    assert "REGRESSION" in with_reg and "--update-baseline" not in with_reg
    assert "3.4377 deg" in with_reg
    assert "--update-baseline" in chk.markdown_summary([imp], "t")
    assert "--update-baseline" not in chk.markdown_summary([_comp("energy", 1.0, 1.0, "ok")],
                                                           "t")
