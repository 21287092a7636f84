"""Cell list -> fixed-capacity, id-sorted neighbour list with a Verlet skin, built inside jit.

Layout: a *full* (both directions) dense list of partner ids stored slot-major, ``nbr[k, i]`` (K, N):
the k-th partner of particle i, each column sorted ascending and padded with the sentinel ``N``.
Slot-major storage lets the pair kernel walk the slots as contiguous (N,) rows with no transposes
(measured: 13 % of the pair kernel at 25k disks). A full list costs two evaluations per pair but needs no
scatter-add (the forces on particle i are a sum over its own row), which is what vectorises well on CPU and GPU.

Sorting each row by partner id makes the force sum independent of when the list was rebuilt: the
same contacts always sit in the same order, and non-touching neighbours contribute exact zeros.

Contacts are evaluated once per pair (Newton's third law): at each rebuild the full list is compacted
into a *pair list* ``pairs`` (2, P) of the listed pairs (i, j), i < j, ordered by i then j and padded
with N (:func:`pair_list`), and ``pair_slot`` (K, N) maps every slot of the full list to its pair. The pair
kernel then walks the P pairs once (about 2.7 pairs per disk in a dense packing against K = 10 slots),
and the force on particle i is gathered back through its own row of ``pair_slot``, in the row's order,
so the sum is still independent of when the list was rebuilt. Per-contact history (shear displacement,
normal force) is stored per pair, (P,).

Shear history survives every rebuild and every re-allocation: pairs are matched by their partner ids
(:func:`remap_pairs`), never by position in the list.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.dem.types import Config

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def cell_coords(config: Config, pos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Integer cell coordinates (cx, cy) of each position, clipped to the grid."""
    xlo, xhi, ylo, yhi = config.box
    nx, ny = config.grid_shape
    c = config.cell_size
    cx = jnp.clip(jnp.floor((pos[:, 0] - xlo) / c).astype(jnp.int32), 0, nx - 1)
    cy = jnp.clip(jnp.floor((pos[:, 1] - ylo) / c).astype(jnp.int32), 0, ny - 1)
    return cx, cy


def build(config: Config, pos: jax.Array, radius: jax.Array) -> tuple[jax.Array, jax.Array]:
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
    ncx = cx[:, None] + offsets[None, :, 0]  # (N, 9)
    ncy = cy[:, None] + offsets[None, :, 1]
    valid_cell = (ncx >= 0) & (ncx < nx) & (ncy >= 0) & (ncy < ny)
    ncid = jnp.where(valid_cell, ncx * ny + ncy, 0)
    slot = jnp.arange(C, dtype=jnp.int32)
    st = start[ncid][:, :, None] + slot[None, None, :]  # (N, 9, C)
    ok = valid_cell[:, :, None] & (slot[None, None, :] < count[ncid][:, :, None])
    cand = jax.lax.optimization_barrier(jnp.where(ok, order[jnp.clip(st, 0, n - 1)], n).reshape(n, 9 * C))

    # components as separate (N+1,) columns: gathering (N,2) rows is 4x slower on CPU (measured at 25k)
    inf = jnp.full((1,), jnp.inf, pos.dtype)
    x_pad = jnp.concatenate([pos[:, 0], inf])
    y_pad = jnp.concatenate([pos[:, 1], inf])
    rad_pad = jnp.concatenate([radius, jnp.zeros((1,), radius.dtype)])
    dx = x_pad[cand] - pos[:, 0, None]
    dy = y_pad[cand] - pos[:, 1, None]
    d2 = dx * dx + dy * dy
    cut = radius[:, None] + rad_pad[cand] + config.skin
    self_id = jnp.arange(n, dtype=jnp.int32)[:, None]
    mask = (cand < n) & (cand != self_id) & (d2 < cut * cut)
    # materialise the candidate ids once: fused into each consumer, XLA recomputed the gathers and
    # distances in every pass below (build 108 -> 33 ms at 25k disks)
    key = jax.lax.optimization_barrier(jnp.where(mask, cand, n))
    nrow = jnp.sum(key < n, axis=1)
    row_overflow = jnp.max(nrow) > K
    # the K smallest ids of each row, ascending, straight into the slot-major (K,N) layout: K passes of
    # "smallest id above the previous one" (ids in a row are distinct; padding N sorts last). Measured at
    # 25k disks: 12 ms, against 20 ms for a row sort plus 77 ms for its explicit (N,K) -> (K,N) gather
    # (a plain transpose let XLA keep the list column-major inside the step loop) and 95 ms for lax.top_k
    prev = jnp.full((n,), -1, jnp.int32)
    rows = []
    for _ in range(K):
        prev = jnp.min(jnp.where(key > prev[:, None], key, n), axis=1).astype(jnp.int32)
        rows.append(prev)
    nbr = jnp.stack(rows)
    return nbr, cell_overflow | row_overflow


def remap_history(old_nbr: jax.Array, old_vals: jax.Array, new_nbr: jax.Array, sentinel: int) -> jax.Array:
    """Carry per-slot history ``old_vals`` (K_old,N) from ``old_nbr`` to the slots of ``new_nbr``
    (slot-major layouts, (K_old,N) and (K_new,N)).

    Slots are matched by partner id; partners absent from the old list start at zero.
    Works for any K_old, K_new (used on rebuild and on re-allocation).
    """
    match = (new_nbr[:, None, :] == old_nbr[None, :, :]) & (old_nbr[None, :, :] != sentinel)
    return jnp.sum(jnp.where(match, old_vals[None, :, :], jnp.zeros((), old_vals.dtype)), axis=1)


def pair_list(nbr: jax.Array, pair_capacity: int) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Compact the full list ``nbr`` (K,N) into the pair list.

    Returns ``(pairs, pair_slot, kpos, overflow)``: pairs (2,P) int32, the pairs (i, j) with i < j in
    order of i then j, padded with N; pair_slot (K,N) int32, the pair of each slot of the full list
    (P for an empty slot); kpos (P,) int32, the flat slot-major position k*N + i of each pair in the row
    of its first particle (K*N for padding); overflow when the list holds more than P pairs.
    """
    K, n = nbr.shape
    P = int(pair_capacity)
    iota = jnp.arange(n, dtype=jnp.int32)
    first = (nbr < n) & (nbr > iota[None, :])  # (K,N): i owns the pair
    # particle-major order (i, then the row's ascending partner ids)
    flat = first.T.reshape(-1)
    count = jnp.sum(flat)
    pos_pm = jnp.cumsum(flat.astype(jnp.int32)) - 1  # pair index of owned slots
    owned_idx = jnp.where(flat, pos_pm, P).reshape(n, K).T  # (K,N)
    owned_idx = jnp.where(owned_idx < P, owned_idx, P)
    (sel,) = jnp.nonzero(flat, size=P, fill_value=n * K)
    i_of = (sel // K).astype(jnp.int32)
    k_of = (sel % K).astype(jnp.int32)
    valid = sel < n * K
    nbr_pad = jnp.concatenate([nbr, jnp.full((K, 1), n, nbr.dtype)], axis=1)
    j_of = jnp.where(valid, nbr_pad[jnp.where(valid, k_of, 0), jnp.where(valid, i_of, n)], n)
    pairs = jnp.stack([jnp.where(valid, i_of, n), j_of]).astype(jnp.int32)
    kpos = jnp.where(valid, k_of * n + i_of, K * n).astype(jnp.int32)
    # slots where i is the second particle: find i in the row of its partner j (< i)
    jj = jnp.where(nbr < n, nbr, 0)  # (K,N)
    rows = nbr[:, jj]  # (K',K,N): partners of j
    hit = rows == iota[None, None, :]
    kk = jnp.argmax(hit, axis=0)  # (K,N) slot of i in j's row
    other = owned_idx[kk, jj]
    second = (nbr < n) & (nbr < iota[None, :])
    pair_slot = jnp.where(first, owned_idx, jnp.where(second, other, P)).astype(jnp.int32)
    return pairs, pair_slot, kpos, count > P


def full_view(pair_slot: jax.Array, values: jax.Array, fill: float = 0.0) -> jax.Array:
    """Per-pair ``values`` (P,) seen from every slot of the full list: (K,N) (``fill`` for empty slots)."""
    pad = jnp.concatenate([values, jnp.full((1,), fill, values.dtype)])
    return pad[pair_slot]


def remap_pairs(
    old_nbr: jax.Array,
    old_pair_slot: jax.Array,
    old_vals: jax.Array,
    new_nbr: jax.Array,
    new_kpos: jax.Array,
    sentinel: int,
) -> jax.Array:
    """Carry per-pair history ``old_vals`` (P_old,) to the pairs of a new list, matched by partner ids.

    Pairs absent from the old list start at zero. Works for any capacities (rebuild, re-allocation).
    """
    old_full = full_view(old_pair_slot, old_vals)
    new_full = remap_history(old_nbr, old_full, new_nbr, sentinel)
    flat = jnp.concatenate([new_full.reshape(-1), jnp.zeros((1,), old_vals.dtype)])
    return flat[new_kpos]


def max_displacement(pos: jax.Array, pos_ref: jax.Array) -> jax.Array:
    """The largest distance of a row of ``pos`` (M,2) from the same row of ``pos_ref`` [m]."""
    d = pos - pos_ref
    return jnp.sqrt(jnp.max(jnp.sum(d * d, axis=-1)))


def moved_beyond(pos: jax.Array, pos_ref: jax.Array, limit) -> jax.Array:
    """True when a row of ``pos`` (M,2) lies more than ``limit`` [m] from the same row of ``pos_ref``:
    ``max_displacement(pos, pos_ref) > limit``, the same decision (sqrt is monotone, a sum of two terms
    is one rounding either way), in the form that XLA's CPU backend vectorises. Per step of the engine's
    rebuild test at 25,047 disks (one core): 15 us, against 215 us for the max of the row sums -- XLA
    reduces a trailing axis of 2 and a float max element by element (benchmarks/dem_throughput.md)."""
    dx = pos[:, 0] - pos_ref[:, 0]
    dy = pos[:, 1] - pos_ref[:, 1]
    return jnp.any(jnp.sqrt(dx * dx + dy * dy) > limit)


def suggest_grid(
    pos: ArrayLike, radius: ArrayLike, skin: float, margin: float | None = None
) -> tuple[tuple[float, float, float, float], float]:
    """Host helper: a (box, cell_size) pair covering ``pos`` with a margin [m]."""
    pos = np.asarray(pos)
    radius = np.asarray(radius)
    rmax = float(radius.max()) if radius.size else 0.0
    cell = 2.0 * rmax + skin
    m = cell if margin is None else margin
    lo = pos.min(axis=0) - m
    hi = pos.max(axis=0) + m
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])), cell


def spatial_order(pos: ArrayLike, cell_size: float) -> np.ndarray:
    """Host helper: a permutation that sorts particles by grid cell (row-major in x, then y).

    Cell-sorted particles keep a row's neighbours close in memory, which speeds up the gathers of the
    pair kernel. Apply it to every per-particle input array before building the state.
    """
    pos = np.asarray(pos)
    lo = pos.min(axis=0)
    cx = np.floor((pos[:, 0] - lo[0]) / cell_size).astype(np.int64)
    cy = np.floor((pos[:, 1] - lo[1]) / cell_size).astype(np.int64)
    return np.lexsort((pos[:, 0], cx, cy))
