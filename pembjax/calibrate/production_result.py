"""The result of the production calibration: :class:`ProductionCalibration` (what
:func:`pembjax.calibrate.production.calibrate_production` returns), its JSON form
(:meth:`ProductionCalibration.to_json`, format :data:`RESULT_VERSION`) and :data:`ESTIMATE_METHODS`, the
description of each estimate that form carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pembjax.calibrate.options import NAMES

#: the version of the production calibration's result format (2: ``held``, ``target_kind``, ``macro``,
#: ``estimate`` and ``estimates``)
RESULT_VERSION = 2

#: how each estimate of :data:`pembjax.calibrate.options.ESTIMATES` is made (IntervalOptions.estimate chooses
#: which one is ``parameters``)
ESTIMATE_METHODS = {
    "all_packings": "one Gauss-Newton step from the Levenberg-Marquardt fit on the mean residuals of every "
    "packing run at the fit (model and replicates), along the identified parameters; its "
    "interval: the packing sandwich for a model mean of that many packings",
    "model_packings": "the Levenberg-Marquardt fit of the model packings' mean curve; its interval: the packing "
    "sandwich for a model mean of the model packings",
}


@dataclass
class ProductionCalibration:
    """The outcome of :func:`pembjax.calibrate.production.calibrate_production` (theta = (kn [N/m], ks [N/m],
    mu [-]))."""

    theta: np.ndarray
    ci95: np.ndarray  # (3, 2): [lo, hi]; None on an open side (not identified) or held
    identified: np.ndarray  # (3,) bool
    held: np.ndarray  # (3,) bool: not fitted (fix, or not seen by a macro target)
    se_log: np.ndarray  # (3,) standard error of log theta (packing sandwich; 0 when held)
    theta0: np.ndarray
    loss: float
    loss0: float
    noise_loss: float  # the loss the packings' scatter alone leaves (intervals.noise_loss)
    history: list
    evaluations: int  # parameter points evaluated (each: model_seeds x stresses runs)
    member_runs: int  # production runs made by this call (not taken from the store)
    member_reused: int  # production runs taken from the store
    wall_time_s: float
    converged: bool
    seeds: dict  # model, replicate
    confining: np.ndarray
    axial_strain: float
    n_particles: list
    target_samples: float
    dof: int
    target_kind: str = "curves"  # "curves" or "macro"
    curves: dict = field(default_factory=dict)  # the model's mean curves at the fit (S, R + 1)
    check: dict = field(default_factory=dict)  # the replicate packings' curves at the fit: mean, std
    member_particle_steps_per_s: float = 0.0  # the runs' rate: particle-steps / their wall time less compile
    jacobian_snr: np.ndarray = None  # (3,) |column| / its noise at the fit
    unload: dict = field(default_factory=dict)  # the loop's values: target, model (mean), check (mean, std)
    macro: dict = field(default_factory=dict)  # per value: target, sd, model (mean), check (mean, std)
    estimate: str = "model_packings"  # which of options.ESTIMATES theta / ci95 are
    estimates: dict = field(default_factory=dict)  # every estimate made: {name: {packings, parameters}}

    def _range(self, i: int) -> str:
        if self.held[i]:
            return "held: not fitted (given by --fix, or not seen by the target's values); no interval"
        if self.identified[i]:
            return "95 % interval (packing sandwich)"
        return (
            "not identified: the loss at the fit's +-0.3 steps in log rose by less than the packings' "
            "scatter on an open (null) side; a bound is that step"
        )

    def to_json(self) -> dict:
        params = {
            n: dict(
                value=float(self.theta[i]),
                ci95=[None if x is None else float(x) for x in self.ci95[i]],
                identified=bool(self.identified[i]),
                held=bool(self.held[i]),
                range=self._range(i),
                se_log=float(self.se_log[i]),
                jacobian_snr=None
                if self.jacobian_snr is None or not np.isfinite(self.jacobian_snr[i])
                else float(self.jacobian_snr[i]),
            )
            for i, n in enumerate(NAMES)
        }
        return dict(
            format_version=RESULT_VERSION,
            model="production",
            target_kind=self.target_kind,
            parameters=params,
            theta0=dict(zip(NAMES, map(float, self.theta0))),
            loss=self.loss,
            loss0=self.loss0,
            noise_loss=self.noise_loss,
            evaluations=self.evaluations,
            member_runs=self.member_runs,
            member_reused=self.member_reused,
            wall_time_s=self.wall_time_s,
            converged=self.converged,
            seeds={k: list(map(int, v)) for k, v in self.seeds.items()},
            confining_pa=[float(c) for c in self.confining],
            axial_strain=self.axial_strain,
            n_particles=[int(n) for n in self.n_particles],
            target_samples=None if math.isinf(self.target_samples) else self.target_samples,
            interval=dict(method="packing sandwich (pembjax.calibrate.intervals)", dof=self.dof),
            member_particle_steps_per_s=self.member_particle_steps_per_s,
            history=self.history,
            check={k: np.asarray(v).tolist() for k, v in self.check.items()},
            unload={
                k: {c: np.asarray(x).tolist() for c, x in v.items()} if isinstance(v, dict) else v
                for k, v in self.unload.items()
            },
            macro=self.macro,
            estimate=dict(name=self.estimate, method=ESTIMATE_METHODS[self.estimate]),
            estimates=self.estimates,
        )
