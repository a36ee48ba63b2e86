"""The one driver of ``ScorpioPlant.fmu`` (FMI 2.0 or 3.0 co-simulation), through fmpy.

Plain functions in front of one thin class, as fmpy itself is laid out:

- :func:`extracted` unpacks an FMU once into the cache (the only unpack path);
- :func:`model_description` is fmpy's parsed ``modelDescription.xml``, read once;
- :func:`open_plant` is what the runner calls: an instance initialized with the run's
  parameters, refusals turned into one-line :class:`~scorpio.errors.FMUError`;
- :class:`Plant` is one instance. The runner's step loop writes :attr:`Plant.in_c` and
  reads :attr:`Plant.out_c` / :attr:`Plant.enc_c` and calls :meth:`Plant.step`; the
  FMU's tests set and read variables by name (:meth:`Plant.set`, :meth:`Plant.get`),
  save, restore and serialize FMU states, and read the FMU's log messages — on the
  same instance, through the same :meth:`Plant.step`;
- :class:`PlantBatch` steps N such instances by one call of the FMU's extra C entry
  point ``scorpio_batch_step`` (docs/model.md, "Batch step"), inputs and outputs in
  numpy arrays, for lockstep co-simulation.

fmpy's ``FMU2Slave`` / ``FMU3Slave`` do the loading and the set-up calls. In the step
loop the FMU's C functions are called directly through ctypes function objects bound
once, on value-reference and value arrays built once: fmpy's ``getReal``/``setReal``
build new ctypes arrays and lists on every call, which would cost more than the plant
itself (see docs/performance.md). This module is FMI glue only: the physics are in
``fmu/src/``, and it imports nothing from :mod:`scorpio.pipeline`.
"""

from __future__ import annotations

import copy
import ctypes
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterable, Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from scorpio.errors import FMUError
from scorpio.fmu.build import cache_dir, fmu_sha256, safe_extract
from scorpio.fmu.variables import load_variables

#: Real inputs the step loop sets every step, in the order of :attr:`Plant.in_c`.
REAL_INPUTS = ("i_ref_left", "i_ref_right", "F_push", "payload_mass", "payload_x", "payload_z")
#: Real outputs read after every step (truth then sensors), in the order of :attr:`Plant.out_c`.
REAL_OUTPUTS = tuple(
    v.name for v in load_variables() if v.causality == "output" and v.type == "Real"
)
#: Integer outputs read after every step, in the order of :attr:`Plant.enc_c`.
INT_OUTPUTS = ("enc_left", "enc_right")
#: Position of each Real input in :attr:`Plant.in_c`.
INPUT_INDEX = {name: i for i, name in enumerate(REAL_INPUTS)}


class FMUStatusError(FMUError):
    """An FMI call returned an error status; ``status`` is the FMI status (3 error, 4 fatal)."""

    def __init__(self, message: object, status: int) -> None:
        super().__init__(message)
        self.status = int(status)


def extracted(fmu: str | Path) -> tuple[Path, str]:
    """Unpack ``fmu`` once into the cache (keyed by its SHA-256); return (dir, sha256).

    The directory is ``$SCORPIO_CACHE/unpacked/<sha256[:16]>``. Unpacking goes to a
    temporary directory renamed into place, so concurrent workers never see a
    half-unpacked FMU; entries that would land outside it are refused
    (:func:`scorpio.fmu.build.safe_extract`).

    Raises
    ------
    FMUError
        The file is missing, not a zip archive, or has an escaping entry.
    """
    if not Path(fmu).is_file():
        raise FMUError(f"{fmu}: FMU file not found")
    sha = fmu_sha256(fmu)
    dest = cache_dir().parent / "unpacked" / sha[:16]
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
def _description(unzipdir: str, sha256: str):  # sha256 (unused) keys the cache
    # the unpacked directory is keyed by the FMU's hash, so its content never changes;
    # parsing it was ~2 ms of every run
    md = read_model_description(unzipdir)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    kind = {v.name: v.type for v in md.modelVariables}
    outputs = tuple(v.name for v in md.modelVariables if v.causality == "output")
    return md, vr, kind, outputs


def model_description(fmu: str | Path):
    """fmpy's ``ModelDescription`` of ``fmu``, parsed once per process and FMU content."""
    unzipdir, sha = extracted(fmu)
    return _description(str(unzipdir), sha)[0]


def open_plant(fmu: str | Path, parameters: Mapping[str, float | int | bool],
               step: float) -> Plant:
    """An instance of ``fmu`` initialized with ``parameters``, ready for the step loop.

    Parameters
    ----------
    fmu : path
        The ``.fmu`` archive.
    parameters : mapping
        Parameter values ``{name: value}`` set in initialization mode.
    step : float
        Communication step size of :meth:`Plant.step`, s.

    Raises
    ------
    FMUError
        The FMU cannot be loaded, or refused a parameter or the initialization (the
        message quotes the FMU's last log messages).
    """
    plant = Plant(fmu, step=step, initialize=False)
    try:
        plant.initialize(parameters)
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception for an fmiError
        msg = "; ".join(plant.message_texts(3)) or str(exc)
        plant.close()
        raise FMUError(f"plant FMU {plant.sha256[:12]}: the FMU refused the parameters: "
                       f"{msg}") from None
    return plant


@lru_cache(maxsize=8)
def _template(version: int, guid: str, unzipdir: str, model_identifier: str):
    """fmpy's FMU object of one extracted FMU, loaded once per process (never freed)."""
    if version == 2:
        from fmpy.fmi2 import FMU2Slave as cls
    else:
        from fmpy.fmi3 import FMU3Slave as cls
    return cls(guid=guid, unzipDirectory=unzipdir, modelIdentifier=model_identifier,
               instanceName="plant")


def _slave(version: int, guid: str, unzipdir: str, model_identifier: str):
    """A new fmpy FMU object for one instance, without fmpy's per-object function loading.

    fmpy's constructor wraps each of the ~40 FMI functions (``_loadFunctions``, with
    ``inspect.signature``): ~8 ms per object here, as much as a 2 s run's whole step
    loop in a lockstep block. The wrappers depend only on the library, so each instance
    gets a shallow copy of one template object per FMU (its own ``component``,
    callbacks and other attributes), with its own handle on the already loaded library:
    ``freeInstance`` closes that handle, and the template's keeps the library and the
    wrapped functions loaded.
    """
    template = _template(version, guid, unzipdir, model_identifier)
    clone = copy.copy(template)
    clone.dll = ctypes.cdll.LoadLibrary(template.dll._name)
    return clone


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


class Plant:
    """One instance of the ScorpioPlant FMU (FMI 2.0 or 3.0 co-simulation).

    Parameters
    ----------
    fmu : path
        The ``.fmu`` archive (the FMI version is read from its model description).
    start_values : mapping, optional
        Parameter and input values by name: set in initialization mode, or, with
        ``initialize=False``, right away.
    step : float
        Default communication step size of :meth:`step`, s.
    t0 : float
        Start time, s.
    initialize : bool
        False: stop after instantiation (to test initialization errors; call
        :meth:`initialize` next).

    Attributes
    ----------
    in_c, out_c, enc_c : ctypes arrays
        :data:`REAL_INPUTS` written by :meth:`step`, :data:`REAL_OUTPUTS` and
        :data:`INT_OUTPUTS` read by it (``inputs`` and ``outputs`` are numpy views).
    messages : list of (int, str)
        The FMU's log messages with their FMI status.
    t : float
        The FMU's time, s.
    """

    def __init__(self, fmu: str | Path, start_values: Mapping[str, Any] | None = None, *,
                 step: float = 0.005, t0: float = 0.0, initialize: bool = True) -> None:
        self.path = Path(fmu)
        self.unzipdir, self.sha256 = extracted(fmu)
        md, self.vr, self.type, self.output_names = _description(str(self.unzipdir),
                                                                 self.sha256)
        self.fmi_version = int(md.fmiVersion.split(".")[0])
        self.messages: list[tuple[int, str]] = []
        self.h = float(step)
        self.t = float(t0)
        self.fmu = _slave(self.fmi_version, md.guid, str(self.unzipdir),
                          md.coSimulation.modelIdentifier)
        if self.fmi_version == 2:
            from fmpy import fmi2


            def logger(env, name, status, category, message):  # fmpy's callback signature
                # the FMU formats its messages itself (with '%' doubled for printf)
                text = message.decode(errors="replace").replace("%%", "%")
                self.messages.append((int(status), text))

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

            def logger3(env, status, category, message):  # fmpy's callback signature
                self.messages.append((int(status), message.decode(errors="replace")))

            self.fmu.instantiate(loggingOn=False, logMessage=logger3)
        v2 = self.fmi_version == 2
        f = self.fmu
        self._setter = {"Real": f.setReal, "Integer": f.setInteger} if v2 else \
            {"Float64": f.setFloat64, "Int32": f.setInt32}
        self._setter["Boolean"] = f.setBoolean
        self._getter = {"Real": f.getReal, "Integer": f.getInteger} if v2 else \
            {"Float64": f.getFloat64, "Int32": f.getInt32}
        self._getter["Boolean"] = f.getBoolean
        self._bind()
        try:
            if initialize:
                self.initialize(start_values)
            elif start_values:
                self.set(**start_values)
        except BaseException:
            self.close()
            raise

    # -- set-up ---------------------------------------------------------------------
    def initialize(self, values: Mapping[str, Any] | None = None) -> None:
        """Enter initialization mode at :attr:`t`, set ``values`` by name, exit it (the
        FMU checks every parameter and samples the sensors), and read the outputs."""
        f = self.fmu
        if self.fmi_version == 2:
            self._checked("setupExperiment", f.setupExperiment, startTime=self.t)
            self._checked("enterInitializationMode", f.enterInitializationMode)
        else:
            self._checked("enterInitializationMode", f.enterInitializationMode,
                          startTime=self.t)
        self.set(**(values or {}))
        self._checked("exitInitializationMode", f.exitInitializationMode)
        self._read_inputs()
        self.read()

    def _bind(self) -> None:
        """Build the ctypes arrays and bind the raw C functions for the step loop."""
        vr_t, vr = ctypes.c_uint32, self.vr
        self._in_vr = (vr_t * len(REAL_INPUTS))(*[vr[n] for n in REAL_INPUTS])
        self._in_val = (ctypes.c_double * len(REAL_INPUTS))()
        self._out_vr = (vr_t * len(REAL_OUTPUTS))(*[vr[n] for n in REAL_OUTPUTS])
        self._out_val = (ctypes.c_double * len(REAL_OUTPUTS))()
        self._int_vr = (vr_t * len(INT_OUTPUTS))(*[vr[n] for n in INT_OUTPUTS])
        self._int_val = (ctypes.c_int32 * len(INT_OUTPUTS))()
        self._bool_vr = (vr_t * 1)(vr["fallen"])
        self._support_vr = (vr_t * 1)(vr["support"])
        self.outputs = np.frombuffer(self._out_val, dtype=np.float64)
        self.inputs = np.frombuffer(self._in_val, dtype=np.float64)
        self.out_c, self.in_c, self.enc_c = self._out_val, self._in_val, self._int_val
        c = self.fmu.component
        fn = _GilHoldingFunctions(self.fmu)
        nin, nout, nint = len(REAL_INPUTS), len(REAL_OUTPUTS), len(INT_OUTPUTS)
        if self.fmi_version == 2:
            self._bool_val = (ctypes.c_int * 1)()
            self._support_val = (ctypes.c_int * 1)()
            get_r, set_r = fn["fmi2GetReal"], fn["fmi2SetReal"]
            get_i, get_b, set_b = fn["fmi2GetInteger"], fn["fmi2GetBoolean"], fn["fmi2SetBoolean"]
            do = fn["fmi2DoStep"]
            self._get = lambda: (get_r(c, self._out_vr, nout, self._out_val)
                                 | get_i(c, self._int_vr, nint, self._int_val))
            self._get_in = lambda: get_r(c, self._in_vr, nin, self._in_val)
            self._get_b = lambda: get_b(c, self._bool_vr, 1, self._bool_val)
            self._set = lambda: set_r(c, self._in_vr, nin, self._in_val)
            self._set_b = lambda: set_b(c, self._support_vr, 1, self._support_val)
            self._do = lambda t, h: do(c, t, h, 1)
        else:
            self._bool_val = (ctypes.c_bool * 1)()
            self._support_val = (ctypes.c_bool * 1)()
            get_r, set_r = fn["fmi3GetFloat64"], fn["fmi3SetFloat64"]
            get_i, get_b, set_b = fn["fmi3GetInt32"], fn["fmi3GetBoolean"], fn["fmi3SetBoolean"]
            do = fn["fmi3DoStep"]
            ev, term, early = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool()
            last = ctypes.c_double()
            ref = ctypes.byref
            self._get = lambda: (get_r(c, self._out_vr, nout, self._out_val, nout)
                                 | get_i(c, self._int_vr, nint, self._int_val, nint))
            self._get_in = lambda: get_r(c, self._in_vr, nin, self._in_val, nin)
            self._get_b = lambda: get_b(c, self._bool_vr, 1, self._bool_val, 1)
            self._set = lambda: set_r(c, self._in_vr, nin, self._in_val, nin)
            self._set_b = lambda: set_b(c, self._support_vr, 1, self._support_val, 1)
            self._do = lambda t, h: do(c, t, h, True, ref(ev), ref(term), ref(early), ref(last))

    # -- the step loop ----------------------------------------------------------------
    def read(self) -> None:
        """Read the Real and Integer outputs into :attr:`out_c` and :attr:`enc_c`."""
        if (status := self._get()) > 1:
            self._fail("get outputs", status)

    def _read_inputs(self) -> None:
        """Load :attr:`in_c` with the FMU's current inputs (after initialization or a
        restored state), so that :meth:`step` sets the values the FMU holds."""
        if (status := self._get_in()) > 1:
            self._fail("get inputs", status)

    def fmu_time(self) -> float:
        """The FMU's own time, s (the end of its last successful step): FMI 2
        ``fmi2GetRealStatus(fmi2LastSuccessfulTime)``, FMI 3 ``time`` (value reference 0)."""
        if self.fmi_version == 2:
            from fmpy.fmi2 import fmi2LastSuccessfulTime

            return float(self._checked("getRealStatus", self.fmu.getRealStatus,
                                       fmi2LastSuccessfulTime))
        return float(self._checked("get time", self.fmu.getFloat64, [0])[0])

    @property
    def enc(self) -> tuple[int, int]:
        """The encoder counts read by the last :meth:`step` (left, right)."""
        return self._int_val[0], self._int_val[1]

    @property
    def fallen(self) -> bool:
        """The FMU's ``fallen`` output, read now (one FMI call)."""
        if (status := self._get_b()) > 1:
            self._fail("get fallen", status)
        return bool(self._bool_val[0])

    def set_support(self, value: bool) -> None:
        """Set the ``support`` input (the robot held upright) now (one FMI call)."""
        self._support_val[0] = bool(value)
        if (status := self._set_b()) > 1:
            self._fail("set support", status)

    def step(self, h: float | None = None) -> float:
        """Apply :attr:`in_c`, advance one communication step of ``h`` seconds (default:
        the instance's ``step``) from :attr:`t`, read the outputs; return the new time.

        Raises
        ------
        FMUStatusError
            A call returned an error status (the message quotes the FMU's log).
        """
        if h is None:
            h = self.h
        if (status := self._set()) > 1:
            self._fail("set inputs", status)
        if (status := self._do(self.t, h)) > 1:
            self._fail(f"doStep at t = {self.t:.3f} s", status)
        self.t += h
        self.read()
        return self.t

    def message_texts(self, last: int) -> list[str]:
        """The texts of the FMU's ``last`` log messages."""
        return [text for _, text in self.messages[-last:]]

    def _fail(self, what: str, status: int) -> None:
        msg = "; ".join(self.message_texts(3)) or "no message"
        raise FMUStatusError(f"plant FMU: {what} failed: {msg}", status)

    def _checked(self, what: str, fn, *args: Any, **kwargs: Any) -> Any:
        """Call one of fmpy's checked methods; an error status becomes FMUStatusError."""
        try:
            return fn(*args, **kwargs)
        except FMICallException as exc:
            self._fail(what, exc.status)

    # -- by name ----------------------------------------------------------------------
    _CONVERT = {"Real": float, "Float64": float, "Integer": int, "Int32": int,
                "Boolean": bool}

    def set(self, **values: Any) -> None:
        """Set variables by name (Real, Integer or Boolean as the model description says).

        An input of :data:`REAL_INPUTS` is also stored in :attr:`in_c`, which
        :meth:`step` applies, once the FMU has accepted it.
        """
        for name, value in values.items():
            kind = self.type[name]
            value = self._CONVERT[kind](value)
            self._checked(f"set {name}", self._setter[kind], [self.vr[name]], [value])
            i = INPUT_INDEX.get(name)
            if i is not None:
                self.in_c[i] = value

    def get(self, *names: str) -> list:
        """Read variables by name, now."""
        return [self._checked(f"get {name}", self._getter[self.type[name]],
                              [self.vr[name]])[0] for name in names]

    def get_dict(self, names: Iterable[str] | None = None) -> dict[str, Any]:
        """Read variables (default: every output) as ``{name: value}``."""
        names = list(self.output_names if names is None else names)
        return dict(zip(names, self.get(*names), strict=True))

    # -- FMU states -------------------------------------------------------------------
    def get_state(self):
        """Save the FMU state (for rollback)."""
        get = self.fmu.getFMUstate if self.fmi_version == 2 else self.fmu.getFMUState
        return self._checked("getFMUState", get)

    def set_state(self, state, t: float) -> None:
        """Restore a saved FMU state taken at time ``t`` (its inputs and outputs too)."""
        put = self.fmu.setFMUstate if self.fmi_version == 2 else self.fmu.setFMUState
        self._checked("setFMUState", put, state)
        self.t = t
        self._read_inputs()
        self.read()

    def free_state(self, state) -> None:
        """Free a saved FMU state."""
        free = self.fmu.freeFMUstate if self.fmi_version == 2 else self.fmu.freeFMUState
        self._checked("freeFMUState", free, state)

    def serialize(self, state) -> bytes:
        """A saved FMU state as bytes."""
        ser = (self.fmu.serializeFMUstate if self.fmi_version == 2
               else self.fmu.serializeFMUState)
        return self._checked("serializeFMUState", ser, state)

    def deserialize(self, data: bytes):
        """A saved FMU state from :meth:`serialize`'s bytes (restore it with :meth:`set_state`)."""
        de = (self.fmu.deSerializeFMUstate if self.fmi_version == 2
              else self.fmu.deserializeFMUState)
        return self._checked("deserializeFMUState", de, data)

    # -- end --------------------------------------------------------------------------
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

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------- batch step

#: Status of one instance after :meth:`PlantBatch.step` (``fmu/src/batch.h``): stepped,
#: failed (the instance is in the FMI error state), or skipped (inactive).
BATCH_OK, BATCH_ERROR, BATCH_SKIPPED = 0, 3, -1
#: Variables :class:`PlantBatch` reads after every step by default, in its column order:
#: the Real outputs, the encoder counts and ``fallen`` (all as float64).
BATCH_OUTPUTS = (*REAL_OUTPUTS, *INT_OUTPUTS, "fallen")

_c_p = ctypes.c_void_p


class PlantBatch:
    """N instances of the plant FMU stepped by one C call, ``scorpio_batch_step``.

    The instances are the :class:`Plant` objects' own FMI instances (fmpy instantiated
    and initialized them, so each keeps its parameters, seed and noise generator); one
    :meth:`step` sets every active instance's inputs from a row of :attr:`inputs`,
    advances it one communication step and reads its outputs into a row of
    :attr:`outputs`, all in C (docs/model.md, "Batch step"). Its results are bit for
    bit those of each :class:`Plant`'s own :meth:`Plant.step`.

    While the batch steps them, do not step the plants one by one; :meth:`sync` hands
    them back (time, inputs, outputs).

    Parameters
    ----------
    plants : sequence of Plant
        Distinct instances of one FMU file (same content, same FMI version), in step
        mode, all at the same time.
    inputs : sequence of str
        Input variables set every step, the columns of :attr:`inputs` (Real or Boolean:
        nonzero is true). Default :data:`REAL_INPUTS`.
    outputs : sequence of str
        Variables read after every step, the columns of :attr:`outputs` (as float64).
        Default :data:`BATCH_OUTPUTS`.
    step : float, optional
        Communication step size of :meth:`step`, s; default: the first plant's.

    Attributes
    ----------
    inputs : ndarray, shape (n, len(inputs))
        The inputs, written in place by the caller (the C call reads this buffer).
    outputs : ndarray, shape (n, len(outputs))
        The outputs at each instance's last successful step (first the values at
        construction); a skipped or failed instance's row is left as it was.
    active : ndarray of int8, shape (n,)
        Nonzero: step the instance. A run that fell can be set inactive while the others
        go on; it then stays at its own time (:attr:`times`) and cannot rejoin.
    status : ndarray of int, shape (n,)
        Each instance's :data:`BATCH_OK`, :data:`BATCH_ERROR` or :data:`BATCH_SKIPPED`
        from the last :meth:`step`.
    t : float
        The batch's communication point, s (each instance's own: :attr:`times`).
    """

    def __init__(self, plants: Iterable[Plant], *, inputs: Iterable[str] = REAL_INPUTS,
                 outputs: Iterable[str] = BATCH_OUTPUTS, step: float | None = None) -> None:
        self.plants = list(plants)
        if not self.plants:
            raise FMUError("PlantBatch: no plants")
        first = self.plants[0]
        if len({id(p) for p in self.plants}) != len(self.plants):
            raise FMUError("PlantBatch: a plant is given twice")
        for p in self.plants:
            # the instances must come from one loaded library: one struct layout
            if (p.sha256, p.fmi_version) != (first.sha256, first.fmi_version):
                raise FMUError(f"PlantBatch: {p.path} is not the FMU {first.path} "
                               f"(sha256 {p.sha256[:12]} vs {first.sha256[:12]})")
            if p.t != first.t:
                raise FMUError(f"PlantBatch: the plants are at different times "
                               f"({p.t!r} s and {first.t!r} s)")
        self.input_names, self.output_names = tuple(inputs), tuple(outputs)
        for name in (*self.input_names, *self.output_names):
            if name not in first.vr:
                raise FMUError(f"PlantBatch: {name!r} is not a variable of {first.path}")
        self.n = len(self.plants)
        self.h = first.h if step is None else float(step)
        self.t = first.t
        self._inputs = np.array([[float(x) for x in p.get(*self.input_names)]
                                 for p in self.plants], dtype=np.float64).reshape(self.n, -1)
        self._outputs = np.array([[float(x) for x in p.get(*self.output_names)]
                                  for p in self.plants], dtype=np.float64).reshape(self.n, -1)
        self._active = np.ones(self.n, dtype=np.int8)
        self._status = np.zeros(self.n, dtype=np.intc)
        self._in_vr = np.array([first.vr[n] for n in self.input_names], dtype=np.uint32)
        self._out_vr = np.array([first.vr[n] for n in self.output_names], dtype=np.uint32)
        self._instances = (_c_p * self.n)(*[p.fmu.component for p in self.plants])
        # the library fmpy loaded (dlopen of the same path returns the same handle, so
        # the instance pointers are this library's)
        fn = ctypes.CDLL(first.fmu.dll._name).scorpio_batch_step
        fn.restype = ctypes.c_int
        # Every argument is a ctypes object built once (no argtypes: converting twelve
        # Python arguments per call cost about as much as a small batch's model time):
        # raw pointers into the arrays, which are never reallocated (the attributes are
        # read-only), and t, h in c_double objects that step() updates.
        ptr = lambda a: _c_p(a.ctypes.data)  # noqa: E731
        size = ctypes.c_size_t
        self._t_c, self._h_c = ctypes.c_double(), ctypes.c_double()
        self._args = (self._instances, size(self.n), self._t_c, self._h_c,
                      ptr(self._in_vr), size(len(self._in_vr)), ptr(self._inputs),
                      ptr(self._out_vr), size(len(self._out_vr)), ptr(self._outputs),
                      ptr(self._active), ptr(self._status))
        self._fn = fn

    @classmethod
    def open(cls, fmu: str | Path, parameter_sets: Iterable[Mapping[str, Any]], step: float,
             **kwargs: Any) -> PlantBatch:
        """One :func:`open_plant` per parameter set (each with its own seed, say), batched.

        Raises
        ------
        FMUError
            The FMU refused a parameter set (the plants opened so far are closed).
        """
        plants: list[Plant] = []
        try:
            for params in parameter_sets:
                plants.append(open_plant(fmu, params, step))
            return cls(plants, step=step, **kwargs)
        except BaseException:
            for p in plants:
                p.close()
            raise

    @property
    def inputs(self) -> np.ndarray:
        return self._inputs

    @property
    def outputs(self) -> np.ndarray:
        return self._outputs

    @property
    def active(self) -> np.ndarray:
        return self._active

    @property
    def status(self) -> np.ndarray:
        return self._status

    def column(self, name: str) -> np.ndarray:
        """The column of :attr:`outputs` of the variable ``name`` (a view)."""
        return self._outputs[:, self.output_names.index(name)]

    def step(self, h: float | None = None) -> np.ndarray:
        """Step every active instance once from :attr:`t` over ``h`` s (default: the
        batch's step) in one C call; return :attr:`status`.

        An instance that fails (a rejected input, a failed step) logs the reason to its
        plant's :attr:`Plant.messages` and enters the FMI error state; the others go on.
        Nothing is raised: check ``status`` (or the return value, max 0 when all went).
        """
        h = self.h if h is None else float(h)
        self._t_c.value, self._h_c.value = self.t, h
        self._fn(*self._args)
        self.t += h
        return self._status

    @property
    def times(self) -> np.ndarray:
        """Each instance's own time, s, read from the FMUs now (one FMI call per plant;
        an instance that was skipped is behind :attr:`t`; one that failed is in the FMI
        error state, where FMI 2.0 answers no status query, so there only an FMI 3.0
        instance gives its time). Not tracked per step: a numpy mask update cost more
        than the C call for small batches."""
        return np.array([p.fmu_time() for p in self.plants])

    def failed(self) -> dict[int, str]:
        """``{index: last message}`` of the instances whose last step failed."""
        return {int(k): "; ".join(self.plants[k].message_texts(1)) or "no message"
                for k in np.flatnonzero(self._status == BATCH_ERROR)}

    def sync(self) -> None:
        """Hand the plants back: each :class:`Plant` gets its instance's time, inputs and
        outputs, so that :meth:`Plant.step`, :meth:`Plant.get_state` etc. go on from
        there (one Python call per plant: not for the step loop)."""
        for p in self.plants:
            p.t = p.fmu_time()
            p._read_inputs()
            p.read()

    def close(self) -> None:
        """Close every plant (:meth:`Plant.close`)."""
        for p in self.plants:
            p.close()

    def __enter__(self) -> PlantBatch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
