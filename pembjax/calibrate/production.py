"""The production calibration (the default of ``pembjax calibrate``): :func:`calibrate_production`.

The model is the production biaxial test itself (:func:`pembjax.scenes.biaxial.biaxial_test`: 200 mm,
porosity 0.18, its rate and damping frame; :class:`pembjax.calibrate.options.BiaxialModel`), run at the
target's confining stresses on model packings that pembjax generates (radius expansion, cached:
:func:`pembjax.samples.packings.make_packings`), one run per packing and stress in parallel
(:class:`pembjax.calibrate.evaluations.Evaluator`). The target is either

- curves (:class:`pembjax.calibrate.target.Target`): the residuals are the model's curves at the target's
  own strain points (:func:`pembjax.calibrate.loss.grid_residuals`: q, and eps_v when the target has it,
  each scaled by the target's range), and the loop's nu_ur / E_ur when it has one; the model runs to the
  curves' range; or
- macroscopic values (:class:`pembjax.calibrate.macro.MacroTarget`: the friction angle by eq. 4, E50,
  the dilatancy angle, nu_ur / E_ur): the residuals are the model's values against them, relative; the
  model runs to ``axial_strain`` (default :data:`pembjax.calibrate.residuals.MACRO_STRAIN`), past the peak.

The loss is the mean square of the mean residuals over the model's packings. The optimiser is
Levenberg-Marquardt in z = log(theta / Table 1) with a Jacobian by forward differences of the model on the
scale of the fit (``FitOptions.fd_step``), Broyden updates after each trial and a fresh difference
Jacobian when a step finds no lower loss (``restarts``): the DEM is chaotic, so a derivative of one
trajectory does not describe how the mean curve moves (benchmarks/calibration.md). Held parameters
(``fix``, and for a macro target those its quantities do not see) keep their value and cost no run.

Uncertainty (:mod:`pembjax.calibrate.intervals`): at the fit the test also runs on replicate packings the
fit never used; with the model's own packings they give the packing scatter of the residuals, and the
95 % interval of each free parameter is the sandwich estimate of how far another draw of model packings
and of the target's samples would move the fit (a laboratory's own ``sd`` of a macro value replaces the
target's share where it is given); its Jacobian is by central differences on a wide step
(``IntervalOptions.fd_final``). A parameter whose interval is wider than a factor ``1 + identified_within``
either way, or whose Jacobian column is within ``min_snr`` times its own noise (the chaos of the
trajectories, measured from the model packings' own differences), is reported ``identified: False``:
the data do not fix it, and its ``ci95`` is the range they leave. The replicate runs are also the check
a laboratory would make: the fitted values through the production test on fresh packings (``check``).

Every run is stored under its key (``store_dir``): a killed calibration run again resumes where it
stopped and ends bit for bit where the uninterrupted run does.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Mapping, Optional, Sequence, Union

import numpy as np

from pembjax.calibrate.evaluations import Evaluator
from pembjax.calibrate.intervals import log_interval, noise_loss, sandwich
from pembjax.calibrate.macro import MacroTarget
from pembjax.calibrate.optim import levenberg_marquardt
from pembjax.calibrate.options import NAMES, THETA_REF, BiaxialModel, FitOptions, IntervalOptions, free_mask
from pembjax.calibrate.production_result import ProductionCalibration
from pembjax.calibrate.residuals import mean_curves, residuals_for
from pembjax.calibrate.target import Target
from pembjax.samples.packings import make_packings_on


# ----------------------------------------------------------------------------------------- the fit


class _Fit:
    """The evaluations of one calibration: points z -> loss, mean residuals, per-packing rows, curves."""

    def __init__(
        self,
        residuals,
        evaluator: Evaluator,
        model: BiaxialModel,
        intervals: IntervalOptions,
        free: np.ndarray,
        log: Callable[[str], None],
        t_start: float,
    ):
        self.res, self.ev, self.model, self.iv, self.free, self.log = residuals, evaluator, model, intervals, free, log
        self.n_eval = 0
        self.history: list = []
        self.t_start = t_start  # the history's wall_s counts from here

    def values(self, zs: list, label: str) -> list:
        per_point = self.ev.curves([THETA_REF * np.exp(np.asarray(z)) for z in zs], self.model.model_seeds, label=label)
        self.n_eval += len(zs)
        out = []
        for per in per_point:
            R = self.res.rows(per)
            r = R.mean(axis=0)
            out.append((float(np.mean(r**2)), r, R, per))
        return out

    def fd_points(self, z: np.ndarray, step: float) -> list:
        return [z + step * np.eye(3)[j] for j in np.flatnonzero(self.free)]

    def fd_jacobian(self, r: np.ndarray, vals: list, step: float) -> np.ndarray:
        J = np.zeros((r.shape[0], 3))
        for j, v in zip(np.flatnonzero(self.free), vals):
            J[:, j] = (v[1] - r) / step
        return J

    def noise(self, R: np.ndarray) -> float:
        """The loss the scatter alone leaves, estimated from the model's own packings (0 with one)."""
        if len(R) <= 1:
            return 0.0
        return noise_loss(
            R,
            n_model=len(self.model.model_seeds),
            n_target=self.iv.target_samples,
            target_cov=self.res.target_cov,
            target_rows=getattr(self.res, "rows_with_sd", None),
        )

    def record(self, it: int, L: float, z: np.ndarray, extra: Optional[dict] = None) -> None:
        th = THETA_REF * np.exp(z)
        e = dict(
            iter=it,
            evals=self.n_eval,
            loss=L,
            kn=float(th[0]),
            ks=float(th[1]),
            mu=float(th[2]),
            wall_s=time.perf_counter() - self.t_start,
            **(extra or {}),
        )
        self.history.append(e)
        self.log(
            f"it {it} (evaluations {self.n_eval}): loss {L:.4g}, kn {th[0]:.4g}, ks {th[1]:.4g}, "
            f"mu {th[2]:.4g} [{e['wall_s']:.0f} s]"
        )


def _optimise(fit: _Fit, z: np.ndarray, opts: FitOptions):
    """Secant LM from z: (z, L, r, R, per at the fit, loss0, converged)."""
    first = fit.values([z] + fit.fd_points(z, opts.fd_step), "start + difference Jacobian")
    L, r, R, per = first[0]
    J = fit.fd_jacobian(r, first[1:], opts.fd_step)
    loss0 = L
    fit.record(0, L, z)
    lm = levenberg_marquardt(1e-3, max_step=opts.max_step, secant=True, free=fit.free)
    state = lm.init(z, (L, r, J))
    last: list = []
    restarts = int(opts.restarts)

    def value(zt):
        ((Lt, rt, Rt, pt),) = fit.values([np.asarray(zt)], f"it {len(fit.history)} trial")
        last[:] = [np.asarray(zt), Lt, rt, Rt, pt]
        return Lt, rt, None

    converged = False
    for it in range(1, int(opts.iters) + 1):
        _, state = lm.update(value, state, z)
        small = False
        if state.accepted:
            zt, Lt, rt, Rt, pt = last
            # a decrease below a fraction of the loss the packings' scatter leaves is no information
            small = (L - Lt) < max(opts.rtol * L, opts.noise_stop * fit.noise(Rt))
            z, L, r, R, per = zt, Lt, rt, Rt, pt
        fit.record(it, L, z, dict(accepted=bool(state.accepted), noise_loss=fit.noise(R)))
        if not state.accepted or small:
            if restarts > 0 and it < opts.iters and L > fit.noise(R):  # at the noise floor a stall is the answer
                restarts -= 1
                vals = fit.values(fit.fd_points(z, opts.fd_step), f"it {it} restart: difference Jacobian")
                J = fit.fd_jacobian(r, vals, opts.fd_step)
                state = lm.init(z, (L, r, J))
                fit.history[-1]["restart"] = True
                continue
            converged = True
            break
    return z, L, r, R, per, loss0, converged


def _intervals(fit: _Fit, z: np.ndarray, L: float, R: np.ndarray) -> dict:
    """The sandwich intervals at the fit z (central differences on +-fd_final along the free parameters,
    the replicate packings at z) and the ranges of the parameters the data do not fix."""
    iv, free, step = fit.iv, fit.free, fit.iv.fd_final
    idx = np.flatnonzero(free)
    steps = [z + sgn * step * np.eye(3)[j] for j in idx for sgn in (1.0, -1.0)]
    per_fd = fit.ev.curves(
        [THETA_REF * np.exp(zz) for zz in steps], fit.model.model_seeds, label="central differences at the fit"
    )
    fit.n_eval += len(steps)
    R_fd = [fit.res.rows(p) for p in per_fd]  # steps (+, -) per free parameter
    J = np.zeros((R.shape[1], 3))
    col_noise = np.zeros(3)
    fd_loss = np.full((3, 2), np.nan)  # the loss at z - step, z + step
    for n, j in enumerate(idx):
        c = (R_fd[2 * n] - R_fd[2 * n + 1]) / (2 * step)
        J[:, j] = c.mean(axis=0)
        col_noise[j] = np.linalg.norm(c.std(axis=0, ddof=1)) / math.sqrt(len(c)) if len(c) > 1 else 0.0
        fd_loss[j] = [float(np.mean(R_fd[2 * n + k].mean(axis=0) ** 2)) for k in (1, 0)]
    snr = np.full(3, np.inf)  # one model packing: no noise estimate, no test
    np.divide(np.linalg.norm(J, axis=0), col_noise, out=snr, where=col_noise > 0)
    snr[~free] = np.nan
    reps = fit.model.replicate_seeds
    rep = fit.ev.curves([THETA_REF * np.exp(z)], reps, label="replicate packings at the fit")[0] if reps else []
    R_all = np.vstack([R] + ([fit.res.rows(rep)] if rep else []))
    tc = dict(target_cov=fit.res.target_cov, target_rows=getattr(fit.res, "rows_with_sd", None))
    sw = sandwich(J, R_all, n_model=len(fit.model.model_seeds), n_target=iv.target_samples, free=free, **tc)
    ci = log_interval(z, sw["half_width"], THETA_REF)
    identified = free & (sw["half_width"] <= math.log1p(iv.identified_within)) & (snr >= iv.min_snr)
    # a parameter the data do not determine gets the range they leave, not the linearised interval: on
    # each side the step of the central differences (+-fd_final) bounds it when the loss rose there by at
    # least the loss the packings' scatter alone leaves; otherwise that side is open (None)
    nl = noise_loss(R_all, n_model=len(fit.model.model_seeds), n_target=iv.target_samples, **tc)
    ci = ci.astype(object)
    for j in range(3):
        if not free[j]:
            ci[j] = [None, None]
        elif not identified[j]:
            for side, sgn in ((0, -1.0), (1, 1.0)):
                ci[j, side] = float(THETA_REF[j] * math.exp(z[j] + sgn * step)) if fd_loss[j, side] - L >= nl else None
    out = dict(ci=ci, identified=identified, se=sw["se"], dof=sw["dof"], noise_loss=nl, snr=snr, rep=rep)
    if rep:
        out["all_packings"] = _all_packings(z, J, R_all, identified, ci, iv, tc, step)
    return out


def _all_packings(z, J, R_all, identified, ci, iv: IntervalOptions, tc: dict, step: float) -> dict:
    """The estimate of the mean over every packing run at the fit (model and replicates): one
    Gauss-Newton step from the fit on their mean residuals along the identified parameters (the fit's
    central-difference Jacobian; the step capped at the differences' +-step, within which it is linear),
    with its sandwich interval for a model mean of that many packings. The fit's own packings are a
    draw whose deviation every calibration shares; this estimate averages it with the replicates'."""
    idx = np.flatnonzero(identified)
    zz = np.array(z, float)
    if idx.size:
        dz = -np.linalg.pinv(J[:, idx]) @ R_all.mean(axis=0)
        zz[idx] += np.clip(dz, -step, step)
    n = len(R_all)
    sw = sandwich(J, R_all, n_model=n, n_target=iv.target_samples, free=identified if idx.size else None, **tc)
    lohi = log_interval(zz, sw["half_width"], THETA_REF).astype(object)
    for j in range(3):
        if not identified[j]:
            lohi[j] = ci[j]
    return dict(theta=THETA_REF * np.exp(zz), ci=lohi, se=sw["se"], packings=int(n))


def _estimate_json(est: dict) -> dict:
    return dict(
        packings=est["packings"],
        parameters={
            n: dict(value=float(est["theta"][j]), ci95=[None if x is None else float(x) for x in est["ci"][j]])
            for j, n in enumerate(NAMES)
        },
    )


def calibrate_production(
    target: Union[Target, MacroTarget],
    *,
    model: BiaxialModel = BiaxialModel(),
    fit: FitOptions = FitOptions(),
    intervals: IntervalOptions = IntervalOptions(),
    theta0: Optional[Sequence[float]] = None,
    fix: Optional[Mapping[str, float]] = None,
    axial_strain: Optional[float] = None,
    backend=None,
    store_dir: Optional[str] = None,
    log: Optional[Callable[[str], None]] = None,
) -> ProductionCalibration:
    """Fit (kn, ks, mu) to ``target`` (curves or macro values) with the production biaxial test (see the
    module).

    model, fit, intervals: the options (:mod:`pembjax.calibrate.options`); theta0: the start (default
    Table 1); fix: {name: value} of parameters held (their start is that value); a macro target also
    holds the parameters its quantities do not see (at theta0); axial_strain: the runs' final strain
    (None: past the curves' last point, or :data:`pembjax.calibrate.residuals.MACRO_STRAIN` for a macro target);
    backend: a :mod:`pembjax.parallel` backend (None: in this process); store_dir: where every run is stored (None:
    nowhere, no resume); log: a function for progress lines.
    """
    t_start = time.perf_counter()
    log = log or (lambda s: None)
    res = residuals_for(target, fit, axial_strain)
    th0 = np.array(THETA_REF if theta0 is None else theta0, float)
    fix = dict(fix or {})
    for n, v in fix.items():
        th0[NAMES.index(n)] = float(v)
    free = free_mask(res.sees, fix)
    z = np.log(th0 / THETA_REF)
    t0 = time.perf_counter()
    packs = make_packings_on(backend, model.size, list(model.seeds), model.cache_dir, log=log)
    log(f"packings {list(model.seeds)} of {model.size * 1e3:g} mm ready ({time.perf_counter() - t0:.0f} s)")
    ev = Evaluator(
        packs,
        model.size,
        res.confining,
        res.run_strain,
        {**model.test_options(), **res.options},
        store_dir=store_dir,
        backend=backend,
        log=log,
    )
    f = _Fit(res, ev, model, intervals, free, log, t_start)
    z, L, r, R, per, loss0, converged = _optimise(f, z, fit)
    iv = _intervals(f, z, L, R)
    rep = iv["rep"]
    check = {}
    if rep:
        n = min(c["q"].shape[1] for c in rep)
        q = np.array([c["q"][:, :n] for c in rep])
        check = dict(
            seeds=list(model.replicate_seeds),
            eps_a=mean_curves(rep)["eps_a"],
            q_mean=q.mean(axis=0),
            q_std=q.std(axis=0, ddof=1) if len(rep) > 1 else np.zeros_like(q[0]),
            peak_q=np.array([c["peak_q"] for c in rep]),
        )
    unload, macro = res.summary(per, rep)
    fitted = dict(theta=THETA_REF * np.exp(z), ci=iv["ci"], se=iv["se"], packings=len(model.model_seeds))
    estimates = {"model_packings": fitted}
    if "all_packings" in iv:
        estimates["all_packings"] = iv["all_packings"]
    name = intervals.estimate if intervals.estimate in estimates else "model_packings"
    chosen = estimates[name]
    stepping = ev.member_wall_s - ev.member_compile_s
    rate = ev.member_particle_steps / stepping if stepping > 0 else 0.0
    return ProductionCalibration(
        theta=chosen["theta"],
        ci95=chosen["ci"],
        identified=iv["identified"],
        held=~free,
        se_log=chosen["se"],
        theta0=th0,
        loss=L,
        loss0=loss0,
        noise_loss=iv["noise_loss"],
        history=f.history,
        evaluations=f.n_eval,
        member_runs=ev.member_runs,
        member_reused=ev.member_reused,
        wall_time_s=time.perf_counter() - t_start,
        converged=converged,
        seeds=dict(model=list(model.model_seeds), replicate=list(model.replicate_seeds)),
        confining=np.asarray(res.confining),
        axial_strain=res.run_strain if res.kind == "macro" else res.window,
        n_particles=[len(packs[s][1]) for s in model.seeds],
        target_samples=float(intervals.target_samples),
        dof=iv["dof"],
        target_kind=res.kind,
        curves=mean_curves(per),
        check=check,
        member_particle_steps_per_s=rate,
        jacobian_snr=iv["snr"],
        unload=unload,
        macro=macro,
        estimate=name,
        estimates={k: _estimate_json(v) for k, v in estimates.items()},
    )
