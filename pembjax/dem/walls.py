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
G = a / (K_c dt) with K_c the normal stiffness of the wall's contacts (floored at one wall-contact
stiffness so an empty wall approaches at the capped speed), F_measured the normal force the particles
exert on the wall, F_target = stress x length x 1 m. K_c follows the Config's ``servo_stiffness`` rule
(:func:`servo_stiffness`): summed over the current contacts (default), or a fixed contact count.
"""

from __future__ import annotations

from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.dem.contact import linear_contact
from pembjax.dem.stiffness import mean_particle_kn, particle_values, series
from pembjax.dem.types import PLANE, SERVO, VELOCITY, Config, Params, State, WallSpec


def inward_normal(p0: jax.Array, p1: jax.Array) -> jax.Array:
    """Unit inward (left) normal of the walls p0 -> p1 (..., 2)."""
    e = p1 - p0
    L = jnp.sqrt(jnp.sum(e * e, axis=-1, keepdims=True))
    return jnp.stack([-e[..., 1], e[..., 0]], axis=-1) / L


def _geometry(spec: WallSpec, p0, p1, x, y):
    """Distance of centres (x, y) to a wall and the unit normal from the particle towards the wall.

    Returns ``(dist, nx, ny, valid)``: a PLANE gives the signed distance (negative behind it) and its
    outward normal; a SEGMENT the distance to its closest point (end points act as corners); valid is
    False where a centre lies exactly on a segment (no normal)."""
    ex, ey = p1[0] - p0[0], p1[1] - p0[1]
    L = jnp.sqrt(ex * ex + ey * ey)
    nwx, nwy = -ey / L, ex / L  # inward normal
    rx, ry = x - p0[0], y - p0[1]
    if spec.kind == PLANE:
        dist = rx * nwx + ry * nwy  # signed distance to the line
        return dist, jnp.broadcast_to(-nwx, x.shape), jnp.broadcast_to(-nwy, x.shape), None
    tc = jnp.clip((rx * ex + ry * ey) / (L * L), 0.0, 1.0)
    dxc, dyc = rx - tc * ex, ry - tc * ey  # contact point -> particle centre
    d2 = dxc * dxc + dyc * dyc
    inv = jax.lax.rsqrt(jnp.where(d2 > 0, d2, 1.0))
    return d2 * inv, -dxc * inv, -dyc * inv, d2 > 0


def dense_candidates(config: Config) -> jax.Array:
    """The candidate rows of a Config without wall lists (``wall_capacity == n``): every particle."""
    return jnp.broadcast_to(jnp.arange(config.n, dtype=jnp.int32), (config.n_walls, config.n))


def candidates(
    config: Config, pos: jax.Array, radius: jax.Array, wall_p0: jax.Array, wall_p1: jax.Array
) -> Tuple[jax.Array, jax.Array]:
    """Contact candidates of every wall: ``(cand (W,Cw) int32, overflow)``.

    Row w lists, ascending and padded with N, the particles whose centre lies within radius + skin of
    wall w (in front of a plane, or anywhere behind it). Rebuilt with the neighbour list; between two
    rebuilds no particle and no wall moves more than skin / 2, so every contact that can form is listed.
    overflow: a wall had more than ``config.wall_capacity`` candidates (the runner re-allocates).
    """
    n, C = config.n, config.wall_capacity
    if C >= n:
        return dense_candidates(config), jnp.asarray(False)
    x, y = pos[:, 0], pos[:, 1]
    rows, over = [], jnp.asarray(False)
    for w, spec in enumerate(config.walls):
        dist, _, _, _ = _geometry(spec, wall_p0[w], wall_p1[w], x, y)
        near = dist < radius + config.skin
        (idx,) = jnp.nonzero(near, size=C, fill_value=n)
        rows.append(idx.astype(jnp.int32))
        over = over | (jnp.sum(near) > C)
    if not rows:
        return jnp.zeros((0, C), jnp.int32), over
    return jnp.stack(rows), over


def wall_forces(config: Config, params: Params, state: State) -> Tuple[jax.Array, ...]:
    """Particle-wall contact forces, evaluated on each wall's contact candidates (``state.wall_cand``).

    Walls are few and their kinds static, so the kernel is a Python loop over walls, each working on its
    (Cw,) candidate columns with only its own geometry (a plane needs no projection onto a segment). The
    candidates' forces are added into the particles' (an index appears once per wall, so the additions are
    the dense kernel's: non-candidates do not touch the wall and would add exact zeros; results agree with
    ``wall_capacity = n`` to rounding, see tests/test_dem_engine.py); measured on the 25,047-disk packing,
    the candidate lists make the wall kernel of 3 walls 0.51 -> 0.17 ms per step.

    Returns ``(force (N,2), torque (N,), wall_shear (N,W), wall_fn (N,W), wall_force (W,2), kc (W,))``
    where wall_force is the force the particles exert on each wall and kc the summed contact normal
    stiffness on each wall.
    """
    n = config.n
    x, y = state.pos[:, 0], state.pos[:, 1]
    vx, vy = state.vel[:, 0], state.vel[:, 1]
    r = state.radius
    wr = state.omega * r if config.rotation else None
    dense = config.wall_capacity >= n  # every particle is a candidate: no gathers needed
    fx_tot = jnp.zeros_like(x)
    fy_tot = jnp.zeros_like(x)
    fs_tot = jnp.zeros_like(x)
    wall_shear, wall_fn = state.wall_shear, state.wall_fn
    wforces, kcs = [], []
    for w, spec in enumerate(config.walls):
        if dense:
            idx = i = None
            g = lambda a: a  # noqa: E731
        else:
            idx = state.wall_cand[w]
            i = jnp.where(idx < n, idx, 0)
            g = lambda a, i=i: a[i]  # noqa: E731
        xi, yi, ri = g(x), g(y), g(r)
        dist, nx, ny, ok = _geometry(spec, state.wall_p0[w], state.wall_p1[w], xi, yi)
        delta = ri - dist
        touch = delta > 0 if dense else (idx < n) & (delta > 0)
        if ok is not None:
            touch = touch & ok
        kn_p, ks_p, mu_p = particle_values(config, params, i)
        kn_c = series(kn_p, params.wall_kn[w])
        ks_c = series(ks_p, params.wall_ks[w])
        mu_c = jnp.minimum(mu_p, params.wall_mu[w])
        m_eff = g(state.mass) if config.dashpots else None
        fx, fy, fs, fn, s_new = linear_contact(
            delta,
            nx,
            ny,
            g(vx) - state.wall_vel[w, 0],
            g(vy) - state.wall_vel[w, 1],
            g(wr) if wr is not None else None,
            g(state.wall_shear[:, w]),
            touch,
            kn_c,
            ks_c,
            mu_c,
            params.dt,
            m_eff,
            params.beta_n,
            params.beta_s,
            config.friction,
        )
        if dense:
            fx_tot, fy_tot, fs_tot = fx_tot + fx, fy_tot + fy, fs_tot + fs
            wall_shear = wall_shear.at[:, w].set(s_new)
            wall_fn = wall_fn.at[:, w].set(fn)
        else:
            fx_tot = fx_tot.at[idx].add(fx, mode="drop")
            fy_tot = fy_tot.at[idx].add(fy, mode="drop")
            fs_tot = fs_tot.at[idx].add(fs, mode="drop")
            wall_shear = wall_shear.at[idx, w].set(s_new, mode="drop")
            wall_fn = wall_fn.at[idx, w].set(fn, mode="drop")
        wforces.append(jnp.stack([-jnp.sum(fx), -jnp.sum(fy)]))
        kcs.append(jnp.sum(jnp.where(touch, jnp.broadcast_to(kn_c, touch.shape), 0.0)))
    force = jnp.stack([fx_tot, fy_tot], axis=1)
    torque = fs_tot * r if config.rotation else jnp.zeros_like(r)
    return force, torque, wall_shear, wall_fn, jnp.stack(wforces), jnp.stack(kcs)


def affine_velocity(
    frame: Tuple[int, int, int, int], pos: jax.Array, wall_p0: jax.Array, wall_vel: jax.Array
) -> jax.Array:
    """The affine velocity field (N, 2) [m/s] that four axis-aligned plane walls impose on the box they
    bound: frame = (left, right, floor, top) wall indices; the x-velocity is interpolated linearly in x
    between the left and right walls' x-velocities, the y-velocity in y between the floor's and the top's
    y-velocities (the homogeneous deformation of the box; zero when the walls are at rest)."""
    left, right, floor, top = frame
    fx = (pos[:, 0] - wall_p0[left, 0]) / (wall_p0[right, 0] - wall_p0[left, 0])
    fy = (pos[:, 1] - wall_p0[floor, 1]) / (wall_p0[top, 1] - wall_p0[floor, 1])
    vx = wall_vel[left, 0] + fx * (wall_vel[right, 0] - wall_vel[left, 0])
    vy = wall_vel[floor, 1] + fy * (wall_vel[top, 1] - wall_vel[floor, 1])
    return jnp.stack([vx, vy], axis=-1)


def servo_length(config: Config, params: Params, state: State) -> jax.Array:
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


def servo_stiffness(config: Config, params: Params, kc: Optional[jax.Array]) -> jax.Array:
    """K_c (W,) [N/m] of the servo gain a / (K_c dt), by the Config's ``servo_stiffness`` rule.

    ``"contacts"`` (default): ``kc``, the normal stiffness summed over each wall's current contacts
    (from :func:`wall_forces`). ``"fixed"``: ``params.servo_contacts`` x the contact stiffness of the
    mean particle kn with the wall's (series), whatever the contacts (``kc`` is not used): the count of
    the default rule jumps when a contact opens or closes, which makes the wall velocity a discontinuous
    function of the parameters in discrete time (the calibration's smooth model uses a count measured
    once on the initial packing).
    """
    if config.servo_stiffness == "fixed":
        kn_p = mean_particle_kn(config, params)
        return params.servo_contacts * kn_p * params.wall_kn / (kn_p + params.wall_kn)
    return kc


def wall_velocities(
    config: Config, params: Params, state: State, wall_force: jax.Array, kc: Optional[jax.Array]
) -> jax.Array:
    """Velocity (W,2) [m/s] of every wall for the coming step (fixed, prescribed or servo); ``kc`` (W,):
    the summed contact normal stiffness of each wall (:func:`wall_forces`), which the default
    servo-stiffness rule uses (:func:`servo_stiffness`)."""
    modes = np.array([w.mode for w in config.walls])
    zero = jnp.zeros_like(params.wall_velocity)
    vel = jnp.where((modes == VELOCITY)[:, None], params.wall_velocity, zero)
    if config.has_servo:
        kc = servo_stiffness(config, params, kc)
        nw = inward_normal(state.wall_p0, state.wall_p1)
        f_meas = -jnp.sum(wall_force * nw, axis=-1)
        f_target = params.servo_stress * servo_length(config, params, state)
        k_floor = series(mean_particle_kn(config, params), params.wall_kn)
        gain = params.servo_gain / (jnp.maximum(kc, k_floor) * params.dt)
        speed = jnp.clip(gain * (f_target - f_meas), -params.servo_vmax, params.servo_vmax)
        vel = jnp.where((modes == SERVO)[:, None], speed[:, None] * nw, vel)
    return vel
