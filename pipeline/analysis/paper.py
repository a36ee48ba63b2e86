"""``scorpio paper``: the paper's five experiments, the claims table, the ablation table.

:func:`run_paper` runs the paper batch (``data/batches/paper.toml``: five scenarios ×
ANC, PID, LQR and four ANC ablations × seeds) into ``OUT/batch/`` with
:func:`scorpio.pipeline.batch.engine.run_batch`, then :func:`write_paper_report` writes
into ``OUT``:

* ``claims.md``, ``claims.json`` — the claims of ``data/claims.toml`` tested on the
  results (:func:`scorpio.pipeline.analysis.claims.evaluate_claims`);
* ``metrics.md`` — the median over seeds of the main metrics, per scenario × variant;
* ``ablation.md`` — the ANC without each of its parts against the ANC: which part earns
  which claim;
* ``figures/fig4a.png``, ``fig4b.png`` (mode switch), ``fig6.png`` (push), ``fig8.png``
  (centre-of-gravity change), ``fig9.png`` (loaded mode switch), ``fig10.png`` (loaded
  push): the first seed of each experiment, ANC solid, PID dotted, LQR dash-dot;
* ``conditions.md``, ``figures/claim_map_CN.png`` — each claim over the conditions the
  paper leaves open (``data/conditions.toml``, run as a second batch into
  ``OUT/conditions/``: :mod:`scorpio.pipeline.analysis.conditions`): the fraction of
  conditions in which it holds with its 95 % interval, the sensitivity of its verdict to
  each condition, a map over the two that move it most;
* ``index.html`` — the story: the claims table (one row per test: nominal verdict,
  fraction of conditions, the sides compared, A − B), the tuning fronts
  (when the caller draws them: ``fronts``), the claim maps, the paper-layout figures,
  then the method and the files.

Every table shows angles in degrees, thresholds included
(:func:`scorpio.pipeline.metrics.display_unit`; ``claims.json`` and the Parquet tables keep
radians). The figures use :data:`scorpio.pipeline.analysis.figures.CONTROLLER_STYLES`, the
same per-controller styles as ``scorpio compare``. Every file is written under a temporary
name and renamed.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.config import dotted
from scorpio.errors import ConfigError
from scorpio.pipeline import metrics as M
from scorpio.pipeline.analysis import claims as C
from scorpio.pipeline.analysis import conditions as K
from scorpio.pipeline.analysis import figures as F
from scorpio.pipeline.batch.spec import BatchSpec
from scorpio.pipeline.output import atomic_path, markdown_table, write_text_atomic

#: Default output directory.
DEFAULT_OUT = Path("results/paper")
#: The shipped batch ``scorpio paper`` runs.
BATCH = "paper"
#: The paper's experiments (section V), in order.
EXPERIMENTS: tuple[tuple[str, str], ...] = (
    ("mode_switch", "1. Mode switch from rest (V-A, Fig. 4)"),
    ("push_150N", "2. 150 N push while balancing (V-B, Figs. 5-6)"),
    ("cog_change", "3. Two 5 kg weights, centre-of-gravity change (V-C, Figs. 7-8)"),
    ("mode_switch_loaded", "4. Mode switch with a 5 kg weight (V-C, Fig. 9)"),
    ("push_loaded", "5. 150 N push with a 5 kg weight (V-C, Fig. 10)"),
    ("push_loaded_late", "5b. The same push 13 s after the weight, the ANC's balance "
     "estimate converged (C6)"),
)
#: Variants drawn in the figures (the paper's two, and the LQR as a third line).
FIGURE_VARIANTS = ("anc", "pid", "lqr")
#: Column order of the tables: the compared controllers, then the ANC ablations.
VARIANT_ORDER = ("anc", "pid", "lqr", "anc_no_adapt", "anc_no_cog", "anc_no_eso",
                 "anc_linear")
#: The ANC's parts removed by the ablation variants (data/batches/paper.toml).
ABLATIONS: dict[str, str] = {
    "anc_no_adapt": "adaptive regulator (eqs. 26-27)",
    "anc_no_cog": "centre-of-gravity compensator (eqs. 29-30)",
    "anc_no_eso": "extended state observer (eqs. 22-23)",
    "anc_linear": "fal nonlinear attitude law (eqs. 20-21)",
}
#: file stem -> (scenario, title, panels): the paper-layout figures.
PAPER_FIGURES: dict[str, tuple[str, str, tuple[F.Panel, ...]]] = {
    "fig4a": ("mode_switch", "Fig. 4(a): mode switch — pitch and pitch rate",
              (F.PITCH, F.PITCH_RATE)),
    "fig4b": ("mode_switch", "Fig. 4(b): mode switch — displacement and motor current",
              (F.DISPLACEMENT, F.CURRENT)),
    "fig6": ("push_150N", "Fig. 6: 150 N push — displacement, motor current, pitch",
             (F.DISPLACEMENT, F.CURRENT, F.PITCH)),
    "fig8": ("cog_change", "Fig. 8: two 5 kg weights — pitch, displacement, zero-offset angle",
             (F.PITCH, F.DISPLACEMENT, F.ZERO_OFFSET)),
    "fig9": ("mode_switch_loaded", "Fig. 9: mode switch with a 5 kg weight — pitch, pitch "
             "rate, displacement, motor current",
             (F.PITCH, F.PITCH_RATE, F.DISPLACEMENT, F.CURRENT)),
    "fig10": ("push_loaded", "Fig. 10: 150 N push with a 5 kg weight — displacement, "
              "motor current, pitch, zero-offset angle",
              (F.DISPLACEMENT, F.CURRENT, F.PITCH, F.ZERO_OFFSET)),
}
#: Metrics of metrics.md for every scenario (primary event, docs/metrics.md).
MAIN_METRICS = ("peak_pitch_error", "peak_pitch_rate", "pitch_overshoot", "pitch_crossings",
                "settling_time", "peak_current", "rms_current", "energy_abs",
                "max_displacement", "final_displacement", "final_speed", "fell")
#: Extra metrics of metrics.md per scenario.
EXTRA_METRICS: dict[str, tuple[str, ...]] = {
    "push_150N": ("rebound", "rebound_travel", "initial_rms_current", "time_at_limit"),
    "push_loaded": ("rebound", "rebound_travel", "zero_offset_error"),
    "push_loaded_late": ("rebound", "rebound_travel", "zero_offset_error"),
    "mode_switch": ("initial_rms_current", "initial_charge", "time_at_limit"),
    "mode_switch_loaded": ("initial_rms_current", "initial_charge", "time_at_limit"),
    "cog_change": ("zero_offset_error", "payload1_peak_pitch_error",
                   "payload1_final_displacement", "payload1_position_recovery",
                   "payload1_zero_offset_error", "payload1_zero_offset_convergence_time",
                   "payload2_final_speed", "payload2_speed_trend",
                   "payload2_max_displacement"),
}


@dataclass
class PaperReport:
    """What :func:`run_paper` / :func:`write_paper_report` produced.

    Attributes
    ----------
    out : Path
        The report directory.
    results : pandas.DataFrame
        The batch results (one row per run).
    claims : list of dict
        :func:`scorpio.pipeline.analysis.claims.evaluate_claims` of the results.
    files : dict
        ``{name: path}`` of every file written (``claims.md``, ``fig4a``, …).
    wall_time_s : float or None
        Wall time of the whole command (batch and report), s.
    """

    out: Path
    results: pd.DataFrame
    claims: list[dict]
    files: dict[str, Path] = field(default_factory=dict)
    wall_time_s: float | None = None
    conditions: pd.DataFrame | None = None


#: Claim C5 read as the paper ran it (section V-C: "the mode switch experiment was
#: repeated following modification of the robot's center of gravity"): the ANC starts the
#: loaded mode switch with the balance estimate it identified while balancing with the
#: same load, carried over (``cog.reset_on_rest`` = false keeps it; here it is the
#: start value ``cog.theta_o0``). The estimate is the one the ANC's own run of
#: :data:`CARRIED_FROM` ends with, seed by seed (the weight is the same: 5 kg at 0.30 m,
#: 0.40 m); the runs are variant :data:`CARRIED_VARIANT` of :data:`CARRIED_SCENARIO`.
CARRIED_VARIANT = "anc_carried"
CARRIED_SCENARIO = "mode_switch_loaded"
CARRIED_FROM = "push_loaded_late"


def carried_spec(spec: BatchSpec, df: pd.DataFrame, batch_dir: Path) -> BatchSpec | None:
    """The runs of :data:`CARRIED_VARIANT`: for each seed whose ANC run of
    :data:`CARRIED_FROM` completed without a fall, :data:`CARRIED_SCENARIO` with the
    ANC's final balance estimate ``ctl_theta_o`` (rad, 6 digits) as ``cog.theta_o0``.
    None when the paper batch has no such run (a claims file without C5)."""
    from scorpio.pipeline.batch.spec import RunSpec

    done = {r["label"]: r for r in df.to_dict("records")}
    # each carried run keeps the settings of the paper batch's own run of its scenario
    # (the plant file and parameter files of --plant / --params; none by default)
    own = {r.seed: r.overrides for r in spec.runs
           if (r.scenario, r.variant) == (CARRIED_SCENARIO, "anc")}
    runs = []
    for r in spec.runs:
        if (r.scenario, r.variant) != (CARRIED_FROM, "anc"):
            continue
        row = done.get(r.label, {})
        if row.get("status") != "complete" or row.get("fell"):
            continue
        ts = pd.read_parquet(batch_dir / "runs" / r.dirname() / "timeseries.parquet",
                             columns=["ctl_theta_o"])
        theta_o = float(ts["ctl_theta_o"].to_numpy()[-1])
        runs.append(RunSpec(label=f"{CARRIED_SCENARIO}/{CARRIED_VARIANT}/s{r.seed}",
                            scenario=CARRIED_SCENARIO, controller="anc",
                            variant=CARRIED_VARIANT, seed=r.seed,
                            overrides={**own.get(r.seed, {}),
                                       "ctl.cog.theta_o0": round(theta_o, 6)}))
    if not runs:
        return None
    data = {"logs": spec.data["logs"], "seeds": sorted({r.seed for r in runs}),
            "carried": {"from": CARRIED_FROM, "scenario": CARRIED_SCENARIO},
            "runs": [[r.label, r.overrides] for r in runs]}
    return BatchSpec(name="paper-carried", source=spec.source, data=data, runs=tuple(runs))


def paper_spec(seeds: int | None = None, plant: str | Path | None = None,
               params: Mapping[str, str | Path] | None = None) -> BatchSpec:
    """The paper batch, with its seeds cut to the first ``seeds`` when given, on the plant
    file ``plant`` and with the parameter files ``params`` when given.

    Parameters
    ----------
    seeds : int, optional
        Number of seeds to keep (>= 1).
    plant : path, optional
        A plant parameter file (:func:`plant_setting`): every run on its values.
    params : mapping, optional
        ``{controller: parameter file or study directory}`` (:func:`params_setting`).

    Returns
    -------
    BatchSpec
    """
    from scorpio.pipeline.batch import spec as batch_spec
    spec = batch_spec.load(BATCH)
    if seeds is not None:
        if seeds < 1:
            raise ConfigError(f"--seeds: expected a positive number, got {seeds}")
        keep = list(spec.data["seeds"])[:seeds]
        spec = dataclasses.replace(spec, data={**spec.data, "seeds": keep},
                                   runs=tuple(r for r in spec.runs if r.seed in keep))
    return with_setting(spec, plant_setting(plant), params_setting(params, spec))


# --------------------------------------------------------------------------------------
# Another plant (`--plant`) and other parameter files (`--params`)
# --------------------------------------------------------------------------------------

def plant_setting(plant: str | Path | None) -> dict[str, Any] | None:
    """The plant file's record (:func:`scorpio.pipeline.sim.plant_file.plant_record`:
    path as given, values, hash, the values that differ from the FMU defaults), or None
    for the FMU's default plant. A missing or bad file is a one-line ConfigError."""
    if plant is None:
        return None
    from scorpio.pipeline.sim.plant_file import plant_record

    return plant_record(plant)


def params_setting(params: Mapping[str, str | Path] | None, spec: BatchSpec
                   ) -> dict[str, dict[str, Any]]:
    """``{controller: {"path", "file", "study", "overrides"}}`` of ``--params
    NAME=PATH``: PATH is a parameter file of ``data/controllers/`` format (a study's
    ``selected.toml``) or a study directory (its ``selected.toml``); ``study`` is the
    study directory when the file sits in one (``study.json`` beside it: its convergence
    decides the claims, its ``plant`` is compared with the paper's), else None.
    ``overrides`` are the file's every value as ``ctl.TABLE.KEY`` run overrides (checked
    by the controller's schema), applied to every run of that controller — its ablations
    too, whose switches (``data/batches/paper.toml``'s variants) still win, as they do
    over the shipped file today.

    Raises
    ------
    ConfigError
        A controller the paper batch does not run, a missing path, or a file the
        controller's schema refuses (naming the file and key).
    """
    from scorpio.controllers.params import load_params

    bases = sorted({r.controller for r in spec.runs})
    out: dict[str, dict[str, Any]] = {}
    for name, path in (params or {}).items():
        if name not in bases:
            raise ConfigError(f"--params {name}={path}: {name!r} is not a controller of "
                              f"the paper batch ({', '.join(bases)})")
        p = Path(path)
        f = p / "selected.toml" if p.is_dir() else p
        if not f.is_file():
            raise ConfigError(f"--params {name}={path}: {f}: not found (a parameter file "
                              "or a scorpio tune study directory)")
        values = load_params(name, params_file=f)  # one line naming the file and key
        study = f.parent if (f.parent / "study.json").is_file() else None
        out[name] = {"path": str(path), "file": str(f),
                     "study": None if study is None else str(study),
                     "overrides": {f"ctl.{k}": v for k, v in dotted(values).items()}}
    return out


def params_convergence(params: Mapping[str, Mapping[str, Any]],
                       tuning_dir: str | Path | None = None
                       ) -> dict[str, C.ConvergenceSource] | None:
    """The convergence sources of the claims (:func:`C.study_convergence`) with
    ``--params``: the committed studies (``tuning_dir``, default ``data/tuning``), and for
    each controller given a file, its study directory, or — for a file that is not a
    study's — a report that has not converged (the claims resting on it are undecided:
    nothing says how those parameters were found). None without ``params`` (the
    committed studies, as :func:`C.evaluate_claims` reads them by default)."""
    if not params:
        return None
    from scorpio.data import data_path

    root = Path(tuning_dir) if tuning_dir is not None else data_path("tuning")
    out: dict[str, C.ConvergenceSource] = {
        p.parent.name: p.parent for p in sorted(root.glob("*/study.json"))}
    for name, v in params.items():
        out[name] = Path(v["study"]) if v["study"] else {
            "converged": False, "criteria": {},
            "reason": f"parameters from {v['path']}, not a scorpio tune study (no "
                      "study.json beside the file)"}
    return out


def _setting_key(data: Mapping[str, Any]) -> tuple[str | None, dict[str, str]]:
    rec = data.get("plant_record")
    return ((rec or {}).get("sha256"),
            {k: v["file"] for k, v in (data.get("params") or {}).items()})


def check_resume_setting(batch_dir: Path, spec: BatchSpec) -> None:
    """Refuse ``--resume`` of a paper batch started on another plant or with other
    parameter files: one line naming both (the batch engine would only say "holds
    another batch")."""
    from scorpio.pipeline.sim.plant_file import plant_text

    try:
        old = json.loads((batch_dir / "batch.json").read_text()).get("spec", {})
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return  # no batch yet, or the engine's own check names the damaged file
    if not isinstance(old, dict) or _setting_key(old) == _setting_key(spec.data):
        return
    (was_plant, was_params), (new_plant, new_params) = (_setting_key(old),
                                                        _setting_key(spec.data))
    if was_plant != new_plant:
        raise ConfigError(f"{batch_dir}: --resume on another plant: the batch runs on "
                          f"{plant_text(old.get('plant_record'), limit=3)}, this one on "
                          f"{plant_text(spec.data.get('plant_record'), limit=3)}; resume "
                          "with the batch's --plant or choose another --out")
    raise ConfigError(f"{batch_dir}: --resume with other --params: the batch ran with "
                      f"{was_params or 'the shipped parameters'}, this one with "
                      f"{new_params or 'the shipped parameters'}; choose another --out")


def setting_lines(data: Mapping[str, Any]) -> list[str]:
    """What the report says of the plant and the controllers' parameters of a paper batch
    (its spec's data): which plant (path, hash, the values that differ from the FMU
    defaults) and, per controller, which parameter file and the plant it was tuned on.
    Empty for the default batch (the FMU's default plant, the shipped files)."""
    from scorpio.pipeline.sim.plant_file import plant_text

    rec = data.get("plant_record")
    params = data.get("params") or {}
    if rec is None and not params:
        return []
    lines = [f"Plant: {plant_text(rec)}."]
    bases = list(dict.fromkeys(r for r in data.get("controllers", [])
                               if r in ("anc", "pid", "lqr", "lqi")))
    for name in dict.fromkeys([*bases, *params]):
        v = params.get(name)
        if v is None:
            lines.append(f"{name}: the shipped data/controllers/{name}.toml, tuned on the "
                         "FMU's default plant (data/tuning/)"
                         + (" — not on this plant: pass --params "
                            f"{name}=DIR (a `scorpio tune {name} --plant FILE` study) to "
                            "compare it tuned for this plant" if rec is not None else "")
                         + ".")
            continue
        tuned = "not from a scorpio tune study (its claims are undecided)"
        if v["study"]:
            try:
                study = json.loads((Path(v["study"]) / "study.json").read_text())
            except (OSError, UnicodeDecodeError, ValueError):
                study = {}
            srec = study.get("plant") if isinstance(study, dict) else None
            same = (srec or {}).get("sha256") == (rec or {}).get("sha256")
            tuned = (f"from the study {v['study']}, tuned on {plant_text(srec, limit=3)}"
                     + ("" if same else " — NOT the plant of this report"))
        lines.append(f"{name}: {v['file']} ({tuned}).")
    if rec is not None:
        lines.append("The front readings read only studies tuned on this plant (the "
                     "committed ones, data/tuning/, are of the FMU's default plant).")
    return lines


def with_setting(spec: BatchSpec, plant: Mapping[str, Any] | None,
                 params: Mapping[str, Mapping[str, Any]]) -> BatchSpec:
    """``spec`` on another plant and with other parameter files: every run's overrides
    become ``{**plant values, **parameter file values, **the run's own}`` — the
    precedence of a batch spec's ``plant = FILE`` (``pipeline/batch/spec.py``): a run's
    own settings (a condition's ``plant.M`` or ``ctl.robot.i_max``, a variant's switch,
    C5's carried estimate) win over the files. The spec's data records both
    (``plant_record``, ``plant_values``: the keys a conditions batch reads, ``params``),
    so its hash, and with it ``--resume``, tells them apart; with neither the spec is
    returned unchanged (the default report keeps its hashes and baseline)."""
    if plant is None and not params:
        return spec
    plant_set = {f"plant.{k}": v for k, v in (plant or {}).get("values", {}).items()}
    runs = tuple(dataclasses.replace(r, overrides={
        **plant_set, **params.get(r.controller, {}).get("overrides", {}), **r.overrides})
        for r in spec.runs)
    data = dict(spec.data)
    if plant is not None:
        data.update(plant_record=dict(plant), plant_values=plant_set)
    if params:
        data["params"] = {k: dict(v) for k, v in params.items()}
    return dataclasses.replace(spec, data=data, runs=runs)


def _prepare_batch_dir(batch_dir: Path, resume: bool, batch: str = BATCH) -> None:
    """Without ``--resume``, a previous ``scorpio paper`` batch (named ``batch``) is
    replaced."""
    info = batch_dir / "batch.json"
    if resume or not batch_dir.exists():
        return
    try:
        name = json.loads(info.read_text()).get("name")
    except (OSError, json.JSONDecodeError, AttributeError):
        name = None
    from scorpio.pipeline.output import marked_by

    if name != batch or marked_by(batch_dir) != "batch":
        if batch_dir.is_dir() and not any(batch_dir.iterdir()):
            return
        raise ConfigError(f"{batch_dir}: exists and is not a `scorpio paper` batch; "
                          "choose another --out")
    shutil.rmtree(batch_dir)


def conditions_batch(claims: Sequence[C.Claim], n: int | None = None,
                     conditions_file: str | Path | None = None,
                     seeds: int | None = None, plant: str | Path | None = None,
                     params: Mapping[str, str | Path] | None = None
                     ) -> tuple[BatchSpec, pd.DataFrame, K.ConditionSet]:
    """The conditions batch of ``scorpio paper`` (``--conditions N``; default: the file's
    ``count``): the spec, the sampled conditions and the conditions file. With ``plant``
    and ``params`` (:func:`paper_spec`) every condition run is on that plant with those
    parameter files, and a model-error condition (``mode = "scale"``: ``plant.M`` × u)
    scales the plant file's value, not the FMU default."""
    cs = K.load_conditions(conditions_file)
    paper = paper_spec(seeds, plant, params)
    spec, table = K.conditions_spec(mappable(claims), paper, cs, n)
    return (with_setting(spec, paper.data.get("plant_record"), paper.data.get("params", {})),
            table, cs)


def mappable(claims: Sequence[C.Claim]) -> list[C.Claim]:
    """The claims the conditions batch maps: not those read on :data:`CARRIED_VARIANT`,
    whose start value comes from another run of the same seed (each condition would need
    its own; the report says the map is not drawn)."""
    return [c for c in claims if CARRIED_VARIANT not in C.claim_variants(c)]


def tuning_seeds(tuning_dir: str | Path | None = None) -> dict[str, dict[int, list[str]]]:
    """Every seed the committed tuning studies ran on, and which study used it.

    Reads each ``study.json`` under ``tuning_dir`` (default ``data/tuning``, the second-
    seed studies of ``seed2/`` included): ``scenario_seed`` (the noise seed of every
    evaluation, :data:`scorpio.pipeline.tuning.study.SEED_RUNS`) or a list
    ``scenario_seeds``, and ``conditions_seed`` / ``conditions_seeds`` (the Latin-hypercube
    seed of a study tuned over sampled conditions).

    Returns
    -------
    dict
        ``{"scenario": {seed: [study.json, ...]}, "conditions": {seed: [...]}}``.
    """
    from scorpio.data import data_path

    root = Path(tuning_dir) if tuning_dir is not None else data_path("tuning")
    out: dict[str, dict[int, list[str]]] = {"scenario": {}, "conditions": {}}
    for f in sorted(root.rglob("study.json")) if root.is_dir() else ():
        try:
            info = json.loads(f.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(f"{f}: unreadable study ({type(exc).__name__})") from None
        if not isinstance(info, dict):
            raise ConfigError(f"{f}: expected a JSON object (a `scorpio tune` study)")
        for kind in ("scenario", "conditions"):
            seeds = list(info.get(f"{kind}_seeds") or [])
            if info.get(f"{kind}_seed") is not None:
                seeds.append(info[f"{kind}_seed"])
            for x in seeds:
                if isinstance(x, bool) or not isinstance(x, int):
                    raise ConfigError(f"{f}: key '{kind}_seed': expected an integer, "
                                      f"got {x!r}")
                out[kind].setdefault(int(x), []).append(str(f))
    return out


def check_out_of_sample(seeds: Sequence[int], cs: K.ConditionSet | None = None,
                        tuning_dir: str | Path | None = None, source: str = "",
                        studies: Sequence[str | Path] = ()) -> None:
    """Refuse claims judged on seeds or conditions the tuning saw.

    The claims' seeds (the paper batch's ``seeds``) and the conditions batch's
    sensor-noise seed (``run_seed``) must differ from every noise seed a committed study
    ran its evaluations with, and the conditions' Latin-hypercube seed from every
    conditions seed a study was tuned over (:func:`tuning_seeds`); ``studies``: more
    study directories whose seeds count too (those of ``--params``).

    Raises
    ------
    scorpio.errors.ConfigError
        Naming the seed, where it is set and the study that used it.
    """
    used = tuning_seeds(tuning_dir)
    for d in studies:
        for kind, by_seed in tuning_seeds(d).items():
            for x, files in by_seed.items():
                used[kind].setdefault(x, []).extend(files)
    checks = [(int(x), source or f"data/batches/{BATCH}.toml", "seeds", "scenario")
              for x in seeds]
    if cs is not None:
        checks += [(cs.run_seed, cs.source, "run_seed", "scenario"),
                   (cs.seed, cs.source, "seed", "conditions")]
    for seed, where, key, kind in checks:
        if seed in used[kind]:
            raise ConfigError(
                f"{where}: key '{key}': seed {seed} is a tuning {kind} seed "
                f"({used[kind][seed][0]}{' and others' if len(used[kind][seed]) > 1 else ''})"
                "; the claims must be judged on seeds the tuning never saw")


#: Rejection levels at which two fronts are compared (spread over their overlap).
FRONT_LEVELS = 5


def _study_dirs(name: str, tuning_dir: Path) -> list[Path]:
    """The committed studies of ``name``: ``data/tuning/NAME`` and the second-seed one
    ``data/tuning/seed2/NAME`` (any ``*/NAME`` under the tuning directory), when they
    hold a front."""
    dirs = [tuning_dir / name, *sorted(p.parent
                                       for p in tuning_dir.glob(f"*/{name}/front.parquet"))]
    return [d for d in dict.fromkeys(dirs) if (d / "front.parquet").is_file()]


def front_reading(a: str, b: str, tuning_dir: str | Path | None = None,
                  convergence: Mapping[str, Any] | None = None,
                  studies: FrontStudies | None = None) -> dict[str, Any]:
    """A claim read on the tuning fronts: at equal rejection, which front needs less
    start-up effort, over the studies' seeds.

    The committed studies of ``a`` and ``b`` (the sampler seeds of ``data/tuning/NAME``
    and ``data/tuning/seed2/NAME``) are paired by sampler seed (a seed only one side has
    is read against each study of the other) and compared by
    :func:`scorpio.pipeline.tuning.fronts.compare_fronts` at :data:`FRONT_LEVELS`
    rejection levels spread evenly over the range both feasible fronts reach.
    ``studies`` (:func:`front_studies`: ``scorpio paper --plant`` / ``--params``) gives
    the study directories of some names instead, or of every name (``exclusive``: a name
    it lacks has no study on that plant, and no front reading).

    Returns
    -------
    dict
        ``a``, ``b``, ``pairs`` (per seed pair: ``seed_a``, ``seed_b``, ``levels``
        (rad), ``diff`` (effort a − b at each level, A)), ``less`` (levels where a needs
        less), ``n`` (levels compared), ``diff_min``, ``diff_max`` (A), ``converged``
        (both studies, :func:`scorpio.pipeline.analysis.claims.study_convergence`) and
        ``text``.
    """
    import numpy as np

    from scorpio.data import data_path
    from scorpio.pipeline.tuning.fronts import compare_fronts, load_front

    root = Path(tuning_dir) if tuning_dir is not None else data_path("tuning")
    fronts: dict[str, list[tuple[int, pd.DataFrame]]] = {}
    given, exclusive = studies if studies is not None else ({}, False)
    missing = [n for n in (a, b) if (exclusive or n in given) and not given.get(n)]
    for name in (a, b):
        fronts[name] = []
        dirs = given[name] if name in given else [] if exclusive else _study_dirs(name, root)
        for d in dirs:
            _, f, info = load_front(d)
            if "feasible" in f.columns:
                f = f[f["feasible"].astype(bool)]
            fronts[name].append((int(info.get("seed", 0)), f))
    pairs = []
    seeds_a = {sa for sa, _ in fronts[a]}
    seeds_b = {sb for sb, _ in fronts[b]}
    for sa, fa in fronts[a]:
        for sb, fb in fronts[b]:
            # the same sampler seed is paired with itself; a seed only one side has is
            # read against each study of the other
            if sa != sb and sa in seeds_b and sb in seeds_a:
                continue
            lo = max(fa["rejection"].min(), fb["rejection"].min())
            hi = min(fa["rejection"].max(), fb["rejection"].max())
            if not len(fa) or not len(fb) or not lo <= hi:
                pairs.append({"seed_a": sa, "seed_b": sb, "levels": [], "diff": []})
                continue
            cmp = compare_fronts(fa, fb, np.linspace(lo, hi, FRONT_LEVELS))
            pairs.append({"seed_a": sa, "seed_b": sb, "levels": cmp["rejection"].tolist(),
                          "diff": cmp["diff"].tolist()})
    diffs = [d for p in pairs for d in p["diff"] if math.isfinite(d)]
    conv = {n: C.study_convergence(n, convergence) for n in (a, b)}
    converged = all(r is None or r.get("converged") for r in conv.values())
    out: dict[str, Any] = {"a": a, "b": b, "pairs": pairs, "less": sum(d < 0 for d in diffs),
                           "n": len(diffs), "diff_min": min(diffs) if diffs else None,
                           "diff_max": max(diffs) if diffs else None,
                           "converged": converged}
    if missing:
        out["text"] = (f"no front reading: {' and '.join(missing)} "
                       f"{'has' if len(missing) == 1 else 'have'} no tune study "
                       + ("on this report's plant" if exclusive else "(parameters from a "
                          "file)") + " (scorpio paper --params NAME=DIR gives a "
                       "controller's)")
        return out
    if not diffs:
        out["text"] = (f"no front reading: {a} and {b} have no committed fronts that reach "
                       "a common rejection")
        return out
    per = []
    for p in pairs:
        d = [x for x in p["diff"] if math.isfinite(x)]
        per.append(f"seeds {p['seed_a']}/{p['seed_b']}: "
                   + (f"{min(d):+.2f} to {max(d):+.2f} A" if d else "no common rejection"))
    spread = "per seed pair " + "; ".join(per)
    if out["less"] == len(diffs):
        who = f"{a}'s front needs less effort at every level compared"
    elif out["less"] == 0:
        who = f"{b}'s front needs less effort at every level compared"
    else:
        who = f"the fronts cross: {a} needs less effort at {out['less']}/{len(diffs)} levels"
    out["text"] = (f"at equal rejection, {who} (effort {a} − {b}: {out['diff_min']:+.2f} "
                   f"to {out['diff_max']:+.2f} A at {FRONT_LEVELS} levels per pair; {spread})"
                   + ("" if converged else "; undecided: the studies have not converged"))
    return out


#: The study directories of the front readings (:func:`front_studies`): name -> its
#: studies' directories (one per sampler seed), and whether a name not given has none.
FrontStudies = tuple[Mapping[str, Sequence[Path]], bool]


def front_studies(data: Mapping[str, Any]) -> FrontStudies | None:
    """The studies the front readings of a paper batch (its spec's data) read: None for
    the default batch (the committed studies). With ``--params``, a controller given a
    study directory reads that study (and its second seed, ``DIR/seedN``); with
    ``--plant`` only studies tuned on that plant (``study.json``'s ``plant`` hash) count,
    and every other name — the committed studies, tuned on the default plant — has no
    front on it (``exclusive``)."""
    rec = data.get("plant_record")
    params = data.get("params") or {}
    if rec is None and not params:
        return None
    given: dict[str, list[Path]] = {}
    for name, v in params.items():
        if not v.get("study"):
            given[name] = []  # a bare parameter file has no front
            continue
        d = Path(v["study"])
        try:
            info = json.loads((d / "study.json").read_text())
        except (OSError, UnicodeDecodeError, ValueError):
            info = {}
        srec = info.get("plant") if isinstance(info, dict) else None
        same = (srec or {}).get("sha256") == (rec or {}).get("sha256")
        given[name] = ([p for p in [d, *sorted(q.parent for q in d.glob("seed*/front.parquet"))]
                        if (p / "front.parquet").is_file()] if same else [])
    return given, rec is not None


def attach_fronts(evaluated: list[dict], tuning_dir: str | Path | None = None,
                  convergence: Mapping[str, Any] | None = None,
                  studies: FrontStudies | None = None) -> None:
    """Put :func:`front_reading` into every claim object that names a ``front``."""
    for c in evaluated:
        if c.get("front"):
            c["front_reading"] = front_reading(*c["front"], tuning_dir=tuning_dir,
                                               convergence=convergence, studies=studies)


def run_paper(out: str | Path = DEFAULT_OUT, *, workers: int | None = None,
              seeds: int | None = None, resume: bool = False,
              claims_file: str | Path | None = None,
              conditions: int | None = None, conditions_file: str | Path | None = None,
              scheduler: str | None = None, dask_local: int | None = None,
              fronts: Callable[[Path], Path | None] | None = None,
              progress: Callable[[int, int, dict | None], None] | None = None,
              force: bool = False, lockstep: bool = True,
              tuning_dir: str | Path | None = None, plant: str | Path | None = None,
              params: Mapping[str, str | Path] | None = None) -> PaperReport:
    """Run the paper batch and the conditions batch, and write the report.

    ``out`` is claimed by the output policy (:func:`scorpio.pipeline.output.claim_output`;
    ``force`` lets it replace a directory another scorpio command wrote).

    Parameters
    ----------
    out : path
        Report directory (the batches go to ``out/batch`` and ``out/conditions``).
    workers : int, optional
        Local worker processes (default: the core count).
    seeds : int, optional
        Use only the first ``seeds`` seeds of the paper batch.
    resume : bool
        Keep the runs of ``out/batch`` and ``out/conditions`` already complete with the
        same code and configuration; without it, previous paper batches there are replaced.
    claims_file : path, optional
        Claims file (default ``data/claims.toml``).
    conditions : int, optional
        Number of conditions of the claim maps (default: ``count`` of the conditions
        file; 0: no conditions batch).
    conditions_file : path, optional
        Conditions file (default ``data/conditions.toml``).
    scheduler, dask_local : optional
        Run both batches on a Dask cluster (as :func:`run_batch`).
    fronts : callable, optional
        ``fronts(png_path) -> path or None``: draws the tuning fronts for the report
        (the CLI passes the tuning package's drawing; None: no fronts figure).
    progress : callable, optional
        ``progress(done, total, row)`` after each run of either batch (``total``: both).
    lockstep : bool
        Run both batches lockstep (the default; :func:`run_batch`), or one run at a time.
    tuning_dir : path, optional
        The tuning studies the seeds must be disjoint from and the front readings read
        (default ``data/tuning``).
    plant : path, optional
        A plant parameter file (``scorpio identify``'s ``identified.toml``): every run of
        both batches on its values (:func:`with_setting`); the report names it (path,
        hash, the values that differ from the FMU defaults). The controllers keep their
        shipped parameters — tuned on the FMU's default plant — unless ``params`` gives
        others, and the report says which.
    params : mapping, optional
        ``{controller: parameter file or scorpio tune study directory}``
        (:func:`params_setting`): that controller's runs (its ablations too) use the file;
        a study's convergence decides its claims, and its seeds join the out-of-sample
        check.

    Returns
    -------
    PaperReport
    """
    from scorpio.pipeline.batch.engine import run_batch

    t0 = time.perf_counter()
    from scorpio.pipeline.output import claim_output

    out = Path(out)
    claims = C.load_claims(claims_file)  # a bad claims file fails before anything is made
    spec = paper_spec(seeds, plant, params)
    cond = None
    if conditions != 0:
        cond = conditions_batch(claims, conditions, conditions_file, seeds, plant, params)
    studies = [Path(v["study"]) for v in spec.data.get("params", {}).values() if v["study"]]
    # judged out of sample: no seed the tuning ran on, checked before anything is made
    check_out_of_sample(spec.data["seeds"], cond[2] if cond else None, tuning_dir,
                        source=spec.source, studies=studies)
    convergence = params_convergence(spec.data.get("params", {}), tuning_dir)
    if resume:
        check_resume_setting(out / "batch", spec)
    claim_output(out, "paper", force=force,
                 inputs=[claims_file] if claims_file is not None else ())
    total = len(spec.runs) + (len(cond[0].runs) if cond else 0)
    batch_dir = out / "batch"
    _prepare_batch_dir(batch_dir, resume)
    executor = {"workers": workers, "scheduler": scheduler, "dask_local": dask_local,
                "lockstep": lockstep}

    def shifted(offset: int) -> Callable[[int, int, dict | None], None] | None:
        if progress is None:
            return None
        return lambda done, n, row: progress(offset + done, total, row)

    df = run_batch(spec, batch_dir, resume=resume, progress=shifted(0), **executor)
    carried = carried_spec(spec, df, batch_dir)
    if carried is not None:
        # C5 as the paper ran it: a second batch, as it needs the first one's estimates
        carried_dir = out / "carried"
        _prepare_batch_dir(carried_dir, resume, "paper-carried")
        df = pd.concat([df, run_batch(carried, carried_dir, resume=resume, summary=False,
                                      **executor)], ignore_index=True)
    cdf = table = None
    if cond is not None:
        cdir = out / "conditions"
        _prepare_batch_dir(cdir, resume, K.BATCH)
        cdf = run_batch(cond[0], cdir, resume=resume, progress=shifted(len(spec.runs)),
                        **executor)
        table = cond[1]
    report = write_paper_report(df, out, batch_dir, claims=claims, claims_file=claims_file,
                          t_start=t0, conditions=(cdf, table, cond[2]) if cond else None,
                          fronts=fronts, tuning_dir=tuning_dir, convergence=convergence)
    return report


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------

def _variants(df: pd.DataFrame) -> list[str]:
    present = list(dict.fromkeys(df["variant"])) if len(df) else []
    return [v for v in VARIANT_ORDER if v in present] + [v for v in present
                                                          if v not in VARIANT_ORDER]


def _seeds(df: pd.DataFrame) -> list[int]:
    return sorted({int(s) for s in df["seed"]}) if len(df) else []


def _unit(metric: str) -> str:
    """The unit a metric is shown in (angles in degrees: ``metrics.display_unit``)."""
    return M.display_unit(metric)[0]


def _median_cell(df: pd.DataFrame | C.ResultsIndex, scenario: str, variant: str,
                 metric: str) -> str:
    """The median over seeds in the shown unit (``fell``: seeds that fell / seeds)."""
    s = C.side_values(df, C.Side(variant, scenario), metric)
    if "true" in s:
        return f"{s['true']}/{s['n']}" if s["n"] else "–"
    return C._fmt(M.display(metric, s["median"])[0]) if s["n"] else "–"


def _yes(c: Mapping[str, Any]) -> str:
    """The holds column of a claim: ``yes``, ``**no — not reproduced**``, or
    ``**undecided** (would: yes/no)``."""
    if not c.get("decided", True):
        return f"**undecided** (would: {'yes' if c.get('would_hold') else 'no'})"
    return "yes" if c["holds"] else "**no — not reproduced**"


def claim_summary(claims: Sequence[dict]) -> list[dict[str, Any]]:
    """The claims table, one entry per claim: ``id``, ``claim`` (with its source),
    ``metrics`` (``name (unit)`` per metric tested, ``name@scenario`` if tested on two),
    ``anc`` and ``pid`` (``median [min–max]`` per metric, same order), ``other`` (the
    sides a test compares that are not the ANC or PID on the test's scenario: ablations,
    the unloaded runs of C5), ``holds``. Values and units as a person reads them (angles
    in degrees, ``metrics.display``); ``claims.json`` keeps the SI ones."""
    out = []
    for c in claims:
        keys = list(c["anc"])
        other = []
        for t in c["tests"]:
            for s in _other_sides(t):
                name = C.Side(s["variant"], s["scenario"]).name(t["scenario"])
                line = f"{name} {t['metric']}: {C.side_text(s, t['metric'], True)}"
                if line not in other:
                    other.append(line)
        out.append({"id": c["id"], "claim": f"{c['claim']} ({c['source']})",
                    "metrics": [f"{k} ({_unit(k.split('@', 1)[0])})" for k in keys],
                    "anc": [C.side_text(c["anc"][k], k.split("@", 1)[0], True) for k in keys],
                    "pid": [C.side_text(c["pid"][k], k.split("@", 1)[0], True) for k in keys],
                    "other": other or ["–"],
                    "holds": c["holds"]})
    return out


def _other_sides(t: dict) -> list[dict]:
    return [s for s in (t["a"], t["b"]) if s is not None
            and (s["variant"] not in ("anc", "pid") or s["scenario"] != t["scenario"])]


def verdict_rows(claims: Sequence[dict]) -> list[list[str]]:
    """The tests behind the verdicts, one row per test: header, then rows of strings.

    Columns: id, scenario, metric, test (with the values of the sides that are not the
    ANC/PID columns of the claims table), result (verdict and the numbers compared);
    thresholds and numbers in the shown unit (angles in degrees).
    """
    rows = [["id", "scenario", "metric", "test", "result"]]
    for c in claims:
        for t in c["tests"]:
            extra = [f"{C.Side(s['variant'], s['scenario']).name(t['scenario'])} = "
                     f"{C.side_text(s, t['metric'], True)}" for s in _other_sides(t)]
            test = C.describe(t, True) + (f" [{'; '.join(extra)}]" if extra else "")
            result = C.detail(t, True)  # the relation the numbers satisfy, and the verdict
            if t["seeds_agree"]:
                result += f" (per seed {t['seeds_agree']})"
            rows.append([c["id"], t["scenario"], t["metric"], test, result])
    return rows


def _notes(df: pd.DataFrame, info: dict) -> list[str]:
    seeds = _seeds(df)
    n_ok = int((df["status"] == "complete").sum()) if len(df) else 0
    setting = setting_lines(info.get("spec") or {})
    return [
        f"Runs: {len(df)} ({n_ok} complete), seeds {seeds}, code version "
        f"`{info.get('code_version', '?')}`, FMU `{str(info.get('fmu_sha256', '?'))[:12]}`.",
        "",
        *([f"**Plant and parameters** (`--plant`, `--params`). {' '.join(setting)}", ""]
          if setting else []),
        "**How the verdicts are computed.** Every verdict is computed from the metric values "
        "of this batch (`docs/metrics.md`), by the tests of `data/claims.toml` "
        "(`docs/claims.md`); none is written by hand. Each side of a test is reduced to its "
        "median over the seeds; the A and B cells show `median [min–max]` (the spread is the "
        "range over seeds). `less` / `greater` compare medians, and values within 1 % of "
        "each other are a tie, which does not hold; `similar` holds within the stated "
        "relative band; `below` / `above` compare the median with a stated threshold; "
        "`fell on no seed`, `defined on every seed` look at every seed. \"per seed k/n\": "
        "on how many seeds, paired by seed, the relation holds as well. \"Significantly\" "
        "(C7, C9) is a paired test: the per-seed difference must have a 95 % t interval "
        "that excludes zero and a mean above the stated practical size. C4 and C8 apply "
        "one hold test (no fall, final speed, drift) to both sides. A claim holds when "
        "all its tests hold; otherwise it is reported as **not reproduced**, with its "
        "numbers; a claim whose sides come from a tuning study that has not converged "
        "is **undecided**, shown with the verdict its tests would give. The claims are "
        "judged on seeds the tuning never ran (checked before the batch). The "
        "controllers are never adjusted to make a claim hold. Angles are shown "
        "in degrees, thresholds included (`claims.json` keeps radians).",
        "",
        "**Baselines.** Every controller's gains come from the same documented, repeatable "
        "multi-objective tuning (`scorpio tune`, `docs/controllers.md`: the same optimiser, "
        "budget, scenarios and objectives for all; the studies in `data/tuning/`, their "
        "fronts in the figure above), the shipped point picked from each front by one rule, "
        "nothing hand-adjusted afterwards. The PID is never detuned to make a claim hold. "
        "The LQR, tuned the same way, is shown beside them, outside the claims.",
    ]


def claims_md_rows(claims: Sequence[dict]) -> list[list[str]]:
    """The Markdown claims table: one row per test (:func:`test_row`), the claim's id
    and verdict on each of its rows, its text on the first: Markdown has no row spans,
    and a value never sits on another metric's row."""
    rows = [["id", "claim", "metric", "test", "A", "B", "A − B", "result", "holds"]]
    for r in story_rows(claims):
        for i, t in enumerate(r["tests"]):
            rows.append([r["id"], r["claim"].replace("\n", " ") if i == 0 else "″",
                         t["metric"], t["test"], t["a"], t["b"], t["diff"], t["result"],
                         _yes(r)])
    return rows


def write_claims_md(claims: Sequence[dict], df: pd.DataFrame, out: Path, info: dict) -> Path:
    """Write ``claims.md`` (the claims table with the notes on how verdicts are computed)."""
    md = ["# The paper's claims, tested", "", headline(claims), "",
          *_notes(df, info), "",
          markdown_table(claims_md_rows(claims)), "",
          "## Undecided claims and front readings", "",
          *[f"- **{c['id']}**: {C.verdict_text(c)}" for c in claims if not c["decided"]],
          *[f"- **{c['id']}** front reading ({c['front_reading']['a']} against "
            f"{c['front_reading']['b']}): {c['front_reading']['text']}"
            for c in claims if c.get("front_reading")],
          "", "## The tests behind the verdicts", "", markdown_table(verdict_rows(claims)), "",
          "Ablations: `ablation.md`; all metrics: `metrics.md`; figures: `index.html`.", ""]
    return write_text_atomic(out / "claims.md", "\n".join(md))


def headline(claims: Sequence[dict]) -> str:
    """``**k of n claims reproduced** (…); not reproduced: …; undecided: … (would hold: …)``."""
    held = [c["id"] for c in claims if c["holds"]]
    failed = [c["id"] for c in claims if c.get("decided", True) and not c["holds"]]
    open_ = [c for c in claims if not c.get("decided", True)]
    text = (f"**{len(held)} of {len(claims)} claims reproduced** ({', '.join(held) or 'none'})"
            f"; not reproduced: {', '.join(failed) or 'none'}")
    if open_:
        would = [c["id"] for c in open_ if c["would_hold"]]
        text += (f"; **undecided**: {', '.join(c['id'] for c in open_)} (their sides' tuning "
                 f"studies have not converged; the tests would reproduce "
                 f"{', '.join(would) or 'none'})")
    return text + "."


def write_claims_json(claims: Sequence[dict], out: Path) -> Path:
    """Write ``claims.json``: the list of claim objects (``id``, ``claim``, ``metric``,
    ``anc``, ``pid``, ``holds``, ``verdict``, ``tests``)."""
    from scorpio.pipeline.output import to_jsonable

    return write_text_atomic(out / "claims.json",
                       json.dumps(to_jsonable(list(claims)), indent=2, allow_nan=False) + "\n")


def scenario_metrics(scenario: str, claims: Sequence[C.Claim]) -> list[str]:
    """The metrics ``metrics.md`` shows for a scenario: the main ones, those its claims
    test, and a few per-event ones."""
    names = list(MAIN_METRICS) + list(EXTRA_METRICS.get(scenario, ()))

    def walk(t: C.Test) -> None:
        if t.scenario == scenario or t.a.scenario == scenario:
            names.append(t.metric)
        for x in t.nested:
            walk(x)

    for c in claims:
        for t in c.tests:
            walk(t)
    return list(dict.fromkeys(names))


def write_metrics_md(df: pd.DataFrame, claims: Sequence[C.Claim], out: Path) -> Path:
    """Write ``metrics.md``: medians over seeds, per scenario × variant."""
    variants = _variants(df)
    idx = C.ResultsIndex(df)
    md = ["# Metrics of the paper's experiments", "",
          f"Median over the seeds {_seeds(df)} of each metric (`docs/metrics.md`; unprefixed "
          "metrics are those of the scenario's primary event: the release, the push, or the "
          "second weight; `payload1_` the first weight), in the unit shown: angles in "
          "degrees (`batch/results.parquet` keeps radians). `fell`: seeds that fell / seeds. "
          "`–`: undefined (e.g. a settling time when the pitch never settled).", ""]
    scenarios = [s for s, _ in EXPERIMENTS if len(df) and (df["scenario"] == s).any()]
    titles = dict(EXPERIMENTS)
    for scen in scenarios:
        rows = [["metric", "unit", *variants]]
        for m in scenario_metrics(scen, claims):
            rows.append([m, _unit(m), *[_median_cell(idx, scen, v, m) for v in variants]])
        md += [f"## {titles.get(scen, scen)} — `{scen}`", "", markdown_table(rows), ""]
    return write_text_atomic(out / "metrics.md", "\n".join(md))


def ablation_tables(df: pd.DataFrame, claims: Sequence[C.Claim]) -> dict[str, list[list[str]]]:
    """The ablation tables: ``earns`` (each ANC-vs-PID claim re-tested with each ablated
    ANC in place of the ANC) and ``metrics`` (each claim test's metric, medians)."""
    variants = _variants(df)
    ablations = [v for v in ABLATIONS if v in variants]
    vs_pid = [c for c in claims if C.claim_variants(c) <= {"anc", "pid"}]
    idx = C.ResultsIndex(df)
    earns = [["claim", "anc", *ablations, "earned by"]]
    for c in vs_pid:
        # the tests' verdicts (would_hold): whether a claim is decided rests on the
        # studies' convergence, the same for every column
        base = C.evaluate_claims(idx, claims=[c], convergence={})[0]
        cells, earned = [], []
        for v in ["anc", *ablations]:
            r = base if v == "anc" else C.evaluate_claims(idx, claims=[c], convergence={},
                                                          substitute={"anc": v})[0]
            k = sum(t["holds"] for t in r["tests"])
            cells.append(f"{'holds' if r['would_hold'] else 'fails'} ({k}/{len(r['tests'])})")
            if v != "anc" and base["would_hold"] and not r["would_hold"]:
                earned.append(ABLATIONS[v])
        note = ", ".join(earned) if earned else ("–" if base["would_hold"]
                                                  else "(not reproduced with the ANC)")
        earns.append([c.id, *cells, note])
    metric_rows = [["claim", "scenario", "metric", "unit", *(["anc", *ablations, "pid"])]]
    seen: set[tuple[str, str, str]] = set()
    for c in claims:
        for t in c.tests:
            scen = t.a.scenario
            if (c.id, scen, t.metric) in seen:
                continue
            seen.add((c.id, scen, t.metric))
            metric_rows.append([c.id, scen, t.metric, _unit(t.metric),
                                *[_median_cell(idx, scen, v, t.metric)
                                  for v in ["anc", *ablations, "pid"]]])
    return {"earns": earns, "metrics": metric_rows}


def write_ablation_md(df: pd.DataFrame, claims: Sequence[C.Claim],
                      evaluated: Sequence[dict], out: Path) -> Path:
    """Write ``ablation.md``: which part of the ANC earns which claim."""
    tabs = ablation_tables(df, claims)
    direct = [c for c in evaluated if not C.claim_variants(
        next(x for x in claims if x.id == c["id"])) <= {"anc", "pid"}]
    parts = "; ".join(f"`{k}`: without the {v}" for k, v in ABLATIONS.items())
    md = ["# Ablations: which part of the ANC earns which claim", "",
          f"Variants ({parts}; `data/batches/paper.toml`). Each claim that compares the ANC "
          "with the PID is tested again with the ablated ANC in place of the ANC (same tests, "
          "same thresholds): a part *earns* a claim when the claim holds with the full ANC "
          "and fails without that part. Cells: the tests' verdict (tests holding / tests), "
          "at the ANC's gains, whether or not the claim is decided (`claims.md`).", "",
          markdown_table(tabs["earns"]), "",
          "## The ablation claims", "",
          *[f"- **{c['id']}** ({C.verdict_text(c)}): {c['claim']} "
            + "; ".join(f"`{C.describe(t, True)}` on `{t['scenario']}` · `{t['metric']}`: "
                        f"{C.detail(t, True)}" for t in c["tests"])
            for c in direct], "",
          "## The metric of each claim test (median over seeds)", "",
          markdown_table(tabs["metrics"]), ""]
    return write_text_atomic(out / "ablation.md", "\n".join(md))


def write_paper_figures(df: pd.DataFrame, batch_dir: Path, out: Path,
                        info: dict) -> tuple[dict[str, Path], list[str]]:
    """Draw the paper-layout figures for the first seed of each experiment.

    Returns
    -------
    (dict, list of str)
        ``{stem: path}`` of the PNGs written, and notes on runs that could not be drawn.
    """
    from scorpio.pipeline.sim.rundir import read_run_dir

    dirs = {r["label"]: batch_dir / "runs" / r["dir"] for r in info.get("runs", [])}
    seeds = _seeds(df)
    notes: list[str] = []
    written: dict[str, Path] = {}
    if not seeds:
        return written, ["no runs"]
    seed = seeds[0]
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    cache: dict[str, list] = {}
    for stem, (scen, title, panels) in PAPER_FIGURES.items():
        if scen not in cache:
            runs = []
            for v in FIGURE_VARIANTS:
                label = f"{scen}/{v}/s{seed}"
                path = dirs.get(label)
                if path is None:
                    continue
                try:
                    run = read_run_dir(path)
                except ConfigError as exc:
                    notes.append(f"{label}: not drawn ({exc})")
                    continue
                run.label = v
                runs.append(run)
            cache[scen] = runs
        if not cache[scen]:
            continue
        written[stem] = F.plot_figure(cache[scen], stem, fig_dir / f"{stem}.png",
                                      title=f"{title} (seed {seed})", panels=panels)
    return written, notes


# --------------------------------------------------------------------------------------
# The claims over the conditions; the story table
# --------------------------------------------------------------------------------------

#: A percentage of the reference side is shown only when the reference is at least this
#: fraction of the largest magnitude either side takes over the seeds (the metric's scale
#: in these runs) and has the other side's sign: a PID value near zero (a final
#: displacement of 0.3 mm against the ANC's 18 mm) made percentages like −5932 %, which
#: say nothing. Otherwise the difference is shown in the metric's unit.
PCT_MIN_REFERENCE = 0.1


def difference_pct(anc: Mapping[str, Any], pid: Mapping[str, Any]) -> float | None:
    """A − B as a percentage of B's median; None without two numbers, when B is zero
    or near zero relative to the metric's scale (:data:`PCT_MIN_REFERENCE`) or the
    signs differ."""
    a, b = anc.get("median"), pid.get("median")
    if a is None or b is None or "true" in anc or not b:
        return None
    scale = max(abs(x) for s in (anc, pid) for x in (s.get("min"), s.get("max"), s["median"])
                if x is not None)
    if abs(b) < PCT_MIN_REFERENCE * scale or (a != 0.0 and (a > 0) != (b > 0)):
        return None
    return 100.0 * (a - b) / abs(b)


def difference_text(a: Mapping[str, Any], b: Mapping[str, Any] | None, metric: str) -> str:
    """The ``A − B`` cell: ``-12 %`` of B's median where a percentage means something
    (:func:`difference_pct`), else the difference of the medians in the shown unit
    (``+0.0123 deg``); ``–`` without two numbers."""
    if b is None or "true" in a or a.get("median") is None or b.get("median") is None:
        return "–"
    d = difference_pct(a, b)
    if d is not None:
        return "0 %" if round(d) == 0 else f"{d:+.0f} %"
    unit, f = M.display_unit(metric)
    diff = (a["median"] - b["median"]) * f
    return "0" if diff == 0.0 else f"{diff:+.3g} {unit}"


def _side_name(s: Mapping[str, Any], scenario: str) -> str:
    return C.Side(s["variant"], s["scenario"]).name(scenario)


def test_row(t: Mapping[str, Any]) -> dict[str, str]:
    """One test as the claims tables show it, each value on the row of its metric.

    Returns ``metric`` (``name (unit)``: the metric that decided; when both sides of a
    ``peak_current`` are saturated at the drivers' limit, the ``when_saturated`` metric
    with the saturated one named), ``test`` (in words, thresholds in the shown unit),
    ``a`` and ``b`` (``side: median [min–max]`` of that metric; ``b`` the threshold or
    ``–`` for a one-sided test), ``diff`` (:func:`difference_text`), ``result``
    (verdict, the numbers compared, per-seed agreement) and ``verdict``.
    """
    shown = t.get("decided_by") or t
    metric = shown["metric"]
    label = f"{metric} ({_unit(metric)})"
    if shown is not t:
        a, b = t["a"], t["b"]
        peak = C._fmt(M.display(t["metric"], a["median"])[0])
        label += (f", deciding: {t['metric']} saturated on both sides ({peak} "
                  f"{_unit(t['metric'])}; {1000 * a['time_at_limit']:.0f} ms and "
                  f"{1000 * b['time_at_limit']:.0f} ms at the limit)")
    scen = t["scenario"]
    a = shown["a"]
    b = shown.get("b")
    a_text = f"{_side_name(a, scen)}: {C.side_text(a, metric, True)}"
    if b is not None:
        b_text = f"{_side_name(b, scen)}: {C.side_text(b, metric, True)}"
    elif t["relation"] in C.THRESHOLD:
        b_text = f"threshold: {C._threshold(t['value'], metric, True)}"
    else:
        b_text = "–"
    result = C.detail(t, True)
    if t["seeds_agree"]:
        result += f" (per seed {t['seeds_agree']})"
    return {"metric": label, "test": C.describe(t, True), "a": a_text, "b": b_text,
            "diff": difference_text(a, b, metric), "result": result,
            "verdict": t["verdict"]}


def story_rows(claims: Sequence[dict]) -> list[dict[str, Any]]:
    """The report's first table, one entry per claim: ``id``, ``claim``, ``nominal``
    (verdict of the paper batch; ``undecided (would be …)``), ``decided``, ``would_hold``,
    ``undecided_reason``, ``front`` (the front reading in words, or ``""``), ``holds``,
    ``conditions`` (``k/n = f % [lo–hi %] (±h)`` or ``–``), ``saturated`` (the sides
    whose peak current is the drivers' limit),
    ``influential`` (the conditions that move the verdict most) and ``tests``: one
    :func:`test_row` per test, so that a table shows one row per test and every value
    stays on the row of its metric whatever wraps."""
    out = []
    for c in claims:
        sat = []
        for t in c["tests"]:
            for s in (t["a"], t["b"]):
                if s is not None and s.get("saturated"):
                    name = f"{s['variant']}@{s['scenario']}"
                    if name not in sat:
                        sat.append(name)
        cond = c.get("conditions")
        ctext = "–"
        if cond and cond["n"]:
            ctext = (f"{cond['holds']}/{cond['n']} = {100 * cond['fraction']:.0f} % "
                     f"[{100 * cond['ci_low']:.0f}–{100 * cond['ci_high']:.0f} %] "
                     f"(±{100 * K.wilson_half_width(cond['holds'], cond['n']):.0f})")
        if not c.get("decided", True):
            nominal = f"undecided (would be {c['would']})"
        else:
            nominal = "holds" if c["holds"] else "not reproduced"
        reading = c.get("front_reading")
        out.append({"id": c["id"], "claim": f"{c['claim']} ({c['source']})",
                    "nominal": nominal, "decided": c.get("decided", True),
                    "would_hold": c.get("would_hold", c["holds"]),
                    "undecided_reason": c.get("undecided_reason", ""),
                    "front": (f"front reading ({reading['a']} against {reading['b']}): "
                              f"{reading['text']}") if reading else "",
                    "holds": c["holds"], "conditions": ctext, "saturated": sat or ["–"],
                    "tests": [test_row(t) for t in c["tests"]],
                    "influential": c.get("influential") or [],
                    "influential_of": _mapped_test(c)})
    return out


def _mapped_test(c: Mapping[str, Any]) -> str | None:
    """The metric of the test the sensitivity is of, when it is not the claim's verdict."""
    mapped = c.get("mapped")
    if not mapped or mapped == "claim":
        return None
    return c["tests_over_conditions"][int(mapped.split()[1])]["metric"]


def attach_conditions(evaluated: list[dict], mapped: Sequence[dict]) -> None:
    """Put each claim's ``conditions``, ``sensitivity`` and ``influential`` (from
    :func:`scorpio.pipeline.analysis.conditions.map_claims`) into its claim object."""
    by_id = {m["id"]: m for m in mapped}
    for c in evaluated:
        m = by_id.get(c["id"])
        if m is None:
            continue
        changes = any(v > 0 for v in m["sensitivity"].values())
        c["conditions"] = m["conditions"]
        c["tests_over_conditions"] = m["tests"]
        c["mapped"] = m["mapped"]
        c["sensitivity"] = m["sensitivity"]
        c["influential"] = m["influential"] if changes else []


def write_claim_maps(mapped: Sequence[dict], table: pd.DataFrame, cs: K.ConditionSet,
                     out: Path) -> dict[str, Path]:
    """Draw ``figures/claim_map_CN.png`` for each claim: its verdict in every condition
    over the two conditions that move it most (the first two when none does)."""
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    by_name = {c.name: c for c in cs.conditions}
    written = {}
    for m in mapped:
        ax = m["influential"]
        if len(ax) < 2:
            continue
        cx, cy = by_name[ax[0]], by_name[ax[1]]
        holds = [m["verdicts"].get(int(j), False) for j in table.index]
        k = m["conditions"]
        title = (f"{m['id']}: holds in {k['holds']}/{k['n']} conditions "
                 f"({100 * k['fraction']:.0f} %, 95 % CI {100 * k['ci_low']:.0f}–"
                 f"{100 * k['ci_high']:.0f} %, ±"
                 f"{100 * K.wilson_half_width(k['holds'], k['n']):.0f})")
        if m["mapped"] != "claim":  # the claim never turns: the map of its bottleneck test
            t = m["tests"][int(m["mapped"].split()[1])]
            title += (f"\nshown: its test {t['metric']} ({t['test']}), "
                      f"holds in {t['holds']}/{t['n']}")
        stem = f"claim_map_{m['id']}"
        # axes as a person reads them (an angle condition in degrees, metrics.display_unit_of)
        (ux, kx), (uy, ky) = M.display_unit_of(cx.unit), M.display_unit_of(cy.unit)
        written[stem] = F.plot_claim_map(
            table[cx.name] * kx, table[cy.name] * ky, holds, fig_dir / f"{stem}.png",
            xlabel=f"{cx.name} ({ux}; S1 = {m['sensitivity'][cx.name]:.2f})",
            ylabel=f"{cy.name} ({uy}; S1 = {m['sensitivity'][cy.name]:.2f})",
            title=title, nominal=(cx.nominal * kx, cy.nominal * ky))
    return written


def sensitivity_rows(mapped: Sequence[dict], cs: K.ConditionSet) -> list[list[str]]:
    """The sensitivity table: one row per claim, the first-order index of its verdict to
    each condition (header first)."""
    names = cs.names()
    rows = [["claim", "holds in", "of", *names]]
    for m in mapped:
        k = m["conditions"]
        of = "claim"
        if m["mapped"] != "claim":
            t = m["tests"][int(m["mapped"].split()[1])]
            of = f"{t['metric']} ({t['holds']}/{t['n']})"
        rows.append([m["id"], f"{k['holds']}/{k['n']}", of,
                     *[f"{m['sensitivity'][n]:.2f}" for n in names]])
    return rows


def write_conditions_md(mapped: Sequence[dict], table: pd.DataFrame, cs: K.ConditionSet,
                        cdf: pd.DataFrame, out: Path,
                        claims: Sequence[C.Claim] | None = None) -> Path:
    """Write ``conditions.md``: the conditions drawn, each claim's fraction and its
    sensitivity table. Angles in degrees (``metrics.display_unit_of``; the conditions
    file and ``conditions.parquet`` keep radians); with ``claims``, their tests'
    thresholds too."""
    n_ok = int((cdf["status"] == "complete").sum()) if len(cdf) else 0
    cond_rows = [["condition", "what", "unit", "range", "nominal", "applied to"]]
    for c in cs.conditions:
        unit, f = M.display_unit_of(c.unit)

        def num(v: float, f: float = f) -> str:
            return f"{v:g}" if f == 1.0 else f"{v * f:.3g}"

        cond_rows.append([c.name, c.doc, unit, f"{num(c.low)}–{num(c.high)}", num(c.nominal),
                          ", ".join(c.scenarios) if c.scenarios else "every scenario"])
    frac = [["claim", "holds in", "fraction", "95 % interval (Wilson)", "half-width",
             "moved most by"]]
    for m in mapped:
        k = m["conditions"]
        top = [f"{n} ({m['sensitivity'][n]:.2f})" for n in m["influential"]
               if m["sensitivity"][n] > 0]
        frac.append([m["id"], f"{k['holds']}/{k['n']}", f"{100 * k['fraction']:.0f} %",
                     f"{100 * k['ci_low']:.0f}–{100 * k['ci_high']:.0f} %",
                     f"±{100 * K.wilson_half_width(k['holds'], k['n']):.1f} points",
                     ", ".join(top) or "– (the same verdict in every condition)"])
    by_id = {c.id: c for c in claims or ()}
    blocks = [["claim", "test", "scenario", "holds in"]]
    for m in mapped:
        for t in m["tests"]:
            words = t["test"]
            if m["id"] in by_id:
                words = C.describe(by_id[m["id"]].tests[t["index"]], True)
            blocks.append([m["id"], f"{t['metric']}: {words}", t["scenario"],
                           f"{t['holds']}/{t['n']}"])
    md = ["# The claims over the conditions the paper leaves open", "",
          f"{len(table)} conditions, a Latin hypercube (seed {cs.seed}) over "
          f"`{Path(cs.source).name}`; {len(cdf)} runs ({n_ok} complete), sensor-noise seed "
          f"{cs.run_seed}. In each condition every claim is tested by its own tests on that "
          "condition's runs; a claim whose runs failed or whose metrics are undefined does "
          "not hold there. Sensitivity: first-order indices S1 of the verdict (1 holds, "
          "0 not) by SALib's RBD-FAST on the same sample — the share of the verdict's "
          "variance that each condition explains alone (0: does not move it).", "",
          "## Conditions", "", markdown_table(cond_rows), "",
          "## Where each claim holds", "", markdown_table(frac), "",
          "## Which test blocks each claim", "",
          "A claim holds in a condition when all its tests hold there; each test's count "
          "says which one blocks it, and where.", "", markdown_table(blocks), "",
          "## Sensitivity of each verdict (S1)", "",
          "Of the claim's verdict; when that is the same in every condition, of its "
          "bottleneck (`of`): the test holding in the fewest conditions among those whose "
          "verdict varies. The maps show the same verdict.", "",
          markdown_table(sensitivity_rows(mapped, cs)),
          "", "Maps: `figures/claim_map_CN.png`; the conditions drawn: "
          "`conditions/conditions.parquet`.", ""]
    return write_text_atomic(out / "conditions.md", "\n".join(md))


def _html_story(claims: Sequence[dict]) -> str:
    """The claims table the report opens with: one row per test, the claim's id, text,
    verdict and conditions spanning its rows (``rowspan``), so that however a cell
    wraps each value stays level with its metric (tests/test_report_browser.py checks
    it in Chromium)."""
    out = ['<table class="claims">', "<tr><th>id</th><th>claim</th><th>nominal verdict</th>"
           "<th>holds in conditions [95 % CI]</th><th>metric (unit)</th><th>test</th>"
           "<th>A</th><th>B</th><th>A − B</th><th>result</th></tr>"]
    for r in story_rows(claims):
        cls = ("ok" if r["holds"] else "no") if r["decided"] else "open"
        of = (f" (its bottleneck test, {r['influential_of']})" if r["influential_of"]
              else "")
        infl = (f"<br><small>moved most by {html.escape(', '.join(r['influential']) + of)}"
                "</small>" if r["influential"] else "")
        span = f' rowspan="{len(r["tests"])}"' if len(r["tests"]) > 1 else ""
        for i, t in enumerate(r["tests"]):
            tcls = {"holds": "ok", "fails": "no"}.get(t["verdict"], "")
            head = (f'<td class="{cls}"{span}>{html.escape(r["id"])}</td>'
                    f'<td class="txt"{span}>{html.escape(r["claim"])}</td>'
                    f'<td class="{cls} verdict long"{span}>{html.escape(r["nominal"])}'
                    + (f"<br><small>{html.escape(r['undecided_reason'])}</small>"
                       if not r["decided"] else "")
                    + (f"<br><small>{html.escape(r['front'])}</small>" if r["front"] else "")
                    + "</td>"
                    f"<td{span}>{html.escape(r['conditions'])}{infl}</td>") if i == 0 else ""
            # long names (payload1_final_displacement) may break; numbers never do
            out.append(f'<tr>{head}<td class="metric long">{html.escape(t["metric"])}</td>'
                       f'<td class="long">{html.escape(t["test"])}</td>'
                       f'<td class="value">{html.escape(t["a"])}</td>'
                       f'<td class="value">{html.escape(t["b"])}</td>'
                       f'<td class="value diff">{html.escape(t["diff"])}</td>'
                       f'<td class="{tcls} long">{html.escape(t["result"])}</td></tr>')
    out.append("</table>")
    out.append("<p><small>One row per test of <code>data/claims.toml</code>. A, B: the "
               "sides the test compares, median [min–max] over the seeds, in the unit "
               "shown; A − B in % of B's median, or in the unit where B is near zero "
               "against the values (under 10 % of the largest) or of the other sign. A "
               "side whose peak current is the drivers' limit on both sides shows the "
               "metric that decides instead.</small></p>")
    return "\n".join(out)


def _html_claims(claims: Sequence[dict]) -> str:
    """The tests behind the verdicts (the Method section), one row per test."""
    rows = verdict_rows(claims)
    out = ["<details><summary>The tests behind the verdicts</summary><table>",
           "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in rows[0]) + "</tr>"]
    for r in rows[1:]:
        cls = {"holds": "ok", "fails": "no"}.get(r[4].split(":", 1)[0], "")
        out.append("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r[:4])
                   + f'<td class="{cls}">{html.escape(r[4])}</td></tr>')
    out.append("</table></details>")
    return "\n".join(out)


_CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1400px}
table{border-collapse:collapse;margin:1em 0;font-size:13px}
td,th{border:1px solid #bbb;padding:3px 6px;vertical-align:top;text-align:left}
th{background:#eee}td.ok{background:#e6f4e6}td.no{background:#fbe3e3}
td.open{background:#fdf3d6}
td.txt{max-width:22em}img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}
table.claims{width:100%}table.claims td.long{overflow-wrap:anywhere;min-width:7em}
table.claims td.txt{min-width:8em;width:11em}table.claims td.metric{min-width:8em}
table.claims td.diff{white-space:nowrap}"""


def write_index(claims: Sequence[dict], df: pd.DataFrame, out: Path, info: dict,
                figures: dict[str, Path], links: dict[str, Path], notes: list[str],
                wall_time_s: float | None, *, maps: Mapping[str, Path] | None = None,
                fronts: Path | None = None,
                sensitivity: list[list[str]] | None = None,
                n_conditions: int | None = None) -> Path:
    """Write ``index.html``, in the order of the story: the claims table (one row per
    test: nominal verdict, fraction of conditions, the sides compared, A − B), the
    tuning fronts, the claim maps with the sensitivity table, the paper-layout figures;
    then the method (how verdicts are computed, the tests) and the files."""
    note_html = "".join(f"<p>{html.escape(p)}</p>" for p in _notes(df, info) if p)
    note_html = note_html.replace("**", "")
    def rel(p: Path) -> str:
        return html.escape(p.resolve().relative_to(out.resolve()).as_posix())

    link_items = "".join(f'<li><a href="{rel(p)}">'
                         f"{html.escape(name)}</a></li>" for name, p in links.items())
    figs = "".join(
        f'<figure><img alt="{stem}" src="{rel(p)}">'
        f"<figcaption>{html.escape(PAPER_FIGURES[stem][1])} — "
        f"<code>{html.escape(PAPER_FIGURES[stem][0])}</code></figcaption></figure>"
        for stem, p in figures.items())
    timing = f" in {wall_time_s:.0f} s" if wall_time_s is not None else ""
    cond_line = (f", each claim also tested in {n_conditions} sampled conditions"
                 if n_conditions else "")
    if fronts is not None:
        fronts_html = (f'<figure><img alt="fronts" src="{rel(fronts)}"><figcaption>Effort '
                       "against disturbance rejection of every evaluation of each "
                       "controller's tuning study (one curve per controller, the shipped "
                       "points marked; <code>data/tuning/</code>)</figcaption></figure>")
    else:
        fronts_html = ("<p>No tuning fronts (<code>data/tuning/*/front.parquet</code>) were "
                       "available to draw.</p>")
    map_html = "".join(f'<figure><img alt="{html.escape(k)}" src="{rel(p)}"></figure>'
                       for k, p in (maps or {}).items())
    if sensitivity:
        map_html += ("<p>Sensitivity of each verdict to each condition (first-order index "
                     "S1, SALib RBD-FAST; <code>conditions.md</code>):</p><table>"
                     + "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in sensitivity[0])
                     + "</tr>" + "".join("<tr>" + "".join(f"<td>{html.escape(x)}</td>"
                                                          for x in r) + "</tr>"
                                         for r in sensitivity[1:]) + "</table>")
    if not map_html:
        map_html = "<p>No conditions were run (<code>--conditions 0</code>).</p>"
    page = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            "<title>Scorpio ANC — the paper's experiments</title>",
            f"<style>{_CSS}</style>", "</head><body>",
            "<h1>The paper's experiments and claims, in simulation</h1>",
            f"<p>{html.escape(headline(claims)).replace('**', '')} At the paper's point "
            f"({len(df)} runs{cond_line}{timing}).</p>",
            "<h2>Claims</h2>", _html_story(claims),
            "<h2>Tuning fronts</h2>", fronts_html,
            "<h2>Where each claim holds: maps over the conditions</h2>", map_html,
            "<h2>Figures (first seed; ANC solid, PID dotted, LQR dash-dot)</h2>", figs,
            "<h2>Method</h2>", note_html, _html_claims(claims),
            "<h2>Files</h2>", f"<ul>{link_items}</ul>",
            *(f"<p>{html.escape(x)}</p>" for x in notes),
            "</body></html>"]
    return write_text_atomic(out / "index.html", "\n".join(page))


def write_paper_report(results: pd.DataFrame, out: str | Path, batch_dir: str | Path, *,
                 claims: Sequence[C.Claim] | None = None,
                 claims_file: str | Path | None = None,
                 t_start: float | None = None,
                 conditions: tuple[pd.DataFrame, pd.DataFrame, K.ConditionSet] | None = None,
                 fronts: Callable[[Path], Path | None] | None = None,
                 convergence: Mapping[str, Any] | None = None,
                 tuning_dir: str | Path | None = None) -> PaperReport:
    """Write the report of a finished paper batch.

    Parameters
    ----------
    results : pandas.DataFrame
        The batch results (:func:`run_batch`'s table).
    out : path
        Report directory (created).
    batch_dir : path
        The batch directory (``batch.json`` and ``runs/`` for the figures).
    claims : sequence of Claim, optional
        Loaded claims (default: read ``claims_file``).
    claims_file : path, optional
        Claims file (default ``data/claims.toml``).
    t_start : float, optional
        ``time.perf_counter()`` at the start of the command, for the wall time.
    conditions : (DataFrame, DataFrame, ConditionSet), optional
        The conditions batch's results, the sampled conditions and the conditions file:
        adds ``conditions`` to each claim, ``conditions.md`` and the claim maps.
    fronts : callable, optional
        ``fronts(png_path) -> path or None`` draws the tuning fronts into the report.
    convergence : mapping, optional
        The studies' convergence (``evaluate_claims``; default: the committed studies).
    tuning_dir : path, optional
        Where the front readings' studies are (default ``data/tuning``).

    Returns
    -------
    PaperReport
    """
    out = Path(out)
    batch_dir = Path(batch_dir)
    out.mkdir(parents=True, exist_ok=True)
    if claims is None:
        claims = C.load_claims(claims_file)
    try:
        info = json.loads((batch_dir / "batch.json").read_text())
    except (OSError, json.JSONDecodeError):
        info = {}
    evaluated = C.evaluate_claims(results, claims=claims, convergence=convergence)
    attach_fronts(evaluated, tuning_dir, convergence, front_studies(info.get("spec") or {}))
    files: dict[str, Path] = {}
    maps: dict[str, Path] = {}
    sens = None
    n_cond = None
    if conditions is not None:
        cdf, table, cs = conditions
        mapped = K.map_claims(cdf, table, mappable(claims), cs)
        attach_conditions(evaluated, mapped)
        (out / "conditions").mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "conditions" / "conditions.parquet") as tmp:
            table.to_parquet(tmp)
        files["conditions.md"] = write_conditions_md(mapped, table, cs, cdf, out, claims)
        maps = write_claim_maps(mapped, table, cs, out)
        sens = sensitivity_rows(mapped, cs)
        n_cond = len(table)
    files["claims.md"] = write_claims_md(evaluated, results, out, info)
    files["claims.json"] = write_claims_json(evaluated, out)
    files["metrics.md"] = write_metrics_md(results, claims, out)
    files["ablation.md"] = write_ablation_md(results, claims, evaluated, out)
    figures, notes = write_paper_figures(results, batch_dir, out, info)
    files.update(figures)
    files.update(maps)
    fronts_png = None
    if fronts is not None:
        (out / "figures").mkdir(parents=True, exist_ok=True)
        fronts_png = fronts(out / "figures" / "fronts.png")
        if fronts_png is not None:
            files["fronts"] = fronts_png
    links = {k: v for k, v in files.items() if k not in figures and k not in maps
             and k != "fronts"}
    for name in ("summary.md", "results.parquet", "batch.json"):
        p = batch_dir / name
        if p.is_file() and p.resolve().is_relative_to(out.resolve()):
            links[f"batch/{name}"] = p
    if conditions is not None:
        for name in ("results.parquet", "conditions.parquet"):
            p = out / "conditions" / name
            if p.is_file():
                links[f"conditions/{name}"] = p
    wall = None if t_start is None else time.perf_counter() - t_start
    files["index.html"] = write_index(evaluated, results, out, info, figures, links, notes,
                                      wall, maps=maps, fronts=fronts_png, sensitivity=sens,
                                      n_conditions=n_cond)
    wall = None if t_start is None else time.perf_counter() - t_start
    return PaperReport(out=out, results=results, claims=evaluated, files=files,
                       wall_time_s=wall,
                       conditions=conditions[0] if conditions is not None else None)


def summary_lines(report: PaperReport) -> list[str]:
    """The claims in one line each, for the terminal."""
    lines = []
    for c in report.claims:
        tests = ", ".join(f"{t['metric']} {t['verdict']}" for t in c["tests"])
        cond = c.get("conditions")
        where = (f"in {cond['holds']:>3}/{cond['n']:<3} conditions "
                 f"[{100 * cond['ci_low']:.0f}-{100 * cond['ci_high']:.0f} %]  "
                 if cond else "")
        if not c.get("decided", True):
            head = f"undecided (would {'hold' if c['would_hold'] else 'fail'})"
        else:
            head = "holds" if c["holds"] else "NOT REPRODUCED"
        lines.append(f"{c['id']:<4} {head:<15} {where}{tests}")
        if c.get("front_reading"):
            lines.append(f"     front: {c['front_reading']['text']}")
    return lines
