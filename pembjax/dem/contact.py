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

import jax.numpy as jnp


def _perp(v):
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


def series(a, b):
    """Series combination a b / (a + b) of two stiffnesses [N/m]."""
    return a * b / (a + b)


def linear_contact(delta, nvec, dv, wsum, shear_old, touch, kn_c, ks_c, mu_c, dt,
                   m_eff=None, beta_n=None, beta_s=None):
    """Evaluate the linear contact law element-wise.

    delta: overlap [m]; nvec: (...,2) unit normal towards the partner; dv: (...,2) velocity of the
    particle minus that of the partner [m/s]; wsum: rotational contribution to the tangential speed
    (omega_i r_i + omega_j r_j) [m/s] or None; shear_old: stored tangential displacement [m];
    touch: bool contact mask. Returns ``(F (...,2), fs, fn, shear_new)`` with F the force on the
    particle [N], fs the signed tangential force along t [N], fn >= 0 the normal force [N].
    """
    t = _perp(nvec)
    vt = jnp.sum(dv * t, axis=-1)
    if wsum is not None:
        vt = vt + wsum
    zero = jnp.zeros((), delta.dtype)
    fn = kn_c * delta
    damped = m_eff is not None
    if damped:
        vn = jnp.sum(dv * nvec, axis=-1)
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
    fs = jnp.where(slip, ratio * fs, fs)
    fs = jnp.where(touch, fs, zero)
    F = -fn[..., None] * nvec + fs[..., None] * t
    return F, fs, fn, s


def pair_forces(config, params, state):
    """Contact forces between particles from the full neighbour list.

    Returns ``(force (N,2), torque (N,), shear (N,K), fn (N,K))``.
    """
    n = config.n
    pos, vel, r = state.pos, state.vel, state.radius
    nbr = state.nbr
    valid = nbr < n
    j = jnp.where(valid, nbr, 0)
    cols = [pos, vel, r[:, None]]
    if config.rotation:
        cols.append(state.omega[:, None])
    if not config.uniform_stiffness:
        cols += [jnp.broadcast_to(params.kn, (n,))[:, None],
                 jnp.broadcast_to(params.ks, (n,))[:, None],
                 jnp.broadcast_to(params.mu, (n,))[:, None]]
    if config.dashpots:
        cols.append(state.mass[:, None])
    packed = jnp.concatenate(cols, axis=1)
    g = packed[j]                                   # one gather of all partner data (N,K,F)
    mine = packed[:, None, :]
    dx = g[..., 0:2] - mine[..., 0:2]
    d2 = jnp.sum(dx * dx, axis=-1)
    ok = valid & (d2 > 0)
    dist = jnp.sqrt(jnp.where(ok, d2, 1.0))
    nvec = dx / dist[..., None]
    rj = g[..., 4]
    ri = mine[..., 4]
    delta = ri + rj - dist
    touch = ok & (delta > 0)
    dv = mine[..., 2:4] - g[..., 2:4]
    c = 5
    wsum = None
    if config.rotation:
        wsum = mine[..., c] * ri + g[..., c] * rj
        c += 1
    if config.uniform_stiffness:
        kn_c = 0.5 * params.kn
        ks_c = 0.5 * params.ks
        mu_c = params.mu
    else:
        kn_c = series(mine[..., c], g[..., c])
        ks_c = series(mine[..., c + 1], g[..., c + 1])
        mu_c = jnp.minimum(mine[..., c + 2], g[..., c + 2])
        c += 3
    m_eff = None
    if config.dashpots:
        m_eff = series(mine[..., c], g[..., c])
    F, fs, fn, s = linear_contact(delta, nvec, dv, wsum, state.shear, touch, kn_c, ks_c, mu_c,
                                  params.dt, m_eff, params.beta_n, params.beta_s)
    force = jnp.sum(F, axis=1)
    torque = jnp.sum(fs, axis=1) * r if config.rotation else jnp.zeros_like(r)
    return force, torque, s, fn
