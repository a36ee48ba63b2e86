"""``scorpio compare`` on real co-simulation runs (issue 16): each metric once, a difference
column, degrees in every table a person reads, the figures the scenarios call for, and one
colour and line style per controller shared with ``scorpio paper``.

The runs are short real runs of the shipped scenarios on the built FMU (3 s each: the push
at 2 s; the two weights moved to 1 s and 2 s), a fraction of a second each.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import pytest
from matplotlib.colors import to_rgb

from scorpio.pipeline import metrics as M
from scorpio.pipeline.analysis import compare as compare_mod
from scorpio.pipeline.analysis import figures as F
from scorpio.pipeline.sim import rundir
from scorpio.pipeline.sim import scenario as scenario_mod

PNG = b"\x89PNG\r\n\x1a\n"
SHORT = {"duration": 3.0}
COG = {"duration": 3.0, "payload.0.t": 1.0, "payload.1.t": 2.0}


def simulate(out: Path, scenario: str, controller: str, overrides: dict) -> Path:
    from scorpio.pipeline.sim import runner

    runner.simulate(scenario, controller, seed=0, overrides=overrides, out=out, logs="none")
    return out


@pytest.fixture(scope="module")
def push_runs(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("push")
    return [simulate(root / c, "push_150N", c, SHORT) for c in ("anc", "pid")]


@pytest.fixture(scope="module")
def push_compare(push_runs, tmp_path_factory) -> compare_mod.CompareResult:
    return compare_mod.compare_runs(push_runs, tmp_path_factory.mktemp("cmp") / "out")


def md_rows(section: str) -> dict[str, list[str]]:
    """``{metric: cells}`` of the Markdown table rows of a section."""
    rows = {}
    for line in section.splitlines():
        if line.startswith("| ") and not line.startswith(("| metric |", "| --- |")):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            assert cells[0] not in rows, f"{cells[0]} shown twice"
            rows[cells[0]] = cells
    return rows


def test_push_compare_shows_each_metric_once_in_degrees_with_the_difference(
        push_runs, push_compare):
    md = push_compare.markdown.read_text()
    main = md.split("## Metrics", 1)[1].split("## Per-event metrics", 1)[0]
    rows = md_rows(main)
    # each metric once: the primary-event and whole-run names, no push1_* row
    assert set(rows) == {k for k in M.METRICS if k in push_compare.runs[0].metrics}
    assert not [k for k in rows if k.startswith("push1_")]
    # the per-event rows are in their own, collapsed section
    per_event = md.split("## Per-event metrics", 1)[1].split("## Figures", 1)[0]
    assert "<details>" in per_event and "| push1_peak_pitch_error |" in per_event
    # degrees: the value shown is degrees(metrics.json's radians); the data file unchanged
    a, b = (json.loads((d / "metrics.json").read_text()) for d in push_runs)
    row = rows["peak_pitch_error"]
    assert row[1] == "deg"
    shown = [c.strip("*") for c in row[3:5]]
    assert shown == [compare_mod.fmt(math.degrees(a["peak_pitch_error"])),
                     compare_mod.fmt(math.degrees(b["peak_pitch_error"]))]
    assert [rows[k][1] for k in ("peak_pitch_rate", "iae_pitch", "ise_pitch", "itae_pitch",
                                 "yaw_drift", "peak_current")] == \
        ["deg/s", "deg·s", "deg²·s", "deg·s²", "deg", "A"]
    # the difference column: B − A in the shown unit, and in % of |A|
    header = next(line for line in main.splitlines() if line.startswith("| metric |"))
    assert header.endswith("| difference (B − A) | relative (%) |")
    d = math.degrees(b["peak_pitch_error"]) - math.degrees(a["peak_pitch_error"])
    assert row[5] == compare_mod.fmt_difference(d) and row[5].startswith("+")  # PID leans more
    assert row[6] == f"{100 * d / math.degrees(a['peak_pitch_error']):+.3g} %"
    i = rows["peak_current"]
    assert i[5] == compare_mod.fmt_difference(b["peak_current"] - a["peak_current"])
    assert rows["fell"][5:] == ["–", "–"] and rows["event_t"][5:] == ["0", "–"]
    data = json.loads(push_compare.json.read_text())  # metrics_table.json stays in SI
    assert data["metrics"]["anc/push_150N/s0"]["peak_pitch_error"] == a["peak_pitch_error"]
    page = push_compare.html.read_text()
    assert "<details>" in page and "<td>deg</td>" in page and "<td>rad</td>" not in page


def test_push_compare_draws_only_the_push_figure(push_compare):
    out = push_compare.out
    assert sorted(p.name for p in out.glob("*.png")) == ["fig6.png"]
    assert set(push_compare.figures) == {"fig6"}
    assert not (out / "fig8.png").exists()
    assert (out / "fig6.png").read_bytes()[:8] == PNG
    md = push_compare.markdown.read_text()
    assert "fig8" not in md and "centre-of-gravity" not in md


def test_cog_change_compare_draws_fig8(tmp_path):
    dirs = [simulate(tmp_path / c, "cog_change", c, COG) for c in ("anc", "pid")]
    res = compare_mod.compare_runs(dirs, tmp_path / "out")
    assert list(res.figures) == ["fig8"]
    assert (tmp_path / "out" / "fig8.png").read_bytes()[:8] == PNG


def line_colours(fig) -> dict[str, tuple]:
    """``{legend label: (rgb, linestyle)}`` of the top panel's run lines."""
    ax = fig.axes[0]
    return {ln.get_label(): (to_rgb(ln.get_color()), ln.get_linestyle())
            for ln in ax.get_lines() if not ln.get_label().startswith("_")}


def test_one_colour_per_controller_whatever_the_order_and_as_in_the_paper(push_runs):
    anc, pid = (rundir.read_run_dir(d) for d in push_runs)
    want = {c: (to_rgb(F.CONTROLLER_STYLES[c][0]), F.CONTROLLER_STYLES[c][1])
            for c in ("anc", "pid")}
    # compare's order, both ways round
    for order in ([anc, pid], [pid, anc]):
        fig = F.draw_figure(order, "fig6")
        got = line_colours(fig)
        plt.close(fig)
        assert got == {r.label: want[r.controller] for r in order}
    # the paper's figure of the same runs: labelled by variant, drawn anc, pid, lqr
    paper_runs = [rundir.read_run_dir(d) for d in push_runs]
    for r in paper_runs:
        r.label = r.controller
        r.meta["batch"] = {"variant": r.controller}
    fig = F.draw_figure(paper_runs, "fig6", title="Fig. 6 (paper)", panels=(F.PITCH,))
    assert line_colours(fig) == want
    plt.close(fig)
    # an ablation run (the ANC controller, its batch variant) has its own colour
    paper_runs[0].meta["batch"] = {"variant": "anc_no_cog"}
    (colour, ls), _ = F.run_styles(paper_runs)
    assert (colour, ls) == (to_rgb("tab:purple"), "--")
    # a second run of one controller: the same line style, another shade of its colour
    (c1, ls1), (c2, ls2) = F.run_styles([anc, anc])
    assert ls1 == ls2 == "-" and c1 == to_rgb("tab:blue") and c2 != c1


@pytest.mark.parametrize("scenario, figures", [
    ("push_150N", ["fig6"]),
    ("mode_switch", ["fig4a", "fig4b"]),
    ("cog_change", ["fig8"]),
    ("mode_switch_loaded", ["fig4a", "fig4b"]),  # the weight is on board before the release
    ("push_loaded", ["fig6", "fig8"]),
    ("drive", list(F.DEFAULT_FIGURES)),
    ("stand", list(F.DEFAULT_FIGURES)),
])
def test_figures_follow_the_scenario_events(scenario, figures):
    sc = scenario_mod.load_resolved(scenario, 0)
    events = scenario_mod.profiles(sc).events
    run = rundir.RunData(path=Path("."), label=scenario, meta={}, ts=pd.DataFrame(),
                         metrics={}, events=events)
    assert F.figures_for([run]) == figures


def test_paper_figures_are_those_their_scenarios_call_for():
    from scorpio.pipeline.analysis import paper

    for stem, (scen, _, _) in paper.PAPER_FIGURES.items():
        if stem not in F.FIGURES:
            continue  # fig9, fig10: the paper's own loaded layouts
        events = scenario_mod.profiles(scenario_mod.load_resolved(scen, 0)).events
        run = rundir.RunData(path=Path("."), label=scen, meta={}, ts=pd.DataFrame(),
                             metrics={}, events=events)
        assert stem in F.figures_for([run]), (stem, scen)


def test_three_runs_differ_against_the_first(push_runs, tmp_path):
    runs = rundir.load_runs([*push_runs, push_runs[0]])
    rows = compare_mod.table(runs, include_events=False)
    assert rows[0][-2:] == [f"Δ {runs[1].label}", f"Δ {runs[2].label}"]
    row = next(r for r in rows if r[0] == "peak_current")
    a, b = runs[0].metrics["peak_current"], runs[1].metrics["peak_current"]
    assert row[-2:] == [compare_mod.fmt_difference(b - a), "0"]
    assert "the reference" in compare_mod.caption(runs)


def test_terminal_table_letters_runs_and_all_adds_the_event_rows(push_compare):
    from rich.console import Console

    con = Console(width=160, record=True)
    compare_mod.print_table(push_compare, console=con)
    text = con.export_text()
    assert "B − A" in text and "A = anc/push_150N/s0" in text and "B = pid/push_150N/s0" in text
    line = next(x for x in text.splitlines() if "peak_pitch_error" in x)
    deg = math.degrees(push_compare.runs[0].metrics["peak_pitch_error"])
    assert compare_mod.fmt(deg) in line and "deg" in line
    assert "push1_" not in text
    con = Console(width=160, record=True)
    compare_mod.print_table(push_compare, include_events=True, console=con)
    assert "push1_peak_pitch_error" in con.export_text()


def test_batch_summary_md_in_degrees_csv_in_radians(push_runs, tmp_path):
    from scorpio.pipeline.batch.summary import write_summary

    rows = []
    for d in push_runs:
        m = json.loads((d / "metrics.json").read_text())
        meta = json.loads((d / "run.json").read_text())
        rows.append({"scenario": "push_150N", "variant": meta["controller"]["name"],
                     "seed": 0, "status": "complete", "fell": m["fell"],
                     **{f"m.{k}": v for k, v in m.items()}})
    df = pd.DataFrame(rows)
    write_summary(tmp_path, df)
    csv = pd.read_csv(tmp_path / "summary.csv").set_index("variant")
    assert csv.loc["anc", "peak_pitch_error_median"] == pytest.approx(
        df.loc[0, "m.peak_pitch_error"])
    md = (tmp_path / "summary.md").read_text()
    head = next(x for x in md.splitlines() if x.startswith("| scenario |"))
    cells = [c.strip() for c in head.strip("|").split("|")]
    k = cells.index("peak_pitch_error_median (deg)")
    anc = next(x for x in md.splitlines() if x.startswith("| push_150N | anc |"))
    assert [c.strip() for c in anc.strip("|").split("|")][k] == \
        f"{math.degrees(df.loc[0, 'm.peak_pitch_error']):.4g}"
    assert "peak_current_median (A)" in cells


@pytest.mark.parametrize("extra", [[], ["--all"]])
def test_terminal_table_fits_80_columns_with_every_number_whole(push_runs, tmp_path, extra):
    """``scorpio compare`` in an 80-column terminal or CI log (``COLUMNS=80``): the
    boxed table (96 columns for these two runs, 102 with ``--all``) would fold numbers;
    the stacked layout puts each metric's name on its own line, its values whole on the
    next."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "COLUMNS": "80"}
    cp = subprocess.run([sys.executable, "-m", "scorpio.pipeline", "compare",
                         *map(str, push_runs), "--out", str(tmp_path / "o"), *extra],
                        capture_output=True, text=True, env=env, timeout=300)
    assert cp.returncode == 0, cp.stderr
    lines = cp.stdout.splitlines()
    assert max(len(x) for x in lines) <= 80, max(lines, key=len)
    shown = compare_mod.table(rundir.load_runs(push_runs), include_events=bool(extra),
                              letters=True)
    assert len(shown) > 30
    for name, unit, better, *cells in shown[1:]:
        i = lines.index(f"{name}: {unit}, {better}")
        # the next line holds every value of the row, whole and in order
        assert lines[i + 1].split() == " ".join(c.strip("*") for c in cells).split(), name
    # the wide terminal keeps the boxed table
    from rich.console import Console

    con = Console(width=160, record=True)
    compare_mod.print_table(compare_mod.compare_runs(push_runs, tmp_path / "w"), console=con)
    assert "┃ metric" in con.export_text()
