"""The plant FMU as the runner uses it: one instance, fixed input/output lists, fast calls.

fmpy's ``FMU2Slave`` / ``FMU3Slave`` do the loading and the set-up calls. In the
per-step loop this class calls the FMU's C functions through the ctypes function objects
fmpy already holds, with value-reference and value arrays built once: fmpy's
``getReal``/``setReal`` build new ctypes arrays and lists on every call, which would cost
more than the plant itself (see docs/performance.md).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
import zipfile
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from scorpio.errors import FMUError
from scorpio.fmu.build import fmu_sha256, safe_extract
from scorpio.fmu.variables import load_variables, variables_by_name

#: Real inputs set every step, in this order.
REAL_INPUTS = ("i_ref_left", "i_ref_right", "F_push", "payload_mass", "payload_x", "payload_z")
#: Real outputs read every step (truth then sensors), in this order.
REAL_OUTPUTS = tuple(
    v.name for v in load_variables() if v.causality == "output" and v.type == "Real"
)
INT_OUTPUTS = ("enc_left", "enc_right")
BOOL_OUTPUTS = ("fallen",)


def _cache_dir() -> Path:
    return Path(os.environ.get("SCORPIO_CACHE", Path.home() / ".cache" / "scorpio"))


def extracted(fmu: str | Path) -> tuple[Path, str]:
    """Unpack ``fmu`` once into the cache (keyed by its SHA-256); return (dir, sha256).

    Unpacking goes to a temporary directory renamed into place, so concurrent workers
    never see a half-unpacked FMU.
    """
    if not Path(fmu).is_file():
        raise FMUError(f"{fmu}: FMU file not found")
    sha = fmu_sha256(fmu)
    dest = _cache_dir() / "unpacked" / sha[:16]
    if not (dest / "modelDescription.xml").exists():
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".unpack-", dir=dest.parent))
        try:
            try:
                safe_extract(fmu, tmp)
            except zipfile.BadZipFile:
                raise FMUError(f"{fmu}: not an FMU (not a zip archive)") from None
            try:
                os.rename(tmp, dest)
            except OSError:  # another process won the race: use its copy
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return dest, sha


@lru_cache(maxsize=8)
def _model_description(unzipdir: str, sha256: str):  # noqa: ARG001 - sha256 keys the cache
    """fmpy's parsed modelDescription.xml of an unpacked FMU, read once per process
    (the unpacked directory is keyed by the FMU's hash, so its content never changes);
    parsing it was ~2 ms of every run."""
    return read_model_description(unzipdir)


class _GilHoldingFunctions:
    """The FMU's C functions called *without* releasing the GIL.

    fmpy loads the FMU with ``ctypes.CDLL``, whose calls release the GIL. A step makes
    four short calls (a few µs each); in a process with another thread waiting for the
    GIL — a Dask worker's event loop — every release hands the GIL over and the step
    waits to get it back, which made runs ~40 % slower there (benchmarks/bench_batch.py).
    ``ctypes.PyDLL`` on the same, already loaded library gives the same functions
    without the release; argument and result types are copied from fmpy's.
    """

    def __init__(self, fmu) -> None:
        self._lib = ctypes.PyDLL(fmu.dll._name)
        self._src = fmu._functions

    def __getitem__(self, name: str):
        src = self._src[name]
        fn = getattr(self._lib, name)
        fn.argtypes, fn.restype = src.argtypes, src.restype
        return fn


class PlantFMU:
    """One instance of the ScorpioPlant FMU (FMI 2.0 or 3.0 co-simulation).

    Parameters
    ----------
    fmu : path
        The ``.fmu`` archive.
    parameters : mapping
        Parameter values ``{name: value}`` set before initialization.
    step : float
        Communication step size, s.
    """

    def __init__(self, fmu: str | Path, parameters: Mapping[str, float | int | bool],
                 step: float) -> None:
        self.path = Path(fmu)
        self.unzipdir, self.sha256 = extracted(fmu)
        md = _model_description(str(self.unzipdir), self.sha256)
        self.fmi_version = int(md.fmiVersion.split(".")[0])
        self.messages: list[str] = []
        self.h = float(step)
        self.t = 0.0
        table = variables_by_name()
        kwargs = dict(guid=md.guid, unzipDirectory=str(self.unzipdir),
                      modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="plant")
        if self.fmi_version == 2:
            from fmpy import fmi2

            self.fmu = fmi2.FMU2Slave(**kwargs)

            def logger(env, name, status, category, message):  # noqa: ARG001
                # the FMU formats its messages itself (with '%' doubled for printf)
                self.messages.append(message.decode(errors="replace").replace("%%", "%"))

            # Our own logger, kept referenced on self, so FMU messages become error text
            # instead of being printed. fmpy's logger proxy is deliberately not used: it
            # keeps one logger for the whole process, which can outlive this object.
            cb = fmi2.fmi2CallbackFunctions()
            cb.logger = fmi2.fmi2CallbackLoggerTYPE(logger)
            cb.allocateMemory = fmi2.defaultCallbacks.allocateMemory
            cb.freeMemory = fmi2.defaultCallbacks.freeMemory
            self._callbacks = cb
            self.fmu.instantiate(loggingOn=False, callbacks=cb)
        else:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(**kwargs)

            def logger3(env, status, category, message):  # noqa: ARG001
                self.messages.append(message.decode(errors="replace"))

            self.fmu.instantiate(loggingOn=False, logMessage=logger3)
        self._set_parameters(parameters, table)
        self._bind(table)
        self.read()

    # -- set-up ---------------------------------------------------------------------
    def _set_parameters(self, parameters: Mapping, table: dict) -> None:
        f = self.fmu
        try:
            if self.fmi_version == 2:
                f.setupExperiment(startTime=0.0)
                f.enterInitializationMode()
            else:
                f.enterInitializationMode(startTime=0.0)
            for name, value in parameters.items():
                var = table[name]
                if var.type == "Real":
                    (f.setReal if self.fmi_version == 2 else f.setFloat64)([var.vr], [float(value)])
                elif var.type == "Integer":
                    (f.setInteger if self.fmi_version == 2 else f.setInt32)([var.vr], [int(value)])
                else:
                    f.setBoolean([var.vr], [bool(value)])
            f.exitInitializationMode()
        except Exception as exc:
            msg = "; ".join(self.messages[-3:]) or str(exc)
            raise FMUError(f"plant FMU {self.sha256[:12]}: the FMU refused the parameters: "
                           f"{msg}") from None

    def _bind(self, table: dict) -> None:
        """Build the ctypes arrays and bind the raw C functions for the step loop."""
        f = self.fmu
        vr_t = ctypes.c_uint32
        self._in_vr = (vr_t * len(REAL_INPUTS))(*[table[n].vr for n in REAL_INPUTS])
        self._in_val = (ctypes.c_double * len(REAL_INPUTS))()
        self._out_vr = (vr_t * len(REAL_OUTPUTS))(*[table[n].vr for n in REAL_OUTPUTS])
        self._out_val = (ctypes.c_double * len(REAL_OUTPUTS))()
        self._int_vr = (vr_t * len(INT_OUTPUTS))(*[table[n].vr for n in INT_OUTPUTS])
        self._int_val = (ctypes.c_int32 * len(INT_OUTPUTS))()
        self._bool_vr = (vr_t * 2)(table["fallen"].vr, table["support"].vr)
        self.outputs = np.frombuffer(self._out_val, dtype=np.float64)
        self.out_c, self.in_c, self.enc_c = self._out_val, self._in_val, self._int_val
        self.inputs = np.frombuffer(self._in_val, dtype=np.float64)
        self._support_vr = (vr_t * 1)(table["support"].vr)
        c = f.component
        fn = _GilHoldingFunctions(f)
        nin, nout, nint = len(REAL_INPUTS), len(REAL_OUTPUTS), len(INT_OUTPUTS)
        if self.fmi_version == 2:
            self._bool_val = (ctypes.c_int * 1)()
            get_r, set_r = fn["fmi2GetReal"], fn["fmi2SetReal"]
            get_i, get_b, set_b = fn["fmi2GetInteger"], fn["fmi2GetBoolean"], fn["fmi2SetBoolean"]
            do = fn["fmi2DoStep"]
            self._get = lambda: (get_r(c, self._out_vr, nout, self._out_val)
                                 | get_i(c, self._int_vr, nint, self._int_val))
            self._get_b = lambda: get_b(c, self._bool_vr, 1, self._bool_val)
            self._set = lambda: set_r(c, self._in_vr, nin, self._in_val)
            self._set_b = lambda: set_b(c, self._support_vr, 1, self._support_val)
            self._support_val = (ctypes.c_int * 1)()
            self._do = lambda t, h: do(c, t, h, 1)
        else:
            self._bool_val = (ctypes.c_bool * 1)()
            get_r, set_r = fn["fmi3GetFloat64"], fn["fmi3SetFloat64"]
            get_i, get_b, set_b = fn["fmi3GetInt32"], fn["fmi3GetBoolean"], fn["fmi3SetBoolean"]
            do = fn["fmi3DoStep"]
            ev, term, early = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool()
            last = ctypes.c_double()
            ref = ctypes.byref
            self._get = lambda: (get_r(c, self._out_vr, nout, self._out_val, nout)
                                 | get_i(c, self._int_vr, nint, self._int_val, nint))
            self._get_b = lambda: get_b(c, self._bool_vr, 1, self._bool_val, 1)
            self._set = lambda: set_r(c, self._in_vr, nin, self._in_val, nin)
            self._support_val = (ctypes.c_bool * 1)()
            self._set_b = lambda: set_b(c, self._support_vr, 1, self._support_val, 1)
            self._do = lambda t, h: do(c, t, h, True, ref(ev), ref(term), ref(early), ref(last))

    # -- the step loop ----------------------------------------------------------------
    def read(self) -> None:
        """Read the Real and Integer outputs into :attr:`outputs` and :attr:`enc`."""
        if self._get() > 1:
            self._fail("get outputs")

    @property
    def enc(self) -> tuple[int, int]:
        return self._int_val[0], self._int_val[1]

    @property
    def fallen(self) -> bool:
        """The FMU's ``fallen`` output, read now (one FMI call)."""
        if self._get_b() > 1:
            self._fail("get fallen")
        return bool(self._bool_val[0])

    def set_support(self, value: bool) -> None:
        self._support_val[0] = bool(value)
        if self._set_b() > 1:
            self._fail("set support")

    def step(self) -> None:
        """Apply :attr:`inputs`, advance one communication step and read the outputs."""
        if self._set() > 1:
            self._fail("set inputs")
        if self._do(self.t, self.h) > 1:
            self._fail(f"doStep at t = {self.t:.3f} s")
        self.t += self.h
        self.read()

    def _fail(self, what: str) -> None:
        msg = "; ".join(self.messages[-3:]) or "no message"
        raise FMUError(f"plant FMU: {what} failed: {msg}")

    def close(self) -> None:
        """Terminate and free the instance (errors on the way out are ignored)."""
        try:
            self.fmu.terminate()
        except Exception:  # noqa: BLE001 - closing after an FMU error
            pass
        try:
            self.fmu.freeInstance()
        except Exception:  # noqa: BLE001
            pass
