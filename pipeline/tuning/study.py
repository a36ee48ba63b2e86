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
``front.png``; ``batches/bNNN/`` the engine's batch directories (their run directories
are removed once read unless ``keep_runs``; ``objectives.json`` lets ``resume`` skip a
finished batch).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scorpio.config import load_toml
from scorpio.data import data_path
from scorpio.errors import ConfigError
from scorpio.pipeline.output import claim_output
from scorpio.pipeline.tuning import objectives as obj

SPACES_FILE = data_path("tuning", "spaces.toml")
VARIANTS_FILE = data_path("batches", "paper.toml")
BATCH_SIZE = 10
N_STARTUP = 20
REJECTION_SLACK = 0.10
SEED_RUNS = 0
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
    """The study definition of ``name``: ``base``, ``variant``, ``set``, ``space``.

    ``set`` holds the fixed controller overrides of the variant (from
    ``data/batches/paper.toml``), ``space`` maps each searched key to ``(low, high)``.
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
    box = {}
    for k, v in space.items():
        if k in drop:
            continue
        if (not isinstance(v, list) or len(v) != 2 or not all(isinstance(x, (int, float))
                                                            for x in v) or not 0 < v[0] < v[1]):
            raise ConfigError(f"{SPACES_FILE}: key '{name}.space.{k}': expected "
                              f"[low, high] with 0 < low < high, got {v!r}")
        box[k] = (float(v[0]), float(v[1]))
    return {"name": name, "base": base, "variant": variant, "set": fixed, "space": box}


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
               progress: Callable[[int], None] | None) -> list[dict[str, float]]:
    """Evaluate ``trials`` (their ``overrides``) as one batch; return their objectives."""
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
                                overrides={**sc_over, **over}))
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

        df = run_batch(spec, out, resume=resume, logs="none", progress=on_progress,
                       summary=False, **executor)
        by_label = {r["label"]: r for r in df.to_dict("records")}
    durations = {s: float(scenario_mod.load(shipped, sc_over)["duration"])
                 for s, (shipped, sc_over) in obj.SCENARIO_RUNS.items()}
    result = []
    for tr in trials:
        if tr["overrides"] is None:
            result.append(obj.evaluate_runs({s: (None, durations[s]) for s in obj.SCENARIOS}))
            continue
        parts = {}
        for r in runs:
            if not r.label.endswith(f"/t{tr['number']:04d}"):
                continue
            row = by_label.get(r.label, {})
            ts = None
            if row.get("status") == "complete":
                ts = pd.read_parquet(out / "runs" / r.dirname() / "timeseries.parquet",
                                     columns=["t", "x", "theta", "theta_eq", "i_left",
                                              "i_right", "i_ref_left", "i_ref_right",
                                              "fallen", "support", "F_push", "payload_mass"])
                refs = ts[["i_ref_left", "i_ref_right"]].to_numpy()
                if not np.isfinite(refs).all():
                    ts = None
            name = r.label.split("/", 1)[0]
            parts[name] = (ts, durations[name])
        result.append(obj.evaluate_runs(parts))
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


def run_study(name: str, budget: int, seed: int, out: str | Path, *,
              executor: Mapping[str, Any] | None = None, resume: bool = False,
              keep_runs: bool = False, command: str | None = None,
              progress: Callable[[int], None] | None = None,
              temp_inside: bool = False) -> dict[str, Any]:
    """Run the tuning study of ``name`` and write ``out`` (see the module docstring).

    Parameters
    ----------
    name : str
        A table of ``data/tuning/spaces.toml`` (controller or ANC ablation).
    budget : int
        Closed-loop evaluations (each runs every scenario of ``SCENARIOS``).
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

    Returns
    -------
    dict
        The content of ``study.json``.
    """
    import optuna

    from scorpio.controllers import make_controller

    check_budget(budget, yes=True)  # the CLI asked for the confirmation
    check_seed(seed)
    study_def = load_space(name)
    out = Path(out)
    if not resume and out.is_dir() and not out.is_symlink() and any(out.iterdir()):
        raise ConfigError(f"{out}: exists and is not empty; add --resume to continue the "
                          f"study there or choose another --out")
    # the output policy (pipeline/output.py): a file, a symbolic link or a directory that
    # scorpio tune did not write is refused with one line, never replaced
    claim_output(out, "tune")
    if temp_inside:
        _temp_inside(out)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=_sampler(seed))
    space = study_def["space"]
    dists = {k: optuna.distributions.FloatDistribution(lo, hi, log=True)
             for k, (lo, hi) in space.items()}
    records = []
    n_done, b = 0, 0
    while n_done < budget:
        k = min(BATCH_SIZE, budget - n_done)
        asked = [study.ask(dists) for _ in range(k)]
        trials = []
        for t in asked:
            point = {key: round_sig(t.params[key]) for key in space}
            over = expand(study_def["base"], point)
            try:
                make_controller(study_def["base"], {**study_def["set"], **over})
            except ConfigError:
                over = None  # e.g. an ESO the stability check refuses
            trials.append({"number": t.number, "point": point, "overrides": over})
        objs = _run_batch(f"tune-{name}-b{b:03d}", study_def, trials,
                          out / "batches" / f"b{b:03d}", executor or {}, resume, keep_runs,
                          progress)
        for t, tr, o in zip(asked, trials, objs, strict=True):
            # a fall, a failure or a run that does not settle is infeasible: the
            # sampler and the front know it
            t.set_constraint("falls", o["falls"])
            t.set_constraint("unsettled", o["unsettled"])
            study.tell(t, [o["effort"], o["rejection"]])
            records.append({"number": tr["number"], "batch": b,
                            **{f"p.{key}": v for key, v in tr["point"].items()},
                            "valid": tr["overrides"] is not None, **o})
        n_done += k
        b += 1
    trials_df = pd.DataFrame(records)
    front_numbers = {t.number for t in study.best_trials}
    if not front_numbers:
        # no feasible trial (a tiny budget): optuna's best_trials is then empty; the
        # front of all trials is kept so that the study still names a point
        front_numbers = set(nondominated(trials_df))
    trials_df["pareto"] = trials_df["number"].isin(front_numbers)
    picked = pick(trials_df)
    trials_df["picked"] = trials_df["number"] == picked
    front = trials_df[trials_df["pareto"]].sort_values(["effort", "number"])
    row = trials_df.set_index("number").loc[picked]
    point = {k: float(row[f"p.{k}"]) for k in space}
    overrides = {**study_def["set"], **expand(study_def["base"], point)}
    info = {
        "name": name, "base": study_def["base"], "variant": study_def["variant"],
        "set": study_def["set"], "space": {k: list(v) for k, v in space.items()},
        "space_file": "data/tuning/spaces.toml", "budget": budget, "seed": seed,
        "sampler": {"name": "optuna.samplers.TPESampler", "multivariate": True,
                    "constant_liar": True, "n_startup_trials": N_STARTUP,
                    "batch_size": BATCH_SIZE, "optuna": optuna.__version__},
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
        "picked": {"number": int(picked), "params": point, "overrides": overrides,
                   "effort": float(row["effort"]), "rejection": float(row["rejection"])},
        "n_trials": len(trials_df), "n_front": int(trials_df["pareto"].sum()),
        "n_feasible": int((trials_df["feasible"] > 0).sum()),
        "front_feasible": bool((trials_df.loc[trials_df["pareto"], "feasible"] > 0).all()),
        "command": command or f"scorpio tune {name} --budget {budget} --seed {seed}",
    }
    _write_parquet(trials_df, out / "trials.parquet")
    _write_parquet(front.reset_index(drop=True), out / "front.parquet")
    from scorpio.pipeline.sim.rundir import write_json

    write_json(out / "study.json", info)
    write_selected(info, out / "selected.toml")
    from scorpio.pipeline.tuning.fronts import plot_fronts

    plot_fronts([out], out / "front.png")
    return info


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
