"""Property-based inputs, parameters and step sizes for the plant FMU (FMI 2.0 and 3.0).

Cases run in batches in a worker process (:mod:`fuzz_worker`), so that a crash of the FMU
would be seen as the death of that process (and reported with the batch) instead of
killing the test session, and a hang as a timeout. Each case sets random parameters
(valid, invalid, NaN, infinite), initializes, then steps with a random communication step
size (tiny, huge, zero, negative, NaN) under a random input sequence (extremes, NaN,
infinities). Every call must return OK or a documented error status (fmi2Error /
fmi3Error: the value is refused and the instance is in the FMI error state, which
refuses the case's later calls too, docs/model.md §9); after every OK step every Real
output must be finite; a fall is an outcome.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fuzz_worker import Worker
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scorpio.fmu.variables import load_variables

pytest_plugins = ["fuzz_report"]

BATCH = 8          # cases per worker call
EXAMPLES = 15      # batches per FMI version
BATCH_TIMEOUT = 60.0
OK, ERROR, FATAL = 0, 3, 4


def record(*args: object) -> None:
    import fuzz_report

    fuzz_report.record(*args)


VARS = load_variables()
PARAMS = {v.name: v.type for v in VARS if v.causality == "parameter"}
INPUTS = [v.name for v in VARS if v.causality == "input" and v.type == "Real"]
DEFAULTS = {v.name: v.start for v in VARS}

SPECIAL = [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 0.0, -0.0, 1e-300]


def _real_near(default: float) -> st.SearchStrategy:
    scale = abs(float(default)) or 1.0
    return st.one_of(st.floats(-10 * scale, 10 * scale), st.sampled_from(SPECIAL),
                     st.floats(allow_nan=True, allow_infinity=True))


def _param_value(name: str) -> st.SearchStrategy:
    kind = PARAMS[name]
    if kind == "Integer":
        return st.integers(-(2**31), 2**31 - 1)
    if kind == "Boolean":
        return st.booleans()
    return _real_near(DEFAULTS[name])


PARAM_SETS = st.dictionaries(st.sampled_from(sorted(PARAMS)), st.none(), max_size=4).flatmap(
    lambda keys: st.fixed_dictionaries({k: _param_value(k) for k in keys}))
INPUT_VALUE = st.one_of(st.floats(-500, 500), st.sampled_from(SPECIAL),
                        st.floats(allow_nan=True, allow_infinity=True))
INPUT_STEPS = st.lists(st.dictionaries(st.sampled_from(INPUTS), INPUT_VALUE, max_size=3),
                       min_size=1, max_size=25)
STEP_SIZES = st.one_of(st.floats(1e-5, 0.05), st.sampled_from(
    [0.005, 0.0, -0.005, float("nan"), float("inf"), 1e9, 1e-12, 1.0, 30.0, 5e-324]))
CASES = st.lists(st.fixed_dictionaries({"params": PARAM_SETS, "h": STEP_SIZES,
                                        "inputs": INPUT_STEPS}),
                 min_size=BATCH, max_size=BATCH)


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    w.warm()
    yield w
    w.close()


def _outcome(res: dict) -> str:
    if res["fell"]:
        return "fell"
    if any(s != OK for s in res["statuses"]):
        return "error status"
    return "ok"


@pytest.mark.parametrize("version", [2, 3])
def test_random_inputs_parameters_and_steps(version: int, worker: Worker, fmu2: Path,
                                            fmu3: Path) -> None:
    fmu = str(fmu2 if version == 2 else fmu3)
    target = f"ScorpioPlant FMI {version}.0"

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(cases=CASES)
    def batch(cases: list[dict]) -> None:
        status, value, seconds = worker.call("fuzz_worker:fmu_cases", fmu, cases,
                                             timeout=BATCH_TIMEOUT)
        assert status != "hang", f"FMU calls did not end within {BATCH_TIMEOUT} s: {cases}"
        assert status != "crash", f"the FMU crashed the process (exit {value}): {cases}"
        assert status == "ok", f"{value[0]}: {value[1]}\n{value[2]}"
        for case, res in zip(cases, value, strict=True):
            assert res["nan_after_ok"] is None, (case, res["nan_after_ok"])
            assert set(res["statuses"]) <= {OK, ERROR}, (case, res["statuses"])
            record("fmu", target, _outcome(res), seconds / len(cases))

    batch()


@pytest.mark.parametrize("version", [2, 3])
def test_runner_wrapper_turns_refusals_into_one_line_fmu_errors(version: int, worker: Worker,
                                                                fmu2: Path, fmu3: Path) -> None:
    fmu = str(fmu2 if version == 2 else fmu3)
    target = f"open_plant (runner) FMI {version}.0"

    @settings(max_examples=6, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(cases=CASES)
    def batch(cases: list[dict]) -> None:
        status, value, seconds = worker.call("fuzz_worker:plant_cases", fmu, cases,
                                             timeout=BATCH_TIMEOUT)
        assert status not in ("hang", "crash"), (status, value, cases)
        assert status == "ok", f"{value[0]}: {value[1]}\n{value[2]}"
        for case, res in zip(cases, value, strict=True):
            assert res["nan_after_ok"] is None, (case, res)
            if res["error"] is not None:
                assert "\n" not in res["error"] and "plant FMU" in res["error"], res
            record("fmu", target, res["outcome"], seconds / len(cases))

    batch()
