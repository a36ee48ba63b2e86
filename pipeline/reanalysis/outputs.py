"""What a reanalysis writes: ``reanalysis.parquet``, ``metrics.json``, ``report.md``,
``report.html`` and the figures, in one directory replaced atomically.

``report.md`` and ``report.html`` hold the same content, built once
(:func:`report_blocks`): the choices, the agreement tables, the batch and identified
balance offsets, the run's events, the notes, the partial-log warning and the figures
(embedded as base64 PNG in the HTML page, which is one self-contained file). Angles a
person reads are in degrees (rates in deg/s); ``metrics.json`` and
``reanalysis.parquet`` stay in radians. The figures have titles (what is plotted, the
log's name) and, for the project's own logs, a marker at each of the run's events
(:func:`event_markers`).
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

from scorpio.errors import ConfigError
from scorpio.pipeline.metrics import DEG_PER_RAD
from scorpio.pipeline.output import (
    EVENT_STYLE,
    atomic_dir,
    embedded_png,
    html_table,
    inline_html,
    markdown_table,
)
from scorpio.pipeline.reanalysis.analyse import Reanalysis
from scorpio.pipeline.reanalysis.source import release_memory
from scorpio.pipeline.sim.scenario import event_label

DEG = DEG_PER_RAD  # the one constant: scorpio.pipeline.metrics
#: the event marker lines (grey, dashed, behind the curves: as in ``scorpio compare``)
#: Ticks per row group of ``reanalysis.parquet``.
PARQUET_ROW_GROUP = 65536
#: the figures: file -> (height in inches, y label, curves (column, label, style))
FIGURES: dict[str, tuple[float, str, tuple]] = {
    "pitch.png": (4.0, "pitch, deg", (
        ("theta_acc", "accelerometer only", {"alpha": 0.35, "lw": 0.6}),
        ("theta_off", "offline", {"lw": 1.2}),
        ("ctl_theta_hat", "online", {"ls": "--", "lw": 1.0}),
        ("theta", "truth", {"ls": ":", "lw": 1.0}),
        ("ref_pitch", "device Pitch", {"marker": ".", "ls": "none"}))),
    "theta_o.png": (3.5, "balance offset, deg", (
        ("theta_o_off", "offline θ_o", {"lw": 1.2}),
        ("ctl_theta_o", "online θ_o", {"ls": "--"}),
        ("theta_eq", "truth θ_eq", {"ls": ":"}),
        ("batch_offset", "batch offset", {"ls": "-.", "lw": 0.8}))),
}


# ---------------------------------------------------------------------------- events


def _frame_span(res: Reanalysis) -> tuple[float, float] | None:
    t = res.frame["t"].to_numpy() if "t" in res.frame else []
    return (float(t[0]), float(t[-1])) if len(t) else None


def event_markers(res: Reanalysis) -> list[tuple[float, str]]:
    """The figures' event markers: (time on the frame's ``t`` axis in s, label) of each
    of the run's events (:attr:`Reanalysis.events`) inside the log's time span, in time
    order. Empty for a foreign log (no events) — and for events after the end of a log
    cut short (listed in the report, not drawn)."""
    span = _frame_span(res)
    if span is None:
        return []
    return [(float(ev["t"]), event_label(ev)) for ev in res.events
            if span[0] <= float(ev["t"]) <= span[1]]


def event_times(res: Reanalysis) -> list[float]:
    """The times (s, frame's ``t`` axis) of :func:`event_markers`."""
    return [t for t, _ in event_markers(res)]


# ---------------------------------------------------------------------------- figures


def _log_name(res: Reanalysis) -> str:
    return Path(str(res.metrics["choices"]["log"])).name


def figure_titles(res: Reanalysis) -> dict[str, str]:
    """Each figure's title: what is plotted (only the curves the log has, so that a
    foreign log's figure claims no online estimate) and the log's name."""
    f = res.frame

    def vs(base: str, others: tuple[tuple[str, str], ...], fallback: str) -> str:
        present = [label for col, label in others if col in f]
        return base + (" vs " + ", ".join(present) if present else fallback)

    name = _log_name(res)
    pitch_only = str(res.metrics["choices"].get("u_I", "")).startswith("none in the log")
    pitch = vs("Pitch: offline Kalman", (("ctl_theta_hat", "online estimate"),
                                         ("theta", "truth"), ("ref_pitch", "device pitch")),
               " and accelerometer only")
    offset = vs("Balance offset θ_o: offline CoG identification"
                + (" (pitch only)" if pitch_only else ""),
                (("ctl_theta_o", "online θ_o"), ("theta_eq", "truth θ_eq")),
                " and batch offset")
    return {"pitch.png": f"{pitch} — {name}", "theta_o.png": f"{offset} — {name}"}


def _figures(res: Reanalysis, tmp: Path) -> list[tuple[str, str]]:
    """Draw :data:`FIGURES` into ``tmp``; returns (file name, title) of each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = res.frame
    step = max(1, len(out) // 20000)  # enough points for a 9-inch figure
    d = out.iloc[::step]
    t = d["t"].to_numpy()
    titles = figure_titles(res)
    markers = event_markers(res)
    span = _frame_span(res)
    drawn = []
    for name, (height, ylabel, lines) in FIGURES.items():
        fig, ax = plt.subplots(figsize=(9, height))
        for col, label, kw in lines:
            if col in d:
                ax.plot(t, d[col].to_numpy() * DEG, label=label, **kw)
        if span is not None and span[1] > span[0]:
            ax.set_xlim(*span)
        # labels above the axes; one that would overlap the previous (7 pt text: about
        # 0.0075 of the 9-inch axes' width per character) goes one line higher
        x0, x1 = ax.get_xlim()
        last, width, level, top = -1.0, 0.0, 0, 0
        for tm, label in markers:
            ax.axvline(tm, **EVENT_STYLE)
            frac = (tm - x0) / ((x1 - x0) or 1.0)
            level = level + 1 if frac - last < width else 0
            last, width, top = frac, 0.0075 * len(label) + 0.01, max(top, level + 1)
            ax.annotate(label, xy=(tm, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, 2 + 9 * level), textcoords="offset points",
                        fontsize=7, color="0.3", va="bottom")
        ax.set_title(titles[name], fontsize=10, pad=6 + 9 * top)
        ax.set_xlabel("t, s")
        ax.set_ylabel(ylabel)
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(tmp / name, dpi=110)
        plt.close(fig)
        drawn.append((name, titles[name]))
    return drawn


# ---------------------------------------------------------------------------- report


def _fmt(x: Any, scale: float = 1.0, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x * scale:.3g}{unit}"


def _unit(comparison: str) -> str:
    """``deg/s`` for the rate comparisons (pitch rate, gyro bias), else ``deg``."""
    return "deg/s" if comparison.startswith(("omega_", "bias_")) else "deg"


def comparison_tables(res: Reanalysis) -> dict[str, list[list[Any]]]:
    """The agreement table of ``metrics.json`` (``A_vs_B``: RMS, max |A−B|, bias = mean
    A−B, in rad or rad/s) for a person: one table per unit, ``deg`` and ``deg/s``, the
    unit in the header. Rows: comparison, n, RMS, max abs, bias, bit-exact."""
    tables: dict[str, list[list[Any]]] = {}
    for k, v in res.metrics.items():
        if "_vs_" not in k or not isinstance(v, dict) or not v.get("n"):
            continue
        unit = _unit(k)
        rows = tables.setdefault(unit, [["comparison", "n", f"RMS, {unit}",
                                         f"max abs, {unit}", f"bias, {unit}",
                                         "bit-exact"]])
        rows.append([k, v["n"], _fmt(v["rms"], DEG), _fmt(v["max_abs"], DEG),
                     _fmt(v["bias"], DEG), "yes" if v["exact"] else "no"])
    return tables


def rejection_blocks(rej: dict[str, Any]) -> list[tuple]:
    """The report's section on the Kalman gate (``metrics["kalman"]["rejections"]``,
    :func:`scorpio.pipeline.reanalysis.replay.rejections`): one row per filter run with
    the rejected updates, their fraction of the ticks and the longest stretch."""
    th = rej["thresholds"]
    if not rej.get("gate"):
        return [("p", "The filter has no gate (`kalman.gate = 0`): no accelerometer "
                      "update is rejected.")]
    rows: list[list[Any]] = [["filter run", "rejected ticks", "of ticks",
                              "longest stretch, s", "ticks", "from t, s"]]
    for name in ("replayed", "offline"):
        st = rej.get(name)
        if st is None:
            continue
        rows.append([st["filter"], st["rejected"], f"{100 * st['fraction']:.1f} %",
                     f"{st['longest_s']:.3f}", st["longest_ticks"],
                     "–" if st["longest_start_s"] is None else f"{st['longest_start_s']:.3f}"])
    return [("p", f"Ticks on which the filter's {rej['gate']:g}-sigma gate de-weighted the "
                  "accelerometer pitch (its innovation was beyond the gate): there the "
                  "pitch follows the gyro. A warning is given above "
                  f"{100 * th['fraction']:g} % of the ticks (and over {th['total_s']:g} s "
                  f"of them) or for a stretch longer than {th['longest_s']:g} s "
                  "(docs/reanalysis.md)."),
            ("table", rows, "lrrrrr")]


def report_blocks(res: Reanalysis, figs: list[tuple[str, str]]) -> list[tuple]:
    """The report's content, rendered as ``report.md`` and ``report.html``: a list of
    ``("h1" | "h2" | "h3" | "p" | "warn", text)``, ``("ul", items)``,
    ``("table", rows, align)`` and ``("fig", file, title)``. Text may hold Markdown
    inline code (`` `x` ``) and bold (``**x**``)."""
    m = res.metrics
    ch = m["choices"]
    blocks: list[tuple] = [("h1", f"Reanalysis of `{ch['log']}`")]
    if m.get("partial"):
        blocks.append(("warn", f"**Partial log**: it breaks at {m['read'].get('broke_at')};"
                               " what was read before is reanalysed."))
    rej = m["kalman"].get("rejections") or {}
    for w in rej.get("warnings", ()):
        blocks.append(("warn", f"**Kalman gate**: {w} (section *Rejected accelerometer "
                               "updates*)."))
    for a in m.get("axes") or ():
        blocks.append(("warn", f"**Axis check**: {a['message']} (section *Axis and sign "
                               "check*)."))
    grid = m.get("grid") or {}
    items = [f"kind: {ch['kind']}" + (" (the project's own log)" if ch["project_log"]
                                      else ""),
             *([f"grid: {grid['period_s'] * 1e3:g} ms ({grid['from']})"] if grid else []),
             *([f"online controller: {ch['controller_replay']}"]
               if ch.get("controller_replay") else []),
             f"signal map: {ch['signal_map']}, DBC: {ch['dbc']}",
             f"parameters: {ch['parameters']}",
             f"u_I for the CoG identification: {ch['u_I']}",
             f"Kalman: {m['kalman'].get('method')}",
             f"events: {ch.get('events', 'none')}"]
    blocks += [("h2", "Choices"), ("ul", items)]
    if ch["notes"]:
        blocks += [("h2", "Notes"), ("ul", list(ch["notes"]))]
    blocks.append(("h2", "Agreement"))
    tables = comparison_tables(res)
    if tables:
        blocks.append(("p", "A_vs_B: RMS, max |A − B| and bias (mean of A − B) where both "
                            "are finite; angles in degrees, rates in deg/s "
                            "(`metrics.json` holds radians)."))
        for unit in ("deg", "deg/s"):
            if unit in tables:
                blocks.append(("table", tables[unit], "lrrrrl"))
    else:
        blocks.append(("p", "No comparison: the log has neither online estimates, truth "
                            "nor a reference attitude."))
    if rej:
        blocks += [("h2", "Rejected accelerometer updates")] + rejection_blocks(rej)
    if "axes" in m:
        blocks.append(("h2", "Axis and sign check"))
        if m["axes"]:
            rows = [["channel", "problem", "fix for the signal map", "evidence"]]
            rows += [[f"`{a['channel']}`", a["problem"], f"`{a['fix']}`", a["evidence"]]
                     for a in m["axes"]]
            blocks.append(("table", rows, "llll"))
        else:
            blocks.append(("p", "No finding: the integrated gyro follows the "
                                "accelerometer's pitch with the map's sign and unit, or the "
                                "log has too little motion to tell (docs/reanalysis.md)."))
    b = m["batch_offset"]
    blocks += [("h2", "Balance offset"),
               ("p", f"Batch offset: {_fmt(b['median'], DEG, '°')} "
                     f"({b['formula']}; {b['samples']} samples)"
                     + (", truth θ_eq over the same samples "
                        f"{_fmt(b.get('theta_eq_mean_over_S'), DEG, '°')}"
                        if b.get("theta_eq_mean_over_S") is not None else "") + ".")]
    if "identified_offset_end" in m:
        e = m["identified_offset_end"]
        blocks.append(("p", "Identified θ_o over the last 2 s: "
                            f"{_fmt(e['theta_o_off'], DEG, '°')}"
                            f" vs θ_eq {_fmt(e['theta_eq'], DEG, '°')}."))
    blocks.append(("h2", "Events"))
    if res.events:
        span = _frame_span(res)
        rows: list[list[Any]] = [["t, s", "event", "in the figures"]]
        for ev in res.events:
            t = float(ev["t"])
            inside = span is not None and span[0] <= t <= span[1]
            rows.append([f"{t:.3f}", event_label(ev),
                         "yes" if inside else "no: after the log's end"
                         if span is not None and t > span[1] else "no: before the log"])
        blocks.append(("table", rows, "rll"))
    else:
        origin = str(ch.get("events") or "none")
        blocks.append(("p", f"No event markers: {origin.split(': ', 1)[-1]}."
                       if origin.startswith("none") else
                       f"The run has no events ({origin}): no event markers."))
    blocks.append(("h2", "Figures"))
    for name, title in figs:
        blocks += [("h3", title), ("fig", name, title)]
    return blocks


def _markdown(blocks: list[tuple]) -> str:
    lines: list[str] = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            lines += ["#" * int(kind[1]) + " " + b[1], ""]
        elif kind in ("p", "warn"):
            lines += [b[1], ""]
        elif kind == "ul":
            lines += [f"- {x}" for x in b[1]] + [""]
        elif kind == "table":
            lines += [markdown_table(b[1], align=b[2]), ""]
        elif kind == "fig":
            lines += [f"![{b[2]}]({b[1]})", ""]
    return "\n".join(lines).rstrip("\n") + "\n"


_STYLE = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:0 1em}"
          "table{border-collapse:collapse;margin:0.5em 0}"
          "td,th{border:1px solid #ccc;padding:2px 6px}td{text-align:right}"
          "td:first-child{text-align:left}.warn{background:#fde;padding:0.4em}"
          "figure{margin:0.5em 0}img{max-width:100%}")


def _html(blocks: list[tuple], tmp: Path, title: str) -> str:
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>"]
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out.append(f"<{kind}>{inline_html(b[1])}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{inline_html(b[1])}</p>")
        elif kind == "warn":
            out.append(f'<p class="warn">{inline_html(b[1])}</p>')
        elif kind == "ul":
            out.append("<ul>" + "".join(f"<li>{inline_html(x)}</li>" for x in b[1]) + "</ul>")
        elif kind == "table":
            out.append(html_table(b[1]))
        elif kind == "fig":
            # the caption is the file name: the title is the heading above
            out.append(embedded_png(tmp / b[1], b[2], b[1]))
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _release_arrow() -> None:
    """Give pyarrow's memory pool's free pages back (mimalloc/jemalloc keep them): the
    figures drawn next come on top of them otherwise (~35 MiB of an hour's peak)."""
    import pyarrow as pa

    pa.default_memory_pool().release_unused()


def write_outputs(res: Reanalysis, out: str | Path) -> Path:
    """Write ``reanalysis.parquet``, ``metrics.json``, ``report.md``, ``report.html``
    and the figures into ``out``, atomically: a temporary directory beside it takes the
    name at the end (:func:`scorpio.pipeline.output.atomic_dir`: an interruption leaves
    the previous ``out``, or nothing, under the final name)."""
    from scorpio.pipeline.sim.rundir import write_json

    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the output directory ({exc.strerror})") \
            from None
    release_memory()  # what the analysis freed, before the writer's buffers come on top
    with atomic_dir(out, command="reanalyze") as tmp:
        # row groups of 65,536 ticks: the writer then holds one group's pages, not the
        # whole hour's (~60 MiB less at the peak); the same columns and values
        res.frame.to_parquet(tmp / "reanalysis.parquet", index=False,
                             row_group_size=PARQUET_ROW_GROUP)
        _release_arrow()  # the writer's pages, kept by pyarrow's pool, under the figures
        figs = _figures(res, tmp)
        blocks = report_blocks(res, figs)
        (tmp / "report.md").write_text(_markdown(blocks))
        (tmp / "report.html").write_text(
            _html(blocks, tmp, f"Reanalysis of {_log_name(res)}"))
        write_json(tmp / "metrics.json", res.metrics)
    return out
