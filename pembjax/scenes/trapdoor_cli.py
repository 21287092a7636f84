"""CLI sub-commands ``trapdoor`` and ``trapdoor-grid`` (registered through ``register(subparsers)`` by pembjax.cli).

``pembjax trapdoor --s 0.32 --h 0.4 [--b 0.1] [--delta 0.01725] [--speed V] [--json] [--out DIR]``
builds the unit cell, settles it under gravity, lowers the trapdoor and prints one JSON object.
Lengths in m, speeds in m/s, stresses in Pa, unit weights in N/m^3, angles in degrees.

Keys of the JSON object: ``efficacy`` (E = F_p / W at delta_max, at equilibrium with the door
held; ``efficacy_moving`` while it moves), ``efficacy_initial`` (before lowering), ``area_ratio`` (b / s), ``unit_weight`` (sigma_zz-depth slope), ``unit_weight_mean``
(W / (s h)), ``inertial_number``, ``speed``, ``pile_stress_*`` / ``soil_stress_*``, the E(delta) curve,
run times, ``models`` (E of the analytic arching models at the measured unit weight and ``--phi``) and
``files``, and the failure-surface analysis of :func:`pembjax.scenes.trapdoor.failure_surfaces`:
``external_failure_surface`` (true/false by the criterion documented there), ``theta_deg`` (inclination
of the straight external surface, null when there is none) and ``k_external`` (sigma_xx / sigma_zz from
measurement circles along it after lowering, null when there is none).

``pembjax trapdoor-grid --s 0.32,0.45 --h 0.2,0.3,0.4 [--b 0.1] ...`` runs one case per (s, h) and writes
``trapdoor_grid.csv`` in the format of :mod:`pembjax.arching.data` (columns s, b, h, E, sigma_E; E the
held-equilibrium efficacy at delta_max, sigma_E the standard deviation of the held E over the second
half of the stages -- the scatter of the plateau, not a statistical error), ``trapdoor_grid.json``
(every case's summary) and prints one JSON object (``--json``). Cases run one after the other.
"""
from __future__ import annotations

import json
import math
import os
import sys

DEFAULT_OUT = "pembjax-out/trapdoor"


def _model_efficacies(s, b, h, phi_deg, gamma, models=None):
    """E of the analytic models (pembjax.arching) for the same geometry; errors are reported, not raised."""
    out = {}
    try:
        from pembjax.arching import MODELS, evaluate
    except Exception as e:  # pragma: no cover - the arching module is optional here
        return {"error": str(e)}
    for m in (MODELS if models is None else models):
        try:
            out[m] = float(evaluate(m, s, b, h, math.radians(phi_deg), gamma).efficacy)
        except Exception as e:  # noqa: BLE001 - report, do not fail the DEM run
            out[m] = f"error: {e}"
    return out


def cmd_trapdoor(args) -> int:
    from pembjax.scenes import trapdoor as T

    try:
        T.validate(args.s, args.b, args.h, args.delta, args.speed)
        if args.stages < 1:
            raise ValueError(f"stages must be >= 1; got {args.stages!r}")
        if not 0 < args.inertial_number <= 1e-2:
            raise ValueError(f"inertial_number must be in (0, 1e-2]; got {args.inertial_number!r}")
    except ValueError as e:
        print(f"pembjax trapdoor: error: {e}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    res = T.trapdoor_test(args.s, args.h, args.b, delta_max=args.delta, speed=args.speed,
                          inertial_number_target=args.inertial_number, sample_method=args.sample,
                          seed=args.seed, n_records=args.records, stages=args.stages,
                          hold=not args.no_hold, settle_frictionless=args.settle_frictionless,
                          progress=not args.json)
    out = res.summary()
    if not args.no_models:
        out["models"] = _model_efficacies(args.s, args.b, args.h, args.phi, res.unit_weight)
        out["phi_deg_models"] = args.phi
    files = {}
    if not args.no_plots:
        files["displacement_png"] = os.path.join(args.out, "trapdoor_displacement.png")
        files["efficacy_png"] = os.path.join(args.out, "trapdoor_efficacy.png")
        T.plot_displacement(res, files["displacement_png"])
        T.plot_efficacy(res, files["efficacy_png"])
    files["npz"] = os.path.join(args.out, "trapdoor_result.npz")
    T.result_to_npz(res, files["npz"])
    files["json"] = os.path.join(args.out, "trapdoor_summary.json")
    out["files"] = files
    with open(files["json"], "w") as f:
        json.dump(out, f, indent=2)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"trapdoor: s = {args.s} m, b = {args.b} m, h = {args.h} m, {out['n_particles']} disks")
        print(f"unit weight {out['unit_weight']:.5g} N/m^3 (slope), {out['unit_weight_mean']:.5g} (W / s h)")
        print(f"speed {out['speed']:.4g} m/s, inertial number {out['inertial_number']:.3g}")
        print(f"E: {out['efficacy_initial']:.4f} (delta = 0, b/s = {out['area_ratio']:.4f}) -> "
              f"{out['efficacy']:.4f} (delta = {out['delta_max'] * 1e3:.3g} mm)")
        print(f"files: {files}")
    return 0


def register(sub):
    p = sub.add_parser("trapdoor", help="DEM trapdoor test of a pile-supported embankment unit cell")
    p.add_argument("--s", type=float, default=0.32, help="pile spacing = cell width [m] (default 0.32)")
    p.add_argument("--h", type=float, default=0.4, help="embankment height [m] (default 0.4)")
    _common(p)
    p.add_argument("--phi", type=float, default=24.0,
                   help="friction angle [deg] for the analytic-model comparison (default 24)")
    p.add_argument("--no-models", action="store_true", dest="no_models",
                   help="skip the analytic-model comparison (key 'models')")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--no-plots", action="store_true", dest="no_plots", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.set_defaults(func=cmd_trapdoor)
    g = sub.add_parser("trapdoor-grid", help="trapdoor tests over a grid of (s, h); efficacy CSV for fitting")
    g.add_argument("--s", default="0.32", help="pile spacings [m], comma-separated (default 0.32)")
    g.add_argument("--h", default="0.4", help="embankment heights [m], comma-separated (default 0.4)")
    _common(g)
    g.add_argument("--out", default=DEFAULT_OUT + "-grid", help=f"output folder (default {DEFAULT_OUT}-grid)")
    g.add_argument("--json", action="store_true", help="print only the JSON object")
    g.set_defaults(func=cmd_grid)


def _common(p):
    p.add_argument("--b", type=float, default=0.1, help="pile cap width [m] (default 0.1)")
    p.add_argument("--delta", type=float, default=0.01725,
                   help="final trapdoor displacement [m] (default 0.01725)")
    p.add_argument("--speed", type=float, default=None,
                   help="trapdoor speed [m/s] (default: from --inertial-number)")
    p.add_argument("--inertial-number", type=float, default=1e-4, dest="inertial_number",
                   help="target I = (v/h) d / sqrt(gamma h / rho) when --speed is not given (default 1e-4)")
    p.add_argument("--sample", choices=["multilayer", "radius_expansion"], default="multilayer",
                   help="sample preparation (default: the study's multilayer compaction, lifts of 0.1 m)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--records", type=int, default=50, help="number of E(delta) records (default 50)")
    p.add_argument("--stages", type=int, default=10,
                   help="lowering stages; the door is held to equilibrium after each (default 10)")
    p.add_argument("--no-hold", action="store_true", dest="no_hold",
                   help="lower continuously, without equilibrium holds (E is then the moving value)")
    p.add_argument("--settle-frictionless", action="store_true", dest="settle_frictionless",
                   help="settle under gravity with mu = 0 first, then switch friction on (slower)")


def _floats(text):
    return [float(x) for x in str(text).split(",") if x.strip()]


def cmd_grid(args) -> int:
    import numpy as np
    from pembjax.arching.data import write_efficacy_csv
    from pembjax.scenes import trapdoor as T

    try:
        S, H = _floats(args.s), _floats(args.h)
        if not S or not H:
            raise ValueError("s and h need at least one value each")
        for s in S:
            for h in H:
                T.validate(s, args.b, h, args.delta, args.speed)
        if args.stages < 1:
            raise ValueError(f"stages must be >= 1; got {args.stages!r}")
    except ValueError as e:
        print(f"pembjax trapdoor-grid: error: {e}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    cases = []
    for s in S:
        for h in H:
            res = T.trapdoor_test(s, h, args.b, delta_max=args.delta, speed=args.speed,
                                  inertial_number_target=args.inertial_number, sample_method=args.sample,
                                  seed=args.seed, n_records=args.records, stages=args.stages,
                                  hold=not args.no_hold, settle_frictionless=args.settle_frictionless,
                                  progress=not args.json)
            sm = res.summary()
            held = np.asarray(res.held_efficacy[1:], float)
            tail = held[len(held) // 2:]
            sm["sigma_E"] = float(np.std(tail, ddof=1)) if tail.size > 1 else float("nan")
            cases.append(sm)
            if not args.json:
                print(f"s = {s} m, h = {h} m: E = {sm['efficacy']:.4f}, unit weight {sm['unit_weight']:.4g}"
                      f" N/m^3, external surface {sm['external_failure_surface']}", flush=True)
    csv_path = os.path.join(args.out, "trapdoor_grid.csv")
    write_efficacy_csv(csv_path, [c["s"] for c in cases], [c["b"] for c in cases], [c["h"] for c in cases],
                       [c["efficacy"] for c in cases], sigma_E=[c["sigma_E"] for c in cases],
                       comment="pembjax trapdoor-grid: DEM efficacy E = F_p / W at delta_max (door held)")
    json_path = os.path.join(args.out, "trapdoor_grid.json")
    with open(json_path, "w") as f:
        json.dump(cases, f, indent=2)
    keys = ("s", "b", "h", "efficacy", "sigma_E", "unit_weight", "inertial_number",
            "external_failure_surface", "theta_deg", "k_external")
    out = {"cases": [{k: c[k] for k in keys} for c in cases], "files": {"csv": csv_path, "json": json_path}}
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0
