"""``scorpio paper``: the paper's five experiments, the claims table, the ablation table.

:func:`run_paper` runs the paper batch (``data/batches/paper.toml``: five scenarios ×
ANC, PID, LQR and four ANC ablations × seeds) into ``OUT/batch/`` with
:func:`scorpio.pipeline.batch.engine.run_batch`, then :func:`write_paper_report` writes
into ``OUT``:

* ``claims.md``, ``claims.json`` — the claims of ``data/claims.toml`` tested on the
  results (:func:`scorpio.pipeline.analysis.claims.evaluate_claims`);
* ``metrics.md`` — the median over seeds of the main metrics, per scenario × variant;
* ``ablation.md`` — the ANC without each of its parts against the ANC: which part earns
  which claim;
* ``figures/fig4a.png``, ``fig4b.png`` (mode switch), ``fig6.png`` (push), ``fig8.png``
  (centre-of-gravity change), ``fig9.png`` (loaded mode switch), ``fig10.png`` (loaded
  push): the first seed of each experiment, ANC solid, PID dotted, LQR dash-dot;
* ``index.html`` — the claims table and links to everything, the figures shown.

Every file is written under a temporary name and renamed.
"""

from __future__ import annotations

import dataclasses
import html
import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.errors import ConfigError
from scorpio.pipeline import metrics as M
from scorpio.pipeline.analysis import claims as C
from scorpio.pipeline.analysis import figures as F
from scorpio.pipeline.batch.spec import BatchSpec
from scorpio.pipeline.output import markdown_table, write_text_atomic

#: Default output directory.
DEFAULT_OUT = Path("results/paper")
#: The shipped batch ``scorpio paper`` runs.
BATCH = "paper"
#: The paper's experiments (section V), in order.
EXPERIMENTS: tuple[tuple[str, str], ...] = (
    ("mode_switch", "1. Mode switch from rest (V-A, Fig. 4)"),
    ("push_150N", "2. 150 N push while balancing (V-B, Figs. 5-6)"),
    ("cog_change", "3. Two 5 kg weights, centre-of-gravity change (V-C, Figs. 7-8)"),
    ("mode_switch_loaded", "4. Mode switch with a 5 kg weight (V-C, Fig. 9)"),
    ("push_loaded", "5. 150 N push with a 5 kg weight (V-C, Fig. 10)"),
)
#: Variants drawn in the figures (the paper's two, and the LQR as a third line).
FIGURE_VARIANTS = ("anc", "pid", "lqr")
#: Column order of the tables: the compared controllers, then the ANC ablations.
VARIANT_ORDER = ("anc", "pid", "lqr", "anc_no_adapt", "anc_no_cog", "anc_no_eso",
                 "anc_linear")
#: The ANC's parts removed by the ablation variants (data/batches/paper.toml).
ABLATIONS: dict[str, str] = {
    "anc_no_adapt": "adaptive regulator (eqs. 26-27)",
    "anc_no_cog": "centre-of-gravity compensator (eqs. 29-30)",
    "anc_no_eso": "extended state observer (eqs. 22-23)",
    "anc_linear": "fal nonlinear attitude law (eqs. 20-21)",
}
#: file stem -> (scenario, title, panels): the paper-layout figures.
PAPER_FIGURES: dict[str, tuple[str, str, tuple[F.Panel, ...]]] = {
    "fig4a": ("mode_switch", "Fig. 4(a): mode switch — pitch and pitch rate",
              (F.PITCH, F.PITCH_RATE)),
    "fig4b": ("mode_switch", "Fig. 4(b): mode switch — displacement and motor current",
              (F.DISPLACEMENT, F.CURRENT)),
    "fig6": ("push_150N", "Fig. 6: 150 N push — displacement, motor current, pitch",
             (F.DISPLACEMENT, F.CURRENT, F.PITCH)),
    "fig8": ("cog_change", "Fig. 8: two 5 kg weights — pitch, displacement, zero-offset angle",
             (F.PITCH, F.DISPLACEMENT, F.ZERO_OFFSET)),
    "fig9": ("mode_switch_loaded", "Fig. 9: mode switch with a 5 kg weight — pitch, pitch "
             "rate, displacement, motor current",
             (F.PITCH, F.PITCH_RATE, F.DISPLACEMENT, F.CURRENT)),
    "fig10": ("push_loaded", "Fig. 10: 150 N push with a 5 kg weight — displacement, "
              "motor current, pitch, zero-offset angle",
              (F.DISPLACEMENT, F.CURRENT, F.PITCH, F.ZERO_OFFSET)),
}
#: Metrics of metrics.md for every scenario (primary event, docs/metrics.md).
MAIN_METRICS = ("peak_pitch_error", "peak_pitch_rate", "pitch_overshoot", "pitch_crossings",
                "settling_time", "peak_current", "rms_current", "energy_abs",
                "max_displacement", "final_displacement", "final_speed", "fell")
#: Extra metrics of metrics.md per scenario.
EXTRA_METRICS: dict[str, tuple[str, ...]] = {
    "push_150N": ("rebound",),
    "push_loaded": ("rebound", "zero_offset_error"),
    "cog_change": ("zero_offset_error", "payload1_peak_pitch_error",
                   "payload1_final_displacement", "payload1_position_recovery",
                   "payload1_zero_offset_error", "payload1_zero_offset_convergence_time",
                   "payload2_final_speed", "payload2_max_displacement"),
}


@dataclass
class PaperReport:
    """What :func:`run_paper` / :func:`write_paper_report` produced.

    Attributes
    ----------
    out : Path
        The report directory.
    results : pandas.DataFrame
        The batch results (one row per run).
    claims : list of dict
        :func:`scorpio.pipeline.analysis.claims.evaluate_claims` of the results.
    files : dict
        ``{name: path}`` of every file written (``claims.md``, ``fig4a``, …).
    wall_time_s : float or None
        Wall time of the whole command (batch and report), s.
    """

    out: Path
    results: pd.DataFrame
    claims: list[dict]
    files: dict[str, Path] = field(default_factory=dict)
    wall_time_s: float | None = None


def paper_spec(seeds: int | None = None) -> BatchSpec:
    """The paper batch, with its seeds cut to the first ``seeds`` when given.

    Parameters
    ----------
    seeds : int, optional
        Number of seeds to keep (>= 1).

    Returns
    -------
    BatchSpec
    """
    from scorpio.pipeline.batch import spec as batch_spec
    spec = batch_spec.load(BATCH)
    if seeds is None:
        return spec
    if seeds < 1:
        raise ConfigError(f"--seeds: expected a positive number, got {seeds}")
    keep = list(spec.data["seeds"])[:seeds]
    return dataclasses.replace(spec, data={**spec.data, "seeds": keep},
                               runs=tuple(r for r in spec.runs if r.seed in keep))


def _prepare_batch_dir(batch_dir: Path, resume: bool) -> None:
    """Without ``--resume``, a previous ``scorpio paper`` batch is replaced."""
    info = batch_dir / "batch.json"
    if resume or not batch_dir.exists():
        return
    try:
        name = json.loads(info.read_text()).get("name")
    except (OSError, json.JSONDecodeError, AttributeError):
        name = None
    from scorpio.pipeline.output import marked_by

    if name != BATCH or marked_by(batch_dir) != "batch":
        if batch_dir.is_dir() and not any(batch_dir.iterdir()):
            return
        raise ConfigError(f"{batch_dir}: exists and is not a `scorpio paper` batch; "
                          "choose another --out")
    shutil.rmtree(batch_dir)


def run_paper(out: str | Path = DEFAULT_OUT, *, workers: int | None = None,
              seeds: int | None = None, resume: bool = False,
              claims_file: str | Path | None = None,
              progress: Callable[[int, int, dict | None], None] | None = None,
              force: bool = False) -> PaperReport:
    """Run the paper batch and write the report.

    ``out`` is claimed by the output policy (:func:`scorpio.pipeline.output.claim_output`;
    ``force`` lets it replace a directory another scorpio command wrote).

    Parameters
    ----------
    out : path
        Report directory (the batch goes to ``out/batch``).
    workers : int, optional
        Local worker processes (default: the core count).
    seeds : int, optional
        Use only the first ``seeds`` seeds of the paper batch.
    resume : bool
        Keep the runs of ``out/batch`` already complete with the same code and
        configuration; without it, a previous paper batch there is replaced.
    claims_file : path, optional
        Claims file (default ``data/claims.toml``).
    progress : callable, optional
        ``progress(done, total, row)`` after each run (as :func:`run_batch`).

    Returns
    -------
    PaperReport
    """
    from scorpio.pipeline.batch.engine import run_batch

    t0 = time.perf_counter()
    from scorpio.pipeline.output import claim_output

    out = Path(out)
    claims = C.load_claims(claims_file)  # a bad claims file fails before anything is made
    claim_output(out, "paper", force=force,
                 inputs=[claims_file] if claims_file is not None else ())
    spec = paper_spec(seeds)
    batch_dir = out / "batch"
    _prepare_batch_dir(batch_dir, resume)
    df = run_batch(spec, batch_dir, workers=workers, resume=resume, progress=progress)
    report = write_paper_report(df, out, batch_dir, claims=claims, claims_file=claims_file,
                          t_start=t0)
    return report


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------

def _variants(df: pd.DataFrame) -> list[str]:
    present = list(dict.fromkeys(df["variant"])) if len(df) else []
    return [v for v in VARIANT_ORDER if v in present] + [v for v in present
                                                          if v not in VARIANT_ORDER]


def _seeds(df: pd.DataFrame) -> list[int]:
    return sorted({int(s) for s in df["seed"]}) if len(df) else []


def _unit(metric: str) -> str:
    info = M.metric_info(metric)
    return info.unit if info else "?"


def _median_cell(df: pd.DataFrame | C.ResultsIndex, scenario: str, variant: str,
                 metric: str) -> str:
    s = C.side_values(df, C.Side(variant, scenario), metric)
    if "true" in s:
        return f"{s['true']}/{s['n']}" if s["n"] else "–"
    return C._fmt(s["median"]) if s["n"] else "–"


def _yes(holds: bool) -> str:
    return "yes" if holds else "**no — not reproduced**"


def claim_summary(claims: Sequence[dict]) -> list[dict[str, Any]]:
    """The claims table, one entry per claim: ``id``, ``claim`` (with its source),
    ``metrics`` (``name (unit)`` per metric tested, ``name@scenario`` if tested on two),
    ``anc`` and ``pid`` (``median [min–max]`` per metric, same order), ``other`` (the
    sides a test compares that are not the ANC or PID on the test's scenario: ablations,
    the unloaded runs of C5), ``holds``."""
    out = []
    for c in claims:
        keys = list(c["anc"])
        other = []
        for t in c["tests"]:
            for s in _other_sides(t):
                name = C.Side(s["variant"], s["scenario"]).name(t["scenario"])
                line = f"{name} {t['metric']}: {s['text']}"
                if line not in other:
                    other.append(line)
        out.append({"id": c["id"], "claim": f"{c['claim']} ({c['source']})",
                    "metrics": [f"{k} ({_unit(k.split('@', 1)[0])})" for k in keys],
                    "anc": [c["anc"][k]["text"] for k in keys],
                    "pid": [c["pid"][k]["text"] for k in keys], "other": other or ["–"],
                    "holds": c["holds"]})
    return out


def _other_sides(t: dict) -> list[dict]:
    return [s for s in (t["a"], t["b"]) if s is not None
            and (s["variant"] not in ("anc", "pid") or s["scenario"] != t["scenario"])]


def verdict_rows(claims: Sequence[dict]) -> list[list[str]]:
    """The tests behind the verdicts, one row per test: header, then rows of strings.

    Columns: id, scenario, metric, test (with the values of the sides that are not the
    ANC/PID columns of the claims table), result (verdict and the numbers compared).
    """
    rows = [["id", "scenario", "metric", "test", "result"]]
    for c in claims:
        for t in c["tests"]:
            extra = [f"{C.Side(s['variant'], s['scenario']).name(t['scenario'])} = {s['text']}"
                     for s in _other_sides(t)]
            test = t["test"] + (f" [{'; '.join(extra)}]" if extra else "")
            result = t["verdict"] + f": {t['detail']}"
            if t["seeds_agree"]:
                result += f" (per seed {t['seeds_agree']})"
            rows.append([c["id"], t["scenario"], t["metric"], test, result])
    return rows


def _notes(df: pd.DataFrame, info: dict) -> list[str]:
    seeds = _seeds(df)
    n_ok = int((df["status"] == "complete").sum()) if len(df) else 0
    return [
        f"Runs: {len(df)} ({n_ok} complete), seeds {seeds}, code version "
        f"`{info.get('code_version', '?')}`, FMU `{str(info.get('fmu_sha256', '?'))[:12]}`.",
        "",
        "**How the verdicts are computed.** Every verdict is computed from the metric values "
        "of this batch (`docs/metrics.md`), by the tests of `data/claims.toml` "
        "(`docs/claims.md`); none is written by hand. Each side of a test is reduced to its "
        "median over the seeds; ANC and PID cells show `median [min–max]` (the spread is the "
        "range over seeds). `less` / `greater` compare medians, and values within 1 % of "
        "each other are a tie, which does not hold; `similar` holds within the stated "
        "relative band; `below` / `above` compare the median with a stated threshold; "
        "`fell on no seed`, `defined on every seed` look at every seed. \"per seed k/n\": "
        "on how many seeds, paired by seed, the relation holds as well. A claim holds when "
        "all its tests hold; otherwise it is reported as **not reproduced**, with its "
        "numbers. The controllers are never adjusted to make a claim hold.",
        "",
        "**Baselines.** The PID's gains come from the documented, repeatable tuning "
        "procedure (`docs/controllers.md`, \"Tuning procedure and result\"; "
        "`python -m scorpio.pipeline.tuning pid`): the same scenarios, cost, search and "
        "budget as for the ANC, nothing hand-adjusted afterwards; its integral limit follows "
        "the paper's rule. It is never detuned to make a claim hold. The LQR, tuned the same "
        "way, is shown beside them, outside the claims.",
    ]


def write_claims_md(claims: Sequence[dict], df: pd.DataFrame, out: Path, info: dict) -> Path:
    """Write ``claims.md`` (the claims table with the notes on how verdicts are computed)."""
    n = sum(c["holds"] for c in claims)
    md = ["# The paper's claims, tested", "",
          f"**{n} of {len(claims)} claims reproduced** "
          f"({', '.join(c['id'] for c in claims if c['holds']) or 'none'}); not reproduced: "
          f"{', '.join(c['id'] for c in claims if not c['holds']) or 'none'}.", "",
          *_notes(df, info), "",
          markdown_table(
              [["id", "claim", "metric", "ANC", "PID", "compared with", "holds"]]
              + [[r["id"], r["claim"],
                  *("<br>".join(str(x).replace("\n", " ") for x in r[k])
                    for k in ("metrics", "anc", "pid", "other")),
                  _yes(r["holds"])] for r in claim_summary(claims)]),
          "", "## The tests behind the verdicts", "", markdown_table(verdict_rows(claims)), "",
          "Ablations: `ablation.md`; all metrics: `metrics.md`; figures: `index.html`.", ""]
    return write_text_atomic(out / "claims.md", "\n".join(md))


def write_claims_json(claims: Sequence[dict], out: Path) -> Path:
    """Write ``claims.json``: the list of claim objects (``id``, ``claim``, ``metric``,
    ``anc``, ``pid``, ``holds``, ``verdict``, ``tests``)."""
    from scorpio.pipeline.output import to_jsonable

    return write_text_atomic(out / "claims.json",
                       json.dumps(to_jsonable(list(claims)), indent=2, allow_nan=False) + "\n")


def scenario_metrics(scenario: str, claims: Sequence[C.Claim]) -> list[str]:
    """The metrics ``metrics.md`` shows for a scenario: the main ones, those its claims
    test, and a few per-event ones."""
    names = list(MAIN_METRICS) + list(EXTRA_METRICS.get(scenario, ()))

    def walk(t: C.Test) -> None:
        if t.scenario == scenario or t.a.scenario == scenario:
            names.append(t.metric)
        for x in t.any:
            walk(x)

    for c in claims:
        for t in c.tests:
            walk(t)
    return list(dict.fromkeys(names))


def write_metrics_md(df: pd.DataFrame, claims: Sequence[C.Claim], out: Path) -> Path:
    """Write ``metrics.md``: medians over seeds, per scenario × variant."""
    variants = _variants(df)
    idx = C.ResultsIndex(df)
    md = ["# Metrics of the paper's experiments", "",
          f"Median over the seeds {_seeds(df)} of each metric (`docs/metrics.md`; unprefixed "
          "metrics are those of the scenario's primary event: the release, the push, or the "
          "second weight; `payload1_` the first weight). `fell`: seeds that fell / seeds. "
          "`–`: undefined (e.g. a settling time when the pitch never settled).", ""]
    scenarios = [s for s, _ in EXPERIMENTS if len(df) and (df["scenario"] == s).any()]
    titles = dict(EXPERIMENTS)
    for scen in scenarios:
        rows = [["metric", "unit", *variants]]
        for m in scenario_metrics(scen, claims):
            rows.append([m, _unit(m), *[_median_cell(idx, scen, v, m) for v in variants]])
        md += [f"## {titles.get(scen, scen)} — `{scen}`", "", markdown_table(rows), ""]
    return write_text_atomic(out / "metrics.md", "\n".join(md))


def ablation_tables(df: pd.DataFrame, claims: Sequence[C.Claim]) -> dict[str, list[list[str]]]:
    """The ablation tables: ``earns`` (each ANC-vs-PID claim re-tested with each ablated
    ANC in place of the ANC) and ``metrics`` (each claim test's metric, medians)."""
    variants = _variants(df)
    ablations = [v for v in ABLATIONS if v in variants]
    vs_pid = [c for c in claims if C.claim_variants(c) <= {"anc", "pid"}]
    idx = C.ResultsIndex(df)
    earns = [["claim", "anc", *ablations, "earned by"]]
    for c in vs_pid:
        base = C.evaluate_claims(idx, claims=[c])[0]
        cells, earned = [], []
        for v in ["anc", *ablations]:
            r = base if v == "anc" else C.evaluate_claims(idx, claims=[c],
                                                          substitute={"anc": v})[0]
            k = sum(t["holds"] for t in r["tests"])
            cells.append(f"{'holds' if r['holds'] else 'fails'} ({k}/{len(r['tests'])})")
            if v != "anc" and base["holds"] and not r["holds"]:
                earned.append(ABLATIONS[v])
        note = ", ".join(earned) if earned else ("–" if base["holds"]
                                                  else "(not reproduced with the ANC)")
        earns.append([c.id, *cells, note])
    metric_rows = [["claim", "scenario", "metric", "unit", *(["anc", *ablations, "pid"])]]
    seen: set[tuple[str, str, str]] = set()
    for c in claims:
        for t in c.tests:
            scen = t.a.scenario
            if (c.id, scen, t.metric) in seen:
                continue
            seen.add((c.id, scen, t.metric))
            metric_rows.append([c.id, scen, t.metric, _unit(t.metric),
                                *[_median_cell(idx, scen, v, t.metric)
                                  for v in ["anc", *ablations, "pid"]]])
    return {"earns": earns, "metrics": metric_rows}


def write_ablation_md(df: pd.DataFrame, claims: Sequence[C.Claim],
                      evaluated: Sequence[dict], out: Path) -> Path:
    """Write ``ablation.md``: which part of the ANC earns which claim."""
    tabs = ablation_tables(df, claims)
    direct = [c for c in evaluated if not C.claim_variants(
        next(x for x in claims if x.id == c["id"])) <= {"anc", "pid"}]
    parts = "; ".join(f"`{k}`: without the {v}" for k, v in ABLATIONS.items())
    md = ["# Ablations: which part of the ANC earns which claim", "",
          f"Variants ({parts}; `data/batches/paper.toml`). Each claim that compares the ANC "
          "with the PID is tested again with the ablated ANC in place of the ANC (same tests, "
          "same thresholds): a part *earns* a claim when the claim holds with the full ANC "
          "and fails without that part. Cells: verdict (tests holding / tests).", "",
          markdown_table(tabs["earns"]), "",
          "## The ablation claims", "",
          *[f"- **{c['id']}** ({'holds' if c['holds'] else 'not reproduced'}): {c['claim']} "
            + "; ".join(f"`{t['test']}` on `{t['scenario']}` · `{t['metric']}`: "
                        f"{t['verdict']}, {t['detail']}" for t in c["tests"])
            for c in direct], "",
          "## The metric of each claim test (median over seeds)", "",
          markdown_table(tabs["metrics"]), ""]
    return write_text_atomic(out / "ablation.md", "\n".join(md))


def write_paper_figures(df: pd.DataFrame, batch_dir: Path, out: Path,
                        info: dict) -> tuple[dict[str, Path], list[str]]:
    """Draw the paper-layout figures for the first seed of each experiment.

    Returns
    -------
    (dict, list of str)
        ``{stem: path}`` of the PNGs written, and notes on runs that could not be drawn.
    """
    from scorpio.pipeline.sim.rundir import read_run_dir

    dirs = {r["label"]: batch_dir / "runs" / r["dir"] for r in info.get("runs", [])}
    seeds = _seeds(df)
    notes: list[str] = []
    written: dict[str, Path] = {}
    if not seeds:
        return written, ["no runs"]
    seed = seeds[0]
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    cache: dict[str, list] = {}
    for stem, (scen, title, panels) in PAPER_FIGURES.items():
        if scen not in cache:
            runs = []
            for v in FIGURE_VARIANTS:
                label = f"{scen}/{v}/s{seed}"
                path = dirs.get(label)
                if path is None:
                    continue
                try:
                    run = read_run_dir(path)
                except ConfigError as exc:
                    notes.append(f"{label}: not drawn ({exc})")
                    continue
                run.label = v
                runs.append(run)
            cache[scen] = runs
        if not cache[scen]:
            continue
        written[stem] = F.plot_figure(cache[scen], stem, fig_dir / f"{stem}.png",
                                      title=f"{title} (seed {seed})", panels=panels)
    return written, notes


def _html_claims(claims: Sequence[dict]) -> str:
    def lines(items: Sequence[str]) -> str:
        return "<br>".join(html.escape(x) for x in items)

    out = ["<table>", "<tr><th>id</th><th>claim</th><th>metric</th><th>ANC</th><th>PID</th>"
           "<th>compared with</th><th>holds</th></tr>"]
    for r in claim_summary(claims):
        cls = "ok" if r["holds"] else "no"
        out.append(f'<tr><td class="{cls}">{html.escape(r["id"])}</td>'
                   f'<td class="txt">{html.escape(r["claim"])}</td>'
                   f"<td>{lines(r['metrics'])}</td><td>{lines(r['anc'])}</td>"
                   f"<td>{lines(r['pid'])}</td><td>{lines(r['other'])}</td>"
                   f"<td class=\"{cls}\">"
                   f"{'yes' if r['holds'] else 'no — not reproduced'}</td></tr>")
    out.append("</table>")
    rows = verdict_rows(claims)
    out += ["<details><summary>The tests behind the verdicts</summary><table>",
            "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in rows[0]) + "</tr>"]
    for r in rows[1:]:
        cls = {"holds": "ok", "fails": "no"}.get(r[4].split(":", 1)[0], "")
        out.append("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r[:4])
                   + f'<td class="{cls}">{html.escape(r[4])}</td></tr>')
    out.append("</table></details>")
    return "\n".join(out)


_CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1400px}
table{border-collapse:collapse;margin:1em 0;font-size:13px}
td,th{border:1px solid #bbb;padding:3px 6px;vertical-align:top;text-align:left}
th{background:#eee}td.ok{background:#e6f4e6}td.no{background:#fbe3e3}
td.txt{max-width:22em}img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}"""


def write_index(claims: Sequence[dict], df: pd.DataFrame, out: Path, info: dict,
                figures: dict[str, Path], links: dict[str, Path], notes: list[str],
                wall_time_s: float | None) -> Path:
    """Write ``index.html``: the claims table, links to every file, the figures."""
    n = sum(c["holds"] for c in claims)
    note_html = "".join(f"<p>{html.escape(p)}</p>" for p in _notes(df, info) if p)
    note_html = note_html.replace("**", "")
    def rel(p: Path) -> str:
        return html.escape(p.resolve().relative_to(out.resolve()).as_posix())

    link_items = "".join(f'<li><a href="{rel(p)}">'
                         f"{html.escape(name)}</a></li>" for name, p in links.items())
    figs = "".join(
        f'<figure><img alt="{stem}" src="{rel(p)}">'
        f"<figcaption>{html.escape(PAPER_FIGURES[stem][1])} — "
        f"<code>{html.escape(PAPER_FIGURES[stem][0])}</code></figcaption></figure>"
        for stem, p in figures.items())
    timing = f" in {wall_time_s:.0f} s" if wall_time_s is not None else ""
    page = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            "<title>Scorpio ANC — the paper's experiments</title>",
            f"<style>{_CSS}</style>", "</head><body>",
            "<h1>The paper's experiments and claims, in simulation</h1>",
            f"<p><b>{n} of {len(claims)} claims reproduced</b> "
            f"({len(df)} runs{timing}).</p>", note_html,
            "<h2>Claims</h2>", _html_claims(claims),
            "<h2>Files</h2>", f"<ul>{link_items}</ul>",
            *(f"<p>{html.escape(x)}</p>" for x in notes),
            "<h2>Figures (first seed; ANC solid, PID dotted, LQR dash-dot)</h2>", figs,
            "</body></html>"]
    return write_text_atomic(out / "index.html", "\n".join(page))


def write_paper_report(results: pd.DataFrame, out: str | Path, batch_dir: str | Path, *,
                 claims: Sequence[C.Claim] | None = None,
                 claims_file: str | Path | None = None,
                 t_start: float | None = None) -> PaperReport:
    """Write the report of a finished paper batch.

    Parameters
    ----------
    results : pandas.DataFrame
        The batch results (:func:`run_batch`'s table).
    out : path
        Report directory (created).
    batch_dir : path
        The batch directory (``batch.json`` and ``runs/`` for the figures).
    claims : sequence of Claim, optional
        Loaded claims (default: read ``claims_file``).
    claims_file : path, optional
        Claims file (default ``data/claims.toml``).
    t_start : float, optional
        ``time.perf_counter()`` at the start of the command, for the wall time.

    Returns
    -------
    PaperReport
    """
    out = Path(out)
    batch_dir = Path(batch_dir)
    out.mkdir(parents=True, exist_ok=True)
    if claims is None:
        claims = C.load_claims(claims_file)
    try:
        info = json.loads((batch_dir / "batch.json").read_text())
    except (OSError, json.JSONDecodeError):
        info = {}
    evaluated = C.evaluate_claims(results, claims=claims)
    files: dict[str, Path] = {}
    files["claims.md"] = write_claims_md(evaluated, results, out, info)
    files["claims.json"] = write_claims_json(evaluated, out)
    files["metrics.md"] = write_metrics_md(results, claims, out)
    files["ablation.md"] = write_ablation_md(results, claims, evaluated, out)
    figures, notes = write_paper_figures(results, batch_dir, out, info)
    files.update(figures)
    links = {k: v for k, v in files.items() if k not in figures}
    for name in ("summary.md", "results.parquet", "batch.json"):
        p = batch_dir / name
        if p.is_file() and p.resolve().is_relative_to(out.resolve()):
            links[f"batch/{name}"] = p
    wall = None if t_start is None else time.perf_counter() - t_start
    files["index.html"] = write_index(evaluated, results, out, info, figures, links, notes,
                                      wall)
    wall = None if t_start is None else time.perf_counter() - t_start
    return PaperReport(out=out, results=results, claims=evaluated, files=files,
                       wall_time_s=wall)


def summary_lines(report: PaperReport) -> list[str]:
    """The claims in one line each, for the terminal."""
    lines = []
    for c in report.claims:
        tests = ", ".join(f"{t['metric']} {t['verdict']}" for t in c["tests"])
        lines.append(f"{c['id']:<4} {'holds' if c['holds'] else 'NOT REPRODUCED':<15} {tests}")
    return lines
