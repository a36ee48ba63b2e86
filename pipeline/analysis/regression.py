"""Metric regression checks against a committed baseline (``scorpio check``).

Baseline files (``data/baselines/*.json``) have this versioned format::

    {
      "format": "scorpio-baseline", "version": 1,
      "batch": "ci", "batch_spec_hash": "<hash of the batch spec>",
      "code_version": "<code/FMU version the values were computed with>",
      "created": "<UTC time>",
      "runs": {
        "<run label>": {
          "status": "complete",
          "metrics": {
            "<metric>": {"value": 0.0123, "direction": "lower", "abs_tol": 0.001,
                         "rel_tol": 0.05},
            "fell": {"value": false, "direction": "equal"}
          }
        }
      }
    }

Runs are keyed by their **label** (``push_150N/anc/s0``), not their run id: the run id
includes the code version by design (it decides what ``--resume`` may skip), while a
regression check compares one configuration across code versions.

A metric regresses when it moves in its bad direction by more than its tolerance,
``max(abs_tol, rel_tol * |baseline|)``; a ``direction = "equal"`` metric regresses on
any change. Moves in the good direction beyond tolerance are reported as improvements,
a hint to update the baseline with ``--update-baseline``. Tolerances come from
``data/baselines/tolerances.toml``, directions from ``docs/metrics.md``'s table
(:data:`scorpio.pipeline.metrics.METRICS`).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.config import Field, load_toml, validate
from scorpio.data import data_path
from scorpio.errors import ConfigError
from scorpio.pipeline import metrics as M
from scorpio.pipeline.output import (
    markdown_table,
    to_jsonable,
    write_json_atomic,
    write_text_atomic,
)

FORMAT, VERSION = "scorpio-baseline", 1
TOLERANCES = data_path("baselines", "tolerances.toml")


class CheckError(ConfigError):
    """The check itself could not be made (exit status 2)."""


@dataclass
class Comparison:
    """One metric of one run compared with its baseline."""

    label: str
    metric: str
    baseline: Any
    now: Any
    direction: str
    tolerance: float
    verdict: str  # "ok", "regression", "improvement"

    @property
    def moved(self) -> bool:
        if isinstance(self.baseline, float) and isinstance(self.now, float):
            return self.baseline != self.now
        return self.baseline != self.now

    @property
    def change(self) -> str:
        """``now − baseline`` in the metric's SI unit and in % of the baseline."""
        return self._change(1.0)

    def _change(self, factor: float) -> str:
        if _num(self.baseline) and _num(self.now):
            d = self.now - self.baseline
            rel = f" ({d / abs(self.baseline):+.1%})" if self.baseline else ""
            return f"{d * factor:+.4g}{rel}"
        return "changed" if self.moved else ""

    def shown(self) -> tuple[str, str, str, str, str]:
        """Baseline, now, change, tolerance and unit as a person reads them: angles in
        degrees (:func:`scorpio.pipeline.metrics.display`), the relative change as is.
        The comparison itself is made in SI units, as the baseline holds them."""
        unit, factor = M.display_unit(self.metric)
        numbers = _num(self.baseline) and _num(self.now)
        k = factor if numbers else 1.0
        return (_fmt(self.baseline * k if numbers else self.baseline),
                _fmt(self.now * k if numbers else self.now), self._change(factor),
                f"{self.tolerance * factor:.3g}", "" if unit == "?" else unit)


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_tolerances(path: Path = TOLERANCES) -> dict[str, dict]:
    """Per-metric ``{abs_tol, rel_tol, direction}`` with a ``default`` entry.

    Directions come from the metrics' own table (:data:`scorpio.pipeline.metrics.METRICS`);
    the file may only set ``direction = "ignore"``.
    """
    raw = load_toml(path)
    spec = {"direction": Field(str, default="", choices=("", "ignore")),
            "abs_tol": Field(float, default=0.0, min=0.0),
            "rel_tol": Field(float, default=0.0, min=0.0)}
    out = {}
    for name, entry in raw.items():
        out[name] = validate(entry, spec, str(path), prefix=f"{name}.")
    if "default" not in out:
        raise ConfigError(f"{path}: key 'default': missing, expected a [default] table")
    return out


def load_baseline(path: Path) -> dict:
    """Read and check a baseline file; problems are :class:`CheckError` (exit 2)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise CheckError(f"{p}: baseline file not found (create one with "
                         f"`scorpio check --update-baseline`)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckError(f"{p}: not a valid JSON baseline ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckError(f"{p}: key 'format': expected {FORMAT!r}")
    if data.get("version") != VERSION:
        raise CheckError(f"{p}: key 'version': expected {VERSION}, got {data.get('version')!r}")
    if not isinstance(data.get("runs"), dict):
        raise CheckError(f"{p}: key 'runs': expected a table of runs")
    _check_baseline_keys(p, data)
    return data


_BASELINE_KEYS = ("format", "version", "batch", "batch_spec_hash", "code_version", "created",
                  "runs")
_METRIC_KEYS = ("value", "direction", "abs_tol", "rel_tol")


def _check_baseline_keys(p: Path, data: dict) -> None:
    """Every key and value of a baseline that :func:`check_against_baseline` uses
    (one-line CheckError)."""
    def unknown(where: str, key: str, allowed: tuple) -> CheckError:
        return CheckError(f"{p}: unknown key '{where}{key}' (allowed: {', '.join(allowed)})")

    for key in data:
        if key not in _BASELINE_KEYS:
            raise unknown("", key, _BASELINE_KEYS)
    for label, entry in data["runs"].items():
        where = f"runs.{label}"
        if not isinstance(entry, dict):
            raise CheckError(f"{p}: key '{where}': expected a table, got {entry!r}")
        for key in entry:
            if key not in ("status", "metrics"):
                raise unknown(f"{where}.", key, ("metrics", "status"))
        if not isinstance(entry.get("status"), str):
            raise CheckError(f"{p}: key '{where}.status': expected a string, "
                             f"got {entry.get('status')!r}")
        if not isinstance(entry.get("metrics"), dict):
            raise CheckError(f"{p}: key '{where}.metrics': expected a table, "
                             f"got {entry.get('metrics')!r}")
        for metric, spec in entry["metrics"].items():
            w = f"{where}.metrics.{metric}"
            if not isinstance(spec, dict):
                raise CheckError(f"{p}: key '{w}': expected a table, got {spec!r}")
            for key in spec:
                if key not in _METRIC_KEYS:
                    raise unknown(f"{w}.", key, _METRIC_KEYS)
            if "value" not in spec:
                raise CheckError(f"{p}: key '{w}.value': missing")
            v = spec["value"]
            if v is not None and not isinstance(v, bool) and not _num(v):
                raise CheckError(f"{p}: key '{w}.value': expected a finite number, true/false "
                                 f"or null, got {v!r}")
            if spec.get("direction", "lower") not in ("lower", "higher", "equal"):
                raise CheckError(f"{p}: key '{w}.direction': expected 'lower', 'higher' or "
                                 f"'equal', got {spec.get('direction')!r}")
            for key in ("abs_tol", "rel_tol"):
                t = spec.get(key, 0.0)
                if not _num(t) or t < 0:
                    raise CheckError(f"{p}: key '{w}.{key}': expected a number >= 0, got {t!r}")


def _metric_columns(df: pd.DataFrame) -> list[str]:
    """The primary-event and whole-run metrics of a results table (not the per-event
    copies such as ``push1_*``: the primary event's are the same values or the main one)."""
    from scorpio.pipeline.metrics import METRICS

    return sorted(c[2:] for c in df.columns
                  if c.startswith("m.") and c[2:] in METRICS
                  and METRICS[c[2:]].direction in ("lower", "higher") and c[2:] != "fell")


def make_baseline(df: pd.DataFrame, batch: str, spec_hash: str, code_version: str,
                  tolerances: dict[str, dict]) -> dict:
    """A baseline from a results table (``--update-baseline``)."""
    runs = {}
    for _, row in df.sort_values("label").iterrows():
        metrics = {"fell": {"value": bool(row["fell"]) if row["fell"] is not None else None,
                            "direction": "equal"}}
        from scorpio.pipeline.metrics import METRICS

        for m in _metric_columns(df):
            tol = tolerances.get(m, tolerances["default"])
            if tol["direction"] == "ignore":
                continue
            v = row[f"m.{m}"]
            v = None if v is None or (isinstance(v, float) and math.isnan(v)) else v
            metrics[m] = {"value": v, "direction": METRICS[m].direction,
                          "abs_tol": tol["abs_tol"], "rel_tol": tol["rel_tol"]}
        runs[row["label"]] = {"status": row["status"], "metrics": metrics}
    return to_jsonable({
        "format": FORMAT, "version": VERSION, "batch": batch, "batch_spec_hash": spec_hash,
        "code_version": code_version,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "runs": runs})


def check_against_baseline(df: pd.DataFrame, baseline: dict, source: str = "baseline"
                           ) -> list[Comparison]:
    """Compare a results table with a baseline; missing runs are a :class:`CheckError`."""
    rows = {r["label"]: r for _, r in df.iterrows()}
    missing = sorted(set(baseline["runs"]) - set(rows))
    if missing:
        raise CheckError(f"{source}: {len(missing)} baseline run(s) missing from the results: "
                         f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    out = []
    for label, entry in sorted(baseline["runs"].items()):
        row = rows[label]
        if row["status"] != "complete":
            out.append(Comparison(label, "status", entry.get("status"), row["status"], "equal",
                                  0.0, "regression"))
        for m, spec in sorted(entry["metrics"].items()):
            col = "fell" if m == "fell" else f"m.{m}"
            now = row[col] if col in row else None
            if isinstance(now, float) and math.isnan(now):
                now = None
            if hasattr(now, "item"):
                now = now.item()
            out.append(_judge(label, m, spec, now))
    return out


def _judge(label: str, metric: str, spec: dict, now: Any) -> Comparison:
    base, direction = spec.get("value"), spec.get("direction", "lower")
    tol = 0.0
    if direction == "equal" or not (_num(base) and _num(now)):
        if isinstance(base, bool) or isinstance(now, bool) or direction == "equal":
            verdict = "ok" if base == now else "regression"
        elif base is None and now is None:
            verdict = "ok"
        else:
            # a metric that became undefined (or defined) is a change the user must see
            verdict = "regression" if now is None else "improvement"
        return Comparison(label, metric, base, now, direction, tol, verdict)
    tol = max(float(spec.get("abs_tol", 0.0)), float(spec.get("rel_tol", 0.0)) * abs(base))
    worse = now - base if direction == "lower" else base - now
    verdict = "regression" if worse > tol else "improvement" if -worse > tol else "ok"
    return Comparison(label, metric, base, now, direction, tol, verdict)


def write_junit(path: Path, comps: list[Comparison], suite: str) -> None:
    """JUnit XML: one test case per run × metric, failures for regressions."""
    failures = sum(c.verdict == "regression" for c in comps)
    root = ET.Element("testsuites", name="scorpio check", tests=str(len(comps)),
                      failures=str(failures))
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(comps)),
                       failures=str(failures), errors="0", skipped="0")
    for c in comps:
        tc = ET.SubElement(ts, "testcase", classname=c.label, name=c.metric)
        if c.verdict == "regression":
            f = ET.SubElement(tc, "failure", message=f"{c.metric} regressed in {c.label}",
                              type="regression")
            f.text = (f"baseline {c.baseline!r}, now {c.now!r}, change {c.change}, "
                      f"tolerance {c.tolerance:.4g}, direction {c.direction}")
        elif c.verdict == "improvement":
            so = ET.SubElement(tc, "system-out")
            so.text = f"improved beyond tolerance: {c.baseline!r} -> {c.now!r} ({c.change})"
    write_text_atomic(Path(path), ET.tostring(root, encoding="unicode", xml_declaration=True),
                      parents=True)


def markdown_summary(comps: list[Comparison], batch: str) -> str:
    """A Markdown summary fit for a pull-request comment."""
    reg = [c for c in comps if c.verdict == "regression"]
    imp = [c for c in comps if c.verdict == "improvement"]
    moved = [c for c in comps if c.moved]
    head = "REGRESSION" if reg else "no regression"
    lines = [f"## scorpio check: {head}", "",
             f"Batch `{batch}`: {len(comps)} metric checks, {len(reg)} regressions, "
             f"{len(imp)} improvements beyond tolerance, {len(moved)} moved.", ""]
    if moved:
        rows = [["run", "metric", "unit", "baseline", "now", "change", "tolerance",
                 "verdict"]]
        for c in sorted(moved, key=lambda c: (c.verdict != "regression", c.label, c.metric)):
            *values, unit = c.shown()
            rows.append([c.label, c.metric, unit, *values, c.verdict])
        lines += markdown_table(rows, compact_rule=True).split("\n")
    if imp:
        lines += ["", "Improvements beyond tolerance: consider `scorpio check --update-baseline`."]
    return "\n".join(lines) + "\n"


def _fmt(v: Any) -> str:
    return f"{v:.5g}" if _num(v) else str(v)


def write_baseline(path: Path, baseline: dict) -> None:
    """Write a baseline file atomically."""
    write_json_atomic(Path(path), baseline, indent=1, sort_keys=True, parents=True)
