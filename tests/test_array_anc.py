"""The ANC's array blocks (issue 22, lockstep) equal their scalar forms bit for bit.

Each block: N runs with different per-run parameters and seeded random inputs (with
values inside and outside the fal zones, saturations, exact zeros, -0.0, inf and NaN as
a fallen run may give), masked steps and masked resets; every output and every state is
compared each tick as bits (``view(np.int64)``: -0.0 differs from 0.0; NaN equals NaN).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scorpio.controllers.adaptive import AdaptiveRegulator, AdaptiveRegulatorArray
from scorpio.controllers.anc import ANC, ANC_TELEMETRY, ANCArray
from scorpio.controllers.array import (
    CommandArray,
    MeasurementArray,
    block_key,
    make_controller_array,
)
from scorpio.controllers.base import Command, Measurement
from scorpio.controllers.cog import CoGCompensator, CoGCompensatorArray
from scorpio.controllers.eso import ESO, ESOArray
from scorpio.controllers.fal import AttitudeLaw, AttitudeLawArray, fal, fal_array
from scorpio.controllers.params import load_params
from scorpio.pipeline.sim import scenario as scenario_mod
from scorpio.pipeline.sim.runner import simulate

N = 6
TICKS = 2000


def same(a, b) -> bool:
    """Bit equality of two float arrays (NaN equal to NaN: a NaN's payload is not data)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    nan = np.isnan(a)
    if not np.array_equal(nan, np.isnan(b)):
        return False
    return bool(np.array_equal(a[~nan].view(np.int64), b[~nan].view(np.int64)))


def assert_same(array_value, scalar_values, what: str, tick: int) -> None:
    ref = np.array([float(x) for x in scalar_values])
    assert same(array_value, ref), (what, tick, np.asarray(array_value), ref)


def signals(rng: np.random.Generator, n: int, scale: float, special: bool = True
            ) -> np.ndarray:
    """One tick's inputs: mostly ``scale``-sized, some tiny, some large, some special."""
    x = rng.normal(0.0, scale, n) * rng.choice([0.01, 0.1, 1.0, 10.0], n)
    if special:
        pick = rng.random(n)
        x = np.where(pick < 0.01, 0.0, x)
        x = np.where((pick >= 0.01) & (pick < 0.02), -0.0, x)
        x = np.where((pick >= 0.02) & (pick < 0.023), np.inf, x)
        x = np.where((pick >= 0.023) & (pick < 0.026), -np.inf, x)
        x = np.where((pick >= 0.026) & (pick < 0.03), np.nan, x)
    return x


def varied(rng: np.random.Generator, value: float, lo: float = 0.7, hi: float = 1.3
           ) -> np.ndarray:
    """A per-run parameter: the shipped value, run 0 exactly, the others scaled."""
    f = rng.uniform(lo, hi, N)
    f[0] = 1.0
    return value * f


def test_fal_array_equals_fal():
    rng = np.random.default_rng(1)
    x = np.concatenate([signals(rng, 4000, 0.05), signals(rng, 4000, 1.0)])
    lam = rng.uniform(0.0, 1.0, x.size)
    lam[:50] = 0.0
    lam[50:100] = 1.0
    h = rng.uniform(0.001, 0.5, x.size)
    # exact zone edges
    x[100:150] = h[100:150]
    x[150:200] = -h[150:200]
    got = fal_array(x, lam, h)
    ref = [fal(float(a), float(b), float(c)) for a, b, c in zip(x, lam, h, strict=True)]
    assert same(got, ref)
    # scalar parameters broadcast
    assert same(fal_array(x[:300], 0.5, 0.01), [fal(float(a), 0.5, 0.01) for a in x[:300]])


@pytest.mark.parametrize("nonlinear", [True, False])
def test_attitude_law_array(nonlinear):
    rng = np.random.default_rng(2)
    a = load_params("anc")["attitude"]
    p = {k: varied(rng, a[k]) for k in ("k1", "k2", "h1", "h2")}
    p["lambda1"] = varied(rng, a["lambda1"], 0.5, 1.33)
    p["lambda2"] = varied(rng, a["lambda2"], 0.5, 1.33)
    p["lambda1"][1] = 1.0
    scal = [AttitudeLaw(p["k1"][r], p["k2"][r], p["lambda1"][r], p["lambda2"][r],
                        p["h1"][r], p["h2"][r], nonlinear=nonlinear) for r in range(N)]
    arr = AttitudeLawArray(p["k1"], p["k2"], p["lambda1"], p["lambda2"], p["h1"], p["h2"],
                           nonlinear=nonlinear)
    for t in range(TICKS):
        et, eo = signals(rng, N, 0.05), signals(rng, N, 0.3)
        u = arr.step(et, eo)
        assert_same(u, [s.step(float(et[r]), float(eo[r])) for r, s in enumerate(scal)],
                    "u0", t)


def eso_params(rng):
    e = load_params("anc")["eso"]
    p = {k: varied(rng, e[k], 0.85, 1.1) for k in ("b", "beta01", "beta02", "beta03",
                                                   "delta", "z3_max")}
    p["lambda1"] = varied(rng, e["lambda1"], 0.8, 1.2)
    p["lambda2"] = varied(rng, e["lambda2"], 0.8, 1.2)
    return p


ESO_KEYS = ("b", "beta01", "beta02", "beta03", "lambda1", "lambda2", "delta")


def test_eso_array():
    rng = np.random.default_rng(3)
    p = eso_params(rng)
    p["z3_max"][2] = 5.0  # a small clamp, reached often
    scal = [ESO(*(float(p[k][r]) for k in ESO_KEYS), h=0.005, z3_max=float(p["z3_max"][r]))
            for r in range(N)]
    arr = ESOArray(*(p[k] for k in ESO_KEYS), h=0.005, z3_max=p["z3_max"])
    assert same(arr.radius, [s.radius for s in scal])
    y = np.zeros(N)
    for t in range(TICKS):
        # a wandering pitch (the observer tracks it), noisy, with jumps and specials
        y = y + rng.normal(0.0, 0.002, N)
        y = np.where(rng.random(N) < 0.005, rng.normal(0.0, 0.3, N), y)
        yt = np.where(rng.random(N) < 0.003, np.nan, y)
        u = signals(rng, N, 5.0, special=t % 500 > 480)
        mask = rng.random(N) < 0.8
        if t % 97 == 0:
            z = (signals(rng, N, 0.05), signals(rng, N, 0.3), np.zeros(N))
            arr.reset(*z, mask=mask)
            for r in np.flatnonzero(mask):
                scal[r].reset(z[0][r], z[1][r], z[2][r])
        elif t % 1000 == 999:
            arr.reset()
            for s in scal:
                s.reset()
        else:
            z3 = arr.update(yt, u, mask=mask)
            ref = [s.update(float(yt[r]), float(u[r])) if mask[r] else s.z3
                   for r, s in enumerate(scal)]
            assert_same(z3, ref, "z3 returned", t)
        for name in ("z1", "z2", "z3"):
            assert_same(getattr(arr, name), [getattr(s, name) for s in scal], name, t)
        assert_same(arr.compensation(), [s.compensation() for s in scal], "u_eso", t)


def test_eso_array_refuses_an_unstable_run():
    from scorpio.errors import ConfigError

    rng = np.random.default_rng(4)
    p = eso_params(rng)
    p["beta03"][3] = 1e7
    with pytest.raises(ConfigError, match="unstable"):
        ESOArray(*(p[k] for k in ESO_KEYS), h=0.005, z3_max=p["z3_max"])


@pytest.mark.parametrize("enabled", [True, False])
def test_adaptive_array(enabled):
    rng = np.random.default_rng(5)
    a = load_params("anc")["adaptive"]
    p = {k: varied(rng, a[k]) for k in ("kv0", "kB0", "theta_max", "omega2")}
    p["kB_max"] = p["kB0"] * rng.uniform(1.0, 2.0, N)
    scal = [AdaptiveRegulator(p["kv0"][r], p["kB0"][r], p["kB_max"][r], p["theta_max"][r],
                              p["omega2"][r], enabled=enabled) for r in range(N)]
    arr = AdaptiveRegulatorArray(p["kv0"], p["kB0"], p["kB_max"], p["theta_max"],
                                 p["omega2"], enabled=enabled)
    assert same(arr.omega1, [s.omega1 for s in scal])
    for t in range(TICKS if enabled else 200):
        th = signals(rng, N, 0.1)
        v = signals(rng, N, 3.0)
        # the overflow branches: |ω1 θ| and |ω2 v| at and beyond 700
        if t % 50 == 0:
            th[1] = 700.0 / arr.omega1[1] * rng.choice([-1.0, 1.0, 1.5])
            v[2] = 700.0 / arr.omega2[2] * rng.choice([-1.0, 1.0, 3.0])
        mask = rng.random(N) < 0.8
        if t % 113 == 0:
            arr.reset(mask=mask)
            for r in np.flatnonzero(mask):
                scal[r].reset()
        kv, kb = arr.update(th, v, mask=mask)
        ref = [s.update(float(th[r]), float(v[r])) if mask[r] else (s.k_v, s.k_B)
               for r, s in enumerate(scal)]
        assert_same(kv, [x[0] for x in ref], "k_v", t)
        assert_same(kb, [x[1] for x in ref], "k_B", t)
        assert_same(arr.k_v, [s.k_v for s in scal], "k_v state", t)
        assert_same(arr.k_B, [s.k_B for s in scal], "k_B state", t)


def test_no_warning_from_fallen_runs():
    # inf / NaN inputs (a fallen run keeps being stepped) raise nothing and warn nothing
    import warnings

    rng = np.random.default_rng(6)
    p = eso_params(rng)
    arr = ESOArray(*(p[k] for k in ESO_KEYS), h=0.005, z3_max=p["z3_max"])
    bad = np.array([np.inf, -np.inf, np.nan, 1e308, -1e308, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(5):
            arr.update(bad, bad[::-1])
        fal_array(bad, 0.5, 0.01)
    assert math.isnan(arr.z1[2])


COG_KEYS = ("d0", "mu", "h_max", "c0", "threshold", "theta_o0", "theta_max")


@pytest.mark.parametrize("enabled", [True, False])
def test_cog_array(enabled):
    rng = np.random.default_rng(7)
    c = load_params("anc")["cog"]
    window = 25  # short: the windows fill, slide and recompute exactly many times
    p = {k: varied(rng, c[k]) for k in COG_KEYS}
    p["mu"] = 10.0 ** rng.uniform(-13.0, -9.0, N)  # h = mu / (Σ1 Σ2) below and at h_max
    p["h_max"] = rng.uniform(0.005, 0.05, N)
    p["c0"] = rng.uniform(0.002, 0.05, N)
    p["theta_o0"] = rng.uniform(-0.01, 0.01, N)
    p["theta_max"][3], p["theta_o0"][3], p["c0"][3] = 0.005, 0.0, 0.05  # a bound, reached
    scal = [CoGCompensator(window, *(float(p[k][r]) for k in COG_KEYS), enabled=enabled)
            for r in range(N)]
    arr = CoGCompensatorArray(window, *(p[k] for k in COG_KEYS), enabled=enabled)
    offset = rng.uniform(-0.05, 0.05, N)
    ui = np.zeros(N)
    seen = {"moving": 0, "h_max": 0, "bound": 0}
    for t in range(TICKS if enabled else 200):
        ui = ui + rng.normal(0.0, 1e-4, N)
        ui[3] = 0.05 + 1e-3 * rng.normal()  # run 3: a large integral, pushed to its bound
        th = offset + rng.normal(0.0, 0.01, N)
        if 600 <= t < 700:
            # constant inputs: zero variances (the ssum <= 0 and prod <= 0 branches)
            th[5], ui[5] = 0.01, 0.0
        if t % 400 == 399:
            offset = rng.uniform(-0.05, 0.05, N)
        th = np.where(rng.random(N) < 0.002, np.nan, th)
        active = rng.random(N) < 0.1
        mask = rng.random(N) < 0.85
        if t % 301 == 0:
            arr.reset(mask=mask)
            for r in np.flatnonzero(mask):
                scal[r].reset()
        to = arr.update(ui, th, active, mask=mask)
        ref = [s.update(float(ui[r]), float(th[r]), bool(active[r])) if mask[r]
               else s.theta_o for r, s in enumerate(scal)]
        assert_same(to, ref, "theta_o returned", t)
        for name in ("theta_o", "theta_c", "theta_sigma", "h"):
            assert_same(getattr(arr, name), [getattr(s, name) for s in scal], name, t)
        assert np.array_equal(arr.frozen, [s.frozen for s in scal]), t
        seen["moving"] += int(np.sum((arr.h > 0.0) & (arr.h < arr.h_max)))
        seen["h_max"] += int(np.sum(arr.h == arr.h_max))
        seen["bound"] += int(abs(arr.theta_c[3]) == 0.005)
    if enabled:
        # the test reached the unfrozen update, the h_max bound and the angle bound
        assert min(seen.values()) > 0, seen


# --- the whole ANC over every shipped scenario ----------------------------------------

#: Each shipped scenario shortened (the events moved early) so that the file stays fast;
#: a scenario not listed here runs its first 3 s.
SHORT = {
    "cog_change": {"duration": 5.0, "payload.0.t": 1.5, "payload.1.t": 3.5},
    "drive": {"duration": 6.0},
    "mode_switch": {"duration": 3.0},
    "mode_switch_loaded": {"duration": 3.0},
    "push_150N": {"duration": 3.5},
    "push_loaded": {"duration": 4.0, "push.0.t": 2.5},
    "push_loaded_late": {"duration": 4.0, "payload.0.t": 0.5, "push.0.t": 2.5},
    "stand": {"duration": 2.0},
    "sysid": {"duration": 5.0},
}


class RecordingANC(ANC):
    """The scalar ANC in the runner's closed loop, keeping what it was given."""

    def __init__(self, params):
        super().__init__(params)
        self.inputs: list[tuple[Measurement, Command]] = []
        self.outputs: list[tuple[float, ...]] = []

    def step(self, meas, cmd):
        a = super().step(meas, cmd)
        self.inputs.append((meas, cmd))
        self.outputs.append((a.i_left, a.i_right, *self.telemetry()))
        return a


@pytest.fixture(scope="module")
def recordings():
    """``{scenario: RecordingANC}``: the closed loop of the real FMU and the scalar ANC
    (the runner's own loop) over every shipped scenario."""
    out = {}
    for k, name in enumerate(sorted(scenario_mod.available())):
        ctl = RecordingANC(load_params("anc"))
        res = simulate(name, ctl, seed=k, overrides=SHORT.get(name, {"duration": 3.0}),
                       compute=False)
        assert res.status == "complete" and not res.fell, name
        assert len(ctl.inputs) == res.meta["steps"]
        out[name] = ctl
    return out


def toggled(inputs, periods, turns=()):
    """The same measurements with the balance flag off in ``periods`` (tick ranges) and a
    remote command on inside them (balance -> rest -> balance transitions), and a
    yaw-rate command alone while balancing in ``turns`` (it freezes the CoG update)."""
    out = []
    for k, (m, c) in enumerate(inputs):
        if any(a <= k < b for a, b in periods):
            c = Command(0.3, -0.2, False)
        elif any(a <= k < b for a, b in turns):
            c = Command(0.0, 0.1, True)
        out.append((m, c))
    return out


def as_arrays(seqs):
    """Per-run input sequences (padded to one length by repeating the last tick) as one
    (MeasurementArray, CommandArray) per tick."""
    T = max(len(s) for s in seqs)
    seqs = [s + [s[-1]] * (T - len(s)) for s in seqs]
    ticks = []
    for k in range(T):
        ms = [s[k][0] for s in seqs]
        cs = [s[k][1] for s in seqs]
        f = {name: np.array([getattr(m, name) for m in ms], dtype=np.float64)
             for name in ("acc_x", "acc_z", "gyro_y", "gyro_z", "heading")}
        i = {name: np.array([getattr(m, name) for m in ms], dtype=np.int64)
             for name in ("enc_left", "enc_right")}
        meas = MeasurementArray(ms[0].t, f["acc_x"], f["acc_z"], f["gyro_y"], f["gyro_z"],
                                i["enc_left"], i["enc_right"], f["heading"])
        cmd = CommandArray(np.array([c.v_target for c in cs]),
                           np.array([c.yaw_rate_target for c in cs]),
                           np.array([c.balance for c in cs]))
        ticks.append((meas, cmd))
    return seqs, ticks


def check_block(params, seqs) -> None:
    """One ANCArray of these runs against one scalar ANC per run, every tick: currents and
    telemetry as bits."""
    seqs, ticks = as_arrays(seqs)
    T, n = len(ticks), len(params)
    arr = ANCArray(params)
    arr.reset()
    got = np.empty((T, n, 2 + len(ANC_TELEMETRY)))
    for k, (meas, cmd) in enumerate(ticks):
        il, ir = arr.step(meas, cmd)
        got[k, :, 0], got[k, :, 1] = il, ir
        got[k, :, 2:] = arr.telemetry()
    want = np.empty_like(got)
    for r, p in enumerate(params):
        ctl = ANC(p)
        ctl.reset()
        for k, (m, c) in enumerate(seqs[r]):
            a = ctl.step(m, c)
            want[k, r] = (a.i_left, a.i_right, *ctl.telemetry())
    bad = ~((got.view(np.int64) == want.view(np.int64)) | (np.isnan(got) & np.isnan(want)))
    if bad.any():
        k, r, j = np.argwhere(bad)[0]
        name = ("i_left", "i_right", *ANC_TELEMETRY)[j]
        raise AssertionError(f"run {r}, tick {k}: {name} array {got[k, r, j]!r} "
                             f"!= scalar {want[k, r, j]!r} ({int(bad.sum())} values differ)")
    return want


#: Per-run float parameters changed (one block: they are not structural).
VARIANTS = ({"cog.mu": 1e-13}, {"attitude.k1": 1000.0}, {"eso.beta01": 90.0},
            {"speed.k0": 0.22, "speed.w2": 60.0}, {"steering.k0": 20.0},
            {"adaptive.omega2": 0.2, "adaptive.kB_max": 1.3},
            {"kalman.q_omega": 8e-4}, {"robot.i_max": 12.0}, {"cog.threshold": 1e-4})


def test_anc_array_over_every_shipped_scenario(recordings):
    names = sorted(recordings)
    assert set(names) == set(scenario_mod.available())
    seqs = [recordings[s].inputs for s in names]
    params = [load_params("anc") for _ in names]
    # the parameter variants, each on one of the scenarios' measurements
    for j, over in enumerate(VARIANTS):
        seqs.append(recordings[names[j % len(names)]].inputs)
        params.append(load_params("anc", None, over))
    # balance -> rest -> balance (a remote command during the rest): no shipped scenario
    # has it; the ESO, steering and CoG resets per run
    seqs.append(toggled(recordings["drive"].inputs, [(300, 360), (700, 705)]))
    params.append(load_params("anc", None, {"cog.mu": 1e-12}))
    # and after the CoG compensator has moved (the weight of cog_change at 1.5 s)
    seqs.append(toggled(recordings["cog_change"].inputs, [(760, 770)], [(985, 990)]))
    params.append(load_params("anc", None, {"cog.mu": 1e-14}))
    want = check_block(params, seqs)
    # the CoG compensator had moved when the last run went to rest, and moved again after
    tel = {name: want[:, -1, 2 + j] for j, name in enumerate(ANC_TELEMETRY)}
    assert tel["theta_o"][759] != 0.0 and tel["theta_o"][770] == 0.0
    assert np.any(tel["cog_h"][971:985] > 0.0) and np.all(tel["cog_h"][985:990] == 0.0)
    # the scalar replay of the default runs is the closed loop itself
    for r, s in enumerate(names):
        rec = np.array(recordings[s].outputs)
        assert same(want[: len(rec), r], rec), s


@pytest.mark.parametrize("key, value", [
    ("eso.enabled", False), ("adaptive.enabled", False), ("cog.enabled", False),
    ("attitude.nonlinear", False), ("kalman.acc_comp", True), ("cog.window", 50),
    ("cog.reset_on_rest", False)])
def test_anc_array_structural_settings(recordings, key, value):
    # structural parameters (the ablations, the windows): each setting is a block of its
    # own, built the way the runner builds one
    names = sorted(recordings)
    seqs = [recordings[s].inputs for s in names]
    seqs.append(toggled(recordings["cog_change"].inputs, [(100, 150), (760, 761)],
                        [(900, 905)]))
    params = [load_params("anc", None, {key: value, "attitude.k2": 300.0 + r})
              for r in range(len(seqs))]
    assert len({block_key("anc", p) for p in params}) == 1
    assert block_key("anc", params[0]) != block_key("anc", load_params("anc"))
    assert isinstance(make_controller_array("anc", params), ANCArray)
    check_block(params, seqs)


def test_anc_array_fallen_runs_do_not_disturb(recordings):
    # a fallen run keeps being stepped by the lockstep runner with whatever its plant
    # gives (inf, NaN, huge values): no warning, no exception, and the other runs of the
    # block are exactly their scalar runs
    import warnings

    good = recordings["push_150N"].inputs[:400]
    junk = [Measurement(m.t, *(x * 1e300 if k % 3 else math.nan for x in (
        m.acc_x, m.acc_z, m.gyro_y, m.gyro_z)), 2**62, -(2**62), math.inf)
        for k, (m, _) in enumerate(good)]
    bad = [(junk[k], c) if k >= 100 else (m, c) for k, (m, c) in enumerate(good)]
    seqs, ticks = as_arrays([good, bad, good, bad])
    arr = ANCArray([load_params("anc")] * 4)
    got = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for meas, cmd in ticks:
            il, ir = arr.step(meas, cmd)
            got.append(np.concatenate((il, ir, arr.telemetry().ravel())))
    got = np.array(got)
    ctl = ANC(load_params("anc"))
    want = []
    for m, c in good:
        a = ctl.step(m, c)
        want.append((a.i_left, a.i_right, *ctl.telemetry()))
    want = np.array(want)
    n_tel = len(ANC_TELEMETRY)
    # got's columns: i_left of the 4 runs, i_right of the 4 runs, then each run's telemetry
    for r in (0, 2):
        assert same(got[:, r], want[:, 0]) and same(got[:, 4 + r], want[:, 1])
        assert same(got[:, 8 + r * n_tel: 8 + (r + 1) * n_tel], want[:, 2:])
    # the junk did reach the fallen runs' estimates
    assert not np.all(np.isfinite(got[150:, 8 + n_tel]))
