"""Batch summaries: a table per scenario × controller variant, and figures.

The summary's "success" is a run that completed and did not fall. Main metrics are
summarised by their median and interquartile range over the runs of each group.
``summary.csv`` keeps the metrics' SI units (radians); ``summary.md`` and the box plots
show them as a person reads them (angles in degrees, :func:`scorpio.pipeline.metrics.
display_unit`), the unit in each column head.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from scorpio.pipeline import metrics as M
from scorpio.pipeline.output import atomic_path, markdown_table, write_text_atomic

#: Metrics summarised per group, when present in the results (``m.`` columns).
MAIN_METRICS = ("peak_pitch_error", "peak_pitch_rate", "peak_current", "max_displacement",
                "rebound", "settling_time", "energy")


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (scenario, variant): runs, success rate, median and IQR of main metrics."""
    if df.empty:
        return pd.DataFrame(columns=["scenario", "variant", "runs", "success_rate"])
    d = df.copy()
    d["success"] = (d["status"] == "complete") & (d["fell"] != True)  # noqa: E712
    rows = []
    for (scen, var), g in d.groupby(["scenario", "variant"], sort=True):
        row = {"scenario": scen, "variant": var, "runs": len(g),
               "failed": int((g["status"] != "complete").sum()),
               "success_rate": float(g["success"].mean())}
        for m in MAIN_METRICS:
            col = f"m.{m}"
            if col in g:
                vals = pd.to_numeric(g[col], errors="coerce").dropna()
                if len(vals):
                    q1, med, q3 = np.percentile(vals, [25, 50, 75])
                    row[f"{m}_median"] = float(med)
                    row[f"{m}_iqr"] = float(q3 - q1)
        rows.append(row)
    return pd.DataFrame(rows)


def _column_unit(col: str) -> tuple[str, float] | None:
    """``(shown unit, factor)`` of a ``<metric>_median`` / ``<metric>_iqr`` column."""
    for suffix in ("_median", "_iqr"):
        if col.endswith(suffix) and M.metric_info(col[: -len(suffix)]) is not None:
            return M.display_unit(col[: -len(suffix)])
    return None


def _markdown(table: pd.DataFrame) -> str:
    """The summary as a Markdown table, metric columns in the shown unit (in the head)."""
    cols = list(table.columns)
    units = {c: _column_unit(c) for c in cols}
    head = [c if units[c] is None else f"{c} ({units[c][0]})" for c in cols]

    def cell(c: str, v: object) -> str:
        if not isinstance(v, float):
            return str(v)
        return f"{v * (units[c][1] if units[c] else 1.0):.4g}"

    rows = [head] + [[cell(c, r[c]) for c in cols] for _, r in table.iterrows()]
    return markdown_table(rows, compact_rule=True) + "\n"


def write_summary(out: Path, df: pd.DataFrame) -> pd.DataFrame:
    """Write ``summary.md``, ``summary.csv`` and ``figures/*.png`` into the batch directory."""
    out = Path(out)
    table = summarise(df)
    with atomic_path(out / "summary.csv") as tmp:
        table.to_csv(tmp, index=False)
    text = "# Batch summary\n\nSuccess: completed without a fall. Medians and IQR over " \
           "the runs of each scenario × controller, angles in degrees (`summary.csv` keeps " \
           "radians).\n\n" + _markdown(table)
    write_text_atomic(out / "summary.md", text)
    if not df.empty:
        _figures(out / "figures", df)
    return table


def _save(fig, path: Path, dpi: int = 110) -> None:
    with atomic_path(path, parents=True) as tmp:
        fig.savefig(tmp, dpi=dpi)


def _figures(folder: Path, df: pd.DataFrame) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = df.copy()
    d["group"] = d["scenario"] + "\n" + d["variant"]
    d["success"] = (d["status"] == "complete") & (d["fell"] != True)  # noqa: E712
    # one figure, a panel per main metric: one matplotlib figure costs ~0.3 s to save,
    # which would be a noticeable part of a short batch
    panels = []
    for m in MAIN_METRICS:
        col = f"m.{m}"
        if col not in d:
            continue
        factor = M.display_unit(m)[1]
        groups = [(g, factor * pd.to_numeric(x[col], errors="coerce").dropna().to_numpy())
                  for g, x in d.groupby("group", sort=True)]
        groups = [(g, v) for g, v in groups if len(v)]
        if groups:
            panels.append((m, groups))
    if panels:
        width = min(24, max(6, 0.6 * max(len(g) for _, g in panels)))
        fig, axes = plt.subplots(len(panels), 1, figsize=(width, 2.2 * len(panels)),
                                 squeeze=False)
        for ax, (m, groups) in zip(axes[:, 0], panels, strict=True):
            ax.boxplot([v for _, v in groups], tick_labels=[g for g, _ in groups])
            ax.set_ylabel(f"{m.replace('_', ' ')} [{M.display_unit(m)[0]}]")
            ax.tick_params(axis="x", labelsize=7)
            ax.grid(alpha=0.3)
        axes[0, 0].set_title("main metrics per scenario and controller (box: quartiles)")
        fig.tight_layout()
        _save(fig, folder / "box_metrics.png", dpi=72)
        plt.close(fig)
    for key, label, unit in (("set.push.0.peak", "push force", "N"),
                             ("set.payload.0.mass", "payload", "kg")):
        if key not in d:
            continue
        fig, ax = plt.subplots(figsize=(6, 4))
        x = pd.to_numeric(d[key], errors="coerce")
        for var, g in d.assign(_x=x).dropna(subset=["_x"]).groupby("variant", sort=True):
            bins = np.linspace(x.min(), x.max(), 7)
            idx = np.clip(np.digitize(g["_x"], bins) - 1, 0, len(bins) - 2)
            centers = 0.5 * (bins[:-1] + bins[1:])
            rate = [g["success"][idx == i].mean() if (idx == i).any() else np.nan
                    for i in range(len(centers))]
            ax.plot(centers, rate, marker="o", label=var)
        ax.set_xlabel(f"{label} [{unit}]")
        ax.set_ylabel("success rate [-]")
        ax.set_ylim(-0.05, 1.05)
        ax.legend()
        ax.grid(alpha=0.3)
        ax.set_title(f"success rate against {label}")
        fig.tight_layout()
        _save(fig, folder / f"success_vs_{label.replace(' ', '_')}.png")
        plt.close(fig)
