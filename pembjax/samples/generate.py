"""Initial (loose) samples: polydisperse disks placed without overlap at a given porosity.

Two placements of the study's fill (3/4/5 mm, 1:1:1 by area, :func:`pembjax.study.polydisperse_radii`):

* :func:`random_packing` -- host-side numpy, *random sequential addition* (RSA) with a cell hash:
  disks are inserted largest first at uniformly random positions inside the rectangle and a candidate is
  kept only if it overlaps no disk already placed (and stays ``gap`` inside the edges). Reproducible
  from ``seed``; the number of disks is chosen so that the solid area matches the porosity.
* :func:`lattice_packing` -- pure JAX, a jittered square lattice: ``n`` fixed by the geometry, each disk
  sits in its own lattice cell (cells drawn at random) and is jittered inside it, so disks never overlap
  by construction. Shapes depend only on the geometry, so ``jax.vmap`` over PRNG keys gives ensembles
  of identical shape (the radii are permuted per key; the multiset of radii is the same for every key).

Porosity here is the box (bulk) porosity ``1 - sum(pi r^2) / (width height)``; RSA at 0.59 (solid
fraction 0.41) is far below the RSA jamming limit (~0.55), so placement never stalls there.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.study import INITIAL_POROSITY, STUDY_DIAMETERS, polydisperse_radii

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def check_porosity(name: str, value: float) -> None:
    """ValueError naming ``name`` unless ``value`` is a porosity in (0, 1)."""
    if not (0.0 < float(value) < 1.0):
        raise ValueError(f"{name} must be in (0, 1); got {value!r}")


def check_region(width: float, height: float) -> None:
    """ValueError unless the region's width and height [m] are > 0."""
    if not (float(width) > 0):
        raise ValueError(f"width must be > 0 m; got {width!r}")
    if not (float(height) > 0):
        raise ValueError(f"height must be > 0 m; got {height!r}")


def count_for_porosity(
    area: float,
    porosity: float,
    diameters: ArrayLike = STUDY_DIAMETERS,
    area_fractions: ArrayLike | None = None,
    seed: int = 0,
) -> int:
    """Number of disks of the mix whose total area best matches ``(1 - porosity) * area`` [m^2]."""
    check_porosity("porosity", porosity)
    target = (1.0 - porosity) * area
    d = np.asarray(diameters, float)
    a = np.full(len(d), 1.0 / len(d)) if area_fractions is None else np.asarray(area_fractions, float)
    w = a / d**2
    mean_area = float(np.sum(w / w.sum() * np.pi * d**2 / 4))
    n0 = max(1, int(round(target / mean_area)))
    best, best_err = n0, np.inf
    for n in range(max(1, n0 - 3), n0 + 4):
        r = polydisperse_radii(n, diameters, area_fractions, seed=seed)
        err = abs(np.sum(np.pi * r**2) - target)
        if err < best_err:
            best, best_err = n, err
    return best


def random_packing(
    width: float,
    height: float,
    porosity: float = INITIAL_POROSITY,
    *,
    seed: int = 0,
    origin: tuple[float, float] = (0.0, 0.0),
    gap: float = 0.0,
    diameters: ArrayLike = STUDY_DIAMETERS,
    area_fractions: ArrayLike | None = None,
    n: int | None = None,
    max_tries: int = 20000,
) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping random disks in ``[x0, x0 + width] x [y0, y0 + height]`` at ``porosity``.

    Returns ``(positions (N, 2), radii (N,))`` [m], numpy float64. ``gap`` [m] is a clearance kept
    between disks and from the rectangle's edges. ``n`` overrides the disk count (else it follows from
    the porosity). Same ``seed`` -> identical arrays. Raises ``ValueError`` for a porosity outside
    (0, 1) and ``RuntimeError`` when RSA cannot place a disk in ``max_tries`` attempts (too dense).
    """
    check_porosity("porosity", porosity)
    check_region(width, height)
    if gap < 0:
        raise ValueError(f"gap must be >= 0 m; got {gap!r}")
    if n is None:
        n = count_for_porosity(width * height, porosity, diameters, area_fractions, seed=seed)
    r = polydisperse_radii(int(n), diameters, area_fractions, seed=seed)
    if np.any(2 * (r + gap) > min(width, height)):
        raise ValueError("the region is narrower than a disk (width/height too small)")
    rng = np.random.default_rng([int(seed), 0x5EED])
    x0, y0 = float(origin[0]), float(origin[1])
    cell = 2.0 * (float(r.max()) + gap)
    nx = max(1, int(math.ceil(width / cell)))
    ny = max(1, int(math.ceil(height / cell)))
    grid: dict = {}
    pos = np.zeros((len(r), 2))
    order = np.argsort(-r, kind="stable")
    batch = 64
    for i in order:
        ri = r[i]
        lo = np.array([x0 + ri + gap, y0 + ri + gap])
        span = np.array([width, height]) - 2 * (ri + gap)
        placed = False
        tries = 0
        while not placed and tries < max_tries:
            cand = lo + rng.random((batch, 2)) * span
            tries += batch
            for c in cand:
                cx = min(int((c[0] - x0) / cell), nx - 1)
                cy = min(int((c[1] - y0) / cell), ny - 1)
                nb = [j for dx in (-1, 0, 1) for dy in (-1, 0, 1) for j in grid.get((cx + dx, cy + dy), ())]
                if nb:
                    nb = np.asarray(nb)
                    dd = np.sum((pos[nb] - c) ** 2, axis=1)
                    if np.any(dd < (r[nb] + ri + gap) ** 2):
                        continue
                pos[i] = c
                grid.setdefault((cx, cy), []).append(i)
                placed = True
                break
        if not placed:
            raise RuntimeError(
                f"random sequential addition could not place disk {i} (r = {ri} m) in "
                f"{max_tries} tries: porosity {porosity} is too low for RSA"
            )
    return pos, r


def lattice_shape(
    width: float,
    height: float,
    porosity: float = INITIAL_POROSITY,
    *,
    diameters: ArrayLike = STUDY_DIAMETERS,
    area_fractions: ArrayLike | None = None,
) -> tuple[int, int, int]:
    """Static layout ``(n, nx, ny)`` of :func:`lattice_packing` (host side)."""
    check_porosity("porosity", porosity)
    check_region(width, height)
    n = count_for_porosity(width * height, porosity, diameters, area_fractions, seed=0)
    nx = max(1, int(round(math.sqrt(n * width / height))))
    ny = int(math.ceil(n / nx))
    while nx * ny < n:
        ny += 1
    dmax = float(max(diameters))
    if width / nx < dmax or height / ny < dmax:
        raise ValueError(
            f"porosity {porosity} is too low for a lattice of the largest disk "
            f"({nx} x {ny} cells of {width / nx:.4g} x {height / ny:.4g} m < d_max {dmax} m)"
        )
    return n, nx, ny


def lattice_packing(
    key: jax.Array,
    width: float,
    height: float,
    porosity: float = INITIAL_POROSITY,
    *,
    origin: tuple[float, float] = (0.0, 0.0),
    diameters: ArrayLike = STUDY_DIAMETERS,
    area_fractions: ArrayLike | None = None,
    dtype: Any | None = None,
) -> tuple[jax.Array, jax.Array]:
    """JAX jittered-lattice sample: ``(positions (n, 2), radii (n,))`` from a PRNG ``key``.

    ``width``, ``height``, ``porosity`` are static (Python floats); ``key`` may be batched with
    ``jax.vmap`` (e.g. ``jax.vmap(lambda k: lattice_packing(k, 0.1, 0.1))(jax.random.split(key, 8))``).
    Each disk occupies one of the ``nx x ny >= n`` cells (chosen at random) and is displaced uniformly
    by up to ``cell/2 - r`` per axis, so there is never an overlap. Less random than RSA (large disks
    barely move); meant for ensembles that feed a compaction or radius expansion.
    """
    n, nx, ny = lattice_shape(width, height, porosity, diameters=diameters, area_fractions=area_fractions)
    r0 = polydisperse_radii(n, diameters, area_fractions, seed=0)
    dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
    k_r, k_c, k_j = jax.random.split(key, 3)
    r = jax.random.permutation(k_r, jnp.asarray(r0, dtype))
    cells = jax.random.permutation(k_c, nx * ny)[:n]
    ax, ay = width / nx, height / ny
    cx = (cells % nx + 0.5) * ax + origin[0]
    cy = (cells // nx + 0.5) * ay + origin[1]
    u = jax.random.uniform(k_j, (n, 2), dtype, -1.0, 1.0)
    jx = u[:, 0] * (0.5 * ax - r)
    jy = u[:, 1] * (0.5 * ay - r)
    pos = jnp.stack([cx + jx, cy + jy], axis=1).astype(dtype)
    return pos, r


def min_gap(pos: ArrayLike, radii: ArrayLike) -> float:
    """Smallest surface gap [m] between any two disks (negative = overlap); O(N^2) host check."""
    pos = np.asarray(pos, float)
    r = np.asarray(radii, float)
    d = np.sqrt(np.sum((pos[:, None] - pos[None]) ** 2, -1)) - r[:, None] - r[None]
    np.fill_diagonal(d, np.inf)
    return float(d.min())
