"""Batch specifications (``data/batches/*.toml``): loading, validation and expansion.

A batch is the product scenarios × controller variants × seeds × grid points, plus an
optional Monte Carlo block of random draws. Every run of the expansion gets

- a **label**, readable and stable across code versions
  (``push_150N/anc/s0``, ``push_150N/pid/s1/plant.M=160``, ``push_loaded/anc/s0/mc7``),
  used to match runs against a regression baseline;
- a **run id**, a hash of the run's fully resolved configuration (scenario content
  after overrides, controller parameters, seed) *and* the code/FMU version, used to skip
  runs already complete on ``--resume``: a change to the code or the model reruns them.

Format::

    description = "..."
    scenarios = ["push_150N", "mode_switch"]
    controllers = ["anc", "pid"]          # names, or variant names defined below
    seeds = [0, 1, 2]                     # or {count = 3, start = 0}
    logs = "none"                         # default for --logs: all | mcap | none
    plant = "identified.toml"             # optional: plant parameter file for every run

    [variants.anc_no_cog]                 # a controller with parameter overrides
    controller = "anc"
    set = { "cog.enabled" = false }

    [grid]                                # cartesian product over these values
    "plant.M" = [160.0, 175.0, 190.0]

    [random]                              # Monte Carlo: `count` draws per scenario x
    count = 50                            # controller x seed, from the run's seed
    "plant.L" = { uniform = [0.18, 0.24] }
    "push.0.peak" = { normal = [150.0, 20.0] }
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scorpio.config import MAX_SEED, Field, check_random, draw_random, load_toml, validate
from scorpio.data import data_path
from scorpio.errors import ConfigError

if TYPE_CHECKING:  # importlib.resources.abc is Python 3.11+
    from importlib.resources.abc import Traversable

BATCH_DIR = data_path("batches")

#: Runs a batch may expand to, and draws ``[random] count`` may ask for, without
#: ``scorpio batch --yes``: a typo (``count = 1000000000``) must be a one-line error,
#: not a hang while the draws are expanded (reading a spec of 100,000 runs takes ~10 s).
MAX_RUNS = 100_000
#: Runs a batch may expand to even with ``--yes``: every run is planned in memory (its
#: spec and run id) and listed in ``batch.json`` before the first one starts.
HARD_MAX_RUNS = 2_000_000

_TOP = {
    "description": Field(str, default=""),
    "scenarios": Field(list),
    "controllers": Field(list),
    "seeds": Field((list, dict), default=[0]),
    "logs": Field(str, default="none", choices=("all", "mcap", "none")),
    "plant": Field(str, default="", doc="plant parameter file for every run (relative to "
                   "the batch file); grid, random and variant values win over it"),
}


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch, before execution."""

    label: str
    scenario: str
    controller: str
    variant: str
    seed: int
    overrides: dict = field(default_factory=dict)

    def config(self) -> dict:
        """The configuration columns of this run (for ``results.parquet``)."""
        return {"label": self.label, "scenario": self.scenario, "controller": self.controller,
                "variant": self.variant, "seed": self.seed,
                **{f"set.{k}": v for k, v in sorted(self.overrides.items())}}

    def dirname(self) -> str:
        """The run directory's name inside the batch's ``runs/``."""
        from scorpio.pipeline.output import safe_name

        h = hashlib.sha256(self.label.encode()).hexdigest()[:8]
        # names from the spec are never paths: a scenario given by path gives its stem, a
        # variant name with '/' or '..' is reduced to a safe file name (the hash keeps
        # the directory names of a batch unique)
        scen = self.scenario
        if scen.endswith(".toml") or "/" in scen or "\\" in scen:
            scen = Path(scen).stem
        return f"{safe_name(f'{scen}-{self.variant}-s{self.seed}')}-{h}"


@dataclass(frozen=True)
class BatchSpec:
    """A validated batch specification and its expansion into runs."""

    name: str
    source: str
    data: dict
    runs: tuple[RunSpec, ...]

    def spec_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.data, sort_keys=True).encode()).hexdigest()[:16]


def find(name_or_path: str | Path) -> Path:
    """Path of a shipped batch by name, or the given file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ConfigError(f"{p}: batch file not found")
        return p
    shipped = {q.stem: q for q in sorted(BATCH_DIR.glob("*.toml"))}
    if str(name_or_path) not in shipped:
        raise ConfigError(f"unknown batch {str(name_or_path)!r} "
                          f"(shipped: {', '.join(shipped)}; or give a .toml path)")
    return shipped[str(name_or_path)]


def load(name_or_path: str | Path, *, allow_large: bool = False) -> BatchSpec:
    """Read, validate and expand a batch file.

    Every scenario, controller and override is checked here, before anything runs: a
    typo in the 200th run's override must not surface an hour into the batch. The
    number of runs is computed from the spec before anything is expanded: above
    :data:`MAX_RUNS` (runs, or ``[random] count`` draws) the spec is refused unless
    ``allow_large`` (``scorpio batch --yes``), above :data:`HARD_MAX_RUNS` always.
    """
    from scorpio.controllers import CONTROLLERS
    from scorpio.pipeline.sim import scenario as scenario_mod
    path = find(name_or_path)
    src = str(path)
    raw = dict(load_toml(path))
    variants_raw = raw.pop("variants", {})
    grid_raw = raw.pop("grid", {})
    random_raw = raw.pop("random", {})
    top = validate(raw, _TOP, src)
    for i, s in enumerate(top["scenarios"]):
        if not isinstance(s, str):
            raise ConfigError(f"{src}: key 'scenarios[{i}]': expected a scenario name, got {s!r}")
        try:
            scenario_mod.find(s)
        except ConfigError as exc:
            raise ConfigError(f"{src}: key 'scenarios[{i}]': {exc}") from None
    if not top["scenarios"]:
        raise ConfigError(f"{src}: key 'scenarios': expected at least one scenario")
    if not isinstance(variants_raw, Mapping):
        raise ConfigError(f"{src}: key 'variants': expected a table of tables")
    variants: dict[str, tuple[str, dict]] = {}
    for vname, v in variants_raw.items():
        vv = validate(v, {"controller": Field(str, choices=CONTROLLERS),
                          "set": Field(dict, default={})}, src, prefix=f"variants.{vname}.")
        variants[vname] = (vv["controller"], {f"ctl.{k}": val for k, val in vv["set"].items()})
    controllers = []
    for i, c in enumerate(top["controllers"]):
        if not isinstance(c, str) or (c not in CONTROLLERS and c not in variants):
            raise ConfigError(f"{src}: key 'controllers[{i}]': expected one of "
                              f"{', '.join(CONTROLLERS + tuple(variants))}, got {c!r}")
        controllers.append(c)
    if not controllers:
        raise ConfigError(f"{src}: key 'controllers': expected at least one controller")
    seeds = top["seeds"]
    if isinstance(seeds, dict):
        sd = validate(seeds, {"count": Field(int, min=1, max=100000),
                              "start": Field(int, default=0, min=0,
                                               max=MAX_SEED - 100000)}, src, prefix="seeds.")
        seeds = list(range(sd["start"], sd["start"] + sd["count"]))
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool)
                            and 0 <= s <= MAX_SEED for s in seeds):
        raise ConfigError(f"{src}: key 'seeds': expected a list of integers >= 0 or "
                          f"{{count = N, start = S}}, got {top['seeds']!r}")
    if not isinstance(grid_raw, Mapping):
        raise ConfigError(f"{src}: key 'grid': expected a table")
    grid_keys = sorted(grid_raw)
    for k in grid_keys:
        if not isinstance(grid_raw[k], list) or not grid_raw[k]:
            raise ConfigError(f"{src}: key 'grid.{k}': expected a non-empty list of values")
    rnd = dict(random_raw) if isinstance(random_raw, Mapping) else None
    if rnd is None:
        raise ConfigError(f"{src}: key 'random': expected a table")
    count = rnd.pop("count", 0 if not rnd else None)
    if count is None or not isinstance(count, int) or isinstance(count, bool) or count < 0:
        raise ConfigError(f"{src}: key 'random.count': expected an integer >= 0, got {count!r}")
    draws = {k: check_random(v, f"{src}: key 'random.{k}'") for k, v in sorted(rnd.items())}
    if count and not draws:
        raise ConfigError(f"{src}: key 'random.count': {count} draws of nothing (the table "
                          f"[random] has no value to draw)")
    _check_size(src, count, len(top["scenarios"]) * len(controllers) * len(seeds),
                [len(grid_raw[k]) for k in grid_keys], allow_large)
    plant_set: dict = {}
    if top["plant"]:
        from scorpio.pipeline.sim.plant_file import plant_overrides

        pf = Path(top["plant"])
        pf = pf if pf.is_absolute() else path.parent / pf
        try:
            plant_set = plant_overrides(pf)
        except ConfigError as exc:
            raise ConfigError(f"{src}: key 'plant': {exc}") from None

    runs: list[RunSpec] = []
    grid_points = [dict(zip(grid_keys, vals, strict=True))
                   for vals in itertools.product(*(grid_raw[k] for k in grid_keys))]
    for scen, ctl, seed, point in itertools.product(top["scenarios"], controllers, seeds,
                                                   grid_points):
        base, ctl_set = variants.get(ctl, (ctl, {}))
        grid_label = "".join(f"/{k}={point[k]}" for k in grid_keys)
        members = [(f"{scen}/{ctl}/s{seed}{grid_label}", {})]
        if count:
            rng = np.random.Generator(np.random.PCG64([int(seed), 2]))
            members = []
            for j in range(count):
                vals = {}
                for k, (kind, a, b) in draws.items():
                    vals[k] = draw_random(kind, a, b, rng)
                members.append((f"{scen}/{ctl}/s{seed}{grid_label}/mc{j}", vals))
        for label, vals in members:
            overrides = {**plant_set, **point, **vals, **ctl_set}
            runs.append(RunSpec(label=label, scenario=scen, controller=base, variant=ctl,
                                seed=int(seed), overrides=overrides))
    # validate every run's overrides now (scenario keys, plant names, controller keys)
    checked: set = set()
    from scorpio.controllers import make_controller
    from scorpio.pipeline.sim.runner import split_overrides

    # a uniform draw's range is checked at both ends first (the runs below check their
    # own draws): a range reaching unphysical values (uniform = [0, 1e300] for a mass) is
    # an error naming the range, not a failure of its first draw or of the 700th run
    ends = [(k, v) for k, (kind, a, b) in draws.items() if kind == "uniform" for v in (a, b)]
    firsts = {(r.scenario, r.variant): r for r in reversed(runs)} if ends else {}
    for r in firsts.values():
        for k, v in ends:
            sc_over, ctl_over = split_overrides({**r.overrides, k: v})
            try:
                scenario_mod.load(r.scenario, sc_over)
                make_controller(r.controller, overrides=ctl_over or None)
            except ConfigError as exc:
                raise ConfigError(f"{src}: key 'random.{k}': the range's end {v!r} "
                                  f"({r.scenario}, {r.variant}): {exc}") from None
    for r in runs:
        sc_over, ctl_over = split_overrides(r.overrides)
        key = (r.scenario, tuple(sorted(sc_over)), r.controller, tuple(sorted(ctl_over)))
        if key in checked:
            continue
        checked.add(key)
        try:
            scenario_mod.load(r.scenario, sc_over)
            make_controller(r.controller, overrides=ctl_over or None)
        except ConfigError as exc:
            raise ConfigError(f"{src}: run {r.label}: {exc}") from None
    if not top["plant"]:
        del top["plant"]  # a spec without it keeps its hash (and its baseline)
    else:
        top["plant_values"] = plant_set
    data = {**top, "seeds": seeds, "variants": {k: [c, s] for k, (c, s) in variants.items()},
            "grid": dict(grid_raw), "random": {"count": count, **rnd}}
    return BatchSpec(name=path.stem, source=src, data=data, runs=tuple(runs))


def _check_size(src: str, count: int, members: int, grid_sizes: list[int],
                allow_large: bool) -> None:
    """Refuse a spec that expands to more runs than the ceilings, before expanding it.

    ``members`` is scenarios x controllers x seeds, ``grid_sizes`` the grid's value
    counts; the runs are their product times ``max(count, 1)``.
    """
    total = members * math.prod(grid_sizes) * max(count, 1)
    if total <= MAX_RUNS:
        return
    what = (f"{src}: key 'random.count': {count} draws ({total} runs)" if count > MAX_RUNS
            else f"{src}: keys 'scenarios' x 'controllers' x 'seeds' x 'grid' x "
            f"'random.count': {total} runs")
    if total > HARD_MAX_RUNS:
        raise ConfigError(f"{what} is above the limit of {HARD_MAX_RUNS} runs of one "
                          f"batch (docs/batch.md); split it into batches")
    if not allow_large:
        raise ConfigError(f"{what} is above the ceiling of {MAX_RUNS} runs "
                          f"(docs/batch.md); pass --yes to run it")


#: What the code hash covers, by import name, so that an editable install (the
#: packages in the checkout's folders, pyproject's package-dir) and a regular one (all of
#: them under site-packages/scorpio/) hash the same files under the same names: every
#: Python package with its subpackages and their C sources and tables, and the data a
#: run reads (controller parameters, scenarios).
_CODE_PACKAGES = ("scorpio", "scorpio.controllers", "scorpio.fmu", "scorpio.pipeline")
_CODE_DATA = ("controllers", "scenarios")  # folders of scorpio.data
_CODE_SUFFIXES = (".py", ".toml", ".c", ".h")


def code_files() -> dict[str, bytes]:
    """The files :func:`code_version` hashes: ``{"scorpio/pipeline/batch/spec.py": bytes}``.

    Read from the installed package through :mod:`importlib.resources`, which finds
    each package where the import system does (the checkout for an editable install,
    site-packages otherwise). A package's folders that are packages of their own
    (``scorpio/pipeline`` inside ``scorpio/`` in a regular install) or data
    (``scorpio/data``) are walked under their own entry, not twice.
    """
    from importlib.resources import files

    separate = {p.replace(".", "/") for p in _CODE_PACKAGES} | {"scorpio/data"}
    out: dict[str, bytes] = {}

    def walk(node: Traversable, name: str) -> None:
        for entry in node.iterdir():
            sub = f"{name}/{entry.name}"
            if entry.is_dir():
                if entry.name != "__pycache__" and sub not in separate:
                    walk(entry, sub)
            elif entry.name.endswith(_CODE_SUFFIXES):
                out[sub] = entry.read_bytes()

    for package in _CODE_PACKAGES:
        walk(files(package), package.replace(".", "/"))
    for folder in _CODE_DATA:
        walk(files("scorpio.data") / folder, f"scorpio/data/{folder}")
    return out


def code_version(fmu_sha256: str) -> str:
    """A hash of the plant FMU and every Python source and data file a result depends on
    (:func:`code_files`, in name order): what ``--resume`` trusts to reuse a run."""
    h = hashlib.sha256(fmu_sha256.encode())
    for name, content in sorted(code_files().items()):
        h.update(name.encode())
        h.update(content)
    return h.hexdigest()[:16]


def run_id(run: RunSpec, version: str) -> str:
    """Hash of the run's resolved configuration and the code/FMU version."""
    from scorpio.controllers.params import load_params
    from scorpio.pipeline.sim import scenario as scenario_mod
    from scorpio.pipeline.sim.runner import split_overrides

    sc_over, ctl_over = split_overrides(run.overrides)
    resolved = {
        "scenario": scenario_mod.load(run.scenario, sc_over),
        "controller": run.controller,
        "params": load_params(run.controller, overrides=ctl_over or None),
        "seed": run.seed,
        "version": version,
    }
    text = json.dumps(resolved, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
