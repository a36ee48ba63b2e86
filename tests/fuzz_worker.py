"""A long-lived worker process for the fuzz tests: every call bounded in time, crashes seen.

The test process sends ``(function, args)`` over a pipe; the worker runs it and answers.
A call that does not answer within its timeout is a *hang* (the worker is killed and a
new one started); a worker that dies while running a call is a *crash* (its exit code is
reported). One worker serves many cases, so that the start-up cost (imports) is paid once.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import time
import traceback
from typing import Any


def _serve(conn: Any) -> None:
    while True:
        try:
            req = conn.recv()
        except EOFError:
            return
        if req is None:
            return
        name, args = req
        mod, fn = name.split(":")
        t0 = time.perf_counter()
        try:
            value = getattr(importlib.import_module(mod), fn)(*args)
            conn.send(("ok", value, time.perf_counter() - t0))
        except BaseException as exc:  # noqa: BLE001  everything goes back to the test
            conn.send(("exception", (type(exc).__name__, str(exc), traceback.format_exc()),
                       time.perf_counter() - t0))


class Worker:
    """A worker process (``spawn``: no state inherited from the test process)."""

    def __init__(self) -> None:
        self._ctx = mp.get_context("spawn")
        self.proc: Any = None
        self.starts = 0

    def _start(self) -> None:
        self.conn, child = self._ctx.Pipe()
        self.proc = self._ctx.Process(target=_serve, args=(child,), daemon=True)
        self.proc.start()
        child.close()
        self.starts += 1

    def call(self, name: str, *args: Any, timeout: float = 10.0) -> tuple[str, Any, float]:
        """Run ``module:function(*args)`` in the worker.

        Returns ``("ok", value, s)``, ``("exception", (type, message, traceback), s)``,
        ``("hang", None, timeout)`` or ``("crash", exitcode, s)``.
        """
        if self.proc is None or not self.proc.is_alive():
            self._start()
        t0 = time.perf_counter()
        self.conn.send((name, args))
        if not self.conn.poll(timeout):
            self.proc.kill()
            self.proc.join()
            self.proc = None
            return "hang", None, timeout
        try:
            return self.conn.recv()
        except (EOFError, ConnectionError):
            self.proc.join(5)
            code = self.proc.exitcode
            self.proc = None
            return "crash", code, time.perf_counter() - t0

    def warm(self, timeout: float = 60.0) -> None:
        """Start the worker and import the project's readers (outside any case's bound)."""
        self.call("fuzz_worker:_warm", timeout=timeout)

    def close(self) -> None:
        if self.proc is not None and self.proc.is_alive():
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.proc.join(5)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join()
        self.proc = None


def _warm() -> None:
    import asammdf  # noqa: F401

    import scorpio.fmu.driver
    import scorpio.pipeline.logs.readers.formats  # noqa: F401


# ------------------------------------------------------------------ reader cases


def read_case(path: str) -> dict:
    """Read a log fully with the project's reader; what was read, or the project error."""
    from scorpio.errors import ScorpioError
    from scorpio.pipeline.logs.readers import read_all

    try:
        chunks, rep = read_all(path)
    except ScorpioError as exc:
        return {"status": "error", "type": type(exc).__name__, "message": str(exc)}
    return {"status": "read", "frames": sum(len(c) for c in chunks),
            "partial": rep.partial, "broke_at": rep.broke_at,
            "frames_read": rep.frames_read}


# ------------------------------------------------------------------ FMU cases


def fmu_cases(fmu: str, cases: list[dict]) -> list[dict]:
    """Run FMU cases (parameters, step size, input sequence) through the FMU driver by name.

    Each call's status is recorded: 0 OK, else the FMI status of the refused call. After
    every OK step (:meth:`~scorpio.fmu.driver.Plant.step`, the runner's step) all
    outputs are read by name and every Real one must be finite.
    """
    import math

    from scorpio.fmu.driver import FMUStatusError, Plant

    out = []
    for case in cases:
        res = {"statuses": [], "ok_steps": 0, "nan_after_ok": None, "fell": False,
               "fatal": False}

        def call(fn, *args, res=res):
            try:
                fn(*args)
            except FMUStatusError as exc:
                res["statuses"].append(exc.status)
                if exc.status >= 4:
                    res["fatal"] = True
                return False
            res["statuses"].append(0)
            return True

        plant = Plant(fmu, initialize=False)
        try:
            for name, value in case["params"].items():
                call(lambda n=name, v=value, p=plant: p.set(**{n: v}))
            if not call(plant.initialize) or res["fatal"]:
                out.append(res)
                continue
            h = case["h"]
            for inputs in case["inputs"]:
                for name, value in inputs.items():
                    call(lambda n=name, v=value, p=plant: p.set(**{n: v}))
                if res["fatal"]:
                    break
                if call(plant.step, h):
                    res["ok_steps"] += 1
                    values = plant.get_dict()
                    bad = {k: v for k, v in values.items()
                           if isinstance(v, float) and not math.isfinite(v)}
                    if bad:
                        res["nan_after_ok"] = {"after_step": res["ok_steps"], "outputs": bad,
                                               "messages": plant.messages[-3:]}
                        break
                    res["fell"] = res["fell"] or bool(values["fallen"])
                if res["fatal"]:
                    break
        finally:
            plant.close()
        out.append(res)
    return out


def plant_cases(fmu: str, cases: list[dict]) -> list[dict]:
    """The same cases as the runner drives the FMU (:func:`scorpio.fmu.driver.open_plant`,
    inputs written into ``in_c``): every refusal must be a one-line FMUError; outputs
    finite after every accepted step."""
    import math

    from scorpio.errors import FMUError
    from scorpio.fmu.driver import INPUT_INDEX, open_plant

    out = []
    for case in cases:
        res = {"outcome": "ok", "error": None, "nan_after_ok": None, "steps": 0}
        try:
            plant = open_plant(fmu, case["params"], case["h"])
        except FMUError as exc:
            out.append({**res, "outcome": "FMUError", "error": str(exc)})
            continue
        try:
            for inputs in case["inputs"]:
                for name, value in inputs.items():
                    plant.in_c[INPUT_INDEX[name]] = value
                plant.step()
                res["steps"] += 1
                bad = [v for v in plant.outputs.tolist() if not math.isfinite(v)]
                if bad:
                    res["nan_after_ok"] = res["steps"]
                    break
                if plant.fallen:
                    res["outcome"] = "fell"
        except FMUError as exc:
            res.update(outcome="FMUError", error=str(exc))
        finally:
            plant.close()
        out.append(res)
    return out
