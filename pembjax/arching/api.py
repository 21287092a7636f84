"""One entry point for the four labelled arching models."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pembjax.arching.grid import ArchingResult
from pembjax.arching.model import inclined, inclined_closed_form
from pembjax.arching.terzaghi import terzaghi

if TYPE_CHECKING:
    from jax.typing import ArrayLike

#: model name -> short description
MODELS = {
    "inclined": "Liu, Xu & Zhou (2022) inclined failure surfaces, eqs. 8-16 as published (diffrax solve)",
    "inclined-projected": "same, with the projection-consistent eq. 9 (Fn = ka cos(alpha) Ps / a1)",
    "terzaghi": "Terzaghi as printed in the study, eqs. 17-18 (K = 1, plane of equal settlement 2(s - b))",
    "terzaghi-classical": "Terzaghi (1943) with the fill above the plane of equal settlement attenuated by "
    "exp(-2 K tan(phi) He / (s - b)) (the study's eq. 18 adds it unattenuated)",
}

#: the keywords :func:`evaluate` passes on: ``n_profile`` to every model, the rest to the diffrax solve
#: of the inclined models only (:func:`pembjax.arching.model.inclined`)
SOLVER_OPTIONS = (
    "n_profile",
    "solver",
    "rtol",
    "atol",
    "max_steps",
    "dtmax",
    "stepsize_controller",
    "dt0",
    "adjoint",
    "chunk_size",
)


def evaluate(
    model: str,
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    phi: ArrayLike,
    gamma: ArrayLike,
    q: ArrayLike = 0.0,
    *,
    K: ArrayLike = 1.0,
    alpha: ArrayLike | None = None,
    ka: ArrayLike | None = None,
    ka_factor: ArrayLike = 1.0,
    closed_form: bool = False,
    check: bool = True,
    **kwargs,
) -> ArchingResult:
    """Evaluate ``model`` (a key of :data:`MODELS`). SI units, ``phi``/``alpha`` in radians.

    ``K`` is used by the Terzaghi models only; ``alpha``, ``ka``, ``ka_factor`` and solver keywords
    (``solver``, ``rtol``, ``atol``, ``n_profile``, ``adjoint`` ...) by the inclined ones only.
    ``closed_form=True`` evaluates the inclined models with the exact solution instead of diffrax.
    A keyword that is none of :data:`SOLVER_OPTIONS` raises ValueError naming it and the allowed ones.
    """
    unknown = sorted(set(kwargs) - set(SOLVER_OPTIONS))
    if unknown:
        raise ValueError(
            f"evaluate: unknown option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(map(repr, unknown))}; allowed: {', '.join(SOLVER_OPTIONS)} (and s, b, h, phi, "
            "gamma, q, K, alpha, ka, ka_factor, closed_form, check)"
        )
    if model in ("inclined", "inclined-projected"):
        variant = "published" if model == "inclined" else "projected"
        if closed_form:
            kwargs = {k: v for k, v in kwargs.items() if k in ("n_profile",)}
            return inclined_closed_form(
                s, b, h, phi, gamma, q, alpha=alpha, ka=ka, ka_factor=ka_factor, variant=variant, check=check, **kwargs
            )
        return inclined(
            s, b, h, phi, gamma, q, alpha=alpha, ka=ka, ka_factor=ka_factor, variant=variant, check=check, **kwargs
        )
    if model in ("terzaghi", "terzaghi-classical"):
        form = "printed" if model == "terzaghi" else "classical"
        kwargs = {k: v for k, v in kwargs.items() if k in ("n_profile",)}
        return terzaghi(s, b, h, phi, gamma, q, K=K, form=form, check=check, **kwargs)
    raise ValueError(f"model must be one of {sorted(MODELS)}; got {model!r}")
