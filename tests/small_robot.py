"""A small acceleration-commanded balancing robot, simulated for the tests (issue 25): the
reduced model of ``pipeline/identify/axle.py`` (the pendulum on an accelerating axle) with
known parameters, balanced by an LQR on its true state with a PRBS speed reference for
excitation, its log written as a small robot writes one — 500 Hz, headerless,
whitespace-separated, angles in degrees, the accelerometer as an angle, step counts.

Test-only: the truth is returned to the test, never written into the log. Same seed,
same bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The robot (SI): body 0.9 kg, 8 cm to its CoG, wheels of 4 cm radius; the drive
#: follows its acceleration command with gain 0.95 and a 30 ms lag; the IMU mounted
#: 6 cm above the axle, 20 mrad forward.
TRUTH = {"M": 0.9, "m": 0.04, "r": 0.04, "J_W": 3.2e-5, "h_imu": 0.06, "g": 9.81,
         "L": 0.08, "J_p": 0.003, "input_gain": 0.95, "input_lag": 0.03,
         "imu_pitch_offset": 0.02}
#: What the user knows of the robot (weighed, measured): ``--known``.
KNOWN = {k: TRUTH[k] for k in ("M", "m", "r", "J_W", "h_imu", "g")}
RATE_HZ = 500
#: The excitation: a PRBS wheel-speed reference of ±SPEED rad/s (relative to the body) on
#: a 0.6 s clock, ramped at RAMP rad/s² (inf: steps). Steps of ±1 rad/s keep the
#: wheels' acceleration gentle enough for the accelerometer's angle (a 0.4° RMS pitch
#: estimate) and move the pitch enough for J_p.
SPEED, RAMP = 1.0, math.inf
CPR = 3200  # 200 steps x 16 microsteps
GYRO_BIAS = 0.01  # rad/s
GYRO_NOISE = math.radians(0.15)  # rad/s per sample
ACC_NOISE = math.radians(0.6)  # rad per sample

#: The map of the headerless log (docs/logs_reading.md): fields by position, degrees.
MAP = '''
[map]
name = "small_robot"
source = "csv"
separator = " "
comment = "#"
columns = ["t", "rate", "acc_angle", "pitch_est", "steps_l", "steps_r", "acc_cmd"]

[channels.gyro_y]
column = "rate"
unit = "deg/s"

[channels.acc_pitch]
expr = "radians(acc_angle)"

[channels.ref_pitch]
column = "pitch_est"
unit = "deg"

[channels.enc_left]
column = "steps_l"
unit = "counts"

[channels.enc_right]
column = "steps_r"
unit = "counts"

[channels.wheel_acceleration_cmd]
column = "acc_cmd"
unit = "deg/s^2"
'''
#: ``--known`` of the identification (the robot's weighed masses and measured sizes).
KNOWN_ARG = ",".join(f"{k}={v!r}" for k, v in KNOWN.items()) + f",enc_cpr={CPR}"


@dataclass
class Recording:
    """The simulated robot: truth at each sample (rad, rad/s) and what the log holds."""

    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    phi: np.ndarray
    cmd: np.ndarray
    acc_pitch: np.ndarray
    gyro: np.ndarray
    kind: str = "wheel_acceleration"


def _deriv(p: dict, s: np.ndarray, u: float, kind: str = "wheel_acceleration"
           ) -> np.ndarray:
    """State ``[φ, φ̇, a, θ, ω]`` derivative (axle.py's equation, written out again here so
    that the generator is not the identifier's own integrator)."""
    M, L, r, g = p["M"], p["L"], p["r"], p["g"]
    ML = M * L
    Kx = 2 * p["m"] + M + 2 * p["J_W"] / r**2
    Kth = p["J_p"] + M * L**2
    _, pd, a, th, om = s
    if kind == "wheel_velocity":  # the speed loop: φ̈ = (K u − φ̇)/τ, the state a unused
        a = (p["input_gain"] * u - pd) / p["input_lag"]
    c = ML * math.cos(th)
    D = Kth + 2 * r * c + r * r * Kx
    od = (ML * (g + r * om * om) * math.sin(th) - r * (r * Kx + c) * a) / D
    da = 0.0 if kind == "wheel_velocity" else (p["input_gain"] * u - a) / p["input_lag"]
    return np.array([pd, a, da, om, od])


def _lqr(p: dict, kind: str = "wheel_acceleration") -> np.ndarray:
    """State feedback of the linearised robot (LQR), the command ``u = −K (s − s_ref)``."""
    from scipy.linalg import solve_continuous_are

    M, L, r, g = p["M"], p["L"], p["r"], p["g"]
    ML = M * L
    Kx = 2 * p["m"] + M + 2 * p["J_W"] / r**2
    D = p["J_p"] + M * L**2 + 2 * r * ML + r * r * Kx
    tau = p["input_lag"]
    A = np.zeros((5, 5))
    A[0, 1] = A[1, 2] = A[3, 4] = 1.0
    A[2, 2] = -1.0 / tau
    A[4, 3] = ML * g / D
    A[4, 2] = -r * (r * Kx + ML) / D
    B = np.zeros((5, 1))
    B[2, 0] = p["input_gain"] / tau
    if kind == "wheel_velocity":  # φ̈ = (K u − φ̇)/τ; the state a is not driven
        A[1, 2], A[1, 1], A[4, 2] = 0.0, -1.0 / tau, 0.0
        A[4, 1] = r * (r * Kx + ML) / D / tau
        B[:, 0] = 0.0
        B[1, 0] = p["input_gain"] / tau
        B[4, 0] = -r * (r * Kx + ML) / D * p["input_gain"] / tau
    Q = np.diag([1.0, 1.0, 1e-4, 100.0, 1.0])
    # a speed command reaches the wheels through the lag: a cheaper one makes the loop
    # faster than a 200 Hz sample can hold (a pole at -3300/s)
    R = np.array([[1e-2 if kind == "wheel_velocity" else 1e-4]])
    P = solve_continuous_are(A, B, Q, R)
    return (np.linalg.solve(R, B.T @ P)).ravel()


def simulate(duration_s: float = 12.0, seed: int = 25, truth: dict | None = None,
             kind: str = "wheel_acceleration", rate_hz: int = RATE_HZ,
             speed: float = SPEED) -> Recording:
    """The robot balancing for ``duration_s`` with a PRBS wheel-speed reference
    (``speed``, :data:`RAMP`), its command updated every sample (``rate_hz``), RK4
    with 4 sub-steps per sample. ``kind``: the drive takes an acceleration command
    (rad/s²) or a speed command (rad/s)."""
    p = dict(TRUTH if truth is None else truth)
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_hz))
    h = 1.0 / rate_hz
    K = _lqr(p, kind)
    s = np.array([0.0, 0.0, 0.0, 0.01, 0.0])
    out = np.empty((n, 5))
    cmd = np.empty(n)
    clock = int(0.6 * rate_hz)
    target = ref_speed = 0.0
    for k in range(n):
        out[k] = s
        if k % clock == 0:
            target = speed * float(rng.choice([-1.0, 1.0]))
        # a ramp, not a step: a step's wheel acceleration (20 m/s² at the wheels) would
        # swamp the accelerometer's angle, as a real robot's gentle command does not
        ref_speed += float(np.clip(target - ref_speed, -RAMP * h, RAMP * h))
        ref = np.array([s[0], ref_speed, 0.0, 0.0, 0.0])  # track a wheel speed, not a place
        u = float(-K @ (s - ref))
        cmd[k] = u
        for _ in range(4):
            hh = h / 4
            k1 = _deriv(p, s, u, kind)
            k2 = _deriv(p, s + 0.5 * hh * k1, u, kind)
            k3 = _deriv(p, s + 0.5 * hh * k2, u, kind)
            k4 = _deriv(p, s + hh * k3, u, kind)
            s = s + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    phi, pd, a, th, om = out.T
    if kind == "wheel_velocity":
        a = (p["input_gain"] * cmd - pd) / p["input_lag"]
    # the accelerometer's angle: atan2(-a_x, a_z) of the specific force at the IMU,
    # turned by its mounting offset (axle.py's sensor equations)
    Mv, L, r, g, hi = p["M"], p["L"], p["r"], p["g"], p["h_imu"]
    ML = Mv * L
    Kx = 2 * p["m"] + Mv + 2 * p["J_W"] / r**2
    c = ML * np.cos(th)
    D = p["J_p"] + Mv * L**2 + 2 * r * c + r * r * Kx
    od = (ML * (g + r * om * om) * np.sin(th) - r * (r * Kx + c) * a) / D
    vd = r * (a + od)
    ax = vd * np.cos(th) + hi * od - g * np.sin(th)
    az = vd * np.sin(th) - hi * om * om + g * np.cos(th)
    b = p["imu_pitch_offset"]
    axm, azm = ax * math.cos(b) - az * math.sin(b), ax * math.sin(b) + az * math.cos(b)
    acc_pitch = np.arctan2(-axm, azm) + rng.normal(0, ACC_NOISE, n)
    gyro = om + GYRO_BIAS + rng.normal(0, GYRO_NOISE, n)
    return Recording(np.arange(n) * h, th, om, phi, cmd, acc_pitch, gyro, kind)


def write_log(rec: Recording, path: Path, flip_gyro: bool = False) -> Path:
    """The robot's log: ``t rate acc_angle pitch_est steps_l steps_r acc_cmd`` (s, deg/s,
    deg, deg, counts, counts, deg/s² — deg/s for a speed command), headerless,
    space-separated, a comment line first.
    ``flip_gyro``: the gyro's sign wrong (an axis mounted the other way)."""
    steps = np.floor(rec.phi * CPR / (2 * math.pi))
    est = rec.theta  # the robot's onboard estimate (its own filter), as a reference
    gyro = -rec.gyro if flip_gyro else rec.gyro
    cols = np.column_stack([rec.t, np.degrees(gyro), np.degrees(rec.acc_pitch),
                            np.degrees(est), steps, steps, np.degrees(rec.cmd)])
    lines = ["# small robot, firmware 1.2, 500 Hz"]
    lines += [f"{r[0]:.4f} {r[1]:.4f} {r[2]:.4f} {r[3]:.4f} {r[4]:.0f} {r[5]:.0f} {r[6]:.3f}"
              for r in cols]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_map(path: Path, kind: str = "wheel_acceleration") -> Path:
    """The log's signal map (:data:`MAP`; a speed command: ``wheel_velocity_cmd`` in
    deg/s)."""
    text = MAP if kind == "wheel_acceleration" else MAP.replace(
        "wheel_acceleration_cmd", "wheel_velocity_cmd").replace("deg/s^2", "deg/s")
    path.write_text(text)
    return path
