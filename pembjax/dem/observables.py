"""Observables of a DEM state: energies, momenta, contact lists, coordination, stresses (SI units)."""

from __future__ import annotations

from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from pembjax.dem.neighbors import full_view
from pembjax.dem.stiffness import pair_values
from pembjax.dem.types import Config, Params, State


def synchronous_velocity(state: State, dt: ArrayLike) -> Tuple[jax.Array, jax.Array]:
    """Velocities at the time of the last force evaluation.

    After a step the state holds x_{n+1}, v_{n+1/2} and the forces F_n evaluated at x_n; the
    synchronous velocity is v_n = v_{n+1/2} - dt/2 F_n / m (exact without local damping). Energies
    built from it pair with the contact forces (fn, shear) of the same step, i.e. with x_n.
    """
    v = state.vel - 0.5 * dt * state.force / state.mass[:, None]
    w = state.omega - 0.5 * dt * state.torque / state.inertia
    return v, w


def kinetic_energy(state: State, dt: Optional[ArrayLike] = None) -> jax.Array:
    """Translational + rotational kinetic energy [J] (per metre of thickness).

    With ``dt`` the synchronous velocities are used (the right choice for energy balances of the
    leapfrog scheme); without it the stored half-step velocities.
    """
    if dt is None:
        v, w = state.vel, state.omega
    else:
        v, w = synchronous_velocity(state, dt)
    return 0.5 * jnp.sum(state.mass * jnp.sum(v * v, axis=1)) + 0.5 * jnp.sum(state.inertia * w * w)


def _pair_stiffness(config: Config, params: Params, state: State):
    """Contact stiffnesses (kn_c, ks_c) of the listed pairs (scalars for uniform stiffness)."""
    n = config.n
    i = jnp.where(state.pairs[0] < n, state.pairs[0], 0)
    j = jnp.where(state.pairs[1] < n, state.pairs[1], 0)
    return pair_values(config, params, i, j)[:2]


def strain_energy(config: Config, state: State, params: Params) -> jax.Array:
    """Elastic energy [J] stored in the normal and shear springs of the last force evaluation."""
    kn_c, ks_c = _pair_stiffness(config, params, state)
    e = 0.5 * jnp.sum(state.fn**2 / kn_c) + 0.5 * jnp.sum(ks_c * state.shear**2)
    if config.n_walls:
        kn_p = jnp.broadcast_to(params.kn, (config.n,))[:, None]
        ks_p = jnp.broadcast_to(params.ks, (config.n,))[:, None]
        kn_w = kn_p * params.wall_kn[None] / (kn_p + params.wall_kn[None])
        ks_w = ks_p * params.wall_ks[None] / (ks_p + params.wall_ks[None])
        e = e + 0.5 * jnp.sum(state.wall_fn**2 / kn_w) + 0.5 * jnp.sum(ks_w * state.wall_shear**2)
    return e


def potential_energy(state: State, params: Params) -> jax.Array:
    """Gravitational potential energy [J] at x_n = x_{n+1} - v_{n+1/2} dt: -sum m g . x_n."""
    x_n = state.pos - state.vel * params.dt
    return -jnp.sum(state.mass * (x_n @ params.gravity))


def total_energy(config: Config, state: State, params: Params) -> jax.Array:
    """Kinetic (synchronous) + strain + gravitational potential energy [J]."""
    return kinetic_energy(state, params.dt) + strain_energy(config, state, params) + potential_energy(state, params)


def momentum(state: State, dt: Optional[ArrayLike] = None) -> jax.Array:
    """Total linear momentum (2,) [kg m/s]."""
    v = state.vel if dt is None else synchronous_velocity(state, dt)[0]
    return jnp.sum(state.mass[:, None] * v, axis=0)


def contacts(config: Config, state: State) -> dict:
    """Host list of active particle-particle contacts (each once, i < j).

    Returns a dict of numpy arrays: i, j, fn [N], shear [m] (tangential spring displacement),
    normal (unit vector from i to j), point [m] (contact point at the middle of the overlap).
    """
    pairs = np.asarray(state.pairs)
    fn = np.asarray(state.fn)
    keep = np.flatnonzero((pairs[0] < config.n) & (fn > 0))
    ii, jj = pairs[0, keep], pairs[1, keep]
    pos = np.asarray(state.pos)
    r = np.asarray(state.radius)
    d = pos[jj] - pos[ii]
    dist = np.linalg.norm(d, axis=1)
    nrm = d / dist[:, None]
    overlap = r[ii] + r[jj] - dist
    point = pos[ii] + nrm * (r[ii] - 0.5 * overlap)[:, None]
    return dict(i=ii, j=jj, fn=fn[keep], shear=np.asarray(state.shear)[keep], normal=nrm, point=point)


def normal_force_sum(state: State, include_walls: bool = True) -> jax.Array:
    """Sum of the normal contact forces [N] on each particle (N,), walls included by default."""
    f = jnp.sum(full_view(state.pair_slot, state.fn), axis=0)
    if include_walls and state.wall_fn.shape[-1]:
        f = f + jnp.sum(state.wall_fn, axis=1)
    return f


def coordination(config: Config, state: State, include_walls: bool = False) -> jax.Array:
    """Contacts per particle (N,) from the last force evaluation."""
    z = jnp.sum(full_view(state.pair_slot, state.fn) > 0, axis=0)
    if include_walls and config.n_walls:
        z = z + jnp.sum(state.wall_fn > 0, axis=1)
    return z


def stress_moments(config: Config, state: State, params: Params) -> jax.Array:
    """Per-particle stress moment M_p = sum_c (x_c - x_p) (x) F_c [N m] (N, 2, 2).

    Particle-particle contacts of the last force evaluation; the lever arm is the radius along the
    contact normal and F the force acting on the particle (spring part of the shear force). Summed over
    a region and divided by its area this is the study's eq. 6 (:func:`region_stress`).
    """
    n = config.n
    nbr = state.nbr.T  # (N, K)
    valid = nbr < n
    j = jnp.where(valid, nbr, 0)
    d = state.pos[j] - state.pos[:, None, :]
    dist = jnp.sqrt(jnp.where(valid, jnp.sum(d * d, -1), 1.0))
    nvec = d / dist[..., None]
    t = jnp.stack([-nvec[..., 1], nvec[..., 0]], -1)
    ks_c = _pair_stiffness(config, params, state)[1]
    if jnp.ndim(ks_c):  # per pair (not one uniform value): to the (N, K) slots
        ks_c = full_view(state.pair_slot, ks_c).T
    fn_t = full_view(state.pair_slot, state.fn).T
    shear_t = full_view(state.pair_slot, state.shear).T
    fs = jnp.where(fn_t > 0, -ks_c * shear_t, 0.0)
    F = -fn_t[..., None] * nvec + fs[..., None] * t
    arm = state.radius[:, None, None] * nvec
    return jnp.einsum("nki,nkj->nij", arm, F)


def region_stress(config: Config, state: State, params: Params, mask: jax.Array, area: float) -> jax.Array:
    """Average stress tensor [Pa] (2,2) over the particles selected by ``mask`` (N,) bool (eq. 6).

    sigma_ij = (1 - n) / sum_p S_p * sum_p sum_c (x_c - x_p)_i F_j. Since (1 - n) / sum S_p = 1 / A for a
    region of area A [m^2] (unit thickness), this is (1 / area) * sum. The lever arm is the radius along
    the contact normal; F is the force acting on the particle. Particle-particle contacts only (place
    regions away from walls). Sign: compression negative (mechanics convention).
    """
    m = stress_moments(config, state, params)
    return jnp.sum(jnp.where(mask[:, None, None], m, 0.0), axis=0) / area


def porosity(
    pos: ArrayLike, radius: ArrayLike, window: Tuple[float, float, float, float], resolution: Optional[float] = None
) -> float:
    """Porosity (void area fraction) of the rectangle ``window = (x0, x1, y0, y1)`` [m] (host, numpy).

    The disks are rasterised on a grid of pixels of size ``resolution`` [m] (default: min radius / 8,
    i.e. an area error well below 1e-3 for the study's disks); disks crossing the window's edges are
    clipped exactly at pixel resolution.
    """
    pos = np.asarray(pos, dtype=np.float64)
    r = np.asarray(radius, dtype=np.float64)
    x0, x1, y0, y1 = window
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"window must have x1 > x0 and y1 > y0; got {window}")
    h = float(r.min()) / 8.0 if resolution is None else float(resolution)
    nx = max(1, int(round((x1 - x0) / h)))
    ny = max(1, int(round((y1 - y0) / h)))
    hx, hy = (x1 - x0) / nx, (y1 - y0) / ny
    solid = np.zeros((ny, nx), dtype=bool)
    xc = x0 + hx * (0.5 + np.arange(nx))
    yc = y0 + hy * (0.5 + np.arange(ny))
    sel = np.flatnonzero((pos[:, 0] + r > x0) & (pos[:, 0] - r < x1) & (pos[:, 1] + r > y0) & (pos[:, 1] - r < y1))
    for i in sel:
        (px, py), ri = pos[i], r[i]
        a = max(0, int((px - ri - x0) / hx))
        b = min(nx, int((px + ri - x0) / hx) + 2)
        c = max(0, int((py - ri - y0) / hy))
        d = min(ny, int((py + ri - y0) / hy) + 2)
        if a >= b or c >= d:
            continue
        dx = xc[a:b][None, :] - px
        dy = yc[c:d][:, None] - py
        solid[c:d, a:b] |= dx * dx + dy * dy < ri * ri
    return 1.0 - float(solid.mean())
