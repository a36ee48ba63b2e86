"""Bad inputs get an error status and a logged message, never a crash or NaN outputs;
a call that returns the error status puts the instance in the FMI error state, from which
only the calls the standard allows there work, until a saved FMU state is restored or the
instance is reset; FMU states roll a run back and serialize."""

from __future__ import annotations

import math
from ctypes import POINTER, c_double, c_uint, cast
from pathlib import Path

import numpy as np
import pytest

from scorpio.fmu.driver import FMUStatusError, Plant, extracted

ERROR = 3
NAN, INF = float("nan"), float("inf")

BAD_PARAMETERS = [
    ("M", 0.0), ("m", -1.0), ("r", 0.0), ("L", 0.0), ("D", -0.45), ("J_W", 0.0),
    ("J_p", 0.0), ("J_delta", -1.0), ("K_m", 0.0), ("r_a", 0.0), ("tau_i", 0.0),
    ("U_bus", 0.0), ("I_max", -40.0), ("theta_fall", 0.0), ("theta_fall", 2.0),
    ("enc_cpr", 0), ("acc_noise", -0.1), ("gyro_noise", -1e-3), ("gyro_bias_rw", -1.0),
    ("compass_noise", -0.01), ("b_motor", -0.5), ("b_roll", -5.0), ("g", NAN),
    ("h_F", INF),
]


def expect_error(plant: Plant, fn, *args, match: str) -> None:
    n = len(plant.messages)
    with pytest.raises(FMUStatusError) as exc:
        fn(*args)
    assert exc.value.status == ERROR
    assert "\n" not in str(exc.value) and "plant FMU" in str(exc.value)
    new = [m for s, m in plant.messages[n:] if s == ERROR]
    assert new and any(match in m for m in new), plant.messages[n:]


def outputs_finite(plant: Plant) -> bool:
    return all(math.isfinite(float(v)) for v in plant.get_dict().values())


def in_error_state(plant: Plant) -> bool:
    """Whether the instance refuses a step as in the FMI error state (the refusal is an
    error too: it leaves the instance where it was)."""
    try:
        plant.step()
    except FMUStatusError as exc:
        return "not allowed in the error state" in str(exc)
    return False


def restore(plant: Plant, state, t: float) -> None:
    """Back to a saved state: the way out of the error state that keeps the run (a step
    goes through, then the state is restored again)."""
    plant.set_state(state, t)
    plant.step()
    plant.set_state(state, t)


@pytest.mark.parametrize(("name", "value"), BAD_PARAMETERS)
def test_non_physical_parameter_is_rejected(fmu_any: Path, name: str, value) -> None:
    with Plant(fmu_any, initialize=False) as plant:
        expect_error(plant, lambda: plant.set(**{name: value}), match=name)
        # the error state: initialization is refused until the instance is reset
        expect_error(plant, plant.initialize, match="not allowed in the error state")
        plant.fmu.reset()
        plant.initialize()  # the bad value was not stored: initialization succeeds
        plant.step(0.005)
        assert outputs_finite(plant)


@pytest.mark.parametrize("value", [NAN, INF, -INF])
@pytest.mark.parametrize("name", ["i_ref_left", "i_ref_right", "F_push", "payload_mass",
                                  "payload_x", "payload_z"])
def test_non_finite_input_is_rejected(fmu_any: Path, name: str, value: float) -> None:
    with Plant(fmu_any) as plant:
        plant.step(0.005)
        saved = plant.get_state()
        expect_error(plant, lambda: plant.set(**{name: value}), match="non-finite")
        assert in_error_state(plant)
        restore(plant, saved, 0.005)
        plant.free_state(saved)
        plant.step(0.005)  # running again, with the previous value
        assert outputs_finite(plant)


def test_negative_payload_mass_is_rejected(fmu_any: Path) -> None:
    with Plant(fmu_any) as plant:
        expect_error(plant, lambda: plant.set(payload_mass=-5.0), match="payload_mass")


def test_communication_point_must_match_the_fmu_time(fmu_any: Path) -> None:
    with Plant(fmu_any) as plant:
        plant.step(0.005)
        saved = plant.get_state()
        for t, h, match in [(0.1, 0.005, "does not match"), (0.0, 0.005, "does not match"),
                            (0.005, -0.005, "negative"), (0.005, NAN, "non-finite")]:
            plant.t = t
            expect_error(plant, plant.step, h, match=match)
            assert in_error_state(plant)
            restore(plant, saved, 0.005)
        plant.t = 0.005 * (1 + 1e-12)
        plant.step(0.005)  # within the tolerance
        assert outputs_finite(plant)
        plant.free_state(saved)


def test_absurd_step_size_is_refused_not_hung(fmu_any: Path) -> None:
    with Plant(fmu_any) as plant:
        saved = plant.get_state()
        expect_error(plant, plant.step, 1e9, match="sub-steps")
        assert plant.t == 0.0
        restore(plant, saved, 0.0)
        plant.free_state(saved)
        plant.step(0.005)


def test_outputs_and_fixed_parameters_cannot_be_set_while_running(fmu_any: Path) -> None:
    with Plant(fmu_any) as plant:
        saved = plant.get_state()
        expect_error(plant, lambda: plant.set(theta=0.1), match="output")
        restore(plant, saved, 0.0)
        expect_error(plant, lambda: plant.set(M=100.0), match="before initialization")
        plant.free_state(saved)


def test_the_error_state_allows_only_what_the_standard_allows(fmu_any: Path) -> None:
    """FMI 2.0 section 4.2.4 / FMI 3.0 state machine: after an error status, getters and
    FMU states work, setters, DoStep and Terminate are refused (error again), the FMU
    status queries of FMI 2 too; SetFMUState goes back to step mode, Reset to the
    instantiated state (and a new initialization)."""
    with Plant(fmu_any, {"theta0": 0.02, "noise": False}) as plant:
        plant.step(0.005)
        good = plant.get_state()
        theta = plant.get("theta")[0]
        expect_error(plant, lambda: plant.set(payload_mass=-1.0), match="payload_mass")
        assert plant.get("theta")[0] == theta  # getters: the last communication point
        assert plant.get("payload_mass")[0] == 0.0  # the refused value was not stored
        data = plant.serialize(good)  # FMU states work
        refused = [lambda: plant.set(F_push=1.0), lambda: plant.step(0.005)]
        if plant.fmi_version == 2:
            refused.append(plant.fmu_time)  # fmi2GetRealStatus: not in the error state
        for call in refused:
            expect_error(plant, call, match="not allowed in the error state")
        n = len(plant.messages)
        status = (plant.fmu._functions["fmi2Terminate"] if plant.fmi_version == 2
                  else plant.fmu._functions["fmi3Terminate"])(plant.fmu.component)
        assert status == ERROR and "error state" in plant.messages[n][1]
        # SetFMUState: back to step mode, at the restored point
        copy = plant.deserialize(data)
        plant.set_state(copy, 0.005)
        plant.free_state(copy)
        plant.step(0.005)
        assert plant.fmu_time() == pytest.approx(0.01)
        # Reset: back to the instantiated state, from the error state too
        expect_error(plant, lambda: plant.set(theta=0.0), match="output")
        plant.fmu.reset()
        plant.t = 0.0
        plant.initialize({"theta0": 0.02, "noise": False})
        assert plant.get("theta")[0] == 0.02
        plant.free_state(good)


def test_a_call_out_of_sequence_is_an_error_and_enters_the_error_state(fmu_any: Path) -> None:
    with Plant(fmu_any, initialize=False) as plant:
        expect_error(plant, plant.step, 0.005, match="not allowed in the instantiated state")
        expect_error(plant, plant.initialize, match="not allowed in the error state")
        plant.fmu.reset()
        plant.initialize()
        expect_error(plant, plant.initialize, match="not allowed in step mode")
        assert in_error_state(plant)


def test_wrong_guid_is_refused(fmu2: Path) -> None:
    import zipfile

    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu2))
    fmu = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}",
                    unzipDirectory=str(extracted(fmu2)[0]),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    with pytest.raises(Exception, match="nstantiate"):
        fmu.instantiate()
    fmu.freeLibrary()
    assert zipfile.is_zipfile(fmu2)


def test_null_pointers_are_errors_not_crashes(fmu2: Path, fmu3: Path) -> None:
    with Plant(fmu2) as p2:
        f = p2.fmu._functions  # the raw ctypes functions, no Python argument handling
        null = cast(None, POINTER(c_uint))
        assert f["fmi2GetReal"](p2.fmu.component, null, 1, cast(None, POINTER(c_double))) == 3
        assert f["fmi2DoStep"](None, 0.0, 0.005, 1) == 3
        assert f["fmi2GetFMUstate"](p2.fmu.component, None) == 3
        assert any("NULL" in m for _, m in p2.messages)
    with Plant(fmu3) as p3:
        f = p3.fmu._functions
        assert f["fmi3GetFloat64"](p3.fmu.component, None, 1, None, 1) == 3
        assert f["fmi3DoStep"](p3.fmu.component, 0.0, 0.005, 1, None, None, None, None) == 3
        assert f["fmi3DoStep"](None, 0.0, 0.005, 1, None, None, None, None) == 3
        assert any("NULL" in m for _, m in p3.messages)


def test_unsupported_functions_log_and_fail(fmu2: Path, fmu3: Path) -> None:
    with Plant(fmu2) as p2:
        assert p2.fmu._functions["fmi2CancelStep"](p2.fmu.component) == 3
        assert "not supported" in p2.messages[-1][1]
        assert in_error_state(p2)  # fmi2Error, as any other
    with Plant(fmu3) as p3:
        assert p3.fmu._functions["fmi3EnterEventMode"](p3.fmu.component) == 3
        assert "not supported" in p3.messages[-1][1]
        assert in_error_state(p3)


def test_fmu_state_rolls_back_and_serializes(fmu_any: Path) -> None:
    """Same outputs after a rollback, including the noise sequence; a serialized state
    restored into a fresh instance continues identically."""
    with Plant(fmu_any, {"theta0": 0.03, "seed": 9}) as plant:
        plant.set(i_ref_left=4.0)
        for _ in range(20):
            plant.step(0.005)
        saved, t_saved = plant.get_state(), plant.t
        data = plant.serialize(saved)
        first = []
        for _ in range(30):
            plant.step(0.005)
            first.append(list(plant.get_dict().values()))
        plant.set_state(saved, t_saved)
        again = []
        for _ in range(30):
            plant.step(0.005)
            again.append(list(plant.get_dict().values()))
        plant.free_state(saved)
    assert np.array_equal(np.array(first, float), np.array(again, float))
    with Plant(fmu_any) as other:
        state = other.deserialize(data)
        other.set_state(state, t_saved)
        other.free_state(state)
        third = []
        for _ in range(30):
            other.step(0.005)
            third.append(list(other.get_dict().values()))
    assert np.array_equal(np.array(first, float), np.array(third, float))


def test_corrupt_serialized_state_is_rejected(fmu_any: Path) -> None:
    with Plant(fmu_any) as plant:
        saved = plant.get_state()
        data = bytearray(plant.serialize(saved))
        plant.free_state(saved)
        data[0] ^= 0xFF
        expect_error(plant, plant.deserialize, bytes(data), match="not a ScorpioPlant")
        expect_error(plant, plant.deserialize, bytes(data[:-8]), match="wrong size")


@pytest.mark.parametrize("version", [2, 3])
def test_every_declared_function_is_exported(version: int, fmu2: Path, fmu3: Path,
                                             tmp_path: Path) -> None:
    """Each function fmi<v>Functions.h declares is in the binary, and nothing else is
    (but the documented batch entry point, ``build.EXTRA_EXPORTS``)."""
    import re
    import shutil
    import subprocess
    import zipfile

    if shutil.which("nm") is None:
        pytest.skip("nm (binutils) not available")

    from scorpio.fmu.build import EXTRA_EXPORTS, fmi_headers_dir

    header = (fmi_headers_dir() / f"fmi{version}Functions.h").read_text()
    declared = set(re.findall(rf"FMI{version}_Export\s+fmi{version}\w+TYPE\s+(fmi{version}\w+);",
                              header))
    assert len(declared) > 40
    path = fmu2 if version == 2 else fmu3
    plat = "linux64" if version == 2 else "x86_64-linux"
    with zipfile.ZipFile(path) as zf:
        lib = zf.read(f"binaries/{plat}/ScorpioPlant.so")
    so = tmp_path / "ScorpioPlant.so"
    so.write_bytes(lib)
    nm = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True,
                        text=True, check=True).stdout
    exported = {line.split()[-1] for line in nm.splitlines() if line.strip()}
    exported = {s for s in exported if not s.startswith("_")}
    assert exported == declared | set(EXTRA_EXPORTS)
