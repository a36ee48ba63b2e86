"""The claims mapped over the conditions the paper leaves open (``data/conditions.toml``).

:func:`load_conditions` reads the conditions file; :func:`sample` draws ``count``
conditions as one seeded Latin hypercube (``scipy.stats.qmc.LatinHypercube``) over all
of them; :func:`conditions_spec` turns the sample into a batch
(:class:`~scorpio.pipeline.batch.spec.BatchSpec`) of the scenario × variant pairs the
claims test, one run per condition and pair, so the batch engine runs it like any other
(local workers, ``--dask-local``, ``--scheduler``; ``--resume``). :func:`map_claims`
evaluates every claim on each condition alone (the claims' own tests, on the runs of
that condition) and reduces the verdicts per claim to

* the fraction of conditions in which the claim holds, with a Wilson score interval
  (``scipy.stats.binomtest``);
* first-order sensitivity indices of the verdict (1 holds, 0 not) to each condition:
  SALib's RBD-FAST (:func:`SALib.analyze.rbd_fast.analyze`), which estimates them from a
  Latin-hypercube sample as it is, with no sampling design of its own;
* the two conditions that change the verdict most (largest index), the axes of the
  claim's map (:func:`scorpio.pipeline.analysis.figures.plot_claim_map`).

Nothing here decides what a claim means: each condition's verdict is
:func:`scorpio.pipeline.analysis.claims.evaluate_claims` on that condition's runs.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scorpio.config import Field, load_toml, validate
from scorpio.data import data_path
from scorpio.errors import ConfigError
from scorpio.pipeline.analysis import claims as C
from scorpio.pipeline.batch.spec import BatchSpec, RunSpec

#: The shipped conditions file.
DEFAULT_CONDITIONS = data_path("conditions.toml")
#: Name of the conditions batch (``OUT/conditions/batch.json``).
BATCH = "paper_conditions"
#: Confidence level of the fraction's interval.
CONFIDENCE = 0.95
MODES = ("value", "offset", "scale", "integer")

_TOP = {"count": Field(int, min=1, max=100000), "seed": Field(int, min=0),
        "run_seed": Field(int, default=0, min=0), "condition": Field(list)}
_COND = {"name": Field(str), "doc": Field(str, default=""), "unit": Field(str, default=""),
         "range": Field(list), "nominal": Field((float, int)),
         "mode": Field(str, default="value", choices=MODES), "keys": Field(list),
         "scenarios": Field(list, default=None)}


@dataclass(frozen=True)
class Condition:
    """One condition the paper leaves open (a ``[[condition]]`` of the file).

    Attributes
    ----------
    name, doc, unit : str
        Its name, what it is, its unit.
    low, high : float
        The range drawn (``integer``: whole values ``low`` … ``high``).
    nominal : float
        The paper's (scenario's) value.
    mode : str
        ``value``, ``offset``, ``scale`` or ``integer`` (file header).
    keys : tuple of str
        Override keys it sets.
    scenarios : tuple of str or None
        Scenarios it applies to (None: all).
    """

    name: str
    doc: str
    unit: str
    low: float
    high: float
    nominal: float
    mode: str
    keys: tuple[str, ...]
    scenarios: tuple[str, ...] | None

    def value(self, u: float) -> float:
        """The condition's value for a unit-interval coordinate ``u`` of the hypercube."""
        if self.mode == "integer":
            span = self.high - self.low + 1
            return float(min(self.high, self.low + math.floor(u * span)))
        return self.low + u * (self.high - self.low)


@dataclass(frozen=True)
class ConditionSet:
    """A validated conditions file."""

    source: str
    count: int
    seed: int
    run_seed: int
    conditions: tuple[Condition, ...]

    def names(self) -> list[str]:
        return [c.name for c in self.conditions]


def load_conditions(path: str | Path | None = None) -> ConditionSet:
    """Read and validate a conditions file (default ``data/conditions.toml``).

    Raises
    ------
    scorpio.errors.ConfigError
        Unreadable file, unknown or missing key, a bad range or mode; the message names
        the file and the key.
    """
    p = Path(path) if path is not None else DEFAULT_CONDITIONS
    src = str(p)
    top = validate(load_toml(p), _TOP, src)
    out: list[Condition] = []
    seen: set[str] = set()
    for i, raw in enumerate(top["condition"]):
        w = f"condition[{i}]."
        c = validate(raw, _COND, src, prefix=w)
        rng = c["range"]
        if (len(rng) != 2 or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                     for x in rng) or not rng[0] < rng[1]):
            raise ConfigError(f"{src}: key '{w}range': expected [low, high] with low < high, "
                              f"got {rng!r}")
        if c["name"] in seen:
            raise ConfigError(f"{src}: key '{w}name': duplicate condition {c['name']!r}")
        seen.add(c["name"])
        if not c["keys"] or not all(isinstance(k, str) and k for k in c["keys"]):
            raise ConfigError(f"{src}: key '{w}keys': expected a list of override keys")
        scen = c["scenarios"]
        if scen is not None:
            from scorpio.pipeline.sim import scenario as scenario_mod
            for s in scen:
                try:
                    scenario_mod.find(str(s))
                except ConfigError as exc:
                    raise ConfigError(f"{src}: key '{w}scenarios': {exc}") from None
        out.append(Condition(c["name"], c["doc"], c["unit"], float(rng[0]), float(rng[1]),
                             float(c["nominal"]), c["mode"], tuple(c["keys"]),
                             None if scen is None else tuple(str(s) for s in scen)))
    if not out:
        raise ConfigError(f"{src}: key 'condition': expected one or more [[condition]] tables")
    return ConditionSet(src, top["count"], top["seed"], top["run_seed"], tuple(out))


def sample(cs: ConditionSet, n: int | None = None) -> pd.DataFrame:
    """Draw the conditions: a seeded Latin hypercube, one row per condition.

    Parameters
    ----------
    cs : ConditionSet
    n : int, optional
        Number of conditions (default ``cs.count``).

    Returns
    -------
    pandas.DataFrame
        Index ``condition`` (0 … n-1); per condition NAME the value (``NAME``, in its unit)
        and its unit-hypercube coordinate (``u.NAME``). The same seed and ``n`` give the
        same table, bit for bit.
    """
    from scipy.stats import qmc

    n = cs.count if n is None else int(n)
    if n < 1:
        raise ConfigError(f"--conditions: expected a positive number, got {n}")
    u = qmc.LatinHypercube(d=len(cs.conditions), seed=np.random.default_rng(cs.seed)).random(n)
    cols: dict[str, Any] = {}
    for k, c in enumerate(cs.conditions):
        cols[c.name] = [c.value(float(x)) for x in u[:, k]]
    for k, c in enumerate(cs.conditions):
        cols[f"u.{c.name}"] = u[:, k]
    df = pd.DataFrame(cols)
    df.index.name = "condition"
    return df


def claim_pairs(claims: Sequence[C.Claim]) -> list[tuple[str, str]]:
    """The (scenario, variant) pairs the claims' tests read, in first-use order."""
    out: dict[tuple[str, str], None] = {}

    def walk(t: C.Test) -> None:
        for s in (t.a, t.b):
            if s is not None:
                out[(s.scenario, s.variant)] = None
        for x in t.nested:
            walk(x)

    for c in claims:
        for t in c.tests:
            walk(t)
    return list(out)


@functools.cache
def _base(scenario: str, key: str, seed: int) -> float:
    """The value a key has in a scenario (resolved with ``seed``), for offset / scale."""
    from scorpio.fmu.variables import variables_by_name
    from scorpio.pipeline.sim import scenario as scenario_mod

    sc = scenario_mod.load_resolved(scenario, seed)
    if key.startswith("plant."):
        name = key[len("plant."):]
        if name in sc.data["plant"]:
            return float(sc.data["plant"][name])
        return float(variables_by_name()[name].start)
    node: Any = sc.data
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return float(node)


@functools.cache
def _list_lengths(scenario: str) -> dict[str, int]:
    """How many pushes, payloads, … a scenario has (for ``payload.*.mass``)."""
    from scorpio.pipeline.sim import scenario as scenario_mod

    raw = scenario_mod.load(scenario)
    return {k: len(v) for k, v in raw.items() if isinstance(v, list)}


def overrides_for(cs: ConditionSet, row: Mapping[str, Any], scenario: str,
                  seed: int, plant: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The override keys that put one scenario in one condition (``row`` of :func:`sample`).

    ``plant``: the run's plant file values (``{"plant.NAME": value}``); an ``offset`` or
    ``scale`` condition on one of them starts from it, not from the FMU default."""
    n_items = _list_lengths(scenario)
    out: dict[str, Any] = {}
    for c in cs.conditions:
        if c.scenarios is not None and scenario not in c.scenarios:
            continue
        v = float(row[c.name])
        for key in c.keys:
            keys = [key]
            if "*" in key:  # every item of a list: payload.*.mass
                head, _, tail = key.partition(".*.")
                keys = [f"{head}.{i}.{tail}" for i in range(n_items.get(head, 0))]
            for k in keys:
                if c.mode in ("offset", "scale"):
                    base = (float(plant[k]) if plant and k in plant
                            else _base(scenario, k, seed))
                    out[k] = base + v if c.mode == "offset" else base * v
                elif c.mode == "integer":
                    out[k] = int(v)
                else:
                    out[k] = v
    return out


def conditions_spec(claims: Sequence[C.Claim], paper: BatchSpec, cs: ConditionSet,
                    n: int | None = None) -> tuple[BatchSpec, pd.DataFrame]:
    """The batch of the conditions: every pair the claims read × every condition.

    Parameters
    ----------
    claims : sequence of Claim
    paper : BatchSpec
        The paper batch (its variants: ``anc_no_adapt`` = ANC with ``adaptive.enabled``
        false, …).
    cs : ConditionSet
    n : int, optional
        Number of conditions (default ``cs.count``).

    Returns
    -------
    (BatchSpec, pandas.DataFrame)
        The batch (labels ``scenario/variant/s<run_seed>/c<j>``) and the sample.
    """
    from scorpio.controllers import make_controller
    from scorpio.pipeline.sim import scenario as scenario_mod
    from scorpio.pipeline.sim.runner import split_overrides

    table = sample(cs, n)
    variants = {k: (v[0], v[1]) for k, v in paper.data.get("variants", {}).items()}
    seed = cs.run_seed
    runs: list[RunSpec] = []
    per_scenario: dict[str, list[dict]] = {}
    plant = paper.data.get("plant_values")  # the paper batch's plant file (scorpio paper --plant)
    for scen, _ in claim_pairs(claims):
        if scen not in per_scenario:
            per_scenario[scen] = [overrides_for(cs, row, scen, seed, plant)
                                  for _, row in table.iterrows()]
    checked: set = set()
    for scen, var in claim_pairs(claims):
        base, ctl_set = variants.get(var, (var, {}))
        for j, over in enumerate(per_scenario[scen]):
            overrides = {**over, **ctl_set}
            runs.append(RunSpec(label=f"{scen}/{var}/s{seed}/c{j}", scenario=scen,
                                controller=base, variant=var, seed=seed,
                                overrides=overrides))
            if (scen, base) not in checked:  # every key checked before anything runs
                checked.add((scen, base))
                sc_over, ctl_over = split_overrides(overrides)
                try:
                    scenario_mod.load(scen, sc_over)
                    make_controller(base, overrides=ctl_over or None)
                except ConfigError as exc:
                    raise ConfigError(f"{cs.source}: scenario {scen}: {exc}") from None
    data = {"logs": "none", "seeds": [seed],
            "conditions": [dataclasses.asdict(c) for c in cs.conditions], "count": len(table),
            "seed": cs.seed, "run_seed": seed, "pairs": [list(p) for p in claim_pairs(claims)],
            "variants": {k: [c, s] for k, (c, s) in variants.items()}}
    return BatchSpec(name=BATCH, source=cs.source, data=data, runs=tuple(runs)), table


# --------------------------------------------------------------------------------------
# Verdicts per condition
# --------------------------------------------------------------------------------------

def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n`` (``scipy.stats.binomtest``)."""
    from scipy.stats import binomtest

    if n == 0:
        return 0.0, 1.0
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def wilson_half_width(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """Half the width of the Wilson interval of ``k / n`` (a fraction, 0..1): how tightly
    a claim map of ``n`` conditions reads (issue 23: ≤ 0.07 needs ~200 conditions)."""
    lo, hi = wilson_interval(k, n, confidence)
    return 0.5 * (hi - lo)


def condition_of(label: str) -> int:
    """Condition index of a run label ``.../c<j>``."""
    return int(label.rsplit("/c", 1)[1])


def verdicts(results: pd.DataFrame, claims: Sequence[C.Claim],
             tests: bool = False) -> pd.DataFrame:
    """Each claim's verdict in each condition: rows ``condition``, columns claim ids
    (True: the claim's tests all hold with that condition's runs, ``would_hold``: an
    undecided claim is mapped by the verdict it would have); with ``tests``, one column
    per test instead, ``ID/i`` for test ``i`` (0-based) of claim ``ID``."""
    if not len(results):
        return pd.DataFrame(columns=[c.id for c in claims])
    cond = results["label"].map(condition_of)
    rows = {}
    for j, sub in results.groupby(cond, sort=True):
        # the verdict the tests give (``would_hold``): whether it is decided rests on the
        # studies' convergence, the same for every condition, and the map shows the data
        ev = C.evaluate_claims(sub, claims=claims, convergence={})
        if tests:
            rows[int(j)] = {f"{c['id']}/{i}": bool(t["holds"]) for c in ev
                            for i, t in enumerate(c["tests"])}
        else:
            rows[int(j)] = {c["id"]: bool(c["would_hold"]) for c in ev}
    df = pd.DataFrame.from_dict(rows, orient="index")
    df.index.name = "condition"
    return df


def sensitivity(table: pd.DataFrame, holds: pd.Series, names: Sequence[str]) -> dict[str, float]:
    """First-order indices of a verdict (1/0) to each condition, by SALib's RBD-FAST.

    Parameters
    ----------
    table : pandas.DataFrame
        The sample (:func:`sample`: the ``u.NAME`` columns are used; RBD-FAST reads
        only their order).
    holds : pandas.Series of bool
        The verdict per condition (same index).
    names : sequence of str
        The conditions.

    Returns
    -------
    dict
        ``{name: S1}`` clipped to [0, 1]; all 0 when the verdict is the same in every
        condition (no variance to apportion). RBD-FAST uses ``M = min(10, N // 8)``
        harmonics (its bootstrap halves the sample, and its bias correction needs
        ``N / 2 > 2 M``); below 16 conditions the indices are instead the differences of
        the hold rate between the lower and upper halves of each condition's range.
    """
    from SALib.analyze import rbd_fast

    y = holds.reindex(table.index).fillna(False).astype(float).to_numpy()
    x = table[[f"u.{n}" for n in names]].to_numpy()
    if len(y) < 2 or y.min() == y.max() or not len(names):
        return dict.fromkeys(names, 0.0)
    harmonics = min(10, len(y) // 8)
    if harmonics < 2:
        # too few points for RBD-FAST: the split-half difference instead
        out = {}
        for k, n in enumerate(names):
            lo, hi = y[x[:, k] < 0.5], y[x[:, k] >= 0.5]
            out[n] = abs(float(hi.mean()) - float(lo.mean())) if len(lo) and len(hi) else 0.0
        return out
    problem = {"num_vars": len(names), "names": list(names),
               "bounds": [[0.0, 1.0]] * len(names)}
    import warnings

    with warnings.catch_warnings():  # a resample with one verdict only: 0/0, a NaN we zero
        warnings.simplefilter("ignore", RuntimeWarning)
        res = rbd_fast.analyze(problem, x, y, M=harmonics, print_to_console=False, seed=0)
    s1 = np.nan_to_num(np.asarray(res["S1"], dtype=float), nan=0.0)
    return {n: float(min(1.0, max(0.0, v))) for n, v in zip(names, s1, strict=True)}


def _relevant(cs: ConditionSet, scenarios: set[str]) -> list[str]:
    """The conditions applied to one of these scenarios (only they can move a verdict)."""
    return [x.name for x in cs.conditions if x.scenarios is None or scenarios & set(x.scenarios)]


def map_claims(results: pd.DataFrame, table: pd.DataFrame, claims: Sequence[C.Claim],
               cs: ConditionSet) -> list[dict[str, Any]]:
    """Per claim: how often it holds over the conditions, which test blocks it, and what
    moves it.

    Returns
    -------
    list of dict
        One per claim: ``id``; ``conditions`` (``{n, holds, fraction, ci_low, ci_high,
        half_width}``: ``n`` conditions, ``holds`` of them with the claim's tests all
        holding, the Wilson 95 % interval of the fraction and its half-width);
        ``tests`` (per test: ``test`` in words, ``scenario``,
        ``metric``, ``holds`` / ``n`` conditions, ``fraction``); ``mapped`` (what the
        sensitivity and the map are of: ``"claim"``, or — when the claim's verdict is the
        same in every condition — its bottleneck, the test holding in the fewest
        conditions among those whose verdict varies, ``"test i"``);
        ``sensitivity`` (``{condition: S1}`` of that verdict, largest first; 0 for a
        condition applied to none of the scenarios read); ``influential`` (the two
        conditions with the largest index: the map's axes) and ``verdicts``
        (``{condition index: bool}`` of what is mapped).
    """
    v = verdicts(results, claims)
    vt = verdicts(results, claims, tests=True)
    names = cs.names()
    out = []

    def col_of(df: pd.DataFrame, key: str) -> pd.Series:
        col = df[key] if key in df.columns else pd.Series(False, index=table.index)
        return col.reindex(table.index).fillna(False).astype(bool)

    for c in claims:
        col = col_of(v, c.id)
        n, k = len(col), int(col.sum())
        lo, hi = wilson_interval(k, n)
        tests = []
        for i, t in enumerate(c.tests):
            tc = col_of(vt, f"{c.id}/{i}")
            tests.append({"index": i, "test": C.describe(t), "scenario": t.scenario,
                          "metric": t.metric, "holds": int(tc.sum()), "n": n,
                          "fraction": float(tc.mean()) if n else None, "_col": tc})
        mapped, target, scen = "claim", col, {p[0] for p in claim_pairs([c])}
        if k in (0, n):
            varying = [t for t in tests if 0 < t["holds"] < n]
            if varying:  # the bottleneck: of the tests that turn, the one holding least
                best = min(varying, key=lambda t: (t["fraction"], t["index"]))
                mapped, target = f"test {best['index']}", best["_col"]
                scen = {p[0] for p in claim_pairs([dataclasses.replace(
                    c, tests=(c.tests[best["index"]],))])}
        sens = dict.fromkeys(names, 0.0)
        sens.update(sensitivity(table, target, _relevant(cs, scen)))
        order = sorted(names, key=lambda x: (-sens[x], names.index(x)))
        out.append({"id": c.id,
                    "conditions": {"n": n, "holds": k, "fraction": k / n if n else None,
                                   "ci_low": lo, "ci_high": hi,
                                   "half_width": wilson_half_width(k, n)},
                    "tests": [{kk: vv for kk, vv in t.items() if kk != "_col"}
                              for t in tests],
                    "mapped": mapped,
                    "sensitivity": {x: sens[x] for x in order},
                    "influential": order[:2],
                    "verdicts": {int(j): bool(b) for j, b in target.items()}})
    return out
