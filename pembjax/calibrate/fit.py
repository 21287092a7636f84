"""Fitting (kn, ks, mu) to biaxial curves: :func:`calibrate` (curves mode) and :func:`fit_friction_angle`
(macro mode, mu only).

Parameters are z = log(theta / theta_ref) (positivity). Optimisers: ``"lm"`` (Levenberg-Marquardt,
:func:`pembjax.calibrate.optim.levenberg_marquardt`, on the forward-mode Jacobian of the residuals, 3
tangents), ``"adam"`` and ``"lbfgs"`` (optax, gradient clipping by global norm, L-BFGS with a host-side
Armijo backtracking). After the fit the Gauss-Newton covariance s^2 (J^T J)^-1 gives standard errors in
log space (:func:`pembjax.calibrate.optim.gauss_newton_se`).

Units SI (Pa, N/m).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.calibrate.forward import BiaxialProblem, make_forward
from pembjax.calibrate.loss import make_residuals, make_value, make_value_and_grad, peak_friction_angle
from pembjax.calibrate.optim import gauss_newton_se, levenberg_marquardt
from pembjax.calibrate.options import NAMES, THETA_REF
from pembjax.calibrate.simulation import check_aux
from pembjax.calibrate.target import Target


@dataclass
class CalibrationResult:
    """The outcome of :func:`calibrate` (theta as (kn [N/m], ks [N/m], mu [-]))."""

    theta: np.ndarray  # fitted (kn, ks, mu)
    theta0: np.ndarray
    loss: float
    loss0: float
    history: list  # dicts: iter, evals, loss, kn, ks, mu, grad_norm, wall_s
    se_rel: np.ndarray  # Gauss-Newton standard error of log theta (= relative error)
    method: str
    mode: str
    n_evals: int
    wall_time_s: float
    converged: bool
    curves: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """The result as a JSON-ready dict (without the curves)."""
        return dict(
            theta=dict(zip(NAMES, self.theta.tolist())),
            theta0=dict(zip(NAMES, self.theta0.tolist())),
            loss=self.loss,
            loss0=self.loss0,
            se_rel=dict(zip(NAMES, self.se_rel.tolist())),
            method=self.method,
            mode=self.mode,
            n_evals=self.n_evals,
            wall_time_s=self.wall_time_s,
            converged=self.converged,
            history=self.history,
        )


def calibrate(
    problem: BiaxialProblem,
    target: Target,
    theta0: Sequence[float],
    *,
    method: str = "lm",
    mode: str = "fwd",
    iters: int = 20,
    lr: float = 0.05,
    clip: float = 1.0,
    max_step: float = 0.3,
    free: Sequence[bool] = (True, True, True),
    tol: float = 1e-10,
    w_q: float = 1.0,
    w_v: Optional[float] = None,
    broyden: bool = True,
    rtol: float = 1e-3,
    callback: Optional[Callable] = None,
    residuals: Optional[Callable] = None,
    value_and_grad: Optional[Callable] = None,
    jacobian: str = "every",
    fd_step: float = 0.1,
    restarts: int = 0,
) -> CalibrationResult:
    """Fit (kn, ks, mu) from ``theta0`` to ``target``.

    method: "lm" (Levenberg-Marquardt on the forward-mode Jacobian; needs mode "fwd"; with ``broyden``
    the AD Jacobian of each point gets a rank-one secant correction C accumulated from the residual
    changes of all trial steps, J = J_AD + C, which repairs the bias of the truncated derivative), "adam" or
    "lbfgs" (optax; clipping by global norm ``clip`` in log space, Adam step ``lr``). ``max_step`` caps
    each LM/L-BFGS step in log space (0.3 = 35 %). LM stops when an accepted step lowers the loss by
    less than ``rtol`` (relative) or no step of 6 trials lowers it (the loss is rough at that scale).
    ``free`` masks parameters held fixed. Stops after
    ``iters`` iterations or when the loss drops below ``tol``. ``callback(entry)`` gets each history
    entry (for progress). ``residuals`` / ``value_and_grad`` reuse prebuilt (compiled) functions from
    :func:`pembjax.calibrate.loss.make_residuals` / :func:`pembjax.calibrate.loss.make_value_and_grad`
    (same mode). The final Gauss-Newton standard errors need one extra forward-mode evaluation when mode
    is "rev".

    ``jacobian`` (LM only): ``"every"`` computes the forward-mode Jacobian at every trial point;
    ``"first"`` only at the start, every later trial being one primal evaluation whose residual change
    updates the Jacobian by the Broyden secant correction (needs ``broyden``; at 200 mm a primal costs
    1/6 of a Jacobian evaluation, benchmarks/calibration.md); ``"secant"`` as "first", but the start's
    Jacobian by forward differences of the primal with step ``fd_step`` in log space (one primal per free
    parameter): the truncated derivative sees a contact stiffness at fixed geometry (d ln q / d ln kn
    ~ 1 at 200 mm, where the servo-held sample's q barely depends on kn), a difference on the scale of
    the fit sees the sample re-adjust. The history's grad_norm is then that of the secant model,
    2 (J + C)^T r / m, and the standard errors use J + C at the fit. ``restarts`` (with "secant"): when
    an iteration finds no lower loss (or a decrease below ``rtol``), the Jacobian is computed afresh by
    forward differences at the current point and LM starts again from there (damping and secant
    correction reset), at most this many times: a secant Jacobian carried over many steps can point
    the trials into a direction the rough loss does not go.
    """
    import optax

    t_start = time.perf_counter()
    if residuals is None:
        residuals = make_residuals(problem, target, w_q=w_q, w_v=w_v, checkpoint=(mode == "rev"))
    if method == "lm" and mode != "fwd":
        raise ValueError("method 'lm' needs the Jacobian: use mode='fwd'")
    if jacobian not in ("every", "first", "secant"):
        raise ValueError(f"jacobian must be 'every', 'first' or 'secant'; got {jacobian!r}")
    if jacobian != "every" and (method != "lm" or not broyden):
        raise ValueError(f"jacobian={jacobian!r} needs method='lm' with broyden=True (the secant updates replace it)")
    if not 0 < fd_step < 1:
        raise ValueError(f"fd_step must be in (0, 1) (log space); got {fd_step!r}")
    if int(restarts) < 0 or (restarts and jacobian != "secant"):
        raise ValueError(f"restarts must be >= 0 and needs jacobian='secant'; got {restarts!r} with {jacobian!r}")
    vg = make_value_and_grad(residuals, mode) if value_and_grad is None else value_and_grad
    mask = jnp.asarray(np.asarray(free, float))
    theta0 = np.asarray(theta0, float)
    z = jnp.log(jnp.asarray(theta0) / jnp.asarray(THETA_REF))
    hist = []
    n_evals = 0

    primal = make_value(residuals) if jacobian != "every" else None

    def evaluate(z_, with_jacobian=True):
        nonlocal n_evals
        n_evals += 1
        if not with_jacobian:  # Broyden trial: the loss and residuals only
            L, r, aux = primal(z_)
            check_aux(aux)
            return float(L), None, r, None, aux
        L, g, r, J, aux = vg(z_)
        check_aux(aux)
        return float(L), g * mask, r, (None if J is None else J * mask), aux

    def record(it, L, g, z_):
        th = np.asarray(THETA_REF * np.exp(np.asarray(z_)))
        e = dict(
            iter=it,
            evals=n_evals,
            loss=L,
            kn=float(th[0]),
            ks=float(th[1]),
            mu=float(th[2]),
            grad_norm=float(jnp.linalg.norm(g)),
            wall_s=time.perf_counter() - t_start,
        )
        hist.append(e)
        if callback:
            callback(e)

    def fd_jacobian(z_, r_):  # forward differences of the primal on the scale of the fit
        cols = []
        for j in range(len(free)):
            if free[j]:
                cols.append((np.asarray(evaluate(z_.at[j].add(fd_step), False)[2]) - np.asarray(r_)) / fd_step)
            else:
                cols.append(np.zeros(np.shape(r_)))
        J_ = jnp.asarray(np.stack(cols, axis=1))
        return J_, 2.0 * J_.T @ r_ / r_.shape[0]

    if jacobian == "secant":
        L, _, r, _, aux = evaluate(z, False)
        J, g = fd_jacobian(z, r)
    else:
        L, g, r, J, aux = evaluate(z)
    loss0 = L
    record(0, L, g, z)
    converged = False
    if method == "lm":
        lm = levenberg_marquardt(1e-3, max_step=max_step, free=free, secant=broyden)
        state = lm.init(z, (L, r, J))
        last = []

        def value(zt):  # one trial; the accepted trial is the last one of each update
            last[:] = [zt, *evaluate(zt, jacobian == "every")]
            return last[1], last[3], last[4]

        for it in range(1, iters + 1):
            if L < tol:
                converged = True
                break
            _, state = lm.update(value, state, z)
            small = False
            if state.accepted:
                zt, Lt, gt, rt, Jt, auxt = last
                small = (L - Lt) < rtol * L
                z, L, g, r, J, aux = zt, Lt, gt, rt, Jt, auxt
                if g is None:  # the secant model's gradient
                    J = state.jacobian + state.correction
                    g = jnp.asarray(2.0 * state.jtr / r.shape[0])
            record(it, L, g, z)
            if not state.accepted or small:
                if restarts > 0 and it < iters:  # a fresh secant Jacobian here, LM from the start
                    restarts -= 1
                    J, g = fd_jacobian(z, r)
                    state = lm.init(z, (L, r, J))
                    hist[-1]["restart"] = True
                    continue
                converged = True  # no (significant) decrease possible at this noise level
                break
    elif method in ("adam", "lbfgs"):
        if method == "adam":
            opt = optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr))
        else:
            opt = optax.chain(optax.clip_by_global_norm(clip), optax.scale_by_lbfgs(), optax.scale(-1.0))
        ost = opt.init(z)
        for it in range(1, iters + 1):
            if L < tol:
                converged = True
                break
            upd, ost = opt.update(g, ost, z)
            if method == "adam":
                z = z + upd
                L, g, r, J, aux = evaluate(z)
            else:
                d = np.array(upd)
                n = np.max(np.abs(d))
                if n > max_step:
                    d *= max_step / n
                t, ok = 1.0, False
                gd = float(np.dot(np.asarray(g), d))
                for _ in range(6):  # Armijo backtracking
                    zt = z + t * jnp.asarray(d)
                    Lt, gt, rt, Jt, auxt = evaluate(zt)
                    if Lt <= L + 1e-4 * t * gd:
                        ok = True
                        break
                    t *= 0.5
                if not ok:
                    record(it, L, g, z)
                    converged = True
                    break
                z, L, g, r, J, aux = zt, Lt, gt, rt, Jt, auxt
            record(it, L, g, z)
    else:
        raise ValueError(f"method must be 'lm', 'adam' or 'lbfgs'; got {method!r}")
    if J is None:
        _, _, r, J, aux = make_value_and_grad(residuals, "fwd")(z)
    se, _, _ = gauss_newton_se(r, np.asarray(J) * np.asarray(mask))
    th = np.asarray(THETA_REF * np.exp(np.asarray(z)))
    curves = {k: np.asarray(v) for k, v in aux["curves"].items()}
    return CalibrationResult(
        theta=th,
        theta0=theta0,
        loss=L,
        loss0=loss0,
        history=hist,
        se_rel=se,
        method=method,
        mode=mode,
        n_evals=n_evals,
        wall_time_s=time.perf_counter() - t_start,
        converged=converged,
        curves=curves,
    )


# --------------------------------------------------------------------------------------- macro mode


def fit_friction_angle(
    problem: BiaxialProblem,
    phi_target_deg: float = 24.0,
    *,
    theta: Optional[Sequence[float]] = None,
    mu0: Optional[float] = None,
    iters: int = 8,
    tol_deg: float = 0.05,
    callback: Optional[Callable] = None,
) -> dict:
    """Macro mode: Newton iterations on mu (forward-mode derivative) so that the mean smooth peak
    friction angle of the sample (eq. 4) equals ``phi_target_deg``; kn, ks held at ``theta``."""
    th = np.array(THETA_REF if theta is None else theta, float)
    mu = float(th[2] if mu0 is None else mu0)
    forward = make_forward(problem, checkpoint=False)

    def phi_of(logmu):
        t = jnp.asarray(th).at[2].set(jnp.exp(logmu))
        curves, aux = forward(t)
        return jnp.mean(peak_friction_angle(curves, problem.confining)), aux

    f = jax.jit(lambda lm: jax.jvp(lambda x: phi_of(x), (lm,), (jnp.ones_like(lm),), has_aux=True))
    # safeguarded Newton iteration on log mu (below)
    hist = []
    t0 = time.perf_counter()
    lm = float(np.log(mu))
    lo = hi = None  # bracket in log mu: (x, err) with err < 0 and err > 0
    for it in range(iters + 1):
        phi, dphi, aux = f(jnp.asarray(lm))
        check_aux(aux)
        e = dict(
            iter=it, mu=float(np.exp(lm)), phi_deg=float(phi), dphi_dlogmu=float(dphi), wall_s=time.perf_counter() - t0
        )
        hist.append(e)
        if callback:
            callback(e)
        err = float(phi) - phi_target_deg
        if abs(err) < tol_deg or it == iters:
            break
        if err < 0:
            lo = (lm, err)
        else:
            hi = (lm, err)
        # Newton with the forward-mode derivative, safeguarded: inside the bracket once there is one
        # (regula falsi between its ends when Newton leaves it), steps capped at 0.5 in log mu
        step = -err / float(dphi) if float(dphi) > 1e-6 else 0.3 * np.sign(-err)
        x = lm + float(np.clip(step, -0.5, 0.5))
        if lo is not None and hi is not None:
            a, b = sorted((lo[0], hi[0]))
            if not (a < x < b):
                x = lo[0] - lo[1] * (hi[0] - lo[0]) / (hi[1] - lo[1])
        lm = x
    return dict(
        mu=hist[-1]["mu"],
        phi_deg=hist[-1]["phi_deg"],
        history=hist,
        wall_time_s=time.perf_counter() - t0,
        converged=abs(hist[-1]["phi_deg"] - phi_target_deg) < tol_deg,
    )
