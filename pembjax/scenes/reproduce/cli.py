"""``pembjax reproduce``'s command line: its options (:func:`register`), their checks
(:func:`validate_args`: one line naming the option and its allowed range, exit status 2, before any
work), the run (:func:`cmd_reproduce`, through :func:`pembjax.scenes.reproduce.pipeline.run`) and the summary
it prints.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

from pembjax import atomic
from pembjax.cli_common import add_json_option, add_out_option, check_output_tree
from pembjax.errors import UsageError
from pembjax.scenes.reproduce.config import DATA_LABEL, DEFAULT_OUT, SCALES, clean, log
from pembjax.scenes.reproduce.pipeline import planned_tree, run
from pembjax.scenes.reproduce.report_md import fmt
from pembjax.scenes.trapdoor.case_cli import INERTIAL_MIN

SEED_MAX = 2**32 - 1  # the sample seed, as the other scene commands take it


def _disks(args: argparse.Namespace):
    """--cpus auto: the parent runs no scene when the stages go to workers (they pin themselves); with
    --jobs 1 the largest scene of the scale (disks)."""
    if args.jobs != 1:
        return "none"
    from pembjax.dem.memory import disks_in_area

    return round(max(disks_in_area(c["s"] * c["h"]) for c in SCALES[_scale(args)]["cases"]))


def _scale(args: argparse.Namespace) -> str:
    return "full" if args.full else "quick" if args.quick else "reduced" if args.reduced else (args.scale or "default")


def register(sub: Any) -> None:
    """Add the ``reproduce`` sub-command to the argparse sub-parsers ``sub``."""
    p = sub.add_parser(
        "reproduce",
        help="the study's pipeline at its size: biaxial phi (200 mm), two full-size "
        "trapdoor cases, arching models, fit; figures + report.md/json",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--full",
        action="store_true",
        help="also the study's case 1A (s = 0.32, b = 0.1, h = 0.4 m), a third trapdoor case (about 14 min "
        "on a 2-core machine, against 10 for the default)",
    )
    g.add_argument(
        "--reduced",
        action="store_true",
        help="reduced sizes (100 mm biaxial; one cell s = 0.16, b = 0.05, h = 0.2 m, 10 mm in 5 stages): "
        "a look in minutes (3 min 11 s on one core when it was the default, 15 Dec 2026)",
    )
    g.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes (50 mm biaxial, 80 x 60 mm trapdoor): a ~1 min smoke run of the pipeline",
    )
    p.add_argument("--scale", choices=tuple(SCALES), default=None, help=argparse.SUPPRESS)  # tests: tiny
    add_out_option(
        p,
        None,
        help=f"output folder (default {DEFAULT_OUT}, {DEFAULT_OUT}-full / -reduced / -quick with those options)",
    )
    p.add_argument("--force", action="store_true", help="redo every stage (default: skip stages stored in --out)")
    p.add_argument("--seed", type=int, default=0, help="sample seed, integer >= 0 (default 0)")
    p.add_argument(
        "--delta",
        type=float,
        default=None,
        help="trapdoor displacement [m], in (0, 0.05] (default: 0.01725; --reduced 0.01; --quick 0.002)",
    )
    p.add_argument(
        "--stages",
        type=int,
        default=None,
        help="lowering stages with equilibrium holds, integer in [1, 50] (default 10; --reduced 5; --quick 4)",
    )
    p.add_argument(
        "--inertial-number",
        type=float,
        default=None,
        dest="inertial_number",
        help="target inertial number of the lowering [-], in (0, 1e-3] (default 1e-4; --quick 1e-3)",
    )
    p.add_argument(
        "--model-phi",
        choices=("origin", "mc", "eq4"),
        default="origin",
        dest="model_phi",
        help="DEM friction angle for the arching models: the c = 0 envelope of the peak circles "
        "(origin: eq. 4 as the study uses it), the Mohr-Coulomb fit with cohesion "
        "(mc) or the mean of eq. 4 over the pressures (eq4)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="worker processes for the biaxial test and the trapdoor cases, side by side, integer in "
        "[1, usable cores] (default: one per core, at most one per stage; 1: one after the "
        "other in this process)",
    )
    add_json_option(p, "print report.json's content instead of progress lines")
    p.set_defaults(func=cmd_reproduce, cpu_policy=_disks, resumes=True)


def validate_args(args: argparse.Namespace) -> None:
    """Raise :class:`UsageError` (a ValueError) naming the bad option and its allowed range."""
    if not 0 <= args.seed <= SEED_MAX:
        raise UsageError(f"--seed must be an integer in [0, {SEED_MAX}]; got {args.seed}")
    if args.delta is not None and not (math.isfinite(args.delta) and 0 < args.delta <= 0.05):
        raise UsageError(f"--delta must be in (0, 0.05] m; got {args.delta!r}")
    if args.stages is not None and not 1 <= args.stages <= 50:
        raise UsageError(f"--stages must be an integer in [1, 50]; got {args.stages}")
    if args.inertial_number is not None and not (
        math.isfinite(args.inertial_number) and INERTIAL_MIN <= args.inertial_number <= 1e-3
    ):
        raise UsageError(f"--inertial-number must be in [{INERTIAL_MIN:g}, 1e-3]; got {args.inertial_number!r}")
    if args.jobs is not None:
        from pembjax.parallel import usable_cores

        n = len(usable_cores())
        if not 1 <= args.jobs <= n:
            raise UsageError(f"--jobs must be an integer in [1, {n}] (the cores this process may use); got {args.jobs}")


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Run ``pembjax reproduce``; a bad option raises :class:`UsageError` (``pembjax.cli`` prints it as
    ``pembjax reproduce: error: ...`` and exits with status 2)."""
    validate_args(args)
    scale = _scale(args)
    out = args.out or (DEFAULT_OUT if scale == "default" else f"{DEFAULT_OUT}-{scale}")
    overrides = dict(
        seed=args.seed,
        delta=args.delta,
        stages=args.stages,
        inertial_number=args.inertial_number,
        model_phi=args.model_phi,
    )
    check_output_tree("--out", out, *planned_tree(out, scale, **overrides))
    argv = getattr(args, "argv", None) or ["reproduce"]
    if not args.json:
        log(f"{scale} scale -> {out} (stages stored in {os.path.join(out, 'stages')}; rerun to resume)")
    rep = run(out, scale, force=args.force, progress=not args.json, argv=argv, jobs=args.jobs, **overrides)
    if args.json:
        print(atomic.dumps_json(clean(rep)))
    else:
        print_summary(rep, out)
    return 0


def print_summary(rep: dict, out: str) -> None:
    """The run's results in a few lines on stdout."""
    b, m, fi = rep["biaxial"], rep["models"], rep["fit"]
    print(
        f"biaxial: {b['n_particles']} disks, phi (eq. 4, c = 0) = {fmt(b.get('friction_angle_deg'), '.2f')} deg, "
        f"phi (MC) = {fmt(b['mohr_coulomb_friction_angle_deg'], '.2f')} +- "
        f"{fmt(b['mohr_coulomb_friction_angle_se_deg'], '.2f')} deg, "
        f"eq. 4 per sigma_3: {', '.join(f'{x:.2f}' for x in b['friction_angle_eq4_deg'])} deg"
    )
    for t in rep["cases"]:
        rel = ">" if t["h"] > t["s"] - t["b"] else "<="
        print(
            f"trapdoor s = {t['s'] * 1e3:.0f}, b = {t['b'] * 1e3:.0f}, h = {t['h'] * 1e3:.0f} mm (h {rel} s - b): "
            f"{t['n_particles']} disks, gamma = {t['unit_weight'] / 1e3:.2f} kN/m^3, I = {t['inertial_number']:.2g}, "
            f"E {t['efficacy_initial']:.4f} -> {t['efficacy']:.4f}, external surface "
            f"{'yes' if t['external_failure_surface'] else 'no'}, theta {fmt(t['theta_deg'], '.1f')} deg, "
            f"k {fmt(t['k_external'], '.3f')}" + (f" ({t['external_reason']})" if t.get("external_reason") else "")
        )
    for c in m["cases"]:
        print(
            f"models at DEM phi, h = {c['h'] * 1e3:.0f} mm: "
            + ", ".join(f"{k} {fmt(v)}" for k, v in c["at_dem_phi"].items())
        )
    for k, r in fi["fits"].items():
        if "error" in r:
            print(f"fit {k}: {r['error']}")
        else:
            se = r.get("stderr_with_misfit", r["stderr"])
            print(
                f"fit {r['parameter']} ({DATA_LABEL}): {r['value']:.4f} +- {fmt(se, '.2g')}"
                + (
                    ""
                    if "p_value" not in r
                    else f" (with the misfit; chi2 {r['chi2']:.3g}, p = {r['p_value']:.2g}"
                    + ("" if r["model_carries_data"] else ": one parameter does not carry these cases")
                    + ")"
                )
                + f", residuals {', '.join(f'{e:.2g}' for e in r['residual'])}"
            )
    agree = [r for r in rep.get("study_comparison", []) if r.get("agrees") is not None]
    if agree:
        print(
            f"the study's statements: {sum(bool(r['agrees']) for r in agree)} of {len(agree)} agree "
            f"(report.md, 'The study beside pembjax')"
        )
    tm = rep["timing"]
    print(
        f"time: stages {tm['stages_wall_s']:.0f} s wall / {tm['stages_cpu_s']:.0f} s CPU; this run "
        f"{tm['this_run_wall_s']:.0f} s; report: {os.path.join(out, 'report.md')}"
    )
