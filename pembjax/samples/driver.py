"""The compaction scene: disks and plane walls on the DEM engine, driven from the host.

:class:`CompactionScene` holds one scene of a sample's preparation (g = 0, mu = 0, no rotation, linear
contacts with wall stiffness = particle stiffness) and its evolving state. It moves a VELOCITY wall (a
platen) to a target height in whole chunks, cycles to an rms-speed equilibrium, changes radii, and is
rebuilt when walls are added or removed. The compaction procedures of :mod:`pembjax.samples.compaction`
and :mod:`pembjax.samples.multilayer` are written with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from pembjax import dem

if TYPE_CHECKING:
    from pembjax.dem.types import State


def equilibrium_observe(state: State) -> dict:
    """Per-chunk records of a compaction: kinetic energy [J/m], largest and rms disk speed [m/s], wall forces [N/m]."""
    v2 = jnp.sum(state.vel * state.vel, axis=1)
    return {
        "ke": 0.5 * jnp.sum(state.mass * v2),
        "vmax": jnp.sqrt(jnp.max(v2)),
        "vrms": jnp.sqrt(jnp.mean(v2)),
        "wall_force": state.wall_force,
    }


class CompactionScene:
    """A scene of the compaction (particles + walls) and its evolving state, rebuilt when walls change."""

    def __init__(self, pos, rad, walls, *, box, kn, dt, damping, density, chunk, skin=None):
        self.rad = np.asarray(rad, float)
        self.box = box
        self.kw = dict(
            kn=kn,
            ks=kn / 1.5,
            mu=0.0,
            damping=damping,
            gravity=None,
            dt=dt,
            rotation=False,
            friction=False,
            box=box,
            skin=skin,
        )
        self.density = density
        self.chunk = int(chunk)
        self.steps = 0
        self._build(np.asarray(pos, float), walls)

    def _build(self, pos, walls):
        sc = dem.Scene(pos, self.rad, density=self.density)
        for w in walls:
            sc.add_wall(
                w["p0"], w["p1"], kind=w.get("kind", "plane"), mode=w.get("mode", "fixed"), name=w.get("name", "")
            )
        self.walls = walls
        self.config, self.state, self.params = sc.build(**self.kw, max_overlap=0.5)

    def rebuild(self, walls):
        """Same particles at rest, another wall set (walls removed, added or frozen)."""
        pos = np.asarray(self.state.pos)
        self.rad = np.asarray(self.state.radius)
        self._build(pos, walls)

    def set_radii(self, radii):
        """New radii (masses follow, unit-thickness disks) and a fresh neighbour list."""
        r = jnp.asarray(radii, self.state.radius.dtype)
        m = self.density * jnp.pi * r * r
        st = self.state.replace(radius=r, mass=m, inertia=0.5 * m * r * r)
        self.state = dem.rebuild(self.config, st)
        self.rad = np.asarray(radii, float)

    def wall_index(self, name):
        return [w.get("name") for w in self.walls].index(name)

    def advance(self, n_steps, velocity=None):
        """Run ``n_steps`` with the given (W, 2) wall velocities (zeros if None)."""
        W = self.config.n_walls
        v = np.zeros((W, 2)) if velocity is None else np.asarray(velocity, float)
        self.params = self.params.replace(wall_velocity=jnp.asarray(v, self.params.dt.dtype))
        if n_steps <= 0:
            return None
        res = dem.run(
            self.config,
            self.state,
            self.params,
            int(n_steps),
            chunk=self.chunk,
            observe=equilibrium_observe,
            max_overlap=0.5,
        )
        self.config, self.state = res.config, res.state
        self.steps += res.steps
        return res

    def platen_to(self, name, y_target, speed):
        """Move the VELOCITY plane ``name`` vertically to ``y_target`` [m] at ``speed`` [m/s]."""
        w = self.wall_index(name)
        y_now = float(self.state.wall_p0[w, 1])
        dist = y_target - y_now
        dt = float(self.params.dt)
        n = int(np.ceil(abs(dist) / (speed * dt)))
        n = -(-n // self.chunk) * self.chunk  # whole chunks: one compiled program per scene
        if n == 0:
            return
        v = np.zeros((self.config.n_walls, 2))
        v[w, 1] = dist / (n * dt)
        self.advance(n, v)
        # remove the round-off of n steps of v dt: snap the platen to its target
        p0 = np.asarray(self.state.wall_p0).copy()
        p1 = np.asarray(self.state.wall_p1).copy()
        p0[w, 1] = p1[w, 1] = y_target
        self.state = self.state.replace(
            wall_p0=jnp.asarray(p0), wall_p1=jnp.asarray(p1), wall_vel=jnp.zeros_like(self.state.wall_vel)
        )
        self.advance(0)

    def equilibrate(self, max_steps, v_tol, min_steps=0):
        """Cycle with fixed walls until the rms disk speed is below ``v_tol`` [m/s] (whole chunks)."""
        done = 0
        vrms = np.inf
        while done < max_steps:
            res = self.advance(self.chunk)
            done += self.chunk
            vrms = float(res.records["vrms"][-1])
            if done >= min_steps and vrms < v_tol:
                break
        # settle: zero the residual velocities (a static sample at rest)
        self.state = self.state.replace(vel=jnp.zeros_like(self.state.vel))
        return done, vrms
