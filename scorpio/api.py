"""The public API: what a script or a notebook calls, as ``scorpio.NAME``.

Every function here is a thin wrapper over the library function that does the work
(named in its docstring), the same one the command line calls: it takes the inputs a
notebook has at hand (a shipped name or a file, a dict or ``KEY=VALUE`` strings),
returns data (DataFrames, dataclasses, dicts), writes files only when given an output
(``out=``), and raises the :mod:`scorpio.errors` types (a
:class:`~scorpio.errors.ConfigError` for bad input, naming the file, key or value).

``import scorpio`` does not import this module: :mod:`scorpio` loads it on the first
use of one of its names (PEP 562), so the import stays fast. Examples: ``docs/api.md``.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.controllers import make_controller
from scorpio.errors import ConfigError
from scorpio.pipeline.analysis.regression import CheckResult
from scorpio.pipeline.analysis.regression import check as _check
from scorpio.pipeline.logs.readers import open_log
from scorpio.pipeline.reanalysis.analyse import Reanalysis
from scorpio.pipeline.sim.rundir import RunData, RunDir
from scorpio.pipeline.sim.runner import RunResult

__all__ = ["CheckResult", "Reanalysis", "RunData", "RunDir", "RunResult", "check",
           "decode", "evaluate_claims", "identify", "load_scenario", "make_controller",
           "open_log", "reanalyze", "run_batch", "simulate", "tune"]

Overrides = Mapping[str, Any] | Sequence[str] | None


def _claim(out: str | Path, command: str, force: bool, inputs: Sequence[Any]) -> Path:
    """``out`` under the output policy (:func:`scorpio.pipeline.output.claim_output`),
    as the command line claims it: never a directory scorpio did not write, nor an
    input."""
    from scorpio.pipeline.output import claim_output

    claim_output(out, command, force=force, create=False,
                 inputs=[Path(p) for p in inputs if p is not None])
    return Path(out)


def simulate(scenario: Any, controller: Any = "anc", seed: int = 0,
             overrides: Overrides = None, out: str | Path | None = None, *,
             logs: str = "all", can_format: str = "blf", fmi_version: int | None = None,
             force: bool = False) -> RunResult:
    """Run one closed-loop co-simulation (:func:`scorpio.pipeline.sim.runner.simulate`).

    Parameters
    ----------
    scenario : str, path, dict or Scenario
        A shipped scenario's name (``"push_150N"``), a ``.toml`` file or a dict.
    controller : str or Controller
        ``"anc"``, ``"pid"``, ``"lqr"`` or an instance (:func:`make_controller`).
    seed : int
        Sensor noise and the scenario's random draws.
    overrides : mapping or list of "KEY=VALUE", optional
        ``{"duration": 2.0, "plant.M": 180, "ctl.attitude.k1": 40}``; keys are checked
        against the controller's and the plant's parameters when ``controller`` is a
        name (as ``scorpio simulate --set``).
    out : path, optional
        Write the run directory there (read it back with :class:`RunDir`); nothing is
        written without it.

    Returns
    -------
    RunResult
        ``timeseries`` (DataFrame, one row per 5 ms), ``metrics`` (dict),
        ``events``, ``status``, ``fell``; :meth:`RunResult.headline`.
    """
    from scorpio.config import check_set_keys, parse_assignments
    from scorpio.pipeline.sim.runner import set_prefixes
    from scorpio.pipeline.sim.runner import simulate as _simulate

    ov = parse_assignments(overrides)
    if isinstance(controller, str):
        check_set_keys(ov, set_prefixes(controller))
    if out is not None:
        from scorpio.pipeline.sim.scenario import find

        # a scenario given by name or file is an input the run directory never replaces
        _claim(out, "simulate", force,
               [find(scenario) if isinstance(scenario, str | Path) else None])
    return _simulate(scenario, controller, seed, ov, out, fmi_version=fmi_version,
                     logs=logs, can_format=can_format)


def load_scenario(name_or_path: str | Path, overrides: Overrides = None) -> dict:
    """A scenario file read and validated, ``overrides`` applied
    (:func:`scorpio.pipeline.sim.scenario.load`); random values are still ranges."""
    from scorpio.config import parse_assignments
    from scorpio.pipeline.sim.scenario import load

    return load(name_or_path, parse_assignments(overrides))


def run_batch(spec: Any, out: str | Path | None = None, *, workers: int | None = None,
              resume: bool = False, logs: str | None = None, lockstep: bool = True,
              summary: bool = True, force: bool = False, **options: Any) -> pd.DataFrame:
    """Run a batch and return its results table, one row per run
    (:func:`scorpio.pipeline.batch.engine.run_batch`).

    Parameters
    ----------
    spec : BatchSpec, str or path
        A loaded spec, a shipped batch name (``"ci"``) or a batch ``.toml`` file.
    out : path, optional
        The batch directory (``results.parquet``, ``runs/``, the summary). Without it
        the batch runs in a temporary directory that is removed: only the table is kept.
    **options
        ``scheduler``, ``dask_local``, ``progress``, ``reduce`` of the engine.
    """
    from scorpio.pipeline.batch import spec as batch_spec
    from scorpio.pipeline.batch.engine import run_batch as _run_batch

    if not isinstance(spec, batch_spec.BatchSpec):
        spec = batch_spec.load(spec)
    kw = dict(workers=workers, resume=resume, logs=logs, lockstep=lockstep, force=force,
              **options)
    if out is not None:
        return _run_batch(spec, out, summary=summary, **kw)
    with tempfile.TemporaryDirectory(prefix="scorpio-batch-") as tmp:
        return _run_batch(spec, Path(tmp) / spec.name, summary=False, **kw)


def reanalyze(log: str | Path, out: str | Path | None = None, *,
              dbc: str | Path | None = None, signal_map: str | Path | None = None,
              overrides: Overrides = None, force: bool = False,
              dt: float | None = None) -> Reanalysis:
    """Re-run the attitude filter and the CoG identification on a log, offline
    (:func:`scorpio.pipeline.reanalysis.reanalyze`).

    ``log`` is a run directory, ``timeseries.parquet``, ``log.mcap``, a CAN log or a CSV
    IMU table; ``overrides`` are ``kf.KEY``, ``cog.KEY`` or ``map....`` assignments. With
    ``out`` the report is written there (:func:`scorpio.pipeline.reanalysis.write_outputs`).
    ``dt`` is the grid's period, s (``scorpio reanalyze --dt``); default the log's own
    rate (its IMU's median sample interval), which is the controller's 5 ms for the
    project's own logs. The axis and sign check's findings are in
    ``metrics["axes"]``.

    Returns
    -------
    Reanalysis
        ``frame`` (DataFrame on the grid), ``metrics``, ``events``.
    """
    from scorpio.pipeline.reanalysis import reanalyze as _reanalyze
    from scorpio.pipeline.reanalysis import write_outputs

    if out is not None:
        _claim(out, "reanalyze", force, [log, dbc, signal_map])
    res = _reanalyze(log, dbc=dbc, signal_map=signal_map, overrides=overrides, dt=dt)
    if out is not None:
        write_outputs(res, out)
    return res


def decode(log: str | Path, dbc: str | Path | None = None, out: str | Path | None = None,
           *, fmt: str = "parquet", signals: Sequence[str] | None = None,
           start: float | None = None, stop: float | None = None,
           force: bool = False) -> dict[str, Any]:
    """Decode the DBC messages of a CAN log.

    Parameters
    ----------
    log : path
        A CAN log the readers take (``.blf``, ``.asc``, ``.log``, ``.mf4``, ...).
    dbc : path, optional
        The DBC (default: the project's, ``data/scorpio.dbc``).
    out : path, optional
        With it, one ``<message>.parquet`` (or ``.csv``, ``fmt``) file per message is
        written there and the summary returned
        (:func:`scorpio.pipeline.logs.decode_file.decode_log`, ``scorpio decode``).
        Without it nothing is written: the messages are returned as DataFrames.
    signals, start, stop
        Only these signals; only frames from ``start`` to before ``stop`` (s from the
        log's first frame).

    Returns
    -------
    dict
        Without ``out``: message name -> DataFrame (``timestamp_ns`` and one column per
        signal, raw values scaled as cantools does). With ``out``: the summary
        (``read``, ``decode``, ``files``, ``warning``).
    """
    from scorpio.data import SCORPIO_DBC
    from scorpio.pipeline.logs.decode_file import decode_log

    dbc = SCORPIO_DBC if dbc is None else dbc
    if out is not None:
        return decode_log(Path(log), Path(dbc), Path(out), fmt,
                          list(signals) if signals else None, start, stop,
                          progress=False, force=force)
    # nothing written: the same decode into a temporary directory, read back, removed
    # (one implementation of the selection, the time window and the file schema)
    with tempfile.TemporaryDirectory(prefix="scorpio-decode-") as tmp:
        summary = decode_log(Path(log), Path(dbc), Path(tmp) / "out", "parquet",
                             list(signals) if signals else None, start, stop,
                             progress=False)
        return {label: pd.read_parquet(f["file"]) for label, f in summary["files"].items()}


def identify(log: str | Path, out: str | Path | None = None, *,
             dbc: str | Path | None = None, signal_map: str | Path | None = None,
             known: Mapping[str, float] | Sequence[str] | None = None,
             free: Sequence[str] = (), window_s: float = 1.0, validate: bool = False,
             controller: str | None = None, force: bool = False,
             progress: Callable[[str], None] | None = None) -> dict:
    """Identify the plant's parameters from a log
    (:func:`scorpio.pipeline.identify.report.identify`).

    ``known`` fixes FMU parameters (a mapping, or ``"NAME=VALUE"`` strings as
    ``--known``); ``free`` also fits these (``"M"``). With ``validate`` the experiment is
    re-run closed loop with the identified and the nominal plant. With ``out``
    ``identified.toml`` (a plant file for ``simulate --plant``), ``identify.json`` and
    the report are written there.

    Returns
    -------
    dict
        ``parameters`` (name -> ``value``, ``unit``, ``ci95``, ``identifiable``),
        ``fit``, ``partial``, ... (``identify.json``'s content).
    """
    from scorpio.pipeline.identify import report as rep

    if out is not None:
        _claim(out, "identify", force, [log, dbc, signal_map])
    if known is not None and not isinstance(known, Mapping):
        known = rep.parse_known(list(known))
    result = rep.identify(log, dbc, signal_map, known, list(free), window_s=window_s,
                          progress=progress)
    if validate:
        result["validation"] = rep.validate(result, controller, progress=progress)
    if "time" in result:  # as scorpio identify records it
        result["time"]["validation_s"] = result.get("validation", {}).get("time_s", 0.0)
    if out is not None:
        rep.write_outputs(result, out)
    return result


def tune(name: str, out: str | Path, budget: int = 2000, seed: int = 0,
         **options: Any) -> dict[str, Any]:
    """Run the tuning study of ``name`` (a table of ``data/tuning/spaces.toml``) until it
    converges, into the study directory ``out``
    (:func:`scorpio.pipeline.tuning.study.run_study`; ``options``: ``seeds``,
    ``min_evaluations``, ``keys``, ``objective``, ``executor``, ``resume``, ``plant``
    (a plant parameter file such as ``scorpio identify``'s ``identified.toml``: every
    evaluation runs on it), ...).

    A study always writes ``out`` (its trials are its result); the returned dict is
    ``study.json``'s content: the front, the pick and the convergence report.
    """
    from scorpio.pipeline.tuning.study import run_study

    return run_study(name, budget, seed, out, **options)


def evaluate_claims(results: Any, claims_file: str | Path | None = None,
                    **options: Any) -> list[dict[str, Any]]:
    """Test the paper's claims on a results table
    (:func:`scorpio.pipeline.analysis.claims.evaluate_claims`).

    ``results`` is a results table (:func:`run_batch`) or a batch directory (its
    ``results.parquet``). Returns one dict per claim: ``id``, ``claim``, ``holds``,
    ``verdict``, ``tests``.
    """
    from scorpio.pipeline.analysis.claims import evaluate_claims as _evaluate

    if isinstance(results, str | Path):
        p = Path(results)
        table = p / "results.parquet" if p.is_dir() else p
        if not table.is_file():
            raise ConfigError(f"{p}: not a batch directory (no results.parquet)")
        try:
            results = pd.read_parquet(table)
        except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a damaged file
            raise ConfigError(f"{table}: cannot be read ({type(exc).__name__})") from None
    return _evaluate(results, claims_file, **options)


def check(batch: str | Path = "ci", baseline: str | Path | None = None,
          **options: Any) -> CheckResult:
    """Run a batch (or read its results) and compare its metrics with a baseline
    (:func:`scorpio.pipeline.analysis.regression.check`: ``results``, ``junit``,
    ``markdown``, ``update_baseline``, ``sets``, ``workers``).

    Returns
    -------
    CheckResult
        ``regressions``, ``improvements``, ``moved``, ``coverage``; ``failed(strict)``.
    """
    return _check(batch, baseline, **options)
