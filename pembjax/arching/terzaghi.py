r"""Terzaghi's arching method, as printed in the study (eqs. 17-18) and in its classical form.

Plane strain, clear span ``B = s - b``, lateral stress ratio ``K`` (the study uses ``K = 1``), height of
the plane of equal settlement ``He = min(h, 2 (s - b))`` (the study, doi:10.1155/2022/7218904, prints the branch as
``h <= 2 s`` but its formulas only join continuously at ``h = 2 (s - b)``, so that is where we switch).

``form="printed"`` (eqs. 17-18 of the study)::

    p_soil = gamma B / (2 K tan phi) (1 - exp(-2 K tan(phi) He / B)) + gamma (h - He) + q

The fill above the plane of equal settlement (and the surcharge ``q``, which the study does not treat;
we add it the same way) is added *without* attenuation.

``form="classical"`` (Terzaghi 1943, *Theoretical Soil Mechanics*, Art. 70, surcharge term)::

    p_soil = gamma B / (2 K tan phi) (1 - e) + (gamma (h - He) + q) e,   e = exp(-2 K tan(phi) He / B)

For ``h <= 2 (s - b)`` and ``q = 0`` both forms coincide. Pile stress and efficacy follow eqs. 15-16:
``p_pile = ((gamma h + q) s - p_soil (s - b)) / b`` and ``E = 1 - (1 - m) p_soil / (gamma h + q)``.

The profile ``ps(z)`` (height ``z`` above the pile tops) is the same construction applied at every height:
geostatic (``q + gamma (h - z)``) above the plane of equal settlement, Terzaghi's attenuation below it.

Units SI (m, Pa, N/m^3, phi in rad). Inputs broadcast and may be traced (jit/vmap/grad). Invalid
inputs raise ValueError eagerly, or give NaN with ``valid = False`` when traced (see
:mod:`pembjax.arching.validate`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from pembjax.arching import validate as _v
from pembjax.arching.grid import ArchingResult, finish, map_batch, prepare, zgrid

if TYPE_CHECKING:
    from jax.typing import ArrayLike

FORMS = ("printed", "classical")

_NAMES = ("s", "b", "h", "phi", "gamma", "q", "K")
_SAFE = dict(s=1.0, b=0.25, h=1.0, phi=0.4, gamma=1.0, q=0.0, K=1.0)


def _terzaghi_y(z, p, form):
    """Ps(z) / (gamma h + q) at heights z (array) for one scalar parameter set."""
    B = p["s"] - p["b"]
    P = p["gamma"] * p["h"] + p["q"]
    He = jnp.minimum(p["h"], 2.0 * B)
    ktan = p["K"] * jnp.tan(p["phi"])
    d = jnp.clip(He - z, 0.0, None)  # depth below the plane of equal settlement
    e = jnp.exp(-2.0 * ktan * d / B)
    arch = p["gamma"] * B / (2.0 * ktan) * (-jnp.expm1(-2.0 * ktan * d / B))
    over = p["gamma"] * (p["h"] - jnp.maximum(He, z)) + p["q"]  # load above max(He, z)
    if form == "printed":
        ps = arch + over
    else:
        ps = arch + over * e
    return ps / P


def terzaghi(
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    phi: ArrayLike,
    gamma: ArrayLike,
    q: ArrayLike = 0.0,
    *,
    K: ArrayLike = 1.0,
    form: str = "printed",
    n_profile: int = 33,
    check: bool = True,
) -> ArchingResult:
    """Terzaghi's method (``form="printed"``: eqs. 17-18 of the study; ``"classical"``: attenuated
    surcharge term). SI units, phi in radians; ``K`` is the lateral stress ratio (default 1)."""
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}; got {form!r}")
    vals, valid, shape = prepare(_NAMES, (s, b, h, phi, gamma, q, K), _v.terzaghi_checks(), _SAFE, check)

    def one(p):
        z = zgrid(p["h"], n_profile)
        y = _terzaghi_y(z, p, form)
        return y[0], y, z

    y0, y, z = map_batch(one, vals, shape)
    return finish(
        y0,
        y,
        z,
        vals["s"],
        vals["b"],
        vals["h"],
        vals["gamma"],
        vals["q"],
        valid,
        jnp.zeros(shape, jnp.int32),
        jnp.asarray(True),
    )
