"""Trapdoor test of a pile-supported embankment unit cell (study sections 2.2.7-2.4): scene and analysis.

Geometry (SI units, y up, base at y = 0; wall indices in brackets)::

      x = 0                                                       x = s
        |                        embankment (height h)              |
        |                                                           |
   [5]  |__________ ___________________________________ ____________| [6]  frictionless planes
        [0] cap b/2  |        [2] trapdoor (s - b)     |  [1] cap b/2        (symmetry)
                 [3] |  pile side                      | [4] pile side
                     |  (moves down with velocity v)   |

* Pile caps: fixed rigid segments at y = 0 from x = 0 to b/2 [0] and from s - b/2 to s [1] -- half a cap
  at each side of the cell.
* Trapdoor: a segment from b/2 to s - b/2 [2] in VELOCITY mode; at rest while the embankment settles,
  then lowered at the prescribed speed to ``delta_max``.
* Pile sides: fixed vertical segments [3], [4] along x = b/2 and x = s - b/2 from ``-g`` down to below
  the trapdoor's final position (g = r_min, so that the cap corner and the side are separate contacts
  and no disk fits through), so the disks above the lowered trapdoor cannot slide under the caps. Their
  vertical (friction) force is load transferred to the piles and counted in F_p.
* Side boundaries: frictionless one-sided planes at x = 0 [5] and x = s [6]. Why: a row of piles at
  spacing s is periodic and every cell is symmetric about the pile centre lines x = 0 and x = s (and
  about the trapdoor's centre line). On a mirror line the horizontal displacement and the shear stress
  vanish: a frictionless rigid wall imposes exactly u_x = 0 and tau_xy = 0 there (disks are not
  mirrored individually, the usual DEM approximation of a symmetry plane). Being frictionless, these
  walls carry no vertical load, so F_caps + F_sides + F_trapdoor = W at equilibrium.
* Wall stiffness = particle stiffness (kn_w = kn, ks_w = ks, combined in series as for a partner disk);
  friction of caps, pile sides and trapdoor = the fill's mu (0.7, rough base), planes mu = 0.
  Where the trapdoor meets a cap at y = 0 a disk straddling the joint touches both walls; its load is
  then shared between them (the sum is unaffected).

Procedure (:func:`trapdoor_test`):

1. sample: the study's improved multilayer compaction in lifts of 100 mm
   (:func:`pembjax.samples.multilayer_compaction`, g = 0, mu = 0), or a sample passed in (``sample=``,
   e.g. a radius expansion for fast tests);
2. gravity on (9.81 m/s^2), mu = 0.7, local damping 0.7, Table 1 stiffness, rho = 7600 kg/m^3,
   dt = 2.1e-5 s; cycled until the wall reactions balance the weight, |sum F_y - W| / W < ``eq_tol``,
   and the largest disk speed is below ``v_tol``;
3. unit weight: slope of the vertical stress sigma_zz (eq. 6, :func:`pembjax.dem.observables.region_stress`
   over horizontal bands of the full cell width, compression positive) against depth, fitted by least
   squares; also the mean W / (s h_mean);
4. trapdoor lowered at ``speed`` [m/s] (default from a target inertial number, below) to ``delta_max``;
   every ``observe_every`` steps the vertical forces on the piles (caps + pile sides) and on the trapdoor
   are recorded: E(delta) = F_p / W (eq. 5), pile stress F_p / b and trapdoor (soil) stress
   F_t / (s - b);
5. displacement field since the start of lowering, binned on a grid (:func:`displacement_field`).

Quasi-static checks (both reported):

* the inertial number of the lowering, I = (v / h) d_mean / sqrt(gamma h / rho) (v the trapdoor speed,
  gamma the measured unit weight);
* the free-fall lag L = v^2 / (2 (1 - alpha) g): with local damping alpha a disk released from rest
  accelerates at (1 - alpha) g at most, so it trails a trapdoor that starts at speed v by up to L. I is
  built on the overburden pressure, which vanishes at the trapdoor once it unloads, so L is the stricter
  condition near the door (at h = 0.4 m, I = 1e-3 means v = 0.18 m/s and L = 5.5 mm).

The default speed is the smaller of the speed for I = ``inertial_number_target`` (1e-4) and the speed
for L = ``lag_fraction`` x delta_max (0.01). The study's 1 mm/s gives I ~ 5e-6 at h = 0.4 m but 46,000
steps per mm.

Geostatic state and friction (measured, 80 mm x 60 mm radius-expansion sample, 350 disks): with
gravity and mu = 0.7 switched on together (the default, the issue's procedure) E(0) came out 0.290 for
b/s = 0.25 and 0.531 for b/s = 0.5 (and 0.395 for b/s = 0.3125 on the 320 x 400 mm cell): friction
mobilised while the fill settles under its weight locks in some arching, with base shear (4.5 % of W on
one cap) and lateral stress ratio ~0.75. Settling under gravity with mu = 0 first and then switching
the friction on (``settle_frictionless=True``) gave 0.241 and 0.478 on the same sample (the friction
then changes nothing: 2,000 more steps), at the price of 42,000-77,000 settling steps instead of
3,000-6,000.

Measured runs (2 loaded CPU cores, float64, default friction-on settling; door held to equilibrium
after each stage):

* s = 160, b = 50, h = 200 mm, multilayer sample (2 lifts), 2,362 disks, delta 8.6 mm in 5 stages at
  6.6 mm/s (I = 1.0e-4): unit weight 59.6 kN/m^3 (slope; W / s h: 62.0), E 0.340 -> 0.669 (1.7 mm)
  -> 0.677 (8.6 mm); while moving the walls carried only 0.75-0.83 W; 620 s in all.
* s = 320, b = 100, h = 400 mm (case 1A), radius-expansion sample, 9,483 disks, 17.25 mm in 5 stages at
  31.8 mm/s (I = 1.6e-4): unit weight 60.7 kN/m^3 (slope; W / s h: 61.2; study 64.33), E 0.395 ->
  0.617 (3.4 mm) -> 0.649 (6.9 mm) -> 0.524 (17.25 mm); pile stress 30.8 -> 40.9 kPa, soil 21.5 ->
  16.9 kPa; external surface found, theta 69.7 deg, k = 0.79 along it; 1,504 s in all.

Analysis after lowering:

6. zones and failure surfaces from the settlement normalised by delta, relative to the fill over the pile
   centre line (:func:`failure_surfaces`: stable < 0.1, active >= 0.9, transition between; external
   surface = stable/transition boundary, present when a stable zone spans the cell above the moving
   zone -- the criteria are stated in :func:`failure_surfaces` only, and the numbers that decided them
   are the summary keys ``external_criteria`` / ``external_reason``; straight fit O-B and its
   inclination theta; the boundary's outward reach over the pile cap, summary key
   ``external_outward_reach``; :func:`plot_displacement` labels only an accepted surface "external
   failure surface" and draws rejected candidate points grey and hollow);
7. stress fields from measurement circles (eq. 6, :func:`stress_field`, before and after lowering) and
   k = sigma_xx / sigma_zz around the external surface (:func:`k_along`).
These criteria are this module's (the study shows its zones in figures only); the thresholds are
parameters.

Long runs: ``trapdoor_test(..., checkpoint_dir=...)`` saves the sample, the settling and every lowering
stage and hold periodically (checkpoint notes of :mod:`pembjax.scenes.trapdoor.scene`); a run killed at
any point and started again with the same folder continues from the last save and returns bit-for-bit
the uninterrupted result (tests/test_trapdoor_resume.py SIGKILLs a run to check it). ``pembjax
trapdoor-grid`` keeps one such folder per case.

The package, one responsibility per module (this module re-exports their public names):

* :mod:`~pembjax.scenes.trapdoor.case`: :class:`TrapdoorCase`, every option of a run that changes the
  numbers, its validation and its checkpoint key; :func:`case_name` of a grid case's folder;
* :mod:`~pembjax.scenes.trapdoor.scene`: the sample, the walls, settling and the staged lowering;
* :mod:`~pembjax.scenes.trapdoor.quasistatic`: inertial number and free-fall lag;
* :mod:`~pembjax.scenes.trapdoor.analysis`: unit weight, displacement field, failure surfaces, stress
  fields (on a stored state, no stepping);
* :mod:`~pembjax.scenes.trapdoor.result`: :class:`TrapdoorResult` and :func:`result_to_npz`;
* :mod:`~pembjax.scenes.trapdoor.plots`: the figures;
* :mod:`~pembjax.scenes.trapdoor.run`: :func:`trapdoor_test`;
* :mod:`~pembjax.scenes.trapdoor.grid`: the ``trapdoor-grid`` runner (cases, checkpoints, the queue);
* :mod:`~pembjax.scenes.trapdoor.grid_tables`: the grid's table, CSVs (seed scatter too) and figure;
* :mod:`~pembjax.scenes.trapdoor.cli`, :mod:`~pembjax.scenes.trapdoor.grid_cli`: the ``pembjax trapdoor`` and
  ``pembjax trapdoor-grid`` commands, and :mod:`~pembjax.scenes.trapdoor.case_cli` the options of a case they
  share (the only modules that read command-line arguments; no library module imports them).
"""

from __future__ import annotations

import logging

from pembjax.scenes.trapdoor.analysis import (
    circle_stresses,
    displacement_field,
    failure_surfaces,
    k_along,
    outward_reach,
    particle_stress_moments,
    stress_depth,
    stress_field,
    surface_height,
    unit_weight_from_slope,
)
from pembjax.scenes.trapdoor.case import (
    CASE_VERSION,
    TrapdoorCase,
    case_name,
    open_checkpoint_dir,
    sample_file_key,
    validate,
)
from pembjax.scenes.trapdoor.plots import legend_labels, plot_displacement, plot_efficacy
from pembjax.scenes.trapdoor.quasistatic import free_fall_lag, inertial_number, speed_for_inertial_number, speed_for_lag
from pembjax.scenes.trapdoor.result import TrapdoorResult, result_to_npz
from pembjax.scenes.trapdoor.run import make_case, trapdoor_test
from pembjax.scenes.trapdoor.scene import (
    CAP_LEFT,
    CAP_RIGHT,
    PILE_WALLS,
    SIDE_LEFT,
    SIDE_RIGHT,
    SYM_LEFT,
    SYM_RIGHT,
    TRAPDOOR,
    build_trapdoor,
    lower_trapdoor,
    observe,
    settle,
    trapdoor_sample,
    weight,
)
from pembjax.study import DAMPING, DELTA_MAX_1A, DENSITY, DT, GRAVITY, KN, KS, MU, PILE_WIDTH

logger = logging.getLogger("pembjax.scenes.trapdoor")

__all__ = [
    "TrapdoorCase",
    "CASE_VERSION",
    "validate",
    "case_name",
    "open_checkpoint_dir",
    "sample_file_key",
    "make_case",
    "trapdoor_test",
    "trapdoor_sample",
    "build_trapdoor",
    "weight",
    "settle",
    "lower_trapdoor",
    "observe",
    "inertial_number",
    "free_fall_lag",
    "speed_for_lag",
    "speed_for_inertial_number",
    "surface_height",
    "stress_depth",
    "unit_weight_from_slope",
    "displacement_field",
    "particle_stress_moments",
    "circle_stresses",
    "stress_field",
    "failure_surfaces",
    "outward_reach",
    "k_along",
    "TrapdoorResult",
    "result_to_npz",
    "plot_displacement",
    "plot_efficacy",
    "legend_labels",
    "CAP_LEFT",
    "CAP_RIGHT",
    "TRAPDOOR",
    "SIDE_LEFT",
    "SIDE_RIGHT",
    "SYM_LEFT",
    "SYM_RIGHT",
    "PILE_WALLS",
    "DAMPING",
    "DELTA_MAX_1A",
    "DENSITY",
    "DT",
    "GRAVITY",
    "KN",
    "KS",
    "MU",
    "PILE_WIDTH",
]
