"""Residuals and losses of the calibration (curves mode) and the macro-mode objective.

Loss (:func:`make_residuals`, :func:`residuals_of_curves`): residuals (q_sim - q_target(eps_sim)) /
q_scale at every record point within the target's strain range (and the same for eps_v when the target has it), the target linearly
interpolated (and extrapolated near the ends) at the *simulated* strains, differentiable in eps_sim;
loss = mean of squares (:func:`loss_from_residuals`). The parameters are z = log(theta / theta_ref)
(positivity). :func:`make_value_and_grad` / :func:`make_value` jit the loss with its derivatives.

Macro mode: :func:`peak_friction_angle`, the smooth peak friction angle of eq. 4 from the curves.
"""
from __future__ import annotations

import math
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.calibrate.forward import THETA_REF, BiaxialProblem, make_forward
from pembjax.calibrate.target import Target, TargetError


def _target_rows(target: Target, confining: Sequence[float], w_v: Optional[float]):
    """The target's (eps, q, eps_v or None) per confining stress, and w_v (default 1 with eps_v, else 0)."""
    keys = list(target.curves)
    rows = []
    for s3 in confining:
        match = [k for k in keys if abs(k - s3) <= 1e-6 * s3]
        if not match:
            raise TargetError(f"the target has no curve at sigma3 = {s3:g} Pa (it has {sorted(keys)})")
        rows.append(target.curves[match[0]])
    if w_v is None:
        w_v = 1.0 if all(r[2] is not None for r in rows) else 0.0
    if w_v > 0 and any(r[2] is None for r in rows):
        raise TargetError("w_v > 0 needs a volumetric_strain column in the target")
    return rows, w_v


def residuals_of_curves(target: Target, confining: Sequence[float], curves: dict, *, w_q: float = 1.0,
                        w_v: Optional[float] = None) -> jax.Array:
    """The calibration's residuals of given curves (``eps_a``, ``q`` [Pa], ``eps_v``, each (S, R + 1) for
    the S ``confining`` stresses; numpy or traced arrays) against ``target``.

    q residuals are scaled by the target's max |q| per confining stress, eps_v residuals by the target's
    max |eps_v| (w_v > 0 needs eps_v in the target; default w_v = 1 if the target has eps_v, else 0:
    eps_v carries the ks/kn ratio that q alone barely separates from kn); record points more than half a
    record spacing outside the target's strain range get weight 0; the points near the ends (whose strain
    moves a little with kn via the consolidated height) are kept and the target is extrapolated linearly
    there, so the loss stays continuous. Order: per stress, q then eps_v.
    """
    rows, w_v = _target_rows(target, confining, w_v)
    res = []
    for k, (te, tq, tv) in enumerate(rows):
        q_scale = float(np.max(np.abs(tq))) or 1.0
        te, tq = jnp.asarray(te), jnp.asarray(tq)
        e = jnp.asarray(curves["eps_a"][k])
        es = jax.lax.stop_gradient(e)
        half = 0.5 * (es[-1] - es[0]) / max(es.shape[0] - 1, 1)
        mask = ((es >= te[0] - half) & (es <= te[-1] + half)).astype(e.dtype)
        res.append(math.sqrt(w_q) * mask * (jnp.asarray(curves["q"][k]) - _interp_lin(e, te, tq)) / q_scale)
        if w_v > 0:
            v_scale = float(np.max(np.abs(tv))) or 1e-3
            misfit = jnp.asarray(curves["eps_v"][k]) - _interp_lin(e, te, jnp.asarray(tv))
            res.append(math.sqrt(w_v) * mask * misfit / v_scale)
    return jnp.concatenate(res)


def make_residuals(problem: BiaxialProblem, target: Target, *, w_q: float = 1.0, w_v: Optional[float] = None,
                   checkpoint: bool = True, theta_ref: Sequence[float] = THETA_REF,
                   tangent_decay: Optional[float] = None) -> Callable:
    """``residuals(z) -> (r, aux)`` with theta = theta_ref exp(z); r the weighted, scaled misfits of the
    forward model's curves (:func:`residuals_of_curves`)."""
    _target_rows(target, problem.confining, w_v)          # refuse a target without these stresses now
    forward = make_forward(problem, checkpoint=checkpoint, tangent_decay=tangent_decay)
    ref = jnp.asarray(theta_ref)

    def residuals(z):
        theta = ref * jnp.exp(z)
        curves, aux = forward(theta)
        r = residuals_of_curves(target, problem.confining, curves, w_q=w_q, w_v=w_v)
        aux = dict(aux, curves=curves)
        return r, aux
    return residuals


def _interp_lin(x, xp, fp):
    """jnp.interp with linear (not constant) extrapolation beyond both ends."""
    y = jnp.interp(x, xp, fp)
    lo = fp[0] + (x - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    hi = fp[-1] + (x - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return jnp.where(x < xp[0], lo, jnp.where(x > xp[-1], hi, y))


def loss_from_residuals(r: jax.Array) -> jax.Array:
    """The loss of residuals ``r``: mean(r^2)."""
    return jnp.mean(r ** 2)


def make_value_and_grad(residuals: Callable, mode: str = "fwd") -> Callable:
    """jitted ``z -> (loss, grad, r, J or None, aux)``: mode "fwd" (jacfwd, 3 tangents, also gives J) or
    "rev" (reverse mode through the checkpointed scans)."""
    if mode == "fwd":
        def f(z):
            J, (r, aux) = jax.jacfwd(lambda z_: (lambda r_, a_: (r_, (r_, a_)))(*residuals(z_)), has_aux=True)(z)
            m = r.shape[0]
            return jnp.mean(r ** 2), 2.0 * J.T @ r / m, r, J, aux
    elif mode == "rev":
        def f(z):
            def lf(z_):
                r_, a_ = residuals(z_)
                return jnp.mean(r_ ** 2), (r_, a_)
            (L, (r, aux)), g = jax.value_and_grad(lf, has_aux=True)(z)
            return L, g, r, None, aux
    else:
        raise ValueError(f"mode must be 'fwd' or 'rev'; got {mode!r}")
    return jax.jit(f)


def make_value(residuals: Callable) -> Callable:
    """jitted ``z -> (loss, r, aux)`` (the primal only)."""
    return jax.jit(lambda z: (lambda r, a: (jnp.mean(r ** 2), r, a))(*residuals(z)))


def peak_friction_angle(curves: dict, confining: Sequence[float], temperature: float = 0.02) -> jax.Array:
    """Smooth peak friction angle [deg] per confining stress, eq. 4 at the peak of q:
    sin(phi) = q_pk / (q_pk + 2 sigma_3), q_pk a soft maximum (log-sum-exp, ``temperature`` x max q)."""
    q = curves["q"]
    s3 = jnp.asarray(confining)[:, None]
    scale = temperature * jax.lax.stop_gradient(jnp.max(q, axis=1, keepdims=True))
    qpk = scale[:, 0] * jax.scipy.special.logsumexp(q / scale, axis=1) - scale[:, 0] * jnp.log(q.shape[1])
    return jnp.degrees(jnp.arcsin(qpk / (qpk + 2 * s3[:, 0])))

