"""The paper's linear cascade PID baseline (section IV, "a cascade PID controller").

Same measurement front end as the ANC (Kalman filter, sliding-window speed). Loops::

    speed (PI):      θ_T = sat(kp_v e0 + ki_v ∫e0, out_max),  e0 = v_T - v̂,
                     the integral term limited to ±i_limit
    attitude (PD):   u = kp (θ̂ - θ_T) + kd ω̂
    steering (P):    u_s = kp_s (ω_T - gyro_z)
    output:          i_L = sat(u - u_s),  i_R = sat(u + u_s)

The integral limit ``speed.i_limit`` (rad) bounds the integral term's contribution to the
target pitch. It is tuned with the gains by ``scorpio tune pid``
(:mod:`scorpio.pipeline.tuning.study`), not set by hand: one 5 kg weight needs 0.039 rad,
two need 0.075 rad (docs/controllers.md), so this value decides claim C4.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from scorpio.controllers.array import CommandArray, MeasurementArray, per_run
from scorpio.controllers.base import Actuation, Command, Measurement
from scorpio.controllers.frontend import SensorFedArray, SensorFedController
from scorpio.controllers.speed import SpeedLoop, SpeedLoopArray
from scorpio.controllers.window import Limit, saturate

PID_TELEMETRY = (
    "theta_hat", "omega_hat", "bias_hat", "v_hat", "yaw_hat", "theta_target", "theta_o",
    "u_att", "u_speed", "u_steer", "u_I", "x_hat",
)


class PID(SensorFedController):
    """Linear cascade: PI speed loop → PD attitude loop, P steering.

    Parameters
    ----------
    params : mapping
        Validated parameters (``data/controllers/pid.toml``).
    """

    name = "pid"
    telemetry_names = PID_TELEMETRY

    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(params)
        a = params["attitude"]
        self.kp, self.kd = a["kp"], a["kd"]
        s = params["speed"]
        self.speed = SpeedLoop(s["kp"], s["ki"], 0.0, out_max=s["out_max"],
                               integral_limit=s["i_limit"], dt=self.dt)
        st = params["steering"]
        self.ks, self.steer_max = st["kp"], st["out_max"]
        self.reset()

    def reset(self) -> None:
        """Every estimator and loop back to its initial state."""
        self.fe.reset()
        self.speed.reset()
        self._tel: tuple[float, ...] = (0.0,) * len(PID_TELEMETRY)

    def step(self, meas: Measurement, cmd: Command) -> Actuation:
        """One controller period."""
        fe = self.fe
        fe.update(meas)
        kf = fe.kf
        th, om, v = kf.theta, kf.omega, fe.vel.v
        if not cmd.balance:
            self.speed.hold(cmd.v_target, v)
            self._tel = (th, om, kf.bias, v, fe.yaw.yaw, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                         fe.vel.x)
            return Actuation(0.0, 0.0)
        tt = self.speed.step(cmd.v_target, v)
        u = self.kp * (th - tt) + self.kd * om
        us = self.ks * (cmd.yaw_rate_target - meas.gyro_z)
        sm = self.steer_max
        us = sm if us > sm else (-sm if us < -sm else us)
        lim = self.i_max
        il, ir = u - us, u + us
        il = lim if il > lim else (-lim if il < -lim else il)
        ir = lim if ir > lim else (-lim if ir < -lim else ir)
        self._tel = (th, om, kf.bias, v, fe.yaw.yaw, tt, 0.0, u, tt, us, self.speed.u_i,
                     fe.vel.x)
        return Actuation(il, ir)

    def telemetry(self) -> tuple[float, ...]:
        """Values in the order of :attr:`telemetry_names`."""
        return self._tel


class PIDArray(SensorFedArray):
    """The array form of :class:`PID`, bit for bit: the linear cascade of N runs, each
    with its own gains (``Cls(params)``, one validated parameter set per run).

    Runs resting on their tracks (``cmd.balance`` False) hold their speed loop and
    output zero current, as the scalar does; the others step it.
    """

    name = "pid"
    telemetry_names = PID_TELEMETRY

    def __init__(self, params: Sequence[Mapping[str, Any]]) -> None:
        super().__init__(params)
        p = self.params
        self.kp, self.kd = per_run(p, "attitude", "kp"), per_run(p, "attitude", "kd")
        self.speed = SpeedLoopArray(per_run(p, "speed", "kp"), per_run(p, "speed", "ki"), 0.0,
                                    0.0, 0.0, 0.0, per_run(p, "speed", "out_max"),
                                    per_run(p, "speed", "i_limit"), self.dt)
        self.ks, self.steer_max = per_run(p, "steering", "kp"), per_run(p, "steering", "out_max")
        self._steer_lim = Limit(self.steer_max)
        # telemetry stored one row per signal (cheap writes), returned transposed
        self._tel = np.zeros((len(PID_TELEMETRY), self.n))
        self.reset()

    def reset(self) -> None:
        """Every estimator and loop of every run back to its initial state."""
        self.fe.reset()
        self.speed.reset()
        self._tel[:] = 0.0

    def step(self, meas: MeasurementArray, cmd: CommandArray) -> tuple[np.ndarray, np.ndarray]:
        """One controller period of every run (:meth:`PID.step`)."""
        fe = self.fe
        fe.update(meas)
        kf = fe.kf
        th, om, v = kf.theta, kf.omega, fe.vel.v
        bal = cmd.balance
        all_bal = bool(bal.all())
        with np.errstate(all="ignore"):
            if not all_bal:
                self.speed.hold(cmd.v_target, v, ~bal)
            tt = self.speed.step(cmd.v_target, v, 1.0, None if all_bal else bal)
            # attitude (PD) and steering (P), the scalar's operations
            u = self.kp * (th - tt) + self.kd * om
            us = saturate(self.ks * (cmd.yaw_rate_target - meas.gyro_z), self._steer_lim)
            il = saturate(u - us, self._i_lim)
            ir = saturate(u + us, self._i_lim)
        tel = self._tel
        for j, value in enumerate((th, om, kf.bias, v, fe.yaw.yaw)):
            tel[j] = value
        for j, value in ((5, tt), (7, u), (8, tt), (9, us), (10, self.speed.u_i)):
            tel[j] = value if all_bal else np.where(bal, value, 0.0)
        tel[11] = fe.vel.x
        if not all_bal:
            il, ir = np.where(bal, il, 0.0), np.where(bal, ir, 0.0)
        return il, ir

    def telemetry(self) -> np.ndarray:
        """Each run's telemetry, shape (n, len(telemetry_names)) (a view: copy to keep)."""
        return self._tel.T
