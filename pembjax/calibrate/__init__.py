"""Calibration of the DEM contact parameters (kn, ks, mu) against biaxial tests.

The calibration (``pembjax calibrate``):

- :mod:`pembjax.calibrate.production` -- :func:`calibrate_production`: the production biaxial test as the
  model, secant Levenberg-Marquardt, 95 % intervals from the packings' scatter
  (:mod:`pembjax.calibrate.intervals`), every run stored (:mod:`pembjax.calibrate.evaluations`); its result,
  :class:`ProductionCalibration`, in :mod:`pembjax.calibrate.production_result`
- :mod:`pembjax.calibrate.options` -- the parameters (Table 1) and the options objects: :class:`BiaxialModel`,
  :class:`FitOptions`, :class:`IntervalOptions`
- :mod:`pembjax.calibrate.target` -- target curves (the CSV format, with an optional unload-reload loop)
- :mod:`pembjax.calibrate.macro` -- macroscopic targets: the friction angle by eq. 4, E50, the dilatancy
  angle, nu_ur and E_ur of a loop
- :mod:`pembjax.calibrate.residuals` -- the residual rows of both kinds of target
- :mod:`pembjax.calibrate.insilico` -- in-silico targets of both kinds from the production test
- :mod:`pembjax.calibrate.report` -- the history CSV and the figures of a fit

The gradient-based research path (``pembjax calibrate-gradient``):

- :mod:`pembjax.calibrate.forward` -- the differentiable forward model (batched biaxial scenes ->
  q(eps_a), eps_v(eps_a)): :func:`make_problem`, :func:`matched_problem` (matched to the production
  biaxial test), :func:`make_forward`; :mod:`pembjax.calibrate.simulation` -- :func:`simulate`,
  :func:`check_aux`, :func:`target_from_simulation` (one run of it)
- :mod:`pembjax.calibrate.loss` -- residuals, losses and their jitted derivatives; the smooth peak angle
- :mod:`pembjax.calibrate.optim` -- Levenberg-Marquardt as an optax-style transform (both paths use it)
- :mod:`pembjax.calibrate.fit` -- :func:`calibrate` (kn, ks, mu) and :func:`fit_friction_angle` (mu)

The packings both paths run on are made and cached by :mod:`pembjax.samples.packings`.
"""

from pembjax.calibrate.fit import CalibrationResult, calibrate, fit_friction_angle
from pembjax.calibrate.forward import BiaxialProblem, make_forward, make_problem, matched_problem
from pembjax.calibrate.insilico import curves_target, macro_target
from pembjax.calibrate.loss import (
    grid_residuals,
    loss_from_residuals,
    make_residuals,
    make_value,
    make_value_and_grad,
    packing_whitening,
    peak_friction_angle,
    residuals_of_curves,
    whitening_of_residuals,
)
from pembjax.calibrate.macro import MacroTarget, MacroValue, load_macro_csv, phi_target
from pembjax.calibrate.optim import LevenbergMarquardt, LMState, gauss_newton_se, levenberg_marquardt
from pembjax.calibrate.options import (
    NAMES,
    TABLE1,
    THETA_REF,
    BiaxialModel,
    FitOptions,
    IntervalOptions,
    biaxial_default,
    parse_fix,
)
from pembjax.calibrate.production import calibrate_production
from pembjax.calibrate.production_result import ProductionCalibration
from pembjax.calibrate.simulation import check_aux, simulate, target_from_simulation
from pembjax.calibrate.target import Target, TargetError, load_replicates, load_target_csv, truncate
from pembjax.samples.packings import make_packings

__all__ = [
    "NAMES",
    "TABLE1",
    "THETA_REF",
    "BiaxialModel",
    "BiaxialProblem",
    "CalibrationResult",
    "FitOptions",
    "IntervalOptions",
    "LMState",
    "LevenbergMarquardt",
    "MacroTarget",
    "MacroValue",
    "ProductionCalibration",
    "Target",
    "TargetError",
    "biaxial_default",
    "calibrate",
    "calibrate_production",
    "check_aux",
    "curves_target",
    "fit_friction_angle",
    "gauss_newton_se",
    "grid_residuals",
    "levenberg_marquardt",
    "load_macro_csv",
    "load_replicates",
    "load_target_csv",
    "loss_from_residuals",
    "macro_target",
    "make_forward",
    "make_packings",
    "make_problem",
    "make_residuals",
    "make_value",
    "make_value_and_grad",
    "matched_problem",
    "packing_whitening",
    "parse_fix",
    "peak_friction_angle",
    "phi_target",
    "residuals_of_curves",
    "simulate",
    "target_from_simulation",
    "truncate",
    "whitening_of_residuals",
]
