"""Uniform or per-particle contact properties (kn, ks, mu): the one place that decides.

``Config.uniform_stiffness`` compiles one of two forms of the particle properties into the kernels:

* uniform (True): ``params.kn``, ``params.ks``, ``params.mu`` are scalars; a pair's contact stiffness is
  the series combination of two equal springs, k / 2, and its friction mu (no per-particle gathers);
* per-particle (False): each may be a scalar or an (N,) array, broadcast to (N,); a pair's contact
  stiffness is the series combination k_i k_j / (k_i + k_j) (study eq. 3), its friction min(mu_i, mu_j).

The pair kernel (:mod:`pembjax.dem.contact`), the wall kernel (:mod:`pembjax.dem.walls`), the observables,
the runner's overlap check, :func:`pembjax.dem.engine.make_params` and :class:`pembjax.dem.Scene` all
take the choice from here, so a third form (e.g. per-material tables) would be added in this module only.
"""

from __future__ import annotations

from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from pembjax.dem.types import Config, Params

PROPERTIES = ("kn", "ks", "mu")


def series(a: ArrayLike, b: ArrayLike) -> jax.Array:
    """Series combination a b / (a + b) of two stiffnesses [N/m]."""
    return a * b / (a + b)


def is_uniform(kn: ArrayLike, ks: ArrayLike, mu: ArrayLike) -> bool:
    """Whether host values kn, ks, mu are all scalars, i.e. the ``Config.uniform_stiffness`` of a scene
    built from them (:meth:`pembjax.dem.Scene.build`)."""
    return all(np.ndim(x) == 0 for x in (kn, ks, mu))


def check_shapes(config: Config, kn: ArrayLike, ks: ArrayLike, mu: ArrayLike) -> None:
    """Refuse kn/ks/mu of a shape the Config cannot take (ValueError naming the parameter): scalars for
    uniform stiffness, scalars or (N,) arrays otherwise."""
    if config.uniform_stiffness:
        for name, x in zip(PROPERTIES, (kn, ks, mu)):
            if np.ndim(x) != 0:
                raise ValueError(
                    f"per-particle kn/ks/mu need Config(uniform_stiffness=False); {name} has "
                    f"shape {np.shape(x)}, uniform stiffness takes scalars only"
                )
        return
    for name, x in zip(PROPERTIES, (kn, ks, mu)):
        if np.ndim(x) not in (0, 1) or (np.ndim(x) == 1 and np.shape(x)[0] != config.n):
            raise ValueError(f"{name} must be a scalar or have shape ({config.n},); got {np.shape(x)}")


def wall_default(value: ArrayLike) -> ArrayLike:
    """The wall value that defaults to a particle value: the value itself, or the mean of per-particle
    values (walls have one value each)."""
    return value if np.ndim(value) == 0 else jnp.mean(jnp.asarray(value))


def particle_values(config: Config, params: Params, idx: Optional[jax.Array] = None) -> Tuple:
    """``(kn, ks, mu)`` of the particles ``idx`` (a gather) or of all particles ((N,) each); for uniform
    stiffness the scalars themselves (no gather, whatever ``idx``)."""
    if config.uniform_stiffness:
        return params.kn, params.ks, params.mu
    vals = tuple(jnp.broadcast_to(getattr(params, k), (config.n,)) for k in PROPERTIES)
    return vals if idx is None else tuple(v[idx] for v in vals)


def pair_values(config: Config, params: Params, i: jax.Array, j: jax.Array) -> Tuple:
    """``(kn_c, ks_c, mu_c)`` of the contacts between particles ``i`` and ``j`` (index arrays): series
    stiffness and the smaller friction; for uniform stiffness the scalars k / 2 and mu."""
    if config.uniform_stiffness:
        return 0.5 * params.kn, 0.5 * params.ks, params.mu
    kn, ks, mu = particle_values(config, params)
    return series(kn[i], kn[j]), series(ks[i], ks[j]), jnp.minimum(mu[i], mu[j])


def mean_particle_kn(config: Config, params: Params) -> jax.Array:
    """Mean particle normal stiffness [N/m] (the servo's stiffness floor and fixed-count rule use it)."""
    return jnp.mean(jnp.broadcast_to(params.kn, (config.n,)))
