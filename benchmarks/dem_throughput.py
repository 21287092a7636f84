"""DEM throughput of pembjax vs LAMMPS on the settled packings (benchmarks/data/packing_*.npz).

    python benchmarks/dem_throughput.py [--quick] [--json] [--no-lammps] [--only n25k]

Scene (both engines, same initial positions/velocities): the LAMMPS-settled 3/4/5 mm packing, gravity
9.81, linear contact with contact stiffness kn_c = 2.25e7 N/m, ks_c = 1.5e7 N/m (the packings' own
settling stiffness; pembjax particle kn = 4.5e7, ks = 3.0e7 combined in series, wall_kn = kn), mu = 0.7,
no damping (LAMMPS gamma_n = 0, pembjax damping = 0), dt = 2.1e-5 s, plane walls floor + two sides,
skin 1 mm in both (LAMMPS ``neighbor 0.001 bin``, pembjax Verlet skin 1 mm). Particles are loaded in cell
order (``neighbors.spatial_order``), identically for both engines.

Reported: particle-steps/s (N x steps / wall time of the compiled scan, after warm-up, median of
repeats; ``block_until_ready``) for float64, float32 and the mixed mode (float64 with
``contact_dtype="float32"``: JSON key ``mixed``, ``ratio_mixed``), compile time, peak RSS, XLA's compiled
memory analysis, LAMMPS (``benchmark_lammps``: one core, N x steps / "Loop time") and the ratio (for
n25k, JSON ``ratio``: the median over ``--paired-rounds`` rounds of one pembjax call followed by one LAMMPS
run, so that a machine whose speed drifts biases neither engine; ``ratio_unpaired``: the ratio of the two
medians, measured minutes apart, which is what ``ratio`` was before 24 Dec 2026); for
the 2,600-disk packing also: a batch of 8 scenes (``make_batched_step`` vs ``jax.vmap(make_step)``),
jvp with 3 tangents (kn, ks, mu) and reverse-mode gradient of a wall force after N steps relative to the
primal, reverse-mode memory with/without checkpointed scan chunks, the cost of one neighbour rebuild.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

import pembjax

pembjax.enable_x64()
import jax  # noqa: E402

from pembjax.dem import engine  # noqa: E402
from pembjax.peers.lammps import benchmark_lammps, lammps_available  # noqa: E402
from pembjax.runtime.cores import ALL_CORES_FROM_DISKS  # noqa: E402

try:
    from benchmarks.common import machine_info
    from benchmarks.dem_throughput_lib import (
        DATA,
        DT,
        G,
        KN_C,
        KS_C,
        MU,
        SKIN,
        bench_ad,
        bench_batch,
        bench_rebuild,
        build,
        load,
        log,
        maxrss_mb,
        mem_analysis,
        tight_capacity,
        timed,
    )
    from benchmarks.dem_throughput_scenes_lib import bench_scenes
except ImportError:  # run as a file: python benchmarks/dem_throughput.py (its folder is on sys.path)
    from common import machine_info
    from dem_throughput_lib import (
        DATA,
        DT,
        G,
        KN_C,
        KS_C,
        MU,
        SKIN,
        bench_ad,
        bench_batch,
        bench_rebuild,
        build,
        load,
        log,
        maxrss_mb,
        mem_analysis,
        tight_capacity,
        timed,
    )
    from dem_throughput_scenes_lib import bench_scenes


def bench_pembjax(p, dtype, n_steps, repeats, nbr_capacity=None, path="advance"):
    """path: "advance" (what dem.run uses: engine.make_advance) or "scan" (scan_steps over make_step, the
    differentiable path)."""
    cfg, st, pr = build(p, dtype, nbr_capacity)
    if path == "advance":
        adv = engine.make_advance(cfg)
        f = jax.jit(lambda s, q: adv(s, q, n_steps))
    else:
        step = engine.make_step(cfg)
        f = jax.jit(lambda s, q: engine.scan_steps(step, s, q, n_steps))
    t0 = time.perf_counter()
    compiled = f.lower(st, pr).compile()
    t_compile = time.perf_counter() - t0
    med, ts, out = timed(compiled, st, pr, repeats=repeats)
    n = cfg.n
    return (
        dict(
            dtype=dtype,
            path=path,
            n=n,
            steps=n_steps,
            nbr_capacity=cfg.nbr_capacity,
            pair_capacity=cfg.pair_capacity,
            particle_steps_per_s=n * n_steps / med,
            times_s=ts,
            compile_s=t_compile,
            rebuilds=int(out.n_rebuilds - st.n_rebuilds),
            overflow=bool(out.overflow),
            memory=mem_analysis(compiled),
            maxrss_mb=maxrss_mb(),
        ),
        (cfg, st, pr),
        compiled,
    )


def bench_paired(p, compiled, st, pr, n, n_steps, lammps_steps, rounds):
    """Rounds of one timed pembjax call (the compiled float64 program of ``bench_pembjax``) followed by one
    LAMMPS run: on a machine whose speed drifts (a shared VM: 25 % in an hour on 24 Dec) a ratio of two
    medians taken minutes apart carries the drift, the per-round ratio does not. Returns the rates, the
    per-round ratios and their median."""
    pj, lm = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(st, pr))
        pj.append(n * n_steps / (time.perf_counter() - t0))
        lm.append(bench_lammps(p, lammps_steps, 1)["particle_steps_per_s"])
    ratios = [a / b for a, b in zip(pj, lm)]
    return dict(
        rounds=rounds,
        pembjax_particle_steps_per_s=pj,
        lammps_particle_steps_per_s=lm,
        ratios=ratios,
        ratio_median=statistics.median(ratios),
        ratio_min=min(ratios),
        ratio_max=max(ratios),
    )


def bench_lammps(p, n_steps, repeats):
    W = p["box"][1]
    H = float((p["pos"][:, 1] + p["rad"]).max())
    box = (-0.001, W + 0.001, -0.001, H + 0.05)
    det = benchmark_lammps(
        p["pos"],
        p["rad"],
        p["rho"],
        n_steps,
        velocities=p["vel"],
        omegas=p["om"],
        kn_contact=KN_C,
        kt_contact=KS_C,
        mu=MU,
        dt=DT,
        gravity=G,
        walls={"xplane": (0.0, W), "yplane": (0.0, None)},
        gamma_n=0.0,
        box=box,
        repeats=repeats,
        return_details=True,
        skin=SKIN,
    )
    return dict(
        particle_steps_per_s=det["particle_steps_per_s"],
        rates=det["rates"],
        cpu_use_percent=det["cpu_use_percent"],
        steps=n_steps,
    )


def machine():
    return machine_info(
        jax=jax.__version__,
        platform=platform.platform(),
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        date=time.strftime("%Y-%m-%d"),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps/repeats (< 3 min)")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--only", choices=["n2600", "n25k"], default=None)
    ap.add_argument(
        "--nbr-capacity", type=int, default=None, help="neighbour slots per particle (default: largest initial row + 2)"
    )
    ap.add_argument("--no-extras", action="store_true", help="skip batch/AD/rebuild measurements")
    ap.add_argument(
        "--no-scenes",
        action="store_true",
        help="skip the scenes section (each scene's hot loop beside dem.run, JSON scene_ratios)",
    )
    ap.add_argument(
        "--cpus",
        default="auto",
        help="cores for pembjax, as the CLI's --cpus: 'auto' (default: the policy a user gets, "
        "pembjax.runtime.cores.scene_cpus, for the largest packing run: one core for both packings, "
        f"every core from {ALL_CORES_FROM_DISKS:,} disks), N, or 'all' (XLA's own thread pool "
        "over every core); LAMMPS always runs on one core",
    )
    ap.add_argument("--f64-only", action="store_true", help="measure only float64 with dem.run's advance")
    ap.add_argument(
        "--no-compare",
        action="store_true",
        help="skip the second process that measures the n25k float64 rate under the other policy "
        "(one core if this process runs on several, all cores otherwise)",
    )
    ap.add_argument(
        "--paired-rounds",
        type=int,
        default=None,
        help="n25k: rounds of one pembjax float64 call followed by one LAMMPS run, JSON `ratio` = the "
        "median of the per-round ratios (default 5, 3 with --quick; 0: the ratio of the two medians)",
    )
    ap.add_argument("--allowed-cores", default=None, help=argparse.SUPPRESS)  # set by the parent process
    a = ap.parse_args(argv)
    if a.allowed_cores:  # the second process: back to the cores the first one started with, then the policy
        os.sched_setaffinity(0, [int(c) for c in a.allowed_cores.split(",")])
    allowed0 = sorted(os.sched_getaffinity(0))
    from pembjax.runtime.cores import scene_cpus

    # the CLI's policy for the largest packing this invocation runs (numpy only: JAX has not started)
    sizes = [
        int(np.load(DATA / f"packing_{t}.npz")["radii"].size) for t in ("n2600", "n25k") if not a.only or t == a.only
    ]
    scene_cpus(a.cpus, n_particles=max(sizes))
    q = a.quick
    if a.paired_rounds is None:
        a.paired_rounds = 3 if q else 5
    if a.paired_rounds < 0:
        ap.error(f"--paired-rounds must be >= 0; got {a.paired_rounds}")
    rep = 2 if q else 5
    steps = {"n2600": 400 if q else 2000, "n25k": 200 if q else 1000}
    lsteps = {"n2600": 4000 if q else 20000, "n25k": 1000 if q else 4000}
    out = dict(machine=machine(), quick=q, cases={}, cpus=sorted(os.sched_getaffinity(0)))
    do_lmp = lammps_available() and not a.no_lammps
    for tag in ("n2600", "n25k"):
        if a.only and tag != a.only:
            continue
        p = load(tag)
        K = a.nbr_capacity or tight_capacity(p)
        case = {}
        variants = (
            (("float64", "advance"),)
            if a.f64_only
            else (("float64", "advance"), ("float32", "advance"), ("mixed", "advance"), ("float64", "scan"))
        )
        for dtype, path in variants:
            r, built, compiled = bench_pembjax(p, dtype, steps[tag], rep, K, path)
            if r["overflow"]:
                raise RuntimeError(f"neighbour capacity {K} overflowed; rerun with --nbr-capacity")
            log(
                f"{tag} pembjax {dtype} ({path}): {r['particle_steps_per_s']:.3e} particle-steps/s "
                f"(N={r['n']}, K={r['nbr_capacity']}, compile {r['compile_s']:.1f} s, "
                f"rebuilds {r['rebuilds']}, temp {r['memory'].get('temp_bytes', 0) / 2**20:.1f} MiB)"
            )
            case[dtype if path == "advance" else f"{dtype}_{path}"] = r
            if dtype == "float64" and path == "advance":
                built64, compiled64 = built, compiled
        if do_lmp:
            lr = bench_lammps(p, lsteps[tag], 1 if q else 3)
            case["lammps"] = lr
            case["ratio_float64"] = case["float64"]["particle_steps_per_s"] / lr["particle_steps_per_s"]
            for v in ("float32", "mixed"):
                if v in case:
                    case[f"ratio_{v}"] = case[v]["particle_steps_per_s"] / lr["particle_steps_per_s"]
            log(
                f"{tag} LAMMPS: {lr['particle_steps_per_s']:.3e} particle-steps/s; ratio pembjax/LAMMPS "
                f"{case['ratio_float64']:.2f} (f64)"
                + (f", {case['ratio_float32']:.2f} (f32)" if "float32" in case else "")
                + (f", {case['ratio_mixed']:.2f} (mixed)" if "mixed" in case else "")
            )
            if tag == "n25k" and a.paired_rounds > 0:
                cfg64, st64, pr64 = built64
                case["paired"] = bench_paired(
                    p, compiled64, st64, pr64, cfg64.n, steps[tag], lsteps[tag], a.paired_rounds
                )
                pr_ = case["paired"]
                log(
                    f"{tag} paired rounds (pembjax f64 call, then LAMMPS run) x {pr_['rounds']}: ratio median "
                    f"{pr_['ratio_median']:.2f} (range {pr_['ratio_min']:.2f}-{pr_['ratio_max']:.2f})"
                )
        if tag == "n2600" and not a.no_scenes:
            case["scenes"] = bench_scenes(p, q, rep)
            out["scene_ratios"] = case["scenes"]["scene_ratios"]
        if tag == "n2600" and not a.no_extras:
            cfg, st, pr = built64
            case["rebuild"] = bench_rebuild(cfg, st, rep)
            log(f"{tag} one rebuild: {case['rebuild']['rebuild_s'] * 1e3:.2f} ms")
            case["batch8"] = bench_batch(cfg, st, pr, 8, 100 if q else 400, rep)
            for k, v in case["batch8"].items():
                log(f"{tag} batch of 8, {k}: {v['aggregate_particle_steps_per_s']:.3e} aggregate")
            case["ad"] = bench_ad(cfg, st, pr, 50 if q else 200, rep, 10)
            ad = case["ad"]
            log(
                f"{tag} AD over {ad['steps']} steps: jvp(3)/primal {ad['jvp3_over_primal']:.2f}, "
                f"grad/primal {ad['grad_over_primal']:.2f}, checkpointed grad/primal "
                f"{ad['grad_checkpoint10_over_primal']:.2f}; temp memory primal "
                f"{ad['primal_memory'].get('temp_bytes', 0) / 2**20:.1f} MiB, grad "
                f"{ad['grad_memory'].get('temp_bytes', 0) / 2**20:.1f} MiB, checkpointed "
                f"{ad['grad_checkpoint10_memory'].get('temp_bytes', 0) / 2**20:.1f} MiB"
            )
        out["cases"][tag] = case
    out["maxrss_mb"] = maxrss_mb()
    big = out["cases"].get("n25k")
    ncores = len(out["cpus"])
    if big:
        out["pembjax_particle_steps_per_s"] = big["float64"]["particle_steps_per_s"]
        for v in ("float32", "mixed"):
            if v in big:
                out[f"pembjax_{v}_particle_steps_per_s"] = big[v]["particle_steps_per_s"]
        rates = {ncores: big["float64"]["particle_steps_per_s"]}
        if not a.no_compare and (a.only in (None, "n25k")):
            other = "all" if ncores == 1 else "1"
            cmd = (
                [
                    sys.executable,
                    __file__,
                    "--json",
                    "--no-lammps",
                    "--no-extras",
                    "--no-scenes",
                    "--no-compare",
                    "--f64-only",
                    "--only",
                    "n25k",
                    "--cpus",
                    other,
                    "--allowed-cores",
                    ",".join(map(str, allowed0)),
                ]
                + (["--quick"] if q else [])
                + (["--nbr-capacity", str(a.nbr_capacity)] if a.nbr_capacity else [])
            )
            log(f"n25k float64 under --cpus {other} (second process) ...")
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode == 0:
                o = json.loads(res.stdout)
                rates[len(o["cpus"])] = o["pembjax_particle_steps_per_s"]
                out["other_policy"] = dict(cpus=o["cpus"], particle_steps_per_s=o["pembjax_particle_steps_per_s"])
            else:
                log(f"second process failed: {res.stderr[-500:]}")
        out["particle_steps_per_s_by_cores"] = {str(k): v for k, v in sorted(rates.items())}
        if "lammps" in big:
            lmp = big["lammps"]["particle_steps_per_s"]
            out["lammps_particle_steps_per_s"] = lmp
            # the settings this invocation ran with: the median of the paired rounds where they ran (robust
            # to a drifting machine), else the ratio of the two medians (also kept as ratio_unpaired)
            out["ratio_unpaired"] = big["ratio_float64"]
            out["ratio"] = big["paired"]["ratio_median"] if "paired" in big else big["ratio_float64"]
            for v in ("float32", "mixed"):
                if f"ratio_{v}" in big:
                    out[f"ratio_{v}"] = big[f"ratio_{v}"]
            if ncores == 1 and "paired" in big:
                out["ratio_one_core"] = out["ratio"]  # this process ran on one core
            elif 1 in rates:
                out["ratio_one_core"] = rates[1] / lmp
            if max(rates) > 1:
                out["ratio_all_cores"] = rates[max(rates)] / lmp
            log(
                f"n25k float64 ratio to one-core LAMMPS: default {out['ratio']:.2f}"
                + (f", one core {out['ratio_one_core']:.2f}" if "ratio_one_core" in out else "")
                + (f", {max(rates)} cores {out['ratio_all_cores']:.2f}" if "ratio_all_cores" in out else "")
            )
    if a.json:
        print(json.dumps(out, default=float))
    return out


if __name__ == "__main__":
    main()
