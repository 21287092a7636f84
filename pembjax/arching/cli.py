"""CLI sub-commands ``arching``, ``arching-sweep`` and ``arching-fit`` (registered by pembjax.cli).

Angles are given in **degrees** on the command line (``--phi``, ``--alpha``); everything else is SI
(m, Pa, N/m^3). Internally the models work in radians.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

from pembjax import atomic
from pembjax.cli_common import (
    InvalidValue,
    add_json_option,
    add_out_option,
    check_args,
    check_output_tree,
    check_value,
    choice_list,
    float_in,
    float_list,
    int_in,
    length,
    nonnegative_float,
    positive_float,
    save_outputs,
)
from pembjax.errors import UsageError
from pembjax.study import MACRO_FRICTION_ANGLE_DEG, UNIT_WEIGHT

DEFAULT_OUT = "pembjax-out/arching"
# lengths beyond a kilometre (pembjax.errors.LENGTH_MAX, the bound of the efficacy CSV's lengths too), unit
# weights beyond 1 MN/m^3 and surcharges beyond 1 GPa are typos, not embankments (and gamma h of 1e305
# overflows the stresses to inf)
LENGTH = length()
#: the smallest angle taken [deg]: a positive angle below it can vanish in the conversion to radians
#: (5e-324 deg is 0 rad), which the models would then refuse or divide by
ANGLE_MIN_DEG = 1e-6
#: option checks shared by the three commands (angles in degrees; the models check their own ranges)
CHECKS = dict(
    s=LENGTH,
    b=LENGTH,
    h=LENGTH,
    phi=float_in(ANGLE_MIN_DEG, 90.0, lo_open=False, unit="deg"),
    gamma=positive_float("N/m^3", hi=1e6, hi_open=False),
    q=nonnegative_float("Pa", hi=1e9, hi_open=False),
    k=positive_float(),
    ka=positive_float(),
    ka_factor=positive_float(),
    alpha=float_in(ANGLE_MIN_DEG, 90.0, lo_open=False, unit="deg"),
)


def _models():
    from pembjax.arching.api import MODELS

    return list(MODELS)


def _heights(text):
    """--h of arching-sweep: 'start:stop:n' (n >= 1 points from start to stop) or a comma list [m]."""
    import numpy as np

    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise InvalidValue(f"must be 'start:stop:n' or a comma-separated list of heights [m]; got {text!r}")
        try:
            a, b = LENGTH(parts[0]), LENGTH(parts[1])
            n = int_in(1, 100_000)(parts[2])
        except InvalidValue as e:
            raise InvalidValue(
                f"as 'start:stop:n' needs start and stop in {LENGTH.range} and n an integer in "
                f"[1, 100000]; got {text!r} ({e})"
            ) from None
        return np.linspace(a, b, n)
    return np.array(float_list(LENGTH)(text))


def _parse_init(text, names):
    """--init 'name=value,...' -> {name: value} (angles given in degrees, returned in radians)."""
    init = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        if item.count("=") != 1:
            raise UsageError(f"--init entries must be name=value (e.g. 'phi=20,ka_factor=1.2'); got {item.strip()!r}")
        k, v = (x.strip() for x in item.split("="))
        if k not in names:
            raise UsageError(f"--init: {k!r} is not a fitted parameter (--params {','.join(names)})")
        if k in init:
            raise UsageError(f"--init: {k!r} given twice")
        if k in ("phi", "alpha"):
            init[k] = math.radians(check_value(f"--init {k}", v, CHECKS[k]))
        else:
            init[k] = check_value(f"--init {k}", v, positive_float())
    return init


def cmd_arching(args: argparse.Namespace) -> int:
    import jax
    from pembjax.arching.api import evaluate

    check_args(args, CHECKS)
    if not jax.config.jax_enable_x64 and not args.closed_form:
        raise UsageError(
            "--float32 needs --closed-form for 'arching' (the diffrax solve does not converge in "
            "float32; the closed form agrees with float64 to about 1e-6 relative)"
        )
    kw = {}
    if args.model.startswith("inclined"):
        if args.alpha is not None:
            kw["alpha"] = math.radians(args.alpha)
        if args.ka is not None:
            kw["ka"] = args.ka
        kw["closed_form"] = args.closed_form
    else:
        kw["K"] = args.k
    try:
        r = evaluate(args.model, args.s, args.b, args.h, math.radians(args.phi), args.gamma, args.q, **kw)
    except ValueError as e:  # a model's range check (one line; pembjax.cli prints it, exit status 2)
        raise UsageError(str(e)) from None
    out = {
        "efficacy": float(r.efficacy),
        "p_soil": float(r.p_soil),
        "p_pile": float(r.p_pile),
        "model": args.model,
        "area_ratio": float(r.area_ratio),
        "inputs": {
            "s": args.s,
            "b": args.b,
            "h": args.h,
            "phi_deg": args.phi,
            "gamma": args.gamma,
            "q": args.q,
            "k": args.k if args.model.startswith("terzaghi") else None,
        },
    }
    if args.json:
        print(atomic.dumps_json(out))
    else:
        print(f"model    {args.model}")
        print(f"E        {out['efficacy']:.10g}")
        print(f"p_soil   {out['p_soil']:.10g} Pa")
        print(f"p_pile   {out['p_pile']:.10g} Pa")
        print(f"m = b/s  {out['area_ratio']:.10g}")
    return 0


def cmd_arching_sweep(args: argparse.Namespace) -> int:
    from pembjax.arching.sweep import fig13_sweep, plot_sweep, write_sweep_csv

    check_args(args, dict({k: v for k, v in CHECKS.items() if k != "h"}, models=choice_list(_models())))
    models = args.models
    h = check_value("--h", args.h, _heights)
    spans = check_value("--clear-spans", args.clear_spans, float_list(LENGTH))
    out = pathlib.Path(check_output_tree("--out", args.out, files=("arching_sweep.csv", "arching_sweep.png")))
    try:
        data = fig13_sweep(
            h=h, clear_spans=spans, b=args.b, phi=math.radians(args.phi), gamma=args.gamma, models=tuple(models)
        )
    except ValueError as e:
        raise UsageError(str(e)) from None
    import numpy as np

    bad = [m for m in models if not np.all(np.isfinite(np.asarray(data[m])))]
    if bad:  # a NaN efficacy is a failed solve, never a result: nothing is written
        print(
            f"pembjax arching-sweep: error: model(s) {bad} returned non-finite efficacies (failed solves); "
            "nothing written",
            file=sys.stderr,
        )
        return 1

    def write(folder):
        folder = pathlib.Path(folder)
        return write_sweep_csv(folder / "arching_sweep.csv", data, models), plot_sweep(
            folder / "arching_sweep.png", data, models
        )

    _, (csv_path, png_path), written = save_outputs(out, write, "arching-sweep")
    summary = {
        "csv": str(csv_path),
        "png": str(png_path),
        "models": models,
        "clear_spans": list(map(float, data["clear_span"])),
        "n_h": int(len(data["h"])),
    }
    if args.json:
        summary["efficacy"] = {m: data[m].tolist() for m in models}
        summary["h"] = data["h"].tolist()
        print(atomic.dumps_json(summary))
    else:
        print(f"wrote {csv_path} and {png_path}")
    return 0 if written else 1


def cmd_arching_fit(args: argparse.Namespace) -> int:
    from pembjax.arching.api import evaluate
    from pembjax.arching.data import load_efficacy_csv
    import warnings

    from pembjax.arching.fit import FIT_PARAMS, FitBoundWarning, fit

    check_args(args, dict(CHECKS, params=choice_list(FIT_PARAMS[args.model])))
    names = tuple(args.params)
    init = _parse_init(args.init, names)
    data = load_efficacy_csv(args.data)  # EfficacyDataError (a UsageError) names file, line and column
    fixed = {"phi": math.radians(args.phi), "gamma": args.gamma, "q": args.q}
    if args.model.startswith("terzaghi"):
        fixed["K"] = args.k
    else:
        fixed["ka_factor"] = args.ka_factor
        if args.alpha is not None:
            fixed["alpha"] = math.radians(args.alpha)
    # the start point must be a valid input of the model at every data row (the fit itself runs unchecked)
    start = dict(fixed, **init)
    try:
        evaluate(
            args.model,
            data["s"],
            data["b"],
            data["h"],
            start["phi"],
            start["gamma"],
            start["q"],
            closed_form=True,
            n_profile=2,
            check=True,
            **(
                {"K": start.get("K", 1.0)}
                if args.model.startswith("terzaghi")
                else {"ka_factor": start.get("ka_factor", 1.0), "alpha": start.get("alpha")}
            ),
        )
    except ValueError as e:
        raise UsageError(f"{args.data}: at the start values: {e}") from None
    with warnings.catch_warnings():  # reported below as one line on stderr, with exit status 3
        warnings.simplefilter("ignore", FitBoundWarning)
        r = fit(data, args.model, names, init=init, fixed=fixed, method=args.method)
    deg = {"phi", "alpha"}
    out = {
        "model": r.model,
        "method": r.method,
        "success": r.success,
        "n_data": r.n_data,
        "values": {k: (math.degrees(v) if k in deg else v) for k, v in r.values.items()},
        "stderr": {k: (math.degrees(v) if k in deg else v) for k, v in r.stderr.items()},
        "units": {k: ("deg" if k in deg else "-") for k in r.values},
        "chi2": r.chi2,
        "chi2_reduced": r.chi2_reduced,
        "absolute_sigma": r.absolute_sigma,
        "at_bound": list(r.at_bound),
        "warnings": list(r.warnings),
        "n_steps": r.n_steps,
        "wall_s": r.wall_s,
        "compile_s": r.compile_s,
        "data_comments": data["comments"],
    }
    if args.json:
        print(atomic.dumps_json(out))
    else:
        for c in data["comments"]:
            print(f"# {c}")
        print(
            f"fit of {args.model} with {args.method}: success={r.success}, {r.n_steps} steps, "
            f"{r.wall_s:.3g} s (+ {r.compile_s:.3g} s compile), chi2_red = {r.chi2_reduced:.4g}"
        )
        for k in r.values:
            print(f"  {k:10s} = {out['values'][k]:.10g} +- {out['stderr'][k]:.3g} {out['units'][k]}")
        print(
            "  (standard errors: Gauss-Newton approximation; "
            + ("sigma_E taken as absolute)" if r.absolute_sigma else "scaled by the residual variance)")
        )
    if not r.success:
        print(
            f"pembjax arching-fit: the fit did not converge in {r.n_steps} steps (values above are where it "
            "stopped, not a result)",
            file=sys.stderr,
        )
    for w in r.warnings:
        print(f"pembjax arching-fit: warning: {w}", file=sys.stderr)
    if r.at_bound:
        return 3
    return 0 if r.success else 1


def _add_common(p, with_geometry=True):
    if with_geometry:
        p.add_argument("--s", type=float, required=True, help="pile spacing s [m]")
        p.add_argument("--b", type=float, required=True, help="pile cap width b [m]")
        p.add_argument("--h", type=float, required=True, help="embankment height h [m]")
    p.add_argument(
        "--phi",
        type=float,
        default=MACRO_FRICTION_ANGLE_DEG,
        help="friction angle phi in DEGREES (default: the study's, %(default)g)",
    )
    p.add_argument(
        "--gamma", type=float, default=UNIT_WEIGHT, help="unit weight gamma [N/m^3] (default: the study's, %(default)g)"
    )
    p.add_argument("--q", type=float, default=0.0, help="surcharge q [Pa] (default 0)")
    add_json_option(p, "print one JSON object")


def register(subparsers: argparse._SubParsersAction) -> None:
    models = _models()
    p = subparsers.add_parser(
        "arching",
        help="efficacy of one embankment by an arching model",
        description="Prints E, p_soil and p_pile (Pa) for one geometry.",
    )
    _add_common(p)
    p.add_argument("--model", choices=models, default="inclined", help="arching model")
    p.add_argument("--k", type=float, default=1.0, help="Terzaghi's earth-pressure ratio K [-] (default 1)")
    p.add_argument(
        "--alpha", type=float, default=None, help="failure-surface inclination in DEGREES (default 45 + phi/2)"
    )
    p.add_argument(
        "--ka",
        type=float,
        default=None,
        help="lateral earth-pressure coefficient ka [-] (default: Rankine's tan^2(45 - phi/2))",
    )
    p.add_argument("--closed-form", action="store_true", help="inclined models: exact solution, no ODE")
    p.set_defaults(func=cmd_arching, float32=True)  # with --closed-form only (cmd_arching refuses the ODE)

    p = subparsers.add_parser(
        "arching-sweep",
        help="E(h) curves for several clear spans (Fig. 13-style)",
        description="Writes arching_sweep.csv and arching_sweep.png to --out.",
    )
    _add_common(p, with_geometry=False)
    p.add_argument("--b", type=float, default=0.10, help="pile cap width b [m] (default 0.1)")
    p.add_argument("--clear-spans", default="0.22,0.35,0.55", help="clear spans s - b [m], comma-separated")
    p.add_argument("--h", default="0.05:1.2:116", help="heights [m]: 'start:stop:n' or a comma list")
    p.add_argument("--models", default="inclined,terzaghi", help=f"arching models, comma list from {models}")
    add_out_option(p, DEFAULT_OUT)
    p.set_defaults(func=cmd_arching_sweep)

    p = subparsers.add_parser(
        "arching-fit",
        help="least-squares fit of an arching model to efficacy data",
        description="DATA: CSV with columns s,b,h,E[,sigma_E] (SI; '#' comments). Exit "
        "status 0: converged; 1: not converged; 2: bad input; 3: a "
        "parameter ended at or outside the edge of its range (the fit "
        "is not an estimate; a warning on stderr names it).",
    )
    p.add_argument("data", help="CSV file with columns s,b,h,E[,sigma_E] (lengths [m], E [-])")
    _add_common(p, with_geometry=False)
    p.add_argument("--model", choices=models, default="inclined", help="arching model to fit")
    p.add_argument(
        "--params",
        default="phi",
        help="parameters to fit, comma list: phi, ka_factor, alpha (inclined); phi, K (Terzaghi)",
    )
    p.add_argument(
        "--init",
        default="",
        help="start values, e.g. 'phi=20,ka_factor=1.2', angles in deg "
        "(default: the values of --phi, --ka-factor, --alpha, --k)",
    )
    p.add_argument("--k", type=float, default=1.0, help="Terzaghi's K [-] when not fitted")
    p.add_argument("--ka-factor", type=float, default=1.0, help="ka multiplier [-] when not fitted")
    p.add_argument("--alpha", type=float, default=None, help="alpha in DEGREES when not fitted (default: 45 + phi/2)")
    p.add_argument(
        "--method",
        default="optimistix-lm",
        choices=["optimistix-lm", "optimistix-gn", "optax-lbfgs"],
        help="optimiser: Levenberg-Marquardt, Gauss-Newton (optimistix) or L-BFGS (optax)",
    )
    p.set_defaults(func=cmd_arching_fit)
