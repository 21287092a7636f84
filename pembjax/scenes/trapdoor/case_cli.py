"""The options of one trapdoor case, shared by the commands ``trapdoor`` (:mod:`pembjax.scenes.trapdoor.cli`)
and ``trapdoor-grid`` (:mod:`pembjax.scenes.trapdoor.grid_cli`): their definitions (:func:`add_case_options`),
their bounds (:data:`CHECKS`) and checks before any work (:func:`check_options`, with ``--sample-options``
read as a JSON object of the sample generator's keywords), and the case they make.

The options build one :class:`pembjax.scenes.trapdoor.case.TrapdoorCase` per (s, h) through
:func:`case_from_args` (:data:`CASE_FROM_ARGS`); the case's other fields keep their defaults
(:data:`FIXED_BY_CLI`).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math

from pembjax.cli_common import check_args, check_memory, float_in, float_list, int_in, length
from pembjax.errors import LENGTH_MAX, UsageError
from pembjax.scenes.trapdoor.case import TrapdoorCase, validate

DELTA_MAX = 0.1  # [m]: the study lowers by 17.25 mm; a larger --delta is a typo, not a trapdoor test
#: --speed [m/s] and --inertial-number [-]: the lowering takes delta / (speed dt) steps, so a slower door
#: (1e-5 m/s: 2e8 steps for 4 cm) is no run that ends, and the steps of a speed near 0 overflow; above
#: 10 m/s the door falls away from the fill (a free-fall lag of metres)
SPEED_MIN, SPEED_MAX = 1e-5, 10.0
INERTIAL_MIN, INERTIAL_MAX = 1e-6, 1e-2
RECORDS_MAX = 100_000  # E(delta) records [-] (arrays of this length are kept for every record)
CASES_MAX = 10_000  # cases of one grid (s x h x seeds) [-]

#: option checks shared by trapdoor and trapdoor-grid, applied before any work (exit status 2); every
#: length has the finite upper bound of :func:`pembjax.cli_common.length`, checked before any arithmetic
CHECKS = dict(
    b=length(),
    delta=float_in(0.0, DELTA_MAX, hi_open=False, unit="m"),
    speed=float_in(SPEED_MIN, SPEED_MAX, lo_open=False, hi_open=False, unit="m/s"),
    inertial_number=float_in(INERTIAL_MIN, INERTIAL_MAX, lo_open=False, hi_open=False),
    seed=int_in(0, 2**32 - 1),
    records=int_in(1, RECORDS_MAX),
    stages=int_in(1, 1000),
    checkpoint_every=int_in(1, 10**6),
    phi=float_in(0.0, 90.0, unit="deg"),
)
ONE_CASE = dict(s=length(), h=length())
GRID = dict(
    s=float_list(length(), distinct=True),
    h=float_list(length(), distinct=True),
    seed=float_list(int_in(0, 2**32 - 1), distinct=True),
)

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
FIXED_BY_CLI = (
    "lag_fraction",
    "hold_tol",
    "hold_v_tol",
    "eq_tol",
    "v_tol",
    "max_settle_steps",
    "kn",
    "ks",
    "mu",
    "density",
    "damping",
    "dt",
    "grid_cell",
    "f_external",
    "f_internal",
    "reference",
    "contact_dtype",
)


def case_from_args(args: argparse.Namespace, s: float | None = None, h: float | None = None) -> TrapdoorCase:
    """The :class:`TrapdoorCase` of the parsed options (``s``, ``h``: one grid case's values, default
    ``args.s`` / ``args.h``); every other field at its default (:data:`FIXED_BY_CLI`)."""
    s = args.s if s is None else s
    h = args.h if h is None else h
    return TrapdoorCase(**{name: f(args, s, h) for name, f in CASE_FROM_ARGS.items()})


def check_options(args: argparse.Namespace, table: dict) -> None:
    """Options (``table``: :data:`ONE_CASE` or :data:`GRID`, beside :data:`CHECKS`), geometry, sample options
    and memory of every case, before any work (one line naming the option, exit status 2)."""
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


def case_disks(s: float, h: float) -> int:
    """Estimated disks of a case of s x h [m] (for the --cpus auto policy, before JAX starts)."""
    from pembjax.dem.memory import disks_in_area

    return round(disks_in_area(s * h))


def add_case_options(p: argparse.ArgumentParser, grid: bool = False) -> None:
    """The options of one case on the parser ``p`` of ``trapdoor``, or of ``trapdoor-grid`` (``grid``: ``--seed``
    a comma-separated list)."""
    p.add_argument("--b", type=float, default=0.1, help="pile cap width [m] (default 0.1)")
    p.add_argument("--delta", type=float, default=0.01725, help="final trapdoor displacement [m] (default 0.01725)")
    p.add_argument("--speed", type=float, default=None, help="trapdoor speed [m/s] (default: from --inertial-number)")
    p.add_argument(
        "--inertial-number",
        type=float,
        default=1e-4,
        dest="inertial_number",
        help="target inertial number I = (v/h) d / sqrt(gamma h / rho) [-] when --speed is not given (default 1e-4)",
    )
    p.add_argument(
        "--sample",
        choices=["multilayer", "radius_expansion"],
        default="multilayer",
        help="sample preparation (default: the study's multilayer compaction, lifts of 0.1 m)",
    )
    if grid:
        p.add_argument(
            "--seed",
            default="0",
            help="random seeds of the samples, comma-separated integers >= 0 (default 0); with several, "
            "each (s, h) runs once per seed (folders <case>_seed<n> for n > 0) and "
            "trapdoor_grid_seeds.csv gives each case's scatter over its seeds",
        )
    else:
        p.add_argument("--seed", type=int, default=0, help="random seed of the sample (integer >= 0)")
    p.add_argument("--records", type=int, default=50, help="number of E(delta) records [-] (default 50)")
    p.add_argument(
        "--stages",
        type=int,
        default=10,
        help="lowering stages [-]; the door is held to equilibrium after each (default 10)",
    )
    p.add_argument(
        "--no-hold",
        action="store_true",
        dest="no_hold",
        help="lower continuously, without equilibrium holds (E is then the moving value)",
    )
    p.add_argument(
        "--settle-frictionless",
        action="store_true",
        dest="settle_frictionless",
        help="settle under gravity with mu = 0 first, then switch friction on (slower)",
    )
    p.add_argument(
        "--sample-options",
        default=None,
        dest="sample_options",
        help="JSON object of keyword options for the sample generator, e.g. "
        '\'{"stages": 6, "steps_per_stage": 400}\' for a quick radius expansion '
        "(default: none, the generator's defaults)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=10,
        dest="checkpoint_every",
        help="save a checkpoint every this many runner chunks of 1,000-2,000 steps [-] (default 10)",
    )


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
        raise UsageError(
            f"--sample-options: unknown key(s) {bad} for --sample {args.sample}; allowed: {sorted(allowed)}"
        )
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
            ok = isinstance(v, list) and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and 0 < x <= LENGTH_MAX
                for x in v
            )
        if not ok:
            kind = (
                "true/false"
                if isinstance(default, bool)
                else f"an integer in [0, {SAMPLE_INT_MAX:g}]"
                if isinstance(default, int)
                else f"a finite number in [0, {SAMPLE_FLOAT_MAX:g}]"
                if isinstance(default, float) or default is None
                else "a string"
                if isinstance(default, str)
                else f"a list of numbers in (0, {LENGTH_MAX:g}]"
            )
            raise UsageError(f"--sample-options: {k!r} must be {kind}; got {v!r}")
    return d
