"""Analytic arching models for pile-supported embankments (no DEM needed).

- :func:`inclined` -- the study's inclined-failure-surface model (eqs. 8-16), eq. 13 solved with diffrax
- :func:`inclined_closed_form` -- its exact solution (the test oracle)
- :func:`terzaghi` -- Terzaghi's method, printed (eqs. 17-18) or classical form
- :func:`evaluate` -- one entry point for the four labelled models in :data:`MODELS`
- :mod:`pembjax.arching.sweep` -- vmapped / sharded sweeps, the Fig. 13-style study
- :mod:`pembjax.arching.fit` -- least-squares fitting to efficacy data (optax / optimistix)

All functions take SI inputs (m, Pa, N/m^3, radians), broadcast, jit, vmap and differentiate; see
:mod:`pembjax.arching.validate` for the validity mask of traced calls.
"""

from pembjax.arching.api import MODELS, evaluate
from pembjax.arching.grid import ArchingResult
from pembjax.arching.model import (
    InclinedCoefficients,
    default_alpha,
    default_ka,
    default_solver,
    degenerate_phi,
    inclined,
    inclined_closed_form,
    inclined_coefficients,
)
from pembjax.arching.terzaghi import terzaghi

__all__ = [
    "MODELS",
    "ArchingResult",
    "InclinedCoefficients",
    "default_alpha",
    "default_ka",
    "default_solver",
    "degenerate_phi",
    "evaluate",
    "inclined",
    "inclined_closed_form",
    "inclined_coefficients",
    "terzaghi",
]
