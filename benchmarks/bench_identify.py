"""Benchmark of ``scorpio identify`` (issue 17): the figures of docs/identification.md.

    .venv/bin/python benchmarks/bench_identify.py [--seeds 3] [--no-cross-check]

1. Three robots whose ``L``, ``J_p``, ``K_m``, ``b_motor``, ``b_roll`` are drawn within
   ±25 % of ``fmu/variables.toml`` and whose balance offset (an IMU mounting offset) is
   drawn within ±10 mrad, each run through the 60 s ``sysid`` experiment with sensor noise
   (seed = robot): the identified values against the truth, the 95 % intervals, and the
   closed-loop replay (``--validate``) with the identified and the nominal plant.
2. The same experiment with a 20 mrad IMU mounting offset: the balance offset β − α is
   reported, β and the CoG angle α alone flagged not identifiable.
3. A 20 s ``stand`` log (no excitation): what is flagged.
4. Time of the identification of a 60 s log, the share spent in the FMU (the validation
   runs: the fit itself integrates the equations in numpy, never the FMU), and the ratio
   to scipy's ``least_squares`` on the same residuals (same process, same log).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from scorpio.fmu.variables import default_parameters
from scorpio.pipeline.identify import report as rep
from scorpio.pipeline.sim.runner import simulate

PERTURBED = ("L", "J_p", "K_m", "b_motor", "b_roll")


def draw_robot(seed: int) -> dict[str, float]:
    """A robot within ±25 % of the nominal plant, offset within ±10 mrad."""
    rng = np.random.Generator(np.random.PCG64([seed, 17]))
    nom = default_parameters()
    robot = {k: float(nom[k] * rng.uniform(0.75, 1.25)) for k in PERTURBED}
    robot["imu_pitch_offset"] = float(rng.uniform(-0.01, 0.01))
    return robot


def run(tmp: Path, name: str, scenario: str, seed: int, plant: dict, **kw) -> Path:
    out = tmp / name
    simulate(scenario, "anc", seed=seed, out=out, logs="none", compute=False,
             overrides={f"plant.{k}": v for k, v in plant.items()}, **kw)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--no-cross-check", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-identify-"))
    print("## 1. Perturbed robots, 60 s sysid, noise on\n")
    print("| seed | parameter | truth | identified | error | 95 % interval | inside |")
    print("| ---: | --- | ---: | ---: | ---: | --- | --- |")
    worst = {k: 0.0 for k in PERTURBED}
    worst_off, inside_all, ratios, times, fmu_share = 0.0, True, [], [], []
    for seed in range(args.seeds):
        robot = draw_robot(seed)
        log = run(tmp, f"robot{seed}", "sysid", seed, robot)
        t0 = time.perf_counter()
        res = rep.identify(log)
        t_id = time.perf_counter() - t0
        res["validation"] = rep.validate(res)
        t_all = time.perf_counter() - t0
        times.append(t_id)
        fmu_share.append(res["validation"]["time_s"] / t_all)
        for k in (*PERTURBED, "imu_pitch_offset"):
            p = res["parameters"][k]
            lo, hi = p["ci95"]
            inside = lo <= robot[k] <= hi
            if k == "imu_pitch_offset":
                err = f"{(p['value'] - robot[k]) * 1e3:+.3f} mrad"
                worst_off = max(worst_off, abs(p["value"] - robot[k]))
            else:
                e = p["value"] / robot[k] - 1
                err = f"{100 * e:+.2f} %"
                worst[k] = max(worst[k], abs(e))
            if k in ("L", "J_p", "K_m", "imu_pitch_offset"):
                inside_all &= inside
            print(f"| {seed} | {k} | {robot[k]:.6g} | {p['value']:.6g} | {err} | "
                  f"[{lo:.6g}, {hi:.6g}] | {'yes' if inside else 'NO'} |")
        v = res["validation"]
        ratios.append(v["pitch_ratio"])
        print(f"| {seed} | validation pitch NRMSE | nominal {v['nominal']['pitch_nrmse']:.4f} | "
              f"identified {v['identified']['pitch_nrmse']:.4f} | ratio {v['pitch_ratio']:.3f}"
              f" | displacement {v['identified']['x_nrmse']:.4f} vs "
              f"{v['nominal']['x_nrmse']:.4f} | |")
    print()
    print("worst |error|: " + ", ".join(f"{k} {100 * worst[k]:.2f} %" for k in PERTURBED)
          + f", balance offset {worst_off * 1e3:.3f} mrad")
    print(f"L, J_p, K_m within 3 %: {all(worst[k] <= 0.03 for k in ('L', 'J_p', 'K_m'))}; "
          f"offset within 0.5 mrad: {worst_off <= 5e-4}; truth of L, J_p, K_m, offset inside "
          f"its 95 % interval: {inside_all}")
    print(f"validated replay pitch NRMSE identified/nominal: max {max(ratios):.3f} "
          f"(<= 0.5: {max(ratios) <= 0.5})\n")

    print("## 2. IMU mounting offset 20 mrad (CoG on the axis)\n")
    robot = {**draw_robot(0), "imu_pitch_offset": 0.02}
    res = rep.identify(run(tmp, "mount", "sysid", 0, robot))
    idn = res["identifiability"]
    b = idn["balance_offset"]
    print(f"balance offset beta - alpha: {b['value'] * 1e3:.3f} mrad (truth 20.000, SE "
          f"{b['se'] * 1e3:.3f} mrad, identifiable: {b['identifiable']})")
    for n, label in (("imu_pitch_offset", "mounting offset beta alone"),
                     ("alpha", "CoG angle alpha alone")):
        v = idn["parameters"][n]
        print(f"{label}: scaled SE {v['scaled_se']:.3g}, identifiable: {v['identifiable']}")
    for c in idn["combinations"]:
        print("identifiable combination: " + " ".join(
            f"{v:+.3f} {k}" for k, v in c["components"].items()))
    print()

    print("## 3. stand log (20 s, no excitation)\n")
    res = rep.identify(run(tmp, "stand", "stand", 0, {}))
    print(f"fit: {res['method']['status']} after {res['method']['iterations']} iterations")
    for n, p in res["parameters"].items():
        print(f"{n}: {p['value']:.6g} (nominal {p['nominal']:.6g}), identifiable: "
              f"{p['identifiable']}")
    print()

    print("## 4. Time (60 s log, 2 cores shared)\n")
    print("identification (read, equation error, output error, uncertainty): "
          + ", ".join(f"{t:.1f} s" for t in times) + f" (<= 60 s: {max(times) <= 60})")
    print("share of identify + validate spent in the FMU (the validation's two closed-loop "
          "runs): " + ", ".join(f"{100 * s:.1f} %" for s in fmu_share))
    if not args.no_cross_check:
        log = tmp / "robot0"
        t0 = time.perf_counter()
        a = rep.identify(log, n_boot=50)
        ta = time.perf_counter() - t0
        t0 = time.perf_counter()
        b2 = rep.identify(log, n_boot=50, solver="least_squares")
        tb = time.perf_counter() - t0
        diff = max(abs(a["parameters"][k]["value"] / b2["parameters"][k]["value"] - 1)
                   for k in PERTURBED)
        print(f"block LM {ta:.1f} s vs scipy least_squares (trf, sparse) {tb:.1f} s: ratio "
              f"{tb / ta:.2f}; largest relative difference of the estimates {diff:.2e}; "
              f"costs {a['_']['fit'].cost:.6g} vs {b2['_']['fit'].cost:.6g}")


if __name__ == "__main__":
    main()
