"""Quasi-static checks of the trapdoor lowering (module docstring of :mod:`pembjax.scenes.trapdoor`).

* the inertial number I = (v / h) d_mean / sqrt(gamma h / rho);
* the free-fall lag L = v^2 / (2 (1 - alpha) g): with local damping alpha a disk released from rest
  accelerates at (1 - alpha) g at most, so it trails a door that starts at speed v by up to L;

and the speeds that give a target I or L. Plain numbers (SI units), no DEM.
"""

from __future__ import annotations

import numpy as np

from pembjax.study import DAMPING, DENSITY, GRAVITY


def inertial_number(speed: float, h: float, d_mean: float, unit_weight: float, density: float = DENSITY) -> float:
    """I = (v / h) d / sqrt(gamma h / rho) (quasi-static for I << 1e-3)."""
    return float(speed / h * d_mean / np.sqrt(unit_weight * h / density))


def free_fall_lag(speed: float, damping: float = DAMPING, gravity: float = GRAVITY) -> float:
    """L = v^2 / (2 (1 - alpha) g) [m]: how far a disk released from rest trails a door moving at v."""
    return float(speed**2 / (2.0 * (1.0 - damping) * gravity))


def speed_for_lag(lag: float, damping: float = DAMPING, gravity: float = GRAVITY) -> float:
    """Speed [m/s] whose free-fall lag is ``lag`` [m]."""
    return float(np.sqrt(2.0 * (1.0 - damping) * gravity * lag))


def speed_for_inertial_number(I: float, h: float, d_mean: float, unit_weight: float, density: float = DENSITY) -> float:
    """Trapdoor speed [m/s] that gives the inertial number ``I``."""
    return float(I * h * np.sqrt(unit_weight * h / density) / d_mean)
