"""Calibration of the DEM contact parameters (kn, ks, mu) from biaxial curves.

- :mod:`pembjax.calibrate.production` -- the default workflow: :func:`calibrate_production`, the
  production biaxial test as the model, secant Levenberg-Marquardt, 95 % intervals from the packings'
  scatter (:mod:`pembjax.calibrate.intervals`), every run stored (:mod:`pembjax.calibrate.evaluations`)

- :mod:`pembjax.calibrate.forward` -- the differentiable forward model (batched biaxial scenes ->
  q(eps_a), eps_v(eps_a)): :func:`make_problem`, :func:`production_problem` (matched to the production
  biaxial test), :func:`make_forward`, :func:`simulate`
- :mod:`pembjax.calibrate.target` -- target curves (CSV, in-silico from the forward model or from the
  production biaxial test on other packings, :func:`production_target`) and the cached sample packings
- :mod:`pembjax.calibrate.loss` -- residuals, losses and their jitted derivatives; the macro-mode objective
- :mod:`pembjax.calibrate.optim` -- Levenberg-Marquardt as an optax-style transform, Gauss-Newton errors
- :mod:`pembjax.calibrate.fit` -- the fits: :func:`calibrate` (kn, ks, mu) and :func:`fit_friction_angle` (mu)
"""
from pembjax.calibrate.fit import CalibrationResult, calibrate, fit_friction_angle
from pembjax.calibrate.forward import (NAMES, TABLE1, THETA_REF, BiaxialProblem, check_aux, make_forward,
                                       make_problem, production_problem, simulate)
from pembjax.calibrate.loss import (grid_residuals, loss_from_residuals, make_residuals, make_value,
                                    make_value_and_grad, packing_whitening, peak_friction_angle,
                                    residuals_of_curves, whitening_of_residuals)
from pembjax.calibrate.production import ProductionCalibration, calibrate_production
from pembjax.calibrate.optim import LevenbergMarquardt, LMState, gauss_newton_se, levenberg_marquardt
from pembjax.calibrate.target import (Target, TargetError, load_target_csv, make_packings, production_target,
                                      sample_cache_key, target_from_simulation)

__all__ = ["NAMES", "TABLE1", "THETA_REF", "BiaxialProblem", "CalibrationResult", "LMState", "LevenbergMarquardt",
           "ProductionCalibration", "Target", "TargetError", "calibrate", "calibrate_production", "check_aux", "fit_friction_angle", "gauss_newton_se", "grid_residuals",
           "levenberg_marquardt", "load_target_csv", "loss_from_residuals", "make_forward", "make_packings",
           "make_problem", "make_residuals", "make_value", "make_value_and_grad", "packing_whitening",
           "peak_friction_angle",
           "production_problem", "production_target", "residuals_of_curves", "sample_cache_key", "simulate",
           "target_from_simulation", "whitening_of_residuals"]
