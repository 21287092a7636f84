"""Calibration at the study's size (issue 13, item 2): 200 mm samples, a target from the production biaxial
test on packings the model never uses, and what limits the identification.

    python benchmarks/archive/calibration_200mm.py target   # in-silico target: production test on seeds 101-103 (cached)
    python benchmarks/archive/calibration_200mm.py bias     # forward-model options vs the production test, same packing
    python benchmarks/archive/calibration_200mm.py noise    # linearised parameter shifts: model error, packing scatter
    python benchmarks/archive/calibration_200mm.py fit --start 1.4,0.6,1.4   # one calibration from a start, timed
    python benchmarks/archive/calibration_200mm.py check --theta KN,KS,MU    # fitted values through the production test
    python benchmarks/archive/calibration_200mm.py design   # linearised choice of the loss: packing scatter of the fit
    python benchmarks/archive/calibration_200mm.py gls --start 1.4,0.6,1.4   # whitened (GLS) q loss, Broyden LM, 3 packings
    python benchmarks/archive/calibration_200mm.py gls --strain 0.02 --peak-window 0.03 --devices 2   # + the peak, 2 cores

Units SI. Each section prints its table and writes ``<out>/calibration200_<section><tag>.json``. Samples
(radius expansion, porosity 0.18, 2,956 disks) and the target are cached in ``--cache``; the target file
holds its key (seeds, size, stresses, strain grid, pembjax version) and is reused only when it matches.
Since the third pass the target's curves, the replicate and the sensitivity runs reach 3 % (past most peaks;
new keys, so the second pass's caches are not reused). Results: benchmarks/calibration.md, section "At 200 mm
against the production test" and its second and third passes.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import time

import numpy as np

import pembjax

pembjax.enable_x64()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from pembjax import calibrate as cal  # noqa: E402
from pembjax.scenes import biaxial as bx  # noqa: E402

SIZE = 0.2
CONF = (20e3, 30e3, 40e3)
TARGET_SEEDS = (101, 102, 103)
TARGET_STRAIN, TARGET_POINTS = 0.03, 61     # the target's curves on 0-3 % (0.05 % spacing): past the peaks
REPLICATE_STRAIN = 0.03                     # replicate and sensitivity runs to 3 %, 0.05 % records


def seeds_arg(text):
    return tuple(int(x) for x in text.split(","))


def target(args):
    """The production biaxial test with its defaults (to 10 %) on the target seeds: mean q, eps_v on 0-2 %."""
    key = dict(seeds=list(args.target_seeds), size=SIZE, confining=list(CONF), fit_strain=TARGET_STRAIN,
               n_points=TARGET_POINTS, version=pembjax.__version__, x64=True)
    path = os.path.join(args.cache, "target_" + hashlib.sha256(json.dumps(key, sort_keys=True).encode())
                        .hexdigest()[:16] + ".pkl")
    if os.path.exists(path):
        with open(path, "rb") as f:
            stored = pickle.load(f)
        if stored.get("key") == key:
            return stored["target"], stored["wall_s"], path
    packs = cal.make_packings(SIZE, args.target_seeds, cache_dir=args.cache)
    t = time.perf_counter()
    tgt = cal.curves_target(packs, SIZE, SIZE, CONF, fit_strain=TARGET_STRAIN, n_points=TARGET_POINTS,
                                label=f"in-silico: production biaxial test, Table 1, seeds {args.target_seeds}")
    wall = time.perf_counter() - t
    os.makedirs(args.cache, exist_ok=True)
    with open(path + ".tmp", "wb") as f:
        pickle.dump(dict(key=key, target=tgt, wall_s=wall), f)
    os.replace(path + ".tmp", path)
    return tgt, wall, path


def section_target(args):
    tgt, wall, path = target(args)
    out = dict(wall_s=wall, seeds=list(args.target_seeds), peak_q={str(k): v.tolist() for k, v in tgt.peak_q.items()})
    for s3 in tgt.confining:
        e, q, v = tgt.curves[s3]
        print(f"sigma3 {s3 / 1e3:.0f} kPa: peak q per packing {np.round(tgt.peak_q[s3] / 1e3, 1).tolist()} kPa; "
              f"q(1 %) {np.interp(0.01, e, q) / 1e3:.2f} +- {np.interp(0.01, e, tgt.spread[s3][0]) / 1e3:.2f} kPa")
    print(f"target: {wall:.0f} s (0 if read from {os.path.basename(path)})")
    return out


def production_curves(packs, **kw):
    """The production test to 2 % (record spacing 0.1 % and the 0.5 % speed ramp of the 10 % target run)."""
    runs = []
    for pos, r in packs:
        t = time.perf_counter()
        res = bx.biaxial_test(pos, r, SIZE, SIZE, CONF, axial_strain=0.02, n_records=20, **kw)
        runs.append(dict(eps=np.asarray(res.axial_strain), q=np.asarray(res.q), v=np.asarray(res.volumetric_strain),
                         peak_q=np.asarray(res.peak_q), wall_s=time.perf_counter() - t))
    return runs


def misfit(sim, run, tgt):
    """rms of (model - production) over the model's records, q and eps_v, scaled as the loss scales them."""
    rows = []
    for k, s3 in enumerate(CONF):
        _, tq, tv = tgt.curves[s3]
        e = np.asarray(sim["eps_a"][k])
        qp, vp = np.interp(e, run["eps"][k], run["q"][k]), np.interp(e, run["eps"][k], run["v"][k])
        dq, dv = (np.asarray(sim["q"][k]) - qp) / np.abs(tq).max(), (np.asarray(sim["eps_v"][k]) - vp) / np.abs(tv).max()
        rows.append(dict(q=float(np.sqrt(np.mean(dq ** 2))), v=float(np.sqrt(np.mean(dv ** 2))), v_mean=float(dv.mean())))
    return rows


BIAS_OPTIONS = {"I = 2.5e-4 (2x the production rate)": {},
                "I = 2.5e-4, v_eps = 1e-4 m/s": dict(v_eps=1e-4),
                "I = 2.5e-4, sign(v) damping (v_eps = 0)": dict(v_eps=0.0),
                "I = 2.5e-4, 3,000 in-graph consolidation steps": dict(consolidation_steps=3000),
                "I = 2.5e-4, 10,000 host consolidation steps": dict(preconsolidation_steps=10000),
                "I = 1.25e-4 (the production rate): matched_problem": dict(inertial_number=1.25e-4)}


def section_bias(args):
    tgt, _, _ = target(args)
    packs = cal.make_packings(SIZE, (0,), cache_dir=args.cache)
    run = production_curves(packs)[0]
    rows = []
    for name, kw in BIAS_OPTIONS.items():
        t = time.perf_counter()
        pb = cal.matched_problem(packs, SIZE, SIZE, CONF, axial_strain=0.012, **{"inertial_number": 2.5e-4, **kw})
        sim = cal.simulate(pb)
        rows.append(dict(option=name, wall_s=time.perf_counter() - t, shear_steps=pb.shear_steps,
                         misfit=misfit(sim, run, tgt)))
        print(json.dumps(rows[-1]), flush=True)
    print("\n| forward model (affine frame, 500 + 3,000 consolidation steps) | q misfit 20 / 30 / 40 kPa | "
          "eps_v misfit 20 / 30 / 40 kPa | primal [s] |\n|---|---|---|---|")
    for r in rows:
        m = r["misfit"]
        qs = " / ".join(f"{x['q']:.3f}" for x in m)
        vs = " / ".join(f"{x['v']:.3f}" for x in m)
        print(f"| {r['option']} | {qs} | {vs} | {r['wall_s']:.0f} |")
    return dict(production_wall_s=run["wall_s"], rows=rows)


def _residuals_like_loss(tgt, eps_model, get):
    """The loss's residuals (calibrate.residuals_of_curves) of curves get(k, e) -> (q, eps_v) at the
    model's record strains ``eps_model`` (S, R + 1)."""
    qv = [get(k, e) for k, e in enumerate(eps_model)]
    curves = dict(eps_a=eps_model, q=np.array([q for q, _ in qv]), eps_v=np.array([v for _, v in qv]))
    return np.asarray(cal.residuals_of_curves(tgt, CONF, curves))


def section_noise(args):
    """J of the residuals at Table 1 (matched_problem to 2 %, model packings), the residual vectors of
    the model and of the production test on the same packings against the target, and per fit window the
    Gauss-Newton shift dz = -pinv(J) r each of them implies; the packings' scatter from each packing's
    production curve about their mean (the std of the shift between two independent 3-packing means)."""
    tgt, _, _ = target(args)
    packs = cal.make_packings(SIZE, args.model_seeds, cache_dir=args.cache)
    runs = production_curves(packs)
    pb = cal.matched_problem(packs, SIZE, SIZE, CONF, axial_strain=0.02)
    vg = cal.make_value_and_grad(cal.make_residuals(pb, tgt, checkpoint=False), "fwd")
    t = time.perf_counter()
    _, _, r, J, aux = jax.block_until_ready(vg(jnp.zeros(3)))
    t_jac = time.perf_counter() - t                   # compile + one loss, gradient and Jacobian
    r, J = np.asarray(r), np.asarray(J)
    eps = np.asarray(aux["curves"]["eps_a"])
    one = lambda p: (lambda k, e: (np.interp(e, p["eps"][k], p["q"][k]), np.interp(e, p["eps"][k], p["v"][k])))  # noqa: E731
    mean = lambda k, e: tuple(np.mean([one(p)(k, e)[j] for p in runs], 0) for j in (0, 1))  # noqa: E731
    r_prod = _residuals_like_loss(tgt, eps, mean)
    r_each = [_residuals_like_loss(tgt, eps, one(p)) - r_prod for p in runs]
    n = eps.shape[1]
    eps_rows = np.concatenate([eps[k] for k in range(len(CONF)) for _ in (0, 1)])
    kind = np.concatenate([np.full(n, j) for _ in CONF for j in (0, 1)])
    rows = []
    for w_v in (1, 0):
        for win in (0.006, 0.01, 0.012, 0.015, 0.02):
            sel = (eps_rows <= win + 1e-9) & ((kind == 0) | (w_v > 0))
            P = np.linalg.pinv(J[sel])
            shift = lambda rr: (np.exp(-P @ rr[sel]) - 1).tolist()  # noqa: E731
            dz = np.array([-P @ x[sel] for x in r_each])
            sig = np.sqrt((dz ** 2).sum(0) / max(len(runs) - 1, 1))      # one packing's std
            rows.append(dict(w_v=w_v, window=win, loss_model=float(np.mean(r[sel] ** 2)),
                             loss_production=float(np.mean(r_prod[sel] ** 2)),
                             shift_model=shift(r), shift_model_minus_production=shift(r - r_prod),
                             shift_production=shift(r_prod),
                             std_two_means=(sig * np.sqrt(2 / len(runs))).tolist()))
    print(f"\nJacobian at Table 1: {t_jac:.0f} s ({len(args.model_seeds)} packings x 3 stresses, {pb.shear_steps} "
          "shear steps)\n")
    print("| data | window | loss: model / production | shift: model error (model - production) | "
          "shift: packings (production 0-2 vs target) | packing-scatter std of the shift (two 3-packing means) |")
    print("|---|---|---|---|---|---|")
    pc = lambda v: ", ".join(f"{100 * x:+.1f}" for x in v)  # noqa: E731
    for x in rows:
        print(f"| {'q, eps_v' if x['w_v'] else 'q'} | {100 * x['window']:.1f} % | {x['loss_model']:.5f} / "
              f"{x['loss_production']:.5f} | {pc(x['shift_model_minus_production'])} | {pc(x['shift_production'])} | "
              f"{', '.join(f'{100 * s:.1f}' for s in x['std_two_means'])} |")
    return dict(model_seeds=list(args.model_seeds), jacobian_s=t_jac, shear_steps=pb.shear_steps,
                production_wall_s=[p["wall_s"] for p in runs], rows=rows)


def section_fit(args):
    tgt, _, _ = target(args)
    packs = cal.make_packings(SIZE, args.model_seeds, cache_dir=args.cache)
    t0 = time.perf_counter()
    pb = cal.matched_problem(packs, SIZE, SIZE, CONF, axial_strain=args.strain)
    t_build = time.perf_counter() - t0
    start = np.array([float(x) for x in args.start.split(",")])
    w_v = 0.0 if args.q_only else None
    r = cal.calibrate(pb, tgt, start * cal.THETA_REF, iters=args.iters, w_v=w_v,
                      callback=lambda e: print(json.dumps(e), flush=True))
    rel = r.theta / cal.THETA_REF - 1
    total = time.perf_counter() - t0
    out = dict(r.to_json(), start=start.tolist(), rel_err=dict(zip(cal.NAMES, rel.tolist())), build_s=t_build,
               total_s=total, model_seeds=list(args.model_seeds), strain=args.strain, q_only=bool(args.q_only),
               shear_steps=pb.shear_steps, n_records=pb.n_records)
    print(f"\nstart {start.tolist()} x Table 1 -> kn {100 * rel[0]:+.1f} %, ks {100 * rel[1]:+.1f} %, "
          f"mu {100 * rel[2]:+.1f} %; loss {r.loss0:.4g} -> {r.loss:.4g} in {r.n_evals} evaluations, "
          f"{total:.0f} s (build {t_build:.0f} s)")
    return out


REPLICATE_SEEDS = tuple(range(3, 12))


def cached_curves(args, prefix, key, compute):
    """``compute()`` stored in ``<cache>/<prefix>_<sha256(key)[:16]>.pkl`` with its key, reused only when the
    stored key matches."""
    path = os.path.join(args.cache, f"{prefix}_" + hashlib.sha256(json.dumps(key, sort_keys=True).encode())
                        .hexdigest()[:16] + ".pkl")
    if os.path.exists(path):
        with open(path, "rb") as f:
            stored = pickle.load(f)
        if stored.get("key") == key:
            return stored["curves"]
    curves = compute()
    os.makedirs(args.cache, exist_ok=True)
    with open(path + ".tmp", "wb") as f:
        pickle.dump(dict(key=key, curves=curves), f)
    os.replace(path + ".tmp", path)
    return curves


def replicates(args, seeds=REPLICATE_SEEDS):
    """The production test to 2 % (40 records, speed ramp over 0.5 %, Table 1) on ``seeds`` (default
    REPLICATE_SEEDS, neither the model's nor the target's), cached under its key: the packing scatter for
    the whitening."""
    n_rec = int(round(REPLICATE_STRAIN / 0.0005))
    key = dict(seeds=list(seeds), size=SIZE, confining=list(CONF), axial_strain=REPLICATE_STRAIN, n_records=n_rec,
               ramp_records=10, version=pembjax.__version__, x64=True)

    def compute():
        curves = []
        for pos, r in cal.make_packings(SIZE, seeds, cache_dir=args.cache):
            res = bx.biaxial_test(pos, r, SIZE, SIZE, CONF, axial_strain=REPLICATE_STRAIN, n_records=n_rec,
                                  ramp_records=10)
            curves.append(dict(eps_a=np.asarray(res.axial_strain), q=np.asarray(res.q),
                               eps_v=np.asarray(res.volumetric_strain)))
        return curves
    return cached_curves(args, "replicates", key, compute)


def section_gls(args):
    """One calibration with the whitened q loss (generalised least squares with the packing covariance of
    REPLICATE_SEEDS, shrinkage 0.5, window = the fit strain; with --eps-v also eps_v, with --peak-window the
    peak q over (0, that strain]) on a model of the model seeds (run to the larger of the two strains),
    Broyden LM from a secant start, timed from the problem's build; --devices splits the model's batch."""
    tgt, _, _ = target(args)
    w_v = 1.0 if args.eps_v else 0.0                  # the whitened loss: q only unless --eps-v
    W = None if args.unweighted else cal.packing_whitening(tgt, CONF, replicates(args), args.strain, w_v=w_v,
                                                           shrinkage=args.shrinkage, peak_window=args.peak_window)
    packs = cal.make_packings(SIZE, args.model_seeds, cache_dir=args.cache)
    t0 = time.perf_counter()
    pb = cal.matched_problem(packs, SIZE, SIZE, CONF, axial_strain=max(args.strain, args.peak_window))
    res = cal.make_residuals(pb, tgt, checkpoint=False, whiten=W, window=args.strain, peak_window=args.peak_window,
                             w_v=w_v if W is not None else (0.0 if args.q_only else None),
                             devices=jax.devices()[:args.devices] if args.devices > 1 else None)
    start = np.array([float(x) for x in args.start.split(",")])
    r = cal.calibrate(pb, tgt, start * cal.THETA_REF, iters=args.iters, residuals=res, jacobian=args.jacobian,
                      restarts=args.restarts if args.jacobian == "secant" else 0,
                      callback=lambda e: print(json.dumps(e), flush=True))
    rel = r.theta / cal.THETA_REF - 1
    total = time.perf_counter() - t0
    print(f"\nstart {start.tolist()} x Table 1 -> kn {100 * rel[0]:+.1f} %, ks {100 * rel[1]:+.1f} %, "
          f"mu {100 * rel[2]:+.1f} %; loss {r.loss0:.4g} -> {r.loss:.4g} in {r.n_evals} evaluations, {total:.0f} s")
    return dict(r.to_json(), start=start.tolist(), rel_err=dict(zip(cal.NAMES, rel.tolist())), total_s=total,
                model_seeds=list(args.model_seeds), replicate_seeds=list(REPLICATE_SEEDS), strain=args.strain,
                peak_window=args.peak_window, eps_v=bool(args.eps_v), q_only=bool(args.q_only), devices=args.devices,
                unweighted=bool(args.unweighted),
                shrinkage=args.shrinkage, shear_steps=pb.shear_steps, n_records=pb.n_records)


FD_STEP = 0.1


def model_sensitivity(args):
    """The 3-packing model (model seeds, matched_problem to 2 %) at Table 1 and at z = +-FD_STEP in each
    log-parameter (7 primal runs, cached under their key): its curves there. Central differences on the
    scale of a fit, not the truncated derivative (which holds the geometry fixed inside a record block and
    so gives d ln q / d ln kn ~ 1)."""
    key = dict(seeds=list(args.model_seeds), size=SIZE, confining=list(CONF), axial_strain=REPLICATE_STRAIN,
               fd_step=FD_STEP, version=pembjax.__version__, x64=True)

    def compute():
        pb = cal.matched_problem(cal.make_packings(SIZE, args.model_seeds, cache_dir=args.cache), SIZE, SIZE,
                                    CONF, axial_strain=REPLICATE_STRAIN)
        out = {}
        for name, z in [("0", np.zeros(3))] + [(f"{s}{j}", s * FD_STEP * np.eye(3)[j]) for j in range(3)
                                               for s in (1, -1)]:
            t = time.perf_counter()
            out[name] = cal.simulate(pb, cal.THETA_REF * np.exp(z))
            print(f"sensitivity run {name}: {time.perf_counter() - t:.0f} s", flush=True)
        return out
    return cached_curves(args, "sensitivity", key, compute)


DESIGN_LOSSES = {"q, eps_v to 1.5 %": (0.015, 1.0, 0.0), "q, eps_v to 2 %": (0.02, 1.0, 0.0),
                 "q to 1.5 %": (0.015, 0.0, 0.0), "q to 2 %": (0.02, 0.0, 0.0), "q to 3 %": (0.03, 0.0, 0.0),
                 "q to 1 % + peak to 3 %": (0.01, 0.0, 0.03), "q to 1.5 % + peak to 3 %": (0.015, 0.0, 0.03),
                 "q to 2 % + peak to 3 %": (0.02, 0.0, 0.03), "q, eps_v to 1 % + peak to 3 %": (0.01, 1.0, 0.03),
                 "q, eps_v to 2 % + peak to 3 %": (0.02, 1.0, 0.03)}
DESIGN_WEIGHTS = ("unit", "diag", "gls 0.7", "gls 0.5", "gls 0.3")


def mean_curve(curves, tgt):
    """The mean curve of several packings' ``curves`` on the target's strain points (as the target and the
    ensemble model average: the peak of the mean, not the mean of the peaks)."""
    e = np.array([tgt.curves[s][0] for s in CONF])
    at = lambda c, f: np.array([np.interp(e[k], c["eps_a"][k], c[f][k]) for k in range(len(CONF))])  # noqa: E731
    return {"eps_a": e, **{f: np.mean([at(c, f) for c in curves], axis=0) for f in ("q", "eps_v")}}


def section_design(args):
    """Linearised design of the loss: for grid residuals (calibrate.grid_residuals) with weights W (unit,
    1/std per point, or the packing whitening with a shrinkage), the Gauss-Newton shift dz = -pinv(W G) W r
    of a residual r, G = dr/dz by central differences of the 3-packing model at Table 1 (model_sensitivity). Cross-validated: W from one
    half of the replicate packings (plus the model's), the std of the shift over the other half (and the
    reverse); the realised shift of the model's packings' production curves against the target with W
    from all replicates. The packings: the production test to 2 % on the model seeds and REPLICATE_SEEDS."""
    tgt, _, _ = target(args)
    sens = model_sensitivity(args)
    cm = sens["0"]
    reps = replicates(args)
    own = replicates(args, args.model_seeds)
    rows = []
    for name, (win, w_v, pw) in DESIGN_LOSSES.items():
        g = lambda c: np.asarray(cal.grid_residuals(tgt, CONF, c, win, w_v=w_v, peak_window=pw))  # noqa: E731
        r0 = g(cm)
        G = np.array([(g(sens[f"1{j}"]) - g(sens[f"-1{j}"])) / (2 * FD_STEP) for j in range(3)]).T
        R_rep, R_own = np.array([g(c) for c in reps]), np.array([g(c) for c in own])
        halves = (R_rep[0::2], R_rep[1::2])
        for wname in DESIGN_WEIGHTS:
            def W_of(Rs):
                if wname == "unit":
                    return np.eye(Rs.shape[1])
                if wname == "diag":
                    return np.diag(np.diag(cal.whitening_of_residuals(Rs, shrinkage=1.0)))
                return cal.whitening_of_residuals(Rs, shrinkage=float(wname.split()[1]))
            sd = []
            for a, b in ((0, 1), (1, 0)):
                W = W_of(np.vstack([halves[a], R_own]))
                P = np.linalg.pinv(W @ G) @ W
                sd.append(np.std(halves[b] @ P.T, axis=0, ddof=1))
            sd1 = np.sqrt((sd[0] ** 2 + sd[1] ** 2) / 2)               # one packing's std of dz
            W = W_of(R_rep)
            P = np.linalg.pinv(W @ G) @ W
            r_t = g({"eps_a": np.array([tgt.curves[s][0] for s in CONF]),
                     "q": np.array([tgt.curves[s][1] for s in CONF]),
                     "eps_v": np.array([tgt.curves[s][2] for s in CONF])})
            real = np.exp(-P @ (g(mean_curve(own, tgt)) - r_t)) - 1
            real12 = np.exp(-P @ (g(mean_curve(list(reps) + list(own), tgt)) - r_t)) - 1   # 12 packings vs target
            merr = np.exp(-P @ (r0 - R_own.mean(0))) - 1
            rows.append(dict(loss=name, weights=wname, std_two_means=(sd1 * np.sqrt(2 / 3)).tolist(),
                             std_target_only=(sd1 * np.sqrt(1 / 3)).tolist(),
                             realised=real.tolist(), realised_12=real12.tolist(), model_error=merr.tolist()))
    pc = lambda v: ", ".join(f"{100 * x:+.1f}" for x in v)  # noqa: E731
    print("| residuals | weights | packing-scatter std of the shift (two 3-packing means) | realised shift "
          "(0-2 vs target) | realised shift (12 packings vs target) | shift from the model's error |\n"
          "|---|---|---|---|---|---|")
    for x in rows:
        print(f"| {x['loss']} | {x['weights']} | {', '.join(f'{100 * s:.1f}' for s in x['std_two_means'])} | "
              f"{pc(x['realised'])} | {pc(x['realised_12'])} | {pc(x['model_error'])} |")
    return dict(model_seeds=list(args.model_seeds), replicate_seeds=list(REPLICATE_SEEDS), rows=rows)


def section_check(args):
    """The given (kn, ks, mu) through the production biaxial test (its defaults, to 10 %) on the target
    packings: peak q against the target's (same packings, Table 1)."""
    tgt, _, _ = target(args)
    kn, ks, mu = (float(x) for x in args.theta.split(","))
    packs = cal.make_packings(SIZE, args.target_seeds, cache_dir=args.cache)
    t = time.perf_counter()
    pk = np.array([bx.biaxial_test(p, r, SIZE, SIZE, CONF, kn=kn, ks=ks, mu=mu).peak_q for p, r in packs])
    wall = time.perf_counter() - t
    rows = []
    for k, s3 in enumerate(CONF):
        ref = tgt.peak_q[s3]
        rows.append(dict(sigma3=s3, peak_q=pk[:, k].tolist(), target_peak_q=ref.tolist(),
                         mean_diff=float(pk[:, k].mean() - ref.mean()), target_std=float(ref.std(ddof=1))))
        print(f"sigma3 {s3 / 1e3:.0f} kPa: peak q {np.round(pk[:, k] / 1e3, 2).tolist()} kPa (mean "
              f"{pk[:, k].mean() / 1e3:.2f}); target {np.round(ref / 1e3, 2).tolist()} (mean {ref.mean() / 1e3:.2f}, "
              f"std {ref.std(ddof=1) / 1e3:.2f})")
    return dict(theta=[kn, ks, mu], wall_s=wall, rows=rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("section", choices=["target", "bias", "noise", "fit", "check", "gls", "design"])
    ap.add_argument("--out", default="/tmp")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/pembjax-calibration"))
    ap.add_argument("--target-seeds", type=seeds_arg, default=TARGET_SEEDS)
    ap.add_argument("--model-seeds", type=seeds_arg, default=(0, 1, 2))
    ap.add_argument("--strain", type=float, default=0.015, help="fit: axial strain of the fit window")
    ap.add_argument("--q-only", action="store_true", help="fit, gls: q only (no eps_v residuals)")
    ap.add_argument("--eps-v", action="store_true", help="gls: whitened q and eps_v residuals (default q only)")
    ap.add_argument("--peak-window", type=float, default=0.0,
                    help="gls: add the peak q over (0, this strain] to the whitened residuals (0: none)")
    ap.add_argument("--start", default="1.4,0.6,1.4", help="fit: start as multiples of Table 1 (kn,ks,mu)")
    ap.add_argument("--iters", type=int, default=15)
    ap.add_argument("--shrinkage", type=float, default=0.5, help="gls: shrinkage of the packing covariance")
    ap.add_argument("--jacobian", default="secant", choices=["first", "secant"], help="gls: the start's Jacobian")
    ap.add_argument("--restarts", type=int, default=2, help="gls: fresh secant Jacobians when LM stalls")
    ap.add_argument("--unweighted", action="store_true", help="gls: the loss's residuals without whitening")
    ap.add_argument("--theta", default=",".join(str(x) for x in cal.THETA_REF), help="check: kn,ks,mu")
    ap.add_argument("--devices", type=int, default=1,
                    help="gls: split the model's batch over this many host devices (one per core)")
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    if args.devices > 1:
        jax.config.update("jax_num_cpu_devices", args.devices)      # before any JAX operation
    t = time.perf_counter()
    out = globals()["section_" + args.section](args)
    print(f"\n[{args.section}] {time.perf_counter() - t:.0f} s on {os.cpu_count()} CPU cores, jax {jax.__version__}")
    with open(os.path.join(args.out, f"calibration200_{args.section}{args.tag}.json"), "w") as f:
        json.dump(out, f, indent=1, default=float)


if __name__ == "__main__":
    main()
