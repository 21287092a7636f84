"""Running the differentiable forward model once (:mod:`pembjax.calibrate.forward`): :func:`simulate` (the
curves at one theta as host arrays), :func:`check_aux` (the capacity-overflow check of an evaluation) and
:func:`target_from_simulation` (those curves as an in-silico :class:`~pembjax.calibrate.target.Target`).
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.calibrate.forward import BiaxialProblem, make_forward
from pembjax.calibrate.options import THETA_REF
from pembjax.calibrate.target import Target


def simulate(
    problem: BiaxialProblem, theta: Optional[Sequence[float]] = None, *, devices: Optional[Sequence] = None
) -> dict:
    """Run the forward model once (jitted; ``devices`` as in :func:`~pembjax.calibrate.forward.make_forward`)
    and return host arrays; raises if a capacity overflowed."""
    th = THETA_REF if theta is None else np.asarray(theta, float)
    curves, aux = jax.jit(make_forward(problem, checkpoint=False, devices=devices))(jnp.asarray(th))
    check_aux(aux)
    out = {k: np.asarray(v) for k, v in curves.items()}
    out.update(sigma3_c=np.asarray(aux["sigma3_c"]), sigma1_c=np.asarray(aux["sigma1_c"]))
    return out


def check_aux(aux: dict) -> None:
    """Raise RuntimeError if the forward model's ``aux["overflow"]`` says a capacity was exceeded (the
    curves of that evaluation are then invalid)."""
    if bool(aux["overflow"]):
        raise RuntimeError(
            "a neighbour/cell capacity overflowed inside the calibration graph; "
            "the curves are invalid (rebuild the problem with larger capacities)"
        )


def target_from_simulation(
    problem: BiaxialProblem, theta: Optional[Sequence[float]] = None, label: str = "in-silico"
) -> Target:
    """Curves of the forward model at ``theta`` (default Table 1) as a :class:`Target` (ensemble means)."""
    out = simulate(problem, theta)
    curves = {float(s3): (out["eps_a"][k], out["q"][k], out["eps_v"][k]) for k, s3 in enumerate(problem.confining)}
    return Target(curves=curves, label=label)
