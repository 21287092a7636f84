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
"""
from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.arching.api import MODELS, evaluate

FIT_PARAMS = {
    "inclined": ("phi", "ka_factor", "alpha"),
    "inclined-projected": ("phi", "ka_factor", "alpha"),
    "terzaghi": ("phi", "K"),
    "terzaghi-classical": ("phi", "K"),
}
METHODS = ("optimistix-lm", "optimistix-gn", "optax-lbfgs")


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

    def as_dict(self):
        d = dataclasses.asdict(self)
        d["cov"] = self.cov.tolist()
        d["residuals"] = self.residuals.tolist()
        return d


def _defaults(model, fixed):
    p = dict(phi=math.radians(24.0), gamma=62e3, q=0.0)
    if model.startswith("inclined"):
        p.update(ka_factor=1.0, alpha=None)
    else:
        p.update(K=1.0)
    p.update(fixed or {})
    return p


def make_residuals(data, model="inclined", names=("phi",), fixed=None, scale=None, adjoint="reverse",
                   closed_form=False, solver_kwargs=None):
    """Return ``r(x) -> residual vector`` with ``theta = x * scale`` (a pure, jittable function)."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {sorted(MODELS)}; got {model!r}")
    bad = [n for n in names if n not in FIT_PARAMS[model]]
    if bad:
        raise ValueError(f"cannot fit {bad} for model {model!r}; choose from {FIT_PARAMS[model]}")
    base = _defaults(model, fixed)
    if "alpha" in names and base.get("alpha") is None:
        base["alpha"] = math.pi / 4 + base["phi"] / 2
    s = jnp.asarray(data["s"])
    b = jnp.asarray(data["b"])
    h = jnp.asarray(data["h"])
    E = jnp.asarray(data["E"])
    sig = jnp.ones_like(E) if data.get("sigma_E") is None else jnp.asarray(data["sigma_E"])
    scale = jnp.ones(len(names)) if scale is None else jnp.asarray(scale)
    extra = dict(solver_kwargs or {})
    if model.startswith("inclined") and not closed_form:
        extra.setdefault("adjoint", adjoint)

    def residuals(x, args=None):
        theta = x * scale
        p = dict(base)
        for i, n in enumerate(names):
            p[n] = theta[i]
        kw = dict(extra)
        if model.startswith("inclined"):
            kw.update(alpha=p["alpha"], ka_factor=p["ka_factor"], closed_form=closed_form, n_profile=2)
        else:
            kw.update(K=p["K"], n_profile=2)
        r = evaluate(model, s, b, h, p["phi"], p["gamma"], p["q"], check=False, **kw)
        return (r.efficacy - E) / sig

    return residuals


def fit(data, model="inclined", params=("phi",), init=None, fixed=None, method="optimistix-lm",
        rtol=1e-12, atol=1e-12, max_steps=200, closed_form=False) -> FitResult:
    """Least-squares fit of ``params`` of ``model`` to efficacy ``data`` (a dict as from
    :func:`pembjax.arching.data.load_efficacy_csv`).

    ``init``: starting values (dict name -> value, SI/rad; default: ``fixed`` or the study's values
    phi = 24 deg, ka_factor = 1, alpha = pi/4 + phi/2, K = 1). ``fixed``: values of the other inputs
    (``phi``, ``gamma``, ``q``, ``ka_factor``, ``alpha``, ``K``). Returns a :class:`FitResult`.
    """
    import optimistix as optx
    import optax

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    names = tuple(params)
    base = _defaults(model, fixed)
    if "alpha" in names and base.get("alpha") is None:
        base["alpha"] = math.pi / 4 + base["phi"] / 2
    init = dict(init or {})
    theta0 = np.array([float(init.get(n, base[n])) for n in names])
    if np.any(theta0 == 0):
        raise ValueError("initial values must be non-zero (parameters are scaled by them)")
    scale = jnp.asarray(theta0)
    n = len(np.asarray(data["E"]))
    absolute = data.get("sigma_E") is not None
    x0 = jnp.ones(len(names))
    if method.startswith("optimistix"):
        res_fn = make_residuals(data, model, names, fixed, scale, adjoint="forward", closed_form=closed_form)
        solver = (optx.LevenbergMarquardt(rtol=rtol, atol=atol) if method == "optimistix-lm"
                  else optx.GaussNewton(rtol=rtol, atol=atol))
        @jax.jit
        def run(x):
            sol = optx.least_squares(res_fn, solver, x, max_steps=max_steps, throw=False)
            return sol.value, sol.stats["num_steps"], sol.result == optx.RESULTS.successful

        tc = time.perf_counter()
        run = run.lower(x0).compile()
        compile_s = time.perf_counter() - tc
        t0 = time.perf_counter()
        x, n_steps, success = run(x0)
        n_steps, success = int(n_steps), bool(success)
    else:
        res_fn = make_residuals(data, model, names, fixed, scale, adjoint="reverse", closed_form=closed_form)

        def loss(x):
            r = res_fn(x)
            return 0.5 * jnp.sum(r * r)

        opt = optax.lbfgs()
        vg = optax.value_and_grad_from_state(loss)

        @jax.jit
        def run(x):
            def step(carry):
                x, state, k, _ = carry
                v, g = vg(x, state=state)
                upd, state = opt.update(g, state, x, value=v, grad=g, value_fn=loss)
                x = optax.apply_updates(x, upd)
                return x, state, k + 1, jnp.max(jnp.abs(g))

            def cont(carry):
                x, state, k, gmax = carry
                return (k < max_steps) & (gmax > atol)

            init_carry = (x, opt.init(x), jnp.asarray(0), jnp.asarray(jnp.inf))
            return jax.lax.while_loop(cont, step, init_carry)

        tc = time.perf_counter()
        run = run.lower(x0).compile()
        compile_s = time.perf_counter() - tc
        t0 = time.perf_counter()
        x, _, k, gmax = run(x0)
        n_steps = int(k)
        success = bool(gmax <= atol) and bool(jnp.all(jnp.isfinite(x)))
    x = jax.block_until_ready(x)
    wall = time.perf_counter() - t0
    # Gauss-Newton covariance in physical units: J = dr/dtheta = (dr/dx) / scale
    res_fwd = make_residuals(data, model, names, fixed, scale, adjoint="forward", closed_form=closed_form)
    r = np.asarray(res_fwd(x))
    Jx = np.asarray(jax.jacfwd(res_fwd)(x))
    J = Jx / np.asarray(scale)[None, :]
    rss = float(r @ r)
    dof = max(n - len(names), 1)
    s2 = 1.0 if absolute else rss / dof
    cov = s2 * np.linalg.inv(J.T @ J)
    theta = np.asarray(x) * np.asarray(scale)
    success = success and bool(np.all(np.isfinite(r)))
    return FitResult(model=model, method=method, names=names,
                     values={nm: float(v) for nm, v in zip(names, theta)},
                     stderr={nm: float(math.sqrt(cov[i, i])) for i, nm in enumerate(names)},
                     cov=cov, chi2=rss, chi2_reduced=rss / dof, n_data=n, n_steps=n_steps, success=success,
                     wall_s=wall, compile_s=compile_s, absolute_sigma=absolute, residuals=r)
