"""Centre-of-gravity compensator (eqs. 29-30) and the O(1) sliding window."""

import numpy as np
import pytest

from scorpio.controllers.cog import CoGCompensator
from scorpio.controllers.window import SlidingWindow


@pytest.mark.parametrize("n", [1, 7, 200])
def test_window_equals_numpy(n):
    rng = np.random.default_rng(n)
    # an offset much larger than the spread: where running sums of x, x² fail
    x = 0.04 + 1e-4 * rng.standard_normal(20000) + np.linspace(0, 0.01, 20000)
    w = SlidingWindow(n)
    for k, v in enumerate(x):
        w.push(float(v))
        seg = x[max(0, k + 1 - n): k + 1]
        if k % 97 == 0 or k > 19900:
            assert w.mean == pytest.approx(np.mean(seg), abs=1e-12)
            assert w.var == pytest.approx(np.var(seg), abs=1e-12)
    assert w.values() == pytest.approx(list(x[-n:]), abs=0)


def make(**kw):
    args = dict(window=100, mu=1e-14, h_max=0.01, c0=0.05, threshold=0.002)
    args.update(kw)
    return CoGCompensator(**args)


def test_converges_to_balance_pitch():
    # steady state with a CoG shift: the pitch sits at theta_eq and the speed integral
    # holds what theta_o does not (theta_o + u_I = theta_eq)
    rng = np.random.default_rng(0)
    c = make()
    theta_eq = -0.04
    for _ in range(20000):
        u_i = theta_eq - c.theta_o
        c.update(u_i + 1e-3 * rng.standard_normal(), theta_eq + 1e-3 * rng.standard_normal(),
                 False)
    assert c.theta_o == pytest.approx(theta_eq, abs=0.003)


def test_freeze_on_command_and_threshold():
    c = make()
    for _ in range(300):
        c.update(-0.04, -0.04, True)  # remote command active
    assert c.theta_o == 0.0 and c.frozen
    c2 = make(threshold=0.05)
    for _ in range(300):
        c2.update(-0.04, -0.04, False)  # |theta - theta_o| under the threshold
    assert c2.theta_o == 0.0 and c2.h == 0.0


def test_h_clamped_and_information_weighting():
    rng = np.random.default_rng(1)
    c = make(mu=1.0, h_max=0.003)
    for _ in range(200):
        c.update(0.01 * rng.standard_normal() - 0.05, -0.05 + 1e-4 * rng.standard_normal(),
                 False)
    assert 0.0 <= c.h <= 0.003
    assert c.h == 0.003
    # the noisy estimate (theta_I) gets little weight: theta_sigma is close to mean(theta)
    assert c.theta_sigma == pytest.approx(-0.05, abs=2e-3)


def test_h_small_when_variance_large():
    rng = np.random.default_rng(2)
    c = make(mu=1e-14, h_max=0.01)
    for _ in range(200):
        c.update(0.05 * rng.standard_normal() - 0.05, 0.05 * rng.standard_normal() - 0.05, False)
    assert c.h < 1e-4  # moving robot: the compensator barely updates


def test_disabled():
    c = make(enabled=False, theta_o0=0.01)
    for _ in range(300):
        c.update(-0.1, -0.1, False)
    assert c.theta_o == 0.01


def test_the_balance_estimate_is_reset_at_rest_or_carried_over():
    """cog.reset_on_rest (claim C5's two readings): a balance-to-rest switch sends theta_o
    back to theta_o0, or (false) keeps it for the next balancing."""
    from scorpio.controllers import make_controller
    from scorpio.controllers.base import Command, Measurement

    def run(reset: bool) -> tuple[float, float]:
        ctl = make_controller("anc", {"cog.reset_on_rest": reset})
        m = Measurement(t=0.0, acc_x=0.0, acc_z=9.81, gyro_y=0.0, gyro_z=0.0, enc_left=0,
                        enc_right=0, heading=0.0)
        ctl.step(m, Command(balance=True))
        # the estimate as a balancing robot had identified it (eqs. 29-30 move it over
        # seconds of closed loop; the switch is what is tested here)
        for name in ("theta_o", "theta_c", "theta_sigma"):
            setattr(ctl.cog, name, 0.04)
        ctl.step(m, Command(balance=False))
        at_rest = ctl.cog.theta_o
        ctl.step(m, Command(balance=True))
        return at_rest, ctl.cog.theta_o

    assert run(True)[0] == 0.0                      # back to theta_o0
    rest, again = run(False)
    assert rest == 0.04 and abs(again - 0.04) < 1e-3  # carried over to the next balancing
