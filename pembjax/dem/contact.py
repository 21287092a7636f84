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

import jax
import jax.numpy as jnp


def series(a, b):
    """Series combination a b / (a + b) of two stiffnesses [N/m]."""
    return a * b / (a + b)


def linear_contact(delta, nx, ny, dvx, dvy, wsum, shear_old, touch, kn_c, ks_c, mu_c, dt,
                   m_eff=None, beta_n=None, beta_s=None):
    """Evaluate the linear contact law element-wise (components kept as separate arrays, which
    vectorises far better on CPU than trailing (...,2) axes).

    delta: overlap [m]; (nx, ny): unit normal towards the partner; (dvx, dvy): velocity of the
    particle minus that of the partner [m/s]; wsum: rotational contribution to the tangential speed
    (omega_i r_i + omega_j r_j) [m/s] or None; shear_old: stored tangential displacement [m];
    touch: bool contact mask. Returns ``(Fx, Fy, fs, fn, shear_new)``: the force on the particle [N],
    the signed tangential force along t = (-ny, nx) [N] and the normal force fn >= 0 [N].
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
    s = jnp.where(touch, shear_old + vt * dt, zero)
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
        s = jnp.where(slip, ratio * (s + off) - off, s)
    else:
        s = jnp.where(slip, ratio * s, s)
    fs = jnp.where(touch, jnp.where(slip, ratio * fs, fs), zero)
    Fx = fs * tx - fn * nx
    Fy = fs * ty - fn * ny
    return Fx, Fy, fs, fn, s


def pair_forces(config, params, state):
    """Contact forces between particles from the full neighbour list.

    The kernel runs as a ``lax.scan`` over the K neighbour *slots*: each iteration handles one (N,)
    row of the slot-major list (no transposes), so every intermediate stays cache-resident instead of materialising ~20 (N, K) arrays
    (memory-bound; 2-5x faster on CPU for 25k disks, see benchmarks/README.md).

    Returns ``(force (N,2), torque (N,), shear (K,N), fn (K,N))`` (slot-major, like ``state.nbr``).
    """
    n = config.n
    pos, vel, r = state.pos, state.vel, state.radius
    x, y, vx, vy = pos[:, 0], pos[:, 1], vel[:, 0], vel[:, 1]
    wr = state.omega * r if config.rotation else None
    if config.uniform_stiffness:
        kn = ks = mu = None
        kn_c = 0.5 * params.kn
        ks_c = 0.5 * params.ks
        mu_c = params.mu
    else:
        kn = jnp.broadcast_to(params.kn, (n,))
        ks = jnp.broadcast_to(params.ks, (n,))
        mu = jnp.broadcast_to(params.mu, (n,))
    m = state.mass if config.dashpots else None

    def slot(carry, xs):
        jk, sh = xs
        valid = jk < n
        j = jnp.where(valid, jk, 0)
        dx = x[j] - x
        dy = y[j] - y
        d2 = dx * dx + dy * dy
        ok = valid & (d2 > 0)
        inv = jax.lax.rsqrt(jnp.where(ok, d2, 1.0))
        dist = d2 * inv
        delta = r + r[j] - dist
        touch = ok & (delta > 0)
        wsum = wr + wr[j] if wr is not None else None
        if kn is None:
            knc, ksc, muc = kn_c, ks_c, mu_c
        else:
            knc, ksc, muc = series(kn, kn[j]), series(ks, ks[j]), jnp.minimum(mu, mu[j])
        m_eff = series(m, m[j]) if m is not None else None
        fx, fy, fs, fn, s_new = linear_contact(delta, dx * inv, dy * inv, vx - vx[j], vy - vy[j], wsum, sh,
                                               touch, knc, ksc, muc, params.dt, m_eff, params.beta_n,
                                               params.beta_s)
        fxa, fya, fsa = carry
        return (fxa + fx, fya + fy, fsa + fs), (s_new, fn)

    zero = jnp.zeros_like(x)
    (fx, fy, fs), (shear, fn) = jax.lax.scan(slot, (zero, zero, zero), (state.nbr, state.shear))
    force = jnp.stack([fx, fy], axis=1)
    torque = fs * r if config.rotation else jnp.zeros_like(r)
    return force, torque, shear, fn
