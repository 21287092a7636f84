"""Biaxial friction-angle study, sensitivity table and wall times (issue 4).

    python benchmarks/biaxial_study.py factors      # one factor at a time from the baseline, 100 mm samples
    python benchmarks/biaxial_study.py confirm      # a few 200 mm runs to confirm the factor conclusions
    python benchmarks/biaxial_study.py sensitivity  # phi (peak, MC, c = 0, residual) and E50 vs size and rate
    python benchmarks/biaxial_study.py timing       # 3-pressure run at 200 mm; one calibration gradient; a calibration
    python benchmarks/biaxial_study.py report       # print the tables from the stored runs (no simulation)

Baseline: Table 1 (kn = 2.25e7, ks = 1.5e7 N/m as particle stiffnesses combined in series, mu = 0.7), local
damping 0.7 in PFC's absolute-velocity frame (``damping_frame="absolute"``, not the scene's affine default),
frictionless walls, inertial number 1e-3, radius-expansion sample at porosity 0.18 (seed 0),
sigma_3 = 20/30/40 kPa, eps_a up to 10 %. Every run reports: N, porosity after consolidation, the peak
friction angle by eq. 4 per sigma_3, the Mohr-Coulomb fit over the three peaks (phi, c, standard errors),
the fit through the origin (c = 0), eq. 4 at the residual state (last 10 % of the records), E50 and the
wall time. ``--quick`` shrinks everything (smoke test: 50 mm samples, 2 % strain).

Results are appended to ``--out`` (default benchmarks/results/biaxial_study.json), one entry per run key,
so sections can reuse runs made by other sections (``--reuse``; the stored wall time is then the one of
the original run). Samples are cached in ``--cache`` (the calibration benchmark's cache, same naming).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

try:
    from benchmarks import common
except ImportError:  # run as a file: python benchmarks/biaxial_study.py (its folder is on sys.path)
    import common

import numpy as np

import pembjax

pembjax.enable_x64()

from pembjax import calibrate as bf  # noqa: E402
from pembjax.scenes.biaxial import biaxial_test  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CONF = (20e3, 30e3, 40e3)
BASE = dict(
    size=0.1, seed=0, porosity=0.18, kn=2.25e7, ks=1.5e7, mu=0.7, wall_mu=0.0, damping=0.7, inertial_number=1e-3
)

# one factor at a time: (factor, label, changes from BASE)
FACTORS = [
    ("baseline", "baseline", {}),
    ("seed", "seed 1", dict(seed=1)),
    ("seed", "seed 2", dict(seed=2)),
    ("wall friction", "wall mu 0.35", dict(wall_mu=0.35)),
    ("wall friction", "wall mu 0.7", dict(wall_mu=0.7)),
    ("rate", "I 2e-3", dict(inertial_number=2e-3)),
    ("rate", "I 5e-4", dict(inertial_number=5e-4)),
    ("rate", "I 2.5e-4", dict(inertial_number=2.5e-4)),
    ("rate", "I 1.25e-4", dict(inertial_number=1.25e-4)),
    ("packing", "porosity 0.20", dict(porosity=0.20)),
    ("packing", "porosity 0.22", dict(porosity=0.22)),
    ("damping", "damping 0.3", dict(damping=0.3)),
    ("stiffness", "contact kn = Table 1 (particle x2)", dict(kn=4.5e7, ks=3.0e7)),
    ("mu", "mu 0.5", dict(mu=0.5)),
    ("mu", "mu 0.3", dict(mu=0.3)),
]


def key_of(case, strain, records):
    c = {**BASE, **case}
    return (
        "size={size:g} seed={seed} n={porosity:g} kn={kn:g} ks={ks:g} mu={mu:g} wall_mu={wall_mu:g} "
        "damp={damping:g} I={inertial_number:g}".format(**c)
        + f" strain={strain:g} rec={records}"
    )


def load(path):
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    return {}


def save(path, db):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(db, f, indent=1)
    os.replace(tmp, path)


def run_case(case, args, db):
    """Run (or reuse) one 3-pressure biaxial test; returns the summary dict stored under its key."""
    c = {**BASE, **case}
    if args.quick:
        c["size"] = min(c["size"], 0.05)
    k = key_of(c, args.strain, args.records)
    if args.reuse and k in db and "error" not in db[k]:
        print(f"[reuse] {k}", flush=True)
        return db[k]
    t0 = time.perf_counter()
    ((pos, r),) = bf.make_packings(c["size"], (c["seed"],), porosity=c["porosity"], cache_dir=args.cache)
    t_sample = time.perf_counter() - t0
    out = dict(key=k, case=c, n=int(len(r)), t_sample_s=t_sample, loaded=not args.unloaded)
    try:
        t1 = time.perf_counter()
        res = biaxial_test(
            pos,
            r,
            c["size"],
            c["size"],
            CONF,
            kn=c["kn"],
            ks=c["ks"],
            mu=c["mu"],
            wall_mu=c["wall_mu"],
            damping=c["damping"],
            inertial_number=c["inertial_number"],
            axial_strain=args.strain,
            n_records=args.records,
            consolidation_steps=40000,
            damping_frame="absolute",
        )  # this study is of PFC's convention (biaxial.md)
        t_run = time.perf_counter() - t1
    except RuntimeError as e:  # consolidation did not converge: report, do not hide
        out["error"] = str(e)
        print(f"[error] {k}: {e}", flush=True)
        db[k] = out
        save(args.out, db)
        return out
    out.update(
        porosity=res.porosity,
        peak_phi_deg=res.peak_friction_angle_deg.tolist(),
        mc_phi_deg=res.mohr_coulomb_friction_angle_deg,
        mc_phi_se_deg=res.mohr_coulomb_friction_angle_se_deg,
        mc_c_pa=res.cohesion_pa,
        mc_c_se_pa=res.cohesion_se_pa,
        origin_phi_deg=res.friction_angle_deg,
        origin_phi_se_deg=res.friction_angle_se_deg,
        residual_phi_deg=res.residual_friction_angle_deg.tolist(),
        peak_q_pa=res.peak_q.tolist(),
        residual_q_pa=res.residual_q.tolist(),
        e50_pa=res.initial_modulus.tolist(),
        peak_strain=[float(res.axial_strain[i, int(np.argmax(res.q[i]))]) for i in range(len(CONF))],
        inertial_number=res.inertial_number.tolist(),
        platen_speed=res.platen_speed,
        steps=res.steps,
        wall_time_s=dict(res.wall_time_s, total=t_run),
        curves=dict(eps_a=res.axial_strain.tolist(), q=res.q.tolist(), eps_v=res.volumetric_strain.tolist()),
    )
    if res.sigma1_floor is not None:  # sigma_1 from the floor: the inertial / damping share of the platen force
        s1f = res.sigma1_floor
        qf = s1f - res.sigma3
        ipf = qf.argmax(axis=1)
        rows_ = np.arange(len(CONF))
        ip = res.q.argmax(axis=1)
        out.update(
            peak_phi_floor_deg=np.degrees(
                np.arcsin(qf[rows_, ipf] / (s1f[rows_, ipf] + res.sigma3[rows_, ipf]))
            ).tolist(),
            floor_over_top_at_peak=(s1f[rows_, ip] / res.sigma1[rows_, ip]).tolist(),
            floor_over_top_mean=(s1f[:, 1:].mean(axis=1) / res.sigma1[:, 1:].mean(axis=1)).tolist(),
        )
        out["curves"]["sigma1_floor"] = s1f.tolist()
    db[k] = out
    save(args.out, db)
    print(json.dumps({kk: v for kk, v in out.items() if kk != "curves"}), flush=True)
    return out


def row(label, o):
    if "error" in o:
        return f"| {label} | {o['n']} | - | {o['error'][:60]} |"
    pk = "/".join(f"{x:.1f}" for x in o["peak_phi_deg"])
    rs = "/".join(f"{x:.1f}" for x in o["residual_phi_deg"])
    e50 = "/".join(f"{x / 1e6:.1f}" for x in o["e50_pa"])
    star = " *" if o.get("loaded") else ""
    return (
        f"| {label} | {o['n']} | {o['porosity']:.3f} | {pk} | {o['mc_phi_deg']:.1f} +/- {o['mc_phi_se_deg']:.1f} | "
        f"{o['mc_c_pa'] / 1e3:.1f} +/- {o['mc_c_se_pa'] / 1e3:.1f} | {o['origin_phi_deg']:.1f} +/- "
        f"{o['origin_phi_se_deg']:.1f} | {rs} | {e50} | {o['wall_time_s']['total']:.0f}{star} |"
    )


HEADER = (
    "| run | N | porosity (consolidated) | peak phi eq. 4 at 20/30/40 kPa [deg] | MC phi [deg] | MC c [kPa] | "
    "phi through origin [deg] | residual phi eq. 4 at 20/30/40 [deg] | E50 at 20/30/40 [MPa] | wall [s] |\n"
    "|---|---|---|---|---|---|---|---|---|---|"
)


def section_factors(args, db):
    print(HEADER)
    lines = []
    for factor, label, ch in FACTORS:
        if args.only and label not in args.only:
            continue
        o = run_case(ch, args, db)
        lines.append(row(f"{factor}: {label}", o))
        print(lines[-1], flush=True)
    print("\n" + HEADER + "\n" + "\n".join(lines))


def section_confirm(args, db):
    # the factor runs at 100 mm single out the rate x local damping (a drag on the particles' absolute
    # velocity); these confirm it at the study's size (the 200 mm baseline and I = 5e-4 are in 'sensitivity')
    cases = [
        ("200 mm, damping 0.3", dict(size=0.2, damping=0.3)),
        ("200 mm, I 2.5e-4", dict(size=0.2, inertial_number=2.5e-4)),
        ("200 mm, I 1.25e-4", dict(size=0.2, inertial_number=1.25e-4)),
        ("200 mm, mu 0.5", dict(size=0.2, mu=0.5)),
        ("200 mm, I 5e-4, damping 0.3", dict(size=0.2, inertial_number=5e-4, damping=0.3)),
    ]
    lines = []
    for label, ch in cases:
        if args.only and label not in args.only:
            continue
        lines.append(row(label, run_case(ch, args, db)))
        print(lines[-1], flush=True)
    print("\n" + HEADER + "\n" + "\n".join(lines))


def section_sensitivity(args, db):
    lines = []
    for size in args.sizes:
        for I in args.rates:
            label = f"{size * 1e3:.0f} mm, I = {I:g}"
            if args.only and label not in args.only:
                continue
            o = run_case(dict(size=size, inertial_number=I), args, db)
            lines.append(row(label, o))
            print(lines[-1], flush=True)
    print("\n" + HEADER + "\n" + "\n".join(lines))


def section_timing(args, db):
    # 1) one 3-pressure biaxial run at 200 mm (reuses the sensitivity/confirm run if --reuse)
    o = run_case(dict(size=0.2), args, db)
    if "error" not in o:
        print(
            f"200 mm 3-pressure run: N = {o['n']}, steps {o['steps']}, times {o['wall_time_s']}, "
            f"sample {o['t_sample_s']:.1f} s",
            flush=True,
        )
    # 2) calibration: gradient + whole calibration at the calibration's sample size (60 mm, 262 disks)
    cal = common.sibling("calibration")  # benchmarks/calibration.py
    ns = argparse.Namespace(
        size=0.03 if args.quick else 0.06,
        strain=0.01,
        ensemble=1,
        start="1.4,0.6,0.65",
        iters=2 if args.quick else 20,
        cache=args.cache,
        quick=args.quick,
    )
    t0 = time.perf_counter()
    out = cal.acceptance(ns)
    out["t_section_s"] = time.perf_counter() - t0
    out["loaded"] = not args.unloaded
    db["timing:calibration"] = {k: v for k, v in out.items() if k != "history"}
    save(args.out, db)
    print(
        f"calibration ({out['n']} disks): compile {out['t_compile_s']:.1f} s, loss+grad {out['t_grad_s']:.2f} s, "
        f"primal {out['t_primal_s']:.2f} s, calibration {out['t_calibration_s']:.1f} s in {out['evals']} evals",
        flush=True,
    )


def section_report(args, db):
    """Print the tables from the stored runs (no simulation)."""
    by_case = {}
    for k, o in db.items():
        if k.startswith("timing:") or "case" not in o:
            continue
        by_case[k] = o
    print("## factors (100 mm)\n" + HEADER)
    for factor, label, ch in FACTORS:
        k = key_of({**ch}, args.strain, args.records)
        if k in by_case:
            print(row(f"{factor}: {label}", by_case[k]))
    seeds = [
        by_case[k]
        for k in (key_of(dict(seed=sd), args.strain, args.records) for sd in (0, 1, 2))
        if k in by_case and "error" not in by_case[k]
    ]
    if len(seeds) > 1:
        sd = lambda xs: np.std(np.asarray(xs, float), axis=0, ddof=1)  # noqa: E731
        g = lambda name: [o[name] for o in seeds]  # noqa: E731
        print(
            f"\nseed noise ({len(seeds)} packings, sample standard deviation): peak phi "
            f"{'/'.join(f'{x:.2f}' for x in sd(g('peak_phi_deg')))} deg, "
            f"MC phi {float(sd(g('mc_phi_deg'))):.2f} deg, "
            f"MC c {float(sd(g('mc_c_pa'))) / 1e3:.2f} kPa, c = 0 phi {float(sd(g('origin_phi_deg'))):.2f} deg, "
            f"residual phi {'/'.join(f'{x:.2f}' for x in sd(g('residual_phi_deg')))} deg, E50 "
            f"{'/'.join(f'{x / 1e6:.2f}' for x in sd(g('e50_pa')))} MPa, porosity {float(sd(g('porosity'))):.4f}"
        )
    kb = key_of({}, args.strain, args.records)
    if kb in by_case and len(seeds) > 1:
        b = by_case[kb]
        noise_0 = float(np.std([o["origin_phi_deg"] for o in seeds], ddof=1))
        print(
            "\n## changes from the baseline (100 mm)\n"
            "| factor | change of peak phi 20/30/40 [deg] | change of c = 0 phi [deg] | "
            "c = 0 change / its seed noise |\n|---|---|---|---|"
        )
        for factor, label, ch in FACTORS:
            k = key_of({**ch}, args.strain, args.records)
            if factor in ("baseline", "seed") or k not in by_case or "error" in by_case[k]:
                continue
            o = by_case[k]
            dp = np.asarray(o["peak_phi_deg"]) - np.asarray(b["peak_phi_deg"])
            d0 = o["origin_phi_deg"] - b["origin_phi_deg"]
            print(f"| {factor}: {label} | {'/'.join(f'{x:+.1f}' for x in dp)} | {d0:+.1f} | {abs(d0) / noise_0:.1f}x |")
    print("\n## all runs by size and rate (baseline otherwise)\n" + HEADER)
    base_keys = {kk: v for kk, v in BASE.items() if kk not in ("size", "inertial_number")}
    for k, o in sorted(by_case.items(), key=lambda kv: (kv[1]["case"]["size"], -kv[1]["case"]["inertial_number"])):
        c = o["case"]
        diff = {kk: c[kk] for kk in base_keys if c[kk] != BASE[kk]}
        label = f"{c['size'] * 1e3:.0f} mm, I = {c['inertial_number']:g}" + (f", {diff}" if diff else "")
        print(row(label, o))
    print(
        "\n## steps and wall times\n| run | N | consolidation steps | shear steps | consolidation [s] | shear [s] | "
        "sample generation [s] |\n|---|---|---|---|---|---|---|"
    )
    for k, o in sorted(by_case.items(), key=lambda kv: (kv[1]["case"]["size"], -kv[1]["case"]["inertial_number"])):
        if "error" in o:
            continue
        c, w = o["case"], o["wall_time_s"]
        print(
            f"| {c['size'] * 1e3:.0f} mm I={c['inertial_number']:g} mu={c['mu']:g} wall_mu={c['wall_mu']:g} "
            f"n={c['porosity']:g} seed={c['seed']} damp={c['damping']:g} kn={c['kn']:g} | {o['n']} | "
            f"{o['steps']['consolidation']} | {o['steps']['shear']} | {w['consolidation']:.1f} | {w['shear']:.1f} | "
            f"{o['t_sample_s']:.1f} |"
        )
    print(
        "\n## sigma_1 from the floor vs the top platen\n| run | peak phi eq. 4, top platen [deg] | "
        "peak phi eq. 4, floor [deg] | F_floor / F_top at the peak | mean F_floor / F_top |\n|---|---|---|---|---|"
    )
    for k, o in sorted(by_case.items(), key=lambda kv: (kv[1]["case"]["size"], -kv[1]["case"]["inertial_number"])):
        if "peak_phi_floor_deg" not in o:
            continue
        c = o["case"]
        f = lambda xs, p=1: "/".join(f"{x:.{p}f}" for x in xs)  # noqa: E731
        print(
            f"| {c['size'] * 1e3:.0f} mm I={c['inertial_number']:g} mu={c['mu']:g} wall_mu={c['wall_mu']:g} "
            f"damp={c['damping']:g} | {f(o['peak_phi_deg'])} | {f(o['peak_phi_floor_deg'])} | "
            f"{f(o['floor_over_top_at_peak'], 3)} | {f(o['floor_over_top_mean'], 3)} |"
        )
    # rate series (baseline otherwise): linear fit in I, phi = phi_0 + b I, and its intercept (an
    # extrapolation to the quasi-static limit, labelled as such)
    print(
        "\n## rate series: linear fit phi = phi_0 + b I over the runs at each size (extrapolation to I -> 0)\n"
        "| size | I values | c = 0 phi at each I [deg] | phi_0 (c = 0) [deg] | b [deg per 1e-3] | "
        "max residual [deg] | "
        "peak phi eq. 4 at 20/30/40, phi_0 [deg] |\n|---|---|---|---|---|---|---|"
    )
    series = {}
    for k, o in by_case.items():
        c = o["case"]
        if "error" in o or any(c[kk] != BASE[kk] for kk in base_keys):
            continue
        series.setdefault(c["size"], []).append(o)
    for size, runs in sorted(series.items()):
        if len(runs) < 2:
            continue
        runs.sort(key=lambda o: o["case"]["inertial_number"])
        I = np.array([o["case"]["inertial_number"] for o in runs])
        y = np.array([o["origin_phi_deg"] for o in runs])
        A = np.c_[np.ones_like(I), I]
        (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
        P = np.array([o["peak_phi_deg"] for o in runs])
        a_p = np.linalg.lstsq(A, P, rcond=None)[0][0]
        print(
            f"| {size * 1e3:.0f} mm | {', '.join(f'{x:g}' for x in I)} | {', '.join(f'{x:.1f}' for x in y)} | "
            f"{a:.1f} | {b * 1e-3:.2f} | {np.max(np.abs(A @ [a, b] - y)):.2f} | "
            f"{'/'.join(f'{x:.1f}' for x in a_p)} |"
        )
    if "timing:calibration" in db:
        t = db["timing:calibration"]
        print(f"\ncalibration: {json.dumps({k: v for k, v in t.items() if k != 'profile'})}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("section", choices=["factors", "confirm", "sensitivity", "timing", "report"])
    ap.add_argument("--out", default=os.path.join(HERE, "results", "biaxial_study.json"))
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/pembjax-calibration"))
    ap.add_argument("--quick", action="store_true", help="smoke test: 50 mm samples, 2 %% strain")
    ap.add_argument("--reuse", action="store_true", help="reuse stored runs with the same key")
    ap.add_argument("--only", nargs="*", help="run only these labels")
    ap.add_argument("--strain", type=float, default=None, help="final axial strain (default 0.1; quick 0.02)")
    ap.add_argument("--records", type=int, default=50)
    ap.add_argument("--sizes", type=float, nargs="*", default=[0.1, 0.2, 0.3], help="sensitivity: sample sides [m]")
    ap.add_argument("--rates", type=float, nargs="*", default=[1e-3, 5e-4], help="sensitivity: inertial numbers")
    ap.add_argument("--unloaded", action="store_true", help="mark timings as taken on an otherwise idle machine")
    args = ap.parse_args()
    if args.strain is None:
        args.strain = 0.02 if args.quick else 0.1
    if args.quick and args.out == ap.get_default("out"):
        args.out = os.path.join(tempfile.gettempdir(), "biaxial_study_quick.json")
    db = load(args.out)
    {
        "factors": section_factors,
        "confirm": section_confirm,
        "sensitivity": section_sensitivity,
        "timing": section_timing,
        "report": section_report,
    }[args.section](args, db)


if __name__ == "__main__":
    main()
