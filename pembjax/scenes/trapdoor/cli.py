"""CLI sub-command ``trapdoor`` (registered through ``register(subparsers)`` by pembjax.cli).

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

The options of the case are those of :mod:`pembjax.scenes.trapdoor.case_cli`, which ``trapdoor-grid``
(:mod:`pembjax.scenes.trapdoor.grid_cli`) shares.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from typing import Any

from pembjax import atomic
from pembjax.cli_common import add_output_options, check_output_tree, save_outputs
from pembjax.output.cli_options import add_dump_options, check_dump_options, make_dumper
from pembjax.scenes.trapdoor import grid as G
from pembjax.scenes.trapdoor.case_cli import ONE_CASE, add_case_options, case_disks, case_from_args, check_options

DEFAULT_OUT = "pembjax-out/trapdoor"


def cmd_trapdoor(args: argparse.Namespace) -> int:
    from pembjax.scenes import trapdoor as T

    check_options(args, ONE_CASE)
    check_dump_options(args, "trapdoor")
    trees = [("--out", args.out, list(_files(args).values()))] + (
        [("--checkpoint-dir", args.checkpoint_dir, ["case.json"])] if args.checkpoint_dir else []
    )
    for option, root, files in trees:  # both checked before either is made
        check_output_tree(option, root, files=files, create=False)
    for option, root, files in trees:
        check_output_tree(option, root, files=files)
    from pembjax.dem.runner import chunk_hook

    dumper = make_dumper(args)
    with chunk_hook(dumper, labels="trapdoor:") if dumper else contextlib.nullcontext():
        res = T.trapdoor_test(
            case_from_args(args),
            progress=not args.json,
            checkpoint_dir=args.checkpoint_dir,
            checkpoint_every=args.checkpoint_every,
        )
    if dumper is not None:
        dumper.write_final(res.state)
    out = res.summary()
    if res.checkpoint:
        out["checkpoint"] = res.checkpoint  # folder and the phases read back from it
    if not args.no_models:
        out["models"] = G.model_efficacies(args.s, args.b, args.h, args.phi, res.unit_weight)
        out["phi_deg_models"] = args.phi
    if dumper is not None:
        out["frames"] = {
            "dir": dumper.directory,
            "formats": list(dumper.formats),
            "every": dumper.every,
            "count": dumper.frames,
        }

    def write(folder):
        files = {k: os.path.join(folder, v) for k, v in _files(args).items()}
        if not args.no_plots:
            T.plot_displacement(res, files["displacement_png"])
            T.plot_efficacy(res, files["efficacy_png"])
        T.result_to_npz(res, files["npz"])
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
        print(
            f"E: {out['efficacy_initial']:.4f} (delta = 0, b/s = {out['area_ratio']:.4f}) -> "
            f"{out['efficacy']:.4f} (delta = {out['delta_max'] * 1e3:.3g} mm)"
        )
        print(f"files: {files}")
    return 0 if written else 1


def _files(args) -> dict:
    """The files ``trapdoor`` writes in --out, by role (checked before the run, then written)."""
    plots = (
        {}
        if args.no_plots
        else dict(displacement_png="trapdoor_displacement.png", efficacy_png="trapdoor_efficacy.png")
    )
    return {**plots, "npz": "trapdoor_result.npz", "json": "trapdoor_summary.json"}


def register(sub: Any) -> None:
    p = sub.add_parser("trapdoor", help="DEM trapdoor test of a pile-supported embankment unit cell")
    p.add_argument("--s", type=float, default=0.32, help="pile spacing = cell width [m] (default 0.32)")
    p.add_argument("--h", type=float, default=0.4, help="embankment height [m] (default 0.4)")
    add_case_options(p)
    p.add_argument(
        "--phi", type=float, default=24.0, help="friction angle [deg] for the analytic-model comparison (default 24)"
    )
    p.add_argument(
        "--no-models", action="store_true", dest="no_models", help="skip the analytic-model comparison (key 'models')"
    )
    add_output_options(p, DEFAULT_OUT, plots_help="skip the PNG figures")
    p.add_argument(
        "--checkpoint-dir",
        default=None,
        dest="checkpoint_dir",
        help="folder for checkpoints: a run killed at any point resumes from it bit-for-bit "
        "when started again with the same folder and options (default: none, no checkpoints)",
    )
    add_dump_options(p)
    p.set_defaults(
        func=cmd_trapdoor,
        cpu_policy=lambda a: case_disks(float(a.s), float(a.h)),
        resumes=lambda a: bool(a.checkpoint_dir),
    )  # resumes from --checkpoint-dir
