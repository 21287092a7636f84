"""Shared plumbing of the arching models (:mod:`pembjax.arching.model`, :mod:`pembjax.arching.terzaghi`):
casting to the default float type, broadcasting and validating the inputs (eagerly or as a mask),
mapping a scalar model over the broadcast batch, the height grid of the profile, the result type of every
model (:class:`ArchingResult`) and building it, NaN-masked, from the dimensionless soil stress.

Units SI (m, Pa, N/m^3, radians). Everything here traces (jit / vmap / grad).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp

from pembjax.arching import validate
from pembjax.precision import default_float

if TYPE_CHECKING:
    from jax.typing import ArrayLike


class ArchingResult(NamedTuple):
    """Result of an arching model (a pytree: it ``vmap``s and differentiates).

    Fields (SI units; leading dimensions = broadcast shape of the inputs):

    - ``efficacy``: E = p_pile m / (gamma h + q) (eq. 16), dimensionless
    - ``p_soil``: vertical stress on the soft soil at the pile-top plane, Ps(0), Pa
    - ``p_pile``: vertical stress on the pile cap (eq. 15), Pa
    - ``area_ratio``: m = b / s
    - ``z``: heights of the profile points, m, shape (..., n_profile), from 0 to h
    - ``ps``: vertical stress profile Ps(z) over the clear span, Pa, shape (..., n_profile)
    - ``valid``: validity mask (inputs in range and, for ODE solves, the solver succeeded); where it is
      False every other float field is NaN
    - ``num_steps``: accepted + rejected solver steps (0 for closed forms)
    """

    efficacy: jax.Array
    p_soil: jax.Array
    p_pile: jax.Array
    area_ratio: jax.Array
    z: jax.Array
    ps: jax.Array
    valid: jax.Array
    num_steps: jax.Array


def as_float(x: ArrayLike) -> jax.Array:
    """``x`` as a JAX array of the default float type (float64 unless the caller chose float32)."""
    return jnp.asarray(x, dtype=default_float())


def prepare(
    names: Sequence[str], values: Sequence, checks: Sequence[validate.Check], safe: Mapping[str, float], check: bool
) -> tuple[dict, jax.Array, tuple]:
    """Cast, validate (eagerly or as a mask), substitute safe values for invalid entries, broadcast.

    names / values: the inputs; checks: the model's checks (:mod:`pembjax.arching.validate`); safe: a
    valid value per name, put where an entry is invalid (so the computation stays finite); check: raise
    ValueError on a concrete invalid input. Returns ``(values by name, validity mask, broadcast shape)``.
    """
    vals = {k: as_float(v) for k, v in zip(names, values)}
    if check and validate.is_concrete(*vals.values()):
        validate.raise_if_invalid(checks, vals)
    shape = jnp.broadcast_shapes(*(v.shape for v in vals.values()))
    vals = {k: jnp.broadcast_to(v, shape) for k, v in vals.items()}
    valid = jnp.broadcast_to(validate.validity_mask(checks, vals), shape)
    safe_vals = {k: jnp.where(valid, v, jnp.asarray(safe[k], v.dtype)) for k, v in vals.items()}
    return safe_vals, valid, shape


def map_batch(fn: Callable[[dict], object], vals: dict, shape: tuple, chunk_size: int = 0) -> Any:
    """Apply a scalar function ``fn(values by name)`` over the broadcast inputs (vmap over the flattened
    batch, or ``jax.lax.map`` in chunks of ``chunk_size`` when the batch is larger); the outputs get the
    batch's ``shape`` in front."""
    if shape == ():
        return fn(vals)
    flat = {k: v.reshape(-1) for k, v in vals.items()}
    size = next(iter(flat.values())).shape[0]
    if chunk_size and size > chunk_size:
        out = jax.lax.map(fn, flat, batch_size=chunk_size)
    else:
        out = jax.vmap(fn)(flat)
    return jax.tree_util.tree_map(lambda a: a.reshape(shape + a.shape[1:]), out)


def zgrid(h: jax.Array, n_profile: int) -> jax.Array:
    """``n_profile`` heights from 0 to ``h`` [m] (the profile's points), in ``h``'s dtype."""
    return jnp.linspace(0.0, 1.0, n_profile, dtype=h.dtype) * h


def finish(
    y0: ArrayLike,
    y_prof: ArrayLike,
    z: ArrayLike,
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    gamma: ArrayLike,
    q: ArrayLike,
    valid: ArrayLike,
    num_steps: ArrayLike,
    ok: ArrayLike,
) -> ArchingResult:
    """Build an :class:`ArchingResult` from the dimensionless soil stress
    ``y = Ps / (gamma h + q)`` at the pile tops (``y0``) and along the profile (``y_prof`` at heights
    ``z``); entries where ``valid & ok`` is False are NaN."""
    valid = valid & ok
    P = gamma * h + q
    m = b / s
    E = 1.0 - (1.0 - m) * y0
    p_soil = P * y0
    p_pile = P * E / m
    nan = jnp.asarray(jnp.nan, P.dtype)

    def mask(x):
        v = valid.reshape(valid.shape + (1,) * (x.ndim - valid.ndim))
        return jnp.where(v, x, nan)

    return ArchingResult(
        mask(E), mask(p_soil), mask(p_pile), mask(m), mask(z), mask(P[..., None] * y_prof), valid, num_steps
    )
