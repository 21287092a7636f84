"""Which measurement sees ks? The unload-reload loop of the production biaxial test at 200 mm.

    python benchmarks/ks_unload_reload.py [--seeds 0,1,2] [--sigma3 20000] [--at 0.005] [--strain 1e-3] [--speed 1]

The production test (``pembjax.scenes.biaxial.biaxial_test``, its defaults) on the model packings
(``pembjax.calibrate.make_packings``, cached in benchmarks/results/cache/packings) to ``--at`` axial strain,
an unloading of ``--strain`` at ``--speed`` x the platen speed and the reloading
(``unload_reload=dict(at=..., strain=..., speed=...)``), at Table 1 and with one of kn, ks, mu scaled: the unloading
branch's E_ur and nu_ur (``BiaxialResult.unload_reload``) and, for comparison, q and eps_v at ``--at``
(what the calibration's curves see). Per quantity and parameter: the log-log sensitivity
d ln(y) / d ln(theta) (central difference over the scaled runs, the mean over the packings) against the
packings' scatter of y (std over the packings at Table 1), i.e. how many packing standard deviations a
10 % change of the parameter moves y. Raw results: benchmarks/results/ks_unload_reload_at<at>_d<strain>_v<speed>.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CACHE = HERE / "results" / "cache" / "packings"
SCALES = {"ks": (0.5, 0.7, 1.4, 2.0), "kn": (0.7, 1.4), "mu": (0.7, 1.4)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--sigma3", type=float, default=20e3)
    ap.add_argument("--at", type=float, default=0.005)
    ap.add_argument("--strain", type=float, default=1e-3)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--quick", action="store_true", help="one packing (seed 0) instead of three")
    a = ap.parse_args(argv)
    if a.quick:
        a.seeds = "0"
    import pembjax

    pembjax.enable_x64()
    from pembjax import calibrate as cal
    from pembjax.scenes import biaxial as bx

    seeds = [int(s) for s in a.seeds.split(",")]
    packs = cal.make_packings(0.2, seeds, cache_dir=str(CACHE))
    runs = [("ref", 1.0)] + [(n, f) for n, fs in SCALES.items() for f in fs]
    rows = []
    t_all = time.perf_counter()
    for (p, r), s in zip(packs, seeds):
        for name, f in runs:
            th = dict(zip(cal.NAMES, cal.THETA_REF))
            if name != "ref":
                th[name] *= f
            t0 = time.perf_counter()
            res = bx.biaxial_test(
                p,
                r,
                0.2,
                0.2,
                [a.sigma3],
                axial_strain=a.at * 1.02,
                **th,
                unload_reload=dict(at=a.at, strain=a.strain, speed=a.speed),
            )
            u = res.unload_reload
            i0 = u["start"]
            rows.append(
                dict(
                    seed=s,
                    param=name,
                    scale=f,
                    E_ur=float(u["modulus"][0]),
                    nu_ur=float(u["poisson"][0]),
                    q_at=float(res.q[0, i0]),
                    eps_v_at=float(res.volumetric_strain[0, i0]),
                    eps_a_at=float(res.axial_strain[0, i0]),
                    q_end_of_loop=float(res.q[0, u["end"]]),
                    q_turn=float(res.q[0, u["turn"]]),
                    wall_s=time.perf_counter() - t0,
                    steps=int(res.steps["shear"] + res.steps["consolidation"]),
                )
            )
            print(
                f"seed {s} {name} x{f:g}: E_ur {rows[-1]['E_ur'] / 1e6:.2f} MPa, nu_ur {rows[-1]['nu_ur']:.4f}, "
                f"q {rows[-1]['q_at'] / 1e3:.2f} kPa, eps_v {rows[-1]['eps_v_at']:+.5f} ({rows[-1]['wall_s']:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    # sensitivities
    def val(s, name, f, y):
        return next(
            x[y]
            for x in rows
            if x["seed"] == s and x["param"] == (name if f != 1.0 else "ref") and (x["scale"] == f or f == 1.0)
        )

    sens = {}
    for y in ("E_ur", "nu_ur", "q_at", "eps_v_at"):
        ref = np.array([val(s, "ref", 1.0, y) for s in seeds])
        sd = float(np.std(ref, ddof=1)) if len(seeds) > 1 else float("nan")
        sens[y] = dict(mean=float(ref.mean()), packing_std=sd)
        for name, fs in SCALES.items():
            lo, hi = min(fs), max(fs)
            d = np.array([(val(s, name, hi, y) - val(s, name, lo, y)) / np.log(hi / lo) for s in seeds])
            sens[y][name] = dict(
                dy_dlntheta=float(d.mean()),
                dy_dlntheta_std=float(d.std(ddof=1)) if len(d) > 1 else None,
                per_10pct_in_packing_std=float(abs(d.mean()) * np.log(1.1) / sd) if sd > 0 else None,
                by_scale={f"{f:g}": float(np.mean([val(s, name, f, y) for s in seeds])) for f in fs},
            )
    OUT = HERE / "results" / f"ks_unload_reload_at{a.at:g}_d{a.strain:g}_v{a.speed:g}{'_quick' if a.quick else ''}.json"
    out = dict(
        date=time.strftime("%Y-%m-%d %H:%M"),
        seeds=seeds,
        sigma3=a.sigma3,
        at=a.at,
        strain=a.strain,
        speed=a.speed,
        rows=rows,
        sensitivity=sens,
        wall_s=time.perf_counter() - t_all,
    )
    OUT.write_text(json.dumps(out, indent=1))
    for y, d in sens.items():
        print(
            y,
            f"mean {d['mean']:.4g}, packing std {d['packing_std']:.3g};",
            "; ".join(f"{n}: {d[n]['per_10pct_in_packing_std']:.2f} std per 10 %" for n in SCALES),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
