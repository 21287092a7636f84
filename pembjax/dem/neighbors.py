"""Cell list -> fixed-capacity, id-sorted neighbour list with a Verlet skin, built inside jit.

Layout: a *full* (both directions) dense list of partner ids stored slot-major, ``nbr[k, i]`` (K, N):
the k-th partner of particle i, each column sorted ascending and padded with the sentinel ``N``.
Slot-major storage lets the pair kernel walk the slots as contiguous (N,) rows with no transposes
(measured: 13 % of the pair kernel at 25k disks). A full list costs two evaluations per pair but needs no scatter-add (the
forces on particle i are a sum over its own row), which is what vectorises well on CPU and GPU.

Sorting each row by partner id makes the force sum independent of when the list was rebuilt: the
same contacts always sit in the same order, and non-touching neighbours contribute exact zeros.

Shear history survives every rebuild and every re-allocation: slots are matched by partner id
(:func:`remap_history`), never by slot position.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.dem.types import Config


def cell_coords(config: Config, pos):
    """Integer cell coordinates (cx, cy) of each position, clipped to the grid."""
    xlo, xhi, ylo, yhi = config.box
    nx, ny = config.grid_shape
    c = config.cell_size
    cx = jnp.clip(jnp.floor((pos[:, 0] - xlo) / c).astype(jnp.int32), 0, nx - 1)
    cy = jnp.clip(jnp.floor((pos[:, 1] - ylo) / c).astype(jnp.int32), 0, ny - 1)
    return cx, cy


def build(config: Config, pos, radius):
    """Build the neighbour list for positions ``pos`` (N,2) and radii (N,).

    Returns ``(nbr, overflow)``: nbr (K,N) int32 (slot-major; column i = partners of i, sorted
    ascending and padded with N); overflow is True
    when a row had more than K candidates or a cell held more than ``cell_capacity`` particles (the
    list is then incomplete and the runner must re-allocate and replay).
    A pair (i, j) is listed when |x_i - x_j| < r_i + r_j + skin.
    """
    n = config.n
    K = config.nbr_capacity
    C = config.cell_capacity
    nx, ny = config.grid_shape
    ncell = nx * ny
    cx, cy = cell_coords(config, pos)
    cid = cx * ny + cy
    order = jnp.argsort(cid).astype(jnp.int32)
    sorted_cid = cid[order]
    cells = jnp.arange(ncell, dtype=jnp.int32)
    start = jnp.searchsorted(sorted_cid, cells, side="left").astype(jnp.int32)
    stop = jnp.searchsorted(sorted_cid, cells, side="right").astype(jnp.int32)
    count = stop - start
    cell_overflow = jnp.max(count) > C

    offsets = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int32)
    ncx = cx[:, None] + offsets[None, :, 0]                       # (N, 9)
    ncy = cy[:, None] + offsets[None, :, 1]
    valid_cell = (ncx >= 0) & (ncx < nx) & (ncy >= 0) & (ncy < ny)
    ncid = jnp.where(valid_cell, ncx * ny + ncy, 0)
    slot = jnp.arange(C, dtype=jnp.int32)
    st = start[ncid][:, :, None] + slot[None, None, :]              # (N, 9, C)
    ok = valid_cell[:, :, None] & (slot[None, None, :] < count[ncid][:, :, None])
    cand = jnp.where(ok, order[jnp.clip(st, 0, n - 1)], n).reshape(n, 9 * C)

    pos_pad = jnp.concatenate([pos, jnp.full((1, 2), jnp.inf, pos.dtype)], axis=0)
    rad_pad = jnp.concatenate([radius, jnp.zeros((1,), radius.dtype)])
    d = pos_pad[cand] - pos[:, None, :]
    d2 = jnp.sum(d * d, axis=-1)
    cut = radius[:, None] + rad_pad[cand] + config.skin
    self_id = jnp.arange(n, dtype=jnp.int32)[:, None]
    mask = (cand < n) & (cand != self_id) & (d2 < cut * cut)
    key = jnp.where(mask, cand, n)
    nrow = jnp.sum(mask, axis=1)
    row_overflow = jnp.max(nrow) > K
    if K <= key.shape[1]:
        neg, _ = jax.lax.top_k(-key, K)  # the K smallest ids, ascending
        nbr = -neg
    else:
        nbr = jnp.concatenate([jnp.sort(key, axis=1),
                               jnp.full((n, K - key.shape[1]), n, jnp.int32)], axis=1)
    # (N,K) -> (K,N) as an explicit gather: a plain transpose lets XLA keep the list column-major
    # inside the step loop, and the pair kernel then reads each slot with a stride of K
    flat = nbr.astype(jnp.int32).reshape(-1)
    idx = jnp.arange(n, dtype=jnp.int32)[None, :] * K + jnp.arange(K, dtype=jnp.int32)[:, None]
    return flat[idx], cell_overflow | row_overflow


def remap_history(old_nbr, old_vals, new_nbr, sentinel):
    """Carry per-slot history ``old_vals`` (K_old,N) from ``old_nbr`` to the slots of ``new_nbr``
    (slot-major layouts, (K_old,N) and (K_new,N)).

    Slots are matched by partner id; partners absent from the old list start at zero.
    Works for any K_old, K_new (used on rebuild and on re-allocation).
    """
    match = (new_nbr[:, None, :] == old_nbr[None, :, :]) & (old_nbr[None, :, :] != sentinel)
    return jnp.sum(jnp.where(match, old_vals[None, :, :], jnp.zeros((), old_vals.dtype)), axis=1)


def max_displacement(pos, pos_ref):
    d = pos - pos_ref
    return jnp.sqrt(jnp.max(jnp.sum(d * d, axis=-1)))


def suggest_grid(pos, radius, skin, margin=None):
    """Host helper: a (box, cell_size) pair covering ``pos`` with a margin [m]."""
    pos = np.asarray(pos)
    radius = np.asarray(radius)
    rmax = float(radius.max()) if radius.size else 0.0
    cell = 2.0 * rmax + skin
    m = cell if margin is None else margin
    lo = pos.min(axis=0) - m
    hi = pos.max(axis=0) + m
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])), cell


def spatial_order(pos, cell_size):
    """Host helper: a permutation that sorts particles by grid cell (row-major in x, then y).

    Cell-sorted particles keep a row's neighbours close in memory, which speeds up the gathers of the
    pair kernel. Apply it to every per-particle input array before building the state.
    """
    pos = np.asarray(pos)
    lo = pos.min(axis=0)
    cx = np.floor((pos[:, 0] - lo[0]) / cell_size).astype(np.int64)
    cy = np.floor((pos[:, 1] - lo[1]) / cell_size).astype(np.int64)
    return np.lexsort((pos[:, 0], cx, cy))
