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
import numpy as np
from numpy.typing import ArrayLike

from pembjax.dem import neighbors
from pembjax.dem.contact import pair_forces
from pembjax.dem.damping import damped
from pembjax.dem.parameters import check_params, make_params
from pembjax.dem.types import Config, Params, State
from pembjax.dem.walls import candidates as wall_candidates
from pembjax.dem.walls import dense_candidates, wall_forces, wall_velocities
from pembjax.precision import resolve_dtype

__all__ = ["needs_rebuild", "rebuild", "maybe_rebuild", "physics_step", "make_step", "make_advance",
           "start_from_synchronous", "make_batched_step", "scan_steps", "scan_observe", "make_params",
           "check_params", "init_state", "reallocate"]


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
    else:                    # no tangential history without friction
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
    return state.replace(nbr=nbr, pairs=pairs, pair_slot=pair_slot, shear=shear, fn=fn, wall_cand=cand,
                         pos_ref=state.pos, wall_ref=state.wall_p0, overflow=state.overflow | ovf,
                         n_rebuilds=state.n_rebuilds + 1)


def maybe_rebuild(config: Config, state: State) -> State:
    """:func:`rebuild` if :func:`needs_rebuild` (a ``lax.cond``), else the state itself."""
    return jax.lax.cond(needs_rebuild(config, state), functools.partial(rebuild, config, carry_fn=False),
                        lambda s: s, state)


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
        upd.update(wall_vel=wvel, wall_p0=state.wall_p0 + wvel * dt,
                   wall_p1=state.wall_p1 + wvel * dt)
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
    return jax.jit(lambda s, p: physics_step(config, maybe_rebuild(config, s), p,
                                             synchronous_start=True))(state, params)


def make_batched_step(config: Config) -> Callable[[State, Params], State]:
    """One cycle for a batch of scenes of the same shape (leading axis on state *and* params).

    The rebuild decision is taken once for the whole batch (rebuild all if any member needs it) so
    that the rebuild stays a real branch; under a plain ``jax.vmap(step_fn)`` a conditional becomes a
    select and the rebuild would run every step. Rebuilding a member that did not need it is harmless
    (history is carried by partner id), so results equal the unbatched ones.
    """
    def bstep(states: State, params: Params) -> State:
        need = jnp.any(jax.vmap(functools.partial(needs_rebuild, config))(states))
        states = jax.lax.cond(need, jax.vmap(functools.partial(rebuild, config, carry_fn=False)),
                              lambda s: s, states)
        return jax.vmap(functools.partial(physics_step, config))(states, params)
    return bstep


def scan_steps(step_fn: Callable, state: State, params: Params, n_steps: int,
               checkpoint_every: int = 0) -> State:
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


def scan_observe(step_fn: Callable, state: State, params: Params, n_records: int, every: int,
                 observe: Callable, checkpoint: bool = False,
                 between: Optional[Callable] = None) -> Tuple[State, object]:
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


# ------------------------------------------------------------------ construction helpers

def init_state(config: Config, pos: ArrayLike, radius: ArrayLike, *, density: Optional[ArrayLike] = None,
               mass: Optional[ArrayLike] = None, vel: Optional[ArrayLike] = None,
               omega: Optional[ArrayLike] = None, wall_p0: Optional[ArrayLike] = None,
               wall_p1: Optional[ArrayLike] = None, max_overlap: float = 0.05) -> State:
    """Build the initial :class:`State` (host-side validation, then the first neighbour list).

    pos (N,2) [m], radius (N,) [m], density [kg/m^3] (unit-thickness disks: m = rho pi r^2) or mass
    (N,) [kg]; vel (N,2) [m/s] and omega (N,) [rad/s] are the half-step velocities (default 0);
    wall_p0, wall_p1 (W,2) [m]. Raises ``ValueError`` for bad shapes, non-positive radii, density or mass,
    NaN or infinity in any input, and initial overlaps larger than ``max_overlap`` times the smaller
    radius of a pair.
    """
    dtype = resolve_dtype(config.dtype)
    pos = np.asarray(pos, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    n = config.n
    if pos.shape != (n, 2):
        raise ValueError(f"pos must have shape ({n}, 2); got {pos.shape}")
    if radius.shape != (n,):
        raise ValueError(f"radius must have shape ({n},); got {radius.shape}")
    if not np.all(np.isfinite(pos)):
        i = int(np.argmax(~np.all(np.isfinite(pos), axis=1)))
        raise ValueError(f"pos must be finite [m]; particle {i} is at {pos[i]}")
    if not np.all(np.isfinite(radius) & (radius > 0)):
        i = int(np.argmax(~(np.isfinite(radius) & (radius > 0))))
        raise ValueError(f"radius must be > 0 m and finite; particle {i} has {radius[i]!r}")
    if mass is None:
        if density is None:
            raise ValueError("give density [kg/m^3] or mass [kg]")
        d = np.asarray(density, dtype=np.float64)
        if d.ndim not in (0, 1) or (d.ndim == 1 and d.shape != (n,)):
            raise ValueError(f"density must be a scalar or have shape ({n},); got {d.shape}")
        if not np.all(np.isfinite(d) & (d > 0)):
            raise ValueError(f"density must be > 0 kg/m^3 and finite; got {density!r}")
        mass = d * np.pi * radius ** 2
    mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,))
    if not np.all(np.isfinite(mass) & (mass > 0)):
        i = int(np.argmax(~(np.isfinite(mass) & (mass > 0))))
        raise ValueError(f"mass must be > 0 kg and finite; particle {i} has {mass[i]!r}")
    for name, x, shape, unit in (("vel", vel, (n, 2), "m/s"), ("omega", omega, (n,), "rad/s")):
        if x is not None:
            a = np.asarray(x, dtype=np.float64)
            try:
                np.broadcast_to(a, shape)
            except ValueError:
                raise ValueError(f"{name} must have shape {shape}; got {a.shape}") from None
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite [{unit}]; it holds NaN or inf")
    if not (isinstance(max_overlap, (int, float, np.integer, np.floating)) and np.isfinite(max_overlap)
            and max_overlap >= 0):
        raise ValueError(f"max_overlap must be >= 0 (x the smaller radius) and finite; got {max_overlap!r}")
    if not (all(np.isfinite(config.box)) and np.isfinite(config.cell_size) and config.cell_size > 0
            and config.box[0] < config.box[1] and config.box[2] < config.box[3]):
        raise ValueError(f"the Config's box {config.box} and cell_size {config.cell_size} must be finite, "
                         f"with xlo < xhi, ylo < yhi and cell_size > 0 [m]")
    xlo, xhi, ylo, yhi = config.box
    if config.cell_size < 2 * radius.max() + config.skin - 1e-15:
        raise ValueError(f"cell_size must be >= 2 r_max + skin = {2 * radius.max() + config.skin}; "
                         f"got {config.cell_size}")
    out = (pos[:, 0] < xlo) | (pos[:, 0] > xhi) | (pos[:, 1] < ylo) | (pos[:, 1] > yhi)
    if out.any():
        i = int(np.argmax(out))
        raise ValueError(f"particle {i} at {pos[i]} lies outside the box {config.box}")
    _check_overlaps(pos, radius, max_overlap)
    W = config.n_walls
    if W:
        if wall_p0 is None or wall_p1 is None:
            raise ValueError(f"the Config has {W} walls: give wall_p0 and wall_p1 of shape ({W}, 2)")
        wall_p0 = np.asarray(wall_p0, np.float64).reshape(W, 2)
        wall_p1 = np.asarray(wall_p1, np.float64).reshape(W, 2)
        if not (np.all(np.isfinite(wall_p0)) and np.all(np.isfinite(wall_p1))):
            raise ValueError("wall_p0 and wall_p1 must be finite [m]")
        if np.any(np.linalg.norm(wall_p1 - wall_p0, axis=1) <= 0):
            raise ValueError("every wall needs p1 != p0")
    else:
        wall_p0 = wall_p1 = np.zeros((0, 2))
    f = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    K, P = config.nbr_capacity, config.pair_capacity
    state = State(
        pos=f(pos), vel=f(np.zeros((n, 2)) if vel is None else vel),
        angle=f(np.zeros(n)), omega=f(np.zeros(n) if omega is None else omega),
        force=f(np.zeros((n, 2))), torque=f(np.zeros(n)),
        radius=f(radius), mass=f(mass), inertia=f(0.5 * mass * radius ** 2),
        nbr=jnp.full((K, n), n, jnp.int32), pairs=jnp.full((2, P), n, jnp.int32),
        pair_slot=jnp.full((K, n), P, jnp.int32), shear=f(np.zeros(P)), fn=f(np.zeros(P)),
        pos_ref=f(pos), wall_p0=f(wall_p0), wall_p1=f(wall_p1), wall_ref=f(wall_p0),
        wall_cand=dense_candidates(config) if config.wall_capacity >= n else
        jnp.full((W, config.wall_capacity), n, jnp.int32), wall_vel=f(np.zeros((W, 2))),
        wall_shear=f(np.zeros((n, W))), wall_fn=f(np.zeros((n, W))), wall_force=f(np.zeros((W, 2))),
        step=jnp.asarray(0, jnp.int32), time=f(0.0), overflow=jnp.asarray(False),
        n_rebuilds=jnp.asarray(0, jnp.int32))
    return _jitted_rebuild(config)(state)


@functools.lru_cache(maxsize=64)
def _jitted_rebuild(config: Config) -> Callable[[State], State]:
    """The compiled :func:`rebuild` of one Config (kept: a scene built again on the same Config, e.g. each
    run of a calibration, compiles it once)."""
    return jax.jit(functools.partial(rebuild, config))


@functools.lru_cache(maxsize=64)
def _jitted_relist(config: Config) -> Callable:
    return jax.jit(lambda st: _relist(config, st, st.pos))


def _check_overlaps(pos, radius, max_overlap):
    """Refuse initial overlaps above ``max_overlap`` x min(r_i, r_j) (host-side, O(N) cell hashing)."""
    n = len(radius)
    if n < 2:
        return
    cell = 2 * radius.max()
    keys = np.floor(pos / cell).astype(np.int64)
    buckets = {}
    for i, k in enumerate(map(tuple, keys)):
        buckets.setdefault(k, []).append(i)
    for (cx, cy), members in buckets.items():
        cand = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                cand.extend(buckets.get((cx + dx, cy + dy), ()))
        cand = np.array(cand)
        mem = np.array(members)
        d = np.linalg.norm(pos[mem][:, None] - pos[cand][None], axis=-1)
        ov = radius[mem][:, None] + radius[cand][None] - d
        rel = ov / np.minimum(radius[mem][:, None], radius[cand][None])
        rel[mem[:, None] == cand[None]] = -np.inf
        if rel.max() > max_overlap:
            a, b = np.unravel_index(np.argmax(rel), rel.shape)
            raise ValueError(f"initial overlap of particles {mem[a]} and {cand[b]} is "
                             f"{rel[a, b]:.3g} x the smaller radius, above max_overlap={max_overlap} "
                             f"(separate them or raise max_overlap)")


def reallocate(config: Config, state: State, new_config: Config) -> State:
    """Move ``state`` to a Config with other capacities, keeping every shear history by partner id."""
    nbr, pairs, pair_slot, shear, fn, cand, ovf = _jitted_relist(new_config)(state)
    return state.replace(nbr=nbr, pairs=pairs, pair_slot=pair_slot, shear=shear, fn=fn, wall_cand=cand,
                         pos_ref=state.pos, wall_ref=state.wall_p0, overflow=ovf)
