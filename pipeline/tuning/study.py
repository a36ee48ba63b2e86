"""``scorpio tune``: one multi-objective tuning procedure for every controller.

For a controller (``anc``, ``pid``, ``lqr``) or an ANC ablation (``anc_no_adapt``, ...):

1. **Space** — the box of ``data/tuning/spaces.toml`` (:func:`load_space`), log-uniform;
   an ablation takes the ANC's box without the keys its switch makes inert, and its
   switch from ``data/batches/paper.toml``'s variants.
2. **Sampler** — optuna's multi-objective TPE (``TPESampler(multivariate=True,
   constant_liar=True, seed=S)``, :data:`N_STARTUP` random trials first). TPE rather
   than NSGA-II: with a budget of a few hundred evaluations over up to 16 parameters,
   NSGA-II gets only ~10 generations (hardly more than random search), while TPE models
   every evaluation so far. Trials are asked in batches of :data:`BATCH_SIZE` (constant
   liar keeps the members of a batch apart), independent of the worker count, so the
   same seed gives the same study on any executor.
3. **Evaluation** — each ask-batch is one batch of the batch engine
   (:func:`scorpio.pipeline.batch.engine.run_batch`: local processes, a Dask
   LocalCluster or a remote scheduler, unchanged): every trial × the scenarios of
   :data:`~.objectives.SCENARIOS`, seed 0. Parameters are rounded to 4 significant
   digits before they run, so the shipped file holds exactly the evaluated point.
   With a plant file (``plant``, ``scorpio tune --plant FILE``) every run of every
   evaluation runs on its parameters, with the precedence of ``scorpio simulate
   --plant``: the file's values replace the FMU's defaults (and a scenario's own
   ``[plant]`` value of the same name: none of the tuning scenarios has one), then the
   scenario's own settings act on top — its events (the release, the push, ``cog_change``'s
   two payload steps, which are plant *inputs*, not parameters) and the overrides of
   :data:`~.objectives.SCENARIO_RUNS` (``lean_start``'s lean) — and the controller's
   values last.
4. **Objectives** — effort and rejection (:mod:`~.objectives`), the same for all.
   Falls and a pitch error that does not settle (3 s after a disturbance, 0.03 rad)
   are constraints (optuna's ``Trial.set_constraint``).
5. **Front and pick** — the feasible Pareto front (optuna's ``best_trials``); the shipped
   point is chosen by :func:`pick`: *the least effort among the front points whose
   rejection is within* :data:`REJECTION_SLACK` *(10 %) of the front's best rejection*.

Output (``DIR``): ``trials.parquet`` (every evaluation: parameters ``p.KEY``, objectives,
extras, ``feasible``, ``pareto``, ``picked``), ``front.parquet`` (its Pareto rows),
``study.json`` (space, budget, seed, sampler, objectives, rule, picked point, command),
``selected.toml`` (the picked point as a parameter file of ``data/controllers/``),
``front.png``; with ``plant`` (``--plant FILE``) ``plant.json``, the plant file's record
(:func:`scorpio.pipeline.sim.plant_file.plant_record`: path as given, values, hash),
written before the first evaluation so that ``--resume`` can refuse another plant;
``batches/bNNN/`` the engine's batch directories (their run directories
are removed once read unless ``keep_runs``; ``objectives.json`` lets ``resume`` skip a
finished batch).
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scorpio.config import load_toml
from scorpio.data import data_path
from scorpio.errors import ConfigError
from scorpio.pipeline.output import claim_output
from scorpio.pipeline.tuning import convergence as conv
from scorpio.pipeline.tuning import objectives as obj

#: An objective in place of the closed loop (:func:`run_study`'s ``objective``).
Objective = Callable[[Mapping[str, float]], Mapping[str, float]]

SPACES_FILE = data_path("tuning", "spaces.toml")
VARIANTS_FILE = data_path("batches", "paper.toml")
#: Trials per ask-batch. 96: each batch's runs then form lockstep blocks large enough to
#: pay the array controllers' fixed per-tick cost (~0.5 ms, a few hundred numpy calls)
#: over many runs — the 10 s scenarios one block of 192 runs, the others 96 each. A
#: tuning evaluation of the ANC cost 0.79 CPU-s with 24 evaluations per block and 0.36 s
#: with 96 (PID 0.46 -> 0.26 s; `benchmarks/bench_lockstep.py --trials 24 / 96`, same
#: machine and load, docs/performance.md). Constant liar keeps the 96 pending trials
#: apart; the refinement's CMA-ES generations (~12 x up to 8 starts) and the neighbour
#: checks (6 per parameter) are batches of about this size too.
BATCH_SIZE = 96
N_STARTUP = 20
REJECTION_SLACK = 0.10
SEED_RUNS = 0
#: The batch engine's reduction of each tuning run (its objectives' terms, in the worker).
REDUCE = "scorpio.pipeline.tuning.objectives:run_terms"
#: Budgets above this many evaluations are refused unless confirmed (``--yes``): at the
#: measured cost below, 20,000 evaluations are about 5.6 h on 2 workers.
BUDGET_CEILING = 20_000
#: Refused even when confirmed: optuna's TPE refits on every trial so far (its time per
#: trial grows with the study), and a million evaluations are weeks of CPU.
BUDGET_MAX = 1_000_000
#: Worker-seconds per evaluation (four runs, 66 s simulated), measured: 200 evaluations
#: with 2 workers took 125-272 s on the project's loaded 2-core machine
#: (docs/controllers.md, "Budget"); the upper end, per worker.
SECONDS_PER_EVALUATION = 2.7
#: The sampler's seed range (numpy's legacy RandomState, which optuna's TPE seeds).
SEED_MAX = 2**32 - 1
PICK_RULE = ("least effort among the Pareto-front points whose rejection is within "
             f"{REJECTION_SLACK:.0%} of the front's best rejection (ties: lowest trial number)")


def check_budget(budget: int, yes: bool = False) -> None:
    """Refuse a budget below 1, above :data:`BUDGET_MAX`, or above :data:`BUDGET_CEILING`
    unless ``yes`` (the user confirmed a study of hours): a one-line ConfigError."""
    if budget < 1:
        raise ConfigError(f"--budget: expected a positive number of evaluations, got {budget}")
    if budget > BUDGET_MAX:
        raise ConfigError(f"--budget {budget}: at most {BUDGET_MAX} evaluations")
    if budget > BUDGET_CEILING and not yes:
        raise ConfigError(f"--budget {budget}: more than {BUDGET_CEILING} evaluations "
                          f"(about {format_duration(estimate_seconds(budget, 2))} on 2 "
                          "workers); add --yes to run it")


def check_seed(seed: int) -> None:
    """Refuse a sampler seed outside ``[0, 2**32 - 1]`` (:data:`SEED_MAX`)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ConfigError(f"--seed: expected an integer in [0, 2**32 - 1], got {seed!r}")


#: A study's record of the plant file it runs on (``run_study(plant=...)``), written
#: before its first evaluation: ``study.json`` is written only at the end, and a
#: ``--resume`` of an interrupted study must know which plant it was started on.
PLANT_FILE = "plant.json"


def study_plant(out: str | Path) -> tuple[bool, dict[str, Any] | None]:
    """``(started, plant)`` of the study directory ``out``: whether it holds a started
    study (``study.json``, ``plant.json`` or ``batches/``) and the record of the plant it
    runs on (:data:`PLANT_FILE`, else ``study.json``'s ``plant``; None: the FMU's default
    plant). A record that cannot be read is a one-line ConfigError naming the file."""
    out = Path(out)
    for f in (out / PLANT_FILE, out / "study.json"):
        if not f.is_file():
            continue
        try:
            info = json.loads(f.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(f"{f}: damaged ({type(exc).__name__}), not what scorpio tune "
                              "wrote") from None
        rec = info if f.name == PLANT_FILE else (info.get("plant") if isinstance(info, dict)
                                                 else None)
        if rec is not None and not (isinstance(rec, dict)
                                    and isinstance(rec.get("sha256"), str)):
            raise ConfigError(f"{f}: key 'plant': not a plant record scorpio tune wrote")
        if f.name == PLANT_FILE or rec is not None:
            return True, rec
        return True, None
    return (out / "batches").is_dir(), None


def check_resume_plant(out: str | Path, plant: Mapping[str, Any] | None) -> None:
    """Refuse to ``--resume`` the study in ``out`` on another plant than it was started
    on: a plant file with other values (:func:`~scorpio.pipeline.sim.plant_file.plant_hash`
    differs; the same values under another path or with other comments are the same
    plant), a plant file for a study of the default plant, or none for a study of a plant
    file. One line naming both."""
    from scorpio.pipeline.sim.plant_file import plant_text

    started, was = study_plant(out)
    if not started:
        return
    if (was or {}).get("sha256") == (plant or {}).get("sha256"):
        return
    raise ConfigError(f"{out}: --resume on another plant: the study runs on "
                      f"{plant_text(was, limit=3)}, --plant gives "
                      f"{plant_text(plant, limit=3) if plant else 'none (the default plant)'}"
                      "; resume with the study's plant, or start a new study in "
                      "another --out")


def estimate_seconds(budget: int, workers: int) -> float:
    """Expected wall time of a study, s: :data:`SECONDS_PER_EVALUATION` per evaluation
    and worker (an upper estimate; the progress bar's ETA refines it)."""
    return budget * SECONDS_PER_EVALUATION / max(1, workers)


def format_duration(seconds: float) -> str:
    """``42 s``, ``12 min``, ``5.6 h``, ``3.2 days``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def round_sig(x: float, digits: int = 4) -> float:
    """``x`` rounded to ``digits`` significant digits."""
    if x == 0 or not math.isfinite(x):
        return float(x)
    return float(f"{x:.{digits - 1}e}")


def tunable() -> list[str]:
    """The names ``scorpio tune`` accepts (the tables of ``spaces.toml``)."""
    return list(load_toml(SPACES_FILE))


def load_space(name: str) -> dict[str, Any]:
    """The study definition of ``name``: ``base``, ``variant``, ``set``, ``space``,
    ``limits``, ``limit_reasons``.

    ``set`` holds the fixed controller overrides of the variant (from
    ``data/batches/paper.toml``), ``space`` maps each searched key to ``(low, high)``;
    ``limits`` (``[NAME.limits]``, inherited from the base like the space) the hard limits
    past which a box never widens (a physical bound, a stability limit), each with its
    reason (``why``) in ``limit_reasons``.
    """
    raw = load_toml(SPACES_FILE)
    if name not in raw:
        raise ConfigError(f"{SPACES_FILE}: unknown controller {name!r} "
                          f"(tunable: {', '.join(raw)})")
    d = raw[name]
    base = d.get("base", name)
    space = raw[base].get("space") if base in raw else None
    if base != name and isinstance(space, Mapping) and isinstance(d.get("space"), Mapping):
        space = {**space, **d["space"]}  # a variant's own boxes replace or add keys
    elif base == name or space is None:
        space = d.get("space")
    if not isinstance(space, Mapping):
        raise ConfigError(f"{SPACES_FILE}: key '{name}.space': expected a table")
    drop = list(d.get("drop", []))
    for k in drop:
        if k not in space:
            raise ConfigError(f"{SPACES_FILE}: key '{name}.drop': {k!r} is not in the space")
    fixed: dict[str, Any] = {}
    variant = d.get("variant")
    if variant:
        variants = load_toml(VARIANTS_FILE).get("variants", {})
        if variant not in variants:
            raise ConfigError(f"{SPACES_FILE}: key '{name}.variant': {variant!r} is not a "
                              f"variant of {VARIANTS_FILE}")
        if variants[variant].get("controller") != base:
            raise ConfigError(f"{SPACES_FILE}: key '{name}.base': {base!r} differs from the "
                              f"variant's controller")
        fixed = dict(variants[variant].get("set", {}))
    limits: dict[str, tuple[float | None, float | None]] = {}
    reasons: dict[str, str] = {}
    raw_limits = {**(raw[base].get("limits", {}) if base in raw else {}), **d.get("limits", {})}
    for k, v in raw_limits.items():
        if k not in space or not isinstance(v, Mapping) or not set(v) <= {"low", "high", "why"} \
                or not isinstance(v.get("why"), str) or not ({"low", "high"} & set(v)) \
                or not all(isinstance(v.get(e, 1.0), (int, float)) for e in ("low", "high")):
            raise ConfigError(f"{SPACES_FILE}: key '{name}.limits.{k}': expected a key of the "
                              f"space with {{low and/or high, why = \"...\"}}, got {v!r}")
        limits[k] = (v.get("low"), v.get("high"))
        reasons[k] = v["why"]
    box = {}
    for k, v in space.items():
        if k in drop:
            continue
        if (not isinstance(v, list) or len(v) != 2 or not all(isinstance(x, (int, float))
                                                            for x in v) or not 0 < v[0] < v[1]):
            raise ConfigError(f"{SPACES_FILE}: key '{name}.space.{k}': expected "
                              f"[low, high] with 0 < low < high, got {v!r}")
        box[k] = (float(v[0]), float(v[1]))
        lo_hard, hi_hard = limits.get(k, (None, None))
        if (lo_hard is not None and box[k][0] < lo_hard) or \
                (hi_hard is not None and box[k][1] > hi_hard):
            raise ConfigError(f"{SPACES_FILE}: key '{name}.space.{k}': the box {v!r} exceeds "
                              f"the hard limits {[lo_hard, hi_hard]!r}")
    raw_start = {**(raw[base].get("start", {}) if base in raw else {}), **d.get("start", {})}
    start = {}
    for k, v in raw_start.items():
        if k not in space:
            raise ConfigError(f"{SPACES_FILE}: key '{name}.start.{k}': not in the space")
        if not isinstance(v, (int, float)) or isinstance(v, bool) or v <= 0:
            raise ConfigError(f"{SPACES_FILE}: key '{name}.start.{k}': expected a positive "
                              f"number, got {v!r}")
        if k in box:  # a dropped key keeps the controller's value; one outside is clipped
            start[k] = min(max(float(v), box[k][0]), box[k][1])
    return {"name": name, "base": base, "variant": variant, "set": fixed, "space": box,
            "limits": {k: v for k, v in limits.items() if k in box},
            "limit_reasons": {k: v for k, v in reasons.items() if k in box},
            "start": start if len(start) == len(box) else {}}


def expand(base: str, point: Mapping[str, float]) -> dict[str, float]:
    """A search point as controller overrides (``eso.omega0`` → β01..β03, 4 digits).

    β01..β03 are Gao's bandwidth gains (3ω0, 3ω0², ω0³) with β02, β03 divided by the
    slopes of their fal terms at the origin (:func:`scorpio.controllers.fal.fal_slope0`).
    """
    from scorpio.controllers.eso import bandwidth_gains
    from scorpio.controllers.fal import fal_slope0
    from scorpio.controllers.params import load_params

    out = {k: v for k, v in point.items() if k != "eso.omega0"}
    if "eso.omega0" in point:
        e = load_params(base)["eso"]
        b1, b2, b3 = bandwidth_gains(point["eso.omega0"])
        out["eso.beta01"] = round_sig(b1)
        out["eso.beta02"] = round_sig(b2 / fal_slope0(e["lambda1"], e["delta"]))
        out["eso.beta03"] = round_sig(b3 / fal_slope0(e["lambda2"], e["delta"]))
    return out


def _sampler(seed: int):
    import optuna

    return optuna.samplers.TPESampler(
        seed=seed, multivariate=True, constant_liar=True, n_startup_trials=N_STARTUP)


def _run_batch(spec_name: str, study: dict, trials: list[dict], out: Path,
               executor: Mapping[str, Any], resume: bool, keep_runs: bool,
               progress: Callable[[int], None] | None,
               plant: Mapping[str, Any] | None = None) -> list[dict[str, float]]:
    """Evaluate ``trials`` (their ``overrides``) as one batch; return their objectives.

    ``plant``: the plant file's values as run overrides (``{"plant.NAME": value}``,
    :func:`scorpio.pipeline.sim.plant_file.plant_overrides`), under the scenario's and the
    controller's: the precedence of ``scorpio simulate --plant`` (module docstring). They
    are part of every run's overrides, so of the batch's hash: a finished batch of another
    plant is never read back as this one's."""
    from scorpio.pipeline.batch.engine import run_batch
    from scorpio.pipeline.batch.spec import BatchSpec, RunSpec
    from scorpio.pipeline.sim import scenario as scenario_mod

    runs = []
    for tr in trials:
        if tr["overrides"] is None:
            continue
        over = {f"ctl.{k}": v for k, v in {**study["set"], **tr["overrides"]}.items()}
        for s, (shipped, sc_over) in obj.SCENARIO_RUNS.items():
            runs.append(RunSpec(label=f"{s}/{study['name']}/t{tr['number']:04d}",
                                scenario=shipped, controller=study["base"],
                                variant=study["name"], seed=SEED_RUNS,
                                overrides={**(plant or {}), **sc_over, **over}))
    data = {"tuning": study["name"], "runs": [[r.label, r.overrides] for r in runs]}
    spec = BatchSpec(name=spec_name, source="scorpio tune", data=data, runs=tuple(runs))
    done_file = out / "objectives.json"
    if resume and done_file.exists():
        saved = _read_objectives(done_file, len(trials))
        if saved.get("spec_hash") == spec.spec_hash():
            if progress:
                progress(len(trials))
            return saved["objectives"]
    by_label: dict[str, dict] = {}
    if runs:
        counter = [0]

        def on_progress(done: int, total: int, row: dict | None) -> None:
            if row is not None and progress and done // len(obj.SCENARIOS) > counter[0]:
                progress(done // len(obj.SCENARIOS) - counter[0])
                counter[0] = done // len(obj.SCENARIOS)

        # the objectives' terms are computed in the workers (run_terms, as the batch's
        # reduction): no time series is read back here
        df = run_batch(spec, out, resume=resume, logs="none", progress=on_progress,
                       summary=False, reduce=REDUCE, **executor)
        by_label = {r["label"]: r for r in df.to_dict("records")}
    durations = {s: float(scenario_mod.load(shipped, sc_over)["duration"])
                 for s, (shipped, sc_over) in obj.SCENARIO_RUNS.items()}
    result = []
    for tr in trials:
        if tr["overrides"] is None:
            result.append(obj.evaluate_failed())
            continue
        terms: dict[str, dict | None] = {}
        for s in obj.SCENARIOS:
            row = by_label.get(f"{s}/{study['name']}/t{tr['number']:04d}", {})
            terms[s] = ({k[2:]: row[k] for k in row if k.startswith("r.")}
                        if row.get("status") == "complete" else None)
        result.append(obj.combine(terms, durations))
    if progress and not runs:
        progress(len(trials))
    from scorpio.pipeline.sim.rundir import write_json

    out.mkdir(parents=True, exist_ok=True)
    write_json(done_file, {"spec_hash": spec.spec_hash(), "objectives": result})
    if not keep_runs:
        shutil.rmtree(out / "runs", ignore_errors=True)
    return result


#: Longest ``OUT/.tmp`` path used for the temporary files: the forkserver's socket
#: (``.tmp/pymp-XXXXXXXX/listener-XXXXXXXX``) must fit an AF_UNIX address (108 bytes);
#: a longer ``OUT`` keeps the system's temporary directory.
TEMP_PATH_MAX = 80


def _temp_inside(out: Path) -> None:
    """``OUT/.tmp`` as this process's temporary directory, emptied first: what a killed
    run left there (it was inside the output, which this command owns) is removed."""
    import tempfile

    d = out.resolve() / ".tmp"
    if len(os.fsencode(str(d))) > TEMP_PATH_MAX:
        return
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir()
    tempfile.tempdir = str(d)


def _read_objectives(path: Path, n: int) -> dict:
    """A finished batch's ``objectives.json`` as written (``spec_hash``, ``objectives``: one
    table per trial), or a one-line ConfigError naming the file. It is written atomically,
    so a cut, empty or foreign file is damage from outside: refused, never guessed at
    (docs/controllers.md: remove it and --resume evaluates that batch again)."""
    try:
        saved = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{path}: damaged ({type(exc).__name__}), not the objectives "
                          "scorpio tune wrote; remove it to evaluate this batch again") from None
    objs = saved.get("objectives") if isinstance(saved, dict) else None
    if (not isinstance(saved.get("spec_hash") if isinstance(saved, dict) else None, str)
            or not isinstance(objs, list) or len(objs) != n
            or not all(isinstance(o, dict) and {"effort", "rejection", "falls", "unsettled"}
                       <= set(o) for o in objs)):
        raise ConfigError(f"{path}: not the objectives of this batch that scorpio tune "
                          f"wrote (expected spec_hash and {n} objectives); remove it to "
                          "evaluate this batch again")
    return saved


class _Search:
    """One seed's search: TPE batches, then the convergence phases, every evaluation a
    batch ``OUT/batches/bNNN`` of the batch engine (numbered in the order they run, so
    ``--resume`` reads finished ones back and the study equals an uninterrupted one)."""

    def __init__(self, study_def: dict, seed: int, out: Path, budget: int, *,
                 executor: Mapping[str, Any], resume: bool, keep_runs: bool,
                 progress: Callable[[int], None] | None, say: Callable[[str], None],
                 min_evaluations: int, objective: Objective | None = None,
                 plant: Mapping[str, Any] | None = None,
                 batch_size: int = BATCH_SIZE) -> None:
        import optuna

        self.optuna = optuna
        self.d, self.seed, self.out, self.budget = study_def, seed, out, budget
        self.executor, self.resume, self.keep_runs = executor, resume, keep_runs
        self.progress, self.say, self.min_evaluations = progress, say, min_evaluations
        self.objective = objective
        self.batch_size = int(batch_size)
        self.plant = dict(plant or {})
        self.space = dict(study_def["space"])
        self.boxes = [{"evaluations": 0, "space": {k: list(v) for k, v in self.space.items()}}]
        self.records: list[dict] = []
        self.batch = 0
        self._new_study()
        if study_def.get("start") and len(study_def["start"]) == len(self.space):
            # the study's documented starting point (spaces.toml [NAME.start]) is its
            # first trial: each study starts from where its controller's last one ended
            self.study.enqueue_trial(dict(study_def["start"]))

    # -- the optuna study over the current box -------------------------------------------
    def _dists(self) -> dict:
        fd = self.optuna.distributions.FloatDistribution
        return {k: fd(lo, hi, log=True) for k, (lo, hi) in self.space.items()}

    def _new_study(self) -> None:
        """A study over the current box holding every evaluation so far (a widened box
        changes the distributions, which optuna's multivariate TPE needs the same for all
        trials: the trials are added again under the new ones, which contain them)."""
        self.study = self.optuna.create_study(directions=["minimize", "minimize"],
                                              sampler=_sampler(self.seed))
        for r in self.records:
            self._add(r)

    def _add(self, r: dict) -> None:
        t = self.optuna.trial.create_trial(
            params={k: r[f"p.{k}"] for k in self.space}, distributions=self._dists(),
            values=[r["effort"], r["rejection"]],
            constraints={"falls": r["falls"], "unsettled": r["unsettled"]})
        self.study.add_trial(t)

    @property
    def n(self) -> int:
        return len(self.records)

    def left(self) -> int:
        return self.budget - self.n

    # -- evaluations ---------------------------------------------------------------------
    def evaluate(self, points: list[dict[str, float]], phase: str,
                 asked: list | None = None) -> list[dict]:
        """Evaluate ``points`` (rounded to 4 digits) as the next batch; record and return
        their rows. ``asked``: optuna's trials of a TPE batch (told their results);
        otherwise the evaluations are added to the optuna study as finished trials."""
        from scorpio.controllers import make_controller

        base = self.n
        trials = []
        for i, p in enumerate(points):
            point = {k: round_sig(p[k]) for k in self.space}
            over = expand(self.d["base"], point)
            try:
                make_controller(self.d["base"], {**self.d["set"], **over})
            except ConfigError:
                over = None  # e.g. an ESO the stability check refuses
            trials.append({"number": base + i, "point": point, "overrides": over})
        if self.objective is not None:
            objs = [obj.evaluate_failed() if t["overrides"] is None else
                    dict(self.objective(t["point"])) for t in trials]
            if self.progress:
                self.progress(len(trials))
        else:
            objs = _run_batch(f"tune-{self.d['name']}-b{self.batch:03d}", self.d, trials,
                              self.out / "batches" / f"b{self.batch:03d}", self.executor,
                              self.resume, self.keep_runs, self.progress, self.plant)
        rows = []
        for i, (tr, o) in enumerate(zip(trials, objs, strict=True)):
            row = {"number": tr["number"], "batch": self.batch, "phase": phase,
                   **{f"p.{k}": v for k, v in tr["point"].items()},
                   "valid": tr["overrides"] is not None, **o}
            if asked is not None:
                t = asked[i]
                t.set_constraint("falls", o["falls"])
                t.set_constraint("unsettled", o["unsettled"])
                self.study.tell(t, [o["effort"], o["rejection"]])
            self.records.append(row)
            if asked is None:
                self._add(row)
            rows.append(row)
        self.batch += 1
        return rows

    def tpe_batch(self) -> None:
        k = min(self.batch_size, self.left())
        dists = self._dists()
        asked = [self.study.ask(dists) for _ in range(k)]
        assert [t.number for t in asked] == list(range(self.n, self.n + k))
        self.evaluate([t.params for t in asked], "tpe", asked)

    def trials(self) -> pd.DataFrame:
        df = pd.DataFrame(self.records)
        feasible = df[df["feasible"] > 0]
        front = set(nondominated(feasible)) if len(feasible) else set(nondominated(df))
        df["pareto"] = df["number"].isin(front)
        df["picked"] = df["number"] == pick(df)
        return df

    # -- the phases ----------------------------------------------------------------------
    def refine(self, df: pd.DataFrame) -> dict[str, Any]:
        """Criterion 3: a CMA-ES (the ``cma`` package) from each feasible front point (at
        most :data:`REFINE_POINTS`, spread along the front, the pick among them), in
        the log-box scaled to [0, 1], minimising :func:`~.convergence.refinement_score`
        (the gain in one objective without a loss in the other). All the front points'
        generations run together, one batch per generation."""
        import cma

        front = _spread(df[df["pareto"] & (df["feasible"] > 0)], REFINE_POINTS,
                        picked_number(df))
        keys = list(self.space)
        lo = np.log([self.space[k][0] for k in keys])
        width = np.log([self.space[k][1] for k in keys]) - lo
        need = len(front) * refine_popsize(len(keys)) * REFINE_GENERATIONS
        if not len(front) or need > self.left():
            return {"met": None, "value": None, "limit": conv.IMPROVEMENT,
                    "detail": f"not run: {need} evaluations needed, {self.left()} left"}
        es, anchors = [], []
        for j, (_, r) in enumerate(front.iterrows()):
            u0 = (np.log([r[f"p.{k}"] for k in keys]) - lo) / width
            es.append(cma.CMAEvolutionStrategy(
                np.clip(u0, 0.0, 1.0).tolist(), REFINE_SIGMA,
                {"seed": self.seed * 1000 + self.batch * 31 + j + 1, "bounds": [0.0, 1.0],
                 "popsize": refine_popsize(len(keys)), "verbose": -9}))
            anchors.append((float(r["effort"]), float(r["rejection"]), int(r["number"])))
        best = [0.0] * len(es)
        found = [None] * len(es)
        for _ in range(REFINE_GENERATIONS):
            asks = [e.ask() for e in es]
            pts = [{k: float(math.exp(lo[i] + width[i] * u[i])) for i, k in enumerate(keys)}
                   for us in asks for u in us]
            rows = iter(self.evaluate(pts, "refine"))
            for j, (e, us) in enumerate(zip(es, asks, strict=True)):
                p = anchors[j][:2]
                scores = []
                for _u in us:
                    row = next(rows)
                    q = (row["effort"], row["rejection"])
                    scores.append(conv.refinement_score(p, q, row["feasible"] > 0))
                    g = conv.improvement(p, q, row["feasible"] > 0)
                    if g > best[j]:
                        best[j], found[j] = g, row["number"]
                e.tell(us, scores)
        j = int(np.argmax(best))
        met = best[j] <= conv.IMPROVEMENT
        return {"met": bool(met), "value": best[j], "limit": conv.IMPROVEMENT,
                "front_points": len(es), "evaluations": len(es) * REFINE_GENERATIONS
                * refine_popsize(len(keys)),
                "detail": (f"CMA-ES from {len(es)} front points: best gain {best[j]:.2%} "
                           f"(trial {found[j]} from trial {anchors[j][2]})" if found[j] is not None
                           else f"CMA-ES from {len(es)} front points: no gain")
                + f" ({'≤' if met else '>'} {conv.IMPROVEMENT:.0%})"}

    def neighbours(self, df: pd.DataFrame) -> dict[str, Any]:
        """Criterion 4: every one-parameter neighbour of the pick (× and ÷ 1.5 and 3, both
        box edges) evaluated; none may be feasible and better by more than 1 % in one
        objective while not worse in the other."""
        row = df[df["picked"]].iloc[0]
        point = {k: float(row[f"p.{k}"]) for k in self.space}
        moves = conv.neighbours(point, self.space)
        if len(moves) > self.left():
            return {"met": None, "value": None, "limit": conv.IMPROVEMENT,
                    "detail": f"not run: {len(moves)} evaluations needed, {self.left()} left"}
        rows = self.evaluate([m[2] for m in moves], "neighbour")
        p = (float(row["effort"]), float(row["rejection"]))
        gains = [(conv.improvement(p, (r["effort"], r["rejection"]), r["feasible"] > 0), m, r)
                 for m, r in zip(moves, rows, strict=True)]
        g, m, r = max(gains, key=lambda x: x[0])
        met = g <= conv.IMPROVEMENT
        return {"met": bool(met), "value": g, "limit": conv.IMPROVEMENT,
                "pick": int(row["number"]), "evaluations": len(moves),
                "detail": (f"{len(moves)} neighbours of trial {int(row['number'])}: best "
                           + (f"{m[0]} {m[1]} (trial {r['number']}) gains {g:.2%}" if g > 0
                              else "gains nothing")
                           + f" ({'≤' if met else '>'} {conv.IMPROVEMENT:.0%})")}

    def box_edges(self, df: pd.DataFrame) -> dict[str, Any]:
        """Criterion 2: no picked parameter within 2 % of a soft edge of its log-box (a
        soft edge there is widened by the caller); an edge that is the parameter's hard
        limit (``spaces.toml``) holds with its reason."""
        row = df[df["picked"]].iloc[0]
        at = conv.edges({k: float(row[f"p.{k}"]) for k in self.space}, self.space,
                        self.d["limits"])
        soft = [e for e in at if not e["hard"]]
        hard = [e for e in at if e["hard"]]
        text = ", ".join(f"{e['key']} at its {e['side']} edge" for e in soft) or "none"
        return {"met": not soft, "edges": at, "value": len(soft), "limit": 0,
                "detail": f"soft edges: {text}" + (
                    "; at hard limits: " + ", ".join(
                        f"{e['key']} ({e['side']}: {self.d['limit_reasons'].get(e['key'], '')})"
                        for e in hard) if hard else "")}

    def _widen(self, edges: list[dict[str, Any]]) -> None:
        """Widen the box at the pick's soft ``edges`` (:func:`~.convergence.widen`), record
        the new box and rebuild TPE's study on it (criterion 2's consequence)."""
        self.space = conv.widen(self.space, edges, self.d["limits"])
        self.boxes.append({"evaluations": self.n,
                           "space": {k: list(v) for k, v in self.space.items()}})
        self.say(f"[seed {self.seed}] box widened: " + ", ".join(
            f"{e['key']} {list(self.space[e['key']])}" for e in edges if not e["hard"]))
        self._new_study()

    def run(self) -> tuple[pd.DataFrame, dict[str, Any]]:
        """Search until criteria 1-4 hold in one round, or the budget is spent.

        A round, once TPE's hypervolume is flat or every :data:`ROUND_EVALUATIONS` of TPE
        (from ``min_evaluations`` on): the box edges (a soft edge widens the box, and TPE
        goes on), the refinement (a gain above 1 %: TPE goes on from the new front), the
        pick's neighbours (one that dominates by more than 1 %: again; a new pick within
        1 %: its own edges and neighbours, up to :data:`PICK_RECHECKS` times in the round),
        and the hypervolume read again on everything; the study has converged when the
        hypervolume was flat at the round's start and all four hold. Each reading records the
        evaluation count it was taken at (``at``); one met in an earlier round than the
        last is reported stale, not met."""
        crit: dict[str, Any] = {}

        def read(name: str, r: dict[str, Any]) -> bool:
            crit[name] = {**r, "at": self.n}
            self.say(f"[seed {self.seed}] {name}: {r['detail']}")
            return r["met"] is True

        round_start = 0
        while True:
            since = 0
            while self.left() > 0:
                self.tpe_batch()
                since += self.batch_size
                # the hypervolume needs the objectives only, not the front and pick that
                # trials() derives (an O(n) pass per batch)
                if conv.hypervolume_criterion(pd.DataFrame(self.records),
                                              self.min_evaluations)["met"] \
                        or (self.n >= self.min_evaluations and since >= ROUND_EVALUATIONS):
                    break
            df = self.trials()
            round_start = self.n  # a round: the readings of criteria 1-4 in a row
            hv_met = read("hypervolume", conv.hypervolume_criterion(df, self.min_evaluations))
            if self.left() <= 0 and not hv_met:
                break  # the budget is spent
            if not read("box_edges", self.box_edges(df)):
                # first, as it costs nothing: a pick held by its box is widened before the
                # refinement spends evaluations inside the box that holds it
                self._widen(crit["box_edges"]["edges"])
                continue
            if not read("refinement", self.refine(df)):
                if crit["refinement"]["met"] is None:
                    break
                continue  # a better point joined the front: search on from there
            df = self.trials()
            picked = picked_number(df)
            if not read("neighbours", self.neighbours(df)):
                if crit["neighbours"]["met"] is None:
                    break
                continue
            df = self.trials()
            # A neighbour within 1 % (or a point the refinement or the neighbours added)
            # may have become the pick: its own box edges and neighbours are read in this
            # round, without a new stretch of TPE. Restarting the round instead never
            # ended on a flat front: the LQR study's rounds at 1,600-2,800 evaluations each
            # met criteria 1-4 and then moved the pick by a 0.04 % neighbour.
            restart = stop = False
            for _ in range(PICK_RECHECKS):
                now = picked_number(df)
                if now == picked:
                    break
                picked = now
                if not read("box_edges", self.box_edges(df)):
                    self._widen(crit["box_edges"]["edges"])
                    restart = True
                    break
                if not read("neighbours", self.neighbours(df)):
                    stop, restart = crit["neighbours"]["met"] is None, True
                    break
                df = self.trials()
            else:
                # the pick still moving after PICK_RECHECKS re-checks: search on
                restart = picked_number(df) != picked
            if stop:
                break
            if restart:
                continue
            if hv_met and read("hypervolume",
                               conv.hypervolume_criterion(df, self.min_evaluations)):
                break  # all four held in one round, with nothing evaluated in between
        df = self.trials()
        for c in conv.CRITERIA[:4]:
            r = crit.get(c)
            if r is None:
                crit[c] = {"met": None, "value": None, "at": None,
                           "detail": "not reached: the budget was spent first"}
            elif r["met"] is True and r["at"] < round_start:
                crit[c] = {**r, "met": None, "detail": f"stale: met at {r['at']} evaluations, "
                           f"before the last round ({r['detail']})"}
        return df, {"criteria": crit, "evaluations": self.n,
                    "hypervolume": conv.hypervolume(conv.feasible_points(df)),
                    "hypervolume_history": conv.hypervolume_history(df),
                    "boxes": self.boxes, "space": {k: list(v) for k, v in self.space.items()}}


def picked_number(trials: pd.DataFrame) -> int:
    """The trial number of a study's pick (the row of ``trials`` whose ``picked`` is set)."""
    return int(trials.loc[trials["picked"], "number"].iloc[0])


def _spread(front: pd.DataFrame, k: int, picked: int) -> pd.DataFrame:
    """At most ``k`` points of ``front`` spread along it: both ends, the pick, and the
    rest evenly by their rank in effort (a long front of a converging study holds many
    points a fraction of a percent apart; a refinement from each would cost thousands of
    evaluations and find what its neighbour's refinement finds)."""
    f = front.sort_values(["effort", "number"]).reset_index(drop=True)
    if len(f) <= k:
        return f
    idx = {int(round(x)) for x in np.linspace(0, len(f) - 1, k - 1)}
    idx |= set(f.index[f["number"] == picked])
    return f.loc[sorted(idx)]


def refine_popsize(d: int) -> int:
    """The refinement's CMA-ES population for ``d`` parameters: cma's default, 4 + 3 ln d."""
    return 4 + int(3 * math.log(max(d, 1)))


#: The refinement's CMA-ES step (of the log-box scaled to [0, 1]) and its generations
#: from each front point.
REFINE_SIGMA = 0.05
#: TPE evaluations after which a round (box edges, refinement, neighbours) runs even if
#: the hypervolume still grows: TPE alone can creep for thousands of evaluations in a
#: narrow valley (the PID study: rejection 0.255 rad after 720, while one parameter of an
#: old pick moved alone gives 0.092), where the local refinement walks straight down it.
ROUND_EVALUATIONS = 240
#: How often, within one round, a pick moved by the neighbours (within 1 %) has its own box
#: edges and neighbours read before the round gives up and TPE searches on.
PICK_RECHECKS = 3
#: The refinement starts from at most this many front points (:func:`_spread`).
REFINE_POINTS = 8
REFINE_GENERATIONS = 3


def run_study(name: str, budget: int, seed: int, out: str | Path, *,
              executor: Mapping[str, Any] | None = None, resume: bool = False,
              keep_runs: bool = False, command: str | None = None,
              progress: Callable[[int], None] | None = None,
              temp_inside: bool = False, seeds: int = 2,
              min_evaluations: int = conv.MIN_EVALUATIONS,
              say: Callable[[str], None] | None = None,
              keys: Sequence[str] | None = None,
              objective: Objective | None = None,
              start: Mapping[str, float] | None = None,
              plant: str | Path | None = None,
              batch_size: int = BATCH_SIZE) -> dict[str, Any]:
    """Run the tuning study of ``name`` until it converges, and write ``out``.

    The search (module docstring) runs until the convergence criteria of
    :mod:`~.convergence` hold together — the hypervolume flat over the last quarter, a
    CMA-ES refinement from the front (at most :data:`REFINE_POINTS` of its points) that
    gains nothing, no one-parameter
    neighbour of the pick that dominates it, no picked parameter at a soft box edge (the
    box widens and the search goes on) — or ``budget`` evaluations are spent. With
    ``seeds`` = 2 a second, independent study (sampler seed ``seed + 1``) runs into
    ``out/seedN`` and the two are compared (criterion 5). ``study.json``'s
    ``convergence`` records every criterion, the evaluations used and the box history;
    the study has converged when all five are met.

    Parameters
    ----------
    name : str
        A table of ``data/tuning/spaces.toml`` (controller or ANC ablation).
    budget : int
        At most this many closed-loop evaluations per seed (each runs every scenario of
        ``SCENARIOS``); the study stops earlier when it has converged.
    seed : int
        Sampler seed: the same seed gives the same study, bit for bit.
    out : path
        Study directory; must be new or empty unless ``resume``.
    executor : mapping, optional
        ``workers``, ``scheduler``, ``dask_local`` or ``lockstep`` for the batch engine
        (:func:`scorpio.pipeline.batch.engine.run_batch`).
    resume : bool
        Continue a study in ``out``: finished batches are read back, unfinished ones
        resumed by the batch engine (the result equals an uninterrupted study).
    progress : callable, optional
        ``progress(n)`` after ``n`` more evaluations finished.
    temp_inside : bool
        Put this process's temporary files (multiprocessing's ``pymp-*`` directory of
        the workers' forkserver) in ``OUT/.tmp``, emptied at the start of each run, so
        that a killed study leaves nothing in the system's temporary directory. For a
        process that ends with the study (the CLI): it sets :data:`tempfile.tempdir`.
    seeds : int
        1 or 2: the second seed's study for criterion 5 (with 1 it is not met).
    min_evaluations : int
        The hypervolume criterion is read from this many evaluations on.
    say : callable, optional
        ``say(line)`` for each convergence reading as the study goes (the CLI prints them
        on stderr).
    keys : sequence of str, optional
        Search only these keys of the space (the others keep the controller's shipped
        values); all of them by default.
    objective : callable, optional
        ``objective(point) -> {"effort", "rejection", "feasible", "falls", "unsettled"}``
        in place of the closed-loop evaluation: the same procedure on a function whose
        optimum is known (how the tests check the procedure itself); nothing is simulated.
    start : mapping, optional
        The first trial's point (key -> value, clipped to the box); default the study's
        ``[NAME.start]`` of ``spaces.toml``; ``{}`` starts from TPE's own draws.
    batch_size : int
        Trials per TPE ask-batch (default :data:`BATCH_SIZE`, what every committed study
        uses; recorded in ``study.json``): smaller batches let a test's short synthetic
        study (``objective``) use TPE's sequential updates more often.
    plant : path, optional
        A plant parameter file (``scorpio identify``'s ``identified.toml``): every run of
        every evaluation uses its values (the precedence in the module docstring). Read
        and checked before anything is written; recorded as ``study.json``'s ``plant``
        and ``OUT/plant.json`` (path as given, values, hash:
        :func:`scorpio.pipeline.sim.plant_file.plant_record`). ``resume`` of a study run
        on another plant, or on the default one, is refused (one line naming both).
        Default: the FMU's default plant (nothing recorded, as before).

    Returns
    -------
    dict
        The content of ``study.json``.
    """
    check_budget(budget, yes=True)  # the CLI asked for the confirmation
    check_seed(seed)
    if seeds not in (1, 2):
        raise ConfigError(f"--seeds: expected 1 or 2, got {seeds}")
    if seeds == 2:
        check_seed(seed + 1)
    study_def = load_space(name)
    if keys is not None:
        unknown = [k for k in keys if k not in study_def["space"]]
        if unknown or not keys:
            raise ConfigError(f"keys: {', '.join(unknown) or 'none given'}: not in the space "
                              f"of {name} ({', '.join(study_def['space'])})")
        study_def["space"] = {k: study_def["space"][k] for k in keys}
        study_def["start"] = {k: v for k, v in study_def["start"].items() if k in keys}
    if start is not None:
        bad = [k for k in start if k not in study_def["space"]]
        if bad:
            raise ConfigError(f"start: {', '.join(bad)}: not in the space of {name}")
        study_def["start"] = {k: min(max(float(v), study_def["space"][k][0]),
                                     study_def["space"][k][1]) for k, v in start.items()}
    plant_rec = None
    if plant is not None:
        from scorpio.pipeline.sim.plant_file import plant_record

        plant_rec = plant_record(plant)  # a missing or bad file: one line, nothing written
    out = Path(out)
    if resume:
        check_resume_plant(out, plant_rec)
        if plant_rec is not None and (out / PLANT_FILE).is_file():
            # the same plant (its hash): the study keeps the record it was started with,
            # so that a resumed study's files equal an uninterrupted one's, whatever path
            # the file is given under now
            plant_rec = study_plant(out)[1]
    if not resume and out.is_dir() and not out.is_symlink() and any(out.iterdir()):
        raise ConfigError(f"{out}: exists and is not empty; add --resume to continue the "
                          f"study there or choose another --out")
    # the output policy (pipeline/output.py): a file, a symbolic link or a directory that
    # scorpio tune did not write is refused with one line, never replaced
    claim_output(out, "tune", inputs=[plant] if plant is not None else ())
    if plant_rec is not None and not (out / PLANT_FILE).is_file():
        from scorpio.pipeline.sim.rundir import write_json

        write_json(out / PLANT_FILE, plant_rec)
    plant_set = {f"plant.{k}": v for k, v in (plant_rec or {}).get("values", {}).items()}
    if temp_inside:
        _temp_inside(out)
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    say = say or (lambda line: None)
    runs = []
    for k in range(seeds):
        d = out if k == 0 else out / f"seed{seed + k}"
        d.mkdir(parents=True, exist_ok=True)
        s = _Search(study_def, seed + k, d, budget, executor=executor or {}, resume=resume,
                    keep_runs=keep_runs, progress=progress, say=say,
                    min_evaluations=min_evaluations, objective=objective, plant=plant_set,
                    batch_size=batch_size)
        runs.append((d, seed + k, *s.run()))
    infos = [_study_info(study_def, budget, sd, df, c, command, name, plant_rec, batch_size)
             for _, sd, df, c in runs]
    if seeds == 2:
        a, b = ({"seed": i["seed"], "hypervolume": i["convergence"]["hypervolume"],
                 "picked": i["picked"]} for i in infos)
        sc = conv.seeds_criterion(a, b)
        say(f"seeds: {sc['detail']}")
    else:
        sc = {"met": None, "value": None, "limit": conv.SEED_AGREEMENT,
              "detail": "not run: one seed (--seeds 1)"}
    for (d, _, df, _), info in zip(runs, infos, strict=True):
        info["convergence"]["criteria"]["seeds"] = sc
        c = info["convergence"]
        c["converged"] = all(c["criteria"][k]["met"] is True for k in conv.CRITERIA)
        _write_study(d, df, info)
    say(f"{name}: {'converged' if infos[0]['convergence']['converged'] else 'NOT converged'}"
        f" after {', '.join(str(i['n_trials']) for i in infos)} evaluations")
    return infos[0]


def _study_info(study_def: dict, budget: int, seed: int, trials_df: pd.DataFrame,
                c: dict, command: str | None, name: str,
                plant: Mapping[str, Any] | None = None,
                batch_size: int = BATCH_SIZE) -> dict[str, Any]:
    """``study.json`` of one seed's search (``convergence`` without criterion 5 yet);
    ``plant``: the plant file's record, the key ``plant`` (absent: the FMU's default
    plant, so that the studies run before it keep their bytes), and ``--plant PATH`` at
    the end of the command (the path it was started with)."""
    import optuna

    space = c["space"]
    picked = picked_number(trials_df)
    row = trials_df.set_index("number").loc[picked]
    point = {k: float(row[f"p.{k}"]) for k in space}
    overrides = {**study_def["set"], **expand(study_def["base"], point)}
    return {
        "name": name, "base": study_def["base"], "variant": study_def["variant"],
        "set": study_def["set"], "space": space, "initial_space":
        {k: list(v) for k, v in study_def["space"].items()},
        "space_file": "data/tuning/spaces.toml", "budget": budget, "seed": seed,
        "sampler": {"name": "optuna.samplers.TPESampler", "multivariate": True,
                    "constant_liar": True, "n_startup_trials": N_STARTUP,
                    "batch_size": batch_size, "optuna": optuna.__version__},
        "refinement": {"name": "cma.CMAEvolutionStrategy", "sigma0": REFINE_SIGMA,
                       "generations": REFINE_GENERATIONS,
                       "popsize": refine_popsize(len(space))},
        "scenarios": {k: {"scenario": v[0], "set": v[1]} for k, v in obj.SCENARIO_RUNS.items()},
        "scenario_seed": SEED_RUNS,
        "objectives": {
            "effort": f"RMS wheel current over the {obj.EFFORT_WINDOW} s after the release "
                      f"in {obj.EFFORT_SCENARIO}, A (minimised)",
            "rejection": f"sum over the scenarios of the mean of |theta - theta_eq| + "
                         f"{obj.W_X} |x - x(t_d)| from the disturbance t_d to the end, rad "
                         f"(minimised)",
            "falls": f"a fall costs effort {obj.I_MAX} + (T - t_fall) A and rejection "
                     f"+{obj.FALL_PENALTY} + (T - t_fall)/T rad; infeasible",
            "settling": f"constraint: |theta - theta_eq| < {obj.SETTLE_TOL} rad from "
                        f"{obj.SETTLE_AFTER} s after each disturbance to the next; infeasible "
                        f"otherwise"},
        "pick_rule": PICK_RULE,
        "picked": {"number": picked, "params": point, "overrides": overrides,
                   "effort": float(row["effort"]), "rejection": float(row["rejection"])},
        "n_trials": len(trials_df), "n_front": int(trials_df["pareto"].sum()),
        "n_feasible": int((trials_df["feasible"] > 0).sum()),
        "front_feasible": bool((trials_df.loc[trials_df["pareto"], "feasible"] > 0).all()),
        "convergence": {"converged": False, "evaluations": c["evaluations"],
                        "criteria": c["criteria"], "reference_point":
                        list(conv.REFERENCE_POINT), "hypervolume": c["hypervolume"],
                        "hypervolume_history": c["hypervolume_history"], "boxes": c["boxes"]},
        "command": (command or f"scorpio tune {name} --budget {budget} --seed {seed}")
        + (f" --plant {shlex.quote(plant['path'])}" if plant is not None else ""),
        **({"plant": dict(plant)} if plant is not None else {}),
    }


def _write_study(out: Path, trials_df: pd.DataFrame, info: dict) -> None:
    front = trials_df[trials_df["pareto"]].sort_values(["effort", "number"])
    _write_parquet(trials_df, out / "trials.parquet")
    _write_parquet(front.reset_index(drop=True), out / "front.parquet")
    from scorpio.pipeline.sim.rundir import write_json

    write_json(out / "study.json", info)
    write_selected(info, out / "selected.toml")
    from scorpio.pipeline.tuning.fronts import plot_fronts

    plot_fronts([out], out / "front.png", history=True)


def nondominated(trials: pd.DataFrame) -> list[int]:
    """Trial numbers of the (effort, rejection) non-dominated set, both minimised."""
    out, best = [], math.inf
    for _, r in trials.sort_values(["effort", "rejection", "number"]).iterrows():
        if r["rejection"] < best:
            out.append(int(r["number"]))
            best = r["rejection"]
    return out


def pick(trials: pd.DataFrame, slack: float = REJECTION_SLACK) -> int:
    """The trial number the rule picks from the front (:data:`PICK_RULE`).

    ``trials`` needs ``number``, ``effort``, ``rejection`` and ``pareto``; with no
    feasible point the front is empty and the rule is applied to every trial.
    """
    front = trials[trials["pareto"]]
    if front.empty:
        front = trials
    best = float(front["rejection"].min())
    ok = front[front["rejection"] <= best * (1.0 + slack)]
    return int(ok.sort_values(["effort", "number"]).iloc[0]["number"])


def _write_parquet(df: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)


def write_selected(info: Mapping[str, Any], path: Path) -> None:
    """The picked point as a complete parameter file of ``data/controllers/`` format."""
    from scorpio.controllers.params import load_params

    params = load_params(info["base"], overrides=dict(info["picked"]["overrides"]))
    lines = [f"# {info['base']} parameters picked by `{info['command']}`",
             f"# rule: {info['pick_rule']}",
             f"# trial {info['picked']['number']}: effort {info['picked']['effort']:.4g} A, "
             f"rejection {info['picked']['rejection']:.4g} rad"]
    for table, values in params.items():
        lines += ["", f"[{table}]"]
        for k, v in values.items():
            lines.append(f"{k} = {_toml_value(v)}")
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return json.dumps(v)


def update_parameter_file(path: str | Path, overrides: Mapping[str, Any],
                          header: str | None = None) -> None:
    """Set dotted ``overrides`` (``attitude.kp``) in a parameter file, keeping its comments.

    Each ``key = value`` line of the named table gets the new value (the line's comment
    stays); ``header`` replaces the file's leading comment line that starts with
    ``# Tuned`` or ``# Gains`` (the provenance line), or is inserted after the first line.
    How the shipped ``data/controllers/*.toml`` are set to a study's picked point.
    """
    import re

    path = Path(path)
    lines = path.read_text().splitlines()
    todo = dict(overrides)
    table = None
    for i, line in enumerate(lines):
        m = re.match(r"\s*\[([^\]]+)\]", line)
        if m:
            table = m.group(1).strip()
            continue
        m = re.match(r"(\s*)([A-Za-z0-9_]+)(\s*=\s*)([^#]*?)(\s*)(#.*)?$", line)
        if m and table and f"{table}.{m.group(2)}" in todo:
            new = _toml_value(todo.pop(f"{table}.{m.group(2)}"))
            pad = max(1, len(m.group(4)) + len(m.group(5)) - len(new)) if m.group(6) else 0
            lines[i] = f"{m.group(1)}{m.group(2)}{m.group(3)}{new}{' ' * pad}{m.group(6) or ''}"
    if todo:
        raise ConfigError(f"{path}: no line for {', '.join(sorted(todo))}")
    if header is not None:
        for i, line in enumerate(lines):
            if not line.startswith("#"):
                lines.insert(1, header)
                break
            if line.startswith(("# Tuned", "# Gains", "# Picked")):
                lines[i] = header
                break
    path.write_text("\n".join(lines) + "\n")
