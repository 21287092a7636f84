"""Error against run time of the 200 mm biaxial test: the c = 0 friction angle (eq. 4) over platen rates and
packings, with the extrapolated quasi-static (I -> 0) limit.

    python benchmarks/biaxial_rates.py run [--rates 2e-3 1e-3 5e-4 2.5e-4] [--seeds 0 1 2]
                                           [--damping-frame affine|absolute] [--size 0.2]
    python benchmarks/biaxial_rates.py report      # table (markdown) and figure from the stored runs

Each run is ``pembjax.scenes.biaxial.biaxial_test`` with the production defaults (Table 1, damping 0.7,
frictionless walls, sigma_3 = 20/30/40 kPa as one batch, eps_a to 10 %, 100 records) on a radius-expansion
sample at porosity 0.18 of the given seed; the process is pinned to one core (the CLI's ``--cpus auto``
for a scene of this size). Stored per run: the c = 0 envelope angle (``friction_angle_deg``), the per-pressure
peak angles, the Mohr-Coulomb fit, the mean floor / top platen force over the loading to the peak, the wall
and CPU times of the test (sample making excluded; samples are cached). Results go to
``benchmarks/results/biaxial_rates.json`` (one entry per key: size, seed, I, damping frame, strain, records).

The limit: for each packing, a least-squares line phi(I) = phi_0 + b I through its rates (the extrapolation
is labelled as such); phi_0 is reported as the mean over the packings with the standard error of that mean,
and each rate's distance from it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results", "biaxial_rates.json")
FIG = os.path.join(HERE, "results", "biaxial_rates.png")
CONF = (20e3, 30e3, 40e3)


def key_of(size, seed, rate, frame, strain, records):
    return f"size={size:g} seed={seed} I={rate:g} frame={frame} strain={strain:g} rec={records}"


def load(path=OUT):
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    return {}


def sample(size, seed, cache):
    """(pos, radii, porosity) of the cached radius-expansion sample (made once per size and seed)."""
    import numpy as np
    from pembjax.scenes.biaxial import biaxial_sample

    os.makedirs(cache, exist_ok=True)
    path = os.path.join(cache, f"biaxial_{size:g}_seed{seed}.npz")
    if os.path.exists(path):
        d = np.load(path)
        return d["pos"], d["radii"]
    pos, r, _ = biaxial_sample(size, seed=seed)
    np.savez(path, pos=pos, radii=r)
    return pos, r


def run(args):
    import pembjax
    from pembjax.runtime.cores import scene_cpus

    scene_cpus("auto", 3000)  # one core, as the CLI's default for a scene of this size
    pembjax.enable_x64()
    import numpy as np
    from pembjax.atomic import write_json
    from pembjax.scenes.biaxial import biaxial_test

    db = load(args.out)
    for rate in args.rates:
        for seed in args.seeds:
            k = key_of(args.size, seed, rate, args.damping_frame, args.strain, args.records)
            if k in db and not args.force:
                print(f"[stored] {k}", flush=True)
                continue
            pos, r = sample(args.size, seed, args.cache)
            w0, c0 = time.perf_counter(), time.process_time()
            res = biaxial_test(
                pos,
                r,
                args.size,
                args.size,
                CONF,
                inertial_number=rate,
                axial_strain=args.strain,
                n_records=args.records,
                damping_frame=args.damping_frame,
            )
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            db[k] = dict(
                key=k,
                size=args.size,
                seed=seed,
                inertial_number=rate,
                damping_frame=args.damping_frame,
                n=int(len(r)),
                friction_angle_deg=float(res.friction_angle_deg),
                peak_friction_angle_deg=res.peak_friction_angle_deg.tolist(),
                mohr_coulomb_friction_angle_deg=float(res.mohr_coulomb_friction_angle_deg),
                cohesion_pa=float(res.cohesion_pa),
                floor_over_top_to_peak=res.floor_over_top_to_peak.tolist(),
                peak_q_pa=res.peak_q.tolist(),
                porosity=float(res.porosity),
                steps=res.steps,
                wall_time_s=wall,
                cpu_time_s=cpu,
                loadavg=os.getloadavg()[0],
                curves=dict(eps_a=np.round(res.axial_strain, 6).tolist(), q=np.round(res.q, 2).tolist()),
            )
            write_json(args.out, db, indent=1)
            print(json.dumps({a: b for a, b in db[k].items() if a != "curves"}), flush=True)


def fit_limit(rows, slowest=3):
    """Per packing: (phi_0 of the least-squares line phi = phi_0 + b I through its ``slowest`` slowest rates,
    b, max residual of that line, phi_0 of a power law phi_0 + c I^p through all its rates, p). The series
    is concave in I (phi - phi_0 ~ I^0.4-0.9 over 6.25e-5 ... 2e-3), so the line through the slowest rates
    is the extrapolation used, and the power law shows how far the limit depends on the model."""
    import numpy as np
    from scipy.optimize import curve_fit

    by_seed = {}
    for o in rows:
        by_seed.setdefault(o["seed"], []).append((o["inertial_number"], o["friction_angle_deg"]))
    out = {}
    for s, pts in sorted(by_seed.items()):
        if len(pts) < 2:
            continue
        I, phi = np.array(sorted(pts)).T
        b, a = np.polyfit(I[:slowest], phi[:slowest], 1)
        res = float(np.max(np.abs(phi[:slowest] - (a + b * I[:slowest]))))
        p0 = pw = float("nan")
        if len(I) >= 4:
            try:
                (p0, _, pw), _ = curve_fit(lambda x, f0, c, q: f0 + c * x**q, I, phi, p0=(a, 100.0, 0.6), maxfev=20000)
            except RuntimeError:
                pass
        out[s] = (float(a), float(b), res, float(p0), float(pw))
    return out


def report(args):
    import numpy as np

    db = load(args.out)
    for frame in sorted({o["damping_frame"] for o in db.values()}):
        rows = [o for o in db.values() if o["damping_frame"] == frame and o["size"] == args.size]
        if not rows:
            continue
        lim = fit_limit(rows)
        phi0 = np.array([v[0] for v in lim.values()])
        m0 = float(phi0.mean()) if len(phi0) else float("nan")
        se0 = float(phi0.std(ddof=1) / np.sqrt(len(phi0))) if len(phi0) > 1 else float("nan")
        print(
            f"\n### damping frame: {frame}, {args.size * 1e3:.0f} mm ({rows[0]['n']} disks, seeds "
            f"{sorted({o['seed'] for o in rows})})\n"
        )
        print(
            "| I (20 kPa) | c = 0 phi per packing [deg] | mean +- std [deg] | mean - phi_0 [deg] | "
            "peak phi 20/30/40, mean [deg] | MC phi / c [deg / kPa], mean | floor/top to peak, min | "
            "wall [s], mean | CPU [s], mean | load |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for rate in sorted({o["inertial_number"] for o in rows}, reverse=True):
            rr = sorted((o for o in rows if o["inertial_number"] == rate), key=lambda o: o["seed"])
            phi = np.array([o["friction_angle_deg"] for o in rr])
            pk = np.mean([o["peak_friction_angle_deg"] for o in rr], axis=0)
            mc = np.mean([o["mohr_coulomb_friction_angle_deg"] for o in rr])
            c = np.mean([o["cohesion_pa"] for o in rr]) / 1e3
            ft = min(min(o["floor_over_top_to_peak"]) for o in rr)
            wall = np.mean([o["wall_time_s"] for o in rr])
            cpu = np.mean([o["cpu_time_s"] for o in rr])
            lavg = np.mean([o["loadavg"] for o in rr])
            sd = phi.std(ddof=1) if len(phi) > 1 else float("nan")
            print(
                f"| {rate:g} | {', '.join(f'{p:.2f}' for p in phi)} | {phi.mean():.2f} +- {sd:.2f} | "
                f"{phi.mean() - m0:+.2f} | {'/'.join(f'{p:.1f}' for p in pk)} | {mc:.1f} / {c:.1f} | {ft:.3f} | "
                f"{wall:.0f} | {cpu:.0f} | {lavg:.1f} |"
            )
        print(
            "\nExtrapolated limit I -> 0 per packing (line through the three slowest rates; power law through "
            "all rates):"
        )
        for s, v in lim.items():
            print(
                f"- seed {s}: {v[0]:.2f} deg (slope {v[1] * 1e-4:.2f} deg per 1e-4, max residual {v[2]:.2f} deg); "
                f"power law {v[3]:.2f} deg (exponent {v[4]:.2f})"
            )
        pw = np.array([v[3] for v in lim.values()])
        print(
            f"- phi_0 = {m0:.2f} +- {se0:.2f} deg (mean +- standard error over {len(phi0)} packings, line); "
            f"power law: {np.nanmean(pw):.2f} deg (range {np.nanmin(pw):.2f} - {np.nanmax(pw):.2f})"
        )
    if args.figure:
        figure(db, args)


def figure(db, args):
    import matplotlib

    matplotlib.use("Agg")  # a benchmark script, not library code: files only
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for frame, mk in (("affine", "o"), ("absolute", "s")):
        rows = [o for o in db.values() if o["damping_frame"] == frame and o["size"] == args.size]
        if not rows:
            continue
        for seed in sorted({o["seed"] for o in rows}):
            rr = sorted((o for o in rows if o["seed"] == seed), key=lambda o: o["inertial_number"])
            ax[0].plot(
                [o["cpu_time_s"] for o in rr],
                [o["friction_angle_deg"] for o in rr],
                mk + "-",
                label=f"{frame}, seed {seed}",
                alpha=0.8,
            )
            ax[1].plot(
                [o["inertial_number"] for o in rr],
                [o["friction_angle_deg"] for o in rr],
                mk + "-",
                label=f"{frame}, seed {seed}",
                alpha=0.8,
            )
        lim = fit_limit(rows)
        if lim:
            m0 = np.mean([v[0] for v in lim.values()])
            ax[1].axhline(m0, ls=":", color="k" if frame == "affine" else "grey")
            ax[0].axhline(m0, ls=":", color="k" if frame == "affine" else "grey")
    for a in ax:
        a.axhline(24.4, color="r", lw=0.8, label="study 24.4 deg")
        a.set_ylabel("c = 0 friction angle, eq. 4 [deg]")
    ax[0].set_xscale("log")
    ax[0].set_xlabel("CPU time of the 3-pressure test, one core [s]")
    ax[1].set_xlabel("inertial number I at 20 kPa [-]")
    ax[1].set_xscale("log")
    ax[1].legend(fontsize=6)
    fig.suptitle(f"{args.size * 1e3:.0f} mm biaxial test: error against run time (dotted: extrapolated I -> 0)")
    fig.tight_layout()
    fig.savefig(args.figure_path, dpi=120)
    print(f"figure: {os.path.relpath(args.figure_path, os.path.dirname(HERE))}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["run", "report"])
    ap.add_argument("--rates", type=float, nargs="+", default=[2e-3, 1e-3, 5e-4, 2.5e-4])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--size", type=float, default=0.2)
    ap.add_argument("--damping-frame", choices=["affine", "absolute"], default="affine", dest="damping_frame")
    ap.add_argument("--strain", type=float, default=0.1)
    ap.add_argument("--records", type=int, default=100)
    ap.add_argument("--force", action="store_true", help="rerun stored runs")
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/pembjax-biaxial-rates"))
    ap.add_argument("--no-figure", action="store_false", dest="figure")
    ap.add_argument("--figure-path", default=FIG)
    args = ap.parse_args(argv)
    run(args) if args.what == "run" else report(args)


if __name__ == "__main__":
    sys.exit(main())
