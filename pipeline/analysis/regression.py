"""Metric regression checks against a committed baseline (``scorpio check``).

Baseline files (``data/baselines/*.json``) have this versioned format::

    {
      "format": "scorpio-baseline", "version": 1,
      "batch": "ci", "batch_spec_hash": "<hash of the batch spec>",
      "code_version": "<code/FMU version the values were computed with>",
      "stack": {"scorpio": "0.1.0", "code_version": "...", "fmu_sha256": "...",
                "python": "3.11.7", "numpy": "...", "scipy": "...", "pandas": "...",
                "fmpy": "...", "compiler": "cc (Debian 12.2.0-14) 12.2.0"},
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
a hint to update the baseline with ``--update-baseline`` (given only when nothing
regressed). :func:`coverage` reports the metrics the code computes that the baseline
lacks and the entries it no longer computes; ``stack`` (optional, :func:`code_stack`)
records the code that wrote the baseline. What the tolerances cover:
``docs/regression.md``. Tolerances come from
``data/baselines/tolerances.toml``, directions from ``docs/metrics.md``'s table
(:data:`scorpio.pipeline.metrics.METRICS`).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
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
    verdict: str  # "ok", "regression", "improvement"; "missing", "stale" (coverage)

    @property
    def moved(self) -> bool:
        """A compared value that is not the baseline's (missing / stale are not moves)."""
        return self.verdict not in ("missing", "stale") and self.baseline != self.now

    def text(self) -> str:
        """The comparison in words with units as a person reads them (angles in degrees,
        :func:`scorpio.pipeline.metrics.display_unit`): for JUnit and Markdown."""
        b, n, ch, tol, unit = self.shown()
        u = f" {unit}" if unit and unit != "-" else ""
        if self.verdict == "missing":
            return (f"{self.metric} = {n}{u} is computed but not in the baseline "
                    "(regenerate it: scorpio check --update-baseline)")
        if self.verdict == "stale":
            return f"{self.metric} is in the baseline ({b}{u}) but no longer computed"
        if self.direction == "equal":
            return f"baseline {b}, now {n} (must be equal)"
        if not (_num(self.baseline) and _num(self.now)):  # became undefined, or defined
            return (f"baseline {b}{u if _num(self.baseline) else ''}, now "
                    f"{n}{u if _num(self.now) else ''} (no longer defined: the run did not "
                    f"settle, or fell)" if self.now is None else
                    f"baseline {b}, now {n}{u} (defined now)")
        number, _, rel = ch.partition(" ")
        return (f"baseline {b}{u}, now {n}{u}, change {number}{u}{' ' + rel if rel else ''}, "
                f"tolerance {tol}{u}, {self.direction} is better")

    def values_line(self) -> str:
        """``B UNIT -> N UNIT (CHANGE, tolerance T UNIT)`` for the terminal (the unit only
        beside numbers)."""
        b, n, ch, tol, unit = self.shown()
        u = f" {unit}" if unit else ""
        if not (_num(self.baseline) and _num(self.now)):
            return (f"{b}{u if _num(self.baseline) else ''} -> "
                    f"{n}{u if _num(self.now) else ''}")
        return f"{b}{u} -> {n}{u} ({ch}, tolerance {tol}{u})"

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


_BASELINE_KEYS = ("format", "version", "batch", "batch_spec_hash", "code_version", "stack",
                  "created", "runs")
_METRIC_KEYS = ("value", "direction", "abs_tol", "rel_tol")


def _check_baseline_keys(p: Path, data: dict) -> None:
    """Every key and value of a baseline that :func:`check_against_baseline` uses
    (one-line CheckError)."""
    def unknown(where: str, key: str, allowed: tuple) -> CheckError:
        return CheckError(f"{p}: unknown key '{where}{key}' (allowed: {', '.join(allowed)})")

    for key in data:
        if key not in _BASELINE_KEYS:
            raise unknown("", key, _BASELINE_KEYS)
    stack = data.get("stack", {})
    if not isinstance(stack, dict) or not all(isinstance(v, str) for v in stack.values()):
        raise CheckError(f"{p}: key 'stack': expected a table of version strings, "
                         f"got {stack!r}")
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


def claim_metrics(path: Path | None = None) -> set[str]:
    """Every metric the paper's claims read (``data/claims.toml``): each test's metric,
    its ``when_saturated`` metric, the nested ``any`` / ``all`` tests' and ``time_at_limit`` (the
    saturation rule): the check must cover what the claims decide on."""
    from scorpio.pipeline.analysis.claims import load_claims

    names = {"time_at_limit"}
    todo = [t for c in load_claims(path) for t in c.tests]
    while todo:
        t = todo.pop()
        names.add(t.metric)
        if t.when_saturated:
            names.add(t.when_saturated)
        todo += list(t.nested)
    return names


def _tolerance_of(metric: str, tolerances: dict[str, dict]) -> dict:
    """A metric's tolerance entry; a per-event copy (``payload1_settling_time``) has its
    base metric's."""
    if metric in tolerances:
        return tolerances[metric]
    base = metric.split("_", 1)[1] if M.metric_info(metric) and metric not in M.METRICS \
        else metric
    return tolerances.get(base, tolerances["default"])


def checked_metrics(df: pd.DataFrame, tolerances: dict[str, dict] | None = None
                    ) -> list[str]:
    """The metrics ``scorpio check`` compares, of a results table: the primary-event and
    whole-run metrics with a direction (lower or higher is better), and the per-event
    copies the claims read (``payload2_speed_trend``, :func:`claim_metrics`); other
    per-event copies (``push1_*``) are the primary event's values or a window the claims
    do not use. ``fell`` is compared on its own (``direction = "equal"``); metrics whose
    tolerance says ``direction = "ignore"`` are left out."""
    tolerances = load_tolerances() if tolerances is None else tolerances
    claimed = claim_metrics()
    out = []
    for c in df.columns:
        name = c[2:]
        info = M.metric_info(name) if c.startswith("m.") else None
        if info is None or info.direction not in ("lower", "higher") or name == "fell":
            continue
        if name not in M.METRICS and name not in claimed:
            continue
        if _tolerance_of(name, tolerances)["direction"] == "ignore":
            continue
        out.append(name)
    return sorted(out)


def code_stack(info: dict) -> dict[str, str]:
    """What the values of a baseline depend on: the package version, the code hash the
    batch engine computes for ``--resume`` (:func:`scorpio.pipeline.batch.spec.code_version`,
    of the FMU and every source), the FMU's hash, and the numeric stack's versions
    (Python, numpy, scipy, pandas, fmpy, the C compiler that built the FMU)."""
    import platform
    import subprocess
    from importlib.metadata import PackageNotFoundError, version

    import scorpio
    from scorpio.fmu.build import find_compiler

    out = {"scorpio": scorpio.__version__, "code_version": str(info.get("code_version")),
           "fmu_sha256": str(info.get("fmu_sha256", ""))[:16],
           "python": platform.python_version()}
    for dist in ("numpy", "scipy", "pandas", "fmpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:  # pragma: no cover - all are dependencies
            out[dist] = "absent"
    try:
        cc = find_compiler()
        text = subprocess.run([cc, "--version"], capture_output=True, text=True,
                              timeout=30).stdout
        out["compiler"] = (text.splitlines() or ["?"])[0].strip()
    except Exception as exc:  # noqa: BLE001 - a record, not a build: say what it was
        out["compiler"] = f"unknown ({type(exc).__name__})"
    return out


def stack_differences(baseline: dict, now: dict[str, str]) -> list[str]:
    """``["numpy 2.3.0 -> 2.4.6", ...]``: what differs between the code that wrote a
    baseline (its ``stack``, :func:`code_stack`) and the running code; a baseline written
    before the record was kept is compared by its ``code_version`` alone, and says so."""
    then = baseline.get("stack")
    if not isinstance(then, dict):
        old = str(baseline.get("code_version"))
        diff = [f"code_version {old} -> {now['code_version']}"] \
            if old != now["code_version"] else []
        return [*diff, "the baseline records no package or numeric-stack versions"]
    return [f"{k} {then.get(k, '?')} -> {v}" for k, v in now.items() if then.get(k) != v]


def make_baseline(df: pd.DataFrame, batch: str, spec_hash: str,
                  stack: dict[str, str] | str, tolerances: dict[str, dict]) -> dict:
    """A baseline from a results table (``--update-baseline``), with the record of the
    code that wrote it (``stack``: :func:`code_stack`; a plain code version string
    writes no record, as baselines before it)."""
    runs = {}
    names = checked_metrics(df, tolerances)
    for _, row in df.sort_values("label").iterrows():
        metrics = {"fell": {"value": bool(row["fell"]) if row["fell"] is not None else None,
                            "direction": "equal"}}
        for m in names:
            tol = _tolerance_of(m, tolerances)
            v = row[f"m.{m}"]
            v = None if v is None or (isinstance(v, float) and math.isnan(v)) else v
            metrics[m] = {"value": v, "direction": M.metric_info(m).direction,
                          "abs_tol": tol["abs_tol"], "rel_tol": tol["rel_tol"]}
        runs[row["label"]] = {"status": row["status"], "metrics": metrics}
    return to_jsonable({
        "format": FORMAT, "version": VERSION, "batch": batch, "batch_spec_hash": spec_hash,
        "code_version": stack["code_version"] if isinstance(stack, dict) else stack,
        **({"stack": stack} if isinstance(stack, dict) else {}),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "runs": runs})


@dataclass
class Coverage:
    """What the baseline and the code disagree on, besides values: ``missing`` (label,
    metric) the code computes and the baseline lacks (runs of the results the baseline
    has not: metric ``*``), ``stale`` (label, metric) the baseline holds and the code no
    longer produces."""

    missing: list[tuple[str, str]]
    stale: list[tuple[str, str]]

    def lines(self) -> list[str]:
        """One line each, at most 10 names: for the terminal, JUnit and Markdown."""
        out = []
        for what, items in (("in the code, not in the baseline", self.missing),
                            ("in the baseline, no longer computed", self.stale)):
            if items:
                metrics = sorted({m for _, m in items})
                out.append(f"{len(items)} metric(s) {what}: {', '.join(metrics[:10])}"
                           f"{' ...' if len(metrics) > 10 else ''}")
        return out


def coverage(df: pd.DataFrame, baseline: dict, tolerances: dict[str, dict] | None = None
             ) -> Coverage:
    """Compare the metrics a results table holds with the ones a baseline checks."""
    names = set(checked_metrics(df, tolerances))
    missing, stale = [], []
    for label in sorted(df["label"]):
        entry = baseline["runs"].get(label)
        if entry is None:
            missing.append((label, "*"))
            continue
        have = set(entry["metrics"])
        missing += [(label, m) for m in sorted(names - have)]
        stale += [(label, m) for m in sorted(have - names - {"fell"})]
    return Coverage(missing, stale)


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
            if col not in row:
                continue  # no longer computed: reported by coverage(), not as a value
            now = row[col]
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


def coverage_comparisons(cov: Coverage, df: pd.DataFrame, baseline: dict
                         ) -> list[Comparison]:
    """The coverage findings as :class:`Comparison` rows (verdict ``missing`` or
    ``stale``), so the JUnit report and the Markdown summary list them with the values."""
    rows = {r["label"]: r for _, r in df.iterrows()}
    out = []
    for label, m in cov.missing:
        now = rows[label].get(f"m.{m}") if m != "*" else None
        now = None if isinstance(now, float) and math.isnan(now) else now
        info = M.metric_info(m)
        out.append(Comparison(label, m, None, now.item() if hasattr(now, "item") else now,
                              info.direction if info else "lower", 0.0, "missing"))
    for label, m in cov.stale:
        spec = baseline["runs"][label]["metrics"][m]
        out.append(Comparison(label, m, spec.get("value"), None,
                              spec.get("direction", "lower"), 0.0, "stale"))
    return out


def write_junit(path: Path, comps: list[Comparison], suite: str) -> None:
    """JUnit XML: one test case per run × metric, failures for regressions (the values
    with their units); metrics missing from the baseline or no longer computed are
    skipped test cases saying so (``--strict`` makes them fail the command)."""
    failures = sum(c.verdict == "regression" for c in comps)
    skipped = sum(c.verdict in ("missing", "stale") for c in comps)
    root = ET.Element("testsuites", name="scorpio check", tests=str(len(comps)),
                      failures=str(failures))
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(comps)),
                       failures=str(failures), errors="0", skipped=str(skipped))
    for c in comps:
        tc = ET.SubElement(ts, "testcase", classname=c.label, name=c.metric)
        if c.verdict == "regression":
            f = ET.SubElement(tc, "failure", message=f"{c.metric} regressed in {c.label}: "
                              f"{c.text()}", type="regression")
            f.text = c.text()
        elif c.verdict in ("missing", "stale"):
            ET.SubElement(tc, "skipped", message=c.text())
        elif c.verdict == "improvement":
            so = ET.SubElement(tc, "system-out")
            so.text = f"improved beyond tolerance: {c.text()}"
    write_text_atomic(Path(path), ET.tostring(root, encoding="unicode", xml_declaration=True),
                      parents=True)


def markdown_summary(comps: list[Comparison], batch: str, notes: list[str] = ()) -> str:
    """A Markdown summary fit for a pull-request comment: the counts, the moved metrics
    in their shown units, the coverage findings, ``notes`` (the code that wrote the
    baseline, when it differs). ``--update-baseline`` is suggested only when nothing
    regressed: a regression is fixed in the code, not accepted into the baseline."""
    reg = [c for c in comps if c.verdict == "regression"]
    imp = [c for c in comps if c.verdict == "improvement"]
    gaps = [c for c in comps if c.verdict in ("missing", "stale")]
    checked = [c for c in comps if c.verdict not in ("missing", "stale")]
    moved = [c for c in comps if c.moved]
    head = "REGRESSION" if reg else "no regression"
    lines = [f"## scorpio check: {head}", "",
             f"Batch `{batch}`: {len(checked)} metric checks, {len(reg)} regressions, "
             f"{len(imp)} improvements beyond tolerance, {len(moved)} moved, "
             f"{sum(c.verdict == 'missing' for c in gaps)} missing from the baseline, "
             f"{sum(c.verdict == 'stale' for c in gaps)} no longer computed.", ""]
    lines += [f"- {n}" for n in notes] + ([""] if notes else [])
    if moved:
        rows = [["run", "metric", "unit", "baseline", "now", "change", "tolerance",
                 "verdict"]]
        for c in sorted(moved, key=lambda c: (c.verdict != "regression", c.label, c.metric)):
            *values, unit = c.shown()
            rows.append([c.label, c.metric, unit, *values, c.verdict])
        lines += markdown_table(rows, compact_rule=True).split("\n")
    if reg:
        lines += ["", "Regressions: " + "; ".join(f"`{c.label}` {c.metric}: {c.text()}"
                                                   for c in reg[:20])
                  + (" ..." if len(reg) > 20 else "")]
    if gaps:
        lines += ["", "Baseline coverage: " + "; ".join(
            f"`{c.label}` {c.text()}" for c in gaps[:10]) + (" ..." if len(gaps) > 10 else "")]
    if (imp or gaps) and not reg:
        lines += ["", "The baseline is out of date and nothing regressed: regenerate it with "
                  "`scorpio check --update-baseline`."]
    return "\n".join(lines) + "\n"


#: the terminal table's columns under each metric line: (header, width), right-aligned;
#: 4 + 12 + 12 + 22 + 10 + 12 + 5 gaps = 77 columns, so a CI log or an 80-column terminal
#: shows every number whole (a wider cell makes its line longer, never cuts it)
_TERM_COLUMNS = (("baseline", 12), ("now", 12), ("change", 22), ("tolerance", 10),
                 ("verdict", 12))


def terminal_lines(comps: list[Comparison]) -> list[str]:
    """The moved metrics as an 80-column text table: each run's label on its own line,
    then per metric its name and shown unit on one line and its numbers on the next
    (baseline, now, change, tolerance in that unit; angles in degrees), regressions
    first. Returns ``[]`` when nothing moved."""
    moved = sorted((c for c in comps if c.moved),
                   key=lambda c: (c.verdict != "regression", c.label, c.metric))
    if not moved:
        return []
    head = "    " + " ".join(f"{h:>{w}}" for h, w in _TERM_COLUMNS)
    out = ["run", "  metric [unit]", head]
    label = None
    for c in moved:
        if c.label != label:
            label = c.label
            out.append(label)
        b, n, ch, tol, unit = c.shown()
        out.append(f"  {c.metric}" + (f" [{unit}]" if unit else ""))
        cells = (b, n, ch, tol, c.verdict.upper() if c.verdict == "regression" else c.verdict)
        out.append("    " + " ".join(f"{v:>{w}}" for v, (_, w)
                                     in zip(cells, _TERM_COLUMNS, strict=True)))
    return out


def _fmt(v: Any) -> str:
    return f"{v:.5g}" if _num(v) else str(v)


def write_baseline(path: Path, baseline: dict) -> None:
    """Write a baseline file atomically."""
    write_json_atomic(Path(path), baseline, indent=1, sort_keys=True, parents=True)


# --------------------------------------------------------------------------------------
# The check as a whole (``scorpio check``; the command line only prints its result)
# --------------------------------------------------------------------------------------

def with_overrides(spec: Any, sets: Sequence[str]) -> Any:
    """A batch spec with ``[TARGET:]KEY=VALUE`` assignments applied to its runs (labels
    kept).

    TARGET is a controller or a variant of the batch; without it an assignment applies to
    every run. A target that names no run of the batch, or a key that names no parameter
    of a run it applies to, is a one-line error (exit 2, :func:`check_set_keys`): a
    mistyped ``anx:`` must never leave every run unchanged and pass the check.
    """
    from scorpio.config import check_choice, check_set_keys, parse_assignment
    from scorpio.pipeline.batch.spec import RunSpec
    from scorpio.pipeline.sim.runner import set_prefixes

    targets = tuple(dict.fromkeys([*(r.controller for r in spec.runs),
                                   *(r.variant for r in spec.runs)]))
    parsed = []
    for s in sets:
        target = None
        if ":" in s.split("=", 1)[0]:
            target, s = s.split(":", 1)
            check_choice(target.strip(), targets, "controller or variant",
                         f"--set {target}:{s.split('=', 1)[0].strip()}")
            target = target.strip()
        key, value = parse_assignment(s)
        parsed.append((target, key, value))
    for target, key, value in parsed:
        ctls = tuple(dict.fromkeys(r.controller for r in spec.runs
                                   if target is None or target in (r.controller, r.variant)))
        bad = []
        for c in ctls:
            try:
                check_set_keys({key: value}, set_prefixes(c), target=target or "")
            except ConfigError as exc:
                bad.append((c, exc))
        if bad and target is None and len(bad) < len(ctls):
            good = [c for c in ctls if c not in {b for b, _ in bad}]
            raise ConfigError(
                f"--set {key}: a parameter of {', '.join(good)} only, not of "
                f"{', '.join(b for b, _ in bad)}: limit it with a prefix, e.g. --set "
                f"{good[0]}:{key}=VALUE (prefixes: {', '.join(targets)})")
        if bad:
            raise bad[0][1]
    runs = []
    for r in spec.runs:
        extra = {k: v for t, k, v in parsed if t is None or t in (r.controller, r.variant)}
        runs.append(RunSpec(r.label, r.scenario, r.controller, r.variant, r.seed,
                            {**r.overrides, **extra}))
    return dataclasses.replace(spec, runs=tuple(runs))


@dataclass
class CheckResult:
    """What :func:`check` found (or, with ``update_baseline``, wrote).

    Attributes
    ----------
    batch : str
        The batch's name.
    baseline : Path
        The baseline file compared with (or written).
    results : pandas.DataFrame
        The batch's results table (:func:`scorpio.pipeline.batch.engine.run_batch`).
    comparisons : list of Comparison
        One per run and metric, with the coverage's ``missing`` / ``stale`` entries.
    coverage : Coverage or None
        What the baseline and the code disagree on besides values (None when written).
    stack : list of str
        How the code that wrote the baseline differs from this one.
    baseline_data : dict or None
        The baseline read (a check) or written (``update_baseline``).
    written : bool
        The baseline was written, not compared with.
    """

    batch: str
    baseline: Path
    results: pd.DataFrame
    comparisons: list[Comparison]
    coverage: Coverage | None
    stack: list[str]
    baseline_data: dict | None
    written: bool = False

    @property
    def checked(self) -> list[Comparison]:
        """The comparisons of values (not the coverage's missing or stale entries)."""
        return [c for c in self.comparisons if c.verdict not in ("missing", "stale")]

    @property
    def moved(self) -> list[Comparison]:
        """The values that moved at all."""
        return [c for c in self.comparisons if c.moved]

    @property
    def regressions(self) -> list[Comparison]:
        """The values that moved in their bad direction beyond tolerance."""
        return [c for c in self.comparisons if c.verdict == "regression"]

    @property
    def improvements(self) -> list[Comparison]:
        """The values that moved in their good direction beyond tolerance."""
        return [c for c in self.comparisons if c.verdict == "improvement"]

    @property
    def stale_baseline(self) -> bool:
        """The baseline does not match the code (what ``--strict`` fails on besides a
        regression): improvements beyond tolerance, metrics missing or stale."""
        cov = self.coverage
        return bool(self.improvements or (cov and (cov.missing or cov.stale)))

    @property
    def notes(self) -> list[str]:
        """The Markdown summary's notes: the code that wrote the baseline, if other."""
        base = self.baseline_data or {}
        return ([f"baseline written by other code ({base.get('created', '?')}): "
                 + ", ".join(self.stack)] if self.stack else [])

    def failed(self, strict: bool = False) -> bool:
        """The gate failed (exit 1): a regression, or with ``strict`` a stale baseline."""
        return bool(self.regressions or (strict and self.stale_baseline))


def check(batch: str | Path = "ci", baseline: str | Path | None = None, *,
          results: str | Path | None = None, junit: str | Path | None = None,
          markdown: str | Path | None = None, update_baseline: bool = False,
          sets: Sequence[str] = (), workers: int | None = None) -> CheckResult:
    """Run a batch (or read its results) and compare its metrics with a baseline.

    Parameters
    ----------
    batch : str or path
        A shipped batch name (``"ci"``) or a batch ``.toml`` file.
    baseline : path, optional
        Baseline JSON (default ``data/baselines/BATCH.json``).
    results : path, optional
        Batch directory: results already computed there are reused (``--resume``),
        missing ones run. Without it the batch runs in a temporary directory, removed.
    junit, markdown : path, optional
        Write a JUnit XML report / a Markdown summary (single files under the output
        policy, claimed before the batch runs).
    update_baseline : bool
        Write ``baseline`` from these results instead of comparing.
    sets : sequence of str
        ``[CONTROLLER:]KEY=VALUE`` overrides for the runs (:func:`with_overrides`).
    workers : int, optional
        Local worker processes.

    Returns
    -------
    CheckResult
        :meth:`CheckResult.failed` says whether the gate failed.

    Raises
    ------
    CheckError
        The check could not be made: a baseline of another batch, missing runs.
    scorpio.errors.ConfigError
        An unreadable file, a bad ``--set``, a refused output (each named).
    """
    import tempfile

    from scorpio.pipeline.batch import spec as batch_spec
    from scorpio.pipeline.batch.engine import run_batch
    from scorpio.pipeline.output import claim_file, output_file

    spec = batch_spec.load(batch)
    spec = with_overrides(spec, list(sets))
    baseline = Path(baseline) if baseline else (batch_spec.BATCH_DIR.parent / "baselines"
                                                / f"{spec.name}.json")
    base = None
    if not update_baseline:
        base = load_baseline(baseline)
        if base.get("batch") != spec.name or base.get("batch_spec_hash") != spec.spec_hash():
            raise CheckError(
                f"{baseline}: baseline of batch {base.get('batch')!r} "
                f"(spec {base.get('batch_spec_hash')}), not of {spec.name!r} "
                f"(spec {spec.spec_hash()}): choose the matching --baseline")
    # --junit / --markdown under the output policy for one file, claimed before the
    # batch runs: never a file scorpio did not write, a link, the baseline or a
    # path inside the results (or any run) directory
    reports = [p for p in (junit, markdown) if p is not None]
    claim = {"inputs": [baseline, spec.source if spec.source else None],
             "outputs": [results] if results is not None else []}
    for report in reports:
        claim_file(report, "check", **claim)
    if len(reports) == 2 and Path(junit).resolve() == Path(markdown).resolve():
        raise CheckError(f"{junit}: both --junit and --markdown; give two files")
    tmp = None
    if results is None:
        tmp = tempfile.TemporaryDirectory(prefix="scorpio-check-")
        results = Path(tmp.name) / spec.name
    results = Path(results)
    try:
        df = run_batch(spec, results, workers=workers, resume=True)
        info = json.loads((results / "batch.json").read_text())
    finally:
        if tmp is not None:
            tmp.cleanup()
    if update_baseline:
        tol = load_tolerances()
        new = make_baseline(df, spec.name, spec.spec_hash(), code_stack(info), tol)
        write_baseline(baseline, new)
        return CheckResult(spec.name, baseline, df, [], None, [], new, written=True)
    comps = check_against_baseline(df, base, str(baseline))
    cov = coverage(df, base)
    comps += coverage_comparisons(cov, df, base)
    stack = stack_differences(base, code_stack(info))
    res = CheckResult(spec.name, baseline, df, comps, cov, stack, base)
    if junit:
        with output_file(junit, "check", **claim) as tmp_junit:
            write_junit(tmp_junit, comps, spec.name)
    if markdown:
        with output_file(markdown, "check", **claim) as tmp_md:
            tmp_md.write_text(markdown_summary(comps, spec.name, res.notes),
                              encoding="utf-8")
    return res
