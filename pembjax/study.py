"""The reference study's stated values, in one place: Table 1 and the fill's grading.

Liu, Xu & Zhou (2022), *Advances in Civil Engineering*, doi:10.1155/2022/7218904: its Table 1 and the
numbers of its sections 2.2.5-2.2.6. SI units; 2D disks of unit thickness, as in PFC2D.
Every layer (dem, samples, scenes, calibrate, peers, the CLI) takes its defaults from here, so that a
change of the study's values is one edit. This module imports nothing from pembjax.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

# Table 1 (per-particle stiffnesses, combined in series per contact as in eq. 3).
KN = 2.25e7          # N/m, particle normal stiffness
KS = 1.5e7           # N/m, particle shear stiffness
MU = 0.7             # -, particle friction coefficient
DENSITY = 7600.0     # kg/m^3, particle density
DAMPING = 0.7        # -, PFC local damping coefficient
DT = 2.1e-5          # s, time step of the study's trapdoor runs
GRAVITY = 9.81       # m/s^2

# The fill and its state.
DIAMETERS = (0.003, 0.004, 0.005)   # m, 1:1:1 by volume (by area in 2D)
STUDY_DIAMETERS = DIAMETERS          # the name the samples and scenes have used
POROSITY = 0.18                      # -, target porosity of every sample
INITIAL_POROSITY = 0.59              # -, porosity of a lift before compaction
CONFINING_PA = (20e3, 30e3, 40e3)    # Pa, the biaxial tests' confining stresses
PILE_WIDTH = 0.1                     # m, pile (cap) width b
DELTA_MAX_1A = 0.01725               # m, trapdoor displacement of reference case 1A


def polydisperse_radii(n: int, diameters: ArrayLike = DIAMETERS, area_fractions: ArrayLike | None = None,
                       seed: int = 0) -> np.ndarray:
    """``n`` radii [m] drawn so that each diameter class holds the given share of the solid *area*.

    Equal area shares (the study's 1:1:1 "by volume" in 2D) mean number fractions proportional to
    1 / d^2. The counts are rounded deterministically and shuffled with ``seed``.
    """
    d = np.asarray(diameters, dtype=float)
    if np.any(d <= 0):
        raise ValueError(f"diameters must be > 0 m; got {diameters}")
    a = np.full(len(d), 1.0 / len(d)) if area_fractions is None else np.asarray(area_fractions, float)
    if a.shape != d.shape or np.any(a < 0) or not np.isclose(a.sum(), 1.0):
        raise ValueError("area_fractions must be non-negative, one per diameter, summing to 1")
    w = a / d ** 2
    frac = w / w.sum()
    counts = np.floor(frac * n).astype(int)
    rest = n - counts.sum()
    order = np.argsort(-(frac * n - counts))
    counts[order[:rest]] += 1
    r = np.repeat(d / 2, counts)
    np.random.default_rng(seed).shuffle(r)
    return r
