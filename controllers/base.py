"""The common controller interface.

A controller is built from a parameter set, is reset once before a run, and is stepped
once per controller period (5 ms) with what the real robot measures and what the remote
asks for; it returns the two current set-points. It never sees plant truth.

Sign conventions (those of the plant FMU, ``fmu/variables.toml``): pitch ``theta`` is
positive leaning forward, yaw positive turning left; a positive current drives its wheel
forward (and pitches the body backward by reaction).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any


@dataclass(slots=True)
class Measurement:
    """What the robot's sensors deliver at one controller tick (no truth).

    Attributes
    ----------
    t : float
        Time of the sample, s.
    acc_x, acc_z : float
        IMU specific force along the body's forward and upward axes, m/s².
    gyro_y, gyro_z : float
        Gyro pitch rate (positive pitching forward) and yaw rate (positive left), rad/s.
    enc_left, enc_right : int
        Encoder counts of each wheel's angle relative to the body.
    heading : float
        Magnetic compass heading, rad (disturbed by the motors).
    """

    t: float
    acc_x: float
    acc_z: float
    gyro_y: float
    gyro_z: float
    enc_left: int
    enc_right: int
    heading: float


@dataclass(slots=True)
class Command:
    """The remote's command at one tick.

    Attributes
    ----------
    v_target : float
        Target forward speed, m/s.
    yaw_rate_target : float
        Target yaw rate, rad/s (positive left).
    balance : bool
        True in self-balancing mode; False while the robot rests on its tracks (the
        controller outputs zero current and holds its loops; the estimators run).
    """

    v_target: float = 0.0
    yaw_rate_target: float = 0.0
    balance: bool = True


@dataclass(slots=True)
class Actuation:
    """Current set-points for the two hub-motor drivers, A (positive drives forward)."""

    i_left: float
    i_right: float


class Controller(ABC):
    """Base class of every controller (ANC, PID, LQR).

    Subclasses set :attr:`telemetry_names` and return the values in that order from
    :meth:`telemetry`, so a runner can log them into a preallocated array without
    building a dict per step. Names shared by all controllers where they apply:
    ``theta_hat``, ``omega_hat``, ``bias_hat`` (Kalman estimates, rad, rad/s),
    ``v_hat`` (m/s), ``yaw_hat`` (rad), ``theta_target`` (rad), ``theta_o`` (rad, the
    balance-point compensation), ``u_att``, ``u_speed``, ``u_steer`` (loop outputs).
    """

    #: Name used on the command line and in logs (``"anc"``, ``"pid"``, ``"lqr"``).
    name: str = "controller"
    #: Controller period, s.
    dt: float = 0.005
    #: Names of the telemetry values, in the order :meth:`telemetry` returns them.
    telemetry_names: tuple[str, ...] = ()

    if TYPE_CHECKING:
        # The constructor every controller has: one validated parameter set
        # (controllers.params.load_params), as build_controller calls it. Declared for the
        # type checker only: the base class itself keeps object's constructor.
        def __init__(self, params: Mapping[str, Any]) -> None: ...

    @abstractmethod
    def reset(self) -> None:
        """Return every internal state to its initial value."""

    @abstractmethod
    def step(self, meas: Measurement, cmd: Command) -> Actuation:
        """Advance one controller period and return the current set-points."""

    @abstractmethod
    def telemetry(self) -> tuple[float, ...]:
        """Internal signals after the last :meth:`step`, ordered as :attr:`telemetry_names`."""

    def telemetry_dict(self) -> dict[str, float]:
        """Telemetry as a ``{name: value}`` dict (convenient, slower than :meth:`telemetry`)."""
        return dict(zip(self.telemetry_names, self.telemetry(), strict=True))
