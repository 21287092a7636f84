"""Linear contact law with Coulomb friction (PFC2D conventions), for particle pairs and walls.

For a contact with unit normal ``n`` (from the particle towards its partner), overlap ``delta`` and
tangent ``t = (-n_y, n_x)``:

* normal force magnitude ``fn = max(kn_c * delta + c_n * vn, 0)`` (no tension), ``vn`` the approach
  speed, ``c_n = 2 beta_n sqrt(m_eff kn_c)`` the optional dashpot;
* shear spring: the scalar tangential displacement ``s`` (along ``t``) is incremented by
  ``vt * dt``, where ``vt`` is the tangential relative velocity of the contact point including
  rotation (lever arm = particle radius, as in LAMMPS ``gran/hooke/history``). Storing ``s`` as a scalar
  along the current tangent is the exact 2D form of "rotating the shear spring into the current
  tangent plane". ``fs = -(ks_c s + c_s vt)``, capped at ``mu_c fn``; on slip the spring is rescaled
  so that the stored displacement reproduces the capped force;
* force on the particle ``F = -fn n + fs t``; torque ``tau = r fs``.

Contact stiffness is the series combination of the two bodies' stiffnesses (study eq. 3), the contact
friction the smaller of the two coefficients. The history of contacts that open is reset to zero.
"""

from __future__ import annotations

from typing import Optional, Tuple

import jax
import jax.numpy as jnp

from pembjax.dem.stiffness import pair_values, series
from pembjax.dem.types import Config, Params, State

__all__ = ["linear_contact", "pair_forces", "series"]


def linear_contact(
    delta: jax.Array,
    nx: jax.Array,
    ny: jax.Array,
    dvx: jax.Array,
    dvy: jax.Array,
    wsum: Optional[jax.Array],
    shear_old: jax.Array,
    touch: jax.Array,
    kn_c: jax.Array,
    ks_c: jax.Array,
    mu_c: jax.Array,
    dt: jax.Array,
    m_eff: Optional[jax.Array] = None,
    beta_n: Optional[jax.Array] = None,
    beta_s: Optional[jax.Array] = None,
    friction: bool = True,
) -> Tuple[jax.Array, ...]:
    """Evaluate the linear contact law element-wise (components kept as separate arrays, which
    vectorises far better on CPU than trailing (...,2) axes).

    delta: overlap [m]; (nx, ny): unit normal towards the partner; (dvx, dvy): velocity of the
    particle minus that of the partner [m/s]; wsum: rotational contribution to the tangential speed
    (omega_i r_i + omega_j r_j) [m/s] or None; shear_old: stored tangential displacement [m] (its dtype
    is that of the spring's accumulation and of ``shear_new``; the law itself runs in ``delta``'s dtype);
    touch: bool contact mask. Returns ``(Fx, Fy, fs, fn, shear_new)``: the force on the particle [N],
    the signed tangential force along t = (-ny, nx) [N] and the normal force fn >= 0 [N].
    friction=False (static): no tangential force (fs = 0, shear_new = 0), as with mu_c = 0.
    """
    tx, ty = -ny, nx
    vt = dvx * tx + dvy * ty
    if wsum is not None:
        vt = vt + wsum
    zero = jnp.zeros((), delta.dtype)
    fn = kn_c * delta
    damped = m_eff is not None
    if damped:
        vn = dvx * nx + dvy * ny
        fn = fn + 2.0 * beta_n * jnp.sqrt(m_eff * kn_c) * vn
    fn = jnp.where(touch, jnp.maximum(fn, zero), zero)
    if not friction:
        zeros = jnp.zeros_like(fn)
        return -fn * nx, -fn * ny, zeros, fn, zeros
    # the spring accumulates in shear_old's dtype: float64 in the mixed mode, where the law runs in float32
    # (a float32 spring of 1e-6 m would drop increments below 6e-14 m, the creep of a packing at rest)
    hi = shear_old.dtype
    s_acc = jnp.where(touch, shear_old + (vt * dt).astype(hi), jnp.zeros((), hi))
    s = s_acc.astype(delta.dtype)
    fs = -ks_c * s
    if damped:
        cs = 2.0 * beta_s * jnp.sqrt(m_eff * ks_c)
        fs = fs - cs * vt
    cap = mu_c * fn
    afs = jnp.abs(fs)
    slip = afs > cap
    ratio = cap / jnp.where(slip, afs, 1.0)
    if damped:
        off = cs * vt / ks_c
        s = jnp.where(slip, (ratio * (s + off) - off).astype(hi), s_acc)
    else:
        s = jnp.where(slip, (ratio * s).astype(hi), s_acc)
    fs = jnp.where(touch, jnp.where(slip, ratio * fs, fs), zero)
    Fx = fs * tx - fn * nx
    Fy = fs * ty - fn * ny
    return Fx, Fy, fs, fn, s


def _flat_gathers(gathered: Tuple[jax.Array, ...]) -> Tuple[jax.Array, ...]:
    """The pair kernel's gathered positions and radii, fenced by ``lax.optimization_barrier`` on a CPU.

    XLA emits a gather of a (P,) index as a (P,1) array and, left alone, moves the reshape back to (P,)
    past the arithmetic that uses it, so the separation, the overlap and the unit normal are computed on
    (P,1) arrays, which its CPU loop emitter runs about twice as slowly as flat ones (the sum of two
    squared differences over 75,141 elements: 90 us against 48 us, one core). The barrier keeps the
    reshape next to the gather. Values are untouched (a barrier is the identity; trajectories bit for bit,
    tests/test_dem_engine.py); the step at 25,047 disks runs 1.22x faster on one core
    (benchmarks/dem_throughput.md, "DEM throughput"). On other backends the gathers are
    left to XLA's fusion, which that measurement does not cover.
    """
    if jax.default_backend() != "cpu":
        return gathered
    return jax.lax.optimization_barrier(gathered)


def pair_forces(config: Config, params: Params, state: State) -> Tuple[jax.Array, ...]:
    """Contact forces between particles, each listed pair evaluated once (Newton's third law).

    The contact law runs on the pair list (``state.pairs``, (2,P), i < j): one pass of (P,) columns.
    The force on each particle is then gathered back through its own row of ``state.pair_slot`` (K,N),
    slot by slot in the row's order (+F for the pair's first particle, -F for its second; the shear
    force's torque has the same sign for both), so no scatter is needed and the sum does not depend on
    when the list was rebuilt. Measured on the 25,047-disk packing (one core): 1.6 ms against 3.4 ms for
    evaluating every pair from both ends (benchmarks/dem_throughput.md).

    ``config.contact_dtype="float32"`` (mixed precision): the geometry (``dx``, ``dy``, overlap, unit
    normal) is computed in the state's float64, the contact law, the per-pair outputs and the gather in
    float32, the shear spring accumulates in float64; force and torque come back in float64, ``shear``
    and ``fn`` in the state's dtype.

    Returns ``(force (N,2), torque (N,), shear (P,), fn (P,))`` (per pair, like ``state.shear``).
    """
    n = config.n
    pos, vel, r = state.pos, state.vel, state.radius
    pi, pj = state.pairs[0], state.pairs[1]
    valid = pi < n
    i = jnp.where(valid, pi, 0)
    j = jnp.where(valid, pj, 0)
    x, y, vx, vy = pos[:, 0], pos[:, 1], vel[:, 0], vel[:, 1]
    xi, xj, yi, yj, ri, rj = _flat_gathers((x[i], x[j], y[i], y[j], r[i], r[j]))
    dx = xj - xi
    dy = yj - yi
    d2 = dx * dx + dy * dy
    ok = valid & (d2 > 0)
    inv = jax.lax.rsqrt(jnp.where(ok, d2, 1.0))
    delta = ri + rj - d2 * inv
    touch = ok & (delta > 0)
    if config.rotation:
        wr = state.omega * r
        wsum = wr[i] + wr[j]
    else:
        wsum = None
    knc, ksc, muc = pair_values(config, params, i, j)
    m_eff = series(state.mass[i], state.mass[j]) if config.dashpots else None
    geometry = (delta, dx * inv, dy * inv, vx[i] - vx[j], vy[i] - vy[j], wsum)
    material = (knc, ksc, muc, params.dt, m_eff, params.beta_n, params.beta_s)
    if config.contact_dtype is not None:  # Config allows it only beside dtype="float64"
        # mixed precision: the geometry and the relative velocities above are float64; the contact law,
        # its per-pair outputs and the gather below run in float32, the shear spring (state.shear)
        # accumulates in float64 (measured: gathering float32 velocities instead gains nothing, 2.82e7
        # against 2.85e7 particle-steps/s at 25,047 disks)
        low = jnp.dtype(config.contact_dtype)
        geometry, material = (
            tuple(None if a is None else jnp.asarray(a).astype(low) for a in group) for group in (geometry, material)
        )
    fx, fy, fs, fn, shear = linear_contact(*geometry, state.shear, touch, *material, friction=config.friction)
    shear, fn = shear.astype(state.shear.dtype), fn.astype(state.pos.dtype)
    zero = jnp.zeros((1,), fx.dtype)
    fx, fy, fs = (jnp.concatenate([a, zero]) for a in (fx, fy, fs))
    iota = jnp.arange(n, dtype=state.nbr.dtype)
    # the K slots unrolled (K is static): XLA fuses the chain of gathers and adds into one pass over the
    # particles; the additions stay in slot order, so the sums are those of a loop over the slots
    ax = ay = at = jnp.zeros((n,), fx.dtype)
    for k in range(state.pair_slot.shape[0]):
        q = state.pair_slot[k]
        sgn = jnp.where(state.nbr[k] > iota, 1.0, -1.0).astype(fx.dtype)
        ax, ay, at = ax + sgn * fx[q], ay + sgn * fy[q], at + fs[q]
    force = jnp.stack([ax, ay], axis=1).astype(pos.dtype)
    torque = at.astype(r.dtype) * r if config.rotation else jnp.zeros_like(r)
    return force, torque, shear, fn
