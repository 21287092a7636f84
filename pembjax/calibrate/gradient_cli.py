"""``pembjax calibrate-gradient``: the gradient-based research path -- kn, ks, mu fitted to biaxial
curves through the batched differentiable biaxial program (:mod:`pembjax.calibrate.forward`,
:func:`pembjax.calibrate.fit.calibrate`), or mu alone to a friction angle (``--phi``).

A research model, not a calibration: at its size (60 mm, one packing by default) the packings decide the
fit far more than the curves do, and a derivative of one chaotic trajectory says nothing about that
scatter; tried on an unseen 200 mm target at Table 1 it returned kn +36 %, ks +32 %, mu -25 % with
Gauss-Newton standard errors of 2-5 % (benchmarks/calibration.md). So it gives values and no interval, and
says so in its output; ``pembjax calibrate`` is the calibration. Register with ``register(subparsers)``.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from typing import Any

import numpy as np

from pembjax import atomic
from pembjax.calibrate.options import TABLE1, THETA_REF
from pembjax.cli_common import (
    add_output_options,
    check_args,
    check_memory,
    float_in,
    float_list,
    int_in,
    positive_float,
    prepare_out,
    save_outputs,
)
from pembjax.errors import UsageError
from pembjax.study import CONFINING_PA

logger = logging.getLogger("pembjax.calibrate")

DEFAULT_OUT = "pembjax-out/calibrate-gradient"
#: what the command says of its numbers (printed, and in result.json)
RESEARCH_NOTE = (
    "research model: the differentiable biaxial program on a small sample; its values carry no "
    "interval (the packings' scatter, which decides a fit at this size, is not in its derivative) "
    "and are not a calibration -- use 'pembjax calibrate'"
)

CHECKS = dict(
    size=float_in(0.02, 0.5, lo_open=False, hi_open=False, unit="m"),
    seeds=int_in(1, 64),
    iters=int_in(1, 1000),
    strain=float_in(0.0, 0.5),
    records=int_in(2, 10000),
    consolidation=int_in(0, 10**7),
    preconsolidation=int_in(0, 10**7),
    inertial_number=float_in(0.0, 1e-2, hi_open=False),
    phi=float_in(0.0, 89.0, unit="deg"),
    confining=float_list(positive_float("Pa", hi=1e8, hi_open=False), distinct=True),
    shrinkage=float_in(0.0, 1.0, lo_open=False, hi_open=False),
    peak_window=float_in(0.0, 0.5),
    devices=int_in(1, 256),
)


def _replicate_curves(args, tgt):
    """--replicates: target-format CSVs of the same test on other packings -> curves dicts (per stress of
    the target), for :func:`pembjax.calibrate.loss.packing_whitening`; one line for a bad file."""
    from pembjax.calibrate.target import TargetError, load_replicates, same_stress

    paths = [p.strip() for p in args.replicates.split(",")]
    if any(not p for p in paths):
        raise UsageError("--replicates has an empty entry (comma-separated CSV files)")
    if len(set(paths)) < len(paths):
        raise UsageError("--replicates names a file twice")
    if len(paths) < 3:
        raise UsageError(f"--replicates needs at least 3 CSV files (comma-separated); got {len(paths)}")
    try:
        reps = load_replicates(paths, tgt, args.strain)
    except TargetError as e:
        raise UsageError(f"--replicates: {e}") from None
    out = []
    for rep in reps:
        rows = [rep.curves[next(k for k in rep.curves if same_stress(k, s3))] for s3 in tgt.confining]
        out.append(
            dict(
                eps_a=[r[0] for r in rows],
                q=[r[1] for r in rows],
                eps_v=[r[2] if r[2] is not None else np.zeros_like(r[0]) for r in rows],
            )
        )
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
        pass  # the backend is already running: use what it has
    devs = jax.devices()
    if len(devs) < n:
        raise UsageError(f"--devices must be in [1, {len(devs)}] (the devices JAX has); got {n}")
    return devs[:n]


def _problem(args, confining, strain):
    from pembjax import calibrate as cal
    from pembjax.samples.packings import make_packings

    packs = make_packings(args.size, tuple(range(args.seeds)), cache_dir=args.cache)
    return cal.make_problem(
        packs,
        args.size,
        args.size,
        confining,
        axial_strain=strain,
        n_records=args.records,
        consolidation_steps=args.consolidation,
        preconsolidation_steps=args.preconsolidation,
        inertial_number=args.inertial_number,
    )


def _log(*a: Any) -> None:
    logger.info("[calibrate-gradient] %s", " ".join(map(str, a)))


def cmd_calibrate_gradient(args: argparse.Namespace) -> int:
    from pembjax import calibrate as cal
    from pembjax.calibrate.report import plot_gradient_fit, write_history, write_result
    from pembjax.calibrate.checks_cli import theta_option
    from pembjax.calibrate.target import TargetError, load_target_csv
    from pembjax.dem.memory import disks_in_area

    check_args(args, CHECKS)
    theta0 = theta_option("--init", args.init) if args.init else THETA_REF.copy()
    if args.jacobian != "every" and args.method != "lm":
        raise UsageError(
            f"--jacobian {args.jacobian} needs --method lm (the Broyden updates are LM's); got --method {args.method}"
        )
    if args.peak_window is not None and not args.replicates:
        raise UsageError("--peak-window needs --replicates (the peak is a term of the whitened loss)")
    if args.write_in_silico and args.phi is not None:
        raise UsageError("--phi fits a friction angle: it writes no target (leave out --write-in-silico)")
    devices = _devices(args.devices)
    reps = None
    if args.write_in_silico:
        if os.path.isdir(args.target):
            raise UsageError(f"TARGET {args.target!r} is a folder; give the CSV file to write")
        prepare_out(os.path.dirname(os.path.abspath(args.target)), option=f"TARGET {args.target!r} (its folder)")
        n_conf = len(args.confining)
    else:
        try:
            tgt = load_target_csv(args.target)
        except TargetError as e:
            raise UsageError(str(e)) from None
        if tgt.unload:
            raise UsageError(
                f"{args.target}: its unload_* columns (an unload-reload loop) are fitted by "
                f"'pembjax calibrate' (the differentiable program runs no loop)"
            )
        n_conf = len(tgt.confining)
        if args.replicates:
            reps = _replicate_curves(args, tgt)
        t_max = tgt.strain_window
        if args.peak_window is not None and args.peak_window > t_max * (1 + 1e-9):
            raise UsageError(
                f"--peak-window must be in (0, {t_max:g}] (the target's strain range); got {args.peak_window:g}"
            )
        prepare_out(args.out)
    prepare_out(args.cache, option="--cache")
    check_memory(round(disks_in_area(args.size**2)), f"--size {args.size:g} m", "--size", batch=args.seeds * n_conf)
    t0 = time.perf_counter()
    if args.write_in_silico:
        pb = _problem(args, args.confining, args.strain or 0.01)
        tgt = cal.target_from_simulation(pb)
        tgt.to_csv(
            args.target,
            comment=f"in-silico target: pembjax's differentiable biaxial program, Table 1 "
            f"(kn={TABLE1['kn']:g} N/m, ks={TABLE1['ks']:g} N/m, mu={TABLE1['mu']:g}), "
            f"{pb.n_particles} disks, {args.size * 1e3:g} mm, "
            f"seeds {list(range(args.seeds))}",
        )
        _log(f"wrote {args.target} ({pb.n_particles} disks, {time.perf_counter() - t0:.1f} s)")
        return 0
    conf = tgt.confining
    strain = args.strain or t_max
    _log(f"target {args.target}: sigma3 = {conf.tolist()} Pa, eps_a up to {strain:.4g}")
    pb = _problem(args, conf, max(strain, args.peak_window or 0.0))
    _log(
        f"sample {args.size * 1e3:g} mm, {pb.n_particles} disks x {pb.n_packings} packing(s); "
        f"{pb.consolidation_steps} re-consolidation + {pb.shear_steps} shear steps per evaluation"
    )
    out = dict(
        target=args.target,
        model="differentiable",
        research_model=RESEARCH_NOTE,
        interval=None,
        size_m=args.size,
        n_particles=pb.n_particles,
        packings=pb.n_packings,
        confining_pa=conf.tolist(),
        axial_strain=strain,
    )
    if args.phi is not None:
        r = cal.fit_friction_angle(
            pb,
            args.phi,
            theta=theta0,
            iters=args.iters,
            callback=lambda e: _log(f"it {e['iter']}: mu = {e['mu']:.4f}, phi = {e['phi_deg']:.3f} deg"),
        )
        out.update(r, fit="phi")
        theta = theta0.copy()
        theta[2] = r["mu"]
        hist = [
            dict(
                iter=h["iter"],
                evals=h["iter"] + 1,
                loss=(h["phi_deg"] - args.phi) ** 2,
                kn=theta0[0],
                ks=theta0[1],
                mu=h["mu"],
                grad_norm=abs(h["dphi_dlogmu"]),
                wall_s=h["wall_s"],
            )
            for h in r["history"]
        ]
    else:
        residuals = None
        ckpt = args.method != "lm" and args.mode == "rev"
        if reps is not None:
            pw = args.peak_window or 0.0
            W = cal.packing_whitening(tgt, conf, reps, strain, shrinkage=args.shrinkage, peak_window=pw)
            residuals = cal.make_residuals(
                pb, tgt, checkpoint=ckpt, whiten=W, window=strain, peak_window=pw, devices=devices
            )
            out.update(whitened=dict(replicates=args.replicates.split(","), shrinkage=args.shrinkage, peak_window=pw))
        elif devices is not None:
            residuals = cal.make_residuals(pb, tgt, checkpoint=ckpt, devices=devices)
        r = cal.calibrate(
            pb,
            tgt,
            theta0,
            method=args.method,
            mode="fwd" if args.method == "lm" else args.mode,
            iters=args.iters,
            residuals=residuals,
            jacobian=args.jacobian,
            callback=lambda e: _log(
                f"it {e['iter']} (evals {e['evals']}): loss {e['loss']:.4g}, "
                f"kn {e['kn']:.4g}, ks {e['ks']:.4g}, mu {e['mu']:.4g} "
                f"[{e['wall_s']:.0f} s]"
            ),
        )
        res = r.to_json()
        res.pop("se_rel")  # a derivative of one trajectory: no interval (see the module)
        out.update(res, fit="curves")
        theta = r.theta
        hist = r.history
    sim = cal.simulate(pb, theta, devices=devices)

    def write(folder):
        write_history(os.path.join(folder, "history.csv"), hist)
        files = ["history.csv", "result.json"]
        if not args.no_plots:
            plot_gradient_fit(
                os.path.join(folder, "fit.png"),
                tgt,
                sim,
                pb.confining,
                title=f"research model (no interval): kn = {theta[0]:.4g} N/m, ks = {theta[1]:.4g} N/m, "
                f"mu = {theta[2]:.4g}",
            )
            files.insert(1, "fit.png")
        write_result(folder, out, files, t0)

    _, _, written = save_outputs(args.out, write, "calibrate-gradient")
    if args.json:
        print(atomic.dumps_json(out))
    else:
        print(f"kn = {theta[0]:.5g} N/m, ks = {theta[1]:.5g} N/m, mu = {theta[2]:.5g}")
        print(RESEARCH_NOTE)
        print(f"wrote {', '.join(out['files'])} ({out['wall_time_s']:.0f} s)")
    return 0 if written else 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "calibrate-gradient",
        help="research: fit kn, ks, mu by gradients through the differentiable biaxial "
        "program (no interval; the calibration is 'pembjax calibrate')",
        description="TARGET: CSV with columns sigma3 [Pa], axial_strain [-] (increasing within each sigma3), "
        "q [Pa] (optional volumetric_strain [-]); '#' comments. The model is the batched "
        "differentiable biaxial program on a small sample (60 mm by default). "
        + RESEARCH_NOTE
        + ". Writes history.csv, fit.png and result.json to --out.",
    )
    g = p.add_argument_group("target")
    g.add_argument("target", help="target CSV (or the file to write with --write-in-silico)")
    g.add_argument(
        "--strain",
        type=float,
        default=None,
        help="axial strain range [-]: the model's run and the loss window; --write-in-silico: the "
        "curves' range, 0.01 if not given (default: the target's range)",
    )
    g.add_argument(
        "--phi",
        type=float,
        default=None,
        metavar="DEG",
        help="fit only mu so that the smooth peak friction angle (eq. 4) is this [deg] (default: off, "
        "kn, ks and mu are fitted to the curves)",
    )
    g.add_argument(
        "--write-in-silico",
        action="store_true",
        help="write an in-silico target (Table 1, the differentiable program) to TARGET and exit",
    )
    g.add_argument(
        "--confining", default=",".join(f"{c:g}" for c in CONFINING_PA), help="sigma3 values [Pa] for --write-in-silico"
    )
    g.add_argument(
        "--replicates",
        default="",
        help="comma-separated CSVs (the target's format) of the same test on >= 3 other packings: fit q "
        "with the whitened (generalised least-squares) loss of their scatter",
    )
    g.add_argument(
        "--shrinkage",
        type=float,
        default=0.5,
        help="with --replicates: shrinkage of their covariance towards its diagonal [0-1]",
    )
    g.add_argument(
        "--peak-window",
        type=float,
        default=None,
        help="with --replicates: add the peak q over axial strains (0, this] [-] to the whitened loss (default: off)",
    )
    g = p.add_argument_group("model")
    g.add_argument("--size", type=float, default=0.06, help="side of the square DEM sample [m]")
    g.add_argument("--seeds", type=int, default=1, help="packings of the model [-]")
    g.add_argument("--records", type=int, default=10, help="record points on the simulated curve [-]")
    g.add_argument("--consolidation", type=int, default=500, help="in-graph re-consolidation [steps]")
    g.add_argument("--preconsolidation", type=int, default=3000, help="host consolidation [steps]")
    g.add_argument("--inertial-number", type=float, default=2e-3, help="platen speed as inertial number I [-]")
    g.add_argument(
        "--devices",
        type=int,
        default=None,
        help="split the packings x stresses over this many devices [-] (on a CPU: host devices, one "
        "per core) (default: 1)",
    )
    g.add_argument(
        "--cache", default=os.path.expanduser("~/.cache/pembjax-calibration"), help="folder of cached samples"
    )
    g = p.add_argument_group("fit")
    g.add_argument("--init", default="", metavar="KN,KS,MU", help="start values [N/m, N/m, -] (default: Table 1)")
    g.add_argument("--iters", type=int, default=15, help="optimiser iterations [-]")
    g.add_argument(
        "--method", choices=["lm", "adam", "lbfgs"], default="lm", help="optimiser: Levenberg-Marquardt, Adam or L-BFGS"
    )
    g.add_argument(
        "--mode", choices=["fwd", "rev"], default="fwd", help="derivative mode for adam/lbfgs (forward or reverse)"
    )
    g.add_argument(
        "--jacobian",
        choices=["every", "first", "secant"],
        default="every",
        help="lm: forward-mode Jacobian at every trial; only at the start ('first'); or forward "
        "differences at the start ('secant'); the last two then update it by Broyden",
    )
    g = p.add_argument_group("output")
    add_output_options(g, DEFAULT_OUT, json_help="print one JSON object", plots_help="skip fit.png")
    p.set_defaults(func=cmd_calibrate_gradient)
