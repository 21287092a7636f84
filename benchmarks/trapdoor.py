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
working directory, the interpreter as ``python``). Results are in benchmarks/trapdoor.md. Run pinned and niced on a
shared machine (``nice -n 5 taskset -c 1 python benchmarks/trapdoor.py ...``); the wall times then include the
other users' load, which the tables mark.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import pembjax

pembjax.enable_x64()

from pembjax.scenes import trapdoor as T  # noqa: E402
from pembjax.scenes.trapdoor import case_name  # noqa: E402

try:
    from benchmarks.common import machine_info
    from benchmarks.trapdoor_lib import (
        STUDY_B,
        STUDY_H,
        STUDY_S,
        arching_fits,
        estimate,
        estimate_missing,
        outward_reach,
        portable,
        stage_surfaces,
        summary,
    )
    from benchmarks.trapdoor_tables_lib import grid_table, seeds_table, speed_table, study_table
except ImportError:  # run as a file: python benchmarks/trapdoor.py (its folder is on sys.path)
    from common import machine_info
    from trapdoor_lib import (
        STUDY_B,
        STUDY_H,
        STUDY_S,
        arching_fits,
        estimate,
        estimate_missing,
        outward_reach,
        portable,
        stage_surfaces,
        summary,
    )
    from trapdoor_tables_lib import grid_table, seeds_table, speed_table, study_table


def machine():
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return machine_info(affinity=sorted(os.sched_getaffinity(0)), loadavg=[round(x, 2) for x in load])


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
    if seed not in samples:  # the same sample (and so the same settled state) for both speeds
        pos, radii, _ = T.trapdoor_sample(args.s, args.h, method=args.sample, seed=seed)
        samples[seed] = ((pos, radii), time.perf_counter() - t0)
    t0 = time.perf_counter()
    r = T.trapdoor_test(args.s, args.h, args.b, sample=samples[seed][0], **kw)
    wall = time.perf_counter() - t0
    rec = dict(
        key=key,
        name=f"seed {seed}, {'default' if factor == 1.0 else f'{factor:g} x default'}",
        seed=seed,
        factor=factor,
        speed=r.speed,
        inertial_number=r.inertial_number,
        n_particles=r.n_particles,
        held_delta=r.held_delta.tolist(),
        held_efficacy=r.held_efficacy.tolist(),
        held_support=r.held_support.tolist(),
        efficacy_moving_final=float(r.efficacy[-1]),
        steps=r.steps,
        wall_time_s=wall,
        wall_parts=r.wall_time_s,
        sample_wall_time_s=samples[seed][1],
        loadavg_end=machine()["loadavg"],
    )
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(rec, f, indent=2, default=float)
    print(
        f"[speed] {rec['name']}: v = {r.speed * 1e3:.3g} mm/s, I = {r.inertial_number:.3g}, "
        f"E held = {np.round(r.held_efficacy, 4).tolist()}, {wall:.0f} s",
        file=sys.stderr,
        flush=True,
    )
    return rec


def speed(args):
    common = dict(
        delta_max=args.delta,
        stages=args.stages,
        n_records=args.records,
        sample_method=args.sample,
        hold=True,
        inertial_number_target=args.inertial_number,
    )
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


def grid(args):
    sc = float(args.scale)
    S = [round(s * sc, 6) for s in STUDY_S]
    b = round(STUDY_B * sc, 6)
    H = [float(x) for x in args.h.split(",")]
    delta = round(0.01725 * sc, 7) if args.delta is None else args.delta
    folder = os.path.join(args.out, f"grid_scale{sc:g}")
    cmd = [
        sys.executable,
        "-m",
        "pembjax.cli",
        "trapdoor-grid",
        "--s",
        ",".join(map(str, S)),
        "--b",
        str(b),
        "--h",
        ",".join(map(str, H)),
        "--delta",
        str(delta),
        "--stages",
        str(args.stages),
        "--records",
        str(args.records),
        "--sample",
        args.sample,
        "--inertial-number",
        str(args.inertial_number),
        "--out",
        folder,
        "--json",
    ]
    m0 = machine()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr[-4000:])
        raise SystemExit(p.returncode)
    res = json.loads(p.stdout)
    out = dict(
        scale=sc,
        s=S,
        b=b,
        h=H,
        delta=delta,
        stages=args.stages,
        sample=args.sample,
        command=cmd,
        machine_start=m0,
        machine_end=machine(),
        grid_wall_time_s=time.perf_counter() - t0,
        cases=res["cases"],
        agrees_with_study=res["agrees_with_study"],
        files=res["files"],
    )
    out["estimate"] = estimate(out["cases"], args)
    _dump(args, "grid", out)
    print(grid_table(out))


def study(args):
    folder = args.grid_dir
    cmd = [
        sys.executable,
        "-m",
        "pembjax.cli",
        "trapdoor-grid",
        "--s",
        ",".join(map(str, STUDY_S)),
        "--b",
        str(STUDY_B),
        "--h",
        ",".join(map(str, STUDY_H)),
        "--out",
        folder,
        "--report",
        "--json",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr[-4000:])
        raise SystemExit(p.returncode)
    rep = json.loads(p.stdout)
    dirs = {
        (c["s"], c["h"]): os.path.join(folder, "cases", case_name(c["s"], c["b"], c["h"], c.get("seed", 0)))
        for c in rep["cases"]
    }
    full = {k: summary(d) for k, d in dirs.items()}
    for c in rep["cases"]:  # rows of reconstructed cases take the reconstructed total
        c["wall_time_s"] = full[(c["s"], c["h"])]["wall_time_s"]["total"]
    out = dict(
        command=cmd,
        machine=machine(),
        cases=rep["cases"],
        missing=rep["missing"],
        agrees_with_study=rep["agrees_with_study"],
        case_wall_time_s=float(sum(v["wall_time_s"]["total"] for v in full.values())),
        wall_time_reconstructed={
            f"{k[0]}_{k[1]}": v["wall_time_reconstructed"] for k, v in full.items() if "wall_time_reconstructed" in v
        },
        files=rep["files"],
        phases={f"{k[0]}_{k[1]}": v["wall_time_s"] for k, v in full.items()},
        theta_k={f"{k[0]}_{k[1]}": [v["theta_deg"], v["k_external"]] for k, v in full.items()},
        outward_reach={f"{k[0]}_{k[1]}": outward_reach(dirs[k], v) for k, v in full.items()},
    )
    out["estimate_missing"] = estimate_missing(list(full.values()), rep["missing"])
    out["stages"] = {f"{k[0]}_{k[1]}": stage_surfaces(dirs[k], v) for k, v in full.items() if v["h_gt_s_minus_b"]}
    pairs = []
    for pair in args.speed_pair or []:
        a, b = pair.split(",")
        sa, sb = summary(a), summary(b)
        pairs.append(
            dict(
                default=a,
                half=b,
                case=[sa["s"], sa["h"]],
                delta=sa["held"]["delta"],
                E_default=sa["held"]["efficacy"],
                E_half=sb["held"]["efficacy"],
                speed=[sa["speed"], sb["speed"]],
                inertial_number=[sa["inertial_number"], sb["inertial_number"]],
                steps=[sa["steps"], sb["steps"]],
                wall_time_s=[sa["wall_time_s"], sb["wall_time_s"]],
                sigma_E=[sa.get("sigma_E"), sb.get("sigma_E")],
            )
        )
    if pairs:
        out["speed_pairs"] = pairs
    _dump(args, "study", out)
    print(study_table(out, full))


def seeds(args):
    folder = args.grid_dir
    seed_list = args.seeds
    cmd = [
        sys.executable,
        "-m",
        "pembjax.cli",
        "trapdoor-grid",
        "--s",
        ",".join(map(str, STUDY_S)),
        "--b",
        str(STUDY_B),
        "--h",
        ",".join(map(str, STUDY_H)),
        "--seed",
        seed_list,
        "--out",
        folder,
        "--report",
        "--json",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr[-4000:])
        raise SystemExit(p.returncode)
    rep = json.loads(p.stdout)
    scatter = rep.get("seed_scatter")
    if not scatter:
        raise SystemExit(f"no case of {folder} has more than one finished seed")
    gamma = float(np.mean([c["unit_weight"] for c in rep["cases"]]))
    out = dict(
        command=cmd,
        machine=machine(),
        cases=rep["cases"],
        missing=rep["missing"],
        seed_scatter=scatter,
        unit_weight_mean=gamma,
        files=rep["files"],
        fits_seed_std=(arching_fits(rep["files"]["seed_mean_csv"], gamma) if "seed_mean_csv" in rep["files"] else []),
        fits_plateau_std=arching_fits(rep["files"]["csv"], gamma),
    )
    _dump(args, "seeds", out)
    print(seeds_table(out))


def _dump(args, name, out):
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, f"trapdoor_{name}.json"), "w") as f:
        json.dump(portable(out), f, indent=2, default=float)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("section", choices=["speed", "grid", "study", "seeds"])
    p.add_argument("--grid-dir", default=None, dest="grid_dir", help="study: folder of the grid's cases/")
    p.add_argument(
        "--speed-pair",
        action="append",
        default=None,
        dest="speed_pair",
        help="study: two case folders (default speed, half speed) of one sample, comma-separated; "
        "repeat for more pairs",
    )
    p.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "pembjax-bench-trapdoor"))
    p.add_argument("--s", type=float, default=0.12)
    p.add_argument("--b", type=float, default=0.04)
    p.add_argument(
        "--h",
        default=None,
        help="speed: one height [m] (default 0.1); grid: comma-separated heights (default 0.1,0.15)",
    )
    p.add_argument("--delta", type=float, default=None, help="speed: default 0.002 m; grid: 0.01725 x scale")
    p.add_argument("--stages", type=int, default=4)
    p.add_argument("--records", type=int, default=8)
    p.add_argument("--sample", default="radius_expansion", choices=["radius_expansion", "multilayer"])
    p.add_argument("--scale", type=float, default=0.25)
    p.add_argument(
        "--seeds",
        default="0,1,2",
        help="speed: sample seeds, each run at both speeds; seeds: the seeds to tabulate (default 0,1,2)",
    )
    p.add_argument(
        "--inertial-number",
        type=float,
        default=1e-4,
        dest="inertial_number",
        help="target inertial number of the default speed (default 1e-4, the scene's default)",
    )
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
