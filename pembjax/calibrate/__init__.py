"""Calibration of the DEM contact parameters (kn, ks, mu) from biaxial curves by gradients.

See :mod:`pembjax.calibrate.biaxial_fit` for the forward model, the loss and the optimisers.
"""
from pembjax.calibrate.biaxial_fit import (NAMES, TABLE1, THETA_REF, BiaxialProblem, CalibrationResult, Target,
                                           TargetError, calibrate, fit_friction_angle, gauss_newton_se,
                                           load_target_csv, make_forward, make_packings, make_problem,
                                           make_residuals, make_value, make_value_and_grad, peak_friction_angle,
                                           simulate, target_from_simulation)

__all__ = ["NAMES", "TABLE1", "THETA_REF", "BiaxialProblem", "CalibrationResult", "Target", "TargetError",
           "calibrate", "fit_friction_angle", "gauss_newton_se", "load_target_csv", "make_forward",
           "make_packings", "make_problem", "make_residuals", "make_value", "make_value_and_grad",
           "peak_friction_angle", "simulate", "target_from_simulation"]
