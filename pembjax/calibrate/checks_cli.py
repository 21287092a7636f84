"""The checks of ``pembjax calibrate``'s inputs, before any work (one line naming the option, exit status 2):
the bounds of its options (:data:`CHECKS`), the kn, ks, mu options (:func:`theta_option`, within
:data:`THETA_BOUNDS`; ``calibrate-gradient`` reads its ``--init`` with it too), the combinations of options
(:func:`check_options`) and the target file (:func:`read_target`).
"""

from __future__ import annotations

import argparse

import numpy as np

from pembjax.calibrate.options import NAMES
from pembjax.cli_common import (
    check_args,
    check_cluster_options,
    check_value,
    float_in,
    float_list,
    int_in,
    positive_float,
)
from pembjax.errors import UsageError
from pembjax.scenes.biaxial_cli import KN_MAX, KS_MAX

#: option checks, applied before any work (one line naming the option, exit status 2)
CHECKS = dict(
    size=float_in(0.02, 2.0, lo_open=False, hi_open=False, unit="m"),
    seeds=int_in(1, 64),
    replicate_packings=int_in(0, 64),
    iters=int_in(1, 1000),
    restarts=int_in(0, 20),
    strain=float_in(0.0, 0.5),
    inertial_number=float_in(0.0, 1e-2, hi_open=False),
    confining=float_list(positive_float("Pa", hi=1e8, hi_open=False), distinct=True),
    target_samples=float_in(1.0, 1e6, lo_open=False, hi_open=False),
    phi=float_in(0.0, 89.0, unit="deg"),
    phi_sd=float_in(0.0, 89.0, unit="deg"),
)
#: kn, ks [N/m] and mu [-] of --init / --truth / --fix: above KN_MAX / KS_MAX the biaxial test's time step is
#: above the critical one of the smallest disk (the biaxial command's bounds); below 1e6 / 1e5 N/m the
#: contacts of the study's disks would overlap by more than a tenth of a radius at 40 kPa
THETA_BOUNDS = dict(kn=(1e6, KN_MAX), ks=(1e5, KS_MAX), mu=(1e-3, 10.0))


def theta_option(option: str, text: str) -> np.ndarray:
    """'kn,ks,mu' -> array, each within :data:`THETA_BOUNDS` (one line naming the option)."""
    v = np.array(check_value(option, text, float_list(positive_float(), min_len=3, max_len=3)), float)
    check_bounds(option, dict(zip(NAMES, v)))
    return v


def check_bounds(option: str, values: dict) -> None:
    """Each of ``values`` (``{name: value}`` of kn, ks, mu) within :data:`THETA_BOUNDS` (one line naming ``option``)."""
    for n, x in values.items():
        lo, hi = THETA_BOUNDS[n]
        if not lo <= x <= hi:
            raise UsageError(f"{option} {n} must be in [{lo:g}, {hi:g}]; got {x:g}")


def check_options(args: argparse.Namespace) -> None:
    """Every option checked, before any work."""
    check_args(args, CHECKS)
    check_cluster_options(args)
    sources = [o for o, v in (("TARGET", args.target), ("--macro", args.macro), ("--phi", args.phi)) if v is not None]
    if args.write_in_silico:
        if args.phi is not None:
            raise UsageError(
                "--write-in-silico writes a target: give the file to write (TARGET, or --macro FILE "
                "for macro values), not --phi"
            )
        if len(sources) != 1:
            raise UsageError("--write-in-silico needs one file to write: TARGET (curves) or --macro FILE")
    elif len(sources) != 1:
        raise UsageError(
            "give one target: TARGET (a curves CSV), --macro FILE (macro values) or --phi DEG"
            + (f"; got {' and '.join(sources)}" if sources else "")
        )
    if args.phi_sd is not None and args.phi is None:
        raise UsageError("--phi-sd needs --phi (it is the uncertainty of that friction angle)")
    if args.quantities is not None and not (args.write_in_silico and args.macro):
        raise UsageError("--quantities needs --write-in-silico --macro FILE (the values that file gets)")
    if args.truth is not None and not args.write_in_silico:
        raise UsageError("--truth needs --write-in-silico (the parameters of the in-silico target)")
    if args.unload_reload and not (args.write_in_silico and args.target):
        raise UsageError(
            "--unload-reload needs --write-in-silico TARGET (a curves target file carries its own "
            "loop in its unload_* columns; a macro file asks for one with nu_ur / e_ur)"
        )
    if args.seeds + args.replicate_packings < 3:
        raise UsageError(
            f"--seeds + --replicate-packings must be >= 3 (the intervals need 3 packings); "
            f"got {args.seeds} + {args.replicate_packings}"
        )


def read_target(args: argparse.Namespace):
    """The target to fit (curves, or macro values), read and checked (one line for a bad file)."""
    from pembjax.calibrate.macro import load_macro_csv, phi_target
    from pembjax.calibrate.target import TargetError, load_target_csv, truncate

    try:
        if args.phi is not None:
            return phi_target(args.phi, args.phi_sd, args.confining)
        if args.macro is not None:
            return load_macro_csv(args.macro, args.confining)
        return truncate(load_target_csv(args.target), args.strain)
    except TargetError as e:
        raise UsageError(str(e)) from None
