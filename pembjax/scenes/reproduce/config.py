"""Settings of ``pembjax reproduce``: the scales, the study's constants, the per-stage configuration
(:func:`make_config`) and the small helpers every module of the package shares (JSON cleaning, logging).

Units: SI (m, Pa), angles in degrees.
"""

from __future__ import annotations

import json
import logging
import math
from typing import Any

import numpy as np

from pembjax import atomic
from pembjax.study import CONFINING_PA, POROSITY

logger = logging.getLogger("pembjax.reproduce")

DEFAULT_OUT = "pembjax-out/reproduce"
DATA_LABEL = "in-silico DEM data (pembjax trapdoor run), not experimental"

#: the production biaxial test (``pembjax biaxial``'s defaults: 200 mm, I = 1.25e-4, affine damping frame)
BIAXIAL_200MM = dict(
    size=0.2,
    porosity=POROSITY,
    confining=list(CONFINING_PA),
    strain=0.1,
    records=100,
    inertial_number=1.25e-4,
    damping_frame="affine",
)
#: the study's trapdoor cases at full size (b = 100 mm; :class:`~pembjax.scenes.trapdoor.case.TrapdoorCase`
#: defaults: multilayer sample, 17.25 mm in 10 held stages at I = 1e-4, as ``pembjax trapdoor`` and the grid):
#: h > s - b with an external surface in each of three seeds (benchmarks/trapdoor.md section 0b), h < s - b
#: with none, and case 1A (a surface in one seed of three)
CASE_EXTERNAL = dict(s=0.32, b=0.1, h=0.5)
CASE_NO_EXTERNAL = dict(s=0.32, b=0.1, h=0.2)
CASE_1A = dict(s=0.32, b=0.1, h=0.4)

# a case is a dict of TrapdoorCase fields (s, b, h [m], delta_max [m], stages, inertial_number_target,
# n_records, sample_method, sample_kwargs); the scale's seed is added by make_config
SCALES = {
    # the test-suite's size (hidden option --scale tiny): the whole pipeline in well under a minute of CPU
    "tiny": dict(
        biaxial=dict(
            size=0.04,
            porosity=POROSITY,
            confining=list(CONFINING_PA),
            strain=0.02,
            records=10,
            inertial_number=1e-3,
            damping_frame="affine",
            chunk=300,
            sample_kwargs=dict(stages=6, steps_per_stage=400),
        ),
        cases=[
            dict(
                s=0.06,
                b=0.03,
                h=0.045,
                delta_max=0.0015,
                stages=3,
                inertial_number_target=1e-3,
                n_records=12,
                sample_method="radius_expansion",
                sample_kwargs=dict(stages=6, steps_per_stage=400),
            )
        ],
        fit=dict(closed_form=True),
        models=dict(closed_form=True),
    ),
    "quick": dict(
        biaxial=dict(
            size=0.05,
            porosity=POROSITY,
            confining=list(CONFINING_PA),
            strain=0.03,
            records=20,
            inertial_number=1e-3,
            damping_frame="affine",
            sample_kwargs=dict(stages=10, steps_per_stage=500),
        ),
        cases=[
            dict(
                s=0.08,
                b=0.04,
                h=0.06,
                delta_max=0.002,
                stages=4,
                inertial_number_target=1e-3,
                n_records=20,
                sample_method="radius_expansion",
                sample_kwargs=dict(stages=10, steps_per_stage=500),
            )
        ],
    ),
    # the former default: 100 mm biaxial sample, one reduced trapdoor cell (a look in about 4 minutes)
    "reduced": dict(
        biaxial=dict(
            size=0.1,
            porosity=POROSITY,
            confining=list(CONFINING_PA),
            strain=0.06,
            records=60,
            inertial_number=2.5e-4,
            damping_frame="affine",
        ),
        cases=[dict(s=0.16, b=0.05, h=0.2, delta_max=0.01, stages=5, inertial_number_target=1e-4, n_records=50)],
    ),
    # the study's size: the production biaxial test and two full-size cases (one each side of h = s - b)
    "default": dict(biaxial=BIAXIAL_200MM, cases=[CASE_EXTERNAL, CASE_NO_EXTERNAL]),
    # and the study's reference case 1A
    "full": dict(biaxial=BIAXIAL_200MM, cases=[CASE_EXTERNAL, CASE_NO_EXTERNAL, CASE_1A]),
}
STUDY_PHI_DEG = 24.0
PHI_MAX_DEG = 30.0  # a1 = cos(alpha) - tan(phi) sin(alpha) = 0 at 30 deg (alpha = pi/4 + phi/2): undefined from there
STORE_VERSION = 3  # of the stage files and sample caches (their keys carry it); 2: multilayer lifts in their own box;
# 3: a list of trapdoor cases, each one a stage


def log(msg: str) -> None:
    """One progress line on the ``pembjax.reproduce`` logger (INFO)."""
    logger.info("[reproduce] %s", msg)


def clean(x: Any) -> Any:
    """JSON-ready: numpy -> python, non-finite floats -> None."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def write_json(path: str, obj: Any) -> None:
    """Atomic strict-JSON write (a killed run leaves either the old file or the new one, never half a file)."""
    atomic.write_json(path, clean(obj))


def x64() -> bool:
    """True when JAX computes in float64 (part of the sample caches' keys)."""
    import jax.numpy as jnp

    return bool(jnp.zeros(()).dtype == jnp.float64)


def case_stage_name(case: dict) -> str:
    """The stage name of a trapdoor case: ``trapdoor_`` + its folder name (lengths in mm, the seed if not 0)."""
    from pembjax.scenes.trapdoor.case import case_name

    return "trapdoor_" + case_name(case["s"], case["b"], case["h"], case.get("seed", 0))


def make_config(
    scale: str,
    *,
    seed: int = 0,
    delta: float | None = None,
    stages: int | None = None,
    inertial_number: float | None = None,
    model_phi: str = "origin",
) -> dict:
    """The configuration of every stage at ``scale`` (a key of :data:`SCALES`) with the overrides of the
    command line (trapdoor displacement [m], stages, inertial number, for every case; the DEM friction
    angle the models use: origin, mc or eq4): ``{"biaxial": ..., "cases": {stage name: case}, "models":
    ..., "fit": ...}``, a case being the :class:`~pembjax.scenes.trapdoor.case.TrapdoorCase` fields it sets."""
    sc = json.loads(json.dumps(SCALES[scale]))
    sc["biaxial"]["seed"] = seed
    cases = {}
    for tr in sc["cases"]:
        tr["seed"] = seed
        if delta is not None:
            tr["delta_max"] = float(delta)
        if stages is not None:
            tr["stages"] = int(stages)
        if inertial_number is not None:
            tr["inertial_number_target"] = float(inertial_number)
        cases[case_stage_name(tr)] = tr
    sc["cases"] = cases
    sc["models"] = dict(dict(closed_form=False), **sc.get("models", {}), model_phi=model_phi)
    sc["fit"] = dict(dict(closed_form=False), **sc.get("fit", {}), model_phi=model_phi)
    return sc
