"""Residuals and losses of the calibration (curves mode) and the macro-mode objective.

Loss (:func:`make_residuals`, :func:`residuals_of_curves`): residuals (q_sim - q_target(eps_sim)) /
q_scale at every record point within the target's strain range (and the same for eps_v when the target has it), the
target linearly interpolated (and extrapolated near the ends) at the *simulated* strains, differentiable in eps_sim;
loss = mean of squares (:func:`loss_from_residuals`). The parameters are z = log(theta / theta_ref)
(positivity). :func:`make_value_and_grad` / :func:`make_value` jit the loss with its derivatives.

Whitened loss (generalised least squares, :func:`grid_residuals`, :func:`packing_whitening`): the model's
curves interpolated at the target's own strain points, weighted by the inverse covariance of the
packing-to-packing scatter (estimated from replicate curves, shrunk towards its diagonal): at 200 mm,
where the packings rather than the model decide the fit, it narrows the fitted kn and ks but not mu
(benchmarks/calibration.md, "Second pass"). ``make_residuals(..., whiten=W)`` uses it.

Macro mode: :func:`peak_friction_angle`, the smooth peak friction angle of eq. 4 from the curves.
"""

from __future__ import annotations

import math
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.calibrate.forward import BiaxialProblem, make_forward
from pembjax.calibrate.options import THETA_REF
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


def residuals_of_curves(
    target: Target, confining: Sequence[float], curves: dict, *, w_q: float = 1.0, w_v: Optional[float] = None
) -> jax.Array:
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


def grid_residuals(
    target: Target,
    confining: Sequence[float],
    curves: dict,
    window: float,
    *,
    w_q: float = 1.0,
    w_v: float = 0.0,
    peak_window: float = 0.0,
    w_peak: float = 1.0,
) -> jax.Array:
    """Residuals at the target's own strain points 0 < eps_t <= ``window``: (q(eps_t) - q_t) / q_scale (and
    (eps_v(eps_t) - eps_v,t) / v_scale when w_v > 0), the curves (``eps_a``, ``q``, ``eps_v`` (S, R + 1),
    numpy or traced) interpolated linearly at eps_t (differentiably, also in their strains); scales as in
    :func:`residuals_of_curves`. The points are fixed, so that replicate curves give residual vectors of
    one length and meaning (:func:`packing_whitening`). With ``peak_window`` > 0, one more residual per
    stress: the peak, (max q(eps_t) - max q_t) / q_scale over the target's points in (0, ``peak_window``]
    (the same statistic of model and target on the same points; the curves must reach ``peak_window``),
    weight ``w_peak`` (its packing scatter and effect on the fit at 200 mm: benchmarks/calibration.md,
    "Third pass"). Order: per stress, q then eps_v; then the peaks."""
    rows, w_v = _target_rows(target, confining, w_v)
    res = []
    for k, ((te, tq, tv), sel) in enumerate(zip(rows, _grid_points(rows, confining, window))):
        te = np.asarray(te)
        x = jnp.asarray(te[sel])
        e = jnp.asarray(curves["eps_a"][k])
        q_scale = float(np.max(np.abs(tq))) or 1.0
        res.append(math.sqrt(w_q) * (_interp_lin(x, e, jnp.asarray(curves["q"][k])) - np.asarray(tq)[sel]) / q_scale)
        if w_v > 0:
            v_scale = float(np.max(np.abs(tv))) or 1e-3
            res.append(
                math.sqrt(w_v) * (_interp_lin(x, e, jnp.asarray(curves["eps_v"][k])) - np.asarray(tv)[sel]) / v_scale
            )
    if peak_window > 0:
        pk = []
        for k, ((te, tq, _), sel) in enumerate(zip(rows, _grid_points(rows, confining, peak_window))):
            x = jnp.asarray(np.asarray(te)[sel])
            q_scale = float(np.max(np.abs(tq))) or 1.0
            qm = jnp.max(_interp_lin(x, jnp.asarray(curves["eps_a"][k]), jnp.asarray(curves["q"][k])))
            pk.append((qm - float(np.max(np.asarray(tq)[sel]))) / q_scale)
        res.append(math.sqrt(w_peak) * jnp.stack(pk))
    return jnp.concatenate(res)


def packing_whitening(
    target: Target,
    confining: Sequence[float],
    replicates: Sequence[dict],
    window: float,
    *,
    w_q: float = 1.0,
    w_v: float = 0.0,
    shrinkage: float = 0.5,
    peak_window: float = 0.0,
) -> np.ndarray:
    """The whitening matrix W (m, m) of :func:`grid_residuals` from ``replicates``: curves of the same test
    on other packings (dicts with ``eps_a``, ``q``, ``eps_v`` (S, R + 1), e.g. the production biaxial test
    on seeds neither the model nor the target uses). C = the covariance of their residual vectors, shrunk
    towards its diagonal, C_s = (1 - shrinkage) C + shrinkage diag(C) (diagonal floored at 1 % of its
    median, so points without scatter keep a finite weight); W = L^T with L L^T = C_s^-1, so that
    mean((W r)^2) is the generalised least-squares loss (about 1 for a residual at the packings' scatter).
    Needs at least 3 replicates (benchmarks/calibration.md, "Second pass": with nine at 200 mm the fitted
    kn scatters 2-4x less than with the unweighted loss and ks up to a third less, mu about as much)."""
    if len(replicates) < 3:
        raise ValueError(f"packing_whitening needs at least 3 replicate curves; got {len(replicates)}")
    if not 0 <= shrinkage <= 1:
        raise ValueError(f"shrinkage must be in [0, 1]; got {shrinkage}")
    R = np.array(
        [
            np.asarray(grid_residuals(target, confining, c, window, w_q=w_q, w_v=w_v, peak_window=peak_window))
            for c in replicates
        ]
    )
    return whitening_of_residuals(R, shrinkage)


def whitening_of_residuals(R: np.ndarray, shrinkage: float = 0.5) -> np.ndarray:
    """The whitening matrix of :func:`packing_whitening` from residual vectors ``R`` (n, m) of n replicates:
    W = L^T, L L^T = C_s^-1, C_s = (1 - shrinkage) C + shrinkage diag(C) with C their covariance and its
    diagonal floored at 1 % of its median (shrinkage 1: W = diag(1 / std))."""
    C = np.atleast_2d(np.cov(np.asarray(R, float).T))
    d = np.diag(C).copy()
    pos = d[d > 0]
    d = np.maximum(d, 1e-2 * (np.median(pos) if pos.size else 1.0))
    Cs = (1 - shrinkage) * (C - np.diag(np.diag(C))) + np.diag(d)
    return np.linalg.cholesky(np.linalg.inv(Cs)).T


def make_residuals(
    problem: BiaxialProblem,
    target: Target,
    *,
    w_q: float = 1.0,
    w_v: Optional[float] = None,
    checkpoint: bool = True,
    theta_ref: Sequence[float] = THETA_REF,
    tangent_decay: Optional[float] = None,
    whiten: Optional[np.ndarray] = None,
    window: Optional[float] = None,
    peak_window: float = 0.0,
    devices: Optional[Sequence] = None,
) -> Callable:
    """``residuals(z) -> (r, aux)`` with theta = theta_ref exp(z); r the weighted, scaled misfits of the
    forward model's curves (:func:`residuals_of_curves`), or with ``whiten`` (:func:`packing_whitening`,
    built with the same ``window``, default the problem's axial strain, w_q, w_v and ``peak_window``; w_v
    default 0 here) the whitened misfits W @ :func:`grid_residuals` (with the peak residuals when
    ``peak_window`` > 0, which must not exceed the problem's axial strain). ``devices``: split the batch
    over them (:func:`pembjax.calibrate.forward.make_forward`)."""
    if whiten is not None and w_v is None:
        w_v = 0.0
    _target_rows(target, problem.confining, w_v)  # refuse a target without these stresses now
    forward = make_forward(problem, checkpoint=checkpoint, tangent_decay=tangent_decay, devices=devices)
    ref = jnp.asarray(theta_ref)
    win = problem.axial_strain if window is None else float(window)
    if whiten is not None:
        W = np.asarray(whiten, float)
        rows, w_v = _target_rows(target, problem.confining, w_v)
        if peak_window < 0 or peak_window > problem.axial_strain * (1 + 1e-9):
            raise ValueError(
                f"peak_window must be in [0, the problem's axial strain {problem.axial_strain:g}]; got {peak_window}"
            )
        m = sum(int(sel.sum()) for sel in _grid_points(rows, problem.confining, win)) * (2 if w_v > 0 else 1)
        m += len(rows) if peak_window > 0 else 0
        if W.shape != (m, m):
            raise ValueError(f"whiten must be ({m}, {m}) for this target, window and w_v; got {W.shape}")
        W = jnp.asarray(W)

    def residuals(z):
        theta = ref * jnp.exp(z)
        curves, aux = forward(theta)
        if whiten is None:
            r = residuals_of_curves(target, problem.confining, curves, w_q=w_q, w_v=w_v)
        else:
            r = W @ grid_residuals(target, problem.confining, curves, win, w_q=w_q, w_v=w_v, peak_window=peak_window)
        aux = dict(aux, curves=curves)
        return r, aux

    return residuals


def _grid_points(rows, confining, window):
    """Per stress, the mask of the target's strain points in (0, ``window``] (:func:`grid_residuals`)."""
    masks = []
    for k, (te, _, _) in enumerate(rows):
        te = np.asarray(te)
        sel = (te > 0) & (te <= window * (1 + 1e-9))
        if not np.any(sel):
            raise TargetError(f"the target has no strain point in (0, {window:g}] at sigma3 = {confining[k]:g} Pa")
        masks.append(sel)
    return masks


def _interp_lin(x, xp, fp):
    """jnp.interp with linear (not constant) extrapolation beyond both ends."""
    y = jnp.interp(x, xp, fp)
    lo = fp[0] + (x - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    hi = fp[-1] + (x - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return jnp.where(x < xp[0], lo, jnp.where(x > xp[-1], hi, y))


def loss_from_residuals(r: jax.Array) -> jax.Array:
    """The loss of residuals ``r``: mean(r^2)."""
    return jnp.mean(r**2)


def make_value_and_grad(residuals: Callable, mode: str = "fwd") -> Callable:
    """jitted ``z -> (loss, grad, r, J or None, aux)``: mode "fwd" (jacfwd, 3 tangents, also gives J) or
    "rev" (reverse mode through the checkpointed scans)."""
    if mode == "fwd":

        def f(z):
            J, (r, aux) = jax.jacfwd(lambda z_: (lambda r_, a_: (r_, (r_, a_)))(*residuals(z_)), has_aux=True)(z)
            m = r.shape[0]
            return jnp.mean(r**2), 2.0 * J.T @ r / m, r, J, aux
    elif mode == "rev":

        def f(z):
            def lf(z_):
                r_, a_ = residuals(z_)
                return jnp.mean(r_**2), (r_, a_)

            (L, (r, aux)), g = jax.value_and_grad(lf, has_aux=True)(z)
            return L, g, r, None, aux
    else:
        raise ValueError(f"mode must be 'fwd' or 'rev'; got {mode!r}")
    return jax.jit(f)


def make_value(residuals: Callable) -> Callable:
    """jitted ``z -> (loss, r, aux)`` (the primal only)."""
    return jax.jit(lambda z: (lambda r, a: (jnp.mean(r**2), r, a))(*residuals(z)))


def peak_friction_angle(curves: dict, confining: Sequence[float], temperature: float = 0.02) -> jax.Array:
    """Smooth peak friction angle [deg] per confining stress, eq. 4 at the peak of q:
    sin(phi) = q_pk / (q_pk + 2 sigma_3), q_pk a soft maximum (log-sum-exp, ``temperature`` x max q)."""
    q = curves["q"]
    s3 = jnp.asarray(confining)[:, None]
    scale = temperature * jax.lax.stop_gradient(jnp.max(q, axis=1, keepdims=True))
    qpk = scale[:, 0] * jax.scipy.special.logsumexp(q / scale, axis=1) - scale[:, 0] * jnp.log(q.shape[1])
    return jnp.degrees(jnp.arcsin(qpk / (qpk + 2 * s3[:, 0])))
