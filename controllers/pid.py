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

from collections.abc import Mapping
from typing import Any

from scorpio.controllers.base import Actuation, Command, Measurement
from scorpio.controllers.frontend import SensorFedController
from scorpio.controllers.speed import SpeedLoop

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
