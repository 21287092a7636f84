"""The initial :class:`~pembjax.dem.types.State`: :func:`init_state` validates the inputs on the host
(shapes, positive and finite values, the box, the cell size, initial overlaps) and builds the first
neighbour, pair and wall-candidate lists with :func:`pembjax.dem.engine.rebuild`.
"""

from __future__ import annotations

import functools
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from pembjax.dem.engine import rebuild
from pembjax.dem.types import Config, State
from pembjax.dem.walls import dense_candidates
from pembjax.precision import resolve_dtype

__all__ = ["init_state"]


def init_state(
    config: Config,
    pos: ArrayLike,
    radius: ArrayLike,
    *,
    density: Optional[ArrayLike] = None,
    mass: Optional[ArrayLike] = None,
    vel: Optional[ArrayLike] = None,
    omega: Optional[ArrayLike] = None,
    wall_p0: Optional[ArrayLike] = None,
    wall_p1: Optional[ArrayLike] = None,
    max_overlap: float = 0.05,
) -> State:
    """Build the initial :class:`State` (host-side validation, then the first neighbour list).

    pos (N,2) [m], radius (N,) [m], density [kg/m^3] (unit-thickness disks: m = rho pi r^2) or mass
    (N,) [kg]; vel (N,2) [m/s] and omega (N,) [rad/s] are the half-step velocities (default 0);
    wall_p0, wall_p1 (W,2) [m]. Raises ``ValueError`` for bad shapes, non-positive radii, density or mass,
    NaN or infinity in any input, and initial overlaps larger than ``max_overlap`` times the smaller
    radius of a pair.
    """
    dtype = resolve_dtype(config.dtype)
    pos = np.asarray(pos, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    n = config.n
    if pos.shape != (n, 2):
        raise ValueError(f"pos must have shape ({n}, 2); got {pos.shape}")
    if radius.shape != (n,):
        raise ValueError(f"radius must have shape ({n},); got {radius.shape}")
    if not np.all(np.isfinite(pos)):
        i = int(np.argmax(~np.all(np.isfinite(pos), axis=1)))
        raise ValueError(f"pos must be finite [m]; particle {i} is at {pos[i]}")
    if not np.all(np.isfinite(radius) & (radius > 0)):
        i = int(np.argmax(~(np.isfinite(radius) & (radius > 0))))
        raise ValueError(f"radius must be > 0 m and finite; particle {i} has {radius[i]!r}")
    if mass is None:
        if density is None:
            raise ValueError("give density [kg/m^3] or mass [kg]")
        d = np.asarray(density, dtype=np.float64)
        if d.ndim not in (0, 1) or (d.ndim == 1 and d.shape != (n,)):
            raise ValueError(f"density must be a scalar or have shape ({n},); got {d.shape}")
        if not np.all(np.isfinite(d) & (d > 0)):
            raise ValueError(f"density must be > 0 kg/m^3 and finite; got {density!r}")
        mass = d * np.pi * radius**2
    mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,))
    if not np.all(np.isfinite(mass) & (mass > 0)):
        i = int(np.argmax(~(np.isfinite(mass) & (mass > 0))))
        raise ValueError(f"mass must be > 0 kg and finite; particle {i} has {mass[i]!r}")
    for name, x, shape, unit in (("vel", vel, (n, 2), "m/s"), ("omega", omega, (n,), "rad/s")):
        if x is not None:
            a = np.asarray(x, dtype=np.float64)
            try:
                np.broadcast_to(a, shape)
            except ValueError:
                raise ValueError(f"{name} must have shape {shape}; got {a.shape}") from None
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite [{unit}]; it holds NaN or inf")
    if not (
        isinstance(max_overlap, (int, float, np.integer, np.floating)) and np.isfinite(max_overlap) and max_overlap >= 0
    ):
        raise ValueError(f"max_overlap must be >= 0 (x the smaller radius) and finite; got {max_overlap!r}")
    if not (
        all(np.isfinite(config.box))
        and np.isfinite(config.cell_size)
        and config.cell_size > 0
        and config.box[0] < config.box[1]
        and config.box[2] < config.box[3]
    ):
        raise ValueError(
            f"the Config's box {config.box} and cell_size {config.cell_size} must be finite, "
            f"with xlo < xhi, ylo < yhi and cell_size > 0 [m]"
        )
    xlo, xhi, ylo, yhi = config.box
    if config.cell_size < 2 * radius.max() + config.skin - 1e-15:
        raise ValueError(
            f"cell_size must be >= 2 r_max + skin = {2 * radius.max() + config.skin}; got {config.cell_size}"
        )
    out = (pos[:, 0] < xlo) | (pos[:, 0] > xhi) | (pos[:, 1] < ylo) | (pos[:, 1] > yhi)
    if out.any():
        i = int(np.argmax(out))
        raise ValueError(f"particle {i} at {pos[i]} lies outside the box {config.box}")
    _check_overlaps(pos, radius, max_overlap)
    W = config.n_walls
    if W:
        if wall_p0 is None or wall_p1 is None:
            raise ValueError(f"the Config has {W} walls: give wall_p0 and wall_p1 of shape ({W}, 2)")
        wall_p0 = np.asarray(wall_p0, np.float64).reshape(W, 2)
        wall_p1 = np.asarray(wall_p1, np.float64).reshape(W, 2)
        if not (np.all(np.isfinite(wall_p0)) and np.all(np.isfinite(wall_p1))):
            raise ValueError("wall_p0 and wall_p1 must be finite [m]")
        if np.any(np.linalg.norm(wall_p1 - wall_p0, axis=1) <= 0):
            raise ValueError("every wall needs p1 != p0")
    else:
        wall_p0 = wall_p1 = np.zeros((0, 2))
    f = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    K, P = config.nbr_capacity, config.pair_capacity
    state = State(
        pos=f(pos),
        vel=f(np.zeros((n, 2)) if vel is None else vel),
        angle=f(np.zeros(n)),
        omega=f(np.zeros(n) if omega is None else omega),
        force=f(np.zeros((n, 2))),
        torque=f(np.zeros(n)),
        radius=f(radius),
        mass=f(mass),
        inertia=f(0.5 * mass * radius**2),
        nbr=jnp.full((K, n), n, jnp.int32),
        pairs=jnp.full((2, P), n, jnp.int32),
        pair_slot=jnp.full((K, n), P, jnp.int32),
        shear=f(np.zeros(P)),
        fn=f(np.zeros(P)),
        pos_ref=f(pos),
        wall_p0=f(wall_p0),
        wall_p1=f(wall_p1),
        wall_ref=f(wall_p0),
        wall_cand=dense_candidates(config)
        if config.wall_capacity >= n
        else jnp.full((W, config.wall_capacity), n, jnp.int32),
        wall_vel=f(np.zeros((W, 2))),
        wall_shear=f(np.zeros((n, W))),
        wall_fn=f(np.zeros((n, W))),
        wall_force=f(np.zeros((W, 2))),
        step=jnp.asarray(0, jnp.int32),
        time=f(0.0),
        overflow=jnp.asarray(False),
        n_rebuilds=jnp.asarray(0, jnp.int32),
    )
    return _jitted_rebuild(config)(state)


@functools.lru_cache(maxsize=64)
def _jitted_rebuild(config: Config) -> Callable[[State], State]:
    """The compiled :func:`~pembjax.dem.engine.rebuild` of one Config (kept: a scene built again on the same
    Config, e.g. each run of a calibration, compiles it once)."""
    return jax.jit(functools.partial(rebuild, config))


def _check_overlaps(pos, radius, max_overlap):
    """Refuse initial overlaps above ``max_overlap`` x min(r_i, r_j) (host-side, O(N) cell hashing)."""
    n = len(radius)
    if n < 2:
        return
    cell = 2 * radius.max()
    keys = np.floor(pos / cell).astype(np.int64)
    buckets = {}
    for i, k in enumerate(map(tuple, keys)):
        buckets.setdefault(k, []).append(i)
    for (cx, cy), members in buckets.items():
        cand = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                cand.extend(buckets.get((cx + dx, cy + dy), ()))
        cand = np.array(cand)
        mem = np.array(members)
        d = np.linalg.norm(pos[mem][:, None] - pos[cand][None], axis=-1)
        ov = radius[mem][:, None] + radius[cand][None] - d
        rel = ov / np.minimum(radius[mem][:, None], radius[cand][None])
        rel[mem[:, None] == cand[None]] = -np.inf
        if rel.max() > max_overlap:
            a, b = np.unravel_index(np.argmax(rel), rel.shape)
            raise ValueError(
                f"initial overlap of particles {mem[a]} and {cand[b]} is "
                f"{rel[a, b]:.3g} x the smaller radius, above max_overlap={max_overlap} "
                f"(separate them or raise max_overlap)"
            )
