"""``--json`` on every command that prints a summary (issue 16): the option is there, and
stdout is then one JSON document (SI units, no NaN) holding what the human summary
says — checked on real runs, real logs and real files through the CLI as a user runs it.

``paper``, ``identify``, ``tune`` and ``batch status`` are checked where their runs
already are (tests/test_paper.py, test_identify.py, test_tune.py, test_batch.py).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest
from proc_tools import scorpio_cli

from scorpio.data import SCORPIO_DBC
from scorpio.pipeline.cli.app import app
from scorpio.pipeline.cli.docs import commands

#: commands that print one value, not a summary: no --json
WITHOUT_JSON = {"", "version", "fmu"}


def _json(p) -> object:
    assert p.returncode == 0, p.stdout + p.stderr
    # one document, nothing else on stdout; NaN is not JSON (json.loads would accept it)
    return json.loads(p.stdout, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))


def test_every_command_that_prints_a_summary_has_json():
    missing = [name for name, cmd in commands(app).items()
               if name not in WITHOUT_JSON
               and not any("--json" in getattr(p, "opts", ()) for p in cmd.params)]
    assert missing == []


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("json")
    out = {}
    for ctl in ("anc", "pid"):
        out[ctl] = d / ctl
        summary = _json(scorpio_cli("simulate", "push_150N", "-c", ctl, "--set", "duration=3",
                                    "--out", str(out[ctl]), "--json"))
        assert summary["status"] == "complete" and summary["controller"] == ctl
        m = json.loads((out[ctl] / "metrics.json").read_text())
        # SI units: the peak pitch error in rad, the metrics those of metrics.json
        assert summary["peak_pitch_error_rad"] == pytest.approx(m["peak_pitch_error"])
        assert summary["metrics"]["iae_pitch"] == m["iae_pitch"]
        ts = pd.read_parquet(out[ctl] / "timeseries.parquet")
        assert summary["final_x_m"] == pytest.approx(float(ts["x"].iloc[-1]))
        assert Path(summary["run_dir"]) == out[ctl]
    return out


def test_scenarios_json_lists_every_shipped_scenario():
    rows = _json(scorpio_cli("scenarios", "--json"))
    names = {r["name"] for r in rows}
    assert {"push_150N", "cog_change", "stand"} <= names
    assert all(isinstance(r["duration_s"], float) and r["description"] for r in rows)


def test_info_decode_plot_json(runs, tmp_path):
    log = runs["anc"] / "can.blf"
    info = _json(scorpio_cli("info", str(log), "--json"))
    dec = _json(scorpio_cli("decode", str(log), "--dbc", str(SCORPIO_DBC),
                            "--out", str(tmp_path / "dec"), "--json"))
    assert dec["read"]["frames_read"] == info["frames"] > 0
    for label, f in dec["files"].items():
        assert len(pd.read_parquet(f["file"])) == f["rows"], label
    png = tmp_path / "p.png"
    plot = _json(scorpio_cli("plot", str(log), "ImuGyroY", "--dbc", str(SCORPIO_DBC),
                             "--out", str(png), "--json"))
    assert Path(plot["figure"]) == png and png.stat().st_size > 0
    assert plot["signals"]["ImuGyroY"]["samples"] > 100


def test_reanalyze_json_one_entry_per_log_with_errors(runs, tmp_path):
    entries = scorpio_cli("reanalyze", str(runs["anc"] / "log.mcap"), str(runs["pid"]),
                          str(tmp_path / "absent.mcap"), "--out", str(tmp_path / "re"),
                          "--json")
    assert entries.returncode == 2  # the missing log, as without --json
    entries = json.loads(entries.stdout)
    assert [e["status"] for e in entries] == ["complete", "complete", "error"]
    assert entries[2]["exit_code"] == 2 and "absent.mcap" in entries[2]["error"]
    for e in entries[:2]:
        written = json.loads((Path(e["out"]) / "metrics.json").read_text())
        assert e["metrics"]["theta_off_vs_theta"] == written["theta_off_vs_theta"]


def test_compare_json_is_the_metrics_table(runs, tmp_path):
    out = tmp_path / "cmp"
    summary = _json(scorpio_cli("compare", str(runs["anc"]), str(runs["pid"]),
                                "--out", str(out), "--json"))
    table = json.loads((out / "metrics_table.json").read_text())
    assert summary["runs"] == table["runs"] and summary["metrics"] == table["metrics"]
    assert Path(summary["files"]["index.html"]).is_file()


SPEC = """
description = "json test batch"
scenarios = ["stand"]
controllers = ["pid"]
seeds = [0]
logs = "none"

[grid]
"duration" = [1.0]
"""


def test_batch_and_check_json(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(SPEC)
    b = _json(scorpio_cli("batch", str(spec), "--out", str(tmp_path / "b"), "--workers", "1",
                          "--json"))
    assert (b["runs"], b["complete"], b["failed"], b["failures"]) == (1, 1, 0, [])
    assert len(pd.read_parquet(b["results"])) == 1
    base = tmp_path / "base.json"
    w = _json(scorpio_cli("check", "--batch", str(spec), "--baseline", str(base),
                          "--results", str(tmp_path / "b"), "--update-baseline", "--json"))
    assert Path(w["baseline_written"]) == base and w["runs"] == 1
    c = _json(scorpio_cli("check", "--batch", str(spec), "--baseline", str(base),
                          "--results", str(tmp_path / "b"), "--json"))
    assert c["checks"] > 10 and c["moved"] == [] and c["regressions"] == 0


def test_print_json_has_no_nan(capsys):
    from scorpio.pipeline.cli._common import print_json

    print_json({"a": math.nan, "b": [math.inf, 1.5], "c": Path("x")})
    assert json.loads(capsys.readouterr().out) == {"a": None, "b": [None, 1.5], "c": "x"}
