"""Run directories: written complete under a temporary name, then renamed into place.

A reader can trust a run directory whose ``run.json`` exists: it is the last file
written inside the temporary directory, and the directory only gets its final name once
everything is in it. A failed or interrupted run is written the same way, with its
``status`` saying so.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

import pandas as pd

from scorpio.errors import ConfigError
from scorpio.pipeline import metrics as M
from scorpio.pipeline.output import atomic_dir, write_json_atomic


def disk_error(path: Path, exc: OSError):
    """The one-line project error for a file that could not be written (disk full, ...)."""
    from scorpio.errors import RunFailed

    return RunFailed(f"{path}: cannot write ({exc.strerror or exc})")


def write_json(path: Path, obj: Any, *, durable: bool = True) -> None:
    """Write JSON atomically (:func:`scorpio.pipeline.output.write_json_atomic`).

    With ``durable`` the file is flushed to disk (``fsync``) before the rename, so it
    survives a power cut. The files inside a run directory are written without it: the
    directory as a whole is renamed into place, its Parquet data is not synced either,
    and a batch re-checks a run's files before it counts the run as done
    (:func:`scorpio.pipeline.batch.engine.completed_row`); three syncs per run cost ~3 % of a
    short run's time on this machine's disk.

    A failed write (disk full, ...) leaves no temporary file and raises RunFailed.
    """
    try:
        write_json_atomic(path, obj, durable=durable)
    except OSError as exc:
        raise disk_error(path, exc) from None


@lru_cache(maxsize=1)
def package_versions() -> dict[str, str]:
    """Versions of the packages a run's result depends on."""
    out = {}
    for name in ("scorpio-anc", "fmpy", "numpy", "pandas", "pyarrow", "mcap", "python-can",
                 "cantools"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The source tree's git revision (with ``-dirty``), or None outside a checkout."""
    root = Path(__file__).resolve().parents[2]  # the checkout
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5, check=True).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def write_run(out: Path, result, logs: str = "all", can_format: str = "blf") -> Path:
    """Write a :class:`~scorpio.pipeline.sim.runner.RunResult` as the run directory ``out``.

    Parameters
    ----------
    out : Path
        Final directory; replaced if it exists.
    result : RunResult
    logs : {"all", "mcap", "none"}
        Logs besides ``timeseries.parquet``.
    can_format : str
        Suffix of the CAN log, a python-can format.
    """
    from scorpio.errors import ConfigError

    if logs not in ("all", "mcap", "none"):
        raise ConfigError(f"--logs: expected all, mcap or none, got {logs!r}")
    out = Path(out)
    try:
        with atomic_dir(out, command="simulate") as tmp:
            meta = dict(result.meta)
            meta["versions"] = package_versions()
            meta["git_revision"] = git_revision()
            meta["logs"] = {}
            ts = result.timeseries
            from scorpio.pipeline.logs.writers import DEFAULT_START_EPOCH
            from scorpio.pipeline.logs.writers.parquet_writer import write_parquet

            # the log's wall-clock start: fixed, so the same run gives the same log bytes
            meta.setdefault("start_epoch", DEFAULT_START_EPOCH)
            write_parquet(tmp / "timeseries.parquet", ts, {"status": meta["status"]})
            if logs in ("all", "mcap"):
                from scorpio.pipeline.logs.writers.mcap_writer import write_mcap

                meta["logs"]["log.mcap"] = write_mcap(tmp / "log.mcap", ts, result.events,
                                                      meta)
            if logs == "all":
                from scorpio.fmu.variables import default_parameters
                from scorpio.pipeline.logs.writers.can_writer import write_can

                name = f"can.{can_format}"
                plant = {**default_parameters(), **meta.get("scenario", {}).get("plant", {})}
                meta["logs"][name] = write_can(tmp / name, ts, can_format, params=plant,
                                               start_epoch=meta["start_epoch"],
                                               status=meta["status"])
            write_json(tmp / "metrics.json", result.metrics, durable=False)
            # every file's size, for `scorpio batch --resume`: a file cut short or
            # changed since is not counted complete (the structural checks see most cuts,
            # not one that ends at a record boundary)
            meta["file_sizes"] = {f.name: f.stat().st_size for f in sorted(tmp.iterdir())
                                  if f.is_file() and not f.name.startswith(".")}
            write_json(tmp / "run.json", meta, durable=False)
    except OSError as exc:
        # disk full, quota, read-only file system: the temporary directory is gone and
        # the previous run (if any) is left under the name
        raise disk_error(Path(exc.filename) if exc.filename else out, exc) from None
    return out


# --------------------------------------------------------------------------------------
# Reading a run directory back
# --------------------------------------------------------------------------------------

@dataclass
class RunData:
    """One run directory, read.

    Attributes
    ----------
    path : Path
        The run directory.
    label : str
        ``controller/scenario/seed`` (made unique among the compared runs).
    meta : dict
        ``run.json``.
    ts : pandas.DataFrame
        The timeseries.
    metrics : dict
        ``{name: value}`` (from ``metrics.json`` or recomputed).
    recomputed : bool
        The metrics were computed here, not read.
    """

    path: Path
    label: str
    meta: dict
    ts: pd.DataFrame
    metrics: dict[str, Any]
    recomputed: bool = False
    events: list[dict] = field(default_factory=list)

    @property
    def controller(self) -> str:
        """Controller name (``anc``, ``pid``, ``lqr``, …)."""
        ctl = self.meta.get("controller")
        name = ctl.get("name") if isinstance(ctl, dict) else ctl
        return str(name or "?")

    @property
    def fell(self) -> bool:
        """The robot fell in this run."""
        return bool(self.metrics.get("fell") or self.meta.get("fell"))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None


def default_label(meta: dict) -> str:
    """``controller/scenario/s<seed>`` from a ``run.json``."""
    ctl = meta.get("controller")
    ctl = ctl.get("name") if isinstance(ctl, dict) else ctl
    scen = meta.get("scenario_name")
    if not scen and isinstance(meta.get("scenario"), dict):
        scen = meta["scenario"].get("name")
    return f"{ctl or '?'}/{scen or '?'}/s{meta.get('seed', '?')}"


def read_run_dir(path: str | Path, recompute: bool = False) -> RunData:
    """Read one run directory.

    Parameters
    ----------
    path : str or Path
        A directory written by ``simulate(..., out=DIR)`` (or with the same files).
    recompute : bool
        Recompute the metrics even if ``metrics.json`` exists.

    Returns
    -------
    RunData

    Raises
    ------
    scorpio.errors.ConfigError
        If ``path`` is not a run directory (no ``run.json`` or ``timeseries.parquet``) or a
        file in it cannot be read; the message names it.
    """
    p = Path(path)
    if not p.is_dir():
        raise ConfigError(f"{p}: not a run directory (not a directory)")
    for name in ("run.json", "timeseries.parquet"):
        if not (p / name).is_file():
            raise ConfigError(f"{p}: not a run directory (no {name})")
    meta = _read_json(p / "run.json")
    if not isinstance(meta, dict):
        raise ConfigError(f"{p / 'run.json'}: expected a JSON object")
    try:
        ts = pd.read_parquet(p / "timeseries.parquet")
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types on damage
        raise ConfigError(f"{p / 'timeseries.parquet'}: cannot be read "
                          f"({type(exc).__name__}: {exc})") from None
    if "t" not in ts.columns:
        raise ConfigError(f"{p / 'timeseries.parquet'}: no 't' column")
    events = meta.get("events") or []
    if not isinstance(events, list):
        raise ConfigError(f"{p / 'run.json'}: 'events' must be a list")
    metrics: Any = None
    mpath = p / "metrics.json"
    if mpath.is_file() and not recompute:
        metrics = _read_json(mpath)
        if not isinstance(metrics, dict):
            raise ConfigError(f"{mpath}: expected a JSON object")
    # Missing, empty, or written by a version without some of today's metrics: the
    # timeseries is the source of truth, so recompute rather than show blanks.
    recomputed = not metrics or any(k not in metrics for k in M.METRICS)
    if recomputed:
        fell = meta.get("fell")
        plant = (meta.get("scenario") or {}).get("plant") or {}
        limit = plant.get("I_max") if isinstance(plant, dict) else None
        metrics = M.compute_metrics(ts, events, fell=bool(fell) if fell is not None else None,
                                    current_limit=limit if isinstance(limit, int | float)
                                    else None)
    return RunData(path=p, label=default_label(meta), meta=meta, ts=ts, metrics=metrics,
                   recomputed=recomputed, events=events)


def load_runs(paths: Sequence[str | Path], recompute: bool = False) -> list[RunData]:
    """Read several run directories, giving each a unique label.

    Parameters
    ----------
    paths : sequence of path
        Run directories.
    recompute : bool
        Recompute every run's metrics.

    Returns
    -------
    list of RunData
    """
    if not paths:
        raise ConfigError("compare: give at least one run directory")
    runs = [read_run_dir(p, recompute) for p in paths]
    counts: dict[str, int] = {}
    for r in runs:
        counts[r.label] = counts.get(r.label, 0) + 1
    for r in runs:
        if counts[r.label] > 1:
            r.label = f"{r.label} [{r.path.name}]"
    return runs
