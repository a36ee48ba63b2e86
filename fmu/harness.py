"""A thin driver for ``ScorpioPlant.fmu`` through fmpy (FMI 2.0 or 3.0 co-simulation).

Used by the FMU's tests and benchmark: set and read variables by name, step, save and
restore FMU states, and capture the FMU's log messages (``Plant.messages``).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from scorpio.fmu.build import fmu_sha256, safe_extract

_UNZIPPED: dict[str, Path] = {}


def _unzipped(path: Path) -> Path:
    """One extraction per FMU content for the whole process (removed at exit)."""
    key = fmu_sha256(path)
    if key not in _UNZIPPED:
        d = Path(tempfile.mkdtemp(prefix="scorpio-plant-"))
        atexit.register(shutil.rmtree, d, True)
        _UNZIPPED[key] = safe_extract(path, d)
    return _UNZIPPED[key]


class Plant:
    """One instance of the plant FMU, initialized and ready to step.

    Parameters
    ----------
    path : Path
        The FMU (FMI 2 or 3; the version is read from its model description).
    start_values : mapping, optional
        Parameter and input values set before initialization, by name.
    t0 : float
        Start time, s.
    initialize : bool
        False: stop after instantiation (to test initialization errors).
    """

    def __init__(self, path: str | Path, start_values: Mapping[str, Any] | None = None,
                 t0: float = 0.0, initialize: bool = True) -> None:
        path = Path(path)
        md = read_model_description(str(path))
        self.fmi_version = int(md.fmiVersion[0])
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: v.type for v in md.modelVariables}
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        self.messages: list[tuple[int, str]] = []
        self.t = float(t0)
        unzip = str(_unzipped(path))
        ident = md.coSimulation.modelIdentifier
        if self.fmi_version == 2:
            from fmpy.fmi2 import (
                calloc,
                fmi2CallbackAllocateMemoryTYPE,
                fmi2CallbackFreeMemoryTYPE,
                fmi2CallbackFunctions,
                fmi2CallbackLoggerTYPE,
                free,
            )

            self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=ident,
                                 instanceName="plant")
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._log2)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            # no fmpy logger proxy: it keeps one process-wide logger, which would outlive
            # this instance; the FMU sends its messages pre-formatted (with '%' doubled)
            self._callbacks = cb  # kept alive as long as the instance
            self.fmu.instantiate(callbacks=cb)
            self.fmu.setupExperiment(startTime=self.t)
        else:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=ident,
                                 instanceName="plant")
            self.fmu.instantiate(logMessage=self._log3)
        if start_values:
            self.set(**start_values)
        if initialize:
            self.initialize()

    # FMI 2 logger: ScorpioPlant passes the formatted message as the format string
    def _log2(self, env, name, status, category, message) -> None:
        text = message.decode("utf-8", "replace").replace("%%", "%")
        self.messages.append((int(status), text))

    def _log3(self, env, status, category, message) -> None:
        self.messages.append((int(status), message.decode("utf-8", "replace")))

    def initialize(self) -> None:
        """Enter and exit initialization mode (samples the sensors at ``t0``)."""
        if self.fmi_version == 2:
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=self.t)
        self.fmu.exitInitializationMode()

    def set(self, **values: Any) -> None:
        """Set variables by name (Real, Integer or Boolean as the table says)."""
        for name, value in values.items():
            vr, kind = [self.vr[name]], self.type[name]
            if self.fmi_version == 2:
                {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                 "Boolean": self.fmu.setBoolean}[kind](vr, [value])
            else:
                {"Float64": self.fmu.setFloat64, "Int32": self.fmu.setInt32,
                 "Boolean": self.fmu.setBoolean}[kind](vr, [value])

    def get(self, *names: str) -> list:
        """Read variables by name."""
        out = []
        for name in names:
            vr, kind = [self.vr[name]], self.type[name]
            if self.fmi_version == 2:
                f = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                     "Boolean": self.fmu.getBoolean}[kind]
            else:
                f = {"Float64": self.fmu.getFloat64, "Int32": self.fmu.getInt32,
                     "Boolean": self.fmu.getBoolean}[kind]
            out.append(f(vr)[0])
        return out

    def get_dict(self, names: Iterable[str] | None = None) -> dict[str, Any]:
        """Read variables (default: every output) as ``{name: value}``."""
        names = list(self.outputs if names is None else names)
        return dict(zip(names, self.get(*names), strict=True))

    def step(self, h: float) -> float:
        """One communication step of ``h`` seconds from the current time; returns the new time."""
        self.fmu.doStep(self.t, h)
        self.t += h
        return self.t

    def get_state(self):
        """Save the FMU state (for rollback)."""
        return self.fmu.getFMUstate() if self.fmi_version == 2 else self.fmu.getFMUState()

    def set_state(self, state, t: float) -> None:
        """Restore a saved FMU state taken at time ``t``."""
        if self.fmi_version == 2:
            self.fmu.setFMUstate(state)
        else:
            self.fmu.setFMUState(state)
        self.t = t

    def free_state(self, state) -> None:
        if self.fmi_version == 2:
            self.fmu.freeFMUstate(state)
        else:
            self.fmu.freeFMUState(state)

    def serialize(self, state) -> bytes:
        if self.fmi_version == 2:
            return self.fmu.serializeFMUstate(state)
        return self.fmu.serializeFMUState(state)

    def deserialize(self, data: bytes):
        if self.fmi_version == 2:
            return self.fmu.deSerializeFMUstate(data)
        return self.fmu.deserializeFMUState(data)

    def close(self) -> None:
        """Terminate and free the instance."""
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
