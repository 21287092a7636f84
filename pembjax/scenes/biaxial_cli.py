"""``pembjax biaxial``: the numerical biaxial test at several confining stresses (curves, plots, JSON).

``--dump-every N`` writes frames of every run of the test (consolidation and shearing; not the sample
generation) into one sub-folder per confining stress (``sigma3_<kPa>kPa``), see :mod:`pembjax.output`.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import time
from typing import Any

from pembjax import atomic
from pembjax.cli_common import (
    add_output_options,
    check_args,
    check_memory,
    check_output_tree,
    float_in,
    float_list,
    int_in,
    length,
    nonnegative_float,
    positive_float,
    save_outputs,
)
from pembjax.output.cli_options import add_dump_options, check_dump_options, make_dumper
from pembjax.scenes.biaxial_output import OUTPUT_FILES, write_outputs
from pembjax.study import CONFINING_PA, DENSITY, DIAMETERS, DT, KN, KS, POROSITY

# the biaxial test's time step and particles (pembjax.scenes.biaxial.biaxial_test defaults): stiffnesses
# above these limits put dt above the critical time step of the smallest (3 mm) disk, which the DEM
# runner refuses -- checked here before the sample is built (pembjax.dem.timestep.critical_timestep:
# sqrt(m / kn_c) with kn_c = kn / 2 for two equal disks, sqrt(I / (ks_c r^2)) = sqrt(m / ks))
_DT, _DENSITY, _D_MIN = DT, DENSITY, min(DIAMETERS)
_M_MIN = _DENSITY * math.pi * (_D_MIN / 2) ** 2
KN_MAX = 2 * _M_MIN / _DT**2
KS_MAX = _M_MIN / _DT**2

#: the sample side [m]: 20 mm holds a few dozen of the study's disks; above 2 m (400,000 disks, the bound of
#: ``pembjax calibrate --size``) it is a typo, and the disk count of a side of 1e200 m overflows
SIZE_MIN, SIZE_MAX = 0.02, 2.0
#: sigma_3 [Pa] (the calibration's bound: the engine's tests run up to 100 MPa), friction coefficients [-]
#: (the calibration's mu bound) and curve points [-]
CONFINING_MAX, MU_MAX, RECORDS_MAX = 1e8, 10.0, 100_000
#: the platen speed is I h sqrt(sigma_3 / rho) / d and the shear takes strain h / (v dt) steps: below these
#: (1 Pa, I = 1e-6) the step count of a test is beyond any run (and near 0 it overflows)
CONFINING_MIN, INERTIAL_MIN = 1.0, 1e-6

#: option checks, applied before any work (one line naming the option, exit status 2)
CHECKS = dict(
    size=length(SIZE_MAX, SIZE_MIN, lo_open=False),
    confining=float_list(float_in(CONFINING_MIN, CONFINING_MAX, lo_open=False, hi_open=False, unit="Pa")),
    kn=positive_float("N/m", hi=KN_MAX, hi_open=False),
    ks=positive_float("N/m", hi=KS_MAX, hi_open=False),
    mu=nonnegative_float(hi=MU_MAX, hi_open=False),
    wall_mu=nonnegative_float(hi=MU_MAX, hi_open=False),
    porosity=float_in(0.1, 0.59),
    strain=float_in(0.0, 0.5),
    inertial=float_in(INERTIAL_MIN, 1e-2, lo_open=False, hi_open=False),
    records=int_in(2, RECORDS_MAX),
    seed=int_in(0, 2**32 - 1),
)
#: the files written in --out (checked before the sample is made)
SUMMARY = "biaxial_summary.json"
FILES = (*OUTPUT_FILES.values(), SUMMARY)


def _disks(args):
    from pembjax.dem.memory import disks_in_area

    return round(disks_in_area(float(args.size) ** 2, float(args.porosity)))


def register(sub: Any) -> None:
    p = sub.add_parser("biaxial", help="biaxial test: q and eps_v vs eps_a, friction angle (eq. 4), Mohr-Coulomb")
    p.add_argument("--size", type=float, default=0.2, help="sample width = height [m] (default 0.2)")
    p.add_argument(
        "--confining",
        default=",".join(f"{c:g}" for c in CONFINING_PA),
        help="sigma_3 values [Pa], comma-separated (default: the study's, %(default)s)",
    )
    p.add_argument("--kn", type=float, default=KN, help="particle normal stiffness [N/m]")
    p.add_argument("--ks", type=float, default=KS, help="particle shear stiffness [N/m]")
    p.add_argument("--mu", type=float, default=0.7, help="particle friction coefficient [-]")
    p.add_argument("--wall-mu", type=float, default=0.0, help="wall friction coefficient [-] (default 0)")
    p.add_argument("--porosity", type=float, default=POROSITY, help="sample porosity [-] (default %(default)s)")
    p.add_argument("--strain", type=float, default=0.1, help="final axial strain [-] (default 0.1)")
    p.add_argument(
        "--inertial",
        type=float,
        default=1.25e-4,
        help="inertial number of the shearing [-] (default 1.25e-4: the c = 0 friction angle within 0.5 "
        "deg of its quasi-static limit at 200 mm, benchmarks/biaxial.md)",
    )
    p.add_argument(
        "--damping-frame",
        choices=("affine", "absolute"),
        default="affine",
        dest="damping_frame",
        help="local damping on the velocity relative to the walls' affine field (affine: no drag on "
        "the imposed deformation) or on the absolute velocity (absolute: PFC's convention, "
        "rate-dependent at 200 mm; benchmarks/biaxial.md)",
    )
    p.add_argument("--records", type=int, default=100, help="curve points [-]")
    p.add_argument("--seed", type=int, default=0, help="random seed of the sample (integer >= 0)")
    add_output_options(p, "pembjax-out/biaxial", json_help="print one JSON object only")
    add_dump_options(p)
    p.set_defaults(func=cmd_biaxial, cpu_policy=_disks)  # disks of the scene (--cpus auto)


def cmd_biaxial(args: argparse.Namespace) -> int:
    from pembjax.scenes.biaxial import biaxial_sample, biaxial_test

    check_args(args, CHECKS)
    check_dump_options(args, "biaxial")
    conf = args.confining
    from pembjax.dem.memory import disks_in_area

    check_memory(
        round(disks_in_area(args.size**2, args.porosity)), f"--size {args.size:g} m", "--size", batch=len(conf)
    )
    check_output_tree("--out", args.out, files=FILES)
    t0 = time.perf_counter()
    if not args.json:
        print(
            f"pembjax biaxial: {args.size * 1e3:.0f} mm sample at porosity {args.porosity}, "
            f"sigma_3 = {', '.join(f'{c / 1e3:g}' for c in conf)} kPa"
        )
    pos, r, info = biaxial_sample(args.size, args.porosity, seed=args.seed)
    t_sample = time.perf_counter() - t0
    if not args.json:
        print(
            f"sample: {len(r)} disks, porosity {info.get('porosity', float('nan')):.4f} ({t_sample:.1f} s)", flush=True
        )
    from pembjax.dem.runner import chunk_hook

    dumper = make_dumper(args, members=[f"sigma3_{c / 1e3:g}kPa" for c in conf])
    with chunk_hook(dumper, labels="biaxial:") if dumper else contextlib.nullcontext():
        res = biaxial_test(
            pos,
            r,
            args.size,
            args.size,
            conf,
            kn=args.kn,
            ks=args.ks,
            mu=args.mu,
            wall_mu=args.wall_mu,
            axial_strain=args.strain,
            inertial_number=args.inertial,
            n_records=args.records,
            damping_frame=args.damping_frame,
            progress=not args.json,
        )
    # friction_angle_deg: the study's definition, eq. 4 with c = 0 (the envelope through the origin over the
    # peak states); the Mohr-Coulomb fit with a free cohesion under its own keys
    summary = {
        "friction_angle_deg": res.friction_angle_deg,
        "friction_angle_se_deg": res.friction_angle_se_deg,
        "mohr_coulomb_friction_angle_deg": res.mohr_coulomb_friction_angle_deg,
        "mohr_coulomb_friction_angle_se_deg": res.mohr_coulomb_friction_angle_se_deg,
        "cohesion_pa": res.cohesion_pa,
        "cohesion_se_pa": res.cohesion_se_pa,
        "peak_q_pa": res.peak_q.tolist(),
        "peak_friction_angle_deg": res.peak_friction_angle_deg.tolist(),
        "residual_friction_angle_deg": res.residual_friction_angle_deg.tolist(),
        # quasi-static check (1 = the floor carries what the platen pushes); see benchmarks/biaxial.md
        "floor_over_top_to_peak": res.floor_over_top_to_peak.tolist(),
        "floor_over_top_mean": (res.sigma1_floor[:, 1:].mean(axis=1) / res.sigma1[:, 1:].mean(axis=1)).tolist(),
        "damping_frame": res.damping_frame,
        "residual_q_pa": res.residual_q.tolist(),
        "e50_pa": res.initial_modulus.tolist(),
        "confining_pa": res.confining.tolist(),
        "porosity": res.porosity,
        "n_particles": res.n_particles,
        "platen_speed_m_s": res.platen_speed,
        "inertial_number": res.inertial_number.tolist(),
        "steps": res.steps,
        "wall_time_s": {"sample": t_sample, **res.wall_time_s},
        "out": args.out,
    }
    if dumper is not None:
        summary["frames"] = {
            "dir": dumper.directory,
            "formats": list(dumper.formats),
            "every": dumper.every,
            "count": dumper.frames,
            "members": dumper.members,
        }

    def write(folder):
        write_outputs(res, folder)
        summary["out"] = folder
        atomic.write_json(os.path.join(folder, SUMMARY), summary)

    # JSON has no NaN: undefined values (e.g. a standard error from 2 points) are written as null
    _, _, written = save_outputs(args.out, write, "biaxial")
    print(atomic.dumps_json(summary, indent=None if args.json else 2))
    return 0 if written else 1
