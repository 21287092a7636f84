"""The DEM step: ``(init_fn, step_fn)`` for one static :class:`~pembjax.dem.types.Config`.

One step (PFC's cycle, a central-difference / leapfrog scheme, equivalent in positions to LAMMPS's
velocity Verlet):

1. rebuild the neighbour list if a particle (or a wall with candidate lists) moved more than skin/2 since
   the last build (or every ``rebuild_every`` steps), carrying shear history by partner id;
2. contact forces at x_n from the half-step velocities v_{n-1/2} (shear increments vt dt);
3. body force m g (if compiled in);
4. local damping per degree of freedom, F_d = -alpha |F| s(v_{n-1/2}), s = sign by default
   (``Config.damping_law``, :mod:`pembjax.dem.damping`), v relative to the walls' affine field with
   ``Config.damping_frame``;
5. v_{n+1/2} = v_{n-1/2} + (F + F_d) dt / m,  x_{n+1} = x_n + v_{n+1/2} dt (and the same for rotation);
6. walls move with their prescribed or servo velocity (the servo's contact stiffness by
   ``Config.servo_stiffness``, :func:`pembjax.dem.walls.servo_stiffness`).

Only what the Config asks for is traced: no gravity term without gravity, no wall kernel without walls,
no servo without servo walls, no dashpots unless enabled, no rotation if frozen. The step's named
choices (damping law, servo-stiffness rule) are Config fields too, so every builder here
(:func:`make_step`, :func:`make_advance`, :func:`make_batched_step`, :func:`start_from_synchronous`)
and the runner take them without further arguments; their defaults are the PFC cycle, bit for bit.
A parameter that the Config compiles out is refused by :func:`check_params` (called by
:func:`make_params` and :func:`pembjax.dem.run`); a derivative with respect to such a leaf is exactly 0.

The rebuild is a real branch (``lax.cond``, or the rebuild between two inner loops of
:func:`make_advance`): the neighbour build (:func:`pembjax.dem.neighbors.build`) materialises its
candidate ids with ``lax.optimization_barrier`` so that XLA does not recompute its gathers and distances
in every consumer; the physics step itself has no barrier.
"""

from __future__ import annotations

import functools
from typing import Callable, Optional, Tuple

import jax
import jax.numpy as jnp

from pembjax.dem import neighbors
from pembjax.dem.contact import pair_forces
from pembjax.dem.damping import damped
from pembjax.dem.parameters import check_params, make_params
from pembjax.dem.types import Config, Params, State
from pembjax.dem.walls import candidates as wall_candidates
from pembjax.dem.walls import wall_forces, wall_velocities

__all__ = [
    "needs_rebuild",
    "rebuild",
    "maybe_rebuild",
    "physics_step",
    "make_step",
    "make_advance",
    "start_from_synchronous",
    "make_batched_step",
    "scan_steps",
    "scan_observe",
    "make_params",
    "check_params",
    "reallocate",
]


def needs_rebuild(config: Config, state: State) -> jax.Array:
    """Rebuild when a particle moved more than skin/2 since the last rebuild, or a wall did (walls with
    candidate lists only; a wall translates, so its p0 tells), or every ``rebuild_every`` steps."""
    if config.rebuild_every > 0:
        return (state.step % config.rebuild_every) == 0
    moved = neighbors.moved_beyond(state.pos, state.pos_ref, 0.5 * config.skin)
    if config.n_walls and config.wall_capacity < config.n:
        moved = moved | neighbors.moved_beyond(state.wall_p0, state.wall_ref, 0.5 * config.skin)
    return moved


def _relist(config: Config, state: State, pos, carry_fn: bool = True):
    """(nbr, pairs, pair_slot, shear, fn, wall_cand, overflow) of new lists at ``pos`` (walls at their
    current positions), history carried by partner id. ``carry_fn=False`` leaves ``fn`` (an output of
    the step, not a history) at zero: the step that follows recomputes it for every pair."""
    nbr, ovf = neighbors.build(config, pos, state.radius)
    pairs, pair_slot, kpos, povf = neighbors.pair_list(nbr, config.pair_capacity)
    if config.friction:
        shear = neighbors.remap_pairs(state.nbr, state.pair_slot, state.shear, nbr, kpos, config.n)
    else:  # no tangential history without friction
        shear = jnp.zeros_like(state.shear, shape=(config.pair_capacity,))
    if carry_fn:
        fn = neighbors.remap_pairs(state.nbr, state.pair_slot, state.fn, nbr, kpos, config.n)
    else:
        fn = jnp.zeros_like(state.fn, shape=(config.pair_capacity,))
    cand, wovf = wall_candidates(config, pos, state.radius, state.wall_p0, state.wall_p1)
    return nbr, pairs, pair_slot, shear, fn, cand, ovf | povf | wovf


def rebuild(config: Config, state: State, carry_fn: bool = True) -> State:
    """Rebuild the neighbour, pair and wall-candidate lists at the current positions, carrying the shear
    history (and the last step's normal forces, unless ``carry_fn=False``: the rebuild at the start of
    a step skips them, since the step recomputes ``fn`` -- 17 % of a rebuild at 25k disks)."""
    nbr, pairs, pair_slot, shear, fn, cand, ovf = _relist(config, state, state.pos, carry_fn)
    return state.replace(
        nbr=nbr,
        pairs=pairs,
        pair_slot=pair_slot,
        shear=shear,
        fn=fn,
        wall_cand=cand,
        pos_ref=state.pos,
        wall_ref=state.wall_p0,
        overflow=state.overflow | ovf,
        n_rebuilds=state.n_rebuilds + 1,
    )


def maybe_rebuild(config: Config, state: State) -> State:
    """:func:`rebuild` if :func:`needs_rebuild` (a ``lax.cond``), else the state itself."""
    return jax.lax.cond(
        needs_rebuild(config, state), functools.partial(rebuild, config, carry_fn=False), lambda s: s, state
    )


def physics_step(config: Config, state: State, params: Params, synchronous_start: bool = False) -> State:
    """Steps 2-6 of the cycle (no neighbour-list maintenance).

    synchronous_start=True performs the first step of a velocity-Verlet start instead (LAMMPS's
    ``run`` set-up): ``state.vel``/``omega`` are the synchronous velocities v_0, the forces at x_0 are
    evaluated without incrementing the shear history, and the kick is by dt/2 (v_{1/2} = v_0 + dt/2 a_0).
    After it, the leapfrog steps produce the same positions as velocity Verlet.
    """
    inc = params if not synchronous_start else params.replace(dt=jnp.zeros_like(params.dt))
    force, torque, shear, fn = pair_forces(config, inc, state)
    upd = dict(shear=shear, fn=fn)
    if config.n_walls:
        fw, tw, wshear, wfn, wall_force, kc = wall_forces(config, inc, state)
        force = force + fw
        torque = torque + tw
        upd.update(wall_shear=wshear, wall_fn=wfn, wall_force=wall_force)
    if config.gravity:
        force = force + state.mass[:, None] * params.gravity
    dt = params.dt
    kick = 0.5 * dt if synchronous_start else dt
    f_tot, t_tot = damped(config, params, state, force, torque)
    vel = state.vel + f_tot * (kick / state.mass)[:, None]
    pos = state.pos + vel * dt
    upd.update(vel=vel, pos=pos, force=force, torque=torque)
    if config.rotation:
        omega = state.omega + t_tot * kick / state.inertia
        upd.update(omega=omega, angle=state.angle + omega * dt)
    if config.n_walls:
        wvel = wall_velocities(config, params, state, upd["wall_force"], kc)
        upd.update(wall_vel=wvel, wall_p0=state.wall_p0 + wvel * dt, wall_p1=state.wall_p1 + wvel * dt)
    upd.update(step=state.step + 1, time=state.time + dt)
    return state.replace(**upd)


def make_step(config: Config) -> Callable[[State, Params], State]:
    """``step_fn(state, params) -> state``: one full DEM cycle (pure, jit/vmap/grad-able).

    The cycle's named choices come with the Config, e.g. the calibration's smooth model is
    ``make_step(config.replace(damping_law="tanh", damping_v_eps=v_eps, damping_w_eps=w_eps,
    servo_stiffness="fixed"))`` with ``params.servo_contacts`` holding the fixed counts."""

    def step_fn(state: State, params: Params) -> State:
        return physics_step(config, maybe_rebuild(config, state), params)

    return step_fn


def make_advance(config: Config) -> Callable[[State, Params, int], State]:
    """``advance(state, params, n_steps) -> state``: ``n_steps`` cycles, for the primal only.

    The same cycles as ``scan_steps(make_step(config), ...)``, bit for bit, but without a conditional
    in every step: an inner ``while_loop`` runs physics steps until the list needs a rebuild (or the
    steps are done) and the rebuild happens between two inner loops. A per-step ``lax.cond`` makes XLA
    copy the list buffers of the state in every step (0.5 ms of 3.7 ms at 25,047 disks on one core).
    ``while_loop`` has no reverse-mode derivative: differentiate through :func:`scan_steps` instead
    (forward mode, ``jax.jvp``, works through both).
    """

    def physics(s, p):
        return physics_step(config, s, p)

    def advance(state: State, params: Params, n_steps) -> State:
        target = state.step + jnp.asarray(n_steps, state.step.dtype)

        def inner_cond(s):
            return (s.step < target) & ~needs_rebuild(config, s)

        def outer_body(s):
            s = physics(maybe_rebuild(config, s), params)
            return jax.lax.while_loop(inner_cond, lambda c: physics(c, params), s)

        return jax.lax.while_loop(lambda s: s.step < target, outer_body, state)

    return advance


def start_from_synchronous(config: Config, state: State, params: Params) -> State:
    """First step for a state whose ``vel``/``omega`` are synchronous (t = 0) velocities.

    ``init_state`` takes half-step velocities v_{-1/2} (PFC's convention). Codes that start from
    v_0, like LAMMPS, do their first step as velocity Verlet; this function does the same (see
    ``physics_step(synchronous_start=True)``), so that a cross-check starts from the identical state.
    """
    return jax.jit(lambda s, p: physics_step(config, maybe_rebuild(config, s), p, synchronous_start=True))(
        state, params
    )


def make_batched_step(config: Config) -> Callable[[State, Params], State]:
    """One cycle for a batch of scenes of the same shape (leading axis on state *and* params).

    The rebuild decision is taken once for the whole batch (rebuild all if any member needs it) so
    that the rebuild stays a real branch; under a plain ``jax.vmap(step_fn)`` a conditional becomes a
    select and the rebuild would run every step. Rebuilding a member that did not need it is harmless
    (history is carried by partner id), so results equal the unbatched ones.
    """

    def bstep(states: State, params: Params) -> State:
        need = jnp.any(jax.vmap(functools.partial(needs_rebuild, config))(states))
        states = jax.lax.cond(need, jax.vmap(functools.partial(rebuild, config, carry_fn=False)), lambda s: s, states)
        return jax.vmap(functools.partial(physics_step, config))(states, params)

    return bstep


def scan_steps(step_fn: Callable, state: State, params: Params, n_steps: int, checkpoint_every: int = 0) -> State:
    """Run ``n_steps`` steps with ``lax.scan``.

    checkpoint_every > 0 nests the scan in chunks of that many steps wrapped in ``jax.checkpoint``:
    reverse-mode memory then scales with n_steps / checkpoint_every + checkpoint_every states
    instead of n_steps.
    """

    def body(s, _):
        return step_fn(s, params), None

    if checkpoint_every and n_steps > checkpoint_every:
        n_outer, rem = divmod(n_steps, checkpoint_every)

        @jax.checkpoint
        def chunk(s):
            return jax.lax.scan(body, s, None, length=checkpoint_every)[0]

        state = jax.lax.scan(lambda s, _: (chunk(s), None), state, None, length=n_outer)[0]
        if rem:
            state = jax.lax.scan(body, state, None, length=rem)[0]
        return state
    return jax.lax.scan(body, state, None, length=n_steps)[0]


def scan_observe(
    step_fn: Callable,
    state: State,
    params: Params,
    n_records: int,
    every: int,
    observe: Callable,
    checkpoint: bool = False,
    between: Optional[Callable] = None,
) -> Tuple[State, object]:
    """Run ``n_records * every`` steps, recording ``observe(state)`` after every ``every`` steps.

    Returns ``(final_state, records)`` with records stacked along a leading axis. With
    ``checkpoint=True`` each block of ``every`` steps is rematerialised in reverse mode. ``between``
    (optional, ``state -> state``) is applied to the carried state after each block, once it has been
    observed (e.g. to truncate tangents between blocks in a calibration).
    """

    def inner(s):
        return jax.lax.scan(lambda c, _: (step_fn(c, params), None), s, None, length=every)[0]

    if checkpoint:
        inner = jax.checkpoint(inner)

    def outer(s, _):
        s = inner(s)
        rec = observe(s)
        return (s if between is None else between(s)), rec

    return jax.lax.scan(outer, state, None, length=n_records)


# ------------------------------------------------------------------ re-allocation


@functools.lru_cache(maxsize=64)
def _jitted_relist(config: Config) -> Callable:
    return jax.jit(lambda st: _relist(config, st, st.pos))


def reallocate(config: Config, state: State, new_config: Config) -> State:
    """Move ``state`` to a Config with other capacities, keeping every shear history by partner id."""
    nbr, pairs, pair_slot, shear, fn, cand, ovf = _jitted_relist(new_config)(state)
    return state.replace(
        nbr=nbr,
        pairs=pairs,
        pair_slot=pair_slot,
        shear=shear,
        fn=fn,
        wall_cand=cand,
        pos_ref=state.pos,
        wall_ref=state.wall_p0,
        overflow=ovf,
    )
