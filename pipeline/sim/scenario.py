"""Scenario files (``data/scenarios/*.toml``): loading, validation and resolution.

A scenario states what happens to the robot during a run: its duration, the initial pose
and when ``support`` is released (the paper's mode switch), pushes, payload placements,
remote-control profiles, the sensor-noise switch and plant-parameter overrides. Values of
a push or payload may be drawn at random from stated ranges; :func:`resolve` draws them
with the run's seed, so a resolved scenario is fully deterministic.

A random value is written as a table ``{uniform = [lo, hi]}`` or
``{normal = [mean, std]}`` in place of a number.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.config import (
    Field,
    check_random,
    check_value,
    copy_tree,
    draw_random,
    toml_tree,
    validate,
)
from scorpio.data import data_path
from scorpio.errors import ConfigError
from scorpio.fmu.variables import variables_by_name

SCENARIO_DIR = data_path("scenarios")

_TOP = {
    "description": Field(str, doc="one line shown by `scorpio scenarios`"),
    "duration": Field(float, min=0.005, max=86400.0, doc="simulated time, s"),
    "dt": Field(float, default=0.005, min=1e-4, max=0.1, doc="controller period, s"),
    "noise": Field(bool, default=True, doc="sensor noise, bias and quantization on"),
    "delay_steps": Field(int, default=0, min=0, max=100,
                         doc="measurement delay in whole controller periods (CAN latency)"),
    "fmi_version": Field(int, default=2, choices=(2, 3), doc="FMI version of the plant FMU"),
    "initial": {
        "theta": Field(float, default=0.0, min=-0.6, max=0.6,
                       doc="initial (resting) pitch, rad"),
        "release_time": Field(float, default=-1.0, min=-1.0, max=86400.0,
                              doc="time the support drops, s; negative: no support"),
    },
}

_PUSH = {
    "t": Field((float, dict), doc="onset, s"),
    "peak": Field((float, dict), doc="peak force, N (positive forward)"),
    "duration": Field((float, dict), default=0.3, doc="duration, s"),
    "height": Field(float, default=-1.0,
                    doc="height along the body axis, m; negative: the plant's h_F"),
    "shape": Field(str, default="half_sine", choices=("half_sine", "rect"),
                   doc="force profile"),
}
_PAYLOAD = {
    "t": Field((float, dict), doc="placement time, s"),
    "mass": Field((float, dict), doc="mass, kg"),
    "x": Field((float, dict), default=0.0, doc="forward offset from the axle, m"),
    "z": Field((float, dict), default=0.4, doc="upward offset from the axle, m"),
}
_REMOTE = {
    "t": Field(float, min=0.0, max=86400.0, doc="time the command starts, s"),
    "v_target": Field(float, default=0.0, min=-3.0, max=3.0, doc="target speed, m/s"),
    "yaw_rate_target": Field(float, default=0.0, min=-3.0, max=3.0,
                             doc="target yaw rate, rad/s"),
    "ramp": Field(float, default=0.5, min=0.0, max=86400.0,
                  doc="time to ramp to the new target, s"),
}
#: latest time of an event, s: the longest run (``duration``'s bound); a time beyond it
#: never acts, and 1e300 s overflowed the int64 ns of the logs after the whole run
MAX_EVENT_TIME_S = 86400.0
_RANGES = {  # bounds on resolved event values
    "push": {"t": (0.0, MAX_EVENT_TIME_S), "peak": (-1000.0, 1000.0),
             "duration": (0.005, 10.0)},
    "payload": {"t": (0.0, MAX_EVENT_TIME_S), "mass": (0.0, 100.0), "x": (-1.0, 1.0),
                "z": (-0.5, 2.0)},
}
EVENT_SCHEMAS = {"push": _PUSH, "payload": _PAYLOAD, "remote": _REMOTE}
#: the top-level keys of a scenario file (and of an unprefixed ``--set``)
TOP_KEYS: tuple[str, ...] = (*_TOP, *EVENT_SCHEMAS)


@dataclass(frozen=True)
class Scenario:
    """A validated, resolved scenario (every random value drawn)."""

    name: str
    source: str
    data: dict

    @property
    def duration(self) -> float:
        return self.data["duration"]

    @property
    def dt(self) -> float:
        return self.data["dt"]

    @property
    def n_steps(self) -> int:
        """Number of controller periods in the run."""
        return int(round(self.duration / self.dt))


def _shipped() -> list[str]:
    """The shipped scenarios' names, in the order of their files' names."""
    # os.listdir, not Path.glob: a batch looks its scenario up for every run, and the
    # glob (its pattern machinery, a Path per entry) was ~0.2 ms of it
    try:
        files = sorted(n for n in os.listdir(SCENARIO_DIR) if n.endswith(".toml"))
    except OSError:
        return []
    return [n[:-5] for n in files]


def available() -> dict[str, Path]:
    """The shipped scenarios, ``{name: path}``."""
    return {n: SCENARIO_DIR / f"{n}.toml" for n in _shipped()}


def find(name_or_path: str | Path) -> Path:
    """Path of a shipped scenario by name, or the given file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ConfigError(f"{p}: scenario file not found")
        return p
    shipped = _shipped()
    if str(name_or_path) not in shipped:
        raise ConfigError(f"unknown scenario {str(name_or_path)!r} "
                          f"(shipped: {', '.join(shipped)}; or give a .toml path)")
    return SCENARIO_DIR / f"{name_or_path}.toml"


def set_dotted(data: dict, key: str, value: Any, source: str) -> None:
    """Set ``a.b.0.c`` in nested dicts/lists (list items by index)."""
    parts = key.split(".")
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(f"{source}: key {key!r}: no item {part!r} "
                                  f"(the list has {len(node)})")
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                node = node.setdefault(part, {})
        else:
            raise ConfigError(f"{source}: key {key!r}: {'.'.join(parts[:i])!r} is a value")


def load(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> dict:
    """Read and validate a scenario file; ``overrides`` are dotted keys applied first.

    Returns the validated (unresolved) dict: random values are still range tables.
    """
    return _load(find(name_or_path), overrides)


#: Scenarios validated without their ``plant`` table, by file content (its parsed
#: tree, held) and the overrides of other keys: a batch's runs differ mostly by their
#: seed and plant parameters, and validating the rest again was ~0.3 ms a run.
_VALIDATED: OrderedDict[tuple[str, str], tuple[dict, dict]] = OrderedDict()
_VALIDATED_SIZE = 64


def _load(path: Path, overrides: Mapping[str, Any] | None, private: bool = True) -> dict:
    """:func:`load` of a file found: the file's keys but ``plant`` validated once per
    content and other overrides (:data:`_VALIDATED`), the ``plant`` table per call.
    ``private=False``: the tables but the top one and ``plant`` are shared with the
    cache, for a caller that copies them (:func:`resolve`)."""
    tree = toml_tree(path)
    raw = copy_tree(tree)
    for key, value in (overrides or {}).items():
        set_dotted(raw, key, value, f"{path} (override)")
    others = [(k, v) for k, v in (overrides or {}).items()
              if k != "plant" and not k.startswith("plant.")]
    key = (str(path), repr(others))
    hit = _VALIDATED.get(key)
    if hit is None or hit[0] is not tree:
        try:
            base = validate_dict({k: v for k, v in raw.items() if k != "plant"}, str(path))
        except ConfigError:
            # the error validate_dict gives for the whole (a plant error comes first)
            return validate_dict(raw, str(path))
        hit = _VALIDATED[key] = (tree, base)
        while len(_VALIDATED) > _VALIDATED_SIZE:
            _VALIDATED.popitem(last=False)
    else:
        _VALIDATED.move_to_end(key)
    # validate_dict's result: the plant table is checked on its own, in its place (last)
    data = copy_tree(hit[1]) if private else dict(hit[1])
    data["plant"] = _validate_plant(raw.get("plant", {}), str(path))
    return data


def validate_dict(raw: Mapping, source: str) -> dict:
    """Validate a scenario given as a dict (what :func:`load` does after reading)."""
    raw = dict(raw)
    events = {k: raw.pop(k, []) for k in EVENT_SCHEMAS}
    plant = raw.pop("plant", {})
    data = validate(raw, _TOP, source)
    for kind, schema in EVENT_SCHEMAS.items():
        items = events[kind]
        if isinstance(items, Mapping):
            items = [items]
        if not isinstance(items, list):
            raise ConfigError(f"{source}: key '{kind}': expected a list of tables "
                              f"([[{kind}]]), got {items!r}")
        out = []
        for i, item in enumerate(items):
            ev = validate(item, schema, source, prefix=f"{kind}[{i}].")
            for k, v in ev.items():
                if isinstance(v, dict):
                    check_random(v, f"{source}: key '{kind}[{i}].{k}'", number_allowed=True)
            out.append(ev)
        data[kind] = out
    data["plant"] = _validate_plant(plant, source)
    heights = {p["height"] for p in data["push"] if p["height"] >= 0}
    if len(heights) > 1:
        raise ConfigError(f"{source}: key 'push.height': all pushes of a run act at one "
                          f"height (the plant's h_F), got {sorted(heights)}")
    return data


def _validate_plant(plant: Any, source: str) -> dict:
    """FMU parameter overrides: names and types from the FMU's variable table."""
    if not isinstance(plant, Mapping):
        raise ConfigError(f"{source}: key 'plant': expected a table, got {plant!r}")
    table = variables_by_name()
    kinds = {"Real": float, "Integer": int, "Boolean": bool}
    out = {}
    for key, value in plant.items():
        var = table.get(key)
        if var is None or var.causality != "parameter":
            params = ", ".join(v.name for v in table.values() if v.causality == "parameter")
            raise ConfigError(f"{source}: unknown key 'plant.{key}' (plant parameters: {params})")
        if key in ("seed", "noise", "theta0"):
            raise ConfigError(f"{source}: key 'plant.{key}': set by the run "
                              f"(use the seed, 'noise' or 'initial.theta')")
        out[key] = check_value(value, Field(kinds[var.type]), f"{source}: key 'plant.{key}'")
        # the FMU refuses an unphysical value only once instantiated (exit 4, "run
        # failed"); it is a configuration error, said here naming the key (exit 2)
        why = var.range_error(out[key]) if var.type != "Boolean" else None
        if why is not None:
            raise ConfigError(f"{source}: key 'plant.{key}': {out[key]!r} is not physical: "
                              f"{why} ({var.unit or 'no unit'})")
    return out


def _draw(value: Any, rng: np.random.Generator | None) -> float:
    if not isinstance(value, dict):
        return float(value)
    kind, (a, b) = next(iter(value.items()))
    return draw_random(kind, a, b, rng)


def resolve(data: Mapping, seed: int, name: str = "", source: str = "") -> Scenario:
    """Draw every random value with ``seed`` and check the drawn values' ranges.

    The draws use their own stream (``numpy.random.PCG64`` seeded with ``[seed, 1]``),
    so they do not depend on anything else the run does with its seed.
    """
    rng: np.random.Generator | None = None
    data = copy_tree(dict(data))
    for kind in ("push", "payload"):
        for i, ev in enumerate(data[kind]):
            for key in list(ev):
                if key in _RANGES[kind] or isinstance(ev[key], dict):
                    if rng is None and isinstance(ev[key], dict):
                        # made at the first draw (the same stream; a scenario without
                        # random values needs none)
                        rng = np.random.Generator(np.random.PCG64([int(seed), 1]))
                    ev[key] = _draw(ev[key], rng)
                    lo, hi = _RANGES[kind].get(key, (None, None))
                    if (lo is not None and ev[key] < lo) or (hi is not None and ev[key] > hi):
                        raise ConfigError(f"{source}: key '{kind}[{i}].{key}': value {ev[key]:g} "
                                          f"outside [{lo}, {hi if hi is not None else 'inf'}]")
    for kind in ("push", "payload", "remote"):
        data[kind].sort(key=lambda e: e["t"])
    return Scenario(name=name, source=source, data=data)


def load_resolved(name_or_path: str | Path, seed: int,
                  overrides: Mapping[str, Any] | None = None) -> Scenario:
    """:func:`load` then :func:`resolve`."""
    path = find(name_or_path)
    return resolve(_load(path, overrides, private=False), seed, name=path.stem,
                   source=str(path))


@dataclass
class InputProfiles:
    """Per-step plant inputs and remote commands of a resolved scenario (length n)."""

    F_push: np.ndarray
    payload_mass: np.ndarray
    payload_x: np.ndarray
    payload_z: np.ndarray
    support: np.ndarray
    v_target: np.ndarray
    yaw_rate_target: np.ndarray
    events: list[dict]


#: Profiles of the last scenarios sampled, by what they are sampled from
#: (:func:`profiles`); at most this many, of at most _PROFILE_CACHE_STEPS steps each.
_PROFILE_CACHE: OrderedDict[str, InputProfiles] = OrderedDict()
_PROFILE_CACHE_SIZE = 16
_PROFILE_CACHE_STEPS = 200_000


def profiles(sc: Scenario) -> InputProfiles:
    """Sample the scenario's events onto the controller grid ``t_k = k dt`` (the run's
    own copy: the runs of a batch that share a timeline and events, whatever their
    seeds and plant parameters, share the sampling, ~0.25 ms a run).

    The value of step *k* is applied during ``[t_k, t_k + dt)``; pushes are sampled at
    the middle of the step so a short push keeps its impulse. Several payloads combine
    into one point mass at their mass-weighted centroid (the FMU carries one payload; the
    inertia of the weights about their own centroid, < 0.1 kg·m² for two 5 kg weights
    0.2 m apart, is neglected).
    """
    d = sc.data
    n = sc.n_steps
    # everything the sampling reads (repr: floats to the bit)
    key = repr((n, sc.dt, d["initial"]["release_time"], d["push"], d["payload"],
                d["remote"]))
    prof = _PROFILE_CACHE.get(key)
    if prof is None:
        prof = _sample(sc)
        if n <= _PROFILE_CACHE_STEPS:
            _PROFILE_CACHE[key] = prof
            while len(_PROFILE_CACHE) > _PROFILE_CACHE_SIZE:
                _PROFILE_CACHE.popitem(last=False)
    else:
        _PROFILE_CACHE.move_to_end(key)
    return InputProfiles(prof.F_push.copy(), prof.payload_mass.copy(),
                         prof.payload_x.copy(), prof.payload_z.copy(), prof.support.copy(),
                         prof.v_target.copy(), prof.yaw_rate_target.copy(),
                         [dict(ev) for ev in prof.events])


def _sample(sc: Scenario) -> InputProfiles:
    """:func:`profiles`, computed."""
    d = sc.data
    n, dt = sc.n_steps, sc.dt
    t = np.arange(n) * dt
    tm = t + 0.5 * dt
    events: list[dict] = []
    release = d["initial"]["release_time"]
    support = t < release if release >= 0 else np.zeros(n, dtype=bool)
    if release >= 0:
        events.append({"kind": "release", "t": release})
    force = np.zeros(n)
    for p in d["push"]:
        s = (tm - p["t"]) / p["duration"]
        inside = (s >= 0) & (s < 1)
        shape = np.sin(np.pi * s) if p["shape"] == "half_sine" else np.ones(n)
        force += np.where(inside, p["peak"] * shape, 0.0)
        events.append({"kind": "push", "t": p["t"], "peak": p["peak"],
                       "duration": p["duration"], "height": p["height"]})
    mass = np.zeros(n)
    mx = np.zeros(n)
    mz = np.zeros(n)
    for p in d["payload"]:
        on = t >= p["t"]
        mass += np.where(on, p["mass"], 0.0)
        mx += np.where(on, p["mass"] * p["x"], 0.0)
        mz += np.where(on, p["mass"] * p["z"], 0.0)
        events.append({"kind": "payload", "t": p["t"], "mass": p["mass"],
                       "x": p["x"], "z": p["z"]})
    with np.errstate(invalid="ignore", divide="ignore"):
        px = np.where(mass > 0, mx / np.where(mass > 0, mass, 1.0), 0.0)
        pz = np.where(mass > 0, mz / np.where(mass > 0, mass, 1.0), 0.0)
    v = np.zeros(n)
    w = np.zeros(n)
    v_prev = w_prev = 0.0
    for r in d["remote"]:
        ramp = max(r["ramp"], 1e-9)
        a = np.clip((t - r["t"]) / ramp, 0.0, 1.0)
        on = t >= r["t"]
        v = np.where(on, v_prev + a * (r["v_target"] - v_prev), v)
        w = np.where(on, w_prev + a * (r["yaw_rate_target"] - w_prev), w)
        v_prev, w_prev = r["v_target"], r["yaw_rate_target"]
        events.append({"kind": "remote", "t": r["t"], "v_target": r["v_target"],
                       "yaw_rate_target": r["yaw_rate_target"]})
    events.sort(key=lambda e: e["t"])
    return InputProfiles(force, mass, px, pz, support, v, w, events)


def event_label(ev: dict) -> str:
    """A short label of one scenario event (:func:`profiles`):
    ``push 150 N``, ``payload 5 kg`` (a CoG / mass change), ``release`` (the support
    released: the switch to balancing), ``drive 0.5 m/s, 30°/s`` (a remote command; the
    yaw rate in deg/s). The one label of an event on every figure (``scorpio compare``,
    ``scorpio paper``, the reanalysis report)."""
    kind = str(ev.get("kind", "?"))

    def num(key: str) -> float | None:
        v = ev.get(key)
        return float(v) if isinstance(v, int | float) and math.isfinite(v) else None

    if kind == "push" and num("peak") is not None:
        return f"push {num('peak'):g} N"
    if kind == "payload" and num("mass") is not None:
        return f"payload {num('mass'):g} kg"
    if kind == "remote":
        v, w = num("v_target"), num("yaw_rate_target")
        parts = [f"{v:g} m/s" if v is not None else None,
                 f"{math.degrees(w):.3g}°/s" if w else None]
        return "drive " + ", ".join(p for p in parts if p) if any(parts) else "drive stop"
    return kind
