"""What a reanalysis writes: ``reanalysis.parquet``, ``metrics.json``, ``report.md`` and
the figures, in one directory replaced atomically."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.errors import ConfigError
from scorpio.pipeline.output import atomic_dir, markdown_table
from scorpio.pipeline.reanalysis.analyse import Reanalysis


def _figures(out: pd.DataFrame, tmp: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    step = max(1, len(out) // 20000)
    d = out.iloc[::step]
    t = d["t"].to_numpy()
    deg = 180 / math.pi

    def overlay(name: str, height: float, ylabel: str, lines: tuple) -> str:
        """One figure of the present columns of ``lines`` (column, label, style), in deg."""
        fig, ax = plt.subplots(figsize=(9, height))
        for col, label, kw in lines:
            if col in d:
                ax.plot(t, d[col].to_numpy() * deg, label=label, **kw)
        ax.set_xlabel("t, s")
        ax.set_ylabel(ylabel)
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(tmp / name, dpi=110)
        plt.close(fig)
        return name

    return [
        overlay("pitch.png", 4, "pitch, deg", (
            ("theta_acc", "accelerometer only", {"alpha": 0.35, "lw": 0.6}),
            ("theta_off", "offline", {"lw": 1.2}),
            ("ctl_theta_hat", "online", {"ls": "--", "lw": 1.0}),
            ("theta", "truth", {"ls": ":", "lw": 1.0}),
            ("ref_pitch", "device Pitch", {"marker": ".", "ls": "none"}))),
        overlay("theta_o.png", 3.5, "balance offset, deg", (
            ("theta_o_off", "offline θ_o", {"lw": 1.2}),
            ("ctl_theta_o", "online θ_o", {"ls": "--"}),
            ("theta_eq", "truth θ_eq", {"ls": ":"}),
            ("batch_offset", "batch offset", {"ls": "-.", "lw": 0.8}))),
    ]


def _fmt(x: Any, scale: float = 1.0, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x * scale:.3g}{unit}"


def _report_markdown(res: Reanalysis, figs: list[str]) -> str:
    m = res.metrics
    ch = m["choices"]
    lines = [f"# Reanalysis of `{ch['log']}`", "",
             f"- kind: {ch['kind']}" + (" (the project's own log)" if ch["project_log"] else ""),
             f"- signal map: {ch['signal_map']}, DBC: {ch['dbc']}",
             f"- parameters: {ch['parameters']}", f"- u_I for the CoG identification: "
             f"{ch['u_I']}", f"- Kalman: {m['kalman'].get('method')}"]
    lines += [f"- {n}" for n in ch["notes"]]
    if m.get("partial"):
        lines.append(f"- **partial log**: {m['read'].get('broke_at')}")
    rows = [["comparison", "n", "RMS", "max abs", "bias", "bit-exact"]]
    rows += [[k, v["n"], f"{v['rms']:.3g}", f"{v['max_abs']:.3g}", f"{v['bias']:.3g}",
              "yes" if v["exact"] else "no"]
             for k, v in m.items() if "_vs_" in k and isinstance(v, dict) and v.get("n")]
    lines += ["", markdown_table(rows, align="lrrrrl")]
    b = m["batch_offset"]
    lines += ["", f"Batch offset: {_fmt(b['median'], 180 / math.pi, '°')} "
              f"({b['formula']}; {b['samples']} samples)"
              + (", truth θ_eq over the same samples "
                 f"{_fmt(b.get('theta_eq_mean_over_S'), 180 / math.pi, '°')}"
                 if b.get("theta_eq_mean_over_S") is not None else "") + "."]
    if "identified_offset_end" in m:
        e = m["identified_offset_end"]
        lines.append("Identified θ_o over the last 2 s: "
                     f"{_fmt(e['theta_o_off'], 180 / math.pi, '°')}"
                     f" vs θ_eq {_fmt(e['theta_eq'], 180 / math.pi, '°')}.")
    lines.append("")
    lines += [f"![{f}]({f})" for f in figs]
    return "\n".join(lines) + "\n"


def write_outputs(res: Reanalysis, out: str | Path) -> Path:
    """Write ``reanalysis.parquet``, ``metrics.json``, ``report.md`` and figures into
    ``out``, atomically: a temporary directory beside it takes the name at the end
    (:func:`scorpio.pipeline.output.atomic_dir`: an interruption leaves the previous
    ``out``, or nothing, under the final name)."""
    from scorpio.pipeline.sim.rundir import write_json

    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the output directory ({exc.strerror})") \
            from None
    with atomic_dir(out, command="reanalyze") as tmp:
        res.frame.to_parquet(tmp / "reanalysis.parquet", index=False)
        figs = _figures(res.frame, tmp)
        (tmp / "report.md").write_text(_report_markdown(res, figs))
        write_json(tmp / "metrics.json", res.metrics)
    return out
