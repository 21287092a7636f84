"""Least-squares fitting of arching-model parameters to efficacy data (gradients through diffrax).

Fit any of ``phi`` (rad), ``ka_factor`` (multiplier of ka), ``alpha`` (rad) for the inclined models, or
``K`` (and ``phi``) for Terzaghi's, to data ``(s, b, h, E[, sigma_E])`` (see :mod:`pembjax.arching.data`).
The residuals are ``r_i = (E_model(s_i, b_i, h_i; theta) - E_i) / sigma_i`` (``sigma_i = 1`` without
``sigma_E``). Parameters are optimised in scaled form ``theta = x * theta_init`` so all unknowns are O(1).

Two optimisers, on the same residuals:

* ``method="optimistix-lm"`` (default) / ``"optimistix-gn"``: optimistix's Levenberg-Marquardt /
  Gauss-Newton, Jacobian by forward mode (``diffrax.ForwardMode``; one JVP per parameter);
* ``method="optax-lbfgs"``: optax's L-BFGS with zoom line search on ``0.5 |r|^2``, gradient by reverse
  mode (``diffrax.RecursiveCheckpointAdjoint``).

Standard errors come from the Gauss-Newton approximation of the covariance at the optimum,
``C = s2 (J^T J)^-1`` with ``J = d r / d theta``. With ``sigma_E`` given the sigmas are taken as absolute
(``s2 = 1``); without, ``s2 = RSS / (N - p)`` (the residual variance). ``chi2_reduced = RSS / (N - p)``
is reported either way. SI units; the inclined model is solved with diffrax (set ``closed_form=True`` to
fit with the exact solution instead).

The optimisation is unconstrained, so a fit can end at (or beyond) the edge of a parameter's range, e.g.
phi -> 0 when the data ask for more arching than the model can give inside its range. Such a result is
not an estimate: :func:`fit` then lists the parameters in ``FitResult.at_bound``, explains them in
``FitResult.warnings`` and issues a :class:`FitBoundWarning` (the CLI exits with status 3). The ranges are
those of :mod:`pembjax.arching.validate` (:func:`parameter_range`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from typing import TYPE_CHECKING, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.arching.api import MODELS, evaluate
from pembjax.study import MACRO_FRICTION_ANGLE_DEG, UNIT_WEIGHT

if TYPE_CHECKING:
    from jax.typing import ArrayLike

FIT_PARAMS = {
    "inclined": ("phi", "ka_factor", "alpha"),
    "inclined-projected": ("phi", "ka_factor", "alpha"),
    "terzaghi": ("phi", "K"),
    "terzaghi-classical": ("phi", "K"),
}
METHODS = ("optimistix-lm", "optimistix-gn", "optax-lbfgs")
# a fitted value closer to an edge of its range than this fraction of the range (or of the start value,
# for ranges open to infinity) counts as "at the bound"
BOUND_RTOL = 1e-3


class FitBoundWarning(UserWarning):
    """A fitted parameter ended at or outside the edge of its admissible range."""


@dataclasses.dataclass
class FitResult:
    """Fitted values and Gauss-Newton standard errors (SI; angles in rad)."""

    model: str
    method: str
    names: tuple
    values: dict
    stderr: dict
    cov: np.ndarray
    chi2: float
    chi2_reduced: float
    n_data: int
    n_steps: int
    success: bool
    wall_s: float  # optimiser run time after compilation
    compile_s: float
    absolute_sigma: bool
    residuals: np.ndarray
    at_bound: tuple = ()  # names of the parameters that ended at or outside their range
    warnings: tuple = ()  # one line per such parameter (units: deg for angles)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["cov"] = self.cov.tolist()
        d["residuals"] = self.residuals.tolist()
        return d


def _defaults(model, fixed):
    p = dict(phi=math.radians(MACRO_FRICTION_ANGLE_DEG), gamma=UNIT_WEIGHT, q=0.0)
    if model.startswith("inclined"):
        p.update(ka_factor=1.0, alpha=None)
    else:
        p.update(K=1.0)
    p.update(fixed or {})
    return p


def _check_names(model, names):
    if model not in MODELS:
        raise ValueError(f"model must be one of {sorted(MODELS)}; got {model!r}")
    bad = [n for n in names if n not in FIT_PARAMS[model]]
    if bad:
        raise ValueError(f"cannot fit {bad} for model {model!r}; choose from {FIT_PARAMS[model]}")
    if len(set(names)) != len(names):
        raise ValueError(f"each parameter may be fitted once; got {list(names)}")
    if not names:
        raise ValueError(f"give at least one parameter to fit from {FIT_PARAMS[model]}")


def _base(model, names, fixed):
    base = _defaults(model, fixed)
    if "alpha" in names and base.get("alpha") is None:
        base["alpha"] = math.pi / 4 + base["phi"] / 2
    return {k: (None if v is None else float(v)) for k, v in base.items()}


def parameter_range(model: str, name: str, fixed: dict | None = None) -> tuple[float, float]:
    """Open interval ``(lo, hi)`` of admissible values of ``name`` (rad for angles) for ``model``.

    phi: (0, 30 deg) for the inclined models with the default alpha = pi/4 + phi/2 (a1 > 0), else
    (0, 90 deg); alpha: (0, pi/2 - phi); ka_factor and K: (0, inf).
    """
    p = _defaults(model, fixed)
    if name == "phi":
        alpha_free = model.startswith("inclined") and (p.get("alpha") is None)
        return (0.0, math.pi / 6 if alpha_free else math.pi / 2)
    if name == "alpha":
        return (0.0, math.pi / 2 - float(p["phi"]))
    if name in ("ka_factor", "K"):
        return (0.0, math.inf)
    raise ValueError(f"unknown parameter {name!r}")


def _bound_check(model, names, values, theta0, fixed):
    """Names at or outside their range, and a message for each."""
    at, msgs = [], []
    for i, n in enumerate(names):
        v = float(values[n])
        fx = dict(fixed or {})
        if n == "alpha" and "phi" in names:
            fx["phi"] = values["phi"]
        if n == "phi" and "alpha" in names:
            fx["alpha"] = values["alpha"]
        lo, hi = parameter_range(model, n, fx)
        tol = BOUND_RTOL * ((hi - lo) if math.isfinite(hi) else abs(float(theta0[i])))
        deg = n in ("phi", "alpha")
        f = (lambda x: f"{math.degrees(x):.4g} deg") if deg else (lambda x: f"{x:.4g}")
        rng = f"({f(lo)}, {f(hi) if math.isfinite(hi) else 'inf'})"
        if not math.isfinite(v) or v <= lo or v >= hi:
            at.append(n)
            msgs.append(f"{n} = {f(v)} is outside its range {rng}: the fit is not an estimate")
        elif v - lo < tol or hi - v < tol:
            at.append(n)
            side = "lower" if v - lo < tol else "upper"
            msgs.append(
                f"{n} = {f(v)} ended at the {side} bound of its range {rng}: the model cannot fit "
                f"these data inside its range; the value and its standard error are not an estimate"
            )
    return tuple(at), tuple(msgs)


def _residual_fn(model, names, base_items, adjoint, closed_form):
    """Pure residual function r(x, args), args = (scale, s, b, h, E, sigma): theta = x * scale."""
    base = dict(base_items)

    def residuals(x, args):
        scale, s, b, h, E, sig = args
        theta = x * scale
        p = dict(base)
        for i, n in enumerate(names):
            p[n] = theta[i]
        if model.startswith("inclined"):
            kw = dict(alpha=p["alpha"], ka_factor=p["ka_factor"], closed_form=closed_form, n_profile=2)
            if not closed_form:
                kw["adjoint"] = adjoint
        else:
            kw = dict(K=p["K"], n_profile=2)
        r = evaluate(model, s, b, h, p["phi"], p["gamma"], p["q"], check=False, **kw)
        return (r.efficacy - E) / sig

    return residuals


def make_residuals(
    data: dict,
    model: str = "inclined",
    names: Sequence[str] = ("phi",),
    fixed: dict | None = None,
    scale: ArrayLike | None = None,
    adjoint: str = "reverse",
    closed_form: bool = False,
) -> Callable:
    """Return ``r(x) -> residual vector`` with ``theta = x * scale`` (a pure, jittable function)."""
    names = tuple(names)
    _check_names(model, names)
    base = _base(model, names, fixed)
    fn = _residual_fn(model, names, tuple(sorted(base.items())), adjoint, closed_form)
    args = _data_args(data, names, scale)
    return lambda x, _=None: fn(x, args)


def _data_args(data, names, scale):
    E = jnp.asarray(data["E"])
    sig = jnp.ones_like(E) if data.get("sigma_E") is None else jnp.asarray(data["sigma_E"])
    scale = jnp.ones(len(names)) if scale is None else jnp.asarray(scale)
    return (scale, jnp.asarray(data["s"]), jnp.asarray(data["b"]), jnp.asarray(data["h"]), E, sig)


@functools.lru_cache(maxsize=32)
def _runner(model, names, base_items, closed_form, method, rtol, atol, max_steps):
    """Compiled optimiser + Jacobian for one static configuration (data are runtime arguments, so
    repeated fits of same-sized data sets reuse the compilation)."""
    import optimistix as optx
    import optax

    res_fwd = _residual_fn(model, names, base_items, "forward", closed_form)
    jac = jax.jit(lambda x, args: (res_fwd(x, args), jax.jacfwd(res_fwd)(x, args)))
    if method.startswith("optimistix"):
        solver = (
            optx.LevenbergMarquardt(rtol=rtol, atol=atol)
            if method == "optimistix-lm"
            else optx.GaussNewton(rtol=rtol, atol=atol)
        )

        @jax.jit
        def run(x, args):
            sol = optx.least_squares(res_fwd, solver, x, args=args, max_steps=max_steps, throw=False)
            return sol.value, sol.stats["num_steps"], sol.result == optx.RESULTS.successful

        return run, jac
    res_rev = _residual_fn(model, names, base_items, "reverse", closed_form)
    opt = optax.lbfgs()

    @jax.jit
    def run(x, args):
        def loss(y):
            r = res_rev(y, args)
            return 0.5 * jnp.sum(r * r)

        vg = optax.value_and_grad_from_state(loss)

        def step(carry):
            x, state, k, _ = carry
            v, g = vg(x, state=state)
            upd, state = opt.update(g, state, x, value=v, grad=g, value_fn=loss)
            return optax.apply_updates(x, upd), state, k + 1, jnp.max(jnp.abs(g))

        def cont(carry):
            return (carry[2] < max_steps) & (carry[3] > atol)

        x, _, k, gmax = jax.lax.while_loop(cont, step, (x, opt.init(x), jnp.asarray(0), jnp.asarray(jnp.inf)))
        return x, k, (gmax <= atol) & jnp.all(jnp.isfinite(x))

    return run, jac


def fit(
    data: dict,
    model: str = "inclined",
    params: Sequence[str] = ("phi",),
    init: dict | None = None,
    fixed: dict | None = None,
    method: str = "optimistix-lm",
    rtol: float = 1e-8,
    atol: float = 1e-8,
    max_steps: int = 200,
    closed_form: bool = False,
) -> FitResult:
    """Least-squares fit of ``params`` of ``model`` to efficacy ``data`` (a dict as from
    :func:`pembjax.arching.data.load_efficacy_csv`).

    ``init``: starting values (dict name -> value, SI/rad; default: ``fixed`` or the study's values
    phi = 24 deg, ka_factor = 1, alpha = pi/4 + phi/2, K = 1). ``fixed``: values of the other inputs
    (``phi``, ``gamma``, ``q``, ``ka_factor``, ``alpha``, ``K``). ``rtol``/``atol``: optimistix's
    convergence tolerances on the scaled parameters (for L-BFGS, ``atol`` bounds the max gradient).
    Returns a :class:`FitResult`; ``wall_s`` is the optimiser time after compilation.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    names = tuple(params)
    _check_names(model, names)
    base = _base(model, names, fixed)
    init = dict(init or {})
    extra = sorted(set(init) - set(names))
    if extra:
        raise ValueError(f"init has start values for {extra}, which are not fitted (params = {list(names)})")
    theta0 = np.array([float(init.get(n, base[n])) for n in names])
    if np.any(theta0 == 0) or not np.all(np.isfinite(theta0)):
        raise ValueError(
            "initial values must be finite and non-zero (parameters are scaled by them); got "
            + ", ".join(f"{n} = {v!r}" for n, v in zip(names, theta0))
        )
    args = _data_args(data, names, theta0)
    n = int(args[4].shape[0])
    absolute = data.get("sigma_E") is not None
    x0 = jnp.ones(len(names))
    tc = time.perf_counter()
    run, jac = _runner(
        model, names, tuple(sorted(base.items())), bool(closed_form), method, float(rtol), float(atol), int(max_steps)
    )
    run = run.lower(x0, args).compile()
    compile_s = time.perf_counter() - tc
    t0 = time.perf_counter()
    x, n_steps, success = jax.block_until_ready(run(x0, args))
    wall = time.perf_counter() - t0
    n_steps, success = int(n_steps), bool(success)
    # Gauss-Newton covariance in physical units: J = dr/dtheta = (dr/dx) / scale
    r, Jx = jac(x, args)
    r, Jx = np.asarray(r), np.asarray(Jx)
    J = Jx / theta0[None, :]
    rss = float(r @ r)
    dof = max(n - len(names), 1)
    s2 = 1.0 if absolute else rss / dof
    finite = bool(np.all(np.isfinite(r)) and np.all(np.isfinite(J)))
    cov = s2 * np.linalg.pinv(J.T @ J) if finite else np.full((len(names),) * 2, np.nan)
    theta = np.asarray(x) * theta0
    # first-order optimality |J^T r| <= 1e-7 |J| |r| also counts as converged: optimistix's LM can keep
    # rejecting steps at an optimum of a noisy problem until max_steps without reporting success
    stationary = finite and bool(
        np.linalg.norm(Jx.T @ r) <= 1e-7 * np.linalg.norm(Jx) * max(np.linalg.norm(r), 1e-300) or rss < 1e-24
    )
    success = finite and (success or stationary)
    values = {nm: float(v) for nm, v in zip(names, theta)}
    at_bound, msgs = _bound_check(model, names, values, theta0, fixed)
    for m in msgs:
        warnings.warn(m, FitBoundWarning, stacklevel=2)
    return FitResult(
        model=model,
        method=method,
        names=names,
        values=values,
        at_bound=at_bound,
        warnings=msgs,
        stderr={nm: float(math.sqrt(cov[i, i])) for i, nm in enumerate(names)},
        cov=cov,
        chi2=rss,
        chi2_reduced=rss / dof,
        n_data=n,
        n_steps=n_steps,
        success=success,
        wall_s=wall,
        compile_s=compile_s,
        absolute_sigma=absolute,
        residuals=r,
    )
