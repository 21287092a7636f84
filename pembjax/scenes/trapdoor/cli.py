"""CLI sub-commands ``trapdoor`` and ``trapdoor-grid`` (registered through ``register(subparsers)`` by pembjax.cli).

``pembjax trapdoor --s 0.32 --h 0.4 [--b 0.1] [--delta 0.01725] [--speed V] [--json] [--out DIR]``
builds the unit cell, settles it under gravity, lowers the trapdoor and prints one JSON object.
Lengths in m, speeds in m/s, stresses in Pa, unit weights in N/m^3, angles in degrees.

Keys of the JSON object: ``efficacy`` (E = F_p / W at delta_max, at equilibrium with the door
held; ``efficacy_moving`` while it moves), ``efficacy_initial`` (before lowering), ``area_ratio`` (b / s),
``unit_weight`` (sigma_zz-depth slope), ``unit_weight_mean``
(W / (s h)), ``inertial_number``, ``speed``, ``pile_stress_*`` / ``soil_stress_*``, the E(delta) curve,
run times, ``models`` (E of the analytic arching models at the measured unit weight and ``--phi``) and
``files``, and the failure-surface analysis of :func:`pembjax.scenes.trapdoor.analysis.failure_surfaces`:
``external_failure_surface`` (true/false by the criterion documented there), ``theta_deg`` (inclination
of the straight external surface, null when there is none) and ``k_external`` (sigma_xx / sigma_zz from
measurement circles along it after lowering, null when there is none); ``external_criteria`` (the
numbers that decided ``external_failure_surface``, each beside its threshold, and ``reason``) and
``external_reason`` (that text).

``pembjax trapdoor-grid --s 0.32,0.45 --h 0.2,0.3,0.4 [--b 0.1] [--phi 24] ...`` runs one case per (s, h)
in ``--out``/cases/<case>/ (``checkpoint/`` while it runs, then ``summary.json`` and ``result.npz``). The
cases are independent and go to the execution layer :mod:`pembjax.parallel`: ``--jobs N`` worker
processes on this machine (default one per usable core, at most one per case; each pinned to
cores // N cores before JAX starts; the costliest cases,
:func:`pembjax.scenes.trapdoor.grid.estimated_cost`, first), ``--jobs 1`` in
this process one after the other, or a dask.distributed cluster (``--scheduler ADDRESS``, or
``--dask-local N`` for a LocalCluster started here; the ``pembjax[cluster]`` extra), one task per case.
A case that fails is reported (stderr, key ``failed``, exit status 1, or 2 when each failure was a
ValueError) and the others go on. After each finished case it rewrites, from the finished cases (in grid
order, whatever order they finished in, so the files are the same as from a sequential run):

* ``trapdoor_grid.csv`` in the format of :mod:`pembjax.arching.data` (columns s, b, h, E, sigma_E; E the
  held-equilibrium efficacy at delta_max, sigma_E the standard deviation of the held E over the second
  half of the stages -- the scatter of the plateau, not a statistical error);
* ``trapdoor_grid_table.csv``: s, b, h, s - b, particles, E, sigma_E, E before lowering, external surface
  (true/false), theta_deg, k_external, ``h_gt_s_minus_b`` (the study: external surfaces appear only when
  h > s - b), ``agrees_with_study`` (DEM external surface == h > s - b), unit weight, inertial number,
  speed, steps (all; lowering only), wall time, and E of the inclined and Terzaghi models (pembjax.arching, the
  case's DEM unit weight, ``--phi``);
* ``trapdoor_grid.json`` (every finished case's summary).

``--seed 0,1,2`` runs each (s, h) once per sample seed (folders ``<case>_seed<n>`` for n > 0; seed 0
keeps the one-seed name, so a one-seed grid folder can be extended with more seeds). The table then has
one row per run (column ``seed``), and two more files give the scatter over the seeds
(:func:`pembjax.scenes.trapdoor.grid_tables.seed_scatter`): ``trapdoor_grid_seeds.csv`` (per case: seeds,
how many found an external surface, how many agree with the study, E mean / std / range, theta and k
along the surface, mean and std over the seeds that found one) and ``trapdoor_grid_seed_mean.csv``
(the seed-mean E with sigma_E the pooled seed std, for ``arching-fit``); the JSON has them under
``seed_scatter``.

``--report`` runs nothing: it writes the same files from the cases of the grid already finished in
``--out`` and lists the others under ``missing`` (e.g. to look at a grid while it runs, or to gather
cases run in several sessions; ``case_wall_time_s`` sums the cases' own wall times).

At the end it saves ``trapdoor_grid_efficacy.png`` (E(h) per spacing beside the two models) and prints
one JSON object (``--json``; progress lines go to stderr otherwise). Running the same command again skips
the finished cases and resumes an interrupted one from its checkpoint, bit-for-bit (a folder written with
other options is refused).

The options build one :class:`pembjax.scenes.trapdoor.case.TrapdoorCase` per (s, h) through
:func:`case_from_args` (:data:`CASE_FROM_ARGS`); the case's other fields keep their defaults
(:data:`FIXED_BY_CLI`).
"""
from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import os
import sys
from typing import Any

from pembjax import atomic
from pembjax.cli_common import (add_cluster_options, add_json_option, add_out_option, add_output_options,
                                add_plots_option, check_args, check_cluster_options, check_memory, check_output_tree,
                                cluster_option, float_in, float_list, int_in, length, save_outputs)
from pembjax.errors import LENGTH_MAX, UsageError
from pembjax.output.cli_options import add_dump_options, check_dump_options, make_dumper
from pembjax.scenes.trapdoor import grid as G
from pembjax.scenes.trapdoor import grid_tables as GT
from pembjax.scenes.trapdoor.case import TrapdoorCase, validate

DEFAULT_OUT = "pembjax-out/trapdoor"
DELTA_MAX = 0.1  # [m]: the study lowers by 17.25 mm; a larger --delta is a typo, not a trapdoor test
#: --speed [m/s] and --inertial-number [-]: the lowering takes delta / (speed dt) steps, so a slower door
#: (1e-5 m/s: 2e8 steps for 4 cm) is no run that ends, and the steps of a speed near 0 overflow; above
#: 10 m/s the door falls away from the fill (a free-fall lag of metres)
SPEED_MIN, SPEED_MAX = 1e-5, 10.0
INERTIAL_MIN, INERTIAL_MAX = 1e-6, 1e-2
RECORDS_MAX = 100_000    # E(delta) records [-] (arrays of this length are kept for every record)
CASES_MAX = 10_000       # cases of one grid (s x h x seeds) [-]

#: option checks shared by trapdoor and trapdoor-grid, applied before any work (exit status 2); every
#: length has the finite upper bound of :func:`pembjax.cli_common.length`, checked before any arithmetic
CHECKS = dict(b=length(), delta=float_in(0.0, DELTA_MAX, hi_open=False, unit="m"),
              speed=float_in(SPEED_MIN, SPEED_MAX, lo_open=False, hi_open=False, unit="m/s"),
              inertial_number=float_in(INERTIAL_MIN, INERTIAL_MAX, lo_open=False, hi_open=False),
              seed=int_in(0, 2**32 - 1), records=int_in(1, RECORDS_MAX), stages=int_in(1, 1000),
              checkpoint_every=int_in(1, 10**6), phi=float_in(0.0, 90.0, unit="deg"))
ONE_CASE = dict(s=length(), h=length())
GRID = dict(s=float_list(length(), distinct=True), h=float_list(length(), distinct=True),
            seed=float_list(int_in(0, 2**32 - 1), distinct=True))

#: how the command line sets each case field it reaches: ``field: f(args, s, h)`` (s, h: one case's values)
CASE_FROM_ARGS = dict(
    s=lambda a, s, h: s,
    b=lambda a, s, h: a.b,
    h=lambda a, s, h: h,
    delta_max=lambda a, s, h: a.delta,
    speed=lambda a, s, h: a.speed,
    inertial_number_target=lambda a, s, h: a.inertial_number,
    sample_method=lambda a, s, h: a.sample,
    seed=lambda a, s, h: a.seed,
    n_records=lambda a, s, h: a.records,
    stages=lambda a, s, h: a.stages,
    hold=lambda a, s, h: not a.no_hold,
    settle_frictionless=lambda a, s, h: a.settle_frictionless,
    sample_kwargs=lambda a, s, h: _sample_options(a),
)
#: the case fields the command line leaves at their defaults (library options only)
FIXED_BY_CLI = ("lag_fraction", "hold_tol", "hold_v_tol", "eq_tol", "v_tol", "max_settle_steps", "kn", "ks", "mu",
                "density", "damping", "dt", "grid_cell", "f_external", "f_internal", "reference", "contact_dtype")


def case_from_args(args: argparse.Namespace, s: float | None = None, h: float | None = None) -> TrapdoorCase:
    """The :class:`TrapdoorCase` of the parsed options (``s``, ``h``: one grid case's values, default
    ``args.s`` / ``args.h``); every other field at its default (:data:`FIXED_BY_CLI`)."""
    s = args.s if s is None else s
    h = args.h if h is None else h
    return TrapdoorCase(**{name: f(args, s, h) for name, f in CASE_FROM_ARGS.items()})


def _check(args, table):
    """Options, geometry, sample options and memory of every case, before any work."""
    from pembjax.dem.memory import disks_in_area
    check_args(args, dict(CHECKS, **table))
    S = args.s if isinstance(args.s, list) else [args.s]
    H = args.h if isinstance(args.h, list) else [args.h]
    n_cases = len(S) * len(H) * (len(args.seed) if isinstance(args.seed, list) else 1)
    if n_cases > CASES_MAX:
        raise UsageError(f"--s/--h/--seed make {n_cases} cases; a grid has at most {CASES_MAX}")
    for s in S:
        for h in H:
            try:
                validate(s, args.b, h, args.delta, args.speed)
            except ValueError as e:
                raise UsageError(str(e)) from None
    _sample_options(args)
    check_memory(round(disks_in_area(max(S) * max(H))), f"--s {max(S):g} m x --h {max(H):g} m", "--s/--h")


def cmd_trapdoor(args: argparse.Namespace) -> int:
    from pembjax.scenes import trapdoor as T

    _check(args, ONE_CASE)
    check_dump_options(args, "trapdoor")
    trees = [("--out", args.out, _files(args))] + ([("--checkpoint-dir", args.checkpoint_dir, ["case.json"])]
                                                   if args.checkpoint_dir else [])
    for option, root, files in trees:        # both checked before either is made
        check_output_tree(option, root, files=files, create=False)
    for option, root, files in trees:
        check_output_tree(option, root, files=files)
    from pembjax.dem.runner import chunk_hook
    dumper = make_dumper(args)
    with chunk_hook(dumper, labels="trapdoor:") if dumper else contextlib.nullcontext():
        res = T.trapdoor_test(case_from_args(args), progress=not args.json, checkpoint_dir=args.checkpoint_dir,
                              checkpoint_every=args.checkpoint_every)
    if dumper is not None:
        dumper.write_final(res.state)
    out = res.summary()
    if res.checkpoint:
        out["checkpoint"] = res.checkpoint          # folder and the phases read back from it
    if not args.no_models:
        out["models"] = G.model_efficacies(args.s, args.b, args.h, args.phi, res.unit_weight)
        out["phi_deg_models"] = args.phi
    if dumper is not None:
        out["frames"] = {"dir": dumper.directory, "formats": list(dumper.formats), "every": dumper.every,
                         "count": dumper.frames}

    def write(folder):
        files = {}
        if not args.no_plots:
            files["displacement_png"] = os.path.join(folder, "trapdoor_displacement.png")
            files["efficacy_png"] = os.path.join(folder, "trapdoor_efficacy.png")
            T.plot_displacement(res, files["displacement_png"])
            T.plot_efficacy(res, files["efficacy_png"])
        files["npz"] = os.path.join(folder, "trapdoor_result.npz")
        T.result_to_npz(res, files["npz"])
        files["json"] = os.path.join(folder, "trapdoor_summary.json")
        out["files"] = files
        atomic.write_json(files["json"], out)
        return files

    _, files, written = save_outputs(args.out, write, "trapdoor")
    if args.json:
        print(atomic.dumps_json(out))
    else:
        print(f"trapdoor: s = {args.s} m, b = {args.b} m, h = {args.h} m, {out['n_particles']} disks")
        print(f"unit weight {out['unit_weight']:.5g} N/m^3 (slope), {out['unit_weight_mean']:.5g} (W / s h)")
        print(f"speed {out['speed']:.4g} m/s, inertial number {out['inertial_number']:.3g}")
        print(f"E: {out['efficacy_initial']:.4f} (delta = 0, b/s = {out['area_ratio']:.4f}) -> "
              f"{out['efficacy']:.4f} (delta = {out['delta_max'] * 1e3:.3g} mm)")
        print(f"files: {files}")
    return 0 if written else 1


def _files(args):
    """The files ``trapdoor`` writes in --out (checked before the run)."""
    return ([] if args.no_plots else ["trapdoor_displacement.png", "trapdoor_efficacy.png"]) + \
        ["trapdoor_result.npz", "trapdoor_summary.json"]


def _case_disks(s, h):
    """Estimated disks of a case of s x h [m] (for the --cpus auto policy, before JAX starts)."""
    from pembjax.dem.memory import disks_in_area
    return round(disks_in_area(s * h))


def _grid_disks(args):
    """--cpus auto for the grid: its parent runs no scene unless --jobs 1 (workers pin themselves)."""
    if args.jobs != 1:
        return "none"
    values = float_list()       # the one list parser; a bad list is refused later by the command's checks
    return max(_case_disks(s, h) for s in values(args.s) for h in values(args.h))


def register(sub: Any) -> None:
    p = sub.add_parser("trapdoor", help="DEM trapdoor test of a pile-supported embankment unit cell")
    p.add_argument("--s", type=float, default=0.32, help="pile spacing = cell width [m] (default 0.32)")
    p.add_argument("--h", type=float, default=0.4, help="embankment height [m] (default 0.4)")
    _common(p)
    p.add_argument("--phi", type=float, default=24.0,
                   help="friction angle [deg] for the analytic-model comparison (default 24)")
    p.add_argument("--no-models", action="store_true", dest="no_models",
                   help="skip the analytic-model comparison (key 'models')")
    add_output_options(p, DEFAULT_OUT, plots_help="skip the PNG figures")
    p.add_argument("--checkpoint-dir", default=None, dest="checkpoint_dir",
                   help="folder for checkpoints: a run killed at any point resumes from it bit-for-bit "
                        "when started again with the same folder and options (default: none, no checkpoints)")
    add_dump_options(p)
    p.set_defaults(func=cmd_trapdoor, cpu_policy=lambda a: _case_disks(float(a.s), float(a.h)),
                   resumes=lambda a: bool(a.checkpoint_dir))   # resumes from --checkpoint-dir
    g = sub.add_parser("trapdoor-grid", help="trapdoor tests over a grid of (s, h); efficacy CSV for fitting")
    g.add_argument("--s", default="0.32", help="pile spacings [m], comma-separated (default 0.32)")
    g.add_argument("--h", default="0.4", help="embankment heights [m], comma-separated (default 0.4)")
    _common(g, grid=True)
    add_out_option(g, DEFAULT_OUT + "-grid",
                   help=f"output folder (default {DEFAULT_OUT}-grid); holds the cases' checkpoints, so "
                        "running the same command again skips finished cases and resumes an interrupted one")
    g.add_argument("--phi", type=float, default=24.0,
                   help="friction angle [deg] of the analytic models in the table and figure (default 24, "
                        "the study's calibrated fill; pembjax's biaxial test measures its own)")
    add_plots_option(g, "skip the summary figure")
    g.add_argument("--report", action="store_true",
                   help="run nothing: write the table, CSV and figure from the cases already finished in "
                        "--out (unfinished ones are listed under 'missing')")
    add_json_option(g)
    add_cluster_options(g, "case", "cases run at once in worker processes [processes] on this machine, each pinned "
                        "to (usable cores) // JOBS cores (default: one per usable core; 1 runs them here, one "
                        "after the other)")
    # one core for this process only when it runs the cases itself (--jobs 1); worker processes pin themselves
    g.set_defaults(func=cmd_trapdoor_grid, cpu_policy=_grid_disks, resumes=True)


def _common(p, grid=False):
    p.add_argument("--b", type=float, default=0.1, help="pile cap width [m] (default 0.1)")
    p.add_argument("--delta", type=float, default=0.01725,
                   help="final trapdoor displacement [m] (default 0.01725)")
    p.add_argument("--speed", type=float, default=None,
                   help="trapdoor speed [m/s] (default: from --inertial-number)")
    p.add_argument("--inertial-number", type=float, default=1e-4, dest="inertial_number",
                   help="target inertial number I = (v/h) d / sqrt(gamma h / rho) [-] when --speed is not given "
                        "(default 1e-4)")
    p.add_argument("--sample", choices=["multilayer", "radius_expansion"], default="multilayer",
                   help="sample preparation (default: the study's multilayer compaction, lifts of 0.1 m)")
    if grid:
        p.add_argument("--seed", default="0",
                       help="random seeds of the samples, comma-separated integers >= 0 (default 0); with several, "
                            "each (s, h) runs once per seed (folders <case>_seed<n> for n > 0) and "
                            "trapdoor_grid_seeds.csv gives each case's scatter over its seeds")
    else:
        p.add_argument("--seed", type=int, default=0, help="random seed of the sample (integer >= 0)")
    p.add_argument("--records", type=int, default=50, help="number of E(delta) records [-] (default 50)")
    p.add_argument("--stages", type=int, default=10,
                   help="lowering stages [-]; the door is held to equilibrium after each (default 10)")
    p.add_argument("--no-hold", action="store_true", dest="no_hold",
                   help="lower continuously, without equilibrium holds (E is then the moving value)")
    p.add_argument("--settle-frictionless", action="store_true", dest="settle_frictionless",
                   help="settle under gravity with mu = 0 first, then switch friction on (slower)")
    p.add_argument("--sample-options", default=None, dest="sample_options",
                   help="JSON object of keyword options for the sample generator, e.g. "
                        "'{\"stages\": 6, \"steps_per_stage\": 400}' for a quick radius expansion "
                        "(default: none, the generator's defaults)")
    p.add_argument("--checkpoint-every", type=int, default=10, dest="checkpoint_every",
                   help="save a checkpoint every this many runner chunks of 1,000-2,000 steps [-] (default 10)")


#: the largest integer and number a --sample-options value may be (step counts, speeds, stiffnesses): finite
#: bounds, so that no product of them overflows before the generator checks its own ranges
SAMPLE_INT_MAX, SAMPLE_FLOAT_MAX = 10**9, 1e12

# keywords of the sample generators that trapdoor_test sets itself (or that are the geometry)
_SAMPLE_RESERVED = ("width", "height", "seed", "checkpoint", "progress")


def _sample_keywords(method):
    """{keyword: default} that --sample-options may set for ``method``."""
    from pembjax.samples import multilayer_compaction, radius_expansion
    fn = multilayer_compaction if method == "multilayer" else radius_expansion
    kw = {k: p.default for k, p in inspect.signature(fn).parameters.items() if k not in _SAMPLE_RESERVED}
    if method == "multilayer":
        kw["lift"] = 0.1  # pembjax.scenes.trapdoor.trapdoor_sample's own keyword
    return kw


def _sample_options(args):
    """--sample-options as a dict: a JSON object whose keys are keywords of the chosen generator and
    whose values have the type of the keyword's default (numbers finite)."""
    if not args.sample_options:
        return None
    try:
        d = json.loads(args.sample_options)
    except json.JSONDecodeError as e:
        raise UsageError(f"--sample-options must be a JSON object; got {args.sample_options!r} ({e})") from None
    if not isinstance(d, dict):
        raise UsageError(f"--sample-options must be a JSON object; got {args.sample_options!r}")
    allowed = _sample_keywords(args.sample)
    bad = sorted(k for k in d if k not in allowed)
    if bad:
        raise UsageError(f"--sample-options: unknown key(s) {bad} for --sample {args.sample}; allowed: "
                         f"{sorted(allowed)}")
    for k, v in d.items():
        default = allowed[k]
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        if isinstance(default, bool):
            ok = isinstance(v, bool)
        elif isinstance(default, int):
            ok = isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= SAMPLE_INT_MAX
        elif isinstance(default, float) or default is None:
            ok = (number and math.isfinite(v) and 0 <= v <= SAMPLE_FLOAT_MAX) or (default is None and v is None)
        elif isinstance(default, str):
            ok = isinstance(v, str)
        else:  # sequences (diameters, area_fractions)
            ok = isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                             and math.isfinite(x) and 0 < x <= LENGTH_MAX for x in v)
        if not ok:
            kind = ("true/false" if isinstance(default, bool) else f"an integer in [0, {SAMPLE_INT_MAX:g}]"
                    if isinstance(default, int) else f"a finite number in [0, {SAMPLE_FLOAT_MAX:g}]"
                    if isinstance(default, float) or default is None
                    else "a string" if isinstance(default, str) else f"a list of numbers in (0, {LENGTH_MAX:g}]")
            raise UsageError(f"--sample-options: {k!r} must be {kind}; got {v!r}")
    return d





def cmd_trapdoor_grid(args: argparse.Namespace) -> int:
    import time

    _check(args, GRID)
    check_cluster_options(args, needs_dask=not args.report)
    if args.report and not os.path.isdir(args.out):
        raise UsageError(f"--out {args.out!r} is not a folder of a grid (--report runs nothing)")
    t_grid = time.perf_counter()
    cases = [case_from_args(argparse.Namespace(**dict(vars(args), seed=seed)), s, h)
             for s in args.s for h in args.h for seed in args.seed]
    folders, files = G.planned_tree(cases, report=args.report, plots=not args.no_plots)
    check_output_tree("--out", args.out, folders, files, create=not args.report, must_exist=args.report)
    try:
        run = G.run_grid(args.out, cases, phi=args.phi, checkpoint_every=args.checkpoint_every,
                         report=args.report, quiet=args.json, jobs=args.jobs, scheduler=args.scheduler,
                         dask_local=args.dask_local, backend_option=cluster_option(args))
    except G.GridError as e:
        print(f"pembjax trapdoor-grid: error: {e}", file=sys.stderr)
        return e.status
    finished, status = run["cases"], run["status"]
    if not finished:
        print(f"pembjax trapdoor-grid: error: no finished case of this grid in {args.out}", file=sys.stderr)
        return status or 2

    def write(folder):
        files = GT.write_grid_outputs(folder, finished)
        if not args.no_plots:
            files["figure"] = GT.plot_grid(finished, os.path.join(folder, "trapdoor_grid_efficacy.png"),
                                          phi_deg=args.phi)
        return files

    _, files, written = save_outputs(args.out, write, "trapdoor-grid")
    rows = [GT.table_row(c) for c in finished]
    agree = [r["agrees_with_study"] for r in rows]
    out = {"cases": rows, "files": files, "agrees_with_study": f"{sum(agree)}/{len(agree)}"}
    scatter = GT.seed_scatter(finished)
    if GT.several_seeds(scatter):
        out["seed_scatter"] = scatter
    out |= {"wall_time_s": time.perf_counter() - t_grid,
            "case_wall_time_s": sum(r["wall_time_s"] or 0.0 for r in rows)}
    if args.report:
        out["missing"] = run["missing"]
    if run["failed"]:
        out["failed"] = run["failed"]
    print(atomic.dumps_json(out, indent=None if args.json else 2))
    return status if written else 1
