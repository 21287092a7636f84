"""Rigid walls: finite segments and one-sided planes, prescribed-velocity and servo-controlled.

Geometry: wall w runs from ``p0`` to ``p1``; its *inward normal* (the side the particles live on, and
the direction a servo wall advances in) is the left normal of ``p1 - p0``. A SEGMENT is two-sided and its
end points act as corners; a PLANE is the infinite line through p0 and p1 and pushes back any particle
whose centre lies less than a radius in front of it (or behind it).

Particle-wall contacts use the linear law of :mod:`pembjax.dem.contact` with the series combination of
the particle's and the wall's stiffness (so a wall with kn_w = kn behaves like a partner particle of the
same stiffness) and friction min(mu, mu_w); the effective mass is the particle's. Each particle-wall pair
keeps its own shear history.

Servo law (PFC): v = clip(G (F_target - F_measured), -vmax, vmax) along the inward normal,
G = a / (K_c dt) with K_c the summed normal stiffness of the wall's contacts (floored at one wall-contact
stiffness so an empty wall approaches at the capped speed), F_measured the normal force the particles
exert on the wall, F_target = stress x length x 1 m.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pembjax.dem.contact import linear_contact, series
from pembjax.dem.types import PLANE, SERVO, VELOCITY


def inward_normal(p0, p1):
    e = p1 - p0
    L = jnp.sqrt(jnp.sum(e * e, axis=-1, keepdims=True))
    return jnp.stack([-e[..., 1], e[..., 0]], axis=-1) / L


def wall_forces(config, params, state):
    """Particle-wall contact forces.

    Returns ``(force (N,2), torque (N,), wall_shear (N,W), wall_fn (N,W), wall_force (W,2), kc (W,))``
    where wall_force is the force the particles exert on each wall and kc the summed contact normal
    stiffness on each wall.
    """
    is_plane = np.array([w.kind == PLANE for w in config.walls])
    pos, r = state.pos, state.radius
    p0, p1 = state.wall_p0, state.wall_p1
    e = p1 - p0
    L2 = jnp.sum(e * e, axis=-1)
    xp = pos[:, None, :] - p0[None, :, :]                   # (N,W,2)
    tproj = jnp.sum(xp * e[None], axis=-1) / L2[None]
    tc = jnp.clip(tproj, 0.0, 1.0)
    dvec = xp - tc[..., None] * e[None]                     # contact point -> particle centre
    dseg2 = jnp.sum(dvec * dvec, axis=-1)
    dseg = jnp.sqrt(jnp.where(dseg2 > 0, dseg2, 1.0))
    nw = inward_normal(p0, p1)                              # (W,2)
    sd = jnp.sum(xp * nw[None], axis=-1)
    if is_plane.all():
        dist = sd
        nx = jnp.broadcast_to(-nw[None, :, 0], sd.shape)
        ny = jnp.broadcast_to(-nw[None, :, 1], sd.shape)
    elif not is_plane.any():
        dist = dseg
        nx, ny = -dvec[..., 0] / dseg, -dvec[..., 1] / dseg
    else:
        dist = jnp.where(is_plane[None], sd, dseg)
        nx = jnp.where(is_plane[None], -nw[None, :, 0], -dvec[..., 0] / dseg)
        ny = jnp.where(is_plane[None], -nw[None, :, 1], -dvec[..., 1] / dseg)
    delta = r[:, None] - dist
    touch = (delta > 0) & (is_plane[None] | (dseg2 > 0))
    dvx = state.vel[:, 0:1] - state.wall_vel[None, :, 0]
    dvy = state.vel[:, 1:2] - state.wall_vel[None, :, 1]
    wsum = (state.omega * r)[:, None] if config.rotation else None
    if config.uniform_stiffness:
        kn_p, ks_p, mu_p = params.kn, params.ks, params.mu
    else:
        n = config.n
        kn_p = jnp.broadcast_to(params.kn, (n,))[:, None]
        ks_p = jnp.broadcast_to(params.ks, (n,))[:, None]
        mu_p = jnp.broadcast_to(params.mu, (n,))[:, None]
    kn_c = series(kn_p, params.wall_kn[None])
    ks_c = series(ks_p, params.wall_ks[None])
    mu_c = jnp.minimum(mu_p, params.wall_mu[None])
    m_eff = state.mass[:, None] if config.dashpots else None
    Fx, Fy, fs, fn, s = linear_contact(delta, nx, ny, dvx, dvy, wsum, state.wall_shear, touch, kn_c,
                                       ks_c, mu_c, params.dt, m_eff, params.beta_n, params.beta_s)
    force = jnp.stack([jnp.sum(Fx, axis=1), jnp.sum(Fy, axis=1)], axis=1)
    torque = jnp.sum(fs, axis=1) * r if config.rotation else jnp.zeros_like(r)
    wall_force = -jnp.stack([jnp.sum(Fx, axis=0), jnp.sum(Fy, axis=0)], axis=1)
    kc = jnp.sum(jnp.where(touch, jnp.broadcast_to(kn_c, touch.shape), 0.0), axis=0)
    return force, torque, s, fn, wall_force, kc
def servo_length(config, params, state):
    """Length [m] that multiplies each servo wall's target stress."""
    lengths = []
    mid = 0.5 * (state.wall_p0 + state.wall_p1)
    nw = inward_normal(state.wall_p0, state.wall_p1)
    for w, spec in enumerate(config.walls):
        if spec.mode == SERVO and spec.servo_length_walls is not None:
            a, b = spec.servo_length_walls
            lengths.append(jnp.abs(jnp.sum((mid[a] - mid[b]) * nw[a])))
        else:
            lengths.append(params.servo_length[w])
    return jnp.stack(lengths)


def wall_velocities(config, params, state, wall_force, kc):
    """Velocity (W,2) [m/s] of every wall for the coming step (fixed, prescribed or servo)."""
    modes = np.array([w.mode for w in config.walls])
    zero = jnp.zeros_like(params.wall_velocity)
    vel = jnp.where((modes == VELOCITY)[:, None], params.wall_velocity, zero)
    if config.has_servo:
        nw = inward_normal(state.wall_p0, state.wall_p1)
        f_meas = -jnp.sum(wall_force * nw, axis=-1)
        f_target = params.servo_stress * servo_length(config, params, state)
        k_floor = series(jnp.mean(jnp.broadcast_to(params.kn, (config.n,))), params.wall_kn)
        gain = params.servo_gain / (jnp.maximum(kc, k_floor) * params.dt)
        speed = jnp.clip(gain * (f_target - f_meas), -params.servo_vmax, params.servo_vmax)
        vel = jnp.where((modes == SERVO)[:, None], speed[:, None] * nw, vel)
    return vel
