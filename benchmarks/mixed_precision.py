"""The mixed-precision mode's error against float64 (Config.contact_dtype="float32"), on whole scenes.

    python benchmarks/mixed_precision.py run JOB [JOB ...]     # one process; jobs below
    python benchmarks/mixed_precision.py report                # markdown tables from the stored jobs

The mode keeps positions, velocities, the pair geometry and the integration in float64 and runs the contact
law, its per-pair outputs and the force gather in float32. Its rounding (1e-7 of a contact force) is far
below every physical tolerance, but DEM packings are chaotic: a perturbation of 1e-15 m grows to the size of
the motion within a few thousand steps, so after a scene the two modes are two different, equally valid
trajectories. The test is therefore statistical: the mode passes where its results differ from float64's by
no more than float64's own scatter (packings, sample seeds), case by case.

Jobs (each writes ``benchmarks/results/mixed_precision/<job>.json``; a stored job is not rerun unless
``--force``):

- ``forces``: one contact-force evaluation on the settled packings of benchmarks/data (25,047 and 2,657
  disks, as benchmarks/dem_throughput.py builds them): the mixed force on each particle against float64's,
  relative to the largest contact force.
- ``trajectory``: 2,000 undamped steps of the 25,047-disk packing under gravity from the same state: the
  mixed run's parting from float64 beside float64's own parting from a 1e-15 m nudge of one particle.
- ``biaxial:<seed>:<mode>``: the production biaxial test (200 mm radius-expansion sample of ``seed``,
  Table 1, sigma_3 = 20/30/40 kPa, I = 1.25e-4, to 10 %): the study's friction angle (eq. 4, c = 0).
  ``mode`` is ``f64``, ``mixed`` or ``nudged`` (float64, particle 0 of the sample moved by 1e-15 m: the
  difference float64 makes to itself, the yardstick of the chaotic part of a difference).
- ``trapdoor:<seed>:<mode>``: the study's external-surface case of ``pembjax reproduce`` (s = 320 mm,
  b = 100 mm, h = 500 mm, every other option at its default), multilayer sample of ``seed`` (made in
  float64 and shared by the two modes through one lift store): E at delta_max (door held), the verdict,
  theta.

Each process pins itself to one core (the CLI's policy for scenes of this size); run two processes side by
side, one per core, with disjoint jobs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

try:
    from benchmarks import common
except ImportError:  # run as a file: python benchmarks/mixed_precision.py (its folder is on sys.path)
    import common

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results", "mixed_precision")
#: mode -> contact_dtype; "nudged" is float64 with particle 0 of the sample moved by NUDGE_M in x: float64's
#: own sensitivity, the yardstick of the chaotic part of any difference
MODES = {"f64": None, "mixed": "float32", "nudged": None}
NUDGE_M = 1e-15


def parse_mode(mode):
    """``(contact_dtype, nudged particle or None)`` of a mode: ``f64``, ``mixed``, ``nudged`` (= ``f64+n0``)
    or ``<f64|mixed>+n<k>`` (particle k of the sample moved by NUDGE_M in x: a member of the mode's
    ensemble of equally valid trajectories)."""
    if mode in MODES:
        return MODES[mode], (0 if mode == "nudged" else None)
    base, _, k = mode.partition("+n")
    if base not in ("f64", "mixed") or not k.isdigit():
        raise SystemExit(f"unknown mode {mode!r}")
    return MODES[base], int(k)


def _nudge(pos, k):
    pos = pos.copy()
    pos[k, 0] += NUDGE_M
    return pos


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def machine():
    import jax

    return common.machine_info(python=common.versions()["python"], jax=jax.__version__, date=time.strftime("%Y-%m-%d"))


def job_forces():
    import jax.numpy as jnp
    import numpy as np

    build, load = common.sibling("dem_throughput_lib").build, common.sibling("dem_throughput_lib").load
    from pembjax.dem import contact

    out = {}
    for tag in ("n25k", "n2600"):
        p = load(tag)
        cfg, st, pr = build(p, "float64")
        f64 = contact.pair_forces(cfg, pr, st)
        f32 = contact.pair_forces(cfg.replace(contact_dtype="float32"), pr, st)
        scale = float(jnp.max(f64[3]))
        dF = np.asarray(jnp.linalg.norm(f32[0] - f64[0], axis=1))
        Fm = np.asarray(jnp.linalg.norm(f64[0], axis=1))
        big = Fm > 1e-3 * scale
        out[tag] = dict(
            n=cfg.n,
            contacts=int(jnp.sum(f64[3] > 0)),
            max_contact_force_n=scale,
            max_force_error_over_max_contact_force=float(dF.max() / scale),
            median_relative_force_error=float(np.median(dF[big] / Fm[big])),
            max_fn_error_over_max_contact_force=float(jnp.max(jnp.abs(f32[3] - f64[3])) / scale),
            float32_eps=float(np.finfo(np.float32).eps),
        )
        log(
            f"forces {tag}: max |dF| / max fn = {out[tag]['max_force_error_over_max_contact_force']:.2e}, "
            f"median |dF|/|F| = {out[tag]['median_relative_force_error']:.2e}"
        )
    return out


def job_trajectory(n_steps=2000):
    import jax
    import jax.numpy as jnp

    build, load = common.sibling("dem_throughput_lib").build, common.sibling("dem_throughput_lib").load
    from pembjax.dem import engine

    p = load("n25k")
    cfg, st, pr = build(p, "float64")
    run = lambda c, s: jax.jit(engine.make_advance(c), static_argnums=2)(s, pr, n_steps)  # noqa: E731
    a = run(cfg, st)
    b = run(cfg.replace(contact_dtype="float32"), st)
    nudged = st.replace(pos=st.pos.at[0, 0].add(1e-15))
    c = run(cfg, nudged)
    moved = float(jnp.max(jnp.abs(a.pos - st.pos)))
    floor = lambda s: float(jnp.sum(s.wall_fn[:, 0]))  # noqa: E731  (wall 0: the floor; per listed particle)
    out = dict(
        n=cfg.n,
        steps=n_steps,
        max_displacement_m=moved,
        mixed_vs_f64_max_m=float(jnp.max(jnp.abs(b.pos - a.pos))),
        mixed_vs_f64_median_m=float(jnp.median(jnp.abs(b.pos - a.pos))),
        nudged_vs_f64_max_m=float(jnp.max(jnp.abs(c.pos - a.pos))),
        nudged_vs_f64_median_m=float(jnp.median(jnp.abs(c.pos - a.pos))),
        floor_force_mixed_rel=abs(floor(b) / floor(a) - 1),
        floor_force_nudged_rel=abs(floor(c) / floor(a) - 1),
    )
    log(
        f"trajectory: mixed - f64 {out['mixed_vs_f64_max_m']:.2e} m, nudged - f64 {out['nudged_vs_f64_max_m']:.2e} m "
        f"(max displacement {moved:.2e} m)"
    )
    return out


def job_biaxial(seed, mode, cache):
    CONF, sample = common.sibling("biaxial_rates").CONF, common.sibling("biaxial_rates").sample
    from pembjax.scenes.biaxial import biaxial_test

    pos, r = sample(0.2, seed, cache)
    contact_dtype, k = parse_mode(mode)
    if k is not None:
        pos = _nudge(pos, k)
    w0, c0 = time.perf_counter(), time.process_time()
    res = biaxial_test(pos, r, 0.2, 0.2, CONF, contact_dtype=contact_dtype)
    return dict(
        seed=seed,
        mode=mode,
        n=int(len(r)),
        friction_angle_deg=float(res.friction_angle_deg),
        peak_friction_angle_deg=res.peak_friction_angle_deg.tolist(),
        peak_q_pa=res.peak_q.tolist(),
        steps=res.steps,
        wall_time_s=time.perf_counter() - w0,
        cpu_time_s=time.process_time() - c0,
    )


def job_trapdoor(seed, mode, lifts):
    from pembjax.scenes.trapdoor import trapdoor_sample, trapdoor_test

    w0 = time.perf_counter()
    contact_dtype, k = parse_mode(mode)
    if k is not None:
        pos, radii, _ = trapdoor_sample(0.32, 0.5, method="multilayer", seed=seed, lift_store=lifts)
        res = trapdoor_test(s=0.32, b=0.1, h=0.5, sample=(_nudge(pos, k), radii), contact_dtype=contact_dtype)
    else:
        res = trapdoor_test(s=0.32, b=0.1, h=0.5, seed=seed, contact_dtype=contact_dtype, lift_store=lifts)
    sm = res.summary()
    return dict(
        seed=seed,
        mode=mode,
        n=sm["n_particles"],
        efficacy=sm["efficacy"],
        efficacy_moving=sm["efficacy_moving"],
        external_failure_surface=sm["external_failure_surface"],
        theta_deg=sm["theta_deg"],
        k_external=sm["k_external"],
        unit_weight=sm["unit_weight"],
        steps=sm["steps"],
        phase_wall_time_s=sm["wall_time_s"],
        wall_time_s=time.perf_counter() - w0,
    )


def run(args):
    import pembjax
    from pembjax.runtime.cores import scene_cpus

    scene_cpus("auto", 5000)  # one core, as the CLI's default for scenes of these sizes
    pembjax.enable_x64()
    from pembjax.atomic import write_json

    os.makedirs(args.out, exist_ok=True)
    for job in args.jobs:
        path = os.path.join(args.out, job.replace(":", "_") + ".json")
        if os.path.exists(path) and not args.force:
            log(f"[stored] {job}")
            continue
        kind, *rest = job.split(":")
        t0 = time.perf_counter()
        if kind == "forces":
            res = job_forces()
        elif kind == "trajectory":
            res = job_trajectory()
        elif kind == "biaxial":
            res = job_biaxial(int(rest[0]), rest[1], args.cache)
        elif kind == "trapdoor":
            res = job_trapdoor(int(rest[0]), rest[1], args.lifts)
        else:
            raise SystemExit(f"unknown job {job!r}")
        res = dict(job=job, machine=machine(), job_wall_time_s=time.perf_counter() - t0, result=res)
        write_json(path, res, indent=1)
        log(
            f"[done] {job} in {res['job_wall_time_s']:.0f} s: "
            + json.dumps({k: v for k, v in res["result"].items() if not isinstance(v, (dict, list))})
        )


def _stored(out):
    db = {}
    for name in sorted(os.listdir(out)) if os.path.isdir(out) else []:
        if name.endswith(".json"):
            with open(os.path.join(out, name)) as f:
                d = json.load(f)
            db[d["job"]] = d
    return db


def report(args):
    import numpy as np

    db = _stored(args.out)
    lines = []
    if "forces" in db:
        lines += [
            "| packing | N | contacts | max abs(dF) / max fn | median abs(dF) / abs(F) | max abs(d fn) / max fn |",
            "|---|---|---|---|---|---|",
        ]
        for tag, r in db["forces"]["result"].items():
            lines.append(
                f"| {tag} | {r['n']:,} | {r['contacts']:,} | "
                f"{r['max_force_error_over_max_contact_force']:.1e} | "
                f"{r['median_relative_force_error']:.1e} | {r['max_fn_error_over_max_contact_force']:.1e} |"
            )
        lines.append("")
    if "trajectory" in db:
        r = db["trajectory"]["result"]
        lines += [
            f"Trajectory ({r['n']:,} disks, {r['steps']:,} undamped steps, largest displacement "
            f"{r['max_displacement_m']:.1e} m): mixed - float64 max {r['mixed_vs_f64_max_m']:.1e} m (median "
            f"{r['mixed_vs_f64_median_m']:.1e}), floor force {r['floor_force_mixed_rel']:.2%} apart; float64 "
            f"nudged by 1e-15 m - float64 max {r['nudged_vs_f64_max_m']:.1e} m (median "
            f"{r['nudged_vs_f64_median_m']:.1e}), floor force {r['floor_force_nudged_rel']:.2%}.",
            "",
        ]
    for kind, val, fmt in (("biaxial", "friction_angle_deg", "{:.2f}"), ("trapdoor", "efficacy", "{:.3f}")):
        seeds = sorted({int(k.split(":")[1]) for k in db if k.startswith(kind + ":")})
        if not seeds:
            continue
        head = "friction angle (eq. 4, c = 0) [deg]" if kind == "biaxial" else "E at delta_max (held)"
        extra = (
            "" if kind == "biaxial" else " | external surface f64 / mixed / nudged | theta f64 / mixed / nudged [deg]"
        )
        wall = (
            "wall [s] f64 / mixed / nudged"
            if kind == "biaxial"
            else "DEM steps [1e3] (settle + lower + holds) f64 / mixed / nudged | DEM wall [s] f64 / mixed / nudged"
        )
        lines += [
            f"| {kind} seed | {head}: float64 | mixed | mixed - float64 | float64 nudged 1e-15 m - float64 | "
            f"{wall}{extra} |",
            "|---|---|---|---|---|---|" + ("---|---|---|" if extra else ""),
        ]
        diffs, nud, f64s, mixeds = [], [], [], []
        for sd in seeds:
            a, b, c = (db.get(f"{kind}:{sd}:{m}") for m in ("f64", "mixed", "nudged"))
            if not (a and b):
                continue
            a, b, c = a["result"], b["result"], (c or {}).get("result")
            diffs.append(b[val] - a[val])
            f64s.append(a[val])
            mixeds.append(b[val])
            if c:
                nud.append(c[val] - a[val])
            row = (
                f"| {sd} | {fmt.format(a[val])} | {fmt.format(b[val])} | {fmt.format(b[val] - a[val])} | "
                f"{fmt.format(c[val] - a[val]) if c else '-'} | "
            )
            runs = (a, b, c) if c else (a, b)
            if kind == "biaxial":
                row += " / ".join(f"{x['wall_time_s']:.0f}" for x in runs)
            else:  # the DEM phases only (the float64 run made the sample, the others read its lifts)
                row += " / ".join(
                    f"{(x['steps']['settle'] + x['steps']['lower'] + x['steps']['hold']) / 1e3:.0f}" for x in runs
                )
                row += " | " + " / ".join(
                    f"{x['phase_wall_time_s']['settle'] + x['phase_wall_time_s']['lower']:.0f}" for x in runs
                )
            if kind == "trapdoor":
                th = lambda x: "-" if x is None else f"{x:.1f}"  # noqa: E731
                ext = lambda x: "-" if x is None else ("yes" if x["external_failure_surface"] else "no")  # noqa: E731
                row += (
                    f" | {ext(a)} / {ext(b)} / {ext(c)} | {th(a['theta_deg'])} / {th(b['theta_deg'])} / "
                    f"{th(c['theta_deg']) if c else '-'}"
                )
            lines.append(row + " |")
        if len(diffs) > 1:
            d, s64 = np.array(diffs), float(np.std(f64s, ddof=1))
            rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
            lines += [
                "",
                f"{kind}: mixed - float64 {fmt.format(d.mean())} "
                f"+- {fmt.format(d.std(ddof=1) / np.sqrt(len(d)))} "
                f"(mean +- standard error, {len(d)} seeds), rms {fmt.format(rms(d))}, "
                f"largest {fmt.format(np.max(np.abs(d)))} "
                f"= {np.max(np.abs(d)) / s64:.2f} x float64's seed std ({fmt.format(s64)}; mixed's "
                f"{fmt.format(float(np.std(mixeds, ddof=1)))})"
                + (
                    f"; float64 nudged - float64: rms {fmt.format(rms(nud))}, largest "
                    f"{fmt.format(np.max(np.abs(nud)))} ({len(nud)} seeds)"
                    if nud
                    else ""
                )
                + ".",
            ]
        lines.append("")
    for kind, val, fmt in (("biaxial", "friction_angle_deg", "{:.2f}"), ("trapdoor", "efficacy", "{:.3f}")):
        for sd in sorted({int(k.split(":")[1]) for k in db if k.startswith(kind + ":") and "+n" in k}):
            ens = {"f64": [], "mixed": []}
            for k, d in db.items():
                kk = k.split(":")
                if kk[0] == kind and int(kk[1]) == sd:
                    base = "f64" if kk[2] in ("f64", "nudged") or kk[2].startswith("f64+") else "mixed"
                    ens[base].append(d["result"])
            if min(len(v) for v in ens.values()) < 2:
                continue
            lines.append(
                f"Ensemble of {kind} seed {sd} (each member one more particle of the same sample moved "
                f"by 1e-15 m, or none):"
            )
            lines.append("")
            lines.append(
                f"| mode | members | {val} per member | mean +- std | "
                + ("DEM steps [1e3] per member | mean |" if kind == "trapdoor" else "wall [s] mean |")
            )
            lines.append("|---|---|---|---|---|" + ("---|" if kind == "trapdoor" else ""))
            stats = {}
            for m, rs in ens.items():
                v = np.array([r[val] for r in rs])
                stats[m] = (v.mean(), v.std(ddof=1), len(v))
                row = (
                    f"| {m} | {len(v)} | {', '.join(fmt.format(x) for x in v)} | "
                    f"{fmt.format(v.mean())} +- {fmt.format(v.std(ddof=1))} |"
                )
                if kind == "trapdoor":
                    st = [(r["steps"]["settle"] + r["steps"]["lower"] + r["steps"]["hold"]) / 1e3 for r in rs]
                    row += f" {', '.join(f'{x:.0f}' for x in st)} | {np.mean(st):.0f} |"
                else:
                    row += f" {np.mean([r['wall_time_s'] for r in rs]):.0f} |"
                lines.append(row)
            (m1, s1, n1), (m2, s2, n2) = stats["f64"], stats["mixed"]
            se = float(np.sqrt(s1**2 / n1 + s2**2 / n2))
            lines += [
                "",
                f"mixed - float64 (ensemble means): {fmt.format(m2 - m1)} +- {fmt.format(se)} "
                f"({(m2 - m1) / se:+.1f} standard errors).",
                "",
            ]
    machines = {json.dumps(d["machine"], sort_keys=True) for d in db.values()}
    lines.append(
        "Machine(s): "
        + "; ".join(
            f"{m['cpu']} ({m['cores']} cores), jax {m['jax']}, {m['date']}" for m in map(json.loads, sorted(machines))
        )
    )
    print("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["run", "report"])
    ap.add_argument("jobs", nargs="*")
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--force", action="store_true", help="rerun stored jobs")
    ap.add_argument(
        "--cache",
        default=os.path.expanduser("~/.cache/pembjax-biaxial-rates"),
        help="folder of the biaxial samples (benchmarks/biaxial_rates.py's)",
    )
    ap.add_argument(
        "--lifts",
        default=os.path.expanduser("~/.cache/pembjax-mixed-precision-lifts"),
        help="lift store of the trapdoor samples (shared by the two modes)",
    )
    a = ap.parse_args(argv)
    if a.what == "run":
        if not a.jobs:
            ap.error("run needs jobs")
        run(a)
    else:
        report(a)


if __name__ == "__main__":
    main()
