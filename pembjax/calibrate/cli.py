"""``pembjax calibrate``: the production calibration of kn, ks, mu against biaxial curves or macroscopic
values (a friction angle, E50, ...), with 95 % intervals.

Every default comes from the options classes of :mod:`pembjax.calibrate.options`; the gradient-based
research path is its own command (:mod:`pembjax.calibrate.gradient_cli`). Register with
``register(subparsers)`` (pembjax/cli.py collects the command modules).
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from typing import Any

import numpy as np

from pembjax import atomic
from pembjax.calibrate.checks_cli import check_bounds, check_options, read_target, theta_option
from pembjax.calibrate.options import (
    ESTIMATES,
    TABLE1,
    THETA_REF,
    BiaxialModel,
    FitOptions,
    IntervalOptions,
    defaults,
    free_mask,
    parse_fix,
)
from pembjax.cli_common import (
    add_cluster_options,
    add_output_options,
    check_memory,
    check_output_tree,
    check_value,
    choice_list,
    prepare_out,
    save_outputs,
)
from pembjax.errors import UsageError
from pembjax.study import CONFINING_PA, FRICTION_ANGLE_DEG

logger = logging.getLogger("pembjax.calibrate")

DEFAULT_OUT = "pembjax-out/calibrate"
MODEL, FIT, INTERVALS = defaults(BiaxialModel), defaults(FitOptions), defaults(IntervalOptions)
#: --write-in-silico: the curves' range, and their number of points
IN_SILICO_STRAIN, IN_SILICO_POINTS = 0.02, 21
#: the values --write-in-silico --macro may write (--quantities)
QUANTITIES = ("phi", "e50", "psi", "nu_ur", "e_ur")


def _model(args: argparse.Namespace) -> BiaxialModel:
    return BiaxialModel.from_counts(
        args.seeds, args.replicate_packings, size=args.size, inertial_number=args.inertial_number, cache_dir=args.cache
    )


def _backend(args: argparse.Namespace):
    from pembjax import parallel

    return parallel.open_backend(args.jobs, scheduler=args.scheduler, dask_local=args.dask_local)


def _log(*a: Any) -> None:
    logger.info("[calibrate] %s", " ".join(map(str, a)))


def cmd_calibrate(args: argparse.Namespace) -> int:
    from pembjax.dem.memory import disks_in_area

    check_options(args)
    theta0 = theta_option("--init", args.init) if args.init else THETA_REF.copy()
    fix = {}
    if args.fix:
        try:
            fix = parse_fix(args.fix)
        except ValueError as e:
            raise UsageError(f"--fix {e}") from None
        check_bounds("--fix", fix)
    if args.write_in_silico:
        truth = theta_option("--truth", args.truth) if args.truth else THETA_REF.copy()
        path = args.macro if args.macro is not None else args.target
        if os.path.isdir(path):
            raise UsageError(f"{path!r} is a folder; give the CSV file to write")
        prepare_out(os.path.dirname(os.path.abspath(path)), option=f"{path!r} (its folder)")
        quantities = None
        if args.macro is not None:
            quantities = check_value("--quantities", args.quantities or "phi", choice_list(QUANTITIES))
    else:
        tgt = read_target(args)
        try:
            free_mask(tgt.sees, fix)
        except ValueError as e:
            raise UsageError(str(e)) from None
        check_output_tree(
            "--out",
            args.out,
            folders=["runs"],
            files=["history.csv", "result.json"] + ([] if args.no_plots else ["fit.png"]),
        )
    if args.cache:
        prepare_out(args.cache, option="--cache")
    check_memory(round(disks_in_area(args.size**2)), f"--size {args.size:g} m", "--size", batch=1)
    if args.write_in_silico:
        return _write_in_silico(args, path, truth, quantities)
    return _run(args, tgt, theta0, fix)


def _write_in_silico(args: argparse.Namespace, path: str, truth: np.ndarray, quantities) -> int:
    """--write-in-silico: the production test at ``truth`` (default Table 1) on packings of seeds 101, 102,
    ... (--seeds of them) -- curves (the mean of q and eps_v at 21 strains up to --strain, default 2 %,
    with their std; with --unload-reload the loop's columns) or, with --macro, the macro values."""
    from pembjax.calibrate import insilico
    from pembjax.samples.packings import make_packings, make_packings_on

    seeds = tuple(range(insilico.IN_SILICO_SEEDS_FROM, insilico.IN_SILICO_SEEDS_FROM + args.seeds))
    t0 = time.perf_counter()
    what = (
        f"the production biaxial test (pembjax) at kn={truth[0]:g} N/m, ks={truth[1]:g} N/m, mu={truth[2]:g}"
        f"{' (Table 1)' if np.array_equal(truth, THETA_REF) else ''}, {args.size * 1e3:g} mm, mean of packings "
        f"{list(seeds)}"
    )
    opts = _model(args).test_options()
    if args.macro is not None:
        from pembjax.calibrate.residuals import MACRO_STRAIN

        backend = _backend(args)
        try:
            packs = make_packings_on(backend, args.size, list(seeds), args.cache, log=_log)
            tgt, each = insilico.macro_target(
                packs,
                args.size,
                args.confining,
                quantities,
                theta=truth,
                axial_strain=args.strain or MACRO_STRAIN,
                options=opts,
                backend=backend,
                log=_log,
            )
        finally:
            backend.close()
        tgt.to_csv(path, comment=f"in-silico macro target: {what}; fit it with --target-samples {len(seeds)}")
    else:
        strain = args.strain or IN_SILICO_STRAIN
        packs = make_packings(args.size, seeds, cache_dir=args.cache)
        if args.unload_reload:
            from pembjax.scenes.biaxial import UNLOAD_RELOAD

            if not UNLOAD_RELOAD["at"] < strain:
                raise UsageError(
                    f"--unload-reload starts its loop at {UNLOAD_RELOAD['at']:g} axial strain: --strain "
                    f"must be larger; got {strain:g}"
                )
            opts["unload_reload"] = dict(UNLOAD_RELOAD)
        tgt = insilico.curves_target(
            packs,
            args.size,
            args.size,
            args.confining,
            fit_strain=strain,
            n_points=IN_SILICO_POINTS,
            axial_strain=1.25 * strain,
            kn=float(truth[0]),
            ks=float(truth[1]),
            mu=float(truth[2]),
            **opts,
        )
        tgt.to_csv(path, comment=f"in-silico target: {what}")
    _log(f"wrote {path} ({len(seeds)} packings, {time.perf_counter() - t0:.0f} s)")
    return 0


def _run(args: argparse.Namespace, tgt, theta0: np.ndarray, fix: dict) -> int:
    """The production calibration of ``tgt``; writes result.json, history.csv and the figure."""
    from pembjax.calibrate.macro import MacroTarget
    from pembjax.calibrate.production import calibrate_production
    from pembjax.calibrate.report import bound, plot_curves_fit, plot_macro_fit, write_history, write_result

    t0 = time.perf_counter()
    model = _model(args)
    fit = FitOptions(iters=args.iters, restarts=args.restarts)
    intervals = IntervalOptions(target_samples=args.target_samples, estimate=args.estimate.replace("-", "_"))
    macro = isinstance(tgt, MacroTarget)
    name = args.target if args.target is not None else args.macro if args.macro is not None else f"--phi {args.phi:g}"
    _log(
        f"target {name}: sigma3 = {[float(s) for s in tgt.confining]} Pa; model: the production biaxial test, "
        f"{model.size * 1e3:g} mm, packings {list(model.model_seeds)}, replicates {list(model.replicate_seeds)}"
    )
    backend = _backend(args)
    try:
        res = calibrate_production(
            tgt,
            model=model,
            fit=fit,
            intervals=intervals,
            theta0=theta0,
            fix=fix,
            axial_strain=args.strain if macro else None,
            backend=backend,
            store_dir=os.path.join(args.out, "runs"),
            log=_log,
        )
    except ValueError as e:  # a target the model cannot run (e.g. a loop outside its range)
        raise UsageError(str(e)) from None
    finally:
        backend.close()
    out = dict(target=name, size_m=model.size, **res.to_json())
    if macro:
        out["macro_target"] = tgt.to_json()
        if res.macro.get("runs_peak_at_end"):
            logger.warning(
                "pembjax calibrate: warning: %d run(s) had q still rising at --strain %g: their peak "
                "(phi, E50, psi) lies beyond it; raise --strain",
                res.macro["runs_peak_at_end"],
                res.axial_strain,
            )

    def write(folder):
        write_history(os.path.join(folder, "history.csv"), res.history)
        files = ["history.csv", "result.json"]
        if not args.no_plots:
            (plot_macro_fit if macro else plot_curves_fit)(os.path.join(folder, "fit.png"), tgt, res)
            files.insert(1, "fit.png")
        write_result(folder, out, files, t0)

    _, _, written = save_outputs(args.out, write, "calibrate")
    if args.json:
        print(atomic.dumps_json(out))
    else:
        for n, p in out["parameters"].items():
            lo, hi = p["ci95"]
            if p["held"]:
                print(f"{n} = {p['value']:.5g}  held (not fitted: --fix, or not seen by the target's values)")
            elif p["identified"]:
                print(f"{n} = {p['value']:.5g}  95 % interval [{lo:.4g}, {hi:.4g}]")
            else:
                print(
                    f"{n} = {p['value']:.5g}  not identified by this target; the range it leaves "
                    f"[{bound(lo)}, {bound(hi)}] (open: not bounded within a factor 1.35)"
                )
        if args.phi is not None:
            print(f"the study's own answer for its phi = {FRICTION_ANGLE_DEG:g} deg: mu = {TABLE1['mu']:g} (Table 1)")
        e = out["estimate"]["name"]
        print(
            f"(the estimate of {out['estimates'][e]['packings']} packings: {e.replace('_', ' ')}; result.json has "
            f"{' and '.join(k.replace('_', ' ') for k in out['estimates'])})"
        )
        print(
            f"loss {out['loss']:.4g} (the packings' scatter alone: {out['noise_loss']:.4g}); "
            f"{out['evaluations']} evaluations, {out['member_runs']} runs ({out['member_reused']} reused)"
        )
        print(f"wrote {', '.join(out['files'])} ({out['wall_time_s']:.0f} s)")
    return 0 if written else 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="fit kn, ks, mu to biaxial curves or macro values (phi, E50, ...), with 95 %% intervals",
        description="The production calibration: the model is the production biaxial test (200 mm, porosity "
        "0.18) on packings pembjax makes; the target is a curves CSV (TARGET: sigma3 [Pa], "
        "axial_strain [-], q [Pa][, volumetric_strain [-]][, the unload_* columns of a loop]), a "
        "macro-target CSV (--macro: quantity,sigma3,value[,sd]) or a friction angle (--phi). Each "
        "parameter comes with its 95 % interval from the packings' scatter, or identified: false "
        "with the range the data leave, or held. Writes history.csv, fit.png and result.json to "
        "--out; rerun the same command to resume a killed calibration. The gradient-based research "
        "model is 'pembjax calibrate-gradient'.",
    )
    g = p.add_argument_group("target")
    g.add_argument(
        "target",
        nargs="?",
        default=None,
        help="target curves CSV (or the file to write with --write-in-silico); or none, with --macro or --phi",
    )
    g.add_argument(
        "--macro",
        default=None,
        metavar="FILE",
        help="macro-target CSV: rows quantity,sigma3,value[,sd] with quantity phi [deg, eq. 4, c = 0], "
        "e50 [Pa], psi [deg], nu_ur [-], e_ur [Pa] (or the file to write with --write-in-silico) "
        "(default: none)",
    )
    g.add_argument(
        "--phi",
        type=float,
        default=None,
        metavar="DEG",
        help="target: the friction angle [deg] by eq. 4 (c = 0) at --confining; fits mu, kn and ks held "
        "(default: none)",
    )
    g.add_argument(
        "--phi-sd",
        type=float,
        default=None,
        dest="phi_sd",
        metavar="DEG",
        help="the standard uncertainty of --phi [deg] (default: none; the target is taken to scatter "
        "as --target-samples packings do)",
    )
    g.add_argument(
        "--confining",
        default=",".join(f"{c:.0f}" for c in CONFINING_PA),
        help="sigma3 values [Pa] of --phi, of a macro file without its own and of --write-in-silico",
    )
    g.add_argument(
        "--strain",
        type=float,
        default=None,
        help="axial strain range [-]: curves: keep the target's points up to it (its loop must lie "
        "inside); macro: the runs' final strain, 0.03 if not given; --write-in-silico: the curves' "
        "range, 0.02 if not given (default: the target's range)",
    )
    g.add_argument(
        "--target-samples",
        type=float,
        default=INTERVALS["target_samples"],
        help="samples the target's values average (laboratory specimens per stress) [-]",
    )
    g.add_argument(
        "--write-in-silico",
        action="store_true",
        help="write an in-silico target to TARGET (curves) or --macro FILE (macro values) and exit",
    )
    g.add_argument(
        "--truth",
        default=None,
        metavar="KN,KS,MU",
        help="with --write-in-silico: the parameters of the in-silico target [N/m, N/m, -] (default: Table 1)",
    )
    g.add_argument(
        "--quantities",
        default=None,
        help="with --write-in-silico --macro: the values to write [comma list of phi,e50,psi,nu_ur,e_ur] "
        "(default: phi)",
    )
    g.add_argument(
        "--unload-reload",
        action="store_true",
        help="with --write-in-silico TARGET: the tests run an unload-reload loop "
        "(from 0.5 %% strain, 0.1 %% back and forth) and the file gets its unload_* columns, "
        "in which ks shows; a target with these columns is fitted with them",
    )
    g = p.add_argument_group("model")
    g.add_argument("--size", type=float, default=MODEL["size"], help="side of the square samples [m]")
    g.add_argument(
        "--seeds",
        type=int,
        default=len(MODEL["model_seeds"]),
        help="model packings (seeds 0 .. N-1) whose mean the fit follows [-]",
    )
    g.add_argument(
        "--replicate-packings",
        type=int,
        default=len(MODEL["replicate_seeds"]),
        help="packings run once at the fit for the intervals and the check (the seeds after the model's) [-]",
    )
    g.add_argument(
        "--inertial-number",
        type=float,
        default=None,
        help="platen speed as inertial number I at the smallest sigma3 [-] (default: the biaxial test's 1.25e-4)",
    )
    g.add_argument(
        "--cache", default=os.path.expanduser("~/.cache/pembjax-calibration"), help="folder of cached packings"
    )
    g = p.add_argument_group("fit")
    g.add_argument("--init", default="", metavar="KN,KS,MU", help="start values [N/m, N/m, -] (default: Table 1)")
    g.add_argument(
        "--fix",
        default="",
        metavar="NAME=VALUE,...",
        help="hold parameters at these values, e.g. kn=2.25e7,ks=1.5e7 [N/m, -] (default: none; a "
        "macro target holds the ones its values do not see at --init)",
    )
    g.add_argument("--iters", type=int, default=FIT["iters"], help="Levenberg-Marquardt iterations [-]")
    g.add_argument(
        "--restarts",
        type=int,
        default=FIT["restarts"],
        help="fresh difference Jacobians when a step finds no lower loss [-]",
    )
    g.add_argument(
        "--estimate",
        choices=[e.replace("_", "-") for e in ESTIMATES],
        default=INTERVALS["estimate"].replace("_", "-"),
        help="the values reported: all-packings (one Gauss-Newton step from the fit on the mean of "
        "the model and replicate packings, which cuts the bias the model packings share) or "
        "model-packings (the fit of the model packings alone); result.json has both",
    )
    g = p.add_argument_group("cluster")
    add_cluster_options(
        g,
        "production run",
        "worker processes for the runs, one core each [processes] (default: every usable core; 1 runs them here)",
    )
    g = p.add_argument_group("output")
    add_output_options(g, DEFAULT_OUT, json_help="print one JSON object", plots_help="skip fit.png")
    p.set_defaults(func=cmd_calibrate)
