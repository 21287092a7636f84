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

import jax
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

    Walls are few and their kinds static, so the kernel is a Python loop over walls, each working on
    (N,) columns with only its own geometry (a plane needs no projection onto a segment).

    Returns ``(force (N,2), torque (N,), wall_shear (N,W), wall_fn (N,W), wall_force (W,2), kc (W,))``
    where wall_force is the force the particles exert on each wall and kc the summed contact normal
    stiffness on each wall.
    """
    n = config.n
    x, y = state.pos[:, 0], state.pos[:, 1]
    vx, vy = state.vel[:, 0], state.vel[:, 1]
    r = state.radius
    wr = state.omega * r if config.rotation else None
    if config.uniform_stiffness:
        kn_p, ks_p, mu_p = params.kn, params.ks, params.mu
    else:
        kn_p = jnp.broadcast_to(params.kn, (n,))
        ks_p = jnp.broadcast_to(params.ks, (n,))
        mu_p = jnp.broadcast_to(params.mu, (n,))
    m_eff = state.mass if config.dashpots else None
    fx_tot = jnp.zeros_like(x)
    fy_tot = jnp.zeros_like(x)
    fs_tot = jnp.zeros_like(x)
    shears, fns, wforces, kcs = [], [], [], []
    for w, spec in enumerate(config.walls):
        p0, p1 = state.wall_p0[w], state.wall_p1[w]
        ex, ey = p1[0] - p0[0], p1[1] - p0[1]
        L = jnp.sqrt(ex * ex + ey * ey)
        nwx, nwy = -ey / L, ex / L                      # inward normal
        rx, ry = x - p0[0], y - p0[1]
        if spec.kind == PLANE:
            dist = rx * nwx + ry * nwy                 # signed distance to the line
            nx = jnp.broadcast_to(-nwx, x.shape)
            ny = jnp.broadcast_to(-nwy, x.shape)
            touch = r - dist > 0
        else:
            tc = jnp.clip((rx * ex + ry * ey) / (L * L), 0.0, 1.0)
            dxc, dyc = rx - tc * ex, ry - tc * ey      # contact point -> particle centre
            d2 = dxc * dxc + dyc * dyc
            inv = jax.lax.rsqrt(jnp.where(d2 > 0, d2, 1.0))
            dist = d2 * inv
            nx, ny = -dxc * inv, -dyc * inv
            touch = (r - dist > 0) & (d2 > 0)
        delta = r - dist
        kn_c = series(kn_p, params.wall_kn[w])
        ks_c = series(ks_p, params.wall_ks[w])
        mu_c = jnp.minimum(mu_p, params.wall_mu[w])
        fx, fy, fs, fn, s_new = linear_contact(
            delta, nx, ny, vx - state.wall_vel[w, 0], vy - state.wall_vel[w, 1], wr,
            state.wall_shear[:, w], touch, kn_c, ks_c, mu_c, params.dt, m_eff, params.beta_n,
            params.beta_s)
        fx_tot, fy_tot, fs_tot = fx_tot + fx, fy_tot + fy, fs_tot + fs
        shears.append(s_new)
        fns.append(fn)
        wforces.append(jnp.stack([-jnp.sum(fx), -jnp.sum(fy)]))
        kcs.append(jnp.sum(jnp.where(touch, jnp.broadcast_to(kn_c, touch.shape), 0.0)))
    force = jnp.stack([fx_tot, fy_tot], axis=1)
    torque = fs_tot * r if config.rotation else jnp.zeros_like(r)
    return (force, torque, jnp.stack(shears, axis=1), jnp.stack(fns, axis=1), jnp.stack(wforces),
            jnp.stack(kcs))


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
