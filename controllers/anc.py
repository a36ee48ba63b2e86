"""The adaptive nonlinear controller (ANC), composed as the paper's Fig. 3.

Per tick (5 ms)::

    front end:   θ̂, ω̂, b̂ (Kalman, eqs. 13–19);  v̂ (encoders + ω̂, sliding window);
                 ŷaw (gyro + compass)
    adaptive:    k_v = k_v0 sech(ω1 (θ̂ - θ_o)),  k_B = min(k_B0 cosh(ω2 v̂), k_B,max)
    speed loop:  u_v = k_v · Σ k_i e_i cosh(w_i e_i)          (eqs. 24–25, signed form)
    CoG:         θ_o from the speed integral u_I and θ̂        (eqs. 29–30)
    attitude:    u0 = k_B [k1 fal(θ̂ - θ_o - u_v) + k2 fal(ω̂)] (eqs. 20–21)
    ESO:         z ← eq. 22 fed θ̂ and the saturated command;  u_b = u0 - z3/b (eq. 23)
    steering:    u_s = k_δ wrap(δ_hold - ŷaw) + k_r (ω_T - ŷaw_rate), k_δ per eq. 28
    output:      i_L = sat(u_b - u_s),  i_R = sat(u_b + u_s)

Ablations (parameters): ``eso.enabled``, ``adaptive.enabled``, ``cog.enabled``,
``attitude.nonlinear``.

While ``cmd.balance`` is False (resting on the tracks) the output is zero, the
estimators run, the speed integral, the CoG compensator and the disturbance estimate are
held at their initial values and the ESO's z1, z2 follow θ̂, ω̂ — so the first balancing
tick starts from the measured state with no stored error.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from scorpio.controllers.adaptive import AdaptiveRegulator, AdaptiveRegulatorArray
from scorpio.controllers.array import CommandArray, MeasurementArray, per_run, shared
from scorpio.controllers.base import Actuation, Command, Measurement
from scorpio.controllers.cog import CoGCompensator, CoGCompensatorArray
from scorpio.controllers.eso import ESO, ESOArray
from scorpio.controllers.fal import AttitudeLaw, AttitudeLawArray
from scorpio.controllers.frontend import SensorFedArray, SensorFedController
from scorpio.controllers.speed import SpeedLoop, SpeedLoopArray
from scorpio.controllers.steering import SteeringLoop, SteeringLoopArray
from scorpio.controllers.window import Limit, saturate

ANC_TELEMETRY = (
    "theta_hat", "omega_hat", "bias_hat", "v_hat", "yaw_hat", "theta_target", "theta_o",
    "u_att", "u_speed", "u_steer", "z1", "z2", "z3", "k_v", "k_B", "u_I", "u0", "u_eso",
    "theta_c", "cog_h", "k_delta", "x_hat",
)


class ANC(SensorFedController):
    """The paper's adaptive nonlinear controller.

    Parameters
    ----------
    params : mapping
        Validated parameters (see :data:`scorpio.controllers.params.ANC_SCHEMA` and
        ``data/controllers/anc.toml``).

    Notes
    -----
    Telemetry (:attr:`telemetry_names`): ``theta_target`` is the attitude loop's full
    reference ``θ_o + u_speed`` (rad); ``u_speed`` the speed loop's output (rad);
    ``u_att`` the attitude output ``u_b`` (A, common mode); ``u_steer`` the differential
    current (A); ``z1..z3`` the ESO state (rad, rad/s, rad/s²); ``k_v``, ``k_B`` the
    scheduled factors; ``u_I`` the speed integral's contribution (rad); ``u0`` the fal
    law's output after ``k_B`` (A); ``u_eso`` the compensation ``-z3/b`` (A);
    ``theta_c`` the CoG compensator's unfiltered angle (rad), ``cog_h`` its convergence
    factor; ``k_delta`` the heading gain (A/rad); ``x_hat`` the travelled distance (m).
    """

    name = "anc"
    telemetry_names = ANC_TELEMETRY

    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(params)
        a = params["attitude"]
        self.att = AttitudeLaw(a["k1"], a["k2"], a["lambda1"], a["lambda2"], a["h1"], a["h2"],
                               nonlinear=a["nonlinear"])
        e = params["eso"]
        self.eso_on = e["enabled"]
        self.eso = ESO(e["b"], e["beta01"], e["beta02"], e["beta03"], e["lambda1"],
                       e["lambda2"], e["delta"], h=self.dt, z3_max=e["z3_max"])
        s = params["speed"]
        self.speed = SpeedLoop(s["k0"], s["k1"], s["k2"], s["w0"], s["w1"], s["w2"],
                               out_max=s["out_max"], integral_limit=s["out_max"] / 3.0,
                               dt=self.dt)
        st = params["steering"]
        self.steer = SteeringLoop(st["k0"], st["k_rate"], st["out_max"])
        ad = params["adaptive"]
        self.adapt = AdaptiveRegulator(ad["kv0"], ad["kB0"], ad["kB_max"], ad["theta_max"],
                                       ad["omega2"], enabled=ad["enabled"])
        c = params["cog"]
        self.cog = CoGCompensator(c["window"], c["d0"], c["mu"], c["h_max"], c["c0"],
                                  c["threshold"], c["theta_o0"], c["theta_max"],
                                  enabled=c["enabled"])
        self.reset_on_rest = bool(c.get("reset_on_rest", True))
        self.reset()

    def reset(self) -> None:
        """Every estimator, loop and observer back to its initial state."""
        self.fe.reset()
        self.eso.reset()
        self.speed.reset()
        self.steer.reset()
        self.adapt.reset()
        self.cog.reset()
        self._u_applied = 0.0
        self._was_balancing = False
        self.theta_target = self.cog.theta_o
        self.u_att = self.u0 = self.u_eso = self.u_steer = 0.0
        self._tel: tuple[float, ...] = (0.0,) * len(ANC_TELEMETRY)

    def step(self, meas: Measurement, cmd: Command) -> Actuation:
        """One controller period: measurement and command in, current set-points out."""
        fe = self.fe
        fe.update(meas)
        kf = fe.kf
        th, om = kf.theta, kf.omega
        v = fe.vel.v
        yaw = fe.yaw
        speed, cog, eso = self.speed, self.cog, self.eso
        vt, wt = cmd.v_target, cmd.yaw_rate_target
        if not cmd.balance:
            # resting on the tracks: estimators only, loops held at their start
            speed.hold(vt, v)
            eso.reset(th, om, 0.0)
            self.steer.reset(yaw.yaw)
            if self._was_balancing and self.reset_on_rest:
                cog.reset()
            self._was_balancing = False
            self._u_applied = 0.0
            self.u_att = self.u0 = self.u_eso = self.u_steer = 0.0
            self.theta_target = cog.theta_o
            self._record(th, om, kf.bias, v, yaw.yaw, 0.0)
            return Actuation(0.0, 0.0)
        self._was_balancing = True
        theta_o = cog.theta_o
        k_v, k_B = self.adapt.update(th - theta_o, v)
        u_v = speed.step(vt, v, k_v)
        command_active = (vt != 0.0) or (wt != 0.0)
        cog.update(speed.u_i, th, command_active)
        ref = theta_o + u_v
        self.theta_target = ref
        u0 = k_B * self.att.step(th - ref, om)
        self.u0 = u0
        if self.eso_on:
            eso.update(th, self._u_applied)
            u_eso = -eso.z3 / eso.b
        else:
            u_eso = 0.0
        self.u_eso = u_eso
        u_b = u0 + u_eso
        self.u_att = u_b
        us = self.steer.step(yaw.yaw, yaw.rate, vt, wt)
        self.u_steer = us
        lim = self.i_max
        il = u_b - us
        ir = u_b + us
        il = lim if il > lim else (-lim if il < -lim else il)
        ir = lim if ir > lim else (-lim if ir < -lim else ir)
        # the ESO is fed what the drivers are actually asked for (saturated, eq. 22's u)
        self._u_applied = 0.5 * (il + ir)
        self._record(th, om, kf.bias, v, yaw.yaw, u_v)
        return Actuation(il, ir)

    #: What :meth:`step_estimates` returns, in order (names of :attr:`telemetry_names`).
    ESTIMATES = ("theta_hat", "theta_o", "u_I", "v_hat")

    def step_estimates(self, meas: Measurement, cmd: Command) -> tuple[float, float, float,
                                                                       float]:
        """:meth:`step` for an offline replay of the estimates: the same blocks in the
        same order with the same arithmetic, except those that only shape the currents.

        The front end (Kalman filter, speed, yaw), the adaptive schedule, the speed loop
        and the CoG compensator (eqs. 13–19, 24–25, 29–30) are run exactly as in
        :meth:`step`; the attitude law, the ESO and the steering loop (eqs. 20–23, 28)
        are not: nothing of theirs feeds back into the estimates (the ESO is fed the
        applied current, which is an output). The state they would hold is left stale,
        so after this method only :meth:`step_estimates` may be called until
        :meth:`reset`.

        Returns
        -------
        tuple of float
            ``θ̂`` (rad), ``θ_o`` (rad), the speed loop's integral ``u_I`` (rad) and
            ``v̂`` (m/s) after the tick (:attr:`ESTIMATES`), bit for bit what
            :meth:`telemetry` reports after :meth:`step` on the same inputs.
        """
        fe = self.fe
        fe.update(meas)
        return self.loop_estimates(fe.kf.theta, fe.vel.v, cmd)

    def loop_estimates(self, th: float, v: float, cmd: Command
                       ) -> tuple[float, float, float, float]:
        """The second half of :meth:`step_estimates`: the adaptive schedule, the speed
        loop and the CoG compensator fed the front end's ``θ̂`` (rad) and ``v̂`` (m/s) of
        the tick (the front end depends on the measurements only, so a replay may run it
        ahead, elsewhere); returns :attr:`ESTIMATES`."""
        speed, cog = self.speed, self.cog
        vt = cmd.v_target
        if not cmd.balance:
            speed.hold(vt, v)
            if self._was_balancing and self.reset_on_rest:
                cog.reset()
            self._was_balancing = False
            return th, cog.theta_o, speed.u_i, v
        self._was_balancing = True
        k_v, _ = self.adapt.update(th - cog.theta_o, v)
        speed.step(vt, v, k_v)
        cog.update(speed.u_i, th, (vt != 0.0) or (cmd.yaw_rate_target != 0.0))
        return th, cog.theta_o, speed.u_i, v

    def _record(self, th: float, om: float, b: float, v: float, yaw: float,
                u_v: float) -> None:
        eso, ad, cog = self.eso, self.adapt, self.cog
        self._tel = (th, om, b, v, yaw, self.theta_target, cog.theta_o, self.u_att, u_v,
                     self.u_steer, eso.z1, eso.z2, eso.z3, ad.k_v, ad.k_B, self.speed.u_i,
                     self.u0, self.u_eso, cog.theta_c, cog.h, self.steer.k_delta,
                     self.fe.vel.x)

    def telemetry(self) -> tuple[float, ...]:
        """Values in the order of :attr:`telemetry_names`."""
        return self._tel


class ANCArray(SensorFedArray):
    """The array form of :class:`ANC`, bit for bit: N runs of the paper's Fig. 3 stepped
    together (issue 22, lockstep), each with its own float parameters.

    Every block is its array form (:class:`AttitudeLawArray`, :class:`ESOArray`,
    :class:`SpeedLoopArray`, :class:`SteeringLoopArray`, :class:`AdaptiveRegulatorArray`,
    :class:`CoGCompensatorArray`, on :class:`FrontEndArray`) and :meth:`step` is
    :meth:`ANC.step` with its per-run branches as masks: the rest mode (``cmd.balance``
    False) and the CoG reset on a balance-to-rest transition per run; ``_was_balancing``
    and ``_u_applied`` are per run.

    Parameters
    ----------
    params : sequence of mapping
        One validated ANC parameter set per run (:func:`scorpio.controllers.params.load_params`),
        with equal structural parameters (:func:`scorpio.controllers.array.block_key`).
    """

    name = "anc"
    telemetry_names = ANC_TELEMETRY

    def __init__(self, params: Sequence[Mapping[str, Any]]) -> None:
        super().__init__(params)
        ps = self.params

        def f(section: str, key: str) -> np.ndarray:
            return per_run(ps, section, key)

        self.att = AttitudeLawArray(f("attitude", "k1"), f("attitude", "k2"),
                                    f("attitude", "lambda1"), f("attitude", "lambda2"),
                                    f("attitude", "h1"), f("attitude", "h2"),
                                    nonlinear=shared(ps, "attitude", "nonlinear"))
        self.eso_on = bool(shared(ps, "eso", "enabled"))
        self.eso = ESOArray(f("eso", "b"), f("eso", "beta01"), f("eso", "beta02"),
                            f("eso", "beta03"), f("eso", "lambda1"), f("eso", "lambda2"),
                            f("eso", "delta"), h=self.dt, z3_max=f("eso", "z3_max"))
        self._i_lim = Limit(self.i_max)
        out_max = f("speed", "out_max")
        self.speed = SpeedLoopArray(f("speed", "k0"), f("speed", "k1"), f("speed", "k2"),
                                    f("speed", "w0"), f("speed", "w1"), f("speed", "w2"),
                                    out_max=out_max, integral_limit=out_max / 3.0,
                                    dt=self.dt)
        self.steer = SteeringLoopArray(f("steering", "k0"), f("steering", "k_rate"),
                                       f("steering", "out_max"))
        self.adapt = AdaptiveRegulatorArray(f("adaptive", "kv0"), f("adaptive", "kB0"),
                                            f("adaptive", "kB_max"),
                                            f("adaptive", "theta_max"),
                                            f("adaptive", "omega2"),
                                            enabled=shared(ps, "adaptive", "enabled"))
        self.cog = CoGCompensatorArray(shared(ps, "cog", "window"), f("cog", "d0"),
                                       f("cog", "mu"), f("cog", "h_max"), f("cog", "c0"),
                                       f("cog", "threshold"), f("cog", "theta_o0"),
                                       f("cog", "theta_max"),
                                       enabled=shared(ps, "cog", "enabled"))
        self.reset_on_rest = bool(shared(ps, "cog", "reset_on_rest"))
        # one contiguous row per telemetry value (fast to fill); telemetry() is its
        # transpose, shape (n, len(ANC_TELEMETRY)), row r the run's values
        self._tel_rows = np.zeros((len(ANC_TELEMETRY), self.n))
        self._tel = self._tel_rows.T
        self.reset()

    def reset(self) -> None:
        """Every run's estimators, loops and observer back to their initial state."""
        n = self.n
        self.fe.reset()
        self.eso.reset()
        self.speed.reset()
        self.steer.reset(np.zeros(n))
        self.adapt.reset()
        self.cog.reset()
        self._u_applied = np.zeros(n)
        self._was_balancing = np.zeros(n, dtype=bool)
        self.theta_target = self.cog.theta_o.copy()
        self.u_att, self.u0, self.u_eso, self.u_steer = (np.zeros(n) for _ in range(4))
        self._tel[:] = 0.0

    def step(self, meas: MeasurementArray, cmd: CommandArray) -> tuple[np.ndarray, np.ndarray]:
        """One controller period of every run (:meth:`ANC.step` per run): measurements and
        commands in, the current set-points ``(i_left, i_right)`` (A, shape (n,)) out."""
        fe = self.fe
        fe.update(meas)
        kf = fe.kf
        th, om = kf.theta, kf.omega
        v = fe.vel.v
        yaw = fe.yaw
        speed, cog, eso = self.speed, self.cog, self.eso
        vt, wt = cmd.v_target, cmd.yaw_rate_target
        bal = np.asarray(cmd.balance, dtype=bool)
        rest = ~bal
        # the balancing runs' mask; None (no selection to make) when all balance
        on = None if bal.all() else bal
        with np.errstate(all="ignore"):
            if on is not None:
                # resting on the tracks: estimators only, loops held at their start
                speed.hold(vt, v, mask=rest)
                eso.reset(th, om, 0.0, mask=rest)
                self.steer.reset(yaw.yaw, mask=rest)
                stop = rest & self._was_balancing
                if self.reset_on_rest and stop.any():
                    cog.reset(mask=stop)
            theta_o = cog.theta_o
            k_v, k_B = self.adapt.update(th - theta_o, v, mask=on)
            u_v = speed.step(vt, v, k_v, mask=on)
            command_active = (vt != 0.0) | (wt != 0.0)
            cog.update(speed.u_i, th, command_active, mask=on)
            ref = theta_o + u_v
            u0 = k_B * self.att.step(th - ref, om)
            if self.eso_on:
                eso.update(th, self._u_applied, mask=on)
                u_eso = -eso.z3 / eso.b
            else:
                u_eso = np.zeros(self.n)
            u_b = u0 + u_eso
            us = self.steer.step(yaw.yaw, yaw.rate, vt, wt, mask=on)
            lim = self._i_lim
            il = saturate(u_b - us, lim)
            ir = saturate(u_b + us, lim)
            # the ESO is fed what the drivers are actually asked for (saturated, eq. 22's u)
            u_applied = 0.5 * (il + ir)
        self._was_balancing = bal.copy()
        if on is not None:
            # the resting runs' zeros (ANC.step's rest branch)
            u_applied, u_b, u0, u_eso, us, u_v, il, ir = (
                np.where(on, x, 0.0) for x in (u_applied, u_b, u0, u_eso, us, u_v, il, ir))
            ref = np.where(on, ref, cog.theta_o)
        self._u_applied = u_applied
        self.u_att, self.u0, self.u_eso, self.u_steer = u_b, u0, u_eso, us
        self.theta_target = ref
        self._record(th, om, kf.bias, v, yaw.yaw, u_v)
        return il, ir

    def _record(self, th: np.ndarray, om: np.ndarray, b: np.ndarray, v: np.ndarray,
                yaw: np.ndarray, u_v: np.ndarray) -> None:
        # the columns of ANC._record, in ANC_TELEMETRY's order
        eso, ad, cog = self.eso, self.adapt, self.cog
        cols = (th, om, b, v, yaw, self.theta_target, cog.theta_o, self.u_att, u_v,
                self.u_steer, eso.z1, eso.z2, eso.z3, ad.k_v, ad.k_B, self.speed.u_i,
                self.u0, self.u_eso, cog.theta_c, cog.h, self.steer.k_delta, self.fe.vel.x)
        rows = self._tel_rows
        for j, col in enumerate(cols):
            rows[j] = col

    def telemetry(self) -> np.ndarray:
        """Each run's telemetry, shape (n, len(telemetry_names)); row ``r`` equals run
        ``r``'s :meth:`ANC.telemetry` (reused by the next step: copy what you keep)."""
        return self._tel
