"""``scorpio compare``: side-by-side metrics of run directories, with the paper's figures.

Reads each run directory (``docs/interfaces.md``: ``run.json``, ``timeseries.parquet``,
``metrics.json``; the metrics are recomputed when ``metrics.json`` is missing, empty,
lacks a metric of this version, or ``recompute`` is asked), then writes into the output directory:

* ``metrics.md`` — the runs and the metrics table (Markdown), with the figures linked;
* ``index.html`` — one self-contained page: the same tables and the figures embedded;
* ``metrics_table.json`` — ``{"runs": [...], "metrics": {label: {name: value}}}``;
* ``fig4a.png``, ``fig4b.png``, ``fig6.png``, ``fig8.png``
  (:mod:`scorpio.pipeline.analysis.figures`).

Every file is written under a temporary name and renamed, so a reader never sees half a
file. The best value of a row (by the metric's direction, ``docs/metrics.md``) is bold.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scorpio.pipeline import metrics as M
from scorpio.pipeline.output import claim_output, html_table, markdown_table, write_text_atomic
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


def table(runs: Sequence[RunData], include_events: bool = True) -> list[list[str]]:
    """The metrics table as rows of strings: header, then one row per metric.

    Columns: metric, unit, better (lower / higher / info), one per run. A best cell is
    wrapped in ``**`` (Markdown bold).
    """
    rows = [["metric", "unit", "better", *[r.label for r in runs]]]
    for name in metric_rows(runs, include_events):
        info = M.metric_info(name)
        values = [r.metrics.get(name) for r in runs]
        best = best_columns(name, values)
        cells = [f"**{fmt(v)}**" if i in best else fmt(v) for i, v in enumerate(values)]
        rows.append([name, info.unit if info else "?", info.direction if info else "?",
                     *cells])
    return rows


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
    claim_output(out, "compare", force=force, inputs=run_dirs)
    figures = write_figures(runs, out)

    rows = table(runs)
    runs_rows = runs_table(runs)
    md = ["# Run comparison", "", markdown_table(runs_rows), "",
          "## Metrics", "",
          "Definitions, units and directions: `docs/metrics.md`. Unprefixed metrics are "
          "those of each run's primary event; `<kind><n>_` rows are per event. "
          "The best value of a row is bold.", "",
          markdown_table(rows), "", "## Figures", ""]
    md += [f"![{name}]({path.name})\n\n*{FIGURES[name][0]}*\n" for name, path in
           figures.items()]
    md_path = out / "metrics.md"
    write_text_atomic(md_path, "\n".join(md))

    imgs = []
    for name, path in figures.items():
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        imgs.append(f'<figure><img alt="{name}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{html.escape(FIGURES[name][0])} ({path.name})"
                    "</figcaption></figure>")
    page = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            "<title>Scorpio ANC — run comparison</title>", f"<style>{_CSS}</style>",
            "</head><body>", "<h1>Run comparison</h1>", html_table(runs_rows),
            "<h2>Metrics</h2>",
            "<p>Definitions, units and directions: docs/metrics.md. Unprefixed metrics are "
            "those of each run's primary event; <code>&lt;kind&gt;&lt;n&gt;_</code> rows "
            "are per event. The best value of a row is bold.</p>",
            html_table(rows), "<h2>Figures</h2>", *imgs, "</body></html>"]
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


def print_table(result: CompareResult, include_events: bool = False,
                console: Any = None) -> None:
    """Print the metrics table in the terminal (rich), best values bold.

    Parameters
    ----------
    result : CompareResult
        What :func:`compare_runs` returned.
    include_events : bool
        Also the per-event (``<kind><n>_``) rows.
    console : rich.console.Console, optional
        Where to print (default: stdout).
    """
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = console or Console()
    rows = table(result.runs, include_events)
    head, *body = rows
    tab = Table(title="metrics (primary event and whole run)" if not include_events
                else "metrics", show_lines=False)
    for i, h in enumerate(head):
        # run labels are long (controller/scenario/seed): fold them rather than cut them
        tab.add_column(escape(h), justify="left" if i < 3 else "right",
                       no_wrap=i == 0, overflow="fold")
    for row in body:
        tab.add_row(*[f"[bold green]{escape(c[2:-2])}[/]" if c.startswith("**")
                      and c.endswith("**") and len(c) > 4 else escape(c) for c in row])
    console.print(tab)
    for r in result.runs:
        console.print(f"  {escape(r.label)}: {escape(primary_kind(r))}, {escape(str(r.path))}"
                      + (" (metrics recomputed)" if r.recomputed else ""))
    console.print(f"wrote {escape(str(result.markdown))}, {escape(str(result.html))}, "
                  f"{len(result.figures)} figures in {escape(str(result.out))}")
