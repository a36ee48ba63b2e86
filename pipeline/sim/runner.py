"""The co-simulation runner: the plant FMU and a Python controller stepped together.

Every controller period ``dt`` (5 ms by default) the runner

1. applies the scenario's inputs for the step (push force, payload, support),
2. hands the controller the sensor outputs read at ``t_k`` as a
   :class:`~scorpio.controllers.base.Measurement` — delayed by ``delay_steps`` periods
   if the scenario says so, as the real CAN bus adds latency — with the remote command,
3. sets the returned current set-points and calls ``doStep`` over ``[t_k, t_k + dt)``.

Plant truth is recorded but never reaches the controller. A fall ends the run as an
outcome; an exception in the controller or an FMU error status ends it with the error
recorded; Ctrl-C ends it with the run flagged ``interrupted``. In every case what was
recorded is returned and, with ``out``, written as a valid, flagged run directory.
"""

from __future__ import annotations

import collections
import copy
import time
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scorpio.config import SetPrefix, check_choice, check_seed
from scorpio.controllers import make_controller
from scorpio.controllers.base import Command, Controller, Measurement
from scorpio.errors import ConfigError, FMUError, one_line
from scorpio.fmu.driver import INPUT_INDEX, REAL_OUTPUTS, Plant, open_plant
from scorpio.fmu.variables import default_parameters
from scorpio.pipeline.sim import scenario as scenario_mod


class _Timeseries:
    """:attr:`RunResult.timeseries`: a DataFrame, or a run's columns
    (:class:`_RunColumns`) made the DataFrame on first read. Building a run's DataFrame
    was about half of what finishing a lockstep run cost (~3 ms of a 10 s run); the
    metrics are computed on the columns, so a caller that keeps a run's metrics and
    not its time series (a batch's block, ``simulate_many(keep=False)``) never pays it,
    and one that reads it gets the same DataFrame as before."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.attr = f"_{name}"

    def __get__(self, obj: Any, objtype: type | None = None) -> pd.DataFrame:
        if obj is None:
            # no class-level value: the dataclass field stays required
            raise AttributeError("timeseries")
        value = obj.__dict__[self.attr]
        if isinstance(value, _RunColumns):
            value = obj.__dict__[self.attr] = value.frame()
        return value

    def __set__(self, obj: Any, value: pd.DataFrame | _RunColumns) -> None:
        obj.__dict__[self.attr] = value


@dataclass
class RunResult:
    """What a run produced.

    Attributes
    ----------
    timeseries : pandas.DataFrame
        One row per controller period; columns as in ``docs/interfaces.md``. A result of
        :func:`finish_run` builds it from the run's record when it is first read.
    metrics : dict
        Experiment metrics (:func:`scorpio.pipeline.metrics.compute_metrics`).
    events : list of dict
        The scenario's events (release, push, payload, remote), in time order.
    status : str
        ``"complete"``, ``"failed"`` or ``"interrupted"``.
    fell : bool
        The robot fell (an outcome, not a failure).
    t_fall : float or None
        Time of the fall, s.
    error : str or None
        The error that ended a failed run.
    path : Path or None
        The run directory, when written.
    meta : dict
        Everything ``run.json`` holds.
    """

    timeseries: pd.DataFrame = _Timeseries()
    metrics: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    status: str = "complete"
    fell: bool = False
    t_fall: float | None = None
    error: str | None = None
    path: Path | None = None
    meta: dict = field(default_factory=dict)

    def headline(self) -> dict:
        """The run's headline figures, as ``scorpio simulate --json`` prints them:
        ``status``, ``fell``, ``t_fall_s`` (s), ``error``, ``peak_pitch_error_rad`` (peak
        |pitch − balance|, rad), ``peak_current_A`` (A), ``final_x_m`` (m; these three
        None for a run without rows) and ``metrics`` (``metrics.json``);
        :meth:`headline_text` shows the same figures for a person."""
        ts = self.timeseries
        out: dict = {"status": self.status, "fell": bool(self.fell),
                     "t_fall_s": self.t_fall, "error": self.error,
                     "peak_pitch_error_rad": None, "peak_current_A": None, "final_x_m": None}
        if len(ts):
            out["peak_pitch_error_rad"] = float((ts["theta"] - ts["theta_eq"]).abs().max())
            out["peak_current_A"] = float(max(ts["i_left"].abs().max(),
                                              ts["i_right"].abs().max()))
            out["final_x_m"] = float(ts["x"].iloc[-1])
        out["metrics"] = self.metrics
        return out

    def headline_text(self) -> list[tuple[str, str]]:
        """status, fell?, peak |pitch − balance| (deg), peak current (A), final position
        (m): the figures of :meth:`headline` as a person reads them, (name, text) pairs."""
        import math

        h = self.headline()
        if h["peak_pitch_error_rad"] is None:
            return [("status", self.status), ("fell", "-"), ("peak pitch", "-"),
                    ("peak current", "-"), ("final x", "-")]
        fell = f"yes at {self.t_fall:.2f} s" if self.fell else "no"
        return [("status", self.status), ("fell", fell),
                ("peak pitch", f"{math.degrees(h['peak_pitch_error_rad']):.2f} deg"),
                ("peak current", f"{h['peak_current_A']:.1f} A"),
                ("final x", f"{h['final_x_m']:+.3f} m")]

    def write_csv(self, path: str | Path, variables: list[str] | tuple[str, ...] = (),
                  claim: dict | None = None) -> Path:
        """``time`` (s) and the chosen timeseries columns as CSV at ``path``
        (:func:`write_output_csv`); returns ``path``."""
        write_output_csv(self.timeseries, list(variables), Path(path), claim)
        return Path(path)


def write_output_csv(ts: pd.DataFrame, variables: list[str], path: Path,
                     claim: dict | None = None) -> None:
    """``time`` (s) and the chosen timeseries columns as CSV, like fmpy's ``--output-file``
    (every column when ``variables`` is empty; each entry may list several, comma-separated).

    With ``claim`` (the keyword arguments of :func:`scorpio.pipeline.output.output_file`
    but the path: a ``--output-file`` of the user's) the file is written under the
    output policy for one file; without, ``path`` is inside the run directory this
    command has just written (``RUN_DIR/outputs.csv``) and is written atomically.

    Raises
    ------
    scorpio.errors.ConfigError
        A variable that is not a timeseries column; a file that cannot be written.
    """
    names = [x.strip() for v in variables for x in v.split(",") if x.strip()]
    missing = [n for n in names if n not in ts.columns]
    if missing:
        raise ConfigError(f"--output-variables: {missing[0]!r} is not a timeseries column "
                          f"(expected some of {', '.join(c for c in ts.columns if c != 't')})")
    cols = names or [c for c in ts.columns if c != "t"]
    frame = ts[["t", *cols]].rename(columns={"t": "time"})
    from scorpio.pipeline.output import atomic_path, output_file

    if claim is not None:
        with output_file(path, "simulate", **claim) as tmp:
            frame.to_csv(tmp, index=False)
        return
    try:
        with atomic_path(path) as tmp:
            frame.to_csv(tmp, index=False)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write the output file ({exc.strerror})") from None


def split_overrides(overrides: Mapping[str, Any] | None) -> tuple[dict, dict]:
    """Split dotted overrides into (scenario, controller) overrides.

    ``plant.NAME`` sets an FMU parameter (the scenario's ``[plant]`` table), ``ctl.KEY``
    a controller parameter, anything else a scenario key (``push.0.peak``).
    """
    sc, ctl = {}, {}
    for key, value in (overrides or {}).items():
        if key.startswith("ctl."):
            ctl[key[4:]] = value
        else:
            sc[key] = value
    return sc, ctl


def set_prefixes(controller: str) -> list[SetPrefix]:
    """The ``--set`` key families of a run of ``controller``, as
    :func:`split_overrides` reads them: ``ctl.`` (the controller's parameters, its
    schema), ``plant.`` (the FMU's parameters a scenario may set) and the scenario's own
    keys. For :func:`scorpio.config.check_set_keys`."""
    from scorpio.controllers.params import SCHEMAS, documented_keys
    from scorpio.fmu.variables import variables_by_name

    check_choice(controller, tuple(SCHEMAS), "controller", "--controller")
    # seed, noise and theta0 stay listed: the scenario's loader says what sets them
    plant = tuple(v.name for v in variables_by_name().values() if v.causality == "parameter")
    ctl = tuple(documented_keys(SCHEMAS[controller]))
    # the example: the controller's first own gain (not a section all controllers share)
    own = next((k for k in ctl if k.split(".")[0] not in ("robot", "kalman", "velocity", "yaw")),
               ctl[0])
    return [SetPrefix("ctl.", f"parameter of controller {controller}",
                      "ctl.attitude.k1=40" if controller == "anc" else f"ctl.{own}=VALUE",
                      ctl),
            SetPrefix("plant.", "plant parameter", "plant.M=180", plant),
            SetPrefix("", "a scenario key", "duration=5",
                      scenario_mod.TOP_KEYS)]


def plant_parameters(sc: scenario_mod.Scenario, seed: int) -> dict:
    """The FMU parameter values a run sets: scenario overrides, pose, noise and seed."""
    d = sc.data
    params = dict(d["plant"])
    params["theta0"] = d["initial"]["theta"]
    params["noise"] = d["noise"]
    params["seed"] = int(seed) % (2**31)
    heights = [p["height"] for p in d["push"] if p["height"] >= 0]
    if heights:
        params["h_F"] = heights[0]
    return params


class Recorder:
    """What the loop records: preallocated arrays filled row by row from the plant's
    ctypes buffers, and lists of tuples for the controller's outputs (an append is the
    cheapest record of a tuple). A lockstep block hands each of its runs a recorder of
    views into the block's arrays (``out``, ``enc``, ``fallen``, ``act_rows``,
    ``tel_rows``).
    """

    def __init__(self, n: int, n_tel: int, *, allocate: bool = True) -> None:
        if allocate:
            self.out = np.zeros((n, len(REAL_OUTPUTS)))
            self.enc = np.zeros((n, 2), dtype=np.int32)
            self.fallen = np.zeros(n, dtype=bool)
        self.act: list[tuple[float, float]] = []
        self.tel: list[tuple] = []
        self.n_tel = n_tel
        self.rows = 0
        # set by a lockstep block instead of the lists: (rows, 2) and (rows, n_tel)
        self.act_rows: np.ndarray | None = None
        self.tel_rows: np.ndarray | None = None

    def act_array(self) -> np.ndarray:
        if self.act_rows is not None:
            return self.act_rows
        a = np.zeros((self.rows, 2))
        if self.act:
            a[: len(self.act)] = np.asarray(self.act[: self.rows], dtype=float)
        return a

    def tel_array(self) -> np.ndarray:
        if self.tel_rows is not None:
            return self.tel_rows
        a = np.full((self.rows, self.n_tel), np.nan)
        if self.tel and self.n_tel:
            a[: len(self.tel)] = np.asarray(self.tel[: self.rows], dtype=float)
        return a


#: The input profiles' columns of a run's time series, in their order.
PROFILE_COLUMNS = ("F_push", "payload_mass", "payload_x", "payload_z", "support",
                   "v_target", "yaw_rate_target")
_OUTPUT_INDEX = {name: j for j, name in enumerate(REAL_OUTPUTS)}


class _RunColumns(Mapping[str, np.ndarray]):
    """A run's time series as ``{column: 1-D array}``, each column made from the run's
    record when it is first read: the run's own copy, contiguous and read-only (the
    metrics read it as it is). :meth:`frame` makes them the run's DataFrame, the
    columns in the order of ``docs/interfaces.md``.

    The metrics read 13 of a run's ~40 columns: the others are not copied out of the
    record unless the DataFrame is built (a lockstep run's record is a strided view
    into its block's arrays, and every column copied out of it was a cache miss per
    sample). Until then it holds the record (and so its block's arrays)."""

    def __init__(self, rec: Recorder, prof: scenario_mod.InputProfiles, dt: float,
                 tel_names: tuple[str, ...]) -> None:
        self._rec, self._prof, self._dt = rec, prof, dt
        # a name given twice is the last one's column, in the first one's place, as a
        # dict of the columns would have it
        self._tel = {f"ctl_{name}": j for j, name in enumerate(tel_names)}
        self._names = ("t", *REAL_OUTPUTS, "enc_left", "enc_right", "fallen",
                       "i_ref_left", "i_ref_right", *PROFILE_COLUMNS, *self._tel)
        self._cache: dict[str, np.ndarray] = {}
        self._arrays: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        a = self._cache.get(name)
        if a is None:
            a = self._column(name)
            a.flags.writeable = False
            self._cache[name] = a
        return a

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def _array(self, what: str) -> np.ndarray:
        """The record's outputs ``(n_outputs, n)`` (one copy, each output a contiguous
        row), controller outputs ``(n, 2)`` or telemetry ``(n, n_tel)``, once."""
        a = self._arrays.get(what)
        if a is None:
            rec = self._rec
            if what == "out":
                # rows first, then the transpose: the cheaper copy of a strided view
                a = np.ascontiguousarray(np.ascontiguousarray(rec.out[:rec.rows]).T)
            else:
                a = rec.act_array() if what == "act" else rec.tel_array()
            self._arrays[what] = a
        return a

    def _column(self, name: str) -> np.ndarray:
        rec, n = self._rec, self._rec.rows
        if name == "t":
            return np.arange(n) * self._dt
        if name in _OUTPUT_INDEX:
            return self._array("out")[_OUTPUT_INDEX[name]]
        if name in ("enc_left", "enc_right"):
            return rec.enc[:n, 0 if name == "enc_left" else 1].astype(np.int64)
        if name == "fallen":
            return rec.fallen[:n].copy()
        if name in ("i_ref_left", "i_ref_right"):
            return self._array("act")[:, 0 if name == "i_ref_left" else 1].copy()
        if name in PROFILE_COLUMNS:
            return getattr(self._prof, name)[:n].copy()
        if name in self._tel:
            return self._array("tel")[:, self._tel[name]].copy()
        raise KeyError(name)

    def frame(self) -> pd.DataFrame:
        """The run's DataFrame (pandas copies the columns)."""
        return pd.DataFrame({name: self[name] for name in self._names})


def _resolve_inputs(scenario, controller, seed, overrides):
    sc_over, ctl_over = split_overrides(overrides)
    sc = _resolve_scenario(scenario, seed, sc_over)
    if isinstance(controller, Controller):
        if ctl_over:
            raise ConfigError("ctl.* overrides need a controller name, not an instance")
        ctl = controller
    else:
        ctl = make_controller(str(controller), overrides=ctl_over or None)
    check_period(sc, ctl.dt)
    return sc, ctl


def check_period(sc: scenario_mod.Scenario, dt: float) -> None:
    """The scenario's period must be the controller's (ConfigError naming the file)."""
    if abs(dt - sc.dt) > 1e-12:
        raise ConfigError(f"{sc.source}: key 'dt': {sc.dt} s differs from the controller's "
                          f"period {dt} s")


def _resolve_scenario(scenario, seed, sc_over):
    """The run's scenario, resolved with its seed and scenario overrides."""
    if isinstance(scenario, scenario_mod.Scenario):
        if sc_over:
            raise ConfigError("overrides of scenario keys need a scenario name or file")
        sc = scenario
    elif isinstance(scenario, Mapping):
        # a dict's scenario overrides apply as a file's do (they were dropped before:
        # a notebook's {"duration": 1.0} on a loaded scenario ran the full duration)
        raw = copy.deepcopy(dict(scenario))
        for key, value in sc_over.items():
            scenario_mod.set_dotted(raw, key, value, "<scenario dict> (override)")
        data = scenario_mod.validate_dict(raw, "<scenario dict>")
        sc = scenario_mod.resolve(data, seed, name="custom", source="<scenario dict>")
    else:
        sc = scenario_mod.load_resolved(scenario, seed, sc_over)
    return sc


def simulate(
    scenario: str | Path | Mapping | scenario_mod.Scenario,
    controller: str | Controller = "anc",
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    *,
    fmi_version: int | None = None,
    fmu: str | Path | None = None,
    logs: str = "all",
    can_format: str = "blf",
    progress: Any = None,
    compute: bool = True,
    extra_meta: Mapping[str, Any] | None = None,
) -> RunResult:
    """Run one closed-loop co-simulation.

    Parameters
    ----------
    scenario : str, path, dict or Scenario
        A shipped scenario's name (``"push_150N"``), a ``.toml`` file, a dict in the
        scenario format, or an already resolved :class:`~scorpio.pipeline.sim.scenario.Scenario`.
    controller : str or Controller
        ``"anc"``, ``"pid"``, ``"lqr"`` or a controller instance.
    seed : int
        The run's seed: sensor noise in the FMU and the scenario's random draws.
    overrides : dict, optional
        Dotted keys: ``plant.M`` (FMU parameter), ``ctl.attitude.k1`` (controller
        parameter), ``duration``, ``push.0.peak`` (scenario keys).
    out : path, optional
        Run directory to write (``run.json``, ``timeseries.parquet``, ``metrics.json``
        and, per ``logs``, ``log.mcap`` and ``can.<format>``).
    fmi_version : {2, 3}, optional
        Overrides the scenario's ``fmi_version``.
    fmu : path, optional
        Use this FMU instead of the project's built one.
    logs : {"all", "mcap", "none"}
        Which logs to write besides ``timeseries.parquet``.
    can_format : str
        python-can format of the CAN log (``blf``, ``asc``, ``log``, ``csv``, ...).
    progress : callable, optional
        Called as ``progress(k, n)`` every 200 steps.
    compute : bool
        Compute metrics (on by default).
    extra_meta : dict, optional
        More entries for the run's ``run.json`` (a batch adds its label and run id).

    Returns
    -------
    RunResult
    """
    t_wall = time.perf_counter()
    seed = check_seed(seed, "seed")
    sc, ctl = _resolve_inputs(scenario, controller, seed, overrides)
    version, fmu = _fmu_for(sc, fmi_version, fmu)
    prof = scenario_mod.profiles(sc)
    rec = Recorder(sc.n_steps, len(ctl.telemetry_names))
    plant = open_plant(fmu, plant_parameters(sc, seed), sc.dt)
    try:
        status, error = _loop(plant, ctl, sc, prof, rec, progress)
    finally:
        plant.close()
    return finish_run(sc, ctl.name, tuple(ctl.telemetry_names), getattr(ctl, "params", {}),
                      seed, version, plant.sha256, prof, rec, status, error,
                      time.perf_counter() - t_wall, out=out, logs=logs,
                      can_format=can_format, compute=compute, extra_meta=extra_meta)


def _fmu_for(sc: scenario_mod.Scenario, fmi_version: int | None,
             fmu: str | Path | None) -> tuple[int, str | Path]:
    """The FMI version a run uses (``fmi_version`` or the scenario's) and its FMU file."""
    version = int(fmi_version or sc.data["fmi_version"])
    if fmu is None:
        from scorpio.fmu.build import fmu_path

        fmu = fmu_path(version)
    return version, fmu


def finish_run(sc: scenario_mod.Scenario, ctl_name: str, tel_names: tuple[str, ...],
               params: Mapping[str, Any], seed: int, version: int, fmu_sha256: str,
               prof: scenario_mod.InputProfiles, rec: Recorder, status: str,
               error: str | None, wall_s: float, *, out: str | Path | None = None,
               logs: str = "all", can_format: str = "blf", compute: bool = True,
               extra_meta: Mapping[str, Any] | None = None) -> RunResult:
    """A run's :class:`RunResult` from what its loop recorded: the time series, the
    metrics, ``run.json``'s content and, with ``out``, its run directory. The one place
    that turns a record into a result, for a run alone (:func:`simulate`) and a run of a
    lockstep block (:mod:`scorpio.pipeline.sim.lockstep`) alike, so that both give the
    same files."""
    t_wall = time.perf_counter()
    dt, n = sc.dt, sc.n_steps
    fell, t_fall = False, None
    if rec.rows and rec.fallen[rec.rows - 1]:
        fell = True
        t_fall = float(np.argmax(rec.fallen[: rec.rows]) * dt)
    cols = _RunColumns(rec, prof, dt, tel_names)
    meta = {
        "status": status,
        "scenario_name": sc.name,
        "scenario": sc.data,
        "scenario_source": sc.source,
        "controller": {"name": ctl_name, "params": params},
        "seed": int(seed),
        "fmi_version": version,
        "fmu_sha256": fmu_sha256,
        "events": prof.events,
        "fell": fell,
        "t_fall": t_fall,
        "error": error,
        "steps": rec.rows,
        "steps_planned": n,
        **(extra_meta or {}),
    }
    # the DataFrame only when the time series is read (RunDir.write, the caller)
    result = RunResult(timeseries=cols, events=prof.events, status=status,
                       fell=fell, t_fall=t_fall, error=error, meta=meta)
    if compute:
        result.metrics = _metrics(cols, prof.events, fell, sc.data["plant"].get("I_max"))
    meta["sim_wall_time_s"] = wall_s + (time.perf_counter() - t_wall)
    if out is not None:
        from scorpio.pipeline.sim.rundir import RunDir

        result.path = RunDir.write(Path(out), result, logs=logs, can_format=can_format).path
    return result


def _metrics(ts: pd.DataFrame | Mapping[str, np.ndarray], events: list, fell: bool,
             current_limit: float | None = None) -> dict:
    """A run's metrics from its time series, a DataFrame or its columns (the same)."""
    from scorpio.pipeline.metrics import compute_metrics

    # the plant's I_max as the scenario (or a batch override) sets it: time_at_limit
    return compute_metrics(ts, events, fell=fell, current_limit=current_limit)


def fall_threshold(sc: scenario_mod.Scenario) -> float:
    """The truth pitch (rad, absolute) from which a run's loop checks the FMU's
    ``fallen`` output: the scenario's ``theta_fall`` (or the FMU's default), less a
    margin that covers the FMU's clamp at ``theta_fall`` rounding."""
    theta_fall = plant_parameters(sc, 0).get("theta_fall", default_parameters()["theta_fall"])
    return theta_fall * (1.0 - 1e-9)


def _loop(plant: Plant, ctl: Controller, sc: scenario_mod.Scenario,
          prof: scenario_mod.InputProfiles, rec: Recorder, progress) -> tuple[str, str | None]:
    """The step loop; returns (status, error). Kept flat: it is the hot path."""
    n, dt = sc.n_steps, sc.dt
    delay = sc.data["delay_steps"]
    ctl.reset()
    out_idx = {name: j for j, name in enumerate(REAL_OUTPUTS)}
    ia, iz = out_idx["acc_x"], out_idx["acc_z"]
    igy, igz, ih = out_idx["gyro_y"], out_idx["gyro_z"], out_idx["heading"]
    ith = out_idx["theta"]
    # the inputs' places in the plant's input array, by name (not by their order there)
    i_il, i_ir = INPUT_INDEX["i_ref_left"], INPUT_INDEX["i_ref_right"]
    i_f, i_pm = INPUT_INDEX["F_push"], INPUT_INDEX["payload_mass"]
    i_px, i_pz = INPUT_INDEX["payload_x"], INPUT_INDEX["payload_z"]
    # The FMU sets `fallen` exactly when |theta| reaches theta_fall (and then clamps theta
    # there), so its Boolean output is only read once the truth pitch is that close:
    # one FMI call fewer per step.
    fall_check = fall_threshold(sc)
    # Values are read from and written to the plant's ctypes arrays: indexing them gives
    # Python floats, whose arithmetic in the controller is several times faster than
    # that of numpy scalars; the numpy view is only used to record the row.
    out_c, in_c, enc_c = plant.out_c, plant.in_c, plant.enc_c
    force, pm = prof.F_push.tolist(), prof.payload_mass.tolist()
    px, pz = prof.payload_x.tolist(), prof.payload_z.tolist()
    support = prof.support.tolist()
    v_t, w_t = prof.v_target.tolist(), prof.yaw_rate_target.tolist()
    queue: collections.deque = collections.deque(maxlen=delay + 1)
    # byte views: a memoryview slice assignment is the cheapest copy of one row from the
    # plant's ctypes buffers into the record (cheaper than ctypes.memmove or numpy)
    # (ndarray.data: the array's memoryview, what memoryview(array) gives)
    out_rec, out_src, out_row = rec.out.data.cast("B"), memoryview(out_c).cast("B"), \
        rec.out.strides[0]
    enc_rec, enc_src, enc_row = rec.enc.data.cast("B"), memoryview(enc_c).cast("B"), \
        rec.enc.strides[0]
    act_append, tel_append = rec.act.append, rec.tel.append
    has_tel = rec.n_tel > 0
    last_support = None
    step = ctl.step
    telemetry = ctl.telemetry
    plant_step = plant.step
    k = 0
    try:
        for k in range(n):
            sup = support[k]
            if sup != last_support:
                plant.set_support(sup)
                last_support = sup
            j = k * out_row
            out_rec[j:j + out_row] = out_src
            j = k * enc_row
            enc_rec[j:j + enc_row] = enc_src
            # Values are read from and written to the plant's ctypes arrays: indexing
            # them gives Python floats, whose arithmetic in the controller is several
            # times faster than that of numpy scalars.
            queue.append(Measurement(k * dt, out_c[ia], out_c[iz], out_c[igy], out_c[igz],
                                     enc_c[0], enc_c[1], out_c[ih]))
            if abs(out_c[ith]) >= fall_check and plant.fallen:
                rec.fallen[k] = True
                rec.rows = k + 1
                return "complete", None
            act = step(queue[0], Command(v_t[k], w_t[k], not sup))
            i_l = act.i_left
            i_r = act.i_right
            act_append((i_l, i_r))
            if has_tel:
                tel_append(telemetry())
            in_c[i_il] = i_l
            in_c[i_ir] = i_r
            in_c[i_f] = force[k]
            in_c[i_pm] = pm[k]
            in_c[i_px] = px[k]
            in_c[i_pz] = pz[k]
            plant_step()
            rec.rows = k + 1
            if progress is not None and k % 200 == 0:
                progress(k, n)
    except KeyboardInterrupt:
        rec.rows = k
        return "interrupted", "interrupted by the user (SIGINT)"
    except FMUError as exc:
        rec.rows = k + 1
        return "failed", str(exc)
    except Exception as exc:  # noqa: BLE001 - a controller bug ends the run, recorded
        rec.rows = k
        tb = one_line(traceback.format_exception_only(type(exc), exc)[-1].strip())
        return "failed", f"controller {ctl.name!r} raised at t = {k * dt:.3f} s: {tb}"
    if progress is not None:
        progress(n, n)
    return "complete", None

