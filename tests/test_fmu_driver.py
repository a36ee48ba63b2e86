"""The FMU driver's two entry points (the runner's ``open_plant`` and ``Plant`` by name)
drive the same instance the same way: inputs by name, states, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scorpio.errors import FMUError
from scorpio.fmu.driver import (
    INPUT_INDEX,
    REAL_INPUTS,
    REAL_OUTPUTS,
    Plant,
    extracted,
    model_description,
    open_plant,
)

VALUES = {"i_ref_left": 1.5, "i_ref_right": -2.5, "F_push": 30.0, "payload_mass": 2.0,
          "payload_x": 0.05, "payload_z": 0.2}


def test_step_applies_each_input_to_the_variable_of_its_name(fmu_any: Path) -> None:
    """What the runner writes at ``in_c[INPUT_INDEX[name]]`` is what the FMU holds as
    ``name`` after the step (distinct values, so a swapped index shows)."""
    plant = open_plant(fmu_any, {"seed": 1}, 0.005)
    try:
        for name, value in VALUES.items():
            plant.in_c[INPUT_INDEX[name]] = value
        plant.step()
        assert dict(zip(REAL_INPUTS, plant.get(*REAL_INPUTS), strict=True)) == VALUES
        assert plant.t == pytest.approx(0.005)
    finally:
        plant.close()


def test_runner_path_and_by_name_path_give_the_same_run(fmu_any: Path) -> None:
    """Parameters through ``open_plant`` and through ``Plant(start_values)``, inputs
    through ``in_c`` and through ``set``: bit-identical outputs over 200 steps."""
    params = {"theta0": 0.02, "seed": 4, "noise": True}
    fast = open_plant(fmu_any, params, 0.005)
    with Plant(fmu_any, params) as named:
        try:
            for k in range(200):
                inputs = {"i_ref_left": 0.01 * k, "i_ref_right": -0.02 * k,
                          "F_push": 50.0 if 40 <= k < 60 else 0.0}
                for name, value in inputs.items():
                    fast.in_c[INPUT_INDEX[name]] = value
                named.set(**inputs)
                fast.step()
                named.step(0.005)
                assert np.array_equal(fast.outputs, named.outputs)
                assert fast.enc == named.enc
            by_name = named.get(*REAL_OUTPUTS)
            assert by_name == fast.outputs.tolist()
        finally:
            fast.close()


def test_restored_state_brings_back_the_step_inputs(fmu_any: Path) -> None:
    """After ``set_state`` the next ``step`` applies the inputs of the saved state, not
    those set since."""
    with Plant(fmu_any, {"seed": 2}) as plant:
        plant.set(i_ref_left=3.0)
        plant.step()
        saved, t_saved = plant.get_state(), plant.t
        plant.step()
        first = plant.outputs.copy()
        plant.set(i_ref_left=-3.0)
        plant.set_state(saved, t_saved)
        plant.free_state(saved)
        assert plant.in_c[INPUT_INDEX["i_ref_left"]] == 3.0
        plant.step()
        assert np.array_equal(plant.outputs, first)


def test_refused_parameter_is_a_one_line_fmu_error(fmu_any: Path) -> None:
    with pytest.raises(FMUError, match=r"refused the parameters: .*\bM\b") as exc:
        open_plant(fmu_any, {"M": 0.0}, 0.005)
    assert "\n" not in str(exc.value)


def test_one_unpacked_copy_per_fmu(fmu_any: Path) -> None:
    d, sha = extracted(fmu_any)
    assert (d / "modelDescription.xml").is_file() and d.name == sha[:16]
    with Plant(fmu_any) as a, Plant(fmu_any) as b:
        assert a.unzipdir == b.unzipdir == d
        assert a.fmi_version == int(model_description(fmu_any).fmiVersion[0])
