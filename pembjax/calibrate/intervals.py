"""Confidence intervals of a calibration whose noise is the packings' scatter (numpy only).

At the study's size the fitted (kn, ks, mu) scatter from one draw of packings to the next far more than a
Gauss-Newton standard error of the residuals says (benchmarks/calibration.md): the residuals of one fit
are not independent noise, they are the smooth, correlated difference between *these* packings' mean
curve and the target's. The interval here is a sandwich estimate over packings instead.

The fit minimises |r(z)|^2 with r = mean over the P model packings of r_k(z) (each packing's residual
vector against the target; z = log theta). Linearised at the fit, a change of the residuals dr moves the
estimate by dz = -A dr, A = (J^T J)^-1 J^T. The packings enter twice: the model's mean over P packings, and
the target's mean over its own n_t samples (a laboratory's specimens; in-silico, the packings the target
was made from). Both are means of independent draws of the same packing scatter, so

    Cov(z_hat) = (1/P + 1/n_t) * Cov_k(A r_k),

where Cov_k(A r_k) is the covariance of the projected residuals of single packings, estimated from the
model's packings and any replicate packings run at the fit (n >= 3; n - 1 degrees of freedom). The 95 %
interval is z_hat +- t_{0.975, n-1} * se (Student's t: the covariance is itself estimated from few
packings), exp() back to theta. This assumes the target's samples scatter as the model's packings do
(true in silico; for a laboratory, an assumption the result states), the fit to be at the minimum of the
mean residuals, and the loss to be locally linear over the interval; :func:`sandwich` checks none of
these, the coverage benchmark (benchmarks/calibration.md) measures how well they hold.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def t975(dof: int) -> float:
    """Student's t quantile of 0.975 for ``dof`` >= 1 degrees of freedom (scipy.stats)."""
    if int(dof) < 1:
        raise ValueError(f"dof must be >= 1; got {dof!r}")
    from scipy.stats import t

    return float(t.ppf(0.975, int(dof)))


def _target_part(C: np.ndarray, n_target: float, target_cov, target_rows) -> np.ndarray:
    """The target's share of the residuals' covariance (m, m): the packing scatter C / n_target on the
    rows whose target has no uncertainty of its own, and ``target_cov`` (the laboratory's, in residual
    units) on the rows ``target_rows`` that have one."""
    w = np.ones(C.shape[0]) if target_rows is None else 1.0 - np.asarray(target_rows, float)
    part = np.zeros_like(C) if math.isinf(n_target) else np.outer(w, w) * C / n_target
    return part if target_cov is None else part + np.asarray(target_cov, float)


def sandwich(
    J: np.ndarray,
    R: np.ndarray,
    *,
    n_model: int,
    n_target: float,
    free: Sequence[bool] | None = None,
    target_cov: np.ndarray | None = None,
    target_rows: Sequence[bool] | None = None,
) -> dict:
    """The packing-scatter covariance of a least-squares fit (see the module).

    J (m, p): the Jacobian of the mean residuals at the fit (columns of fixed parameters are ignored);
    R (n, m): residual vectors of n >= 3 single packings at the fit (the model's and replicates');
    n_model: packings averaged in the model; n_target: samples averaged in the target (> 0; ``inf`` for a
    noise-free target). Returns ``cov`` (p, p), ``se`` (p,), ``dof`` (n - 1), ``t`` (the 0.975 quantile)
    and ``half_width`` (p,) = t * se, all in the parameters' units of J (log theta here); fixed
    parameters get 0. ``target_cov`` (m, m) with ``target_rows`` (m,) bool: a target whose values on
    those rows carry their own uncertainty (a laboratory's sd, in residual units): there it replaces the
    packing scatter / n_target (Cov = A (C / n_model + T) A^T, T as :func:`_target_part`).
    """
    J = np.asarray(J, float)
    R = np.asarray(R, float)
    if R.ndim != 2 or R.shape[1] != J.shape[0]:
        raise ValueError(f"R must be (n, {J.shape[0]}); got {R.shape}")
    n = R.shape[0]
    if n < 3:
        raise ValueError(f"the sandwich needs residuals of at least 3 packings; got {n}")
    if not n_model >= 1 or not n_target > 0:
        raise ValueError(f"n_model must be >= 1 and n_target > 0; got {n_model}, {n_target}")
    p = J.shape[1]
    idx = np.flatnonzero(np.ones(p, bool) if free is None else np.asarray(free, bool))
    Jf = J[:, idx]
    A = np.linalg.pinv(Jf.T @ Jf) @ Jf.T  # (q, m)
    D = (R - R.mean(axis=0)) @ A.T  # (n, q): projected single-packing deviations
    C1 = D.T @ D / (n - 1)
    cov = np.zeros((p, p))
    if target_cov is None:
        scale = 1.0 / n_model + (0.0 if math.isinf(n_target) else 1.0 / n_target)
        cov[np.ix_(idx, idx)] = scale * C1
    else:
        C = (R - R.mean(axis=0)).T @ (R - R.mean(axis=0)) / (n - 1)
        cov[np.ix_(idx, idx)] = A @ (C / n_model + _target_part(C, n_target, target_cov, target_rows)) @ A.T
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    t = t975(n - 1)
    return dict(cov=cov, se=se, dof=n - 1, t=t, half_width=t * se)


def noise_loss(
    R: np.ndarray,
    *,
    n_model: int,
    n_target: float,
    target_cov: np.ndarray | None = None,
    target_rows: Sequence[bool] | None = None,
) -> float:
    """The mean-square residual that the packings' scatter alone leaves at a perfect model: the expected
    loss mean(r^2) of (mean of n_model packings) - (mean of n_target samples) from the single-packing
    residuals R (n, m). A fitted loss far above it says the model does not reach the target (lack of fit)."""
    R = np.asarray(R, float)
    var = R.var(axis=0, ddof=1)
    if target_cov is not None:
        C = np.diag(var)
        return float(np.mean(var / n_model + np.diag(_target_part(C, n_target, target_cov, target_rows))))
    scale = 1.0 / n_model + (0.0 if math.isinf(n_target) else 1.0 / n_target)
    return float(scale * var.mean())


def log_interval(z: np.ndarray, half_width: np.ndarray, theta_ref: np.ndarray) -> np.ndarray:
    """[lo, hi] (p, 2) of theta = theta_ref * exp(z +- half_width)."""
    z = np.asarray(z, float)
    h = np.asarray(half_width, float)
    return np.stack([theta_ref * np.exp(z - h), theta_ref * np.exp(z + h)], axis=1)
