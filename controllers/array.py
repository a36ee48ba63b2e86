"""The array interface: one controller object steps N runs at once (issue 22, lockstep).

A lockstep block of the runner steps N runs of one controller kind together: every
controller period it hands the controller one :class:`MeasurementArray` and one
:class:`CommandArray` (run ``r`` in element ``r`` of every array) and gets back the two
current set-point arrays. Each run has its own parameters (a tuning block runs N
different parameter sets): the array controller is built from one validated parameter
set per run and holds every float parameter as an array over the runs.

The scalar controllers (:class:`scorpio.controllers.base.Controller`) stay the
reference. An array controller gives each run exactly the floats its scalar controller
gives (same operations in the same order; transcendental functions through
:mod:`scorpio.controllers.vmath`), which ``tests/test_array_controllers.py`` checks tick
by tick over every shipped scenario.

Parameters that change the *structure* of the computation (integers such as window
lengths, booleans such as ``eso.enabled``, strings) must be equal over a block:
:func:`block_key` is what the runner groups runs by. :class:`ScalarArray` steps N scalar
controllers one after the other behind the same interface: the fallback for a controller
without an array form (a user's own :class:`Controller`), equal by construction.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from scorpio.controllers.base import Command, Controller, Measurement


@dataclass(slots=True)
class MeasurementArray:
    """What the sensors deliver at one tick, for N runs (no truth).

    Attributes
    ----------
    t : float
        Time of the sample, s (one timeline for the block).
    acc_x, acc_z : ndarray of float64, shape (n,)
        IMU specific force along the body's forward and upward axes, m/s².
    gyro_y, gyro_z : ndarray of float64, shape (n,)
        Gyro pitch and yaw rates, rad/s.
    enc_left, enc_right : ndarray of int64, shape (n,)
        Encoder counts.
    heading : ndarray of float64, shape (n,)
        Compass heading, rad.
    """

    t: float
    acc_x: np.ndarray
    acc_z: np.ndarray
    gyro_y: np.ndarray
    gyro_z: np.ndarray
    enc_left: np.ndarray
    enc_right: np.ndarray
    heading: np.ndarray

    def run(self, r: int) -> Measurement:
        """Run ``r``'s measurement as the scalar controller takes it (Python floats / ints)."""
        return Measurement(self.t, float(self.acc_x[r]), float(self.acc_z[r]),
                           float(self.gyro_y[r]), float(self.gyro_z[r]),
                           int(self.enc_left[r]), int(self.enc_right[r]),
                           float(self.heading[r]))


@dataclass(slots=True)
class CommandArray:
    """The remote's command at one tick for N runs: ``v_target`` (m/s),
    ``yaw_rate_target`` (rad/s), float64, and ``balance`` (bool), each shape (n,)."""

    v_target: np.ndarray
    yaw_rate_target: np.ndarray
    balance: np.ndarray

    def run(self, r: int) -> Command:
        """Run ``r``'s command as the scalar controller takes it."""
        return Command(float(self.v_target[r]), float(self.yaw_rate_target[r]),
                       bool(self.balance[r]))


class ControllerArray(ABC):
    """N runs of one controller kind, stepped together.

    Attributes
    ----------
    name : str
        As the scalar controller's (``"anc"``, ``"pid"``, ``"lqr"``).
    dt : float
        Controller period, s (equal over the block).
    n : int
        Number of runs.
    telemetry_names : tuple of str
        As the scalar controller's, in the same order.
    params : list of mapping
        Each run's validated parameter set.
    """

    name: str = "controller"
    dt: float = 0.005
    n: int = 0
    telemetry_names: tuple[str, ...] = ()
    params: list[Mapping[str, Any]]

    @abstractmethod
    def reset(self) -> None:
        """Every run's internal state back to its initial value."""

    @abstractmethod
    def step(self, meas: MeasurementArray, cmd: CommandArray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every run one period; return ``(i_left, i_right)``, A, each shape (n,).

        The returned arrays may be reused by the next call: copy what you keep.
        """

    @abstractmethod
    def telemetry(self) -> np.ndarray:
        """Each run's telemetry after the last :meth:`step`, shape (n, len(telemetry_names)),
        row ``r`` equal to run ``r``'s scalar ``telemetry()`` (may be reused: copy it)."""


class ScalarArray(ControllerArray):
    """N scalar controllers behind the array interface, stepped one after the other.

    Equal to the scalar controllers by construction; used for a controller class that
    has no array form, and by the tests as the reference.
    """

    def __init__(self, controllers: Sequence[Controller]) -> None:
        self.controllers = list(controllers)
        first = self.controllers[0]
        self.name, self.dt, self.n = first.name, first.dt, len(self.controllers)
        self.telemetry_names = tuple(first.telemetry_names)
        self.params = [getattr(c, "params", {}) for c in self.controllers]
        self._i = np.zeros((2, self.n))
        self._tel = np.zeros((self.n, len(self.telemetry_names)))

    def reset(self) -> None:
        for c in self.controllers:
            c.reset()

    def step(self, meas: MeasurementArray, cmd: CommandArray) -> tuple[np.ndarray, np.ndarray]:
        for r, c in enumerate(self.controllers):
            a = c.step(meas.run(r), cmd.run(r))
            self._i[0, r], self._i[1, r] = a.i_left, a.i_right
            if self.telemetry_names:
                self._tel[r] = c.telemetry()
        return self._i[0], self._i[1]

    def telemetry(self) -> np.ndarray:
        return self._tel


def structure(params: Mapping[str, Any], prefix: str = "") -> tuple:
    """The structural part of a parameter set: every non-float leaf (int, bool, str, ...),
    as sorted ``(dotted key, value)`` pairs. Float leaves are per-run arrays."""
    items: list[tuple[str, Any]] = []
    for key in sorted(params):
        value = params[key]
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            items.extend(structure(value, f"{name}."))
        elif isinstance(value, float):
            continue
        elif isinstance(value, (list, tuple)):
            items.append((name, tuple(value)))
        else:
            items.append((name, value))
    return tuple(items)


def block_key(name: str, params: Mapping[str, Any]) -> tuple:
    """What runs of one lockstep block must share: the controller's name, its period and
    the structural parameters (:func:`structure`)."""
    return (name, float(params.get("robot", {}).get("dt", 0.005)), structure(params))


def per_run(params: Sequence[Mapping[str, Any]], section: str, key: str) -> np.ndarray:
    """Parameter ``section.key`` of each run as a float64 array, shape (n,)."""
    return np.array([float(p[section][key]) for p in params], dtype=np.float64)


def shared(params: Sequence[Mapping[str, Any]], section: str, key: str) -> Any:
    """Structural parameter ``section.key``, which every run of a block has equal.

    Raises
    ------
    ValueError
        The runs disagree (the runner groups by :func:`block_key`, so this is a bug).
    """
    values = {repr(p[section][key]) for p in params}
    if len(values) != 1:
        raise ValueError(f"{section}.{key} differs within a lockstep block: {sorted(values)}")
    return params[0][section][key]


def make_controller_array(name: str, params: Sequence[Mapping[str, Any]]) -> ControllerArray:
    """An array controller of kind ``name`` for runs with these validated parameter sets
    (:func:`scorpio.controllers.params.load_params`, one per run), all with one
    :func:`block_key`. Controllers without an array form get :class:`ScalarArray`."""
    from scorpio.controllers import build_controller

    params = list(params)
    if not params:
        raise ValueError("make_controller_array: no runs")
    keys = {block_key(name, p) for p in params}
    if len(keys) != 1:
        raise ValueError("make_controller_array: the runs' structural parameters differ")
    cls = array_class(name)
    if cls is None:
        return ScalarArray([build_controller(name, p) for p in params])
    return cls(params)


#: Where each controller's array form lives (imported on use: no import cycle, and a
#: scalar run never imports them).
ARRAY_CLASSES: dict[str, tuple[str, str]] = {
    "anc": ("scorpio.controllers.anc", "ANCArray"),
    "pid": ("scorpio.controllers.pid", "PIDArray"),
    "lqr": ("scorpio.controllers.lqr", "LQRArray"),
    "lqi": ("scorpio.controllers.lqr", "LQIArray"),
}


def array_class(name: str) -> type[ControllerArray] | None:
    """The array form of controller ``name``, or None if it has none."""
    import importlib

    where = ARRAY_CLASSES.get(name)
    if where is None:
        return None
    return getattr(importlib.import_module(where[0]), where[1], None)
