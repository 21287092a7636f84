"""``pembjax calibrate`` with the production biaxial test as its model (the default, ``--model production``).

:func:`run` is called by :func:`pembjax.calibrate.cli.cmd_calibrate` after the shared option checks; it
writes ``result.json`` (:meth:`pembjax.calibrate.production.ProductionCalibration.to_json`),
``history.csv`` and ``fit.png`` to ``--out``, and keeps every production run under ``--out``/runs, so
that the same command run again resumes where a killed one stopped.
"""
from __future__ import annotations

import argparse
import logging
import os
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from pembjax import atomic
from pembjax.cli_common import save_outputs
from pembjax.errors import UsageError

if TYPE_CHECKING:
    from pembjax.calibrate.production import ProductionCalibration
    from pembjax.calibrate.target import Target

logger = logging.getLogger("pembjax.calibrate")

#: options of the differentiable model only, with their defaults (any other value is refused here)
DIFFERENTIABLE_ONLY = dict(method="lm", mode="fwd", jacobian="every", replicates="", shrinkage=0.5,
                           peak_window=None, devices=None, records=None, consolidation=None,
                           preconsolidation=None, macro_phi=None)
#: the production model's defaults of the options both models share
DEFAULTS = dict(size=0.2, seeds=3)
IN_SILICO_SEEDS_FROM = 101          # --write-in-silico: the target's packings (never a model seed)


def check(args: argparse.Namespace) -> None:
    """Refuse, in one line, an option the production model does not take."""
    for dest, default in DIFFERENTIABLE_ONLY.items():
        if getattr(args, dest, default) != default:
            raise UsageError(f"--{dest.replace('_', '-')} needs --model differentiable (the production model "
                             f"takes no derivative of the DEM)")
    for dest, v in DEFAULTS.items():
        if getattr(args, dest) is None:
            setattr(args, dest, v)


def truncated(tgt: Target, strain: float | None) -> Target:
    """The target's points at axial strains <= ``strain`` (None: all)."""
    if strain is None:
        return tgt
    from pembjax.calibrate.target import Target
    curves = {}
    for s3, (e, q, v) in tgt.curves.items():
        keep = np.asarray(e) <= strain * (1 + 1e-12)
        if keep.sum() < 2:
            raise UsageError(f"--strain {strain:g} leaves fewer than 2 target points at sigma3 = {s3:g} Pa")
        curves[s3] = (e[keep], q[keep], None if v is None else v[keep])
    return Target(curves=curves, source=tgt.source, label=tgt.label)


def bound(x, spec: str = ".4g") -> str:
    """An end of a range: the number, or 'open' (None: the data do not bound that side)."""
    return "open" if x is None else format(x, spec)


def plot_fit(path: str, tgt: Target, res: ProductionCalibration) -> None:
    """The target (markers, with its packing band when it has one), the model's mean curves at the fit
    (lines), the check on the replicate packings (dashed, with their band) and the intervals (title)."""
    from pembjax.plotting import figure
    fig, ax = figure(figsize=(7, 5.4))
    for k, s3 in enumerate(res.confining):
        col = f"C{k}"
        e, q, _ = tgt.curves[float(s3)]
        ax.plot(100 * np.asarray(e), np.asarray(q) / 1e3, "o", ms=4, color=col, mfc="none",
                label=f"target, $\\sigma_3$ = {s3 / 1e3:g} kPa")
        if float(s3) in tgt.spread:
            sd = tgt.spread[float(s3)][0]
            ax.fill_between(100 * np.asarray(e), (q - sd) / 1e3, (q + sd) / 1e3, color=col, alpha=0.12, lw=0)
        ax.plot(100 * res.curves["eps_a"][k], res.curves["q"][k] / 1e3, "-", color=col, lw=1.4,
                label=f"fit ({len(res.seeds['model'])} packings)" if k == 0 else None)
        if res.check:
            c = res.check
            ax.plot(100 * c["eps_a"][k], c["q_mean"][k] / 1e3, "--", color=col, lw=1,
                    label=f"check: fit on {len(c['seeds'])} fresh packings, mean $\\pm$ 1 std" if k == 0 else None)
            ax.fill_between(100 * c["eps_a"][k], (c["q_mean"][k] - c["q_std"][k]) / 1e3,
                            (c["q_mean"][k] + c["q_std"][k]) / 1e3, color=col, alpha=0.2, lw=0, hatch="//")
    ax.set_xlabel("axial strain $\\varepsilon_a$ [%]")
    ax.set_ylabel("deviatoric stress q [kPa]")
    lines = []
    for i, (n, unit) in enumerate((("kn", " N/m"), ("ks", " N/m"), ("mu", ""))):
        lo, hi = res.ci95[i]
        flag = "" if res.identified[i] else " (not identified: the range the curves leave)"
        lines.append(f"{n} = {res.theta[i]:.3g}{unit} [{bound(lo)}, {bound(hi)}]{flag}")
    ax.set_title("fitted values and 95 % intervals (packing scatter):\n" + "\n".join(lines), fontsize=8,
                 loc="left")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)


def write_in_silico(args: argparse.Namespace, log: Any) -> int:
    """--write-in-silico: the production test at Table 1 on packings of seeds 101, 102, ... (--seeds of
    them), the mean of q and eps_v at 21 strains up to --strain (default 0.02) with their std, to TARGET;
    with --unload-reload the tests run the loop and the file gets its unload_* columns."""
    from pembjax import calibrate as cal
    strain = args.strain or 0.02
    seeds = tuple(range(IN_SILICO_SEEDS_FROM, IN_SILICO_SEEDS_FROM + args.seeds))
    t0 = time.perf_counter()
    packs = cal.make_packings(args.size, seeds, cache_dir=args.cache)
    opts = {} if args.inertial_number is None else dict(inertial_number=args.inertial_number)
    if args.unload_reload:
        from pembjax.scenes.biaxial import UNLOAD_RELOAD
        opts["unload_reload"] = dict(UNLOAD_RELOAD)
    tgt = cal.production_target(packs, args.size, args.size, args.confining, fit_strain=strain, n_points=21,
                                axial_strain=1.25 * strain, **opts)
    tgt.to_csv(args.target, comment=f"in-silico target: the production biaxial test (pembjax), Table 1 "
                                    f"(kn={cal.TABLE1['kn']:g} N/m, ks={cal.TABLE1['ks']:g} N/m, "
                                    f"mu={cal.TABLE1['mu']:g}), {args.size * 1e3:g} mm, mean of packings "
                                    f"{list(seeds)}")
    log(f"wrote {args.target} ({len(seeds)} packings, {time.perf_counter() - t0:.0f} s)")
    return 0


def run(args: argparse.Namespace, tgt: Target, theta0: np.ndarray, log: Any) -> int:
    """The production calibration of ``tgt`` from ``theta0`` with the parsed options; writes the outputs."""
    from pembjax import parallel
    from pembjax.calibrate.cli import write_history
    from pembjax.calibrate.production import calibrate_production
    tgt = truncated(tgt, args.strain)
    t0 = time.perf_counter()
    model = list(range(args.seeds))
    reps = list(range(args.seeds, args.seeds + args.replicate_packings))
    opts = {} if args.inertial_number is None else dict(inertial_number=args.inertial_number)
    log(f"target {args.target}: sigma3 = {tgt.confining.tolist()} Pa; model: the production biaxial test, "
        f"{args.size * 1e3:g} mm, packings {model}, replicates {reps}")
    backend = parallel.open_backend(args.jobs)
    try:
        res = calibrate_production(tgt, theta0=theta0, size=args.size, model_seeds=model, replicate_seeds=reps,
                                   target_samples=args.target_samples, iters=args.iters, restarts=args.restarts,
                                   backend=backend, store_dir=os.path.join(args.out, "runs"), cache_dir=args.cache,
                                   biaxial=opts, log=log)
    finally:
        backend.close()
    out = dict(target=args.target, size_m=args.size, **res.to_json())

    def write(folder):
        write_history(os.path.join(folder, "history.csv"), res.history)
        files = ["history.csv", "result.json"]
        if not getattr(args, "no_plots", False):
            plot_fit(os.path.join(folder, "fit.png"), tgt, res)
            files.insert(1, "fit.png")
        out["wall_time_s"] = time.perf_counter() - t0
        out["files"] = [os.path.join(folder, f) for f in files]
        atomic.write_json(os.path.join(folder, "result.json"), out, indent=1)

    _, _, written = save_outputs(args.out, write, "calibrate")
    if args.json:
        print(atomic.dumps_json(out))
    else:
        for n, p in out["parameters"].items():
            lo, hi = p["ci95"]
            if p["identified"]:
                print(f"{n} = {p['value']:.5g}  95 % interval [{lo:.4g}, {hi:.4g}]")
            else:
                print(f"{n} = {p['value']:.5g}  not identified by these curves; the range they leave "
                      f"[{bound(lo)}, {bound(hi)}] (open: not bounded within a factor 1.35)")
        print(f"loss {out['loss']:.4g} (the packings' scatter alone: {out['noise_loss']:.4g}); "
              f"{out['evaluations']} evaluations, {out['member_runs']} runs ({out['member_reused']} reused)")
        print(f"wrote {', '.join(out['files'])} ({out['wall_time_s']:.0f} s)")
    return 0 if written else 1
