"""Benchmarks of the trapdoor scene (issue 5): the speed-halving check and a reduced-scale grid.

    python benchmarks/trapdoor.py speed [--s 0.12 --b 0.04 --h 0.1 --delta 0.002 --stages 4]
        one reduced case at the default speed (inertial number 1e-4), at half that speed, and at the
        default speed with another sample seed (the noise scale): E at the held stages, differences,
        I, steps, wall time.
    python benchmarks/trapdoor.py grid [--scale 0.25 --h 0.1,0.15]
        ``pembjax trapdoor-grid`` on the study's spacings and cap width scaled by ``--scale`` (resumable:
        rerun to continue), with per-case wall time, particle counts and steps, and an estimate for the
        study's full grid (s in {320, 450, 650} mm x h in {100, ..., 600} mm) from the measured cost per
        particle-step.

    python benchmarks/trapdoor.py study --grid-dir DIR [--speed-pair DEFAULT_CASE,HALF_CASE ...]
        runs nothing: tabulates the finished cases of the study's grid in DIR (``pembjax trapdoor-grid
        --report``; DIR/cases/<case>/ may be links to case folders of several grid runs) with per-case
        cost (s per particle-step, wall time of sample / settle / lowering + holds), the study's
        statement case by case, an ESTIMATE for the cases not finished (from the finished cases' costs),
        and, with ``--speed-pair`` (repeatable), the held E(delta) of a case at the default and at half the
        speed (two case folders of the same sample seed), pooled over the pairs.

    python benchmarks/trapdoor.py seeds --grid-dir DIR [--seeds 0,1,2]
        runs nothing: the study's grid in DIR with every listed sample seed (``pembjax trapdoor-grid
        --report --seed``; the cases run with ``--seed 0,1,2`` or as one grid per seed in the same DIR),
        per case (s, h) the seeds that found an external surface, theta and k along it (mean +- std over
        those seeds), E mean +- std over the seeds, then the arching models fitted with ``pembjax
        arching-fit`` to the seed-mean efficacies with the pooled seed std as the error of every case
        (trapdoor_grid_seed_mean.csv), beside the same fits with the plateau scatter of every run as the
        error.

Each section prints a markdown table and writes ``<out>/trapdoor_<section>.json`` (default out:
``pembjax-bench-trapdoor`` in the system's temporary folder; paths in the JSON are written relative to the
working directory, the interpreter as ``python``). Results are in benchmarks/trapdoor.md. Run pinned and niced on a shared
machine (``nice -n 5 taskset -c 1 python benchmarks/trapdoor.py ...``); the wall times then include the
other users' load, which the tables mark.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

import pembjax

pembjax.enable_x64()

from pembjax.scenes import trapdoor as T  # noqa: E402
from pembjax.scenes.trapdoor import case_name  # noqa: E402

STUDY_S = (0.32, 0.45, 0.65)
STUDY_B = 0.1
STUDY_H = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)


def machine():
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return dict(cpu=cpu, cores=os.cpu_count(), affinity=sorted(os.sched_getaffinity(0)),
                loadavg=[round(x, 2) for x in load])


def _speed_run(args, common, seed, factor, v_default, samples):
    """One run of the speed section, cached as JSON in <out>/speed_runs (the benchmark resumes)."""
    key = dict(s=args.s, b=args.b, h=args.h, seed=seed, factor=factor, **common)
    name = f"s{args.s:g}_b{args.b:g}_h{args.h:g}_d{args.delta:g}_st{args.stages}_seed{seed}_x{factor:g}.json"
    path = os.path.join(args.out, "speed_runs", name)
    if os.path.exists(path):
        with open(path) as f:
            rec = json.load(f)
        if rec["key"] == json.loads(json.dumps(key)):
            return rec
    kw = dict(common, seed=seed)
    if factor != 1.0:
        kw["speed"] = factor * v_default
    t0 = time.perf_counter()
    if seed not in samples:      # the same sample (and so the same settled state) for both speeds
        pos, radii, _ = T.trapdoor_sample(args.s, args.h, method=args.sample, seed=seed)
        samples[seed] = ((pos, radii), time.perf_counter() - t0)
    t0 = time.perf_counter()
    r = T.trapdoor_test(args.s, args.h, args.b, sample=samples[seed][0], **kw)
    wall = time.perf_counter() - t0
    rec = dict(key=key, name=f"seed {seed}, {'default' if factor == 1.0 else f'{factor:g} x default'}",
               seed=seed, factor=factor, speed=r.speed, inertial_number=r.inertial_number,
               n_particles=r.n_particles, held_delta=r.held_delta.tolist(), held_efficacy=r.held_efficacy.tolist(),
               held_support=r.held_support.tolist(), efficacy_moving_final=float(r.efficacy[-1]), steps=r.steps,
               wall_time_s=wall, wall_parts=r.wall_time_s, sample_wall_time_s=samples[seed][1],
               loadavg_end=machine()["loadavg"])
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(rec, f, indent=2, default=float)
    print(f"[speed] {rec['name']}: v = {r.speed * 1e3:.3g} mm/s, I = {r.inertial_number:.3g}, "
          f"E held = {np.round(r.held_efficacy, 4).tolist()}, {wall:.0f} s", file=sys.stderr, flush=True)
    return rec


def speed(args):
    common = dict(delta_max=args.delta, stages=args.stages, n_records=args.records, sample_method=args.sample,
                  hold=True, inertial_number_target=args.inertial_number)
    seeds = [int(x) for x in args.seeds.split(",")]
    out = dict(case=dict(s=args.s, b=args.b, h=args.h, **common), seeds=seeds, machine_start=machine(), runs=[])
    samples = {}
    for seed in seeds:
        d = _speed_run(args, common, seed, 1.0, None, samples)
        hf = _speed_run(args, common, seed, 0.5, d["speed"], samples)
        out["runs"] += [d, hf]
    E_d = np.array([r["held_efficacy"] for r in out["runs"][0::2]])
    E_h = np.array([r["held_efficacy"] for r in out["runs"][1::2]])
    diff = E_h - E_d
    n = len(seeds)
    out["diff_half_minus_default"] = diff.tolist()
    out["mean_diff"] = diff.mean(0).tolist()
    out["se_diff"] = (diff.std(0, ddof=1) / np.sqrt(n)).tolist() if n > 1 else None
    out["seed_std_default"] = E_d.std(0, ddof=1).tolist() if n > 1 else None
    _dump(args, "speed", out)
    print(speed_table(out))


def speed_table(out):
    runs = out["runs"]
    c = out["case"]
    n = len(out["seeds"])
    lines = [f"case s = {c['s'] * 1e3:g} mm, b = {c['b'] * 1e3:g} mm, h = {c['h'] * 1e3:g} mm, "
             f"{runs[0]['n_particles']} disks ({c['sample_method']}, seeds {out['seeds']}), delta "
             f"{c['delta_max'] * 1e3:g} mm in {c['stages']} held stages; E at equilibrium after each stage", "",
             "| delta [mm] | " + " | ".join(f"E {r['name']}" for r in runs) +
             " | mean (half - default) | its std. error | seed-to-seed std of E (default) |",
             "|---" * (len(runs) + 4) + "|"]
    for k, dl in enumerate(runs[0]["held_delta"]):
        vals = " | ".join(f"{r['held_efficacy'][k]:.4f}" for r in runs)
        se = "-" if out["se_diff"] is None else f"{out['se_diff'][k]:.4f}"
        sd = "-" if out["seed_std_default"] is None else f"{out['seed_std_default'][k]:.4f}"
        lines.append(f"| {dl * 1e3:.2f} | {vals} | {out['mean_diff'][k]:+.4f} | {se} | {sd} |")
    lines += ["", "| run | disks | speed [mm/s] | I | lowering steps | hold steps | settle steps | "
              "wall: lowering + holds [s] | wall: settle [s] | wall: run [s] | load avg at end |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        st = r["steps"]
        lines.append(f"| {r['name']} | {r['n_particles']} | {r['speed'] * 1e3:.3g} | {r['inertial_number']:.2g} | "
                     f"{st['lower']} | {st['hold']} | {st['settle']} | {r['wall_parts']['lower']:.0f} | "
                     f"{r['wall_parts']['settle']:.0f} | {r['wall_time_s']:.0f} | {r['loadavg_end']} |")
    if n > 1:
        lines += ["", f"({n} seeds: the first run of the process includes JIT compilation.)"]
    return "\n".join(lines)


def grid(args):
    sc = float(args.scale)
    S = [round(s * sc, 6) for s in STUDY_S]
    b = round(STUDY_B * sc, 6)
    H = [float(x) for x in args.h.split(",")]
    delta = round(0.01725 * sc, 7) if args.delta is None else args.delta
    folder = os.path.join(args.out, f"grid_scale{sc:g}")
    cmd = [sys.executable, "-m", "pembjax.cli", "trapdoor-grid", "--s", ",".join(map(str, S)), "--b", str(b),
           "--h", ",".join(map(str, H)), "--delta", str(delta), "--stages", str(args.stages), "--records",
           str(args.records), "--sample", args.sample, "--inertial-number", str(args.inertial_number),
           "--out", folder, "--json"]
    m0 = machine()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr[-4000:])
        raise SystemExit(p.returncode)
    res = json.loads(p.stdout)
    out = dict(scale=sc, s=S, b=b, h=H, delta=delta, stages=args.stages, sample=args.sample, command=cmd,
               machine_start=m0, machine_end=machine(), grid_wall_time_s=time.perf_counter() - t0, cases=res["cases"],
               agrees_with_study=res["agrees_with_study"], files=res["files"])
    out["estimate"] = estimate(out["cases"], args)
    _dump(args, "grid", out)
    print(grid_table(out))


def estimate(cases, args):
    """Cost per particle-step from the measured cases, applied to the full grid (an ESTIMATE).

    Particle count ~ s h (the measured disks per m^2); lowering steps = 17.25 mm / (v dt) with the
    default speed v = min(c h^1.5, lag limit) (I = 1e-4 gives v ~ h^1.5; c fitted to the measured
    cases); settle + hold steps per case = the measured mean (they depend weakly on size here). The cost
    per particle-step of small cells is inflated by per-chunk overheads, so this errs high.
    """
    rate = [c["wall_time_s"] / (c["n_particles"] * c["steps"]) for c in cases if c["wall_time_s"]]
    per_area = float(np.mean([c["n_particles"] / (c["s"] * c["h"]) for c in cases]))
    other = float(np.mean([c["steps"] - c["lower_steps"] for c in cases]))
    coef = float(np.median([c["speed"] / c["h"] ** 1.5 for c in cases]))
    v_lag = T.speed_for_lag(0.01 * 0.01725)
    rows = []
    for s in STUDY_S:
        for h in STUDY_H:
            n = per_area * s * h
            v = min(coef * h ** 1.5, v_lag)
            steps = 0.01725 / (v * T.DT) + other
            rows.append(dict(s=s, h=h, n_particles=int(n), speed=v, steps=int(steps),
                             wall_time_s=float(np.median(rate) * n * steps)))
    return dict(seconds_per_particle_step=float(np.median(rate)), rate_range=[float(min(rate)), float(max(rate))],
                particles_per_m2=per_area, settle_hold_steps=other, speed_coefficient=coef, cases=rows,
                total_wall_time_s=float(sum(r["wall_time_s"] for r in rows)))


def grid_table(out):
    lines = [f"scale {out['scale']:g}: s = {[x * 1e3 for x in out['s']]} mm, b = {out['b'] * 1e3:g} mm, "
             f"delta = {out['delta'] * 1e3:g} mm, {out['stages']} held stages, {out['sample']} samples; "
             f"DEM vs 'h > s - b': {out['agrees_with_study']}", "",
             "| s [mm] | h [mm] | disks | E | E before | external | theta [deg] | h > s - b | agrees | "
             "E inclined | E Terzaghi | I | steps | wall [s] |", "|---" * 14 + "|"]
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    for c in out["cases"]:
        lines.append(f"| {c['s'] * 1e3:g} | {c['h'] * 1e3:g} | {c['n_particles']} | {c['E']:.4f} | "
                     f"{c['E_initial']:.4f} | {c['external_failure_surface']} | {f(c['theta_deg'], '.1f')} | "
                     f"{c['h_gt_s_minus_b']} | {c['agrees_with_study']} | {f(c['E_inclined'], '.4f')} | "
                     f"{f(c['E_terzaghi'], '.4f')} | {c['inertial_number']:.2g} | {c['steps']} | "
                     f"{f(c['wall_time_s'], '.0f')} |")
    e = out["estimate"]
    lines += ["", f"grid wall time {out['grid_wall_time_s']:.0f} s (load avg {out['machine_start']['loadavg']} "
              f"-> {out['machine_end']['loadavg']})", "",
              f"ESTIMATE for the study's full grid from {e['seconds_per_particle_step']:.3g} s per particle-step "
              f"(range {e['rate_range'][0]:.3g}-{e['rate_range'][1]:.3g}), {e['particles_per_m2']:.0f} disks/m^2, "
              f"{e['settle_hold_steps']:.0f} settle+hold steps per case: total {e['total_wall_time_s'] / 3600:.1f} h", "",
              "| s [mm] | h [mm] | disks (est.) | steps (est.) | wall [h] (est.) |", "|---|---|---|---|---|"]
    for r in e["cases"]:
        lines.append(f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['n_particles']} | {r['steps']} | "
                     f"{r['wall_time_s'] / 3600:.2f} |")
    return "\n".join(lines)


def study(args):
    folder = args.grid_dir
    cmd = [sys.executable, "-m", "pembjax.cli", "trapdoor-grid", "--s", ",".join(map(str, STUDY_S)), "--b",
           str(STUDY_B), "--h", ",".join(map(str, STUDY_H)), "--out", folder, "--report", "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr[-4000:])
        raise SystemExit(p.returncode)
    rep = json.loads(p.stdout)
    dirs = {(c["s"], c["h"]): os.path.join(folder, "cases", case_name(c["s"], c["b"], c["h"], c.get("seed", 0)))
            for c in rep["cases"]}
    full = {k: _summary(d) for k, d in dirs.items()}
    for c in rep["cases"]:                     # rows of reconstructed cases take the reconstructed total
        c["wall_time_s"] = full[(c["s"], c["h"])]["wall_time_s"]["total"]
    out = dict(command=cmd, machine=machine(), cases=rep["cases"], missing=rep["missing"],
               agrees_with_study=rep["agrees_with_study"],
               case_wall_time_s=float(sum(v["wall_time_s"]["total"] for v in full.values())),
               wall_time_reconstructed={f"{k[0]}_{k[1]}": v["wall_time_reconstructed"]
                                        for k, v in full.items() if "wall_time_reconstructed" in v},
               files=rep["files"], phases={f"{k[0]}_{k[1]}": v["wall_time_s"] for k, v in full.items()},
               theta_k={f"{k[0]}_{k[1]}": [v["theta_deg"], v["k_external"]] for k, v in full.items()},
               outward_reach={f"{k[0]}_{k[1]}": _outward_reach(dirs[k], v) for k, v in full.items()})
    out["estimate_missing"] = _estimate_missing(list(full.values()), rep["missing"])
    out["stages"] = {f"{k[0]}_{k[1]}": _stage_surfaces(dirs[k], v) for k, v in full.items() if v["h_gt_s_minus_b"]}
    pairs = []
    for pair in args.speed_pair or []:
        a, b = pair.split(",")
        sa, sb = _summary(a), _summary(b)
        pairs.append(dict(default=a, half=b, case=[sa["s"], sa["h"]], delta=sa["held"]["delta"],
                          E_default=sa["held"]["efficacy"], E_half=sb["held"]["efficacy"],
                          speed=[sa["speed"], sb["speed"]], inertial_number=[sa["inertial_number"], sb["inertial_number"]],
                          steps=[sa["steps"], sb["steps"]], wall_time_s=[sa["wall_time_s"], sb["wall_time_s"]],
                          sigma_E=[sa.get("sigma_E"), sb.get("sigma_E")]))
    if pairs:
        out["speed_pairs"] = pairs
    _dump(args, "study", out)
    print(study_table(out, full))


def _summary(case_dir):
    """A case's summary.json; wall times from ``wall_time_reconstructed.json`` where the folder has one.

    That file is written by hand for a case resumed from checkpoints that did not yet keep their wall time
    (code before c0771dd): its summary counts only the last process. It gives the phase times and how they
    were reconstructed (``method``); the summary's own times are kept under ``wall_time_s_summary``.
    """
    with open(os.path.join(case_dir, "summary.json")) as f:
        sm = json.load(f)
    fix = os.path.join(case_dir, "wall_time_reconstructed.json")
    if os.path.exists(fix):
        with open(fix) as f:
            rec = json.load(f)
        sm["wall_time_s_summary"] = sm["wall_time_s"]
        sm["wall_time_s"] = {k: float(rec[k]) for k in ("sample", "settle", "lower", "total")}
        sm["wall_time_reconstructed"] = rec
    return sm


def _outward_reach(case_dir, sm):
    """How far [m] the final stable / transition boundary reaches over the pile cap beyond the trapdoor edge.

    ``failure_surfaces``' outward_reach, recomputed from the boundary points in ``result.npz`` for summaries
    written before the key existed; None without points.
    """
    if sm.get("external_outward_reach") is not None:
        return sm["external_outward_reach"]
    with np.load(os.path.join(case_dir, "result.npz")) as z:
        return T.outward_reach(z["surfaces_external"], sm["b"])


def _cost(sm):
    """Wall time per particle-step [s] of a case's DEM phases (settling, lowering and holds)."""
    w, st = sm["wall_time_s"], sm["steps"]
    return (w["settle"] + w["lower"]) / (sm["n_particles"] * (st["settle"] + st["lower"] + st["hold"]))


CRITERIA = (("pile_column", 0.05), ("pile_column", 0.1), ("pile_column", 0.2), ("absolute", 0.1))


def _stage_surfaces(case_dir, sm):
    """The failure-surface analysis at every held stage of a finished case (from its checkpoint folder).

    The held state after stage k is in ``checkpoint/hold_k.npz``; the displacement field from the start
    of lowering is binned as in the run (cells of 2 d_max = 4 r_max) and analysed with the default criterion and
    the variants in CRITERIA. Returns one row per stage (empty if the folder has no hold files).
    """
    path = os.path.join(case_dir, "result.npz")
    if not os.path.exists(path):
        return []
    z = np.load(path)
    p0, r = z["positions_start"], z["radii"]
    y = z["displacement_y"]
    top = float(y[-1] + 0.5 * (y[1] - y[0]))
    rows = []
    for k in range(len(sm["held"]["delta"]) - 1):
        hold = os.path.join(case_dir, "checkpoint", f"hold_{k}.npz")
        if not os.path.exists(hold):
            break
        with np.load(hold) as hz:
            pk = hz["state__pos"]
        dk = sm["held"]["delta"][k + 1]
        disp = T.displacement_field(p0, pk, sm["s"], top, cell=4 * float(r.max()))     # 2 d_max, as the run
        crit = {}
        for ref, fe in CRITERIA:
            fs = T.failure_surfaces(disp, sm["s"], sm["b"], dk, f_external=fe, reference=ref)
            crit[f"{ref} {fe:g}"] = [bool(fs["external_exists"]), fs["theta_deg"]]
            if ref == "absolute":
                wm = fs["w"]                     # settlement / delta, mirror-averaged
            if (ref, fe) == ("pile_column", 0.1):
                reach = fs["outward_reach"]      # the default criterion's curve OB
        rows.append(dict(delta=dk, E=sm["held"]["efficacy"][k + 1], w_top_pile=float(wm[-1, 0]),
                         w_top_centre=float(np.nanmax(wm[-1])), outward_reach=reach, criteria=crit))
    return rows


FITS = (("inclined", "phi", ()), ("inclined", "ka_factor", ("--phi", "24")), ("terzaghi", "K", ("--phi", "24")),
        ("terzaghi", "phi,K", ()))


def _arching_fits(csv_path, gamma):
    """``pembjax arching-fit`` of an efficacy CSV with each option set of FITS (its JSON per fit)."""
    rows = []
    for model, params, extra in FITS:
        cmd = [sys.executable, "-m", "pembjax.cli", "arching-fit", csv_path, "--gamma", f"{gamma:.0f}",
               "--model", model, "--params", params, *extra, "--json"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode not in (0, 1, 3):
            sys.stderr.write(p.stderr[-2000:])
            raise SystemExit(p.returncode)
        r = json.loads(p.stdout)
        rows.append(dict(options=f"--model {model} --params {params}" + (" " + " ".join(extra) if extra else ""),
                         exit_status=p.returncode, values=r["values"], stderr=r["stderr"], chi2=r["chi2"],
                         chi2_reduced=r["chi2_reduced"], n_data=r["n_data"], at_bound=r["at_bound"],
                         wall_s=r["wall_s"], compile_s=r["compile_s"]))
    return rows


def seeds(args):
    folder = args.grid_dir
    seed_list = args.seeds
    cmd = [sys.executable, "-m", "pembjax.cli", "trapdoor-grid", "--s", ",".join(map(str, STUDY_S)), "--b",
           str(STUDY_B), "--h", ",".join(map(str, STUDY_H)), "--seed", seed_list, "--out", folder, "--report",
           "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr[-4000:])
        raise SystemExit(p.returncode)
    rep = json.loads(p.stdout)
    scatter = rep.get("seed_scatter")
    if not scatter:
        raise SystemExit(f"no case of {folder} has more than one finished seed")
    gamma = float(np.mean([c["unit_weight"] for c in rep["cases"]]))
    out = dict(command=cmd, machine=machine(), cases=rep["cases"], missing=rep["missing"], seed_scatter=scatter,
               unit_weight_mean=gamma, files=rep["files"],
               fits_seed_std=(_arching_fits(rep["files"]["seed_mean_csv"], gamma)
                              if "seed_mean_csv" in rep["files"] else []),
               fits_plateau_std=_arching_fits(rep["files"]["csv"], gamma))
    _dump(args, "seeds", out)
    print(seeds_table(out))


def seeds_table(out):
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    pm = lambda m, s, fmt: "-" if m is None else format(m, fmt) + ("" if s is None else " +- " + format(s, fmt))  # noqa: E731
    runs = {}
    for c in out["cases"]:
        runs.setdefault((c["s"], c["h"]), []).append(c)
    lines = ["| s [mm] | h [mm] | s - b [mm] | seeds | external (seeds) | agrees | theta [deg] | k ext. | E | "
             "E per seed | plateau sigma_E (mean) | E inclined | E Terzaghi |", "|---" * 13 + "|"]
    for r in out["seed_scatter"]:
        cs = runs[(r["s"], r["h"])]
        th = ", ".join(f(c["theta_deg"], ".0f") for c in cs)
        lines.append(f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['s_minus_b'] * 1e3:g} | {r['seeds']} | "
                     f"{r['n_external']}/{r['n_seeds']} | {r['agrees_with_study']}/{r['n_seeds']} | "
                     f"{pm(r['theta_deg_mean'], r['theta_deg_std'], '.1f')} ({th}) | "
                     f"{pm(r['k_external_mean'], r['k_external_std'], '.2f')} | "
                     f"{pm(r['E_mean'], r['E_std'], '.3f')} | {', '.join(format(c['E'], '.3f') for c in cs)} | "
                     f"{f(r['sigma_E_plateau_mean'], '.3f')} | {f(r['E_inclined'], '.3f')} | "
                     f"{f(r['E_terzaghi'], '.3f')} |")
    for name, what in (("fits_seed_std", "seed-mean E, error = the pooled seed std"),
                       ("fits_plateau_std", "every run's E, error = its plateau std")):
        lines += ["", f"arching-fit ({what}; gamma = {out['unit_weight_mean']:.0f} N/m^3):", "",
                  "| options | fitted | chi2 / dof | data | exit |", "|---|---|---|---|---|"]
        for r in out[name]:
            vals = ", ".join(f"{k} = {v:.4g} +- {r['stderr'][k]:.2g}" for k, v in r["values"].items())
            lines.append(f"| `{r['options']}` | {vals} | {r['chi2_reduced']:.3g} | {r['n_data']} | "
                         f"{r['exit_status']} |")
    return "\n".join(lines)


def _estimate_missing(cases, missing):
    """Wall time of the cases not finished, from the finished full-size cases (an ESTIMATE).

    Per finished case: cost per particle-step r (median), settle steps per m of height, hold steps per m
    of height (least squares through the origin), lowering steps = 17.25 mm / (v dt) with v = c h^1.5
    (c: median of the measured), disks per m^2 of cell, sample time per (disk x lift) (multilayer
    compaction: every lift cycles the disks below it).
    """
    if not cases or not missing:
        return dict(cases=[], total_wall_time_s=0.0)
    st = lambda c, k: c["steps"][k]  # noqa: E731
    hs = np.array([c["h"] for c in cases])
    rate = float(np.median([_cost(c) for c in cases]))
    settle_per_m = float(np.sum(hs * [st(c, "settle") for c in cases]) / np.sum(hs * hs))
    hold_per_m = float(np.sum(hs * [st(c, "hold") for c in cases]) / np.sum(hs * hs))
    coef = float(np.median([c["speed"] / c["h"] ** 1.5 for c in cases]))
    per_area = float(np.median([c["n_particles"] / (c["s"] * c["h"]) for c in cases]))
    sample_rate = float(np.median([c["wall_time_s"]["sample"] / (c["n_particles"] * round(c["h"] / 0.1))
                                   for c in cases]))
    rows = []
    for m in missing:
        s, h = m["s"], m["h"]
        n = per_area * s * h
        steps = settle_per_m * h + hold_per_m * h + 0.01725 / (coef * h ** 1.5 * T.DT)
        wall = rate * n * steps + sample_rate * n * round(h / 0.1)
        rows.append(dict(s=s, h=h, n_particles=int(n), steps=int(steps), wall_time_s=float(wall)))
    return dict(seconds_per_particle_step=rate, settle_steps_per_m=settle_per_m, hold_steps_per_m=hold_per_m,
                speed_coefficient=coef, particles_per_m2=per_area, sample_s_per_disk_lift=sample_rate,
                cases=rows, total_wall_time_s=float(sum(r["wall_time_s"] for r in rows)))


def study_table(out, full):
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    lines = [f"the study's grid, finished cases {len(out['cases'])} of {len(out['cases']) + len(out['missing'])}; "
             f"DEM external surface == (h > s - b): {out['agrees_with_study']}; sum of case wall times "
             f"{out['case_wall_time_s'] / 3600:.2f} h", "",
             "| s [mm] | h [mm] | s - b [mm] | disks | E | sigma_E | E before | external | theta [deg] | k ext. | "
             "OB reach over cap [mm] | h > s - b | agrees | gamma [kN/m^3] | E inclined | E Terzaghi | "
             "steps (settle/lower/hold) | wall: sample / settle / lower+hold / total [s] | s per particle-step |",
             "|---" * 19 + "|"]
    reach = out["outward_reach"]
    key = lambda c: f"{c['s']}_{c['h']}"  # noqa: E731
    for c in out["cases"]:
        sm = full[(c["s"], c["h"])]
        w, stp = sm["wall_time_s"], sm["steps"]
        lines.append(f"| {c['s'] * 1e3:g} | {c['h'] * 1e3:g} | {c['s_minus_b'] * 1e3:g} | {c['n_particles']} | "
                     f"{c['E']:.4f} | {c['sigma_E']:.4f} | {c['E_initial']:.3f} | {c['external_failure_surface']} | "
                     f"{f(c['theta_deg'], '.1f')} | {f(c['k_external'], '.2f')} | "
                     f"{f(None if reach[key(c)] is None else 1e3 * reach[key(c)], '.0f')} | {c['h_gt_s_minus_b']} | "
                     f"{c['agrees_with_study']} | {c['unit_weight'] / 1e3:.1f} | {f(c['E_inclined'], '.4f')} | "
                     f"{f(c['E_terzaghi'], '.4f')} | {stp['settle']}/{stp['lower']}/{stp['hold']} | "
                     f"{w['sample']:.0f} / {w['settle']:.0f} / {w['lower']:.0f} / {w['total']:.0f}"
                     f"{' (rec.)' if 'wall_time_reconstructed' in sm else ''} | {_cost(sm):.3g} |")
    e = out["estimate_missing"]
    if e["cases"]:
        lines += ["", f"ESTIMATE for the {len(e['cases'])} cases not finished (from the finished ones: "
                      f"{e['seconds_per_particle_step']:.3g} s per particle-step, {e['settle_steps_per_m']:.0f} settle "
                      f"and {e['hold_steps_per_m']:.0f} hold steps per m of height, "
                      f"{e['sample_s_per_disk_lift']:.3g} s of compaction per disk and lift): "
                      f"{e['total_wall_time_s'] / 3600:.1f} h on one core", "",
                  "| s [mm] | h [mm] | disks (est.) | steps (est.) | wall [h] (est.) |", "|---|---|---|---|---|"]
        for r in e["cases"]:
            lines.append(f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['n_particles']} | {r['steps']} | "
                         f"{r['wall_time_s'] / 3600:.2f} |")
    for key, rows in out["stages"].items():
        if not rows:
            continue
        s_, h_ = (float(x) for x in key.split("_"))
        names = list(rows[0]["criteria"])
        lines += ["", f"s = {s_ * 1e3:g} mm, h = {h_ * 1e3:g} mm (h > s - b): failure-surface analysis at every held "
                      "stage (w = settlement / delta, mirror-averaged, top row of cells; external surface by "
                      "reference and f_external, theta in deg)", "",
                  "| delta [mm] | E | w top, pile column | w top, centre | OB reach over cap [mm] | "
                  + " | ".join(names) + " |", "|---" * (5 + len(names)) + "|"]
        for r in rows:
            cells = [("yes" if v[0] else "no") + ("" if v[1] is None else f" ({v[1]:.0f})")
                     for v in r["criteria"].values()]
            ro = r.get("outward_reach")
            lines.append(f"| {r['delta'] * 1e3:.2f} | {r['E']:.3f} | {r['w_top_pile']:.2f} | {r['w_top_centre']:.2f} | "
                         f"{'-' if ro is None else format(1e3 * ro, '.0f')} | " + " | ".join(cells) + " |")
    pooled = []
    for sp in out.get("speed_pairs", []):
        d = np.asarray(sp["E_half"]) - np.asarray(sp["E_default"])
        sig = float(np.hypot(sp["sigma_E"][0], sp["sigma_E"][1]))  # scatter of a difference of two plateaus
        lines += ["", f"speed pair s = {sp['case'][0] * 1e3:.0f} mm, h = {sp['case'][1] * 1e3:.0f} mm: default "
                      f"{sp['speed'][0] * 1e3:.3g} mm/s (I = {sp['inertial_number'][0]:.2g}), "
                      f"half {sp['speed'][1] * 1e3:.3g} mm/s (I = {sp['inertial_number'][1]:.2g}); wall "
                      f"{sp['wall_time_s'][0]['total']:.0f} s and {sp['wall_time_s'][1]['total']:.0f} s; plateau scatter "
                      f"sigma_E {sp['sigma_E'][0]:.4f} / {sp['sigma_E'][1]:.4f}, so sigma_diff = {sig:.4f}", "",
                  "| delta [mm] | E default | E half speed | half - default | (half - default) / sigma_diff |",
                  "|---|---|---|---|---|"]
        for x, a, b, dd in zip(sp["delta"], sp["E_default"], sp["E_half"], d):
            lines.append(f"| {x * 1e3:.2f} | {a:.4f} | {b:.4f} | {dd:+.4f} | {dd / sig:+.2f} |")
        dd = d[1:]
        pooled.append(dd)
        lines += ["", f"over the {len(dd)} held stages after delta = 0: {_mean_sd_se(dd)}; "
                      f"E at delta = 0 {'identical' if d[0] == 0 else f'differs by {d[0]:+.2e}'}"]
    if len(pooled) > 1:
        dd = np.concatenate(pooled)
        lines += ["", f"pooled over the {len(pooled)} pairs ({len(dd)} held stages): {_mean_sd_se(dd)}"]
    return "\n".join(lines)


def _mean_sd_se(d):
    """'mean difference .., std .., standard error ..' of the differences d (sample std, ddof = 1)."""
    sd = d.std(ddof=1)
    return f"mean difference {d.mean():+.4f}, std {sd:.4f}, standard error {sd / np.sqrt(len(d)):.4f}"


def _portable(obj):
    """The record without paths of this machine: absolute paths relative to the working directory."""
    if isinstance(obj, dict):
        return {k: _portable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_portable(v) for v in obj]
    if isinstance(obj, str) and obj == sys.executable:
        return "python"
    if isinstance(obj, str) and os.path.isabs(obj):
        return os.path.relpath(obj)
    return obj


def _dump(args, name, out):
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, f"trapdoor_{name}.json"), "w") as f:
        json.dump(_portable(out), f, indent=2, default=float)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("section", choices=["speed", "grid", "study", "seeds"])
    p.add_argument("--grid-dir", default=None, dest="grid_dir", help="study: folder of the grid's cases/")
    p.add_argument("--speed-pair", action="append", default=None, dest="speed_pair",
                   help="study: two case folders (default speed, half speed) of one sample, comma-separated; "
                        "repeat for more pairs")
    p.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "pembjax-bench-trapdoor"))
    p.add_argument("--s", type=float, default=0.12)
    p.add_argument("--b", type=float, default=0.04)
    p.add_argument("--h", default=None, help="speed: one height [m] (default 0.1); grid: comma-separated "
                                             "heights (default 0.1,0.15)")
    p.add_argument("--delta", type=float, default=None, help="speed: default 0.002 m; grid: 0.01725 x scale")
    p.add_argument("--stages", type=int, default=4)
    p.add_argument("--records", type=int, default=8)
    p.add_argument("--sample", default="radius_expansion", choices=["radius_expansion", "multilayer"])
    p.add_argument("--scale", type=float, default=0.25)
    p.add_argument("--seeds", default="0,1,2", help="speed: sample seeds, each run at both speeds; seeds: the "
                                                    "seeds to tabulate (default 0,1,2)")
    p.add_argument("--inertial-number", type=float, default=1e-4, dest="inertial_number",
                   help="target inertial number of the default speed (default 1e-4, the scene's default)")
    args = p.parse_args(argv)
    if args.section in ("study", "seeds"):
        if not args.grid_dir:
            p.error(f"{args.section} needs --grid-dir")
        (study if args.section == "study" else seeds)(args)
    elif args.section == "speed":
        args.h = float(args.h or 0.1)
        args.delta = 0.002 if args.delta is None else args.delta
        speed(args)
    else:
        args.h = args.h or "0.1,0.15"
        grid(args)


if __name__ == "__main__":
    main()
