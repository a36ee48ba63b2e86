"""Every metric on hand-made signals with answers known in closed form."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scorpio.errors import ConfigError
from scorpio.pipeline import metrics as M

DT = 0.005
ROOT = Path(__file__).resolve().parents[1]


def grid(t_end: float, t0: float = 0.0, dt: float = DT) -> np.ndarray:
    return t0 + dt * np.arange(int(round((t_end - t0) / dt)) + 1)


# ---------------------------------------------------------------- pitch error integrals

def test_pitch_error_is_theta_minus_balance_pitch():
    assert M.pitch_error(np.array([0.1, -0.2]), np.array([0.05, -0.05])) == pytest.approx(
        [0.05, -0.15])


def test_iae_ise_itae_of_a_ramp_closed_form():
    # e = a (t - t0) on [t0, t0 + T]: IAE = a T²/2, ISE = a² T³/3, ITAE = a T³/3.
    a, t0, T = 0.02, 3.0, 2.0
    t = grid(t0 + T, t0)
    e = -a * (t - t0)  # the sign must not matter
    assert M.iae(t, e) == pytest.approx(a * T**2 / 2, rel=1e-9)
    assert M.ise(t, e) == pytest.approx(a**2 * T**3 / 3, rel=1e-4)
    assert M.itae(t, e, t0) == pytest.approx(a * T**3 / 3, rel=1e-4)


def test_itae_measures_time_from_the_onset_not_the_run_start():
    t = grid(11.0, 10.0)
    e = np.full_like(t, 0.1)
    # constant e over 1 s starting at the onset: ITAE = e T²/2, whatever the run clock says
    assert M.itae(t, e, 10.0) == pytest.approx(0.05, rel=1e-9)


def test_integrals_of_fewer_than_two_samples_are_nan():
    assert math.isnan(M.iae(np.array([1.0]), np.array([1.0])))


# ---------------------------------------------------------------- settling

def test_settling_of_an_exponential_into_an_absolute_band():
    # e = 0.1 exp(-(t - 1)/0.4) enters |e| <= 0.01 at tau ln 10 after the onset
    t0, tau = 1.0, 0.4
    t = grid(6.0, t0)
    e = 0.1 * np.exp(-(t - t0) / tau)
    assert M.settling_time(t, e, t0, band=0.01) == pytest.approx(tau * math.log(10), abs=1e-4)


def test_settling_of_a_step_into_the_band_at_a_known_time():
    t0 = 1.0
    t = grid(5.0, t0)
    e = np.where(t < 2.3 - 1e-9, 0.05, 0.004)
    ts = M.settling_time(t, e, t0, band=0.01)
    assert ts == pytest.approx(1.3, abs=DT)


def test_settling_counts_the_last_entry_and_needs_to_stay():
    t = grid(6.0)
    e = np.where(t < 1.0, 0.05, 0.0)
    e[(t > 3.0) & (t < 3.5)] = -0.02  # leaves the band again, then re-enters at 3.5 s
    assert M.settling_time(t, e, 0.0, band=0.01) == pytest.approx(3.5, abs=DT)
    # out of the band at the end: not settled
    assert M.settling_time(t, np.where(t < 5.9, 0.0, 0.05), 0.0) is None
    # entered only 0.2 s before the end: not seen to settle (hold 0.5 s)
    assert M.settling_time(t, np.where(t < 5.8, 0.05, 0.0), 0.0) is None


def test_settling_is_not_relative_to_the_final_value():
    # converges to a 0.03 rad offset: a relative band would call it settled, the absolute
    # band does not
    t = grid(10.0)
    e = 0.03 + 0.1 * np.exp(-t)
    assert M.settling_time(t, e, 0.0, band=0.01) is None


def test_always_in_band_settles_at_once():
    t = grid(3.0, 2.0)
    assert M.settling_time(t, np.zeros_like(t), 2.0) == 0.0


# ---------------------------------------------------------------- overshoot, crossings

def decaying_cosine(A: float, sigma: float, w: float, t: np.ndarray) -> np.ndarray:
    return A * np.exp(-sigma * t) * np.cos(w * t)


def test_overshoot_of_a_decaying_cosine():
    A, sigma, w = 0.1, 0.8, 2 * math.pi
    t = grid(8.0)
    e = decaying_cosine(A, sigma, w, t)
    # the first negative lobe's extremum: tan(w t) = -sigma/w
    t1 = (math.pi - math.atan(sigma / w)) / w
    expected = -A * math.exp(-sigma * t1) * math.cos(w * t1)
    over, ratio = M.overshoot(e)
    assert over == pytest.approx(expected, rel=2e-3)
    assert ratio == pytest.approx(expected / A, rel=2e-3)


def test_overshoot_of_a_push_excursion_is_on_the_other_side():
    t = grid(4.0)
    # pushed backward to -0.05, comes back and overshoots to +0.01, settles
    e = np.interp(t, [0, 0.5, 1.0, 1.5, 4.0], [0, -0.05, 0.0, 0.01, 0.0])
    over, ratio = M.overshoot(e)
    assert over == pytest.approx(0.01)
    assert ratio == pytest.approx(0.2)


def test_no_overshoot_for_a_monotone_return():
    t = grid(4.0)
    over, ratio = M.overshoot(0.1 * np.exp(-t))
    assert over == 0.0 and ratio == 0.0


def test_crossings_of_a_decaying_cosine_with_hysteresis():
    A, sigma, w, h = 0.1, 0.7, 2 * math.pi, 0.005
    t = grid(20.0)
    e = decaying_cosine(A, sigma, w, t)
    # lobe n (n >= 1) peaks at t_n = (n pi - atan(sigma/w))/w; the lobes above h alternate in
    # sign, so the count is (number of lobes above h) - 1
    n = np.arange(1, 200)
    tn = (n * math.pi - math.atan(sigma / w)) / w
    peaks = np.abs(A * np.exp(-sigma * tn) * np.cos(w * tn))
    assert not np.any(np.isclose(peaks, h, rtol=0.05))  # no lobe ambiguously near h
    expected = int(np.count_nonzero(peaks > h))  # lobes after the first -> crossings
    assert M.hysteresis_crossings(e, h) == expected
    assert expected >= 4


def test_tremor_below_the_hysteresis_does_not_count():
    t = grid(5.0)
    e = 0.004 * np.sin(2 * math.pi * 7 * t)
    assert M.hysteresis_crossings(e, 0.005) == 0
    assert M.hysteresis_crossings(e, 0.001) == 2 * 35 - 1  # 35 periods in 5 s


# ---------------------------------------------------------------- current and energy

def test_peak_and_rms_current_max_over_both_wheels():
    t = grid(2.0)
    il = np.full_like(t, -10.0)
    ir = np.full_like(t, 5.0)
    ir[100] = 12.0  # one-sample spike on the right wheel
    assert M.peak_current(il, ir) == 12.0
    assert M.rms_current(t, il, np.full_like(t, 5.0)) == pytest.approx(10.0, rel=1e-12)


def test_rms_of_a_sinusoid_over_whole_periods():
    t = grid(2.0)
    i = 8.0 * np.sin(2 * math.pi * 2 * t)
    assert M.rms_current(t, i, 0.5 * i) == pytest.approx(8.0 / math.sqrt(2), rel=1e-4)


def test_energy_net_and_gross():
    t = grid(2.0)
    u = np.full_like(t, 24.0)
    i = np.full_like(t, 10.0)
    # two wheels, 240 W each, 2 s: 960 J
    assert M.electrical_energy(t, u, i, u, i) == pytest.approx(960.0, rel=1e-12)
    # regenerating on the right wheel: net 0, gross 960 J
    assert M.electrical_energy(t, u, i, u, -i) == pytest.approx(0.0, abs=1e-9)
    assert M.electrical_energy(t, u, i, u, -i, absolute=True) == pytest.approx(960.0)


# ---------------------------------------------------------------- displacement, rebound

def push_profile(t: np.ndarray, x0: float, s: float) -> np.ndarray:
    # carried 0.30 m along the push, comes back 0.05 m past the start, ends 0.02 m short
    return x0 + s * np.interp(t, [2, 3, 4.5, 6, 10], [0, 0.30, -0.05, -0.02, -0.02])


@pytest.mark.parametrize("s", [1.0, -1.0])
def test_push_then_rebound_profile(s):
    t = grid(10.0, 2.0)
    x = push_profile(t, 1.0, s)
    assert M.max_displacement(x, 1.0) == pytest.approx(0.30)
    assert M.final_displacement(x, 1.0) == pytest.approx(0.02)
    assert M.position_recovery(x, 1.0) == pytest.approx(1 - 0.02 / 0.30)
    back, ratio = M.rebound(x, 1.0, 150.0 * s)
    assert back == pytest.approx(0.05)
    assert ratio == pytest.approx(0.05 / 0.30)


def test_no_rebound_when_the_robot_stays_on_the_push_side():
    t = grid(10.0, 2.0)
    x = np.interp(t, [2, 3, 6, 10], [0, 0.3, 0.1, 0.1])
    assert M.rebound(x, 0.0, 1.0) == (0.0, 0.0)


def test_rebound_ignores_a_backward_step_before_the_peak():
    # the wheels first move back 0.01 m (catching the lean), then carried forward: that is
    # not a rebound
    t = grid(10.0, 2.0)
    x = np.interp(t, [2, 2.2, 3, 6, 10], [0, -0.01, 0.3, 0.0, 0.0])
    assert M.rebound(x, 0.0, 1.0)[0] == pytest.approx(0.0)


def test_final_speed_over_the_last_second():
    t = grid(10.0, 2.0)
    v = np.where(t >= 9.5 - 1e-9, 0.4, 0.0)  # half of the last second at 0.4 m/s
    assert M.final_speed(t, v) == pytest.approx(0.2, abs=0.4 * DT / 1.0 + 1e-12)
    assert M.final_speed(t, -0.3 * np.ones_like(t)) == pytest.approx(0.3)
    assert M.final_speed(grid(0.5), np.zeros(101)) is None


def test_recovery_undefined_without_displacement():
    assert M.position_recovery(np.full(10, 2.0), 2.0) is None


# ---------------------------------------------------------------- fall, yaw

def test_fall_time_from_the_flag_or_the_end_of_the_series():
    t = grid(5.0)
    fallen = t >= 3.2 - 1e-9
    assert M.fall_time(t, fallen) == pytest.approx(3.2)
    short = grid(3.2)
    assert M.fall_time(short, None, fell=True) == pytest.approx(3.2)
    assert M.fall_time(t, np.zeros_like(t, dtype=bool)) is None


def test_yaw_drift_until_the_first_yaw_command():
    t = grid(20.0)
    yaw = 0.001 * t  # drifts 1 mrad/s
    cmd = np.where(t >= 10.0 - 1e-9, 0.5, 0.0)
    assert M.yaw_drift(yaw, cmd) == pytest.approx(0.001 * (10.0 - DT))
    assert M.yaw_drift(yaw) == pytest.approx(0.02)
    assert M.yaw_drift(yaw, np.full_like(t, 0.2)) is None


# ---------------------------------------------------------------- events

def test_primary_event_choice():
    rel, pay0 = {"kind": "release", "t": 1.0}, {"kind": "payload", "t": 0.0}
    push = {"kind": "push", "t": 8.0, "peak": 150.0}
    pay1, pay2 = {"kind": "payload", "t": 4.0}, {"kind": "payload", "t": 20.0}
    assert M.primary_event([rel]) is rel
    assert M.primary_event([pay0, rel]) is rel  # loaded on the support: initial condition
    assert M.primary_event([pay1, push]) is push
    assert M.primary_event([pay2, pay1]) is pay2  # last weight, whatever the list order
    assert M.primary_event([{"kind": "remote", "t": 1.0}]) is None
    assert [p for p, _ in M.disturbance_events([pay0, rel, pay1, pay2])] == [
        "release1", "payload1", "payload2"]


def test_bad_event_is_a_config_error():
    with pytest.raises(ConfigError, match="event 0"):
        M.primary_event([{"t": 1.0}])


# ---------------------------------------------------------------- compute_metrics

def synthetic_run(t_end: float = 10.0, fall_at: float | None = None,
                  telemetry: bool = True) -> pd.DataFrame:
    """A run with the columns of docs/interfaces.md: a push at 2 s, a payload at 6 s."""
    t = grid(t_end)
    n = t.size
    tau = np.clip(t - 2.0, 0.0, None)
    theta_eq = np.where(t >= 6.0 - 1e-9, -0.04, 0.0)
    theta = theta_eq + 0.05 * np.exp(-tau / 0.3) * np.sin(2 * math.pi * tau)
    df = pd.DataFrame({
        "t": t,
        "x": push_profile(np.clip(t, 2.0, None), 0.5, 1.0),
        "v": np.gradient(push_profile(np.clip(t, 2.0, None), 0.5, 1.0), t),
        "theta": theta,
        "omega": np.gradient(theta, t),
        "yaw": 0.0005 * t,
        "yaw_rate": np.full(n, 0.0005),
        "i_left": np.where((t >= 2.0) & (t < 2.5), 30.0, 2.0),
        "i_right": np.where((t >= 2.0) & (t < 2.5), 28.0, 2.0),
        "u_left": np.full(n, 10.0),
        "u_right": np.full(n, 10.0),
        "theta_eq": theta_eq,
        "fallen": np.zeros(n, dtype=bool),
        "acc_x": np.zeros(n), "acc_z": np.full(n, 9.81), "gyro_y": np.zeros(n),
        "gyro_z": np.zeros(n), "enc_left": np.zeros(n, dtype=np.int64),
        "enc_right": np.zeros(n, dtype=np.int64), "heading": np.zeros(n),
        "i_ref_left": np.zeros(n), "i_ref_right": np.zeros(n),
        "F_push": np.where((t >= 2.0) & (t < 2.3), 150.0, 0.0),
        "payload_mass": np.where(t >= 6.0, 5.0, 0.0), "payload_x": np.full(n, 0.3),
        "payload_z": np.full(n, 0.4), "support": np.zeros(n, dtype=bool),
        "v_target": np.zeros(n), "yaw_rate_target": np.zeros(n),
    })
    if telemetry:
        df["ctl_theta_o"] = np.where(t >= 6.0, -0.04 * (1 - np.exp(-(t - 6.0) / 0.5)), 0.0)
    if fall_at is not None:
        df = df[df["t"] <= fall_at + 1e-9].copy()
        df.loc[df.index[-1], "fallen"] = True
    return df


EVENTS = [{"kind": "push", "t": 2.0, "peak": 150.0, "duration": 0.3, "height": 0.8},
          {"kind": "payload", "t": 6.0, "mass": 5.0, "x": 0.3, "z": 0.4}]


def test_compute_metrics_on_a_synthetic_run():
    m = M.compute_metrics(synthetic_run(), EVENTS, fell=False)
    json.dumps(m, allow_nan=False)  # JSON-serialisable, NaN-free
    # primary event is the push; its window ends at the payload
    assert m["event_t"] == 2.0
    assert m["peak_current"] == 30.0
    tp = math.atan(2 * math.pi * 0.3) / (2 * math.pi)  # extremum of exp(-t/0.3) sin(2 pi t)
    assert m["peak_pitch_error"] == pytest.approx(
        0.05 * math.exp(-tp / 0.3) * math.sin(2 * math.pi * tp), rel=1e-3)
    # window [2, 6): x0 = 0.5, reaches 0.8, back to 0.45 at 4.5 s, 0.47 at 6 s
    assert m["max_displacement"] == pytest.approx(0.30)
    assert m["rebound"] == pytest.approx(0.05)
    assert m["final_displacement"] == pytest.approx(0.02, abs=2e-4)  # last sample 5.995 s
    assert m["settling_time"] is not None and 0.2 < m["settling_time"] < 0.3 * math.log(5)
    assert m["fell"] is False and m["t_fall"] is None and m["time_to_fall"] is None
    assert m["yaw_drift"] == pytest.approx(0.005)
    # the payload window: theta_o converges to theta_eq = -0.04 with tau 0.5 s
    assert m["payload1_event_t"] == 6.0
    assert m["payload1_zero_offset_convergence_time"] == pytest.approx(
        0.5 * math.log(0.04 / M.ZERO_OFFSET_BAND), abs=1e-3)
    assert m["payload1_zero_offset_error"] == pytest.approx(0.04 * math.exp(-8.0), abs=1e-6)
    assert m["push1_rebound"] == m["rebound"]


def test_compute_metrics_without_telemetry_gives_none():
    m = M.compute_metrics(synthetic_run(telemetry=False), EVENTS)
    assert m["payload1_zero_offset_error"] is None
    assert m["payload1_zero_offset_convergence_time"] is None
    assert m["peak_current"] == 30.0


def test_compute_metrics_of_a_run_that_fell():
    df = synthetic_run(fall_at=3.0)
    m = M.compute_metrics(df, EVENTS, fell=True)
    json.dumps(m, allow_nan=False)
    assert m["fell"] is True
    assert m["t_fall"] == pytest.approx(3.0)
    assert m["time_to_fall"] == pytest.approx(1.0)
    # end-of-response metrics are undefined, peaks are computed up to the fall
    for k in ("iae_pitch", "settling_time", "final_displacement", "energy", "rms_current"):
        assert m[k] is None, k
    assert m["peak_current"] == 30.0
    # the payload came after the fall: its window is empty
    assert m["payload1_peak_pitch_error"] is None
    assert m["payload1_time_to_fall"] is None


def test_fall_flag_without_flagged_sample_uses_the_end_of_the_series():
    df = synthetic_run(fall_at=3.0)
    df["fallen"] = False
    m = M.compute_metrics(df, EVENTS, fell=True)
    assert m["t_fall"] == pytest.approx(3.0) and m["time_to_fall"] == pytest.approx(1.0)


def test_compute_metrics_with_only_time():
    m = M.compute_metrics(pd.DataFrame({"t": grid(1.0)}), [])
    json.dumps(m, allow_nan=False)
    assert m["fell"] is False and m["duration"] == pytest.approx(1.0)
    assert m["peak_pitch_error"] is None and m["event_t"] == 0.0


def test_every_key_is_documented_with_its_direction():
    m = M.compute_metrics(synthetic_run(), EVENTS)
    doc = (ROOT / "docs" / "metrics.md").read_text()
    for key in m:
        info = M.metric_info(key)
        assert info is not None, key
        assert info.direction in ("lower", "higher", "info")
    for name, info in M.METRICS.items():
        row = re.search(rf"^\| `{name}` \|.*\| {info.direction} \|", doc, re.MULTILINE)
        assert row, f"docs/metrics.md lacks a table row for {name} ({info.direction})"


def test_saturation_robust_current_metrics_in_closed_form():
    t = np.arange(0.0, 1.0 + 1e-9, 0.005)
    il = np.where(t < 0.1, 40.0, 10.0)  # 20 samples at the limit, then 10 A
    ir = np.zeros_like(t)
    assert M.time_at_limit(t, il, ir, 40.0) == pytest.approx(20 * 0.005)
    assert M.time_at_limit(t, il, ir, 60.0) == 0.0  # a higher limit: never reached
    sel = t <= 0.5 + 1e-9
    # ∫|i| dt over 0.5 s: 40 A for 0.1 s, 10 A for 0.4 s, one trapezoid across the step
    assert M.charge(t[sel], il[sel], ir[sel]) == pytest.approx(
        40 * 0.095 + 0.5 * (40 + 10) * 0.005 + 10 * 0.4, rel=1e-9)
    assert M.charge(t[sel], -il[sel], ir[sel]) == M.charge(t[sel], il[sel], ir[sel])


def test_rebound_travel_counts_the_swing_back_from_the_furthest_point():
    x = np.array([0.0, 0.2, 0.5, 0.4, 0.1, 0.15])
    assert M.rebound_travel(x, 0.0, 1.0) == pytest.approx(0.4)
    assert M.rebound(x, 0.0, 1.0)[0] == 0.0  # never back past the start
    assert M.rebound_travel(-x, 0.0, -1.0) == pytest.approx(0.4)
    assert M.rebound_travel(np.array([]), 0.0, 1.0) is None


def test_speed_trend_is_independent_of_the_window_length():
    for length in (10.0, 20.0, 40.0):
        t = np.arange(0.0, length, 0.005)
        creep = np.full_like(t, 0.078)  # a constant creep does not diverge
        assert M.speed_trend(t, creep) == pytest.approx(0.0, abs=1e-12)
        accel = 0.02 * t  # a speed growing by 0.02 m/s per second
        assert M.speed_trend(t, accel) == pytest.approx(0.02)
    assert M.speed_trend(np.arange(0.0, 1.0, 0.005), np.zeros(200)) is None


def test_time_at_limit_follows_the_run_current_limit():
    ts = synthetic_run()
    m40 = M.compute_metrics(ts, EVENTS)
    mhi = M.compute_metrics(ts, EVENTS, current_limit=1e6)
    assert mhi["time_at_limit"] == 0.0
    assert m40["time_at_limit"] >= 0.0


def test_display_units_degrees_for_angles_si_otherwise():
    assert M.display("peak_pitch_error", 0.1) == (math.degrees(0.1), "deg")
    assert M.display("push1_peak_pitch_error", 0.1) == (math.degrees(0.1), "deg")
    assert M.display("peak_pitch_rate", 0.5) == (math.degrees(0.5), "deg/s")
    assert M.display("iae_pitch", 0.2)[1] == "deg·s"
    assert M.display("itae_pitch", 0.2) == (math.degrees(0.2), "deg·s²")
    v, unit = M.display("payload2_ise_pitch", 0.01)
    assert unit == "deg²·s" and v == pytest.approx(0.01 * (180 / math.pi) ** 2, rel=1e-15)
    assert M.display("peak_current", 30.0) == (30.0, "A")
    assert M.display("pitch_crossings", 2) == (2, "-")
    assert M.display("fell", True) == (True, "bool")
    assert M.display("zero_offset_error", None) == (None, "deg")
    assert M.display("no_such_metric", 1.5) == (1.5, "?")
    assert M.display_unit_of("rad") == ("deg", M.DEG_PER_RAD)
    assert M.display_unit_of("N") == ("N", 1.0)
    # every angle unit of the metric table is covered by the rule
    assert {i.unit for i in M.METRICS.values() if "rad" in i.unit} <= set(M.DISPLAY_UNITS)
