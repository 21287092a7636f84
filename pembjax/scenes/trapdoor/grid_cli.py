"""CLI sub-command ``trapdoor-grid`` (registered through ``register(subparsers)`` by pembjax.cli).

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

The options of each case are those of :mod:`pembjax.scenes.trapdoor.case_cli`, shared with ``trapdoor``
(:mod:`pembjax.scenes.trapdoor.cli`).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from pembjax import atomic
from pembjax.cli_common import (
    add_cluster_options,
    add_json_option,
    add_out_option,
    add_plots_option,
    check_cluster_options,
    check_output_tree,
    cluster_option,
    float_list,
    save_outputs,
)
from pembjax.errors import UsageError
from pembjax.scenes.trapdoor import grid as G
from pembjax.scenes.trapdoor import grid_tables as GT
from pembjax.scenes.trapdoor.case_cli import GRID, add_case_options, case_disks, case_from_args, check_options

DEFAULT_OUT = "pembjax-out/trapdoor-grid"


def _grid_disks(args):
    """--cpus auto for the grid: its parent runs no scene unless --jobs 1 (workers pin themselves)."""
    if args.jobs != 1:
        return "none"
    values = float_list()  # the one list parser; a bad list is refused later by the command's checks
    return max(case_disks(s, h) for s in values(args.s) for h in values(args.h))


def register(sub: Any) -> None:
    g = sub.add_parser("trapdoor-grid", help="trapdoor tests over a grid of (s, h); efficacy CSV for fitting")
    g.add_argument("--s", default="0.32", help="pile spacings [m], comma-separated (default 0.32)")
    g.add_argument("--h", default="0.4", help="embankment heights [m], comma-separated (default 0.4)")
    add_case_options(g, grid=True)
    add_out_option(
        g,
        DEFAULT_OUT,
        help=f"output folder (default {DEFAULT_OUT}); holds the cases' checkpoints, so "
        "running the same command again skips finished cases and resumes an interrupted one",
    )
    g.add_argument(
        "--phi",
        type=float,
        default=24.0,
        help="friction angle [deg] of the analytic models in the table and figure (default 24, "
        "the study's calibrated fill; pembjax's biaxial test measures its own)",
    )
    add_plots_option(g, "skip the summary figure")
    g.add_argument(
        "--report",
        action="store_true",
        help="run nothing: write the table, CSV and figure from the cases already finished in "
        "--out (unfinished ones are listed under 'missing')",
    )
    add_json_option(g)
    add_cluster_options(
        g,
        "case",
        "cases run at once in worker processes [processes] on this machine, each pinned "
        "to (usable cores) // JOBS cores (default: one per usable core; 1 runs them here, one "
        "after the other)",
    )
    # one core for this process only when it runs the cases itself (--jobs 1); worker processes pin themselves
    g.set_defaults(func=cmd_trapdoor_grid, cpu_policy=_grid_disks, resumes=True)


def cmd_trapdoor_grid(args: argparse.Namespace) -> int:
    import time

    check_options(args, GRID)
    check_cluster_options(args, needs_dask=not args.report)
    if args.report and not os.path.isdir(args.out):
        raise UsageError(f"--out {args.out!r} is not a folder of a grid (--report runs nothing)")
    t_grid = time.perf_counter()
    cases = [
        case_from_args(argparse.Namespace(**dict(vars(args), seed=seed)), s, h)
        for s in args.s
        for h in args.h
        for seed in args.seed
    ]
    folders, files = G.planned_tree(cases, report=args.report, plots=not args.no_plots)
    check_output_tree("--out", args.out, folders, files, create=not args.report, must_exist=args.report)
    try:
        run = G.run_grid(
            args.out,
            cases,
            phi=args.phi,
            checkpoint_every=args.checkpoint_every,
            report=args.report,
            quiet=args.json,
            jobs=args.jobs,
            scheduler=args.scheduler,
            dask_local=args.dask_local,
            backend_option=cluster_option(args),
        )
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
            files["figure"] = GT.plot_grid(finished, os.path.join(folder, GT.GRID_FILES["figure"]), phi_deg=args.phi)
        return files

    _, files, written = save_outputs(args.out, write, "trapdoor-grid")
    rows = [GT.table_row(c) for c in finished]
    agree = [r["agrees_with_study"] for r in rows]
    out = {"cases": rows, "files": files, "agrees_with_study": f"{sum(agree)}/{len(agree)}"}
    scatter = GT.seed_scatter(finished)
    if GT.several_seeds(scatter):
        out["seed_scatter"] = scatter
    out |= {"wall_time_s": time.perf_counter() - t_grid, "case_wall_time_s": sum(r["wall_time_s"] or 0.0 for r in rows)}
    if args.report:
        out["missing"] = run["missing"]
    if run["failed"]:
        out["failed"] = run["failed"]
    print(atomic.dumps_json(out, indent=None if args.json else 2))
    return status if written else 1
