"""``pembjax reproduce``: the study's pipeline end to end at the study's size (the README's main job).

Stages (each one's result is written to ``<out>/stages/<name>.json`` the moment it exists; a rerun
with the same settings skips it, ``--force`` redoes everything, samples included). Stage files and
sample caches are :mod:`pembjax.store` files: keyed by every setting that changes their numbers, with a
checksum; a changed setting redoes the stage (or remakes the sample), a damaged file is redone with a
warning. The biaxial test and the trapdoor cases run side by side, one worker process per core
(:mod:`pembjax.parallel`); the models and the fit follow in the calling process:

1. ``biaxial``  -- biaxial tests at sigma_3 = 20/30/40 kPa (one batch): peak friction angle per
   pressure by eq. 4 and the Mohr-Coulomb fit over the three peaks (:mod:`pembjax.scenes.biaxial`);
2. ``trapdoor_<case>`` -- one stage per trapdoor case: the multilayer sample (lifts shared among the
   cases of one width in ``stages/lifts``), settling, unit weight, lowering with equilibrium holds,
   E(delta), displacement contours with the fitted surfaces, sigma_zz contours, k, its figures in
   ``<out>/<case>/`` (:mod:`pembjax.scenes.trapdoor`); a case killed midway resumes from its checkpoint
   folder in ``stages/``;
3. ``models``   -- the arching models of :mod:`pembjax.arching` (inclined as published, its
   projection-consistent variant, Terzaghi printed and classical) at each case's geometry with the DEM
   friction angle and unit weight, beside the DEM efficacy (also at the study's phi = 24 deg);
4. ``fit``      -- the differentiable fit (:func:`pembjax.arching.fit.fit`, Levenberg-Marquardt with
   forward-mode Jacobians through diffrax) of the inclined model's one free parameter to pembjax's
   own DEM efficacies of the cases (*in-silico DEM data*, not experimental): phi with gamma fixed at the
   cases' mean DEM unit weight, and, separately, ka_factor with phi fixed at the DEM friction angle; each
   case's sigma is the scatter of its held efficacy over the second half of the lowering stages.

Then ``report.md`` and ``report.json`` (and ``arching_vs_dem.png``) are (re)written from the stage
files. Scales: the default (the study's size: the 200 mm production biaxial test; the full-size cases
s = 320, b = 100 mm at h = 500 mm, above s - b, and h = 200 mm, below it, 17.25 mm in 10 held stages),
``--full`` (those and the study's case 1A, h = 400 mm), ``--reduced`` (100 mm biaxial, one reduced
cell s = 160, b = 50, h = 200 mm: a look in minutes), ``--quick`` (tiny sizes: a smoke run of the whole
pipeline in about a minute; its numbers are not the study's scale). Units: SI in the JSON (m, Pa,
N/m^3), degrees for angles.

The package: :mod:`~pembjax.scenes.reproduce.config` (scales, constants, :func:`make_config`),
:mod:`~pembjax.scenes.reproduce.stages` (the computations),
:mod:`~pembjax.scenes.reproduce.pipeline` (the stages of a configuration, the keyed stage files, :func:`run`),
:mod:`~pembjax.scenes.reproduce.report` (report.md / report.json),
:mod:`~pembjax.scenes.reproduce.report_md` (report.md's text),
:mod:`~pembjax.scenes.reproduce.figures` (the figures it draws itself) and
:mod:`~pembjax.scenes.reproduce.cli` (the ``pembjax reproduce`` command; a CLI module, not imported here).
"""

from __future__ import annotations

from pembjax.scenes.reproduce.config import (
    CASE_1A,
    CASE_EXTERNAL,
    CASE_NO_EXTERNAL,
    DATA_LABEL,
    DEFAULT_OUT,
    PHI_MAX_DEG,
    SCALES,
    STORE_VERSION,
    STUDY_PHI_DEG,
    case_stage_name,
    clean,
    make_config,
)
from pembjax.scenes.reproduce.figures import plot_arching, plot_stress
from pembjax.scenes.reproduce.pipeline import (
    Context,
    Stage,
    load_stage,
    registry,
    run,
    save_stage,
    stage_key,
    stage_path,
)
from pembjax.scenes.reproduce.report import build_report, command_line
from pembjax.scenes.reproduce.report_md import markdown
from pembjax.scenes.reproduce.stages import (
    FIT_FAILURES,
    MODEL_PHI,
    held_sigma,
    model_phi_deg,
    one_fit,
    stage_biaxial,
    stage_case,
    stage_fit,
    stage_models,
)

__all__ = [
    "CASE_1A",
    "CASE_EXTERNAL",
    "CASE_NO_EXTERNAL",
    "DATA_LABEL",
    "DEFAULT_OUT",
    "PHI_MAX_DEG",
    "SCALES",
    "STORE_VERSION",
    "STUDY_PHI_DEG",
    "case_stage_name",
    "clean",
    "make_config",
    "plot_arching",
    "plot_stress",
    "Context",
    "Stage",
    "load_stage",
    "registry",
    "run",
    "save_stage",
    "stage_key",
    "stage_path",
    "build_report",
    "command_line",
    "markdown",
    "FIT_FAILURES",
    "MODEL_PHI",
    "held_sigma",
    "model_phi_deg",
    "one_fit",
    "stage_biaxial",
    "stage_case",
    "stage_fit",
    "stage_models",
]
