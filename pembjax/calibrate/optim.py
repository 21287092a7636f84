"""Optimiser pieces of the calibration: Levenberg-Marquardt as an optax-style ``(init, update)`` pair and
the Gauss-Newton standard errors.

:func:`levenberg_marquardt` returns a :class:`LevenbergMarquardt` transform::

    lm = levenberg_marquardt(damping0=1e-3, max_step=0.3)
    state = lm.init(params, (loss, r, J))            # the value at params (or lm.init(params))
    for _ in range(iters):
        updates, state = lm.update(value_fn, state, params)   # value_fn(p) -> (loss, r, J)
        params = params + updates                    # = optax.apply_updates(params, updates)
        if not state.accepted:
            break

Each ``update`` is one LM iteration: it solves the damped normal equations for a step, evaluates
``value_fn`` at the trial point and accepts the first trial that lowers the loss (the damping divides by
3), raising the damping x4 after every rejected trial, at most ``max_trials`` trials. ``updates`` is the
accepted step (zeros if none was accepted), so ``params + updates`` is exactly the point that was
evaluated. The lower-level pure steps are :attr:`LevenbergMarquardt.propose` (state -> step) and
:attr:`LevenbergMarquardt.tell` (state, step, value at the trial -> state), for an ask-tell loop.

With ``secant=True`` the Jacobian of every point gets a rank-one (Broyden) secant correction C
accumulated from the residual changes of all trial steps, J_LM = J + C: it repairs the bias of a
truncated derivative (:func:`pembjax.calibrate.forward.make_forward`, ``tangent_decay``). The normal
equations of J + C are formed once per accepted point (C as it was at the acceptance); later trials from
the same point reuse them with more damping. A trial's value may carry ``J = None`` (no derivative
computed there): the point then keeps the last computed Jacobian and the secant correction carries the
change -- a Broyden method that needs one model evaluation per trial instead of a forward-mode Jacobian
(6x a primal evaluation at 200 mm, benchmarks/calibration.md); secant=True is required for it.

The algebra (p x p systems, p = 3 here) runs in numpy float64 on the host: the value function (a DEM
run) dominates every iteration, and the forward model is chaotic, so rounding differences in the step
(XLA's dot/solve differ from numpy's BLAS/LAPACK in the last bits) would grow into different fits. The
state is an immutable :class:`LMState`; nothing is kept between calls.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Optional, Sequence, Tuple

import numpy as np

Value = Tuple[float, np.ndarray, np.ndarray]  # (loss, r (m,), J (m, p)) at a point


class LMState(NamedTuple):
    """State of :func:`levenberg_marquardt` at its current (last accepted) point."""

    damping: float  # lambda of the next trial
    loss: float  # loss at the current point (inf: not evaluated yet)
    residuals: Optional[np.ndarray]  # r (m,) at the current point
    jacobian: Optional[np.ndarray]  # J (m, p) there, the columns of fixed parameters zeroed
    correction: Optional[np.ndarray]  # Broyden secant correction C (m, p)
    jtj: Optional[np.ndarray]  # (J + C)^T (J + C) at the last acceptance (p, p)
    jtr: Optional[np.ndarray]  # (J + C)^T r (p,)
    accepted: bool = False  # whether the last update found a lower loss
    trials: int = 0  # value evaluations of the last update


class LevenbergMarquardt(NamedTuple):
    """The transform of :func:`levenberg_marquardt`: ``init``, ``update`` and the pure ``propose``/``tell``."""

    init: Callable[..., LMState]
    update: Callable[..., Tuple[np.ndarray, LMState]]
    propose: Callable[[LMState], np.ndarray]
    tell: Callable[[LMState, np.ndarray, Value], LMState]


def levenberg_marquardt(
    damping0: float = 1e-3,
    *,
    max_step: Optional[float] = 0.3,
    free: Optional[Sequence[bool]] = None,
    secant: bool = True,
    max_trials: int = 6,
    damping_down: float = 3.0,
    damping_up: float = 4.0,
    damping_min: float = 1e-7,
) -> LevenbergMarquardt:
    """Levenberg-Marquardt on flat parameter vectors (p,) with a value function ``(loss, r, J)``.

    ``damping0``: the initial lambda; the system is (JtJ + lambda D) dz = -Jt r with
    D = diag(max(diag(JtJ), 1e-12 trace(JtJ))). ``max_step``: each step is scaled so that its largest
    component is at most this (None: no cap). ``free``: mask of the parameters that move (default all);
    fixed ones keep a zero step and their Jacobian columns are ignored. ``secant``: Broyden correction of
    the Jacobian (see the module). ``max_trials``: trials per ``update``. After an accepted trial
    lambda = max(lambda / damping_down, damping_min), after a rejected one lambda *= damping_up. The loss
    only decides acceptance (lower is better), so it may be any increasing function of |r|^2, e.g. the
    mean of squares.
    """
    if not damping0 > 0 or not math.isfinite(damping0):
        raise ValueError(f"damping0 must be a finite number > 0; got {damping0!r}")
    if max_step is not None and not max_step > 0:
        raise ValueError(f"max_step must be > 0 or None; got {max_step!r}")
    if int(max_trials) < 1:
        raise ValueError(f"max_trials must be >= 1; got {max_trials!r}")

    def _mask(p):
        return np.ones(p) if free is None else np.asarray(free, float)

    def init(params, value: Optional[Value] = None) -> LMState:
        """The state at ``params``; ``value`` = (loss, r, J) there (None: the first update evaluates it)."""
        if value is None:
            return LMState(float(damping0), math.inf, None, None, None, None, None)
        loss, r, J = value
        p = int(np.size(params))
        if free is not None and len(free) != p:
            raise ValueError(f"free has {len(free)} entries, the parameters {p}")
        r = np.asarray(r)
        J = np.asarray(J) * _mask(p)
        C = np.zeros((int(r.shape[0]), p))
        Jc = J + C
        return LMState(float(damping0), float(loss), r, J, C, Jc.T @ Jc, Jc.T @ r)

    def propose(state: LMState) -> np.ndarray:
        """The damped Gauss-Newton step (p,) from the current point (pure)."""
        JtJ, Jtr, lam = state.jtj, state.jtr, state.damping
        p = JtJ.shape[0]
        A = JtJ + lam * np.diag(np.maximum(np.diag(JtJ), 1e-12 * max(np.trace(JtJ), 1e-300)))
        free_idx = np.flatnonzero(_mask(p))
        dz = np.zeros(p)
        dz[free_idx] = np.linalg.solve(A[np.ix_(free_idx, free_idx)], -Jtr[free_idx])
        n = np.max(np.abs(dz))
        if max_step is not None and n > max_step:
            dz *= max_step / n
        return dz

    def tell(state: LMState, dz: np.ndarray, value: Value) -> LMState:
        """The state after evaluating ``value`` = (loss, r, J) at current point + ``dz`` (pure)."""
        loss_t, rt, Jt = value
        rt = np.asarray(rt)
        C = state.correction
        if secant:  # secant information of the true (chaotic) model on the scale of the step
            dr = rt - state.residuals
            C = C + np.outer(dr - (state.jacobian + C) @ dz, dz) / float(dz @ dz)
        if loss_t < state.loss:
            if Jt is None:  # Broyden: no new derivative, the secant correction carries the change
                if not secant:
                    raise ValueError("a value without a Jacobian (J = None) needs secant=True")
                Jt = state.jacobian
            Jt = np.asarray(Jt) * _mask(dz.shape[0])
            Jc = Jt + C
            return LMState(
                max(state.damping / damping_down, damping_min),
                float(loss_t),
                rt,
                Jt,
                C,
                Jc.T @ Jc,
                Jc.T @ rt,
                accepted=True,
                trials=state.trials + 1,
            )
        return state._replace(damping=state.damping * damping_up, correction=C, accepted=False, trials=state.trials + 1)

    def update(value_fn: Callable[..., Value], state: LMState, params) -> Tuple[np.ndarray, LMState]:
        """One LM iteration from ``params`` (the current point): ``(updates, state)``, ``updates`` the
        accepted step or zeros. ``value_fn(params + dz) -> (loss, r, J)`` is called once per trial; the
        accepted trial, if any, is the last call."""
        if state.residuals is None:
            state = init(params, value_fn(params))
        state = state._replace(accepted=False, trials=0)
        dz = None
        for _ in range(int(max_trials)):
            dz = propose(state)
            state = tell(state, dz, value_fn(params + dz))
            if state.accepted:
                return dz, state
        return np.zeros_like(dz), state

    return LevenbergMarquardt(init=init, update=update, propose=propose, tell=tell)


def gauss_newton_se(r: np.ndarray, J: np.ndarray) -> Tuple[np.ndarray, float, np.ndarray]:
    """Standard errors of z from the Gauss-Newton covariance s^2 (J^T J)^-1, s^2 = RSS / (m - p).

    ``r`` (m,) residuals and ``J`` (m, p) their Jacobian at the fit (zero the columns of fixed
    parameters); m counts the residuals that are nonzero or have a nonzero Jacobian row. Returns
    (se (p,), s2, JtJ). A direction the curves do not see gives a huge se (flat loss)."""
    r = np.asarray(r)
    J = np.asarray(J)
    p = J.shape[1]
    m = int(np.sum(np.any(J != 0, axis=1) | (r != 0)))
    s2 = float(r @ r) / max(m - p, 1)
    JtJ = J.T @ J
    cov = s2 * np.linalg.pinv(JtJ)
    return np.sqrt(np.maximum(np.diag(cov), 0.0)), s2, JtJ
