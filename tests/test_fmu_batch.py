"""The batch step ``scorpio_batch_step`` through :class:`~scorpio.fmu.driver.PlantBatch`:
N real FMI instances stepped by one C call are bit for bit N separate ``fmi2DoStep`` /
``fmi3DoStep`` calls; inactive instances are untouched; a failing instance errors alone
(docs/model.md, "Batch step")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from scorpio.fmu.driver import (
    BATCH_ERROR,
    BATCH_OK,
    BATCH_SKIPPED,
    INT_OUTPUTS,
    REAL_INPUTS,
    REAL_OUTPUTS,
    FMUStatusError,
    Plant,
    PlantBatch,
    open_plant,
)

H = 0.005
INPUTS = (*REAL_INPUTS, "support")


def params(k: int) -> dict:
    """Different parameters, seed and initial tilt per instance, noise on."""
    return {"seed": 1000 + 7 * k, "noise": True, "theta0": 0.01 * (k % 5) - 0.02,
            "M": 150.0 + 5.0 * k, "gyro_bias0": 0.001 * k, "b_roll": 4.0 + 0.25 * k}


def random_inputs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random finite inputs in range, columns :data:`INPUTS` (support: 0, 1 or 2.5)."""
    return np.column_stack([
        rng.uniform(-8.0, 8.0, n), rng.uniform(-8.0, 8.0, n), rng.uniform(-40.0, 40.0, n),
        rng.uniform(0.0, 20.0, n), rng.uniform(-0.1, 0.1, n), rng.uniform(0.0, 0.5, n),
        rng.choice([0.0, 0.0, 0.0, 1.0, 2.5], n),
    ])


def reference_step(p: Plant, row: np.ndarray) -> np.ndarray:
    """One separate step of ``p`` (fmiXSetReal, fmiXSetBoolean, fmiXDoStep, getters) with
    the inputs ``row``; the outputs in :data:`~scorpio.fmu.driver.BATCH_OUTPUTS` order."""
    p.inputs[:] = row[:len(REAL_INPUTS)]
    p.set_support(bool(row[-1]))
    p.step()
    return np.array([*p.outputs, *p.enc, float(p.fallen)])


def state_bytes(p: Plant) -> bytes:
    """The instance's whole model (state, inputs, outputs, noise generator) as bytes."""
    s = p.get_state()
    try:
        return p.serialize(s)
    finally:
        p.free_state(s)


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


@pytest.fixture
def twins(fmu_any: Path):
    """N = 12 instances in a batch and 12 identical ones stepped separately."""
    n = 12
    batch = PlantBatch.open(fmu_any, [params(k) for k in range(n)], H, inputs=INPUTS)
    ref = [open_plant(fmu_any, params(k), H) for k in range(n)]
    yield batch, ref
    batch.close()
    for p in ref:
        p.close()


def test_batch_equals_separate_do_steps_bit_for_bit(twins) -> None:
    batch, ref = twins
    rng = np.random.default_rng(22)
    moved = 0
    for _ in range(300):
        u = random_inputs(rng, batch.n)
        batch.inputs[:] = u
        status = batch.step()
        expected = np.array([reference_step(p, u[k]) for k, p in enumerate(ref)])
        assert (status == BATCH_OK).all(), batch.failed()
        assert np.array_equal(bits(batch.outputs), bits(expected))
        moved += int(np.any(expected[:, 0] != 0.0))
    assert moved > 0  # the outputs compared are not all zeros
    assert np.unique(batch.column("gyro_y")).size == batch.n  # each its own noise
    assert all(p.t == batch.t for p in ref)
    # the whole model, noise generator included, not only the outputs read
    assert [state_bytes(p) for p in batch.plants] == [state_bytes(p) for p in ref]
    # handed back, a plant goes on alone exactly as its twin
    batch.sync()
    for p, q in zip(batch.plants[:2], ref[:2], strict=True):
        assert p.t == q.t
        assert np.array_equal(bits(reference_step(p, u[0])), bits(reference_step(q, u[0])))


def test_inactive_instances_are_untouched(twins) -> None:
    batch, ref = twins
    rng = np.random.default_rng(5)
    masked = np.arange(batch.n) % 3 == 1
    for i in range(120):
        if i == 40:
            batch.active[masked] = 0
            frozen = [state_bytes(batch.plants[k]) for k in np.flatnonzero(masked)]
            rows = batch.outputs[masked].copy()
        u = random_inputs(rng, batch.n)
        batch.inputs[:] = u
        status = batch.step()
        for k, p in enumerate(ref):
            if i < 40 or not masked[k]:
                expected = reference_step(p, u[k])
                assert np.array_equal(bits(batch.outputs[k]), bits(expected))
    assert (status[masked] == BATCH_SKIPPED).all()
    assert (status[~masked] == BATCH_OK).all()
    assert [state_bytes(batch.plants[k]) for k in np.flatnonzero(masked)] == frozen
    assert np.array_equal(bits(batch.outputs[masked]), bits(rows))
    assert (batch.times[masked] == ref[1].t).all()  # stopped at step 40
    assert (batch.times[~masked] == batch.t).all()


def test_an_instance_with_an_input_out_of_range_errors_alone(twins) -> None:
    batch, ref = twins
    rng = np.random.default_rng(9)
    bad = 3
    for i in range(60):
        u = random_inputs(rng, batch.n)
        if i == 20:
            before = state_bytes(batch.plants[bad])
            u[bad, REAL_INPUTS.index("payload_mass")] = -1.0
        batch.inputs[:] = u
        status = batch.step()
        if i < 20:
            assert (status == BATCH_OK).all()
        else:
            assert status[bad] == BATCH_ERROR
            assert (np.delete(status, bad) == BATCH_OK).all()
        for k, p in enumerate(ref):
            if i < 20 or k != bad:
                assert np.array_equal(bits(batch.outputs[k]), bits(reference_step(p, u[k])))
        if i == 20:
            assert "payload_mass = -1 is not physical" in batch.failed()[bad]
            # left at its last communication point, the rejected input not stored
            assert state_bytes(batch.plants[bad]) == before
    assert "error state" in batch.failed()[bad]
    # the FMI error state: no step until a state is restored (FMI 2.0 / 3.0 status Error)
    plant = batch.plants[bad]
    with pytest.raises(FMUStatusError,
                       match=r"fmi[23]Set(Real|Float64): not allowed in the error state"):
        plant.step()
    saved = plant.deserialize(before)
    plant.set_state(saved, ref[bad].t)  # stopped at step 20, as its twin
    plant.free_state(saved)
    plant.step()
    assert plant.t == ref[bad].t + H
    assert batch.times[bad] == plant.t


def test_not_in_step_mode_is_refused_and_keeps_its_state(fmu_any: Path) -> None:
    ready = open_plant(fmu_any, params(0), H)
    waiting = Plant(fmu_any, step=H, initialize=False)
    with PlantBatch([ready, waiting]) as batch:
        assert list(batch.step()) == [BATCH_OK, BATCH_ERROR]
        assert "only in step mode" in batch.failed()[1]
        waiting.initialize(params(1))  # still instantiated: initialization goes on
        assert waiting.fallen is False


def test_arguments_wrong_for_all_refuse_the_call_before_any_step(fmu_any: Path) -> None:
    plants = [open_plant(fmu_any, params(k), H) for k in range(3)]
    try:
        before = [state_bytes(p) for p in plants]
        batch = PlantBatch(plants, inputs=("i_ref_left", "theta0"))  # a parameter
        assert (batch.step() == BATCH_ERROR).all()
        assert all("theta0 is not a Real or Boolean input" in m for m in batch.failed().values())
        assert [state_bytes(p) for p in plants] == before
        assert (PlantBatch(plants, outputs=INT_OUTPUTS).step() == BATCH_OK).all()
    finally:
        for p in plants:
            p.close()


def test_plants_of_another_fmu_are_refused(fmu2: Path, fmu3: Path) -> None:
    from scorpio.errors import FMUError

    a, b = open_plant(fmu2, {}, H), open_plant(fmu3, {}, H)
    try:
        with pytest.raises(FMUError, match="is not the FMU"):
            PlantBatch([a, b])
        with pytest.raises(FMUError, match="given twice"):
            PlantBatch([a, a])
    finally:
        a.close()
        b.close()


def test_the_fmus_with_the_batch_entry_still_validate(fmu_any: Path) -> None:
    assert validate_fmu(str(fmu_any)) == []
    assert len(REAL_OUTPUTS) > 10
