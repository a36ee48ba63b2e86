"""The plant's physics, through the real FMUs: energy, fall, payload, limits, reference
integration, and the analytic linearization of fmu/linear.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from scorpio.fmu import reference
from scorpio.fmu.driver import Plant
from scorpio.fmu.linear import body_properties, linearize
from scorpio.fmu.variables import default_parameters

P = default_parameters()


def energy(p: dict, s: dict, payload=(0.0, 0.0, 0.0)) -> float:
    """Kinetic + potential energy of the planar robot (J), from the truth outputs."""
    b = body_properties(p, *payload)
    Kx = 2 * p["m"] + b.M + 2 * p["J_W"] / p["r"] ** 2
    Kth = b.J_p + b.M * b.L**2
    phi = s["theta"] + b.alpha
    return (0.5 * Kx * s["v"] ** 2 + b.M * b.L * math.cos(phi) * s["v"] * s["omega"]
            + 0.5 * Kth * s["omega"] ** 2 + b.M * p["g"] * b.L * math.cos(phi))


def test_fmpy_simulate_fmi2_equals_fmi3(fmu2: Path, fmu3: Path) -> None:
    """fmpy's own simulate_fmu runs both; with noise on and inputs, results are identical."""
    kw = dict(start_values={"theta0": 0.02, "seed": 3, "i_ref_left": 2.0, "payload_mass": 5.0,
                            "payload_x": 0.1}, stop_time=0.5, output_interval=0.005)
    r2, r3 = simulate_fmu(str(fmu2), **kw), simulate_fmu(str(fmu3), **kw)
    assert len(r2) == len(r3) == 101
    for name in r2.dtype.names:
        assert np.array_equal(r2[name].astype(float), r3[name].astype(float)), name


def test_energy_is_conserved_without_friction_or_current(fmu_any: Path) -> None:
    """Frictions 0, zero current: E = T + V stays constant to 1e-9 of M g L over a fall
    from 0.3 rad to about 1.3 rad in 0.625 s (RK4, 1 ms sub-steps)."""
    pars = {"b_motor": 0.0, "b_roll": 0.0, "theta0": 0.3, "theta_fall": math.pi / 2,
            "noise": False}
    p = {**P, **pars}
    with Plant(fmu_any, pars) as plant:
        e0 = energy(p, plant.get_dict())
        worst = 0.0
        for _ in range(125):
            plant.step(0.005)
            s = plant.get_dict()
            assert s["i_left"] == 0.0 and s["i_right"] == 0.0
            worst = max(worst, abs(energy(p, s) - e0))
        assert 1.0 < s["theta"] < 1.5 and not s["fallen"]
    scale = p["M"] * p["g"] * p["L"]
    assert worst < 1e-9 * scale


def test_uncontrolled_robot_falls_forward_and_freezes(fmu_any: Path) -> None:
    with Plant(fmu_any, {"theta0": 0.05, "noise": False}) as plant:
        t_fall = None
        for _ in range(300):
            plant.step(0.005)
            if plant.get("fallen")[0] and t_fall is None:
                t_fall = plant.t
                frozen = plant.get_dict()
        assert t_fall is not None and 0.5 < t_fall < 1.5
        assert frozen["theta"] == pytest.approx(P["theta_fall"])  # forward, clamped
        end = plant.get_dict()
        assert end["fallen"] and end["theta"] == frozen["theta"] and end["x"] == frozen["x"]
        assert end["v"] == 0.0 and end["omega"] == 0.0


@pytest.mark.parametrize("payload", [(5.0, 0.3, 0.5), (20.0, -0.2, 0.1), (5.0, 0.0, 0.9)])
def test_payload_moves_the_balance_pitch(fmu_any: Path, payload) -> None:
    """theta_eq = -atan2(c_x, c_z) (body_properties); released there, the body stays put."""
    want = body_properties(P, *payload).theta_eq
    mass, px, pz = payload
    start = {"payload_mass": mass, "payload_x": px, "payload_z": pz, "theta0": want,
             "noise": False}
    with Plant(fmu_any, start) as plant:
        assert plant.get("theta_eq")[0] == pytest.approx(want, abs=1e-15)
        for _ in range(100):
            plant.step(0.005)
        s = plant.get_dict()
    assert abs(s["theta"] - want) < 1e-9 and abs(s["x"]) < 1e-9
    # and the IMU at that balance point reads the zero-offset angle theta^o = theta_eq
    assert math.atan2(-s["acc_x"], s["acc_z"]) == pytest.approx(want, abs=1e-9)


def test_current_and_voltage_limits_hold(fmu_any: Path) -> None:
    """|i| <= I_max always; |r_a i + K_e w_rel| <= U_bus always, and both limits bind."""
    imax, ubus = P["I_max"], P["U_bus"]
    start = {"noise": False, "theta_fall": math.pi / 2, "support": True,
             "i_ref_left": 1e4, "i_ref_right": 1e4}
    with Plant(fmu_any, start) as plant:
        for _ in range(10):
            plant.step(0.005)
        i, u = plant.get("i_left", "u_left")
        assert i == pytest.approx(imax, abs=1e-9) and abs(u) <= ubus  # current limit binds
        plant.set(support=False)
        u_seen = []
        for _ in range(200):
            plant.step(0.005)
            s = plant.get_dict()
            for side in ("left", "right"):
                assert abs(s[f"i_{side}"]) <= imax + 1e-12
                assert abs(s[f"u_{side}"]) <= ubus * (1 + 1e-12)
            u_seen.append(abs(s["u_left"]))
    assert max(u_seen) == pytest.approx(ubus, rel=1e-9)  # the voltage limit was reached


def test_support_holds_the_body_and_release_starts_from_rest(fmu_any: Path) -> None:
    start = {"noise": False, "support": True, "theta0": -0.15, "i_ref_left": 5.0}
    with Plant(fmu_any, start) as plant:
        for _ in range(20):
            plant.step(0.005)
        s = plant.get_dict()
        assert (s["x"], s["v"], s["theta"], s["omega"]) == (0.0, 0.0, -0.15, 0.0)
        assert s["enc_left"] == 0 and s["i_left"] == pytest.approx(5.0, rel=1e-6)
        plant.set(support=False, i_ref_left=0.0)
        plant.step(0.005)
        s = plant.get_dict()
        assert s["theta"] != -0.15 and abs(s["v"]) < 0.05


def test_scipy_reference_reproduces_x_and_theta(fmu_any: Path) -> None:
    """The FMU's own currents drive an independent DOP853 integration of the equations.

    The sampled currents are interpolated linearly between communication points (0.5 ms);
    that interpolation is the only difference and is O(h^2): x and theta agree to 2e-4 of
    their range (measured: 7e-5 at 0.5 ms, 1.8e-5 at 0.25 ms).
    """
    h = 0.0005
    n = 1200
    payload = (5.0, 0.2, 0.4)
    start = {"noise": False, "theta0": 0.01, "payload_mass": payload[0],
             "payload_x": payload[1], "payload_z": payload[2], "F_push": 20.0}
    t = np.arange(n + 1) * h
    rows = []
    with Plant(fmu_any, start) as plant:
        rows.append(plant.get("x", "theta", "i_left", "i_right"))
        for k in range(n):
            tk = k * h
            plant.set(i_ref_left=8.0 * math.sin(2 * math.pi * 2 * tk),
                      i_ref_right=6.0 * math.sin(2 * math.pi * 1.5 * tk))
            plant.step(h)
            rows.append(plant.get("x", "theta", "i_left", "i_right"))
    x, th, il, ir = np.array(rows).T
    ref = reference.simulate(t, lambda s: (np.interp(s, t, il), np.interp(s, t, ir)),
                             theta0=0.01, F_push=20.0, payload=payload)
    assert np.ptp(th) > 0.05 and np.ptp(x) > 0.02  # something happened
    assert np.abs(x - ref["x"]).max() < 2e-4 * np.ptp(x)
    assert np.abs(th - ref["theta"]).max() < 2e-4 * np.ptp(th)


@pytest.mark.parametrize("payload", [(0.0, 0.0, 0.0), (20.0, 0.1, 0.4)])
def test_finite_differences_match_the_analytic_linearization(fmu_any: Path, payload) -> None:
    """Derivatives of (v, omega, yaw_rate) measured on the FMU by short steps from saved
    FMU states (Richardson-extrapolated differences, currents held), fitted over small
    random trajectories, equal linear.py's A and B (current inputs)."""
    A, B = linearize(inputs="current", payload_mass=payload[0], payload_x=payload[1],
                     payload_z=payload[2])
    th_eq = body_properties(P, *payload).theta_eq
    start = {"noise": False, "theta0": th_eq, "payload_mass": payload[0],
             "payload_x": payload[1], "payload_z": payload[2]}
    rng = np.random.default_rng(1)
    names = ("v", "theta", "omega", "yaw_rate", "i_left", "i_right")
    X, Y = [], []
    d = 1e-5
    with Plant(fmu_any, start) as plant:
        for k in range(60):
            if k % 5 == 0:
                plant.set(i_ref_left=float(rng.uniform(-1, 1)),
                          i_ref_right=float(rng.uniform(-1, 1)))
            plant.step(0.004)
            s = dict(zip(names, plant.get(*names), strict=True))
            saved, t_saved = plant.get_state(), plant.t
            refs = plant.get("i_ref_left", "i_ref_right")
            diffs = []
            for hh in (d, 2 * d):
                plant.set_state(saved, t_saved)  # restores the inputs too
                plant.set(i_ref_left=s["i_left"], i_ref_right=s["i_right"])  # di/dt = 0
                plant.step(hh)
                new = dict(zip(names, plant.get(*names), strict=True))
                diffs.append([(new[n] - s[n]) / hh for n in ("v", "omega", "yaw_rate")])
            plant.set_state(saved, t_saved)
            plant.free_state(saved)
            assert plant.get("i_ref_left", "i_ref_right") == refs
            X.append([s["v"], s["theta"] - th_eq, s["omega"], s["yaw_rate"], s["i_left"],
                      s["i_right"], 1.0])
            Y.append(2 * np.array(diffs[0]) - np.array(diffs[1]))
    coef, *_ = np.linalg.lstsq(np.array(X), np.array(Y), rcond=None)
    fit = coef.T  # rows: v', omega', yaw_rate'; columns: v, theta, omega, yaw_rate, iL, iR, 1
    want = np.array([
        [A[1, 1], A[1, 2], A[1, 3], A[1, 5], B[1, 0], B[1, 1], 0.0],
        [A[3, 1], A[3, 2], A[3, 3], A[3, 5], B[3, 0], B[3, 1], 0.0],
        [A[5, 1], A[5, 2], A[5, 3], A[5, 5], B[5, 0], B[5, 1], 0.0],
    ])
    scale = np.abs(want).max(axis=1, keepdims=True)
    assert np.all(np.abs(fit - want) <= 1e-4 * scale), (fit, want)
