"""``scorpio compare``: side-by-side metrics of run directories, with the paper's figures.

Reads each run directory (``docs/interfaces.md``: ``run.json``, ``timeseries.parquet``,
``metrics.json``; the metrics are recomputed when ``metrics.json`` is missing, empty,
lacks a metric of this version, or ``recompute`` is asked), then writes into the output directory:

* ``metrics.md`` — the runs and the metrics table (Markdown): each metric once (the
  primary-event and whole-run rows), then the per-event ``<kind><n>_`` rows in a
  collapsed ``<details>`` section, and the figures linked;
* ``index.html`` — one self-contained page: the same tables and the figures embedded;
* ``metrics_table.json`` — ``{"runs": [...], "metrics": {label: {name: value}}}``, SI
  units (radians) as ``metrics.json``;
* the figures the runs' events call for, of ``fig4a.png``, ``fig4b.png``, ``fig6.png``,
  ``fig8.png`` (:func:`scorpio.pipeline.analysis.figures.figures_for`), styled per
  controller as on the ``scorpio paper`` page.

Units: every table shows a metric in the unit a person reads
(:func:`scorpio.pipeline.metrics.display`: angles in degrees), named in its ``unit``
column. Differences: the first run is the reference, A. With two runs,
``difference (B − A)`` is the second run's shown value minus the first's (positive: B's
value is larger; better or worse by the row's ``better`` direction) and ``relative (%)``
that difference in % of |A|; with more runs, one ``Δ RUN`` column per further run (that
run − A). The terminal heads the runs' columns A, B, … Every file is written under a
temporary name and renamed, so a reader never sees half a file. The best value of a row
(by the metric's direction, ``docs/metrics.md``) is bold.
"""

from __future__ import annotations

import json
import math
import string
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scorpio.pipeline import metrics as M
from scorpio.pipeline.output import (
    claim_output,
    embedded_png,
    html_table,
    inline_html,
    markdown_table,
    write_text_atomic,
)
from scorpio.pipeline.sim.rundir import RunData, load_runs

# --------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------

def metric_rows(runs: Sequence[RunData], include_events: bool = True) -> list[str]:
    """Metric names to show, in the order of ``docs/metrics.md``.

    The primary-event metrics, then the whole-run metrics, then (``include_events``) the
    per-event metrics grouped by event; unknown names (from another version) last.
    """
    keys: list[str] = []
    for r in runs:
        keys.extend(k for k in r.metrics if k not in keys)
    base = [k for k in M.METRICS if k in keys]
    if not include_events:
        return base
    prefixed = [k for k in keys if k not in M.METRICS and M.metric_info(k) is not None]
    order = {name: i for i, name in enumerate(M.EVENT_METRICS)}
    prefixes = list(dict.fromkeys(k.split("_", 1)[0] for k in prefixed))
    prefixed.sort(key=lambda k: (prefixes.index(k.split("_", 1)[0]),
                                 order[k.split("_", 1)[1]]))
    unknown = [k for k in keys if M.metric_info(k) is None]
    return base + prefixed + unknown


def fmt(v: Any) -> str:
    """A metric value for a table cell (4 significant digits, ``–`` for undefined)."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "–"
    return str(v)


def best_columns(name: str, values: Sequence[Any]) -> set[int]:
    """Indices of the best values of a row by the metric's direction (empty if all tie)."""
    info = M.metric_info(name)
    if info is None or info.direction not in ("lower", "higher") or len(values) < 2:
        return set()
    nums = {i: float(v) for i, v in enumerate(values)
            if isinstance(v, int | float) and math.isfinite(float(v))}
    if len(nums) < 2 or len(set(nums.values())) == 1:
        return set()
    pick = min if info.direction == "lower" else max
    target = pick(nums.values())
    return {i for i, v in nums.items() if v == target}


def _shown(name: str, v: Any) -> Any:
    """A value in the unit a person reads (:func:`scorpio.pipeline.metrics.display`)."""
    return M.display(name, v)[0]


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        return None
    return float(v)


def fmt_difference(d: float | None) -> str:
    """A difference for a table cell: signed, 4 significant digits (``–`` undefined)."""
    if d is None or not math.isfinite(d):
        return "–"
    return "0" if d == 0.0 else f"{d:+.4g}"


def difference(name: str, ref: Any, v: Any) -> tuple[float | None, float | None]:
    """``v − ref`` in the shown unit, and that difference in % of ``|ref|``.

    Parameters
    ----------
    name : str
        Metric name (the unit of both values: SI, as in ``metrics.json``).
    ref, v : value
        The reference run's value and the other run's.

    Returns
    -------
    (float or None, float or None)
        The difference in the unit of :func:`scorpio.pipeline.metrics.display` (None when
        either value is not a number: undefined, true/false); the relative difference,
        % (None also when ``ref`` is 0 or the metric is descriptive, ``info``: an onset
        time or a duration in % says nothing).
    """
    a, b = _number(_shown(name, ref)), _number(_shown(name, v))
    if a is None or b is None:
        return None, None
    d = b - a
    info = M.metric_info(name)
    rel = None if a == 0.0 or (info is not None and info.direction == "info") \
        else 100.0 * d / abs(a)
    return d, rel


def letter(i: int) -> str:
    """The short name of the ``i``-th run in the terminal table: A, B, …, Z, AA, …"""
    return string.ascii_uppercase[i] if i < 26 else letter(i // 26 - 1) + letter(i % 26)


def table(runs: Sequence[RunData], include_events: bool = True,
          differences: bool = True, letters: bool = False,
          names: Sequence[str] | None = None) -> list[list[str]]:
    """The metrics table as rows of strings: header, then one row per metric.

    Columns: metric, unit (the unit shown: angles in degrees, :func:`scorpio.pipeline.
    metrics.display`), better (lower / higher / info), one per run, then (``differences``,
    two runs or more) the differences against the first run, the reference: with two runs
    ``difference`` (B − A) and ``relative`` (B − A in % of |A|); with more, one ``Δ``
    column per further run (that run − the first). A best cell is wrapped in ``**``
    (Markdown bold). ``letters``: the runs' columns headed A, B, … and the differences
    ``B − A``, ``%`` (the terminal, where the labels do not fit). ``names``: these
    metrics' rows instead of :func:`metric_rows`.
    """
    diffs = differences and len(runs) > 1
    heads = [letter(i) for i in range(len(runs))] if letters else [r.label for r in runs]
    head = ["metric", "unit", "better", *heads]
    if diffs and len(runs) == 2:
        head += ["B − A", "%"] if letters else ["difference (B − A)", "relative (%)"]
    elif diffs:
        head += [f"{letter(i)} − A" if letters else f"Δ {r.label}"
                 for i, r in enumerate(runs) if i]
    rows = [head]
    for name in metric_rows(runs, include_events) if names is None else names:
        info = M.metric_info(name)
        values = [r.metrics.get(name) for r in runs]
        best = best_columns(name, values)  # on the SI values: the factors are positive
        shown = [_shown(name, v) for v in values]
        cells = [f"**{fmt(v)}**" if i in best else fmt(v) for i, v in enumerate(shown)]
        if diffs and len(runs) == 2:
            d, rel = difference(name, values[0], values[1])
            cells += [fmt_difference(d),
                      "–" if rel is None else "0 %" if rel == 0.0 else f"{rel:+.3g} %"]
        elif diffs:
            cells += [fmt_difference(difference(name, values[0], v)[0]) for v in values[1:]]
        rows.append([name, M.display_unit(name)[0], info.direction if info else "?", *cells])
    return rows


def event_table(runs: Sequence[RunData], differences: bool = True) -> list[list[str]]:
    """The per-event (``<kind><n>_``) rows only, with the same columns as :func:`table`."""
    base = set(metric_rows(runs, include_events=False))
    return table(runs, differences=differences,
                 names=[n for n in metric_rows(runs) if n not in base])


def caption(runs: Sequence[RunData]) -> str:
    """The sentence under the metrics table: units, bold, the difference columns' sign."""
    text = ("Definitions and directions: `docs/metrics.md`. Values in the unit shown "
            "(angles in degrees; `metrics.json` and `metrics_table.json` keep radians). "
            "Each metric once: the unprefixed rows are those of each run's primary event "
            "(its `primary event` above) and of the whole run. The best value of a row "
            "is bold.")
    if len(runs) == 2:
        text += (f" `difference (B − A)`: B = `{runs[1].label}` minus A = "
                 f"`{runs[0].label}` (the reference), in the row's unit; positive: B's "
                 "value is larger (better or worse by the `better` column); `relative`: "
                 "the same in % of |A|.")
    elif len(runs) > 2:
        text += (f" `Δ RUN`: that run minus the first run, `{runs[0].label}` (the "
                 "reference), in the row's unit; positive: larger than the reference.")
    return text


def primary_kind(run: RunData) -> str:
    """Kind and onset of the run's primary event (``push @ 2 s``), or ``whole run``."""
    ev = M.primary_event(run.events)
    return "whole run" if ev is None else f"{ev['kind']} @ {float(ev['t']):g} s"


def runs_table(runs: Sequence[RunData]) -> list[list[str]]:
    """One row per run: label, controller, scenario, seed, status, primary event, path."""
    rows = [["run", "controller", "scenario", "seed", "status", "primary event", "metrics",
             "directory"]]
    for r in runs:
        rows.append([r.label, r.controller, str(r.meta.get("scenario_name", "?")),
                     str(r.meta.get("seed", "?")), str(r.meta.get("status", "?")),
                     primary_kind(r), "recomputed" if r.recomputed else "metrics.json",
                     str(r.path)])
    return rows


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------

_CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1200px}
table{border-collapse:collapse;margin:1em 0;font-size:13px}
td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}
td:first-child,th:first-child{text-align:left;font-family:monospace}
th{background:#eee}img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}"""


@dataclass
class CompareResult:
    """What :func:`compare_runs` wrote."""

    runs: list[RunData]
    out: Path
    markdown: Path
    html: Path
    json: Path
    figures: dict[str, Path]


def compare_runs(run_dirs: Sequence[str | Path], out: str | Path,
                 recompute: bool = False, force: bool = False) -> CompareResult:
    """Compare run directories: metrics table (Markdown, HTML, JSON) and figures.

    Parameters
    ----------
    run_dirs : sequence of path
        Run directories.
    out : path
        Output directory (created).
    recompute : bool
        Recompute every run's metrics instead of reading ``metrics.json``.

    Returns
    -------
    CompareResult
        The runs read and the paths written.

    Raises
    ------
    scorpio.errors.ConfigError
        A path is not a run directory, or a file in it cannot be read.
    """
    from scorpio.pipeline.analysis.figures import FIGURES, write_figures

    runs = load_runs(run_dirs, recompute)
    out = Path(out)
    claim_output(out, "compare", force=force, inputs=run_dirs, replace=True)
    figures = write_figures(runs, out)  # those the runs' events call for

    rows = table(runs, include_events=False)
    events = event_table(runs)
    runs_rows = runs_table(runs)
    text = caption(runs)
    kinds = sorted({str(ev.get("kind")) for r in runs for ev in r.events})
    fig_note = (f"The figures the runs' events call for (events: {', '.join(kinds) or 'none'}; "
                "`docs/metrics.md`); line style and colour by controller, as in "
                "`scorpio paper`.")
    md = ["# Run comparison", "", markdown_table(runs_rows), "",
          "## Metrics", "", text, "", markdown_table(rows), ""]
    if len(events) > 1:
        md += ["## Per-event metrics", "",
               "<details><summary>Every disturbance event's window, "
               "<code>&lt;kind&gt;&lt;n&gt;_</code>: " f"{len(events) - 1} rows</summary>",
               "", markdown_table(events), "", "</details>", ""]
    md += ["## Figures", "", fig_note, ""]
    md += [f"![{name}]({path.name})\n\n*{FIGURES[name][0]}*\n" for name, path in
           figures.items()]
    md_path = out / "metrics.md"
    write_text_atomic(md_path, "\n".join(md))

    imgs = [embedded_png(path, name, f"{FIGURES[name][0]} ({path.name})")
            for name, path in figures.items()]
    per_event = []
    if len(events) > 1:
        per_event = ["<h2>Per-event metrics</h2>",
                     "<details><summary>Every disturbance event's window, "
                     f"<code>&lt;kind&gt;&lt;n&gt;_</code>: {len(events) - 1} rows</summary>",
                     html_table(events), "</details>"]
    page = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            "<title>Scorpio ANC — run comparison</title>", f"<style>{_CSS}</style>",
            "</head><body>", "<h1>Run comparison</h1>", html_table(runs_rows),
            "<h2>Metrics</h2>", f"<p>{inline_html(text)}</p>",
            html_table(rows), *per_event, "<h2>Figures</h2>",
            f"<p>{inline_html(fig_note)}</p>", *imgs, "</body></html>"]
    html_path = out / "index.html"
    write_text_atomic(html_path, "\n".join(page))

    json_path = out / "metrics_table.json"
    payload = {"runs": [{"label": r.label, "path": str(r.path), "controller": r.controller,
                         "scenario": r.meta.get("scenario_name"), "seed": r.meta.get("seed"),
                         "status": r.meta.get("status")} for r in runs],
               "metrics": {r.label: r.metrics for r in runs}}
    write_text_atomic(json_path, json.dumps(payload, indent=2, allow_nan=False) + "\n")
    return CompareResult(runs=runs, out=out, markdown=md_path, html=html_path, json=json_path,
                         figures=figures)


def _plain(cell: str) -> str:
    """A cell without the ``**`` of a best value."""
    return cell[2:-2] if cell.startswith("**") and cell.endswith("**") and len(cell) > 4 \
        else cell


def _bold(cell: str, shown: str) -> str:
    """``shown`` (rich markup) in bold green where ``cell`` is a best value."""
    return f"[bold green]{shown}[/]" if _plain(cell) != cell else shown


def stacked_lines(rows: Sequence[Sequence[str]], width: int, title: str) -> list[str]:
    """The terminal table for a terminal narrower than the boxed one (an 80-column
    terminal or CI log): each metric's name, unit and direction on a line of its own,
    its values right-aligned on the next, in columns as wide as their widest cell —
    no number cut or folded; value columns that do not fit one line go on the next.
    Returns lines of rich markup (best values bold), none wider than ``width`` (for
    names and cells up to ``width`` characters).

    ``rows``: :func:`table`'s rows with ``letters`` (metric, unit, better, values).
    """
    from rich.markup import escape

    head, *body = rows
    vals = list(range(3, len(head)))
    w = {i: max(len(_plain(r[i])) for r in rows) for i in vals}
    # value columns two spaces apart, in groups that fit the width
    groups: list[list[int]] = [[]]
    used = 0
    for i in vals:
        need = w[i] + 2
        if groups[-1] and used + need > width:
            groups.append([])
            used = 0
        groups[-1].append(i)
        used += need

    def value_lines(row: Sequence[str]) -> list[str]:
        return ["".join("  " + _bold(row[i], escape(_plain(row[i]).rjust(w[i])))
                        for i in g) for g in groups]

    out = [escape(title),
           escape(f"{head[0]}: {head[1]}, {head[2]} (lower / higher / info)"),
           *value_lines(head), "─" * min(width, max(sum(w[i] + 2 for i in g)
                                                      for g in groups))]
    for row in body:
        out.append(escape(f"{row[0]}: {row[1]}, {row[2]}"))
        out += value_lines(row)
    return out


def print_table(result: CompareResult, include_events: bool = False,
                console: Any = None) -> None:
    """Print the metrics table in the terminal (rich), best values bold.

    Parameters
    ----------
    result : CompareResult
        What :func:`compare_runs` returned.
    include_events : bool
        Also the per-event (``<kind><n>_``) rows (``--all``).
    console : rich.console.Console, optional
        Where to print (default: stdout).

    Values are in the unit shown (angles in degrees); with two runs or more the last
    columns are the differences against the first run (:func:`table`, :func:`caption`).
    A boxed table when it fits the console's width, else :func:`stacked_lines` (each
    metric on two lines): never a number cut or folded.
    """
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = console or Console()
    rows = table(result.runs, include_events, letters=True)
    head, *body = rows
    title = "metrics (primary event and whole run)" if not include_events else "metrics"
    # the boxed table's width: every column's widest cell, 3 characters of border and
    # padding per column and the last border
    wide = sum(max(len(_plain(r[i])) for r in rows) for i in range(len(head))) \
        + 3 * len(head) + 1
    if wide > console.width:
        for line in stacked_lines(rows, console.width, title):
            console.print(line, highlight=False, soft_wrap=True)
    else:
        tab = Table(title=title, show_lines=False)
        for i, h in enumerate(head):
            tab.add_column(escape(h), justify="left" if i < 3 else "right", no_wrap=True)
        for row in body:
            tab.add_row(*[_bold(c, escape(_plain(c))) for c in row])
        console.print(tab)
    # the run labels do not fit as column heads: each letter is named here
    for i, r in enumerate(result.runs):
        console.print(f"  {letter(i)} = {escape(r.label)}: {escape(primary_kind(r))}, "
                      f"{escape(str(r.path))}"
                      + (" (metrics recomputed)" if r.recomputed else ""))
    if len(result.runs) > 1:
        console.print("  B − A (C − A, …): the run minus A, the reference, in the row's unit "
                      "(angles in degrees); %: of |A|")
    console.print(f"wrote {escape(str(result.markdown))}, {escape(str(result.html))}, "
                  f"{len(result.figures)} figure{'' if len(result.figures) == 1 else 's'} "
                  f"in {escape(str(result.out))}")
