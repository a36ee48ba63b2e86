"""The paper's claims (``data/claims.toml``) tested against a batch's results table.

:func:`load_claims` reads and validates the claims file (unknown key, unknown metric,
relation or scenario: a one-line :class:`~scorpio.errors.ConfigError` naming the file and
the key). :func:`evaluate_claims` reduces each side of each test to its values over the
seeds — median and spread (min–max: with 3 seeds an inter-quartile range says nothing
more) — and computes the test's verdict from those numbers; a claim holds when all its
tests hold. Nothing here knows which claims *should* hold: a claim that fails is
reported as not reproduced, with its numbers (``docs/claims.md``).

The results table is the one :func:`scorpio.pipeline.batch.engine.run_batch` returns: one row
per run with ``scenario``, ``variant``, ``seed``, ``status`` and ``m.<metric>``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.config import Field, load_toml, validate
from scorpio.data import data_path
from scorpio.errors import ConfigError
from scorpio.pipeline import metrics as M

#: The shipped claims file.
DEFAULT_CLAIMS = data_path("claims.toml")

#: Relations comparing two sides (medians over seeds).
TWO_SIDED = ("less", "greater", "similar")
#: Relations comparing one side's median with a stated value.
THRESHOLD = ("below", "above")
#: Relations on every seed of one side.
PER_SEED = ("all_false", "any_true", "all_defined")
RELATIONS = TWO_SIDED + THRESHOLD + PER_SEED + ("any",)
#: ``less`` / ``greater``: values closer than this fraction of the larger magnitude are a
#: tie, which does not hold (two peak currents both saturated at the driver's 40 A limit
#: are not "lower" by a rounding difference). Overridable per test (``tolerance``).
TIE_TOLERANCE = 0.01

_CLAIM = {
    "id": Field(str),
    "claim": Field(str),
    "source": Field(str, default=""),
    "tests": Field(list),
}
_TEST = {
    "scenario": Field(str),
    "metric": Field(str),
    "relation": Field(str, choices=RELATIONS),
    "a": Field((str, dict)),
    "b": Field((str, dict), default=None),
    "band": Field(float, default=None, min=0.0, max=10.0),
    "factor": Field(float, default=None, min=1.0),
    "tolerance": Field(float, default=None, min=0.0, max=1.0),
    "value": Field(float, default=None),
    "any": Field(list, default=None),
    "when_saturated": Field(str, default=None),
}
_SIDE = {"variant": Field(str), "scenario": Field(str, default=None)}


# --------------------------------------------------------------------------------------
# The claims file
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Side:
    """One side of a test: a variant of the paper batch on a scenario.

    Attributes
    ----------
    variant : str
        ``anc``, ``pid``, ``lqr`` or an ablation variant (``anc_no_cog``, …).
    scenario : str
        Scenario name.
    """

    variant: str
    scenario: str

    def name(self, scenario: str | None = None) -> str:
        """``variant``, or ``variant@scenario`` when it differs from ``scenario``."""
        return self.variant if self.scenario == scenario else f"{self.variant}@{self.scenario}"


@dataclass(frozen=True)
class Test:
    """One test of a claim (see the header of ``data/claims.toml``).

    Attributes
    ----------
    scenario : str
        Scenario of side ``a`` (and of ``b`` unless it names its own).
    metric : str
        Metric name (``docs/metrics.md``; per-event names such as ``payload2_rebound``).
    relation : str
        One of :data:`RELATIONS`.
    a : Side
        The side tested (the left-hand side of the relation).
    b : Side or None
        The side compared with (two-sided relations only).
    band : float or None
        Relative band of ``similar``.
    factor : float or None
        Factor of ``less`` / ``greater`` (default 1).
    tolerance : float or None
        Relative tie tolerance of ``less`` / ``greater`` (default :data:`TIE_TOLERANCE`).
    value : float or None
        Threshold of ``below`` / ``above``, in the metric's unit.
    any : tuple of Test
        The alternatives of ``any``.
    when_saturated : str or None
        A ``*peak_current`` test only: the saturation-robust metric (``initial_rms_current``,
        ``initial_charge``) that decides, with the same relation, when both sides are
        *saturated* (their ``time_at_limit`` median is > 0: both peaks are the drivers'
        limit, a tie that says nothing about the controllers).
    """

    scenario: str
    metric: str
    relation: str
    a: Side
    b: Side | None = None
    band: float | None = None
    factor: float | None = None
    tolerance: float | None = None
    value: float | None = None
    any: tuple[Test, ...] = ()
    when_saturated: str | None = None


@dataclass(frozen=True)
class Claim:
    """One claim of the paper: its words, where the paper makes it, and its tests."""

    id: str
    claim: str
    source: str
    tests: tuple[Test, ...]


def _side(raw: Any, scenario: str, where: str, src: str) -> Side:
    if isinstance(raw, str):
        if not raw:
            raise ConfigError(f"{src}: key '{where}': expected a variant name, got ''")
        return Side(raw, scenario)
    v = validate(raw, _SIDE, src, prefix=f"{where}.")
    return Side(v["variant"], v["scenario"] or scenario)


def _check_scenario(name: str, where: str, src: str) -> None:
    from scorpio.pipeline.sim import scenario as scenario_mod
    try:
        scenario_mod.find(name)
    except ConfigError as exc:
        raise ConfigError(f"{src}: key '{where}': {exc}") from None


def _test(raw: Any, where: str, src: str, parent: Test | None = None) -> Test:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{src}: key '{where}': expected a table, got {raw!r}")
    raw = dict(raw)
    if parent is not None:  # an alternative of `any`: inherits scenario and side a
        raw.setdefault("scenario", parent.scenario)
        raw.setdefault("a", {"variant": parent.a.variant, "scenario": parent.a.scenario})
    t = validate(raw, _TEST, src, prefix=f"{where}.")
    _check_scenario(t["scenario"], f"{where}.scenario", src)
    info = M.metric_info(t["metric"])
    if info is None:
        raise ConfigError(f"{src}: key '{where}.metric': unknown metric {t['metric']!r} "
                          "(the names of docs/metrics.md, optionally <kind><n>_-prefixed)")
    rel = t["relation"]
    a = _side(t["a"], t["scenario"], f"{where}.a", src)
    b = None if t["b"] is None else _side(t["b"], t["scenario"], f"{where}.b", src)
    for s, key in ((a, "a"), (b, "b")):
        if s is not None and s.scenario != t["scenario"]:
            _check_scenario(s.scenario, f"{where}.{key}.scenario", src)
    if rel in TWO_SIDED and b is None:
        raise ConfigError(f"{src}: key '{where}.b': missing, relation {rel!r} compares two sides")
    if rel not in TWO_SIDED and b is not None:
        raise ConfigError(f"{src}: key '{where}.b': relation {rel!r} takes one side only")
    if rel == "similar" and t["band"] is None:
        raise ConfigError(f"{src}: key '{where}.band': missing, 'similar' needs a relative band")
    if rel != "similar" and t["band"] is not None:
        raise ConfigError(f"{src}: key '{where}.band': only for relation 'similar'")
    if rel in THRESHOLD and t["value"] is None:
        raise ConfigError(f"{src}: key '{where}.value': missing, {rel!r} needs a threshold")
    if rel not in THRESHOLD and t["value"] is not None:
        raise ConfigError(f"{src}: key '{where}.value': only for relations 'below', 'above'")
    for key in ("factor", "tolerance"):
        if t[key] is not None and rel not in ("less", "greater"):
            raise ConfigError(f"{src}: key '{where}.{key}': only for relations 'less', "
                              "'greater'")
    if rel in ("all_false", "any_true") and info.unit != "bool":
        raise ConfigError(f"{src}: key '{where}.metric': relation {rel!r} needs a true/false "
                          f"metric (e.g. 'fell'), got {t['metric']!r}")
    if rel in TWO_SIDED + THRESHOLD and info.unit == "bool":
        raise ConfigError(f"{src}: key '{where}.relation': {rel!r} compares numbers; "
                          f"{t['metric']!r} is true/false (use all_false / any_true)")
    ws = t["when_saturated"]
    if ws is not None:
        if not t["metric"].endswith("peak_current") or rel not in TWO_SIDED:
            raise ConfigError(f"{src}: key '{where}.when_saturated': only for a two-sided "
                              "test of a peak_current metric")
        if M.metric_info(ws) is None:
            raise ConfigError(f"{src}: key '{where}.when_saturated': unknown metric {ws!r}")
    test = Test(scenario=t["scenario"], metric=t["metric"], relation=rel, a=a, b=b,
                band=t["band"], factor=t["factor"], tolerance=t["tolerance"],
                value=t["value"], when_saturated=ws)
    if rel == "any":
        alts = t["any"]
        if not alts:
            raise ConfigError(f"{src}: key '{where}.any': missing, relation 'any' needs at "
                              "least one [[...any]] test")
        test = replace(test, any=tuple(_test(x, f"{where}.any[{i}]", src, parent=test)
                                       for i, x in enumerate(alts)))
    elif t["any"] is not None:
        raise ConfigError(f"{src}: key '{where}.any': only for relation 'any'")
    return test


def load_claims(path: str | Path | None = None) -> list[Claim]:
    """Read and validate a claims file.

    Parameters
    ----------
    path : str or Path, optional
        The claims file (default: the shipped ``data/claims.toml``).

    Returns
    -------
    list of Claim
        In file order.

    Raises
    ------
    scorpio.errors.ConfigError
        The file cannot be read, or a key is unknown, missing or wrong (unknown metric,
        relation, scenario; a band without ``similar`` …); the message names the file and
        the key (``claims.toml: key 'claim[2].tests[0].metric': unknown metric ...``).
    """
    p = Path(path) if path is not None else DEFAULT_CLAIMS
    src = str(p)
    raw = load_toml(p)
    for key in raw:
        if key != "claim":
            raise ConfigError(f"{src}: unknown key '{key}' (allowed: claim)")
    items = raw.get("claim")
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{src}: key 'claim': expected one or more [[claim]] tables")
    claims: list[Claim] = []
    seen: set[str] = set()
    for i, item in enumerate(items):
        c = validate(item, _CLAIM, src, prefix=f"claim[{i}].")
        if c["id"] in seen:
            raise ConfigError(f"{src}: key 'claim[{i}].id': duplicate id {c['id']!r}")
        seen.add(c["id"])
        if not c["tests"]:
            raise ConfigError(f"{src}: key 'claim[{i}].tests': expected at least one test")
        tests = tuple(_test(t, f"claim[{i}].tests[{j}]", src) for j, t in enumerate(c["tests"]))
        claims.append(Claim(id=c["id"], claim=" ".join(c["claim"].split()),
                            source=c["source"], tests=tests))
    return claims


# --------------------------------------------------------------------------------------
# Values of one side
# --------------------------------------------------------------------------------------

def _value(v: Any) -> float | bool | None:
    """A results-table cell as a number or bool; None for missing / NaN."""
    if v is None or v is pd.NA:
        return None
    if isinstance(v, bool):
        return v
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


class ResultsIndex:
    """A results table grouped by (scenario, variant), for many look-ups.

    Parameters
    ----------
    results : pandas.DataFrame
        The batch results (``scenario``, ``variant``, ``seed``, ``status``, ``m.<metric>``).
    """

    def __init__(self, results: pd.DataFrame) -> None:
        self.results = results
        self.groups: dict[tuple[str, str], tuple[pd.DataFrame, int]] = {}
        if not len(results):
            return
        status = (results["status"] if "status" in results.columns
                  else pd.Series("complete", index=results.index))
        for (scen, var), g in results.groupby(["scenario", "variant"], sort=False):
            ok = g[status.loc[g.index] == "complete"].sort_values("seed")
            self.groups[(str(scen), str(var))] = (ok, len(g) - len(ok))

    def column(self, side: Side, metric: str) -> tuple[dict[int, Any], int]:
        """``({seed: raw value}, failed runs)`` of one side (complete runs only)."""
        ok, failed = self.groups.get((side.scenario, side.variant), (None, 0))
        if ok is None:
            return {}, failed
        col = f"m.{metric}"
        seeds = [int(x) for x in ok["seed"]]
        vals = list(ok[col]) if col in ok.columns else [None] * len(seeds)
        return dict(zip(seeds, vals, strict=True)), failed


def _index(results: pd.DataFrame | ResultsIndex) -> ResultsIndex:
    return results if isinstance(results, ResultsIndex) else ResultsIndex(results)


def side_values(results: pd.DataFrame | ResultsIndex, side: Side,
                metric: str) -> dict[str, Any]:
    """The values of ``metric`` over the seeds of one side, and their summary.

    Parameters
    ----------
    results : pandas.DataFrame or ResultsIndex
        The batch results (``scenario``, ``variant``, ``seed``, ``status``, ``m.<metric>``).
    side : Side
        Variant and scenario.
    metric : str
        Metric name.

    Returns
    -------
    dict
        ``variant``, ``scenario``, ``values`` (``{seed: value or None}``, complete runs
        only), ``runs`` (complete runs), ``failed`` (other runs), ``n`` (defined values),
        and for numbers ``median``, ``min``, ``max`` (None without values); for true/false
        metrics ``true`` (count). ``text`` is the cell shown in the tables.
    """
    info = M.metric_info(metric)
    is_bool = info is not None and info.unit == "bool"
    raw, failed = _index(results).column(side, metric)
    values: dict[int, Any] = {}
    for seed, r in raw.items():
        v = _value(r)
        values[seed] = bool(v) if is_bool and v is not None else v
    defined = [v for v in values.values() if v is not None]
    out: dict[str, Any] = {"variant": side.variant, "scenario": side.scenario,
                           "values": values, "runs": len(values), "failed": failed,
                           "n": len(defined)}
    if is_bool:
        out["true"] = sum(bool(v) for v in defined)
    else:
        nums = sorted(float(v) for v in defined)
        med = float(pd.Series(nums).median()) if nums else None
        out.update(median=med, min=nums[0] if nums else None, max=nums[-1] if nums else None)
        out["text"] = ""  # filled below; here for the key order of claims.json
        if metric.endswith("peak_current"):
            sat = saturation(results, side, metric)
            out["saturated"] = sat is not None
            if sat is not None:
                out["time_at_limit"] = sat
    out["text"] = side_text(out, metric)
    return out


def side_text(s: Mapping[str, Any], metric: str, display: bool = False) -> str:
    """The cell of one side in a table: ``median [min–max]``, saturation, failed runs.

    Parameters
    ----------
    s : dict
        A side, as :func:`side_values` returns it.
    metric : str
        Its metric.
    display : bool
        In the unit a person reads (angles in degrees,
        :func:`scorpio.pipeline.metrics.display_unit`) instead of the metric's SI unit
        (``text`` of :func:`side_values`, kept in ``claims.json``).

    Returns
    -------
    str
        ``0.0773 [0.0766–0.0779]``, ``40 (all 3) saturated (35 ms at the limit)``,
        ``0/3 fell``, ``–`` without values; `` (1 failed)`` appended for failed runs.
    """
    if "true" in s:
        text = f"{s['true']}/{s['n']} {metric}" if s["n"] else "–"
    else:
        f = M.display_unit(metric)[1] if display else 1.0
        scaled = {**s, **{k: None if s.get(k) is None else s[k] * f
                          for k in ("median", "min", "max")}}
        text = _fmt_stats(scaled)
        if s.get("saturated"):
            text += f" saturated ({1000 * s['time_at_limit']:.0f} ms at the limit)"
    if s["failed"]:
        text += f" ({s['failed']} failed)"
    return text


def saturation(results: pd.DataFrame | ResultsIndex, side: Side,
               metric: str) -> float | None:
    """The median ``time_at_limit``, s, of a side whose ``peak_current`` is saturated.

    Parameters
    ----------
    results : pandas.DataFrame or ResultsIndex
        The batch results.
    side : Side
        Variant and scenario.
    metric : str
        A ``peak_current`` metric (``payload2_peak_current``: the same window's
        ``payload2_time_at_limit`` is read).

    Returns
    -------
    float or None
        The median time at the current limit over the seeds, s, when it is > 0 (the side
        is *saturated*: its peak current is the drivers' limit); None otherwise or when
        the results have no ``time_at_limit``.
    """
    name = metric[: -len("peak_current")] + "time_at_limit"
    raw, _ = _index(results).column(side, name)
    nums = sorted(float(v) for v in (_value(x) for x in raw.values()) if v is not None)
    if not nums:
        return None
    med = float(pd.Series(nums).median())
    return med if med > 0.0 else None


def _fmt(v: float | None) -> str:
    if v is None:
        return "–"
    if float(v).is_integer() and abs(v) < 1e6:
        return str(int(v))
    return f"{v:.3g}"


def _fmt_stats(s: Mapping[str, Any]) -> str:
    """``median [min–max]`` (or just the value for one seed); ``–`` without values."""
    if not s["n"]:
        return "–"
    med = _fmt(s["median"])
    if s["n"] == 1 or _fmt(s["min"]) == _fmt(s["max"]):
        return med + ("" if s["n"] == 1 else f" (all {s['n']})")
    return f"{med} [{_fmt(s['min'])}–{_fmt(s['max'])}]"


# --------------------------------------------------------------------------------------
# Verdicts
# --------------------------------------------------------------------------------------

def _tie(a: float, b: float, tolerance: float | None) -> bool:
    tol = TIE_TOLERANCE if tolerance is None else tolerance
    return abs(a - b) <= tol * max(abs(a), abs(b))


def _compare(rel: str, a: float, b: float, t: Test) -> bool:
    f = t.factor or 1.0
    if rel == "less":
        return a < b / f and not _tie(a, b / f, t.tolerance)
    if rel == "greater":
        return a > f * b and not _tie(a, f * b, t.tolerance)
    if rel == "similar":
        return abs(a - b) <= float(t.band) * abs(b)
    if rel == "below":
        return a < float(t.value)
    if rel == "above":
        return a > float(t.value)
    raise ValueError(rel)


def _fields(t: Test | Mapping[str, Any]) -> dict[str, Any]:
    """What :func:`describe` needs, from a :class:`Test` or an :func:`evaluate_test` result."""
    if isinstance(t, Test):
        return {"relation": t.relation, "metric": t.metric, "a": t.a.name(t.scenario),
                "b": t.b.name(t.scenario) if t.b is not None else "", "factor": t.factor,
                "band": t.band, "value": t.value, "any": [_fields(x) for x in t.any]}
    a, b = t["a"], t.get("b")
    return {"relation": t["relation"], "metric": t["metric"],
            "a": Side(a["variant"], a["scenario"]).name(t["scenario"]),
            "b": Side(b["variant"], b["scenario"]).name(t["scenario"]) if b else "",
            "factor": t.get("factor"), "band": t.get("band"), "value": t.get("value"),
            "any": [_fields(x) for x in t.get("any") or ()]}


def _threshold(value: float, metric: str, display: bool) -> str:
    """A threshold with its unit: ``0.005 rad`` (SI) or ``0.286 deg`` (display)."""
    if not display:
        info = M.metric_info(metric)
        return f"{value:g} {info.unit if info else ''}"
    unit, f = M.display_unit(metric)
    return f"{value:g} {unit}" if f == 1.0 else f"{_fmt(value * f)} {unit}"


def describe(t: Test | Mapping[str, Any], display: bool = False) -> str:
    """The test in words, e.g. ``anc < pid`` or ``anc ≈ anc@mode_switch (±25 %)``.

    Parameters
    ----------
    t : Test or dict
        A test, or its result (:func:`evaluate_test`).
    display : bool
        A threshold in the unit a person reads (``anc < 0.286 deg``) instead of the
        metric's SI unit (``anc < 0.005 rad``, the ``test`` of :func:`evaluate_test`).
    """
    return _describe(_fields(t), display)


def _describe(t: Mapping[str, Any], display: bool) -> str:
    a, b = t["a"], t["b"]
    f = t["factor"] or 1.0
    fx = "" if f == 1.0 else f"{f:g} × "
    rel = t["relation"]
    if rel == "less":
        return f"{fx}{a} < {b}"
    if rel == "greater":
        return f"{a} > {fx}{b}"
    if rel == "similar":
        return f"{a} ≈ {b} (±{100 * float(t['band']):g} % of {b})"
    if rel == "below":
        return f"{a} < {_threshold(t['value'], t['metric'], display)}"
    if rel == "above":
        return f"{a} > {_threshold(t['value'], t['metric'], display)}"
    if rel == "all_false":
        return f"{a}: {t['metric']} on no seed"
    if rel == "any_true":
        return f"{a}: {t['metric']} on some seed"
    if rel == "all_defined":
        return f"{a}: {t['metric']} defined on every seed"
    return f"{a}: any of (" + "; ".join(_phrase(x, display) for x in t["any"]) + ")"


def _phrase(t: Mapping[str, Any], display: bool) -> str:
    """An alternative of ``any`` without its side: ``fell on some seed``, ``v > 0.1 m/s``."""
    text = _describe(t, display)
    if t["relation"] in PER_SEED or t["relation"] == "any":
        return f"{text.split(': ', 1)[1]}" if t["relation"] != "any" else text
    return f"{t['metric']} {text.split(' ', 1)[1]}"


def _num(v: float, f: float) -> str:
    return _fmt(v * f)


def detail(r: Mapping[str, Any], display: bool = False) -> str:
    """The numbers a test's verdict was computed from, in words.

    Parameters
    ----------
    r : dict
        A test result (:func:`evaluate_test`).
    display : bool
        In the unit a person reads (angles in degrees) instead of the metric's SI unit
        (the ``detail`` of :func:`evaluate_test`, kept in ``claims.json``).

    Returns
    -------
    str
        E.g. ``0.0773 < 0.134`` (``4.43 < 7.68`` in degrees), ``1/3 seeds fell``,
        ``both saturated (…): decided by initial_rms_current: 13.5 < 13.7``.
    """
    rel, a, b = r["relation"], r["a"], r.get("b")
    f = M.display_unit(r["metric"])[1] if display else 1.0
    if rel == "any":
        mark = {"holds": "✓", "fails": "✗", "undefined": "?"}
        return "; ".join(f"{x['metric']}: {detail(x, display)} {mark[x['verdict']]}"
                         for x in r["any"])
    if rel in PER_SEED:
        vals = list(a["values"].values())
        if not vals:
            return "no runs"
        if rel == "all_defined":
            return f"defined on {sum(v is not None for v in vals)}/{len(vals)} seeds"
        known = [v for v in vals if v is not None]
        return f"{sum(bool(v) for v in known)}/{len(known)} seeds {r['metric']}"
    if rel in THRESHOLD:
        if a["median"] is None:
            return f"{a['variant']}: no values"
        op = "<" if rel == "below" else ">"
        value = f"{r['value']:g}" if f == 1.0 else _num(r["value"], f)
        return f"{_num(a['median'], f)} {op} {value}"
    if r.get("decided_by") is not None:
        return (f"both saturated ({1000 * a['time_at_limit']:.0f} ms, "
                f"{1000 * b['time_at_limit']:.0f} ms at the limit): decided by "
                f"{r['decided_by']['metric']}: {detail(r['decided_by'], display)}")
    if a["median"] is None or b is None or b["median"] is None:
        return "no values for " + " and ".join(
            s["variant"] for s in (a, b) if s is None or s["median"] is None)
    fac = r.get("factor") or 1.0
    op = {"less": "<", "greater": ">", "similar": "≈"}[rel]
    rhs = _num(b["median"], f) if fac == 1.0 else f"{fac:g} × {_num(b['median'], f)}"
    if rel == "less" and fac != 1.0:
        rhs = f"{_num(b['median'], f)} / {fac:g}"
    extra = ""
    bb = b["median"] / fac if rel == "less" else fac * b["median"]
    if rel in ("less", "greater") and _tie(a["median"], bb, r.get("tolerance")):
        tol = TIE_TOLERANCE if r.get("tolerance") is None else r["tolerance"]
        extra = f" (a tie: within {100 * tol:g} %)"
        if a.get("saturated") and b.get("saturated"):
            extra = " (both saturated at the drivers' limit: a tie)"
    if rel == "similar":
        d = abs(a["median"] - b["median"]) / abs(b["median"]) if b["median"] else math.inf
        extra = f" (differ by {100 * d:.0f} %, band {100 * float(r['band']):g} %)"
    return f"{_num(a['median'], f)} {op} {rhs}{extra}"


def evaluate_test(results: pd.DataFrame | ResultsIndex, t: Test) -> dict[str, Any]:
    """Compute one test's verdict from the metric values.

    Parameters
    ----------
    results : pandas.DataFrame or ResultsIndex
        The batch results.
    t : Test
        The test.

    Returns
    -------
    dict
        ``scenario``, ``metric``, ``relation``, ``test`` (in words), ``a`` and ``b`` (as
        :func:`side_values`), the parameters (``band``, ``factor``, ``value``), ``holds``
        (bool), ``verdict`` (``holds`` / ``fails`` / ``undefined``: a side without values,
        which counts as not holding), ``detail`` (the numbers compared), ``seeds_agree``
        (two-sided: on how many seeds, paired by seed, the relation holds, ``k/n``) and
        for ``any`` the alternatives' results.
    """
    results = _index(results)
    out: dict[str, Any] = {"scenario": t.scenario, "metric": t.metric, "relation": t.relation,
                           "test": describe(t), "band": t.band, "factor": t.factor,
                           "tolerance": t.tolerance, "value": t.value, "seeds_agree": None,
                           "saturated": False}
    a = side_values(results, t.a, t.metric)
    b = side_values(results, t.b, t.metric) if t.b is not None else None
    out["a"], out["b"] = a, b
    if t.relation != "any":
        out["detail"] = ""  # filled at the end; here for the key order of claims.json
    holds: bool | None
    if t.relation == "any":
        alts = [evaluate_test(results, x) for x in t.any]
        out["any"] = alts
        out["detail"] = ""  # filled at the end; here for the key order of claims.json
        defined = [x for x in alts if x["verdict"] != "undefined"]
        holds = any(x["holds"] for x in alts) if defined else None
    elif t.relation in PER_SEED:
        vals = list(a["values"].values())
        if not vals:
            holds = None
        elif t.relation == "all_defined":
            holds = sum(v is not None for v in vals) == len(vals)
        else:
            known = [v for v in vals if v is not None]
            k = sum(bool(v) for v in known)
            holds = None if not known else (k == 0 if t.relation == "all_false" else k > 0)
    elif t.relation in THRESHOLD:
        holds = None if a["median"] is None else _compare(t.relation, a["median"], 0.0, t)
    elif (t.when_saturated and b is not None and a.get("saturated") and b.get("saturated")):
        # both peaks are the drivers' limit: the saturation-robust metric decides
        alt = evaluate_test(results, replace(t, metric=t.when_saturated, when_saturated=None))
        holds = None if alt["verdict"] == "undefined" else alt["holds"]
        out["saturated"] = True
        out["seeds_agree"] = alt["seeds_agree"]
        out["decided_by"] = alt
    elif a["median"] is None or b is None or b["median"] is None:
        holds = None
    else:
        holds = _compare(t.relation, a["median"], b["median"], t)
        pairs = [(a["values"][s], b["values"][s]) for s in a["values"]
                 if s in b["values"] and a["values"][s] is not None
                 and b["values"][s] is not None]
        if pairs:
            k = sum(_compare(t.relation, float(x), float(y), t) for x, y in pairs)
            out["seeds_agree"] = f"{k}/{len(pairs)}"
    out["holds"] = bool(holds)
    out["verdict"] = "undefined" if holds is None else ("holds" if holds else "fails")
    out["detail"] = detail(out)
    return out


def _substitute(t: Test, subs: Mapping[str, str]) -> Test:
    def side(s: Side | None) -> Side | None:
        return None if s is None else Side(subs.get(s.variant, s.variant), s.scenario)

    return replace(t, a=side(t.a), b=side(t.b), any=tuple(_substitute(x, subs) for x in t.any))


def claim_variants(claim: Claim) -> set[str]:
    """Every variant a claim's tests name."""
    out: set[str] = set()

    def walk(t: Test) -> None:
        out.add(t.a.variant)
        if t.b is not None:
            out.add(t.b.variant)
        for x in t.any:
            walk(x)

    for t in claim.tests:
        walk(t)
    return out


def evaluate_claims(results: pd.DataFrame | ResultsIndex, claims_file: str | Path | None = None, *,
                    claims: Sequence[Claim] | None = None,
                    substitute: Mapping[str, str] | None = None) -> list[dict[str, Any]]:
    """Test every claim against a results table.

    Parameters
    ----------
    results : pandas.DataFrame or ResultsIndex
        One row per run: ``scenario``, ``variant``, ``seed``, ``status``, ``m.<metric>``
        (what :func:`scorpio.pipeline.batch.engine.run_batch` returns). Runs whose status is not
        ``complete`` are left out (and counted as ``failed`` on their side).
    claims_file : str or Path, optional
        The claims file (default ``data/claims.toml``).
    claims : sequence of Claim, optional
        Already loaded claims (instead of ``claims_file``).
    substitute : mapping, optional
        Replace variants before testing, e.g. ``{"anc": "anc_no_cog"}``: the claim tested
        with an ablated ANC (the ablation table).

    Returns
    -------
    list of dict
        One per claim, in file order: ``id``, ``claim``, ``source``, ``metric`` (the
        metrics tested, comma-separated), ``anc`` and ``pid`` (``{metric: summary}``: the
        ``anc`` and ``pid`` variants on each test's scenario, as :func:`side_values`;
        ``metric@scenario`` keys if a metric is tested on two scenarios), ``holds``
        (every test holds), ``verdict`` (``reproduced`` / ``not reproduced``) and
        ``tests`` (:func:`evaluate_test` of each).
    """
    if claims is None:
        claims = load_claims(claims_file)
    results = _index(results)
    out = []
    for c in claims:
        tests = [t if not substitute else _substitute(t, substitute) for t in c.tests]
        results_t = [evaluate_test(results, t) for t in tests]
        metrics = list(dict.fromkeys(t.metric for t in c.tests))
        pairs = list(dict.fromkeys((t.metric, t.scenario) for t in c.tests))
        clash = {m for m, _ in pairs if sum(1 for mm, _ in pairs if mm == m) > 1}
        cols: dict[str, dict] = {"anc": {}, "pid": {}}
        for m, scen in pairs:
            key = f"{m}@{scen}" if m in clash else m
            for v in cols:
                cols[v][key] = side_values(results, Side(v, scen), m)
        holds = all(r["holds"] for r in results_t)
        out.append({"id": c.id, "claim": c.claim, "source": c.source,
                    "metric": ", ".join(metrics), "anc": cols["anc"], "pid": cols["pid"],
                    "holds": holds, "verdict": "reproduced" if holds else "not reproduced",
                    "tests": results_t})
    return out
