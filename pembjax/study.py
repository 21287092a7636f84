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
KN = 2.25e7  # N/m, particle normal stiffness
KS = 1.5e7  # N/m, particle shear stiffness
MU = 0.7  # -, particle friction coefficient
DENSITY = 7600.0  # kg/m^3, particle density
DAMPING = 0.7  # -, PFC local damping coefficient
DT = 2.1e-5  # s, time step of the study's trapdoor runs
GRAVITY = 9.81  # m/s^2

# The fill and its state.
DIAMETERS = (0.003, 0.004, 0.005)  # m, 1:1:1 by volume (by area in 2D)
STUDY_DIAMETERS = DIAMETERS  # the name the samples and scenes have used
POROSITY = 0.18  # -, target porosity of every sample
INITIAL_POROSITY = 0.59  # -, porosity of a lift before compaction
CONFINING_PA = (20e3, 30e3, 40e3)  # Pa, the biaxial tests' confining stresses
PILE_WIDTH = 0.1  # m, pile (cap) width b
DELTA_MAX_1A = 0.01725  # m, trapdoor displacement of reference case 1A

# The study's results (its text; the figures are not available): what pembjax's runs are compared with.
FRICTION_ANGLE_DEG = 24.4  # deg, biaxial test at 200 mm, eq. 4 (c = 0)
MACRO_FRICTION_ANGLE_DEG = 24.0  # deg, the macroscopic target the study calibrated towards
UNIT_WEIGHT = 62e3  # N/m^3, the macroscopic unit weight target (the arching models' gamma)
UNIT_WEIGHT_SLOPE = 64.33e3  # N/m^3, unit weight from the stress-depth slope of the compacted fill
K_EXTERNAL = 0.48  # -, lateral earth pressure coefficient around the external surface
KA_STUDY = 0.42  # -, Rankine's tan^2(45 - phi / 2) the study compares it with
TRAPDOOR_S = (0.32, 0.45, 0.65)  # m, the grid's pile spacings (b = 0.1 m)
TRAPDOOR_H = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)  # m, the grid's embankment heights
#: s - b [m] -> the heights [m] at which the study found an external failure surface (none elsewhere)
EXTERNAL_SURFACE_H = {0.22: (0.3, 0.4, 0.5, 0.6), 0.35: (0.4, 0.5, 0.6), 0.55: (0.6,)}
#: case 1A (s = 0.32, h = 0.4 m): pile and soil stress [Pa] before -> after the trapdoor's displacement (Fig. 10)
CASE_1A_STRESS = dict(pile=(25e3, 60e3), soil=(25e3, 9.5e3))


def study_external_surface(s: float, b: float, h: float) -> tuple[bool, str]:
    """The study's verdict on an external failure surface at (s, b, h) [m], and where it comes from:
    its grid's finding where the case is on its grid (b = 0.1 m, the s and h above), else its general
    statement (an external surface appears only when h > s - b)."""
    on_grid = (
        abs(b - PILE_WIDTH) < 1e-9
        and any(abs(s - x) < 1e-9 for x in TRAPDOOR_S)
        and any(abs(h - x) < 1e-9 for x in TRAPDOOR_H)
    )
    if on_grid:
        hs = EXTERNAL_SURFACE_H.get(round(s - b, 6), ())
        return any(abs(h - x) < 1e-9 for x in hs), "the study's grid"
    return bool(h > s - b), "the study's rule h > s - b (case not on its grid)"


def polydisperse_radii(
    n: int, diameters: ArrayLike = DIAMETERS, area_fractions: ArrayLike | None = None, seed: int = 0
) -> np.ndarray:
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
    w = a / d**2
    frac = w / w.sum()
    counts = np.floor(frac * n).astype(int)
    rest = n - counts.sum()
    order = np.argsort(-(frac * n - counts))
    counts[order[:rest]] += 1
    r = np.repeat(d / 2, counts)
    np.random.default_rng(seed).shuffle(r)
    return r
