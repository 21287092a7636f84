"""``pembjax calibrate``: fit (kn, ks, mu) to biaxial curves from a CSV by gradients.

Register with ``register(subparsers)`` (pembjax/cli.py collects the command modules).
"""
from __future__ import annotations

import argparse
import csv
import logging
import os
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from pembjax import atomic
from pembjax.cli_common import (add_output_options, check_args, check_memory, check_value, float_in, float_list,
                                int_in, positive_float, prepare_out, save_outputs)
from pembjax.errors import UsageError

if TYPE_CHECKING:
    from pembjax.calibrate.target import Target
logger = logging.getLogger("pembjax.calibrate")

DEFAULT_OUT = "pembjax-out/calibrate"
HISTORY_FIELDS = ["iter", "evals", "loss", "kn", "ks", "mu", "grad_norm", "wall_s"]


def write_history(path: str, history: Sequence[dict]) -> None:
    """The optimiser history as CSV (kn, ks [N/m], mu [-], wall_s [s])."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HISTORY_FIELDS, extrasaction="ignore")
        w.writeheader()
        for h in history:
            w.writerow(h)


def plot_fit(path: str, target: Target, curves: dict, confining: Sequence[float], title: str = "") -> None:
    """q(eps_a) of the target (markers) and of the model (lines), one colour per sigma_3 (PNG)."""
    from pembjax.plotting import figure
    fig, ax = figure(figsize=(6, 4.2))
    for k, s3 in enumerate(confining):
        match = [c for c in target.curves if abs(c - s3) <= 1e-6 * s3]
        col = f"C{k}"
        if match:
            e, q, _ = target.curves[match[0]]
            ax.plot(100 * np.asarray(e), np.asarray(q) / 1e3, "o", ms=4, color=col, mfc="none",
                    label=f"target, $\\sigma_3$ = {s3 / 1e3:g} kPa")
        ax.plot(100 * np.asarray(curves["eps_a"][k]), np.asarray(curves["q"][k]) / 1e3, "-", color=col,
                label=f"model, $\\sigma_3$ = {s3 / 1e3:g} kPa")
    ax.set_xlabel("axial strain $\\varepsilon_a$ [%]")
    ax.set_ylabel("deviatoric stress q [kPa]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)


#: option checks, applied before any work (one line naming the option, exit status 2)
CHECKS = dict(size=float_in(0.02, lo_open=False, unit="m"), seeds=int_in(1, 64), iters=int_in(1),
              strain=float_in(0.0, 0.5), records=int_in(2), consolidation=int_in(0), preconsolidation=int_in(0),
              inertial_number=float_in(0.0, 1e-2, hi_open=False), macro_phi=float_in(0.0, 90.0, unit="deg"),
              confining=float_list(positive_float("Pa")), shrinkage=float_in(0.0, 1.0, lo_open=False, hi_open=False),
              peak_window=float_in(0.0, 0.5), devices=int_in(1, 256), replicate_packings=int_in(0, 64),
              target_samples=float_in(1.0, 1e6, lo_open=False, hi_open=False), restarts=int_in(0, 20),
              jobs=int_in(1, 1024))
#: the differentiable model's defaults of the options whose default depends on the model
DIFFERENTIABLE_DEFAULTS = dict(size=0.06, seeds=1, records=10, consolidation=500, preconsolidation=3000,
                               inertial_number=2e-3)
INIT = float_list(positive_float(), min_len=3, max_len=3)


def _check_target_path(path):
    """The file --write-in-silico writes: not a folder, in a writable folder (created if needed)."""
    if os.path.isdir(path):
        raise UsageError(f"TARGET {path!r} is a folder; give the CSV file to write")
    prepare_out(os.path.dirname(os.path.abspath(path)), option=f"TARGET {path!r} (its folder)")


def _replicate_curves(args, tgt):
    """--replicates: target-format CSVs of the same test on other packings -> curves dicts (per stress of
    the target), for :func:`pembjax.calibrate.loss.packing_whitening`; one line for a bad file."""
    from pembjax import calibrate as cal
    paths = [p for p in args.replicates.split(",") if p.strip()]
    if len(paths) < 3:
        raise UsageError(f"--replicates needs at least 3 CSV files (comma-separated); got {len(paths)}")
    out = []
    for path in paths:
        try:
            rep = cal.load_target_csv(path.strip())
        except cal.TargetError as e:
            raise UsageError(f"--replicates: {e}") from None
        rows = []
        for s3 in tgt.confining:
            match = [k for k in rep.curves if abs(k - s3) <= 1e-6 * s3]
            if not match:
                raise UsageError(f"--replicates: {path} has no curve at sigma3 = {s3:g} Pa")
            rows.append(rep.curves[match[0]])
        out.append(dict(eps_a=[r[0] for r in rows], q=[r[1] for r in rows],
                        eps_v=[r[2] if r[2] is not None else np.zeros_like(r[0]) for r in rows]))
    return out


def _devices(n):
    """--devices N: the first N JAX devices (on a CPU, N host devices, one per core, made here before JAX
    starts its backend); None for one."""
    if n is None or n == 1:
        return None
    import jax
    try:
        jax.config.update("jax_num_cpu_devices", int(n))
    except RuntimeError:
        pass                       # the backend is already running: use what it has
    devs = jax.devices()
    if len(devs) < n:
        raise UsageError(f"--devices must be in [1, {len(devs)}] (the devices JAX has); got {n}")
    return devs[:n]


def _problem(args, confining, strain):
    from pembjax import calibrate as cal
    packs = cal.make_packings(args.size, tuple(range(args.seeds)), cache_dir=args.cache)
    return cal.make_problem(packs, args.size, args.size, confining, axial_strain=strain, n_records=args.records,
                            consolidation_steps=args.consolidation, preconsolidation_steps=args.preconsolidation,
                            inertial_number=args.inertial_number)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from pembjax import calibrate as cal
    from pembjax.calibrate import production_cli
    from pembjax.dem.memory import disks_in_area
    check_args(args, CHECKS)
    theta0 = np.array(check_value("--init", args.init, INIT)) if args.init else cal.THETA_REF.copy()
    if args.model == "production":
        production_cli.check(args)
        if args.seeds + args.replicate_packings < 3:
            raise UsageError(f"--seeds + --replicate-packings must be >= 3 (the intervals need 3 packings); "
                             f"got {args.seeds} + {args.replicate_packings}")
        if args.jobs is not None:
            from pembjax.parallel import usable_cores
            if args.jobs > len(usable_cores()):
                raise UsageError(f"--jobs must be in [1, {len(usable_cores())}] (the cores this process may use); "
                                 f"got {args.jobs}")
    else:
        for dest, v in DIFFERENTIABLE_DEFAULTS.items():
            if getattr(args, dest) is None:
                setattr(args, dest, v)
    if args.jacobian != "every" and args.method != "lm":
        raise UsageError(f"--jacobian {args.jacobian} needs --method lm (the Broyden updates are LM's); "
                         f"got --method {args.method}")
    if args.peak_window is not None and not args.replicates:
        raise UsageError("--peak-window needs --replicates (the peak is a term of the whitened loss)")
    devices = _devices(args.devices)
    reps = None
    if args.unload_reload and not (args.write_in_silico and args.model == "production"):
        raise UsageError("--unload-reload needs --write-in-silico with --model production (a target file "
                         "carries its own loop in its unload_* columns)")
    if args.unload_reload:
        from pembjax.scenes.biaxial import UNLOAD_RELOAD
        if not UNLOAD_RELOAD["at"] < (args.strain or 0.02):
            raise UsageError(f"--unload-reload starts its loop at {UNLOAD_RELOAD['at']:g} axial strain: --strain "
                             f"must be larger; got {args.strain:g}")
    if args.write_in_silico:
        _check_target_path(args.target)
        n_conf = len(args.confining)
    else:
        try:
            tgt = cal.load_target_csv(args.target)
        except cal.TargetError as e:
            raise UsageError(str(e)) from None
        n_conf = len(tgt.confining)
        if tgt.unload and args.model != "production":
            raise UsageError(f"{args.target}: its unload_* columns (an unload-reload loop) need --model production")
        if args.replicates:
            reps = _replicate_curves(args, tgt)
        t_max = float(min(np.max(c[0]) for c in tgt.curves.values()))
        if args.peak_window is not None and args.peak_window > t_max * (1 + 1e-9):
            raise UsageError(f"--peak-window must be in (0, {t_max:g}] (the target's strain range); "
                             f"got {args.peak_window:g}")
        prepare_out(args.out)
    prepare_out(args.cache, option="--cache")
    check_memory(round(disks_in_area(args.size ** 2)), f"--size {args.size:g} m", "--size",
                 batch=args.seeds * n_conf)
    log = (lambda *a: None) if args.quiet else (lambda *a: logger.info("[calibrate] %s", " ".join(map(str, a))))
    t0 = time.perf_counter()
    if args.model == "production":
        if args.write_in_silico:
            return production_cli.write_in_silico(args, log)
        return production_cli.run(args, tgt, theta0, log)
    if args.write_in_silico:
        conf = args.confining
        pb = _problem(args, conf, args.strain or 0.01)
        tgt = cal.target_from_simulation(pb)
        tgt.to_csv(args.target, comment=f"in-silico target: pembjax biaxial, Table 1 (kn={cal.TABLE1['kn']:g} N/m, "
                                        f"ks={cal.TABLE1['ks']:g} N/m, mu={cal.TABLE1['mu']:g}), {pb.n_particles} disks, "
                                        f"{args.size * 1e3:g} mm, seeds {list(range(args.seeds))}")
        log(f"wrote {args.target} ({pb.n_particles} disks, {time.perf_counter() - t0:.1f} s)")
        return 0
    conf = tgt.confining
    strain = args.strain or t_max
    log(f"target {args.target}: sigma3 = {conf.tolist()} Pa, eps_a up to {strain:.4g}")
    pb = _problem(args, conf, max(strain, args.peak_window or 0.0))
    log(f"sample {args.size * 1e3:g} mm, {pb.n_particles} disks x {pb.n_packings} packing(s); "
        f"{pb.consolidation_steps} re-consolidation + {pb.shear_steps} shear steps per evaluation")
    out = dict(target=args.target, size_m=args.size, n_particles=pb.n_particles, packings=pb.n_packings,
               confining_pa=conf.tolist(), axial_strain=strain)
    if args.macro_phi is not None:
        r = cal.fit_friction_angle(pb, args.macro_phi, theta=theta0, iters=args.iters,
                                   callback=lambda e: log(f"it {e['iter']}: mu = {e['mu']:.4f}, "
                                                          f"phi = {e['phi_deg']:.3f} deg"))
        out.update(r, fit="macro")
        theta = theta0.copy()
        theta[2] = r["mu"]
        hist = [dict(iter=h["iter"], evals=h["iter"] + 1, loss=(h["phi_deg"] - args.macro_phi) ** 2, kn=theta0[0],
                     ks=theta0[1], mu=h["mu"], grad_norm=abs(h["dphi_dlogmu"]), wall_s=h["wall_s"]) for h in r["history"]]
    else:
        residuals = None
        ckpt = args.method != "lm" and args.mode == "rev"
        if reps is not None:
            pw = args.peak_window or 0.0
            W = cal.packing_whitening(tgt, conf, reps, strain, shrinkage=args.shrinkage, peak_window=pw)
            residuals = cal.make_residuals(pb, tgt, checkpoint=ckpt, whiten=W, window=strain, peak_window=pw,
                                           devices=devices)
            out.update(whitened=dict(replicates=args.replicates.split(","), shrinkage=args.shrinkage,
                                     peak_window=pw))
        elif devices is not None:
            residuals = cal.make_residuals(pb, tgt, checkpoint=ckpt, devices=devices)
        r = cal.calibrate(pb, tgt, theta0, method=args.method, mode="fwd" if args.method == "lm" else args.mode,
                          iters=args.iters, residuals=residuals, jacobian=args.jacobian,
                          callback=lambda e: log(f"it {e['iter']} (evals {e['evals']}): loss {e['loss']:.4g}, "
                                                 f"kn {e['kn']:.4g}, ks {e['ks']:.4g}, mu {e['mu']:.4g} "
                                                 f"[{e['wall_s']:.0f} s]"))
        out.update(r.to_json(), fit="curves")
        theta = r.theta
        hist = r.history
    sim = cal.simulate(pb, theta, devices=devices)

    def write(folder):
        write_history(os.path.join(folder, "history.csv"), hist)
        plot_fit(os.path.join(folder, "fit.png"), tgt, sim, pb.confining,
                 title=f"kn = {theta[0]:.4g} N/m, ks = {theta[1]:.4g} N/m, mu = {theta[2]:.4g}")
        out["wall_time_s"] = time.perf_counter() - t0
        out["files"] = [os.path.join(folder, f) for f in ("history.csv", "fit.png", "result.json")]
        atomic.write_json(os.path.join(folder, "result.json"), out, indent=1)

    _, _, written = save_outputs(args.out, write, "calibrate")
    if args.json:
        print(atomic.dumps_json(out))
    else:
        print(f"kn = {theta[0]:.5g} N/m, ks = {theta[1]:.5g} N/m, mu = {theta[2]:.5g}")
        if "se_rel" in out:
            se = out["se_rel"]
            print("relative standard errors (Gauss-Newton): " + ", ".join(f"{k} {100 * v:.2g} %" for k, v in se.items()))
        print(f"wrote {', '.join(out['files'])} ({out['wall_time_s']:.0f} s)")
    return 0 if written else 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "calibrate", help="fit kn, ks, mu to biaxial q(eps_a) curves, with 95 %% intervals",
        description="TARGET: CSV with columns sigma3 [Pa], axial_strain [-] (increasing within each sigma3), "
                    "q [Pa] (optional volumetric_strain [-]); '#' comments. By default the model is the "
                    "production biaxial test (200 mm) on packings pembjax makes; the result has each parameter "
                    "with its 95 % interval from the packings' scatter. Writes history.csv, fit.png and "
                    "result.json to --out; rerun the same command to resume a killed calibration.")
    p.add_argument("target", help="target CSV (or the file to write with --write-in-silico)")
    p.add_argument("--model", choices=["production", "differentiable"], default="production",
                   help="the model: 'production' (default: the production biaxial test on packings pembjax "
                        "makes, secant Levenberg-Marquardt, 95 %% intervals from the packings' scatter) or "
                        "'differentiable' (the batched differentiable biaxial program, gradients)")
    p.add_argument("--size", type=float, default=None,
                   help="side of the square DEM sample [m] (default 0.2 production, 0.06 differentiable)")
    p.add_argument("--seeds", type=int, default=None,
                   help="packings of the model [-] (default 3 production, 1 differentiable)")
    p.add_argument("--replicate-packings", type=int, default=6,
                   help="production: packings run once at the fit for the intervals and the check [-] (default 6)")
    p.add_argument("--target-samples", type=float, default=1,
                   help="production: samples the target's curves average (laboratory specimens per stress) [-] "
                        "(default 1)")
    p.add_argument("--restarts", type=int, default=2,
                   help="production: fresh difference Jacobians when a step finds no lower loss [-] (default 2)")
    p.add_argument("--jobs", type=int, default=None,
                   help="production: worker processes for the runs, one core each [-] (default: every core)")
    p.add_argument("--iters", type=int, default=15, help="optimiser iterations [-] (default 15)")
    p.add_argument("--method", choices=["lm", "adam", "lbfgs"], default="lm",
                   help="optimiser: Levenberg-Marquardt, Adam or L-BFGS")
    p.add_argument("--mode", choices=["fwd", "rev"], default="fwd", help="derivative mode for adam/lbfgs (forward or reverse)")
    p.add_argument("--jacobian", choices=["every", "first", "secant"], default="every",
                   help="lm: forward-mode Jacobian at every trial; only at the start ('first'); or forward "
                        "differences at the start ('secant'); the last two then update it by Broyden (one primal "
                        "run per trial, ~1/6 of a forward-mode evaluation at 200 mm)")
    p.add_argument("--replicates", default="",
                   help="comma-separated CSVs (the target's format) of the same test on >= 3 other packings: fit q "
                        "with the whitened (generalised least-squares) loss of their scatter")
    p.add_argument("--shrinkage", type=float, default=0.5,
                   help="with --replicates: shrinkage of their covariance towards its diagonal [0-1] (default 0.5)")
    p.add_argument("--peak-window", type=float, default=None,
                   help="with --replicates: add the peak q over axial strains (0, this] [-] to the whitened loss "
                        "(the model then runs to this strain; at most the target's range) (default: off)")
    p.add_argument("--devices", type=int, default=None,
                   help="split the packings x stresses over this many devices [-] (on a CPU: host devices, one "
                        "per core) (default: 1)")
    p.add_argument("--init", default="", help="start values 'kn,ks,mu' [N/m, N/m, -] (default: Table 1)")
    p.add_argument("--strain", type=float, default=None, help="axial strain range [-] (default: the target's)")
    p.add_argument("--records", type=int, default=None,
                   help="differentiable: record points on the simulated curve [-] (default 10)")
    p.add_argument("--consolidation", type=int, default=None,
                   help="differentiable: in-graph re-consolidation [steps] (default 500)")
    p.add_argument("--preconsolidation", type=int, default=None,
                   help="differentiable: host consolidation [steps] (default 3000)")
    p.add_argument("--inertial-number", type=float, default=None,
                   help="platen speed as inertial number I [-] (default: the production test's 1.25e-4 with the "
                        "production model, 2e-3 differentiable)")
    p.add_argument("--macro-phi", type=float, default=None,
                   help="macro mode: fit only mu so that the peak friction angle (eq. 4) is this, in DEGREES "
                        "(default: off, kn, ks and mu are fitted to the curves)")
    p.add_argument("--write-in-silico", action="store_true",
                   help="write an in-silico target (Table 1 values) to TARGET and exit")
    p.add_argument("--confining", default="20000,30000,40000", help="sigma3 values [Pa] for --write-in-silico")
    p.add_argument("--unload-reload", action="store_true",
                   help="with --write-in-silico (production model): the tests run an unload-reload loop "
                        "(from 0.5 %% strain, 0.1 %% back and forth) and the file gets its unload_* columns, "
                        "in which ks shows; a target with these columns is fitted with them")
    p.add_argument("--cache", default=os.path.expanduser("~/.cache/pembjax-calibration"),
                   help="folder of cached samples")
    add_output_options(p, DEFAULT_OUT, json_help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_calibrate)
