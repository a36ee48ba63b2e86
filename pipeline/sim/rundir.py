"""Run directories: written complete under a temporary name, then renamed into place.

:class:`RunDir` is the one owner of a run directory: it writes one
(:meth:`RunDir.write`), reads it back (:meth:`RunDir.meta`, :meth:`RunDir.timeseries`,
:meth:`RunDir.read`), and says whether a batch may count it as done
(:meth:`RunDir.completed`). Every reader of ``run.json`` goes through it, so a directory
that is not a run's fails one way: a one-line :class:`~scorpio.errors.ConfigError`
``DIR: not a run directory (run.json missing|unreadable|...)``. The functions
:func:`write_run`, :func:`read_run_dir` and :func:`load_runs` are its earlier names.

A reader can trust a run directory whose ``run.json`` exists: it is the last file
written inside the temporary directory, and the directory only gets its final name once
everything is in it. A failed or interrupted run is written the same way, with its
``status`` saying so.
"""

from __future__ import annotations

import json
import os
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
    (:meth:`RunDir.completed`); three syncs per run cost ~3 % of a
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
    """Write a :class:`~scorpio.pipeline.sim.runner.RunResult` as the run directory ``out``
    and return its path (:meth:`RunDir.write`, the earlier name)."""
    return RunDir.write(out, result, logs=logs, can_format=can_format).path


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


def default_label(meta: dict) -> str:
    """``controller/scenario/s<seed>`` from a ``run.json``."""
    ctl = meta.get("controller")
    ctl = ctl.get("name") if isinstance(ctl, dict) else ctl
    scen = meta.get("scenario_name")
    if not scen and isinstance(meta.get("scenario"), dict):
        scen = meta["scenario"].get("name")
    return f"{ctl or '?'}/{scen or '?'}/s{meta.get('seed', '?')}"


def read_run_dir(path: str | Path, recompute: bool = False) -> RunData:
    """Read one run directory (:meth:`RunDir.read`, the earlier name).

    Raises
    ------
    scorpio.errors.ConfigError
        If ``path`` is not a run directory or a file in it cannot be read; the message
        names it.
    """
    return RunDir(path).read(recompute)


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


# --------------------------------------------------------------------------------------
# The one owner of a run directory
# --------------------------------------------------------------------------------------

_MCAP_MAGIC = b"\x89MCAP0\r\n"


class RunDir:
    """One run directory: written, read back and checked for a batch's ``--resume``.

    ``RunDir(path)`` opens nothing: each method reads what it needs, and a directory
    that is not a run's raises the one error of :meth:`meta`.

    Examples
    --------
    >>> rd = RunDir("runs/push")                 # doctest: +SKIP
    >>> rd.meta()["status"], rd.timeseries()["theta"].abs().max()  # doctest: +SKIP
    """

    #: The files every run directory holds (``run.json`` is written last).
    REQUIRED = ("run.json", "timeseries.parquet")

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __fspath__(self) -> str:
        return os.fspath(self.path)

    def _not_a_run(self, why: str) -> ConfigError:
        return ConfigError(f"{self.path}: not a run directory ({why})")

    # -- writing ----------------------------------------------------------------------

    @classmethod
    def write(cls, out: str | Path, result, logs: str = "all", can_format: str = "blf"
              ) -> RunDir:
        """Write a :class:`~scorpio.pipeline.sim.runner.RunResult` as the run directory
        ``out``: ``timeseries.parquet``, per ``logs`` ``log.mcap`` and
        ``can.<can_format>``, ``metrics.json``, then ``run.json`` (last), in a temporary
        directory renamed into place (:func:`scorpio.pipeline.output.atomic_dir`).

        Parameters
        ----------
        out : Path
            Final directory; replaced if it exists.
        result : RunResult
        logs : {"all", "mcap", "none"}
            Logs besides ``timeseries.parquet``.
        can_format : str
            Suffix of the CAN log, a python-can format.

        Raises
        ------
        scorpio.errors.ConfigError
            An unknown ``logs``.
        scorpio.errors.RunFailed
            The disk refused a file (full, read-only); the previous directory is left.
        """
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

                # the log's wall-clock start: fixed, so the same run gives the same bytes
                meta.setdefault("start_epoch", DEFAULT_START_EPOCH)
                write_parquet(tmp / "timeseries.parquet", ts, {"status": meta["status"]})
                if logs in ("all", "mcap"):
                    from scorpio.pipeline.logs.writers.mcap_writer import write_mcap

                    meta["logs"]["log.mcap"] = write_mcap(tmp / "log.mcap", ts,
                                                          result.events, meta)
                if logs == "all":
                    from scorpio.fmu.variables import default_parameters
                    from scorpio.pipeline.logs.writers.can_writer import write_can

                    name = f"can.{can_format}"
                    plant = {**default_parameters(),
                             **meta.get("scenario", {}).get("plant", {})}
                    meta["logs"][name] = write_can(tmp / name, ts, can_format, params=plant,
                                                   start_epoch=meta["start_epoch"],
                                                   status=meta["status"])
                write_json(tmp / "metrics.json", result.metrics, durable=False)
                # every file's size, for `scorpio batch --resume`: a file cut short or
                # changed since is not counted complete (the structural checks see most
                # cuts, not one that ends at a record boundary)
                meta["file_sizes"] = {f.name: f.stat().st_size
                                      for f in sorted(tmp.iterdir())
                                      if f.is_file() and not f.name.startswith(".")}
                write_json(tmp / "run.json", meta, durable=False)
        except OSError as exc:
            # disk full, quota, read-only file system: the temporary directory is gone
            # and the previous run (if any) is left under the name
            raise disk_error(Path(exc.filename) if exc.filename else out, exc) from None
        return cls(out)

    # -- reading ----------------------------------------------------------------------

    def meta(self) -> dict:
        """``run.json``, a dict.

        Raises
        ------
        scorpio.errors.ConfigError
            ``DIR: not a run directory (...)``: not a directory, ``run.json`` missing,
            unreadable, not JSON or not a JSON object.
        """
        p = self.path / "run.json"
        if not self.path.is_dir():
            raise self._not_a_run("not a directory")
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise self._not_a_run("run.json missing") from None
        except (OSError, UnicodeDecodeError) as exc:
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise self._not_a_run(f"run.json unreadable: {why}") from None
        try:
            meta = json.loads(text)
        except json.JSONDecodeError as exc:
            raise self._not_a_run(f"run.json: not valid JSON ({exc})") from None
        if not isinstance(meta, dict):
            raise self._not_a_run(f"run.json: expected a JSON object, got "
                                  f"{type(meta).__name__}")
        return meta

    def events(self) -> list[dict]:
        """The run's events (``run.json["events"]``), in time order."""
        events = self.meta().get("events") or []
        if not isinstance(events, list):
            raise ConfigError(f"{self.path / 'run.json'}: 'events' must be a list")
        return events

    def metrics(self) -> dict | None:
        """``metrics.json`` as written by the run, or None when there is none."""
        p = self.path / "metrics.json"
        if not p.is_file():
            return None
        try:
            metrics = json.loads(p.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{p}: not valid JSON ({exc})") from None
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None
        if not isinstance(metrics, dict):
            raise ConfigError(f"{p}: expected a JSON object")
        return metrics

    def timeseries(self) -> pd.DataFrame:
        """``timeseries.parquet``: one row per controller period (``docs/interfaces.md``).

        Raises
        ------
        scorpio.errors.ConfigError
            Missing, unreadable, or without its ``t`` column (s).
        """
        p = self.path / "timeseries.parquet"
        if not p.is_file():
            raise self._not_a_run("timeseries.parquet missing")
        try:
            ts = pd.read_parquet(p)
        except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a damaged file
            raise ConfigError(f"{p}: cannot be read ({type(exc).__name__}: {exc})") from None
        if "t" not in ts.columns:
            raise ConfigError(f"{p}: no 't' column")
        return ts

    def read(self, recompute: bool = False) -> RunData:
        """The whole run: ``run.json``, the time series, the events and the metrics
        (``metrics.json``, or recomputed from the time series when it is missing, holds
        fewer metrics than today's code computes, or ``recompute`` is set)."""
        meta = self.meta()
        if not (self.path / "timeseries.parquet").is_file():
            raise self._not_a_run("timeseries.parquet missing")
        ts = self.timeseries()
        events = self.events()
        metrics = None if recompute else self.metrics()
        # Missing, empty, or written by a version without some of today's metrics: the
        # timeseries is the source of truth, so recompute rather than show blanks.
        recomputed = not metrics or any(k not in metrics for k in M.METRICS)
        if recomputed:
            fell = meta.get("fell")
            plant = (meta.get("scenario") or {}).get("plant") or {}
            limit = plant.get("I_max") if isinstance(plant, dict) else None
            metrics = M.compute_metrics(ts, events,
                                        fell=bool(fell) if fell is not None else None,
                                        current_limit=limit if isinstance(limit, int | float)
                                        else None)
        return RunData(path=self.path, label=default_label(meta), meta=meta, ts=ts,
                       metrics=metrics, recomputed=recomputed, events=events)

    def result(self, recompute: bool = False):
        """The run as the :class:`~scorpio.pipeline.sim.runner.RunResult` that
        :func:`~scorpio.pipeline.sim.runner.simulate` returned when it wrote it."""
        from scorpio.pipeline.sim.runner import RunResult

        r = self.read(recompute)
        return RunResult(timeseries=r.ts, metrics=r.metrics, events=r.events,
                         status=str(r.meta.get("status", "complete")),
                         fell=bool(r.meta.get("fell")), t_fall=r.meta.get("t_fall"),
                         error=r.meta.get("error"), path=self.path, meta=r.meta)

    # -- the resume checks ------------------------------------------------------------

    def completed(self, rid: str) -> tuple[dict, dict] | None:
        """``(run.json, metrics.json)`` of a run complete with batch run id ``rid``,
        else None (the batch runs it again): not a run directory, another run id, not
        complete, or a file cut short or changed since it was written."""
        try:
            meta = self.meta()
        except ConfigError:
            return None
        try:
            metrics = json.loads((self.path / "metrics.json").read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(metrics, dict):
            return None
        b = meta.get("batch", {})
        if not isinstance(b, dict):
            return None
        if meta.get("status") != "complete" or b.get("run_id") != rid:
            return None
        if not self.parquet_complete(self.path / "timeseries.parquet"):
            return None  # e.g. cut short by a power loss before the data reached the disk
        logs = meta.get("logs", {})
        if not isinstance(logs, dict) or not all(self.log_complete(self.path / str(n))
                                                 for n in logs):
            return None  # a log cut short (a power loss, a copy that stopped) runs again
        sizes = meta.get("file_sizes")  # absent in run directories of earlier versions
        if sizes is not None and not (isinstance(sizes, dict)
                                      and all(self.size_is(self.path / str(n), s)
                                              for n, s in sizes.items())):
            return None  # a file cut or grown since the run wrote it
        return meta, metrics

    @staticmethod
    def size_is(path: Path, size: object) -> bool:
        """Whether ``path`` has ``size`` bytes, as ``run.json["file_sizes"]`` recorded."""
        try:
            return isinstance(size, int) and path.stat().st_size == size
        except OSError:
            return False

    @staticmethod
    def log_complete(path: Path) -> bool:
        """A cheap structural check of a run's log: whole, as its writer closed it.

        MCAP starts and ends with its magic (the footer follows the summary); BLF's
        header (``LOGG``) holds the file size the writer stamped at close; a text log
        ends with a newline (ASC with ``End TriggerBlock``). Anything else: not empty.
        """
        try:
            size = path.stat().st_size
            with open(path, "rb") as fh:
                head = fh.read(32)
                fh.seek(max(0, size - 32))
                tail = fh.read()
        except OSError:
            return False
        suffix = path.suffix.lower()
        if suffix == ".mcap":
            return size >= 16 and head.startswith(_MCAP_MAGIC) and tail.endswith(_MCAP_MAGIC)
        if suffix == ".blf":
            return (len(head) >= 24 and head[:4] == b"LOGG"
                    and int.from_bytes(head[16:24], "little") == size)
        if suffix == ".asc":
            return tail.rstrip().lower().endswith(b"end triggerblock")
        if suffix in (".log", ".csv", ".trc"):
            return tail.endswith(b"\n")
        return size > 0

    @staticmethod
    def parquet_complete(path: Path) -> bool:
        """Whether a Parquet file is whole: it starts and ends with the magic ``PAR1``."""
        try:
            with open(path, "rb") as fh:
                head = fh.read(4)
                fh.seek(-4, os.SEEK_END)
                return head == b"PAR1" and fh.read(4) == b"PAR1"
        except OSError:
            return False
