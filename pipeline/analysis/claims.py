"""The paper's claims (``data/claims.toml``) tested against a batch's results table.

:func:`load_claims` reads and validates the claims file (unknown key, unknown metric,
relation or scenario: a one-line :class:`~scorpio.errors.ConfigError` naming the file and
the key). :func:`evaluate_claims` reduces each side of each test to its values over the
seeds — median and spread (min–max over the seeds) — and computes the test's verdict
from those numbers; a claim holds when all its tests hold. Nothing here knows which
claims *should* hold: a claim that fails is reported as not reproduced, with its numbers
(``docs/claims.md``).

A test may be *paired* ("significantly", C7, C9): the difference of the two sides seed by
seed (same seed, same noise and payload draws) must have a 95 % Student-t interval
(``scipy.stats.ttest_1samp``) that excludes zero and a mean larger than a stated practical
size. A named test (``[define.NAME]``, used by ``use = "NAME"``) is one definition applied
to several sides (C4, C8: the same hold test for the ANC and for the side it is compared
with). A claim whose sides come from a tuning study that has not converged
(:func:`scorpio.pipeline.tuning.convergence.load_convergence`) is *undecided*: the
verdict its tests would give is kept (``would_hold``), never reported as holds or fails.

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
#: Relations over nested tests (``[[...any]]`` / ``[[...all]]``) of one side.
NESTED = ("any", "all")
RELATIONS = TWO_SIDED + THRESHOLD + PER_SEED + NESTED
#: Confidence level of a paired test's interval.
CONFIDENCE = 0.95
#: ``less`` / ``greater``: values closer than this fraction of the larger magnitude are a
#: tie, which does not hold (two peak currents both saturated at the driver's 40 A limit
#: are not "lower" by a rounding difference). Overridable per test (``tolerance``).
TIE_TOLERANCE = 0.01

_CLAIM = {
    "id": Field(str),
    "claim": Field(str),
    "source": Field(str, default=""),
    "tests": Field(list),
    "front": Field(list, default=None),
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
    "all": Field(list, default=None),
    "when_saturated": Field(str, default=None),
    "paired": Field(bool, default=False),
    "practical": Field(float, default=None, min=0.0, max=10.0),
    "expect": Field(str, default="holds", choices=("holds", "fails")),
    "use": Field(str, default=None),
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
    nested : tuple of Test
        The nested tests of ``any`` (one must hold) or ``all`` (every one must hold).
    when_saturated : str or None
        A ``*peak_current`` test only: the saturation-robust metric (``initial_rms_current``,
        ``initial_charge``) that decides, with the same relation, when both sides are
        *saturated* (their ``time_at_limit`` median is > 0: both peaks are the drivers'
        limit, a tie that says nothing about the controllers).
    paired : bool
        ``less`` / ``greater`` only: decided by the paired difference over seeds
        (:func:`paired_difference`) instead of the medians: its 95 % t interval excludes
        zero and its mean exceeds ``practical``.
    practical : float or None
        The practical size of a paired test, relative to side b's mean.
    expect : str
        ``holds`` (default) or ``fails``: the test holds when its computed outcome is
        this (``fails``: "the PID does *not* hold the weight", with the same test as
        the ANC's).
    use : str or None
        The name of the ``[define.NAME]`` definition this test applies (C4, C8).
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
    nested: tuple[Test, ...] = ()
    when_saturated: str | None = None
    paired: bool = False
    practical: float | None = None
    expect: str = "holds"
    use: str | None = None


@dataclass(frozen=True)
class Claim:
    """One claim of the paper: its words, where the paper makes it, its tests, and the
    two tuning studies whose fronts it is also read on (``front``: ``(a, b)``, or None)."""

    id: str
    claim: str
    source: str
    tests: tuple[Test, ...]
    front: tuple[str, str] | None = None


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


def _resolve_use(raw: dict, where: str, src: str,
                 defines: Mapping[str, Any]) -> dict:
    """A test that ``use``s a ``[define.NAME]``: the definition, with the test's own keys
    (``a``, ``expect``, ``scenario``) put over it."""
    name = raw.get("use")
    if name is None:
        return raw
    if name not in defines:
        raise ConfigError(f"{src}: key '{where}.use': no [define.{name}] "
                          f"(defined: {', '.join(sorted(defines)) or 'none'})")
    allowed = {"use", "a", "expect", "scenario"}
    for k in raw:
        if k not in allowed:
            raise ConfigError(f"{src}: key '{where}.{k}': a test that uses [define.{name}] "
                              f"takes only {', '.join(sorted(allowed))}")
    base = {k: v for k, v in dict(defines[name]).items() if k != "doc"}
    return {**base, **raw}


def _test(raw: Any, where: str, src: str, parent: Test | None = None,
          defines: Mapping[str, Any] | None = None) -> Test:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{src}: key '{where}': expected a table, got {raw!r}")
    raw = _resolve_use(dict(raw), where, src, defines or {})
    if parent is not None:  # a nested test of `any` / `all`: inherits scenario and side a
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
    if t["paired"]:
        if rel not in ("less", "greater"):
            raise ConfigError(f"{src}: key '{where}.paired': only for relations 'less', "
                              "'greater'")
        if t["practical"] is None:
            raise ConfigError(f"{src}: key '{where}.practical': missing, a paired test "
                              "needs a practical size (relative to b's mean)")
        for key in ("factor", "tolerance"):
            if t[key] is not None:
                raise ConfigError(f"{src}: key '{where}.{key}': not with 'paired' (the "
                                  "interval and the practical size decide)")
    elif t["practical"] is not None:
        raise ConfigError(f"{src}: key '{where}.practical': only with 'paired = true'")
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
                value=t["value"], when_saturated=ws, paired=t["paired"],
                practical=t["practical"], expect=t["expect"], use=t["use"])
    for kind in NESTED:
        if rel == kind:
            alts = t[kind]
            if not alts:
                raise ConfigError(f"{src}: key '{where}.{kind}': missing, relation {kind!r} "
                                  f"needs at least one [[...{kind}]] test")
            test = replace(test, nested=tuple(
                _test(x, f"{where}.{kind}[{i}]", src, parent=test, defines=defines)
                for i, x in enumerate(alts)))
        elif t[kind] is not None:
            raise ConfigError(f"{src}: key '{where}.{kind}': only for relation {kind!r}")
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
        if key not in ("claim", "define"):
            raise ConfigError(f"{src}: unknown key '{key}' (allowed: claim, define)")
    defines = raw.get("define", {})
    if not isinstance(defines, Mapping) or not all(isinstance(v, Mapping)
                                                   for v in defines.values()):
        raise ConfigError(f"{src}: key 'define': expected [define.NAME] tables")
    for name, d in defines.items():  # each definition is checked once, on a placeholder side
        _test({**{k: v for k, v in d.items() if k != "doc"}, "a": d.get("a", "anc")},
              f"define.{name}", src, defines=defines)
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
        tests = tuple(_test(t, f"claim[{i}].tests[{j}]", src, defines=defines)
                      for j, t in enumerate(c["tests"]))
        front = c["front"]
        if front is not None and (len(front) != 2 or not all(isinstance(x, str) and x
                                                             for x in front)):
            raise ConfigError(f"{src}: key 'claim[{i}].front': expected two study names "
                              f"[a, b], got {front!r}")
        claims.append(Claim(id=c["id"], claim=" ".join(c["claim"].split()),
                            source=c["source"], tests=tests,
                            front=tuple(front) if front else None))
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


def paired_difference(pairs: Sequence[tuple[float, float]], relation: str,
                      practical: float,
                      confidence: float = CONFIDENCE) -> dict[str, Any] | None:
    """The paired test of "significantly": the per-seed difference in the claimed
    direction and its Student-t interval.

    Parameters
    ----------
    pairs : sequence of (float, float)
        ``(a, b)`` per seed (same seed on both sides: the same sensor noise and draws).
    relation : str
        ``greater`` (the difference is ``a − b``) or ``less`` (``b − a``): positive when
        the claim's direction holds.
    practical : float
        The practical size, relative to ``|mean(b)|`` (0.03: 3 % of b).
    confidence : float
        Level of the interval (0.95).

    Returns
    -------
    dict or None
        ``n``, ``mean`` (mean difference, the metric's unit), ``ci_low``, ``ci_high``
        (the two-sided t interval of the mean, ``scipy.stats.ttest_1samp``; a zero
        spread gives the mean itself), ``b_mean``, ``relative`` (mean / |mean(b)|),
        ``practical``, ``excludes_zero`` (``ci_low > 0``), ``holds`` (it excludes zero
        and ``relative > practical``); None with fewer than 2 pairs.
    """
    import numpy as np
    from scipy import stats

    if len(pairs) < 2:
        return None
    a = np.array([float(x) for x, _ in pairs])
    b = np.array([float(y) for _, y in pairs])
    d = a - b if relation == "greater" else b - a
    mean = float(d.mean())
    if float(d.std()) == 0.0:  # no spread: the t interval is the point itself
        lo = hi = mean
    else:
        ci = stats.ttest_1samp(d, 0.0).confidence_interval(confidence_level=confidence)
        lo, hi = float(ci.low), float(ci.high)
    b_mean = float(b.mean())
    # relative to b: undefined (None, does not hold) when b's mean is zero
    rel = mean / abs(b_mean) if b_mean else None
    return {"n": len(d), "mean": mean, "ci_low": lo, "ci_high": hi, "b_mean": b_mean,
            "relative": rel, "practical": float(practical), "confidence": confidence,
            "excludes_zero": lo > 0.0,
            "holds": bool(lo > 0.0 and rel is not None and rel > practical)}


def _fields(t: Test | Mapping[str, Any]) -> dict[str, Any]:
    """What :func:`describe` needs, from a :class:`Test` or an :func:`evaluate_test` result."""
    if isinstance(t, Test):
        return {"relation": t.relation, "metric": t.metric, "a": t.a.name(t.scenario),
                "b": t.b.name(t.scenario) if t.b is not None else "", "factor": t.factor,
                "band": t.band, "value": t.value, "paired": t.paired,
                "practical": t.practical, "expect": t.expect, "use": t.use,
                "nested": [_fields(x) for x in t.nested]}
    a, b = t["a"], t.get("b")
    return {"relation": t["relation"], "metric": t["metric"],
            "a": Side(a["variant"], a["scenario"]).name(t["scenario"]),
            "b": Side(b["variant"], b["scenario"]).name(t["scenario"]) if b else "",
            "factor": t.get("factor"), "band": t.get("band"), "value": t.get("value"),
            "paired": t.get("paired", False), "practical": t.get("practical"),
            "expect": t.get("expect", "holds"), "use": t.get("use"),
            "nested": [_fields(x) for x in t.get("nested") or ()]}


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
    text = _describe_relation(t, display)
    if t.get("expect") == "fails" and t["relation"] not in NESTED:
        return f"not ({text})"
    return text


def _describe_relation(t: Mapping[str, Any], display: bool) -> str:
    a, b = t["a"], t["b"]
    f = t["factor"] or 1.0
    fx = "" if f == 1.0 else f"{f:g} × "
    rel = t["relation"]
    sig = (f" (paired over seeds: 95 % interval > 0 and mean > {100 * t['practical']:g} % "
           f"of {b})") if t.get("paired") else ""
    if rel == "less":
        return f"{fx}{a} < {b}{sig}"
    if rel == "greater":
        return f"{a} > {fx}{b}{sig}"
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
    parts = "; ".join(_phrase(x, display) for x in t["nested"])
    if t.get("use"):
        neg = "not " if t.get("expect") == "fails" else ""
        return f"{a}: {neg}{t['use']} ({rel} of: {parts})"
    return f"{a}: {rel} of ({parts})"


def _phrase(t: Mapping[str, Any], display: bool) -> str:
    """A nested test without its side: ``fell on some seed``, ``v > 0.1 m/s``."""
    text = _describe(t, display)
    if t["relation"] in NESTED:
        return text
    if t["relation"] in PER_SEED:
        return text.split(": ", 1)[1]
    return f"{t['metric']} {text.split(' ', 1)[1]}"


def _num(v: float, f: float) -> str:
    return _fmt(v * f)


def _signed(v: float, f: float) -> str:
    return f"{v * f:+.3g}"


#: The relation shown when a comparison does not hold: the detail states the outcome.
_NOT = {"<": "≥", ">": "≤", "≈": "≉"}


def detail(r: Mapping[str, Any], display: bool = False) -> str:
    """The numbers a test's verdict was computed from, the relation they are in, and the
    verdict.

    The relation printed is the one the numbers satisfy: a failing ``below`` reads
    ``0.00886 ≥ 0.005: fails``, never ``0.00886 < 0.005``.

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
        E.g. ``0.0773 < 0.134: holds`` (``4.43 < 7.68: holds`` in degrees),
        ``1/3 seeds fell: holds``, ``both saturated (…): decided by initial_rms_current:
        13.5 < 13.7: holds``.
    """
    if r.get("decided_by") is not None:
        a, b = r["a"], r["b"]
        return (f"both saturated ({1000 * a['time_at_limit']:.0f} ms, "
                f"{1000 * b['time_at_limit']:.0f} ms at the limit): decided by "
                f"{r['decided_by']['metric']}: {detail(r['decided_by'], display)}")
    return f"{_detail_body(r, display)}: {r['verdict']}"


def _detail_body(r: Mapping[str, Any], display: bool) -> str:
    rel, a, b = r["relation"], r["a"], r.get("b")
    f = M.display_unit(r["metric"])[1] if display else 1.0
    outcome = r.get("outcome")
    if rel in NESTED:
        body = "; ".join(f"{x['metric']}: {detail(x, display)}" for x in r["nested"])
        if r.get("expect") == "fails" and outcome is not None:
            body += (f" ⇒ {a['variant']} {'meets' if outcome else 'does not meet'} "
                     f"{r.get('use') or 'it'}")
        return body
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
        if outcome is False:
            op = _NOT[op]
        value = f"{r['value']:g}" if f == 1.0 else _num(r["value"], f)
        return f"{_num(a['median'], f)} {op} {value}"
    if r.get("paired"):
        p = r.get("paired_difference")
        if p is None:
            return (f"paired over seeds: fewer than 2 seeds with values on both sides "
                    f"({r['seeds_agree'] or '0'})")
        unit = M.display_unit(r["metric"])[0] if display else (
            M.metric_info(r["metric"]).unit if M.metric_info(r["metric"]) else "")
        d = "a − b" if rel == "greater" else "b − a"
        b_name = Side(b["variant"], b["scenario"]).name(r["scenario"])
        ex = "excludes 0" if p["excludes_zero"] else "does not exclude 0"
        head = (f"paired over {p['n']} seeds: {d} = {_signed(p['mean'], f)} {unit}")
        interval = (f"{100 * p['confidence']:g} % t interval [{_signed(p['ci_low'], f)}, "
                    f"{_signed(p['ci_high'], f)}] {ex}")
        if p["relative"] is None:
            return f"{head}, {interval}; {b_name}'s mean is 0: no relative size"
        size = 100 * p["relative"]
        op = ">" if size > 100 * p["practical"] else "≤"
        return (f"{head} ({size:+.1f} % of {b_name}'s mean), {interval}; {size:+.1f} % "
                f"{op} {100 * p['practical']:g} % practical size")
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
    tie = rel in ("less", "greater") and _tie(a["median"], bb, r.get("tolerance"))
    if tie:
        tol = TIE_TOLERANCE if r.get("tolerance") is None else r["tolerance"]
        extra = f" (a tie: within {100 * tol:g} %)"
        if a.get("saturated") and b.get("saturated"):
            extra = " (both saturated at the drivers' limit: a tie)"
        op = "≈"
    elif outcome is False:
        op = _NOT[op]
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
        :func:`side_values`), the parameters (``band``, ``factor``, ``value``,
        ``paired``, ``practical``, ``expect``, ``use``), ``outcome`` (the relation's
        computed truth, before ``expect``), ``holds`` (bool), ``verdict`` (``holds`` /
        ``fails`` / ``undefined``: a side without values, which counts as not holding),
        ``detail`` (the numbers compared, the relation they satisfy and the verdict),
        ``seeds_agree`` (two-sided: on how many seeds, paired by seed, the relation
        holds, ``k/n``), ``paired_difference`` (:func:`paired_difference`, paired tests)
        and for ``any`` / ``all`` the nested results (``nested``).
    """
    results = _index(results)
    out: dict[str, Any] = {"scenario": t.scenario, "metric": t.metric, "relation": t.relation,
                           "test": describe(t), "band": t.band, "factor": t.factor,
                           "tolerance": t.tolerance, "value": t.value, "paired": t.paired,
                           "practical": t.practical, "expect": t.expect, "use": t.use,
                           "seeds_agree": None, "saturated": False}
    a = side_values(results, t.a, t.metric)
    b = side_values(results, t.b, t.metric) if t.b is not None else None
    out["a"], out["b"] = a, b
    out["detail"] = ""  # filled at the end; here for the key order of claims.json
    outcome: bool | None
    if t.relation in NESTED:
        alts = [evaluate_test(results, x) for x in t.nested]
        out["nested"] = alts
        defined = [x for x in alts if x["verdict"] != "undefined"]
        if t.relation == "any":
            outcome = any(x["holds"] for x in alts) if defined else None
        else:  # all: undefined if any nested test is, unless one already fails
            if any(x["verdict"] == "fails" for x in alts):
                outcome = False
            else:
                outcome = None if len(defined) < len(alts) else True
    elif t.relation in PER_SEED:
        vals = list(a["values"].values())
        if not vals:
            outcome = None
        elif t.relation == "all_defined":
            outcome = sum(v is not None for v in vals) == len(vals)
        else:
            known = [v for v in vals if v is not None]
            k = sum(bool(v) for v in known)
            outcome = None if not known else (k == 0 if t.relation == "all_false" else k > 0)
    elif t.relation in THRESHOLD:
        outcome = None if a["median"] is None else _compare(t.relation, a["median"], 0.0, t)
    elif (t.when_saturated and b is not None and a.get("saturated") and b.get("saturated")):
        # both peaks are the drivers' limit: the saturation-robust metric decides
        alt = evaluate_test(results, replace(t, metric=t.when_saturated, when_saturated=None))
        outcome = None if alt["verdict"] == "undefined" else alt["outcome"]
        out["saturated"] = True
        out["seeds_agree"] = alt["seeds_agree"]
        out["decided_by"] = alt
    elif a["median"] is None or b is None or b["median"] is None:
        outcome = None
    else:
        outcome = _compare(t.relation, a["median"], b["median"], t)
        pairs = [(a["values"][s], b["values"][s]) for s in a["values"]
                 if s in b["values"] and a["values"][s] is not None
                 and b["values"][s] is not None]
        if pairs:
            k = sum(_compare(t.relation, float(x), float(y), t) for x, y in pairs)
            out["seeds_agree"] = f"{k}/{len(pairs)}"
        if t.paired:
            p = paired_difference(pairs, t.relation, float(t.practical))
            out["paired_difference"] = p
            outcome = None if p is None else p["holds"]
    out["outcome"] = outcome
    holds = None if outcome is None else (outcome if t.expect == "holds" else not outcome)
    out["holds"] = bool(holds)
    out["verdict"] = "undefined" if holds is None else ("holds" if holds else "fails")
    out["detail"] = detail(out)
    return out


def _substitute(t: Test, subs: Mapping[str, str]) -> Test:
    def side(s: Side | None) -> Side | None:
        return None if s is None else Side(subs.get(s.variant, s.variant), s.scenario)

    return replace(t, a=side(t.a), b=side(t.b),
                   nested=tuple(_substitute(x, subs) for x in t.nested))


def claim_variants(claim: Claim) -> set[str]:
    """Every variant a claim's tests name."""
    out: set[str] = set()

    def walk(t: Test) -> None:
        out.add(t.a.variant)
        if t.b is not None:
            out.add(t.b.variant)
        for x in t.nested:
            walk(x)

    for t in claim.tests:
        walk(t)
    return out


# --------------------------------------------------------------------------------------
# Undecided: a verdict that rests on a study that has not converged
# --------------------------------------------------------------------------------------

#: What a convergence look-up may be given per study: a report (the ``convergence``
#: block of ``study.json``) or a study directory / ``study.json`` path.
ConvergenceSource = Mapping[str, Any] | str | Path


def study_of(results: pd.DataFrame | ResultsIndex, variant: str) -> str:
    """The tuning study a variant's parameters come from: its base controller.

    A paper variant runs a shipped controller (``data/controllers/NAME.toml``, the pick
    of the study ``data/tuning/NAME/``) with parts switched off: ``anc_no_cog`` is the
    ANC's gains without the compensator, so it rests on the ``anc`` study, not on the
    ``anc_no_cog`` study (which tunes that ablation for itself and is read on the fronts
    only). The base controller is the results' ``controller`` column; without one, the
    variant's own name."""
    df = _index(results).results
    if len(df) and "controller" in df.columns:
        sel = df.loc[df["variant"] == variant, "controller"]
        if len(sel):
            return str(sel.iloc[0])
    return variant


def study_convergence(name: str, convergence: Mapping[str, ConvergenceSource] | None = None
                      ) -> dict[str, Any] | None:
    """The convergence report of study ``name``, or None when it is not tuned.

    Parameters
    ----------
    name : str
        Study name (= the controller's name: ``anc``, ``pid``, ``lqr``).
    convergence : mapping, optional
        ``{study: report or study path}``, instead of the committed studies; a name not
        in it is not tuned. Default: ``data/tuning/NAME/study.json`` through
        :func:`scorpio.pipeline.tuning.convergence.load_convergence`; a controller with no
        study there is not tuned (its parameters are fixed by the paper) and needs none.
    """
    from scorpio.pipeline.tuning.convergence import load_convergence

    if convergence is None:
        if not data_path("tuning", name, "study.json").is_file():
            return None
        return load_convergence(name)
    if name not in convergence:
        return None
    src = convergence[name]
    return dict(src) if isinstance(src, Mapping) else load_convergence(src)


def _decision(results: ResultsIndex, claim: Claim,
              convergence: Mapping[str, ConvergenceSource] | None,
              cache: dict[str, dict[str, Any] | None]) -> dict[str, dict[str, Any]]:
    """``{study: {converged, reason}}`` of every tuned study a claim's sides rest on."""
    out: dict[str, dict[str, Any]] = {}
    for v in sorted(claim_variants(claim)):
        name = study_of(results, v)
        if name not in cache:
            cache[name] = study_convergence(name, convergence)
        rep = cache[name]
        if rep is None or name in out:
            continue
        reason = rep.get("reason")
        if not reason and not rep.get("converged"):
            unmet = [k for k, c in (rep.get("criteria") or {}).items()
                     if isinstance(c, Mapping) and not c.get("met")]
            reason = "criteria not met: " + (", ".join(unmet) or "unknown")
        out[name] = {"converged": bool(rep.get("converged")), "reason": reason or ""}
    return out


def evaluate_claims(results: pd.DataFrame | ResultsIndex, claims_file: str | Path | None = None, *,
                    claims: Sequence[Claim] | None = None,
                    substitute: Mapping[str, str] | None = None,
                    convergence: Mapping[str, ConvergenceSource] | None = None
                    ) -> list[dict[str, Any]]:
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
    convergence : mapping, optional
        The studies' convergence (:func:`study_convergence`): ``{}`` treats every side as
        not tuned (decided); default: the committed studies.

    Returns
    -------
    list of dict
        One per claim, in file order: ``id``, ``claim``, ``source``, ``metric`` (the
        metrics tested, comma-separated), ``anc`` and ``pid`` (``{metric: summary}``: the
        ``anc`` and ``pid`` variants on each test's scenario, as :func:`side_values`;
        ``metric@scenario`` keys if a metric is tested on two scenarios),
        ``would_hold`` (every test holds), ``studies`` (``{study: {converged, reason}}``
        of the tuned studies its sides rest on, :func:`study_of`), ``decided`` (every
        one converged), ``holds`` (decided and every test holds), ``verdict``
        (``reproduced`` / ``not reproduced`` / ``undecided``), ``would`` (the verdict
        the tests give: ``reproduced`` / ``not reproduced``), ``undecided_reason``,
        ``front`` (the studies of its front reading, or None) and ``tests``
        (:func:`evaluate_test` of each).
    """
    if claims is None:
        claims = load_claims(claims_file)
    results = _index(results)
    cache: dict[str, dict[str, Any] | None] = {}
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
        would = all(r["holds"] for r in results_t)
        studies = _decision(results, replace(c, tests=tuple(tests)), convergence, cache)
        open_ = {k: v for k, v in studies.items() if not v["converged"]}
        decided = not open_
        would_text = "reproduced" if would else "not reproduced"
        by_reason: dict[str, list[str]] = {}
        for k, v in open_.items():
            by_reason.setdefault(v["reason"], []).append(k)
        reason = "; ".join(
            f"{'studies' if len(ks) > 1 else 'study'} {', '.join(ks)} "
            f"{'have' if len(ks) > 1 else 'has'} not converged ({r})"
            for r, ks in by_reason.items())
        out.append({"id": c.id, "claim": c.claim, "source": c.source,
                    "metric": ", ".join(metrics), "anc": cols["anc"], "pid": cols["pid"],
                    "would_hold": would, "studies": studies, "decided": decided,
                    "holds": decided and would,
                    "verdict": would_text if decided else "undecided",
                    "would": would_text, "undecided_reason": reason,
                    "front": list(c.front) if c.front else None,
                    "tests": results_t})
    return out


def verdict_text(c: Mapping[str, Any]) -> str:
    """A claim's verdict in words: ``reproduced``, ``not reproduced``, or
    ``undecided (would be reproduced: study anc has not converged ...)``."""
    if c.get("decided", True):
        return c["verdict"]
    return f"undecided (would be {c['would']}: {c['undecided_reason']})"
