"""Sensors of the plant FMU: IMU, encoders, compass; determinism of the noise."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from scorpio.fmu.driver import Plant
from scorpio.fmu.variables import default_parameters

P = default_parameters()
SENSORS = ("acc_x", "acc_z", "gyro_y", "gyro_z", "enc_left", "enc_right", "heading")


def record(path: Path, start: dict, n: int = 200, h: float = 0.005, **inputs) -> dict:
    with Plant(path, start) as plant:
        plant.set(**inputs)
        rows = [plant.get(*SENSORS)]
        for _ in range(n):
            plant.step(h)
            rows.append(plant.get(*SENSORS))
    return {k: np.array(col) for k, col in zip(SENSORS, zip(*rows, strict=True), strict=True)}


@pytest.mark.parametrize("pitch", [0.0, 0.2, -0.35])
def test_at_rest_the_accelerometer_gives_the_pitch(fmu_any: Path, pitch: float) -> None:
    exact = record(fmu_any, {"support": True, "theta0": pitch, "noise": False}, n=5)
    assert np.all(exact["acc_x"] == pytest.approx(-P["g"] * math.sin(pitch), abs=1e-12))
    assert np.all(exact["acc_z"] == pytest.approx(P["g"] * math.cos(pitch), abs=1e-12))
    est = np.arctan2(-exact["acc_x"], exact["acc_z"])
    np.testing.assert_allclose(est, pitch, atol=1e-12)
    noisy = record(fmu_any, {"support": True, "theta0": pitch, "seed": 5}, n=400)
    est = np.arctan2(-noisy["acc_x"], noisy["acc_z"])
    assert abs(est.mean() - pitch) < 1e-3 and 1e-3 < est.std() < 1e-2


def test_same_seed_is_bit_identical_other_seed_differs(fmu_any: Path) -> None:
    start = {"theta0": 0.02, "seed": 11}
    a = record(fmu_any, start, n=100, i_ref_left=3.0)
    b = record(fmu_any, start, n=100, i_ref_left=3.0)
    c = record(fmu_any, {**start, "seed": 12}, n=100, i_ref_left=3.0)
    for k in SENSORS:
        assert a[k].tobytes() == b[k].tobytes(), k
    for k in ("acc_x", "acc_z", "gyro_y", "gyro_z", "heading"):
        assert not np.array_equal(a[k], c[k]), k


def test_noise_false_gives_exact_sensors(fmu_any: Path) -> None:
    start = {"theta0": 0.02, "noise": False}
    with Plant(fmu_any, start) as plant:
        plant.set(i_ref_left=5.0, i_ref_right=-2.0)
        for _ in range(60):
            plant.step(0.005)
            s = plant.get_dict()
            assert s["gyro_y"] == s["omega"] and s["gyro_z"] == s["yaw_rate"]
            wrapped = math.atan2(math.sin(s["yaw"]), math.cos(s["yaw"]))
            assert s["heading"] == pytest.approx(wrapped, abs=1e-12)
            # relative wheel angle = (x +- D/2 yaw)/r - (theta - theta0), exactly integrated
            for side, sign in (("left", -1), ("right", 1)):
                phi = (s["x"] + sign * P["D"] / 2 * s["yaw"]) / P["r"] - (s["theta"] - 0.02)
                assert abs(s[f"enc_{side}"] - math.floor(phi * P["enc_cpr"] / (2 * math.pi))) <= 1


def test_noisy_outputs_are_16_bit_codes_with_bias(fmu_any: Path) -> None:
    rec = record(fmu_any, {"support": True, "seed": 2}, n=400)
    for name, rng in (("acc_x", P["acc_range"]), ("gyro_y", P["gyro_range"])):
        codes = rec[name] / (rng / 32768)
        np.testing.assert_allclose(codes, np.round(codes), atol=1e-6)
    # at rest the gyro reads its bias (random walk from gyro_bias0) plus white noise
    assert abs(rec["gyro_y"].mean() - P["gyro_bias0"]) < 1e-3
    assert 0.5 * P["gyro_noise"] < rec["gyro_y"].std() < 2 * P["gyro_noise"]


def test_clamping_at_full_scale(fmu_any: Path) -> None:
    rec = record(fmu_any, {"support": True, "seed": 2, "acc_range": 2.0}, n=5)
    assert np.all(rec["acc_z"] == pytest.approx(32767 * 2.0 / 32768))


def test_compass_is_disturbed_by_the_motor_current(fmu_any: Path) -> None:
    rec = record(fmu_any, {"support": True, "seed": 4}, n=300, i_ref_left=10.0,
                 i_ref_right=-10.0)
    want = P["compass_current_gain"] * 20.0
    assert abs(rec["heading"][50:].mean() - want) < 3 * P["compass_noise"] / math.sqrt(250)


def test_heading_is_wrapped(fmu_any: Path) -> None:
    with Plant(fmu_any, {"noise": False, "b_roll": 0.0, "b_motor": 0.0}) as plant:
        plant.set(i_ref_left=-20.0, i_ref_right=20.0)
        headings, yaws = [], []
        for _ in range(400):
            plant.step(0.005)
            yaw, hd = plant.get("yaw", "heading")
            yaws.append(yaw)
            headings.append(hd)
    assert max(yaws) > math.pi
    assert all(-math.pi < h <= math.pi for h in headings)
