"""Benchmarks of the gradient calibration of (kn, ks, mu) on biaxial curves (issue 4).

    python benchmarks/calibration.py accuracy      # AD (fwd/rev, exact) vs central FD against the horizon; costs
    python benchmarks/calibration.py chaos         # exact vs truncated gradient vs secant slopes: size/strain/ensemble
    python benchmarks/calibration.py optimizers    # LM vs Adam vs L-BFGS: loss+grad evaluations
    python benchmarks/calibration.py acceptance    # in-silico Table 1 target, start 30-50 % off, recover
    python benchmarks/calibration.py macro         # fit mu so that the peak friction angle is 24 deg

Each section prints a markdown table and writes ``<out>/calibration_<section>.json`` (default out: /tmp).
Results are in benchmarks/calibration.md. Samples (radius expansion, porosity 0.18) are cached in
``--cache`` (default ~/.cache/pembjax-calibration).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import pembjax

pembjax.enable_x64()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from pembjax import calibrate as bf  # noqa: E402

CONF = (20e3, 40e3)


def problem(size, seeds=(0,), strain=0.01, n_records=10, cons=500, cache=None, pre=3000, **kw):
    """Host pre-consolidation (``pre`` steps at Table 1) + ``cons`` in-graph re-consolidation steps + shear."""
    packs = bf.make_packings(size, seeds, cache_dir=cache)
    return bf.make_problem(
        packs,
        size,
        size,
        CONF,
        axial_strain=strain,
        n_records=n_records,
        consolidation_steps=cons,
        preconsolidation_steps=pre,
        **kw,
    )


def timed(f, *a):
    t = time.perf_counter()
    out = f(*a)
    jax.block_until_ready(out)
    return out, time.perf_counter() - t


def accuracy(args):
    """Exact AD (tangent_decay = 1) of the loss against central FD at several steps h, vs horizon."""
    rows = []
    for cons, strain, nrec in [(50, 0.002, 2), (200, 0.004, 4), (500, 0.01, 10)]:
        pb = problem(0.04, strain=strain, n_records=nrec, cons=cons, cache=args.cache, tangent_decay=1.0)
        tgt = bf.target_from_simulation(pb)
        res = bf.make_residuals(pb, tgt)
        z0 = jnp.log(jnp.array([0.8, 1.2, 0.85]))
        val = bf.make_value(res)
        timed(val, z0)
        (_, tp) = timed(val, z0)
        fds = {}
        for h in (1e-5, 1e-7):
            g = []
            for k in range(3):
                e = jnp.zeros(3).at[k].set(h)
                g.append((float(val(z0 + e)[0]) - float(val(z0 - e)[0])) / (2 * h))
            fds[h] = np.array(g)
        row = dict(
            steps=cons + pb.shear_steps,
            consolidation=cons,
            shear=pb.shear_steps,
            primal_s=tp,
            fd_1e5=fds[1e-5].tolist(),
            fd_1e7=fds[1e-7].tolist(),
        )
        for mode in ("fwd", "rev"):
            vg = bf.make_value_and_grad(bf.make_residuals(pb, tgt, checkpoint=(mode == "rev")), mode)
            out, tc = timed(vg, z0)
            out, tr = timed(vg, z0)
            g = np.asarray(out[1])
            row[mode] = g.tolist()
            row[mode + "_s"] = tr
            row[mode + "_compile_s"] = tc
            row[mode + "_relerr_fd7"] = float(np.linalg.norm(g - fds[1e-7]) / np.linalg.norm(fds[1e-7]))
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(
        "\n| steps (cons+shear) | rel. err fwd vs FD(1e-7) | rel. err rev vs FD(1e-7) | "
        "|FD(1e-5)-FD(1e-7)|/|FD(1e-7)| | primal [s] | fwd [s] | rev [s] |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        d46 = np.linalg.norm(np.subtract(r["fd_1e5"], r["fd_1e7"])) / np.linalg.norm(r["fd_1e7"])
        print(
            f"| {r['steps']} ({r['consolidation']}+{r['shear']}) | {r['fwd_relerr_fd7']:.2e} | "
            f"{r['rev_relerr_fd7']:.2e} | {d46:.2e} | {r['primal_s']:.3f} | {r['fwd_s']:.3f} | {r['rev_s']:.3f} |"
        )
    return rows


def chaos(args):
    """Gradient of the loss at 30 % off: exact (gamma=1) and truncated (gamma=0) vs secant slopes (h=0.05)."""
    cases = [
        (0.04, 0.005, (0,)),
        (0.04, 0.01, (0,)),
        (0.04, 0.02, (0,)),
        (0.04, 0.01, (0, 1)),
        (0.04, 0.01, (0, 1, 2, 3)),
        (0.06, 0.01, (0,)),
    ]
    if args.quick:
        cases = cases[:2]
    z0 = jnp.log(jnp.array([0.7, 1.3, 0.7]))
    rows = []
    for size, strain, seeds in cases:
        pb = problem(size, seeds, strain=strain, cache=args.cache)
        tgt = bf.target_from_simulation(pb)
        val = bf.make_value(bf.make_residuals(pb, tgt))
        sec = []
        for k in range(3):
            e = jnp.zeros(3).at[k].set(0.05)
            sec.append((float(val(z0 + e)[0]) - float(val(z0 - e)[0])) / 0.1)
        sec = np.array(sec)
        row = dict(
            size_mm=size * 1e3,
            n=pb.n_particles,
            strain=strain,
            ensemble=len(seeds),
            secant=sec.tolist(),
            loss=float(val(z0)[0]),
        )
        for gamma in (1.0, 0.0):
            vg = bf.make_value_and_grad(bf.make_residuals(pb, tgt, tangent_decay=gamma), "fwd")
            out, _ = timed(vg, z0)
            out, t = timed(vg, z0)
            g = np.asarray(out[1])
            row[f"g{gamma:g}"] = g.tolist()
            row[f"cos{gamma:g}"] = float(g @ sec / (np.linalg.norm(g) * np.linalg.norm(sec)))
            row[f"ratio{gamma:g}"] = float(np.linalg.norm(g) / np.linalg.norm(sec))
            row[f"t{gamma:g}"] = t
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(
        "\n| sample | disks | eps_a range | ensemble | exact AD: cos / norm ratio | truncated AD: cos / norm ratio "
        "| secant grad (kn, ks, mu) | truncated AD grad |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['size_mm']:.0f} mm | {r['n']} | {100 * r['strain']:.1f} % | {r['ensemble']} | "
            f"{r['cos1']:.2f} / {r['ratio1']:.2g} | {r['cos0']:.3f} / {r['ratio0']:.2f} | "
            f"{', '.join(f'{x:.3g}' for x in r['secant'])} | {', '.join(f'{x:.3g}' for x in r['g0'])} |"
        )
    return rows


def optimizers(args):
    pb = problem(args.size, (0,), strain=0.01, cache=args.cache)
    tgt = bf.target_from_simulation(pb)
    theta0 = bf.THETA_REF * np.array([0.65, 1.4, 0.65])
    rows = []
    res = bf.make_residuals(pb, tgt)
    for method, kw in [("lm", {}), ("lm", dict(broyden=False)), ("lbfgs", {}), ("adam", dict(lr=0.05))]:
        r = bf.calibrate(pb, tgt, theta0, method=method, iters=args.iters, residuals=res, **kw)
        hist = r.history
        err = [max(abs(h["kn"] / bf.TABLE1["kn"] - 1), abs(h["mu"] / bf.TABLE1["mu"] - 1)) for h in hist]
        hit = next((h["evals"] for h, e in zip(hist, err) if e < 0.05), None)
        l1 = next((h["evals"] for h in hist if h["loss"] < 1e-2 * r.loss0), None)
        row = dict(
            method=method,
            **kw,
            evals=r.n_evals,
            loss0=r.loss0,
            loss=r.loss,
            theta=r.theta.tolist(),
            evals_to_5pct=hit,
            evals_to_loss_1pct=l1,
            wall_s=r.wall_time_s,
            history=hist,
        )
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "history"}), flush=True)
    print(
        "\n| method | evals (loss+grad) | evals to kn, mu within 5 % | evals to loss < 1 % of start | final loss "
        "| kn/kn* | ks/ks* | mu/mu* | wall [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        t = np.array(r["theta"]) / bf.THETA_REF
        name = r["method"] + (f" (lr {r['lr']})" if "lr" in r else "") + (" (no Broyden)" if "broyden" in r else "")
        print(
            f"| {name} | {r['evals']} | {r['evals_to_5pct']} | {r['evals_to_loss_1pct']} | {r['loss']:.3g} | "
            f"{t[0]:.3f} | {t[1]:.3f} | {t[2]:.3f} | {r['wall_s']:.0f} |"
        )
    return rows


def acceptance(args):
    size = args.size
    seeds = tuple(range(args.ensemble))
    t0 = time.perf_counter()
    pb = problem(size, seeds, strain=args.strain, cache=args.cache)
    t_build = time.perf_counter() - t0
    tgt = bf.target_from_simulation(pb, label="in-silico (pembjax, Table 1)")
    theta0 = bf.THETA_REF * np.array([float(x) for x in args.start.split(",")])
    res = bf.make_residuals(pb, tgt)
    vg = bf.make_value_and_grad(res, "fwd")
    z0 = jnp.log(jnp.asarray(theta0 / bf.THETA_REF))
    _, t_compile = timed(vg, z0)
    _, t_grad = timed(vg, z0)
    val = bf.make_value(res)
    timed(val, z0)
    _, t_primal = timed(val, z0)
    r = bf.calibrate(
        pb,
        tgt,
        theta0,
        method="lm",
        iters=args.iters,
        residuals=res,
        callback=lambda e: print(json.dumps(e), flush=True),
    )
    rel = r.theta / bf.THETA_REF - 1
    # flatness: loss along each parameter through the fit (others held), factors of the fitted value
    zf = jnp.log(jnp.asarray(r.theta / bf.THETA_REF))
    profile = {}
    for k, name in enumerate(bf.NAMES):
        profile[name] = {f: float(val(zf.at[k].add(np.log(f)))[0]) for f in (0.7, 0.85, 0.95, 1.0, 1.05, 1.15, 1.3)}
    print("profile", json.dumps(profile), flush=True)
    out = dict(
        profile=profile,
        size_mm=size * 1e3,
        n=pb.n_particles,
        ensemble=len(seeds),
        confining=list(CONF),
        strain=args.strain,
        steps=dict(consolidation=pb.consolidation_steps, shear=pb.shear_steps),
        theta0=theta0.tolist(),
        theta=r.theta.tolist(),
        rel_err=rel.tolist(),
        se_rel=r.se_rel.tolist(),
        loss0=r.loss0,
        loss=r.loss,
        evals=r.n_evals,
        t_build_s=t_build,
        t_compile_s=t_compile,
        t_grad_s=t_grad,
        t_primal_s=t_primal,
        t_calibration_s=r.wall_time_s,
        history=r.history,
    )
    print(json.dumps({k: v for k, v in out.items() if k != "history"}), flush=True)
    return out


def macro(args):
    pb = problem(args.size, tuple(range(args.ensemble)), strain=args.strain, n_records=15, cache=args.cache)
    r = bf.fit_friction_angle(pb, 24.0, mu0=0.7, iters=args.iters, callback=lambda e: print(json.dumps(e), flush=True))
    out = dict(size_mm=args.size * 1e3, n=pb.n_particles, strain=args.strain, ensemble=args.ensemble, **r)
    print(json.dumps({k: v for k, v in out.items() if k != "history"}), flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("section", choices=["accuracy", "chaos", "optimizers", "acceptance", "macro"])
    ap.add_argument("--out", default="/tmp")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/pembjax-calibration"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--size", type=float, default=0.06, help="sample side [m] (acceptance, macro)")
    ap.add_argument("--strain", type=float, default=0.01, help="axial strain range (acceptance, macro)")
    ap.add_argument("--ensemble", type=int, default=1)
    ap.add_argument("--iters", type=int, default=15)
    ap.add_argument("--start", default="1.4,0.6,0.65", help="acceptance: start as multiples of Table 1 (kn,ks,mu)")
    ap.add_argument("--tag", default="", help="suffix of the JSON file name")
    args = ap.parse_args()
    t = time.perf_counter()
    out = globals()[args.section](args)
    print(f"\n[{args.section}] {time.perf_counter() - t:.0f} s on {os.cpu_count()} CPU cores, jax {jax.__version__}")
    with open(os.path.join(args.out, f"calibration_{args.section}{args.tag}.json"), "w") as f:
        json.dump(out, f, indent=1, default=float)


if __name__ == "__main__":
    main()
