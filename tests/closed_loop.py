"""Minimal closed-loop helpers for the controller tests and tuning.

:func:`run` steps a plant and a controller together every 5 ms: it reads the sensor
outputs into a :class:`Measurement`, steps the controller, sets the two current
set-points, advances the plant and records the truth. Two plants share one interface:

- :class:`scorpio.controllers.cosim.FmuPlant` — the REAL plant FMU through fmpy
  (``scorpio.fmu.build.fmu_path``); every closed-loop test uses it;
- :class:`PyPlant` — a Python transcription of DESIGN.md §3 (same equations as
  ``fmu/linear.py``'s docstring, RK4), used only to develop and tune the controllers
  before the FMU existed. It is not a reference for anything.
"""

from __future__ import annotations

import math
import random

from scorpio.controllers.base import Measurement
from scorpio.controllers.cosim import FmuPlant, ScenarioEvents, fmu_available, run
from scorpio.fmu.linear import body_properties
from scorpio.fmu.variables import default_parameters

__all__ = ["FmuPlant", "PyPlant", "ScenarioEvents", "fmu_available", "fmu_plant", "run",
           "run_scenario", "simulate", "synthetic_measurement"]


class PyPlant:
    """Python model of the plant (DESIGN.md §3), for development only.

    Same inputs/outputs as the FMU (names of ``fmu/variables.toml``).
    """

    def __init__(self, seed: int = 0, noise: bool = True, **params: float) -> None:
        p = dict(default_parameters())
        p.update(params)
        self.p = p
        self.noise = noise and bool(p["noise"])
        self.rng = random.Random(seed)
        self.inputs = {"i_ref_left": 0.0, "i_ref_right": 0.0, "F_push": 0.0,
                       "payload_mass": 0.0, "payload_x": 0.0, "payload_z": 0.0,
                       "support": False}
        th0 = p["theta0"]
        # x, v, th, om, yaw, yawd, iL, iR
        self.s = [0.0, 0.0, th0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.t = 0.0
        self.bias_y = p["gyro_bias0"]
        self.bias_z = p["gyro_bias0"]
        self.fallen = False
        self.acc = (0.0, 0.0)
        self.out: dict[str, float] = {}
        self._sense()

    def set(self, name: str, value: float) -> None:
        self.inputs[name] = value

    def _deriv(self, s: list[float]) -> tuple[list[float], float, float]:
        p = self.p
        inp = self.inputs
        x, v, th, om, yaw, yawd, il, ir = s
        body = body_properties(p, inp["payload_mass"], inp["payload_x"], inp["payload_z"])
        M, L, Jp, al = body.M, body.L, body.J_p, body.alpha
        m, r, D, JW, g = p["m"], p["r"], p["D"], p["J_W"], p["g"]
        Km, Ke, ra, U, Imax = p["K_m"], p["K_e"], p["r_a"], p["U_bus"], p["I_max"]
        bm, br, tau_i = p["b_motor"], p["b_roll"], p["tau_i"]
        vl, vr = v - 0.5 * D * yawd, v + 0.5 * D * yawd
        wl, wr = vl / r - om, vr / r - om
        di = []
        for iref, i, w in ((inp["i_ref_left"], il, wl), (inp["i_ref_right"], ir, wr)):
            lo = max(-Imax, (-U - Ke * w) / ra)
            hi = min(Imax, (U - Ke * w) / ra)
            i_set = min(max(iref, lo), hi)
            di.append((i_set - i) / tau_i)
        tl = Km * il - bm * wl
        tr = Km * ir - bm * wr
        tau = tl + tr
        F = inp["F_push"]
        phi = th + al
        Kx = 2 * m + M + 2 * JW / r**2
        Kth = Jp + M * L**2
        c, sn = math.cos(phi), math.sin(phi)
        a11, a12, a22 = Kx, M * L * c, Kth
        b1 = tau / r - br * v + F + M * L * sn * om * om
        b2 = -tau + M * g * L * sn + F * p["h_F"] * math.cos(th)
        det = a11 * a22 - a12 * a12
        vd = (a22 * b1 - a12 * b2) / det
        omd = (a11 * b2 - a12 * b1) / det
        if inp["support"] or self.fallen:
            vd = omd = 0.0
        Jyaw = p["J_delta"] + D * D * (m + JW / r**2) / 2
        yawdd = ((tr - tl) * D / (2 * r) - br * D * D / 4 * yawd) / Jyaw
        return [v, vd, om, omd, yawd, yawdd, di[0], di[1]], vd, omd

    def do_step(self, h: float) -> None:
        n = max(1, math.ceil(h / 0.001 - 1e-9))
        dt = h / n
        if self.inputs["support"]:
            self.s[1] = self.s[3] = 0.0
            self.s[2] = self.p["theta0"]
        for _ in range(n):
            s = self.s
            k1, _, _ = self._deriv(s)
            k2, _, _ = self._deriv([a + 0.5 * dt * b for a, b in zip(s, k1, strict=True)])
            k3, _, _ = self._deriv([a + 0.5 * dt * b for a, b in zip(s, k2, strict=True)])
            k4, _, _ = self._deriv([a + dt * b for a, b in zip(s, k3, strict=True)])
            self.s = [a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)]
            if self.noise:
                rw = self.p["gyro_bias_rw"] * math.sqrt(dt)
                self.bias_y += rw * self.rng.gauss(0, 1)
                self.bias_z += rw * self.rng.gauss(0, 1)
            if abs(self.s[2]) >= self.p["theta_fall"]:
                self.fallen = True
                self.s[1] = self.s[3] = 0.0
        self.t += h
        self._sense()

    def _sense(self) -> None:
        p = self.p
        x, v, th, om, yaw, yawd, il, ir = self.s
        _, vd, omd = self._deriv(self.s)
        hi = p["h_imu"]
        g = p["g"]
        axp = vd + hi * (math.cos(th) * omd - math.sin(th) * om * om)
        azp = hi * (-math.sin(th) * omd - math.cos(th) * om * om)
        ax = axp * math.cos(th) - (azp + g) * math.sin(th)
        az = axp * math.sin(th) + (azp + g) * math.cos(th)
        gy, gz, hd = om, yawd, yaw
        if self.noise:
            G = self.rng.gauss
            ax += p["acc_noise"] * G(0, 1)
            az += p["acc_noise"] * G(0, 1)
            gy += self.bias_y + p["gyro_noise"] * G(0, 1)
            gz += self.bias_z + p["gyro_noise"] * G(0, 1)
            hd += p["compass_noise"] * G(0, 1) + p["compass_current_gain"] * (abs(il) + abs(ir))
        r, D, cpr = p["r"], p["D"], p["enc_cpr"]
        k = cpr / (2 * math.pi)
        enc_l = math.floor(((x - 0.5 * D * yaw) / r - th) * k)
        enc_r = math.floor(((x + 0.5 * D * yaw) / r - th) * k)
        body = body_properties(p, self.inputs["payload_mass"], self.inputs["payload_x"],
                               self.inputs["payload_z"])
        self.out = {"x": x, "v": v, "theta": th, "omega": om, "yaw": yaw, "yaw_rate": yawd,
                    "i_left": il, "i_right": ir, "theta_eq": body.theta_eq,
                    "fallen": self.fallen, "acc_x": ax, "acc_z": az, "gyro_y": gy,
                    "gyro_z": gz, "enc_left": enc_l, "enc_right": enc_r, "heading": hd}

    def get(self, name: str) -> float:
        return self.out[name]

    def close(self) -> None:
        pass


def fmu_plant(**parameters: float) -> FmuPlant:
    """The real plant FMU with ``parameters`` set (a build failure fails the test)."""
    return FmuPlant(parameters)


def simulate(controller, t_end: float, events: ScenarioEvents | None = None,
             **parameters: float) -> dict:
    """Run ``controller`` against the real FMU."""
    plant = fmu_plant(**parameters)
    try:
        return run(controller, plant, t_end, events)
    finally:
        plant.close()


def synthetic_measurement(t: float = 0.0, theta: float = 0.0, gyro: float = 0.0,
                          enc: int = 0) -> Measurement:
    """A measurement of a robot at rest at pitch ``theta`` (no plant needed)."""
    g = 9.81
    return Measurement(t, -g * math.sin(theta), g * math.cos(theta), gyro, 0.0, enc, enc, 0.0)


def run_scenario(scenario: str, controller, seed: int = 0) -> dict:
    """Run a shipped scenario file through the pipeline's runner."""
    from scorpio.pipeline.runner import simulate as pipeline_simulate

    res = pipeline_simulate(scenario, controller, seed=seed, logs="none", compute=False)
    ts = res.timeseries
    return {c: ts[c].to_numpy() for c in ts.columns}
