"""Frozen reference for tests/test_dem_step_options.py: the calibration's own copy of the engine's cycle
(tanh local damping, fixed servo contact count), as the former calibrate module biaxial_fit had it before the
engine took these choices as Config options (``damping_law="tanh"``, ``servo_stiffness="fixed"``).
The engine's composed step must stay equal to it bit for bit."""

import functools

import jax
import jax.numpy as jnp

from pembjax.dem import engine


def smooth_physics_step(config, state, params, n_ref, v_eps: float, w_eps: float):
    """:func:`pembjax.dem.engine.physics_step` with the local-damping sign(v) replaced by tanh(v / v_eps)
    (and sign(omega) by tanh(omega / w_eps)); everything else is the engine's cycle.

    Why: the linearisation of F_d = -alpha |F| sign(v) has no dissipation (sign has zero derivative; the
    factor 1 -/+ alpha switches with every velocity reversal), so forward/reverse tangents grow
    exponentially within a few hundred quasi-static steps (measured in benchmarks/calibration.md) and
    ignore the force jumps at the reversals. With tanh the primal is continuous and its linearisation
    holds a viscous term alpha |F| / v_eps near v = 0.

    The servo gain a / (K_c dt) uses K_c = n_ref x the particle-wall contact stiffness with a fixed
    contact count ``n_ref`` (W,) per wall instead of the engine's current count: the count jumps when a
    contact opens or closes, which makes the wall velocity (hence q) a discontinuous function of
    (kn, ks, mu) in discrete time.
    """
    from pembjax.dem.contact import pair_forces
    from pembjax.dem.walls import wall_forces, wall_velocities

    force, torque, shear, fn = pair_forces(config, params, state)
    upd = dict(shear=shear, fn=fn)
    fw, tw, wshear, wfn, wall_force, kc = wall_forces(config, params, state)
    force = force + fw
    torque = torque + tw
    upd.update(wall_shear=wshear, wall_fn=wfn, wall_force=wall_force)
    dt = params.dt
    f_tot = force - params.damping * jnp.abs(force) * jnp.tanh(state.vel / v_eps)
    vel = state.vel + f_tot * (dt / state.mass)[:, None]
    pos = state.pos + vel * dt
    upd.update(vel=vel, pos=pos, force=force, torque=torque)
    if config.rotation:
        t_tot = torque - params.damping * jnp.abs(torque) * jnp.tanh(state.omega / w_eps)
        omega = state.omega + t_tot * dt / state.inertia
        upd.update(omega=omega, angle=state.angle + omega * dt)
    kn_p = jnp.mean(jnp.broadcast_to(params.kn, (config.n,)))
    kc_ref = n_ref * kn_p * params.wall_kn / (kn_p + params.wall_kn)
    del kc
    wvel = wall_velocities(config, params, state, upd["wall_force"], kc_ref)
    upd.update(wall_vel=wvel, wall_p0=state.wall_p0 + wvel * dt, wall_p1=state.wall_p1 + wvel * dt)
    upd.update(step=state.step + 1, time=state.time + dt)
    return state.replace(**upd)


def make_batched_smooth_step(config, n_ref, v_eps: float, w_eps: float):
    """:func:`pembjax.dem.engine.make_batched_step` with :func:`smooth_physics_step`."""
    if config.gravity or config.dashpots or not config.local_damping or not config.n_walls:
        raise ValueError(
            "the smoothed step is written for the biaxial scene (walls, local damping, no gravity, no dashpots)"
        )

    def bstep(states, params):
        need = jnp.any(jax.vmap(functools.partial(engine.needs_rebuild, config))(states))
        states = jax.lax.cond(need, jax.vmap(functools.partial(engine.rebuild, config)), lambda s: s, states)
        return jax.vmap(functools.partial(smooth_physics_step, config, v_eps=v_eps, w_eps=w_eps))(states, params, n_ref)

    return bstep
