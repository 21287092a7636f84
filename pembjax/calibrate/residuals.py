"""The residual rows of the production calibration's two kinds of target, one row per model packing.

- :class:`CurveResiduals`: curves (:class:`pembjax.calibrate.target.Target`): q and eps_v at the target's
  own points (:func:`pembjax.calibrate.loss.grid_residuals`) and the loop's values when it has one
  (:func:`unload_residuals`); the model runs past the curves' last point;
- :class:`MacroResiduals`: macro values (:class:`pembjax.calibrate.macro.MacroTarget`), relative; the model
  runs to the runs' strain (default :data:`MACRO_STRAIN`), past the peak.

Each has ``confining``, ``run_strain``, ``options`` (keywords of the biaxial test, e.g. the loop),
``sees`` (the parameters it can fix), ``target_cov`` (the laboratory's own uncertainty, or None),
``rows(per)`` and ``summary(per, rep)``.
"""

from __future__ import annotations

import math
from typing import Optional, Union

import numpy as np

from pembjax.calibrate.loss import grid_residuals
from pembjax.calibrate.macro import MacroTarget, macro_residuals, macro_values, peak_at_end, target_covariance
from pembjax.calibrate.options import FitOptions
from pembjax.calibrate.target import Target, check_loop_inside

#: the runs' final axial strain for a macro target [-]: past the peak of q at 200 mm (1.3-2 % at Table 1)
MACRO_STRAIN = 0.03


def unload_residuals(target: Target, confining, curves: dict, cols: list, weight: float) -> np.ndarray:
    """The loop's residuals of one packing's runs: per value in ``cols`` and stress, sqrt(weight) x
    (model - target) / |target| (relative, as the curves are scaled by their range); empty without a loop."""
    out = []
    for c in cols:
        for k, s3 in enumerate(confining):
            t = target.unload[float(s3)][c]
            out.append(math.sqrt(weight) * (float(curves[f"unload_{c}"][k]) - t) / (abs(t) or 1.0))
    return np.array(out)


class CurveResiduals:
    """Residual rows of a curves target (q, eps_v at its points; the loop's values when it has one)."""

    kind = "curves"

    def __init__(self, target: Target, fit: FitOptions, strain: Optional[float] = None):
        self.target = target
        self.confining = target.confining
        self.window = target.strain_window
        self.run_strain = float(strain) if strain is not None else self.window * 1.02  # past the last point
        self.w_v = (
            fit.w_v if fit.w_v is not None else (1.0 if all(v[2] is not None for v in target.curves.values()) else 0.0)
        )
        self.ucols = target.unload_values
        self.options = {}
        if self.ucols:  # the model runs the target's loop
            check_loop_inside(target)
            u0 = target.unload[float(self.confining[0])]
            self.options["unload_reload"] = dict(at=u0["at"], strain=u0["strain"])
        self.w_unload = (
            fit.w_unload
            if fit.w_unload is not None
            else float(min(int(np.sum((c[0] > 0) & (c[0] <= self.window))) for c in target.curves.values()))
        )
        self.sees = target.sees
        self.target_cov = None

    def rows(self, per: list) -> np.ndarray:
        return np.array(
            [
                np.concatenate(
                    [
                        np.asarray(grid_residuals(self.target, self.confining, c, self.window, w_v=self.w_v)),
                        unload_residuals(self.target, self.confining, c, self.ucols, self.w_unload),
                    ]
                )
                for c in per
            ]
        )

    def summary(self, per: list, rep: list) -> tuple:
        """(unload, macro) of the result."""
        if not self.ucols:
            return {}, {}
        loop = self.options["unload_reload"]
        mean = mean_curves(per)
        unload = dict(
            columns=list(self.ucols),
            at=float(loop["at"]),
            strain=float(loop["strain"]),
            target={c: [self.target.unload[float(s3)][c] for s3 in self.confining] for c in self.ucols},
            model={c: mean[f"unload_{c}"] for c in self.ucols},
        )
        if rep:
            unload["check_mean"] = {c: np.mean([p[f"unload_{c}"] for p in rep], axis=0) for c in self.ucols}
            unload["check_std"] = {
                c: np.std([p[f"unload_{c}"] for p in rep], axis=0, ddof=1)
                if len(rep) > 1
                else np.zeros(len(self.confining))
                for c in self.ucols
            }
        return unload, {}


class MacroResiduals:
    """Residual rows of a macro target: (model - target) / scale per value (:func:`macro_residuals`)."""

    kind = "macro"

    def __init__(self, target: MacroTarget, strain: Optional[float] = None):
        self.target = target
        self.confining = np.array(target.confining)
        self.run_strain = float(MACRO_STRAIN if strain is None else strain)
        self.options = {}
        if target.loop:
            if not target.loop["at"] < self.run_strain:
                raise ValueError(
                    f"the target's unload-reload loop (at {target.loop['at']:g}) must start before "
                    f"the runs' final strain ({self.run_strain:g})"
                )
            self.options["unload_reload"] = dict(at=target.loop["at"], strain=target.loop["strain"])
        self.sees = target.sees
        self.target_cov = target_covariance(target) if target.has_sd.any() else None
        self.rows_with_sd = target.has_sd
        self.peaks_at_end = 0

    def rows(self, per: list) -> np.ndarray:
        self.peaks_at_end += sum(peak_at_end(c) for c in per)
        return np.array([macro_residuals(self.target, c) for c in per])

    def summary(self, per: list, rep: list) -> tuple:
        model = np.array([macro_values(self.target, c) for c in per])
        check = np.array([macro_values(self.target, c) for c in rep]) if rep else None
        values = []
        for i, v in enumerate(self.target.values):
            d = dict(quantity=v.quantity, sigma3=v.sigma3, target=v.value, sd=v.sd, model=float(model[:, i].mean()))
            if check is not None:
                d.update(
                    check_mean=float(check[:, i].mean()),
                    check_std=float(check[:, i].std(ddof=1)) if len(check) > 1 else 0.0,
                )
            values.append(d)
        return {}, dict(values=values, runs_peak_at_end=int(self.peaks_at_end), loop=dict(self.target.loop))


def residuals_for(target: Union[Target, MacroTarget], fit: FitOptions, strain: Optional[float] = None):
    """The residual rows of ``target``: :class:`CurveResiduals` or :class:`MacroResiduals`."""
    if isinstance(target, MacroTarget):
        return MacroResiduals(target, strain)
    return CurveResiduals(target, fit, strain)


def mean_curves(per: list) -> dict:
    n = min(c["eps_a"].shape[1] for c in per)
    out = {k: np.mean([c[k][:, :n] for c in per], axis=0) for k in ("eps_a", "q", "eps_v")}
    for k in ("unload_poisson", "unload_modulus"):
        if all(k in c for c in per):
            out[k] = np.mean([c[k] for c in per], axis=0)
    return out
