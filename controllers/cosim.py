"""A minimal co-simulation loop for the controllers' own tests and tuning.

The project's full runner is ``scorpio.pipeline.runner.simulate`` (scenario files,
logs, metrics). This module is the small loop the controller work needs on its own:
every controller period it reads the plant's sensor outputs into a
:class:`~scorpio.controllers.base.Measurement`, steps the controller, sets
``i_ref_left`` / ``i_ref_right`` and advances the plant, recording the truth. The plant
is the real FMU through fmpy (:class:`FmuPlant`), or any object with the same four
methods (``set``, ``do_step``, ``get``, ``close``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from scorpio.controllers.base import Command, Controller, Measurement
from scorpio.errors import FMUError

SENSORS = ("acc_x", "acc_z", "gyro_y", "gyro_z", "heading")
TRUTH = ("x", "v", "theta", "omega", "yaw", "yaw_rate", "i_left", "i_right", "theta_eq")


class Plant(Protocol):
    """What :func:`run` needs from a plant."""

    def set(self, name: str, value: float) -> None: ...
    def do_step(self, h: float) -> None: ...
    def get(self, name: str) -> float: ...
    def close(self) -> None: ...


def fmu_available() -> bool:
    """True when the FMU build module exists and can build/locate the FMU."""
    try:
        from scorpio.fmu.build import fmu_path  # noqa: F401
    except ImportError:
        return False
    return True


class FmuPlant:
    """The plant FMU (FMI 2.0 co-simulation) through fmpy.

    Parameters
    ----------
    parameters : mapping, optional
        FMU parameter start values to set (e.g. ``{"theta0": 0.05, "seed": 3}``).
    path : str, optional
        FMU file; default ``scorpio.fmu.build.fmu_path(2)``.
    """

    def __init__(self, parameters: Mapping[str, Any] | None = None,
                 path: str | None = None) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        if path is None:
            from scorpio.fmu.build import fmu_path

            path = str(fmu_path(2))
        md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self._unzip = extract(path)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName="plant")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for k, v in (parameters or {}).items():
            self.set(k, v)
        self.fmu.exitInitializationMode()
        self.t = 0.0
        self._real_vrs = [self.vr[n] for n in SENSORS]
        self._int_vrs = [self.vr["enc_left"], self.vr["enc_right"]]
        self._truth_vrs = [self.vr[n] for n in TRUTH]

    def set(self, name: str, value: Any) -> None:
        """Set one variable by name."""
        t = self.types[name]
        vr = [self.vr[name]]
        if t == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif t == "Integer":
            self.fmu.setInteger(vr, [int(value)])
        else:
            self.fmu.setBoolean(vr, [bool(value)])

    def get(self, name: str) -> Any:
        """Read one variable by name."""
        t = self.types[name]
        vr = [self.vr[name]]
        if t == "Real":
            return self.fmu.getReal(vr)[0]
        if t == "Integer":
            return self.fmu.getInteger(vr)[0]
        return self.fmu.getBoolean(vr)[0]

    def sensors(self) -> tuple[list[float], list[int]]:
        """All sensor outputs in two calls: reals in :data:`SENSORS` order, encoders."""
        return self.fmu.getReal(self._real_vrs), self.fmu.getInteger(self._int_vrs)

    def truth(self) -> list[float]:
        """Truth outputs in :data:`TRUTH` order."""
        return self.fmu.getReal(self._truth_vrs)

    def do_step(self, h: float) -> None:
        """Advance by ``h`` seconds."""
        status = self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        if status not in (0, None):
            raise FMUError(f"doStep at t={self.t} returned status {status}")
        self.t += h

    def close(self) -> None:
        """Terminate and free the instance."""
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            import shutil

            shutil.rmtree(self._unzip, ignore_errors=True)


@dataclass
class ScenarioEvents:
    """What happens during a run.

    Attributes
    ----------
    t_release : float or None
        Time the ``support`` input drops (mode switch); None: balancing from t = 0.
    pushes : list of (t, peak N, duration s)
        Rectangular pushes on ``F_push``.
    payloads : list of (t, mass kg, x m, z m)
        Payload changes (the values replace the previous ones; masses accumulate as the
        combined point given).
    remote : list of (t, v_target, yaw_rate_target)
        Remote-command changes.
    """

    t_release: float | None = None
    pushes: list[tuple[float, float, float]] = field(default_factory=list)
    payloads: list[tuple[float, float, float, float]] = field(default_factory=list)
    remote: list[tuple[float, float, float]] = field(default_factory=list)


def run(controller: Controller, plant: Plant, t_end: float,
        events: ScenarioEvents | None = None, stop_on_fall: bool = True) -> dict[str, np.ndarray]:
    """Step ``controller`` and ``plant`` together for ``t_end`` seconds.

    Returns a dict of arrays, one row per tick: ``t``, the truth outputs, ``fallen``,
    ``i_ref_left``, ``i_ref_right``, ``F_push`` and ``ctl_<name>`` for the telemetry.
    """
    ev = events or ScenarioEvents()
    dt = controller.dt
    n = int(round(t_end / dt))
    controller.reset()
    supported = ev.t_release is not None
    plant.set("support", supported)
    rec_truth = np.full((n, len(TRUTH)), np.nan)
    rec_ref = np.zeros((n, 2))
    rec_F = np.zeros(n)
    fallen = np.zeros(n, dtype=bool)
    tel = np.full((n, len(controller.telemetry_names)), np.nan)
    remote = sorted(ev.remote)
    payloads = sorted(ev.payloads)
    cmd = Command(0.0, 0.0, not supported)
    fast = hasattr(plant, "sensors")
    k_end = n
    for k in range(n):
        t = k * dt
        if supported and t >= ev.t_release - 1e-12:
            supported = False
            plant.set("support", False)
            cmd.balance = True
        while remote and remote[0][0] <= t + 1e-12:
            _, cmd.v_target, cmd.yaw_rate_target = remote.pop(0)
        while payloads and payloads[0][0] <= t + 1e-12:
            _, mp, px, pz = payloads.pop(0)
            plant.set("payload_mass", mp)
            plant.set("payload_x", px)
            plant.set("payload_z", pz)
        F = 0.0
        for (tp, peak, dur) in ev.pushes:
            if tp <= t + 1e-12 < tp + dur:
                F += peak
        plant.set("F_push", F)
        if fast:
            re, en = plant.sensors()  # type: ignore[attr-defined]
            meas = Measurement(t, re[0], re[1], re[2], re[3], en[0], en[1], re[4])
            rec_truth[k] = plant.truth()  # type: ignore[attr-defined]
        else:
            g = plant.get
            meas = Measurement(t, g("acc_x"), g("acc_z"), g("gyro_y"), g("gyro_z"),
                               g("enc_left"), g("enc_right"), g("heading"))
            rec_truth[k] = [g(nm) for nm in TRUTH]
        fallen[k] = bool(plant.get("fallen"))
        act = controller.step(meas, cmd)
        if not (math.isfinite(act.i_left) and math.isfinite(act.i_right)):
            raise ValueError(f"controller returned a non-finite current at t={t}")
        plant.set("i_ref_left", act.i_left)
        plant.set("i_ref_right", act.i_right)
        rec_ref[k] = (act.i_left, act.i_right)
        rec_F[k] = F
        tel[k] = controller.telemetry()
        if fallen[k] and stop_on_fall:
            k_end = k + 1
            break
        plant.do_step(dt)
    out = {"t": np.arange(k_end) * dt}
    for j, nm in enumerate(TRUTH):
        out[nm] = rec_truth[:k_end, j]
    out["fallen"] = fallen[:k_end]
    out["i_ref_left"] = rec_ref[:k_end, 0]
    out["i_ref_right"] = rec_ref[:k_end, 1]
    out["F_push"] = rec_F[:k_end]
    for j, nm in enumerate(controller.telemetry_names):
        out[f"ctl_{nm}"] = tel[:k_end, j]
    return out
