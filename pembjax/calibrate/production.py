"""Calibration against biaxial curves with the production biaxial test as the model (the default of
``pembjax calibrate``): :func:`calibrate_production`.

The model is the production test itself (:func:`pembjax.scenes.biaxial.biaxial_test`: 200 mm, porosity
0.18, its rate and damping frame), run to the target's strain range at the target's confining stresses on
``model_seeds`` packings that pembjax generates (radius expansion, cached), one run per packing and
stress in parallel (:class:`pembjax.calibrate.evaluations.Evaluator`). The loss is the mean square of
the residuals at the target's own strain points (:func:`pembjax.calibrate.loss.grid_residuals`: q, and
eps_v when the target has it, each scaled by the target's range), of the model's mean curve over its
packings. The optimiser is Levenberg-Marquardt in z = log(theta / Table 1) with a Jacobian by forward
differences of the model on the scale of the fit (``fd_step``), Broyden updates after each trial and a
fresh difference Jacobian when a step finds no lower loss (``restarts``): the DEM is chaotic, so a
derivative of one trajectory does not describe how the mean curve moves (benchmarks/calibration.md).

Uncertainty (:mod:`pembjax.calibrate.intervals`): at the fit the test also runs on ``replicate_seeds``
packings the fit never used; with the model's own packings they give the packing scatter of the
residuals, and the 95 % interval of each parameter is the sandwich estimate of how far another draw of
model packings and target samples would move the fit; its Jacobian is by central differences on a wide
step (``fd_final``). A parameter whose interval is wider than a factor ``1 + identified_within`` either
way, or whose Jacobian column is within ``min_snr`` times its own noise (the chaos of the trajectories,
measured from the model packings' own differences), is reported ``identified: False``: the curves do
not fix it, and its interval is the linearised one, not a promise.
The replicate runs are also the check a laboratory would make: the fitted values through the production
test on fresh packings, beside the target (``check``).

Every run is stored under its key (``store_dir``): a killed calibration run again resumes where it
stopped and ends bit for bit where the uninterrupted run does.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from pembjax.calibrate.evaluations import Evaluator
from pembjax.calibrate.forward import NAMES, THETA_REF
from pembjax.calibrate.intervals import log_interval, noise_loss, sandwich
from pembjax.calibrate.loss import grid_residuals
from pembjax.calibrate.optim import levenberg_marquardt
from pembjax.calibrate.target import Target, make_packings
from pembjax.study import POROSITY

#: the version of the production calibration's result format
RESULT_VERSION = 1


@dataclass
class ProductionCalibration:
    """The outcome of :func:`calibrate_production` (theta = (kn [N/m], ks [N/m], mu [-]))."""
    theta: np.ndarray
    ci95: np.ndarray                 # (3, 2): [lo, hi]; for a parameter not identified, None on an open side
    identified: np.ndarray           # (3,) bool
    se_log: np.ndarray               # (3,) standard error of log theta (packing sandwich)
    theta0: np.ndarray
    loss: float
    loss0: float
    noise_loss: float                # the loss the packings' scatter alone leaves (intervals.noise_loss)
    history: list
    evaluations: int                 # parameter points evaluated (each: model_seeds x stresses runs)
    member_runs: int                 # production runs made by this call (not taken from the store)
    member_reused: int               # production runs taken from the store
    wall_time_s: float
    converged: bool
    seeds: dict                      # model, replicate
    confining: np.ndarray
    axial_strain: float
    n_particles: list
    target_samples: float
    dof: int
    curves: dict = field(default_factory=dict)    # the model's mean curves at the fit (S, R + 1)
    check: dict = field(default_factory=dict)     # the replicate packings' curves at the fit: mean, std
    member_particle_steps_per_s: float = 0.0      # the runs' rate: particle-steps / their wall time less compile
    jacobian_snr: np.ndarray = None               # (3,) |column| / its noise at the fit
    unload: dict = field(default_factory=dict)    # the loop's values: target, model (mean), check (mean, std)

    def to_json(self) -> dict:
        params = {n: dict(value=float(self.theta[i]), ci95=[None if x is None else float(x) for x in self.ci95[i]],
                          identified=bool(self.identified[i]),
                          range="95 % interval (packing sandwich)" if self.identified[i] else
                          "not identified: the loss at the fit's +-0.3 steps in log rose by less than the "
                          "packings' scatter on an open (null) side; a bound is that step",
                          se_log=float(self.se_log[i]),
                          jacobian_snr=None if self.jacobian_snr is None or not np.isfinite(self.jacobian_snr[i])
                          else float(self.jacobian_snr[i]))
                  for i, n in enumerate(NAMES)}
        return dict(format_version=RESULT_VERSION, model="production", parameters=params,
                    theta0=dict(zip(NAMES, map(float, self.theta0))), loss=self.loss, loss0=self.loss0,
                    noise_loss=self.noise_loss, evaluations=self.evaluations, member_runs=self.member_runs,
                    member_reused=self.member_reused, wall_time_s=self.wall_time_s, converged=self.converged,
                    seeds={k: list(map(int, v)) for k, v in self.seeds.items()},
                    confining_pa=[float(c) for c in self.confining], axial_strain=self.axial_strain,
                    n_particles=[int(n) for n in self.n_particles],
                    target_samples=None if math.isinf(self.target_samples) else self.target_samples,
                    interval=dict(method="packing sandwich (pembjax.calibrate.intervals)", dof=self.dof),
                    member_particle_steps_per_s=self.member_particle_steps_per_s, history=self.history,
                    check={k: np.asarray(v).tolist() for k, v in self.check.items()},
                    unload={k: {c: np.asarray(x).tolist() for c, x in v.items()} if isinstance(v, dict) else v
                            for k, v in self.unload.items()})


def _packings(size, seeds, cache_dir, backend, log) -> dict:
    """{seed: (pos, radii)}: the packings of ``seeds`` by radius expansion, cached in ``cache_dir``; the
    ones not cached yet are made in parallel on ``backend`` (each worker writes its cache file)."""
    if cache_dir and backend is not None and backend.workers > 1:
        from pembjax import parallel
        from pembjax.calibrate.target import cached_packing
        todo = [s for s in seeds if cached_packing(size, s, cache_dir) is None]
        if todo:
            log(f"making packings {todo} ({size * 1e3:g} mm, radius expansion) on {backend.workers} workers")
        tasks = [parallel.Task(name=f"packing-{s}", fn=make_packings, args=(size, (s,), POROSITY, cache_dir),
                               cost=1.0, data=dict(seed=s)) for s in todo]
        for task, _, err in parallel.run(backend, tasks):
            if err is not None:
                raise err
            log(f"packing {task.data['seed']} made")
    return dict(zip(seeds, make_packings(size, seeds, cache_dir=cache_dir)))


def unload_columns(target: Target) -> list:
    """Which of the unload-reload loop's values (``poisson``, ``modulus``) the target has at every stress."""
    return target.unload_values


def unload_residuals(target: Target, confining, curves: dict, cols: list, weight: float) -> np.ndarray:
    """The loop's residuals of one packing's runs: per value in ``cols`` and stress, sqrt(weight) x
    (model - target) / |target| (relative, as the curves are scaled by their range); empty without a loop."""
    out = []
    for c in cols:
        for k, s3 in enumerate(confining):
            t = target.unload[float(s3)][c]
            out.append(math.sqrt(weight) * (float(curves[f"unload_{c}"][k]) - t) / (abs(t) or 1.0))
    return np.array(out)


def _mean_curves(per: list) -> dict:
    n = min(c["eps_a"].shape[1] for c in per)
    out = {k: np.mean([c[k][:, :n] for c in per], axis=0) for k in ("eps_a", "q", "eps_v")}
    for k in ("unload_poisson", "unload_modulus"):
        if all(k in c for c in per):
            out[k] = np.mean([c[k] for c in per], axis=0)
    return out


def calibrate_production(target: Target, *, theta0: Sequence[float] | None = None, size: float = 0.2,
                         model_seeds: Sequence[int] = (0, 1, 2), replicate_seeds: Sequence[int] = (3, 4, 5, 6, 7, 8),
                         target_samples: float = 1, w_v: float | None = None, iters: int = 15, restarts: int = 2,
                         fd_step: float = 0.1, fd_final: float = 0.3, max_step: float = 0.3, rtol: float = 1e-3,
                         noise_stop: float = 0.1, min_snr: float = 3.0,
                         identified_within: float = 0.5, w_unload: float | None = None, backend=None,
                         store_dir: str | None = None,
                         cache_dir: str | None = None, biaxial: dict | None = None,
                         log: Callable[[str], None] | None = None) -> ProductionCalibration:
    """Fit (kn, ks, mu) to ``target`` with the production biaxial test as the model (see the module).

    theta0: the start (default Table 1); size [m]: the samples' side; model_seeds: the packings of the
    model (at least 1); replicate_seeds: packings run only at the fit, for the interval and the check
    (with the model's, at least 3 in all); target_samples: how many samples the target's curves average
    (a laboratory's specimens per stress; ``inf`` for a noise-free target); w_v: the weight of eps_v
    (None: 1 when the target has it, else 0); iters: LM iterations; restarts: fresh difference Jacobians
    when LM stalls; fd_step: the difference step in log theta; max_step: the largest LM step in log theta;
    rtol, noise_stop: a step lowering the loss by less than ``rtol`` x the loss or ``noise_stop`` x the
    loss the packings' scatter alone leaves (estimated from the model's packings at the new point) ends
    the fit, and so does a stall once the loss is below that scatter's (no restart there: the rest is
    noise); identified_within: see the module; w_unload: the weight of each unload-reload residual, when
    the target has a loop (:func:`unload_residuals`; None: the number of target points per stress, so
    that a relative misfit of nu_ur counts as much as the same misfit along a whole curve); backend: a :mod:`pembjax.parallel` backend (None: in this process); store_dir: where every
    run is stored (None: nowhere, no resume); cache_dir: the packings' cache; biaxial: other keywords of
    :func:`pembjax.scenes.biaxial.biaxial_test`; log: a function for progress lines.
    """
    t_start = time.perf_counter()
    log = log or (lambda s: None)
    model_seeds, replicate_seeds = [int(s) for s in model_seeds], [int(s) for s in replicate_seeds]
    if not model_seeds or set(model_seeds) & set(replicate_seeds):
        raise ValueError("model_seeds must be non-empty and disjoint from replicate_seeds")
    if len(model_seeds) + len(replicate_seeds) < 3:
        raise ValueError("the interval needs at least 3 packings (model_seeds + replicate_seeds)")
    if not target_samples > 0:
        raise ValueError(f"target_samples must be > 0; got {target_samples!r}")
    confining = target.confining
    window = float(min(np.max(c[0]) for c in target.curves.values()))
    run_strain = window * 1.02                         # the last record reaches past the target's last point
    th0 = np.array(THETA_REF if theta0 is None else theta0, float)
    z = np.log(th0 / THETA_REF)
    seeds = model_seeds + replicate_seeds
    biaxial = dict(biaxial or {})
    ucols = unload_columns(target)
    if ucols:                                   # the model runs the target's loop
        u0 = target.unload[float(confining[0])]
        if not u0["at"] < window:
            raise ValueError(f"the target's unload-reload loop (at {u0['at']:g}) must start inside its curves' "
                             f"strain range (to {window:g})")
        biaxial["unload_reload"] = {**biaxial.get("unload_reload", {}), "at": u0["at"], "strain": u0["strain"]}
    if w_unload is None:
        w_unload = float(min(int(np.sum((c[0] > 0) & (c[0] <= window))) for c in target.curves.values()))
    t0 = time.perf_counter()
    packs = _packings(size, seeds, cache_dir, backend, log)
    log(f"packings {seeds} of {size * 1e3:g} mm ready ({time.perf_counter() - t0:.0f} s)")
    ev = Evaluator(packs, size, confining, run_strain, biaxial, store_dir=store_dir, backend=backend, log=log)
    n_eval = 0
    hist: list = []

    if w_v is None:
        w_v = 1.0 if all(v[2] is not None for v in target.curves.values()) else 0.0

    def residual_rows(per):
        return np.array([np.concatenate([np.asarray(grid_residuals(target, confining, c, window, w_v=w_v)),
                                         unload_residuals(target, confining, c, ucols, w_unload)]) for c in per])

    def values(zs, label):
        nonlocal n_eval
        thetas = [THETA_REF * np.exp(np.asarray(zz)) for zz in zs]
        per = ev.curves(thetas, model_seeds, label=label)
        n_eval += len(zs)
        out = []
        for p in per:
            R = residual_rows(p)
            r = R.mean(axis=0)
            out.append((float(np.mean(r ** 2)), r, R, p))
        return out

    def fd_points(zc):
        return [zc + fd_step * np.eye(3)[j] for j in range(3)]

    def fd_jacobian(rc, vals):
        return np.stack([(v[1] - rc) / fd_step for v in vals], axis=1)

    def record(it, L, zz, extra=None):
        th = THETA_REF * np.exp(zz)
        e = dict(iter=it, evals=n_eval, loss=L, kn=float(th[0]), ks=float(th[1]), mu=float(th[2]),
                 wall_s=time.perf_counter() - t_start, **(extra or {}))
        hist.append(e)
        log(f"it {it} (evaluations {n_eval}): loss {L:.4g}, kn {th[0]:.4g}, ks {th[1]:.4g}, mu {th[2]:.4g} "
            f"[{e['wall_s']:.0f} s]")

    def _noise(R_):        # the scatter's loss estimated from the model's own packings (0 with one)
        return noise_loss(R_, n_model=len(model_seeds), n_target=target_samples) if len(R_) > 1 else 0.0

    first = values([z] + fd_points(z), "start + difference Jacobian")
    L, r, R, per = first[0]
    J = fd_jacobian(r, first[1:])
    loss0 = L
    record(0, L, z)
    lm = levenberg_marquardt(1e-3, max_step=max_step, secant=True)
    state = lm.init(z, (L, r, J))
    last: list = []

    def value(zt):
        (Lt, rt, Rt, pt), = values([np.asarray(zt)], f"it {len(hist)} trial")
        last[:] = [np.asarray(zt), Lt, rt, Rt, pt]
        return Lt, rt, None

    converged = False
    for it in range(1, int(iters) + 1):
        _, state = lm.update(value, state, z)
        small = False
        if state.accepted:
            zt, Lt, rt, Rt, pt = last
            # a decrease below a fraction of the loss the packings' scatter leaves is no information
            small = (L - Lt) < max(rtol * L, noise_stop * _noise(Rt))
            z, L, r, R, per = zt, Lt, rt, Rt, pt
        record(it, L, z, dict(accepted=bool(state.accepted), noise_loss=_noise(R)))
        if not state.accepted or small:
            if restarts > 0 and it < iters and L > _noise(R):   # at the noise floor a stall is the answer
                restarts -= 1
                vals = values(fd_points(z), f"it {it} restart: difference Jacobian")
                J = fd_jacobian(r, vals)
                state = lm.init(z, (L, r, J))
                hist[-1]["restart"] = True
                continue
            converged = True
            break
    # the interval: central differences at the fit on a wider step (a forward difference of 0.1 in a
    # weakly seen direction is mostly the chaos of the trajectories: measured at 200 mm, ks's column then
    # points 80 deg away from the central one on +-0.3), with the column's noise from the packings' own
    # differences, and the replicate packings at the fit
    steps = [z + sgn * fd_final * np.eye(3)[j] for j in range(3) for sgn in (1.0, -1.0)]
    per_fd = ev.curves([THETA_REF * np.exp(zz) for zz in steps], model_seeds, label="central differences at the fit")
    n_eval += len(steps)
    R_fd = [residual_rows(p) for p in per_fd]             # steps (+, -) per parameter
    cols = [(R_fd[2 * j] - R_fd[2 * j + 1]) / (2 * fd_final) for j in range(3)]
    J = np.stack([c.mean(axis=0) for c in cols], axis=1)
    col_noise = np.array([np.linalg.norm(c.std(axis=0, ddof=1)) / math.sqrt(len(c)) if len(c) > 1 else 0.0
                          for c in cols])
    snr = np.full(3, np.inf)                       # one model packing: no noise estimate, no test
    np.divide(np.linalg.norm(J, axis=0), col_noise, out=snr, where=col_noise > 0)
    rep = ev.curves([THETA_REF * np.exp(z)], replicate_seeds, label="replicate packings at the fit")[0] \
        if replicate_seeds else []
    R_all = np.vstack([R] + ([residual_rows(rep)] if rep else []))
    sw = sandwich(J, R_all, n_model=len(model_seeds), n_target=target_samples)
    ci = log_interval(z, sw["half_width"], THETA_REF)
    identified = (sw["half_width"] <= math.log1p(identified_within)) & (snr >= min_snr)
    # a parameter the data do not determine gets the range they leave, not the linearised interval: on
    # each side the step of the central differences (+-fd_final) bounds it when the loss rose there by at
    # least the loss the packings' scatter alone leaves; otherwise that side is open (None)
    nl = noise_loss(R_all, n_model=len(model_seeds), n_target=target_samples)
    fd_loss = np.array([[float(np.mean(R_fd[2 * j + k].mean(axis=0) ** 2)) for k in (1, 0)]
                        for j in range(3)])                    # (3, 2): the loss at z - step, z + step
    ci = ci.astype(object)
    for j in np.flatnonzero(~identified):
        for side, sgn in ((0, -1.0), (1, 1.0)):
            ci[j, side] = float(THETA_REF[j] * math.exp(z[j] + sgn * fd_final)) if fd_loss[j, side] - L >= nl else None
    theta = THETA_REF * np.exp(z)
    check = {}
    if rep:
        n = min(c["q"].shape[1] for c in rep)
        q = np.array([c["q"][:, :n] for c in rep])
        check = dict(seeds=replicate_seeds, eps_a=_mean_curves(rep)["eps_a"], q_mean=q.mean(axis=0),
                     q_std=q.std(axis=0, ddof=1) if len(rep) > 1 else np.zeros_like(q[0]),
                     peak_q=np.array([c["peak_q"] for c in rep]))
    curves = _mean_curves(per)
    unload = {}
    if ucols:
        unload = dict(columns=list(ucols), at=float(biaxial["unload_reload"]["at"]),
                      strain=float(biaxial["unload_reload"]["strain"]),
                      target={c: [target.unload[float(s3)][c] for s3 in confining] for c in ucols},
                      model={c: curves[f"unload_{c}"] for c in ucols})
        if rep:
            unload["check_mean"] = {c: np.mean([p[f"unload_{c}"] for p in rep], axis=0) for c in ucols}
            unload["check_std"] = {c: np.std([p[f"unload_{c}"] for p in rep], axis=0, ddof=1) if len(rep) > 1
                                   else np.zeros(len(confining)) for c in ucols}
    stepping = ev.member_wall_s - ev.member_compile_s
    rate = ev.member_particle_steps / stepping if stepping > 0 else 0.0
    return ProductionCalibration(
        theta=theta, ci95=ci, identified=identified, se_log=sw["se"], theta0=th0, loss=L, loss0=loss0,
        noise_loss=nl, history=hist,
        evaluations=n_eval, member_runs=ev.member_runs, member_reused=ev.member_reused,
        wall_time_s=time.perf_counter() - t_start, converged=converged,
        seeds=dict(model=model_seeds, replicate=replicate_seeds), confining=confining, axial_strain=window,
        n_particles=[len(packs[s][1]) for s in seeds], target_samples=float(target_samples), dof=sw["dof"],
        curves=curves, check=check, member_particle_steps_per_s=rate, jacobian_snr=snr, unload=unload)
