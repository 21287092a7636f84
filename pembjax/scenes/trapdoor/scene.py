"""The trapdoor unit cell on the DEM engine: sample, walls, settling and the staged lowering.

Walls (indices in brackets; module docstring of :mod:`pembjax.scenes.trapdoor`): half pile caps [0],
[1], the trapdoor [2] (a VELOCITY wall), pile sides [3], [4], frictionless symmetry planes [5], [6].

Checkpoints. A run with ``checkpoint_dir`` keeps in that folder: ``case.json`` (the parameters that
determine the trajectory, :meth:`pembjax.scenes.trapdoor.case.TrapdoorCase.key`; a folder of another run
is refused), ``sample_lifts.npz`` (the multilayer compaction after each finished lift, so a kill during
compaction loses one lift at most), ``sample.npz`` (positions, radii, sample info), ``settle.npz`` (and
``settle_frictionless.npz``): the settling loop (state + loop counters, saved every ``checkpoint_every``
chunks and when settled), and per lowering stage k ``lower_k.npz`` (the runner's own checkpoint of the
moving door: state + records, every ``checkpoint_every`` chunks and at the end) and ``hold_k.npz`` (the
hold's settling loop). Every file is a :mod:`pembjax.store` file (through :mod:`pembjax.checkpoints`):
written atomically (temporary file + rename), so a run killed at any point finds complete files only,
with a checksum and the key of what produced it (case.json and sample.npz: the case's parameters; the
settling loops and the lowering stages: Config, every Params value, the phase's initial state and its
loop settings). A file of another key is refused (ValueError); a damaged one (truncated, bit-flipped,
foreign) is recomputed with a StoreWarning -- its phase runs again, to the same bits. A rerun
re-executes the pipeline: every phase whose file says it finished returns the saved state without
stepping, an unfinished one continues from its last save with the same chunk schedule, so the
trajectory -- and every number derived from it -- is bit-for-bit that of an uninterrupted run
(tests/test_trapdoor_resume.py kills a run to check it).
"""

from __future__ import annotations

import logging
import os
import time
from typing import TYPE_CHECKING, Any

import jax.numpy as jnp
import numpy as np

from pembjax import checkpoints, dem
from pembjax.study import DAMPING, DELTA_MAX_1A, DENSITY, DT, GRAVITY, KN, KS, MU

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from pembjax.dem.types import Config, Params, State

logger = logging.getLogger("pembjax.scenes.trapdoor")

CAP_LEFT, CAP_RIGHT, TRAPDOOR, SIDE_LEFT, SIDE_RIGHT, SYM_LEFT, SYM_RIGHT = range(7)
PILE_WALLS = (CAP_LEFT, CAP_RIGHT, SIDE_LEFT, SIDE_RIGHT)


def trapdoor_sample(
    s: float, h: float, *, method: str = "multilayer", lift: float = 0.1, seed: int = 0, **kw: Any
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Embankment sample of width ``s`` and height ``h`` [m]: ``(positions, radii, info)``.

    method: "multilayer" (the study's improved multilayer compaction in lifts of ``lift``, default 0.1 m)
    or "radius_expansion" (one closed box, faster; for tests and quick looks). Both with g = 0, mu = 0.
    """
    from pembjax.samples import multilayer_compaction, radius_expansion

    if method == "multilayer":
        return multilayer_compaction(s, h, lift, seed=seed, **kw)
    if method == "radius_expansion":
        return radius_expansion(s, h, seed=seed, **kw)
    raise ValueError(f"method must be 'multilayer' or 'radius_expansion'; got {method!r}")


def build_trapdoor(
    pos: ArrayLike,
    radii: ArrayLike,
    s: float,
    b: float,
    *,
    delta_max: float = DELTA_MAX_1A,
    kn: float = KN,
    ks: float = KS,
    mu: float = MU,
    density: float = DENSITY,
    damping: float = DAMPING,
    dt: float = DT,
    gravity: float = GRAVITY,
    dtype: str = "float64",
    contact_dtype: str | None = None,
) -> tuple[Config, State, Params]:
    """Build ``(config, state, params)`` of the unit cell (walls as in the module docstring).

    contact_dtype: None, or ``"float32"`` for the mixed-precision mode (:class:`pembjax.dem.types.Config`).

    The trapdoor is a VELOCITY wall at rest (``params.wall_velocity`` zero); set its velocity to lower it.
    """
    pos = np.asarray(pos, float)
    radii = np.asarray(radii, float)
    top = float(np.max(pos[:, 1] + radii)) + float(radii.max())
    g = float(radii.min())
    depth = float(delta_max) + 4.0 * float(radii.max())
    sc = dem.Scene(pos, radii, density=density)
    sc.add_wall((0.0, 0.0), (0.5 * b, 0.0), kind="segment", name="cap_left")
    sc.add_wall((s - 0.5 * b, 0.0), (s, 0.0), kind="segment", name="cap_right")
    sc.add_wall((0.5 * b, 0.0), (s - 0.5 * b, 0.0), kind="segment", mode="velocity", name="trapdoor")
    sc.add_wall((0.5 * b, -g), (0.5 * b, -depth), kind="segment", name="pile_side_left")
    sc.add_wall((s - 0.5 * b, -depth), (s - 0.5 * b, -g), kind="segment", name="pile_side_right")
    sc.add_wall((0.0, top), (0.0, 0.0), kind="plane", mu=0.0, name="symmetry_left")
    sc.add_wall((s, 0.0), (s, top), kind="plane", mu=0.0, name="symmetry_right")
    cell = 2 * float(radii.max()) + 0.5 * float(np.mean(radii))
    box = (-cell, s + cell, -depth - cell, top + cell)
    return sc.build(
        kn=kn,
        ks=ks,
        mu=mu,
        damping=damping,
        gravity=(0.0, -gravity),
        dt=dt,
        box=box,
        dtype=dtype,
        max_overlap=0.5,
        contact_dtype=contact_dtype,
    )


def observe(state: State) -> dict:
    """Per-step observables: vertical support of the piles, the trapdoor and all walls [N/m], door
    height [m], largest disk speed [m/s]."""
    fy = -state.wall_force[:, 1]  # upward support from each wall [N/m]
    v2 = jnp.sum(state.vel * state.vel, axis=1)
    return dict(
        pile=sum(fy[w] for w in PILE_WALLS),
        trapdoor=fy[TRAPDOOR],
        total=jnp.sum(fy),
        door_y=state.wall_p0[TRAPDOOR, 1],
        vmax=jnp.sqrt(jnp.max(v2)),
    )


def weight(state: State, params: Params) -> float:
    """Total weight W [N per m of thickness]."""
    return float(np.sum(np.asarray(state.mass))) * float(-np.asarray(params.gravity)[1])


def settle(
    config: Config,
    state: State,
    params: Params,
    *,
    eq_tol: float = 1e-4,
    v_tol: float = 1e-4,
    max_steps: int = 200_000,
    chunk: int = 1000,
    min_steps: int = 2000,
    progress: bool = False,
    checkpoint: str | None = None,
    checkpoint_every: int = 10,
) -> tuple[Config, State, dict]:
    """Cycle (trapdoor at rest) until |sum F_y - W| / W < eq_tol and max speed < v_tol.

    Returns ``(config, state, info)``; raises RuntimeError if not reached within ``max_steps``.
    Residual velocities are zeroed at the end (a sample at rest).

    checkpoint: path of an ``.npz`` saved every ``checkpoint_every`` chunks and when settled; if it exists
    the loop continues from it (bit-for-bit the uninterrupted loop), or returns its settled state at once.
    ``info["resumed"]`` says whether it did; ``info["wall_time_s"]`` includes the time before the resume,
    ``info["resumed_wall_time_s"]``.
    """
    W = weight(state, params)
    params = params.replace(wall_velocity=jnp.zeros_like(params.wall_velocity))
    done, imb, vmax, spent, resumed = 0, np.inf, np.inf, 0.0, False
    t0 = time.perf_counter()
    key = None
    if checkpoint:
        key = checkpoints.loop_key(
            config,
            state,
            params,
            kind="pembjax.scenes.trapdoor.settle",
            eq_tol=eq_tol,
            v_tol=v_tol,
            max_steps=max_steps,
            chunk=chunk,
            min_steps=min_steps,
        )
        found = checkpoints.load_loop(checkpoint, key)
    if checkpoint and found is not None:
        config, state, loop = found
        done, imb, vmax, spent, resumed = int(loop["done"]), loop["imb"], loop["vmax"], loop["spent"], True
        if loop["finished"]:
            return (
                config,
                state,
                dict(steps=done, imbalance=imb, vmax=vmax, wall_time_s=spent, resumed=True, resumed_wall_time_s=spent),
            )
    prior = spent
    n_chunks = 0
    while done < max_steps:
        res = dem.run(config, state, params, chunk, chunk=chunk, observe=observe, label="trapdoor:settle")
        config, state = res.config, res.state
        done += chunk
        n_chunks += 1
        imb = abs(float(res.records["total"][-1]) - W) / W
        vmax = float(res.records["vmax"][-1])
        if progress:
            logger.info("[trapdoor] settle step %d: |sum F_y - W| / W = %.3g, v_max = %.3g m/s", done, imb, vmax)
        if done >= min_steps and imb < eq_tol and vmax < v_tol:
            break
        if checkpoint and n_chunks % max(1, int(checkpoint_every)) == 0:
            checkpoints.save_loop(
                checkpoint,
                key,
                config,
                state,
                done=done,
                imb=imb,
                vmax=vmax,
                spent=spent + time.perf_counter() - t0,
                finished=0,
            )
    else:
        raise RuntimeError(
            f"the embankment did not reach equilibrium in {max_steps} steps "
            f"(|sum F_y - W| / W = {imb:.3g}, v_max = {vmax:.3g} m/s); raise max_steps"
        )
    state = state.replace(vel=jnp.zeros_like(state.vel), omega=jnp.zeros_like(state.omega))
    spent += time.perf_counter() - t0
    if checkpoint:
        checkpoints.save_loop(checkpoint, key, config, state, done=done, imb=imb, vmax=vmax, spent=spent, finished=1)
    return (
        config,
        state,
        dict(steps=done, imbalance=imb, vmax=vmax, wall_time_s=spent, resumed=resumed, resumed_wall_time_s=prior),
    )


def lower_trapdoor(
    config: Config,
    state: State,
    params: Params,
    delta_max: float,
    speed: float,
    *,
    n_records: int = 50,
    stages: int = 1,
    hold: bool = True,
    eq_tol: float = 1e-4,
    v_tol: float = 1e-4,
    max_hold_steps: int = 200_000,
    chunk: int | None = None,
    progress: bool = False,
    checkpoint_dir: str | None = None,
    checkpoint_every: int = 10,
) -> tuple[Config, State, dict, dict, dict]:
    """Lower the trapdoor at ``speed`` [m/s] by ``delta_max`` [m] in ``stages`` equal stages.

    Within a stage the forces are recorded ``n_records // stages`` times while the door moves (the step
    count is rounded up to a multiple of that and the speed adjusted down so that the door ends exactly
    on the stage's displacement). With ``hold`` the door then stops and the fill is cycled to equilibrium
    (:func:`settle` criteria) and an *equilibrium* record is taken.

    Why hold: with local damping a moving mass is partly carried by the damping forces (a disk moving
    down is accelerated by (1 - alpha) F and decelerated by (1 + alpha) F, so its contacts carry less
    than its weight on average); the records taken while the door moves show it as a total support
    ``total / W < 1``, which shrinks with the speed (measured on an 80 mm cell, 0.5 mm of travel:
    0.68 at 10 mm/s, 0.89 at 3 mm/s, 0.96 at 1 mm/s). The equilibrium records have total = W.

    Returns ``(config, state, moving, held, info)``: ``moving`` and ``held`` are dicts of arrays
    (delta [m], pile, trapdoor, total [N/m], step); ``moving`` starts with the state before lowering;
    ``held`` is empty without ``hold``.

    checkpoint_dir: folder for ``lower_k.npz`` (the runner's checkpoint of stage k's motion, every
    ``checkpoint_every`` chunks and at its end) and ``hold_k.npz`` (the hold, see :func:`settle`); with
    the files of an interrupted call, the call continues where it stopped and returns bit-for-bit the
    uninterrupted result (``info["resumed_stages"]``: stages found (partly) done).
    """
    if int(stages) < 1:
        raise ValueError(f"stages must be >= 1; got {stages!r}")
    dt = float(params.dt)
    d_stage = delta_max / stages
    n_rec = max(1, int(n_records) // int(stages))
    n = int(np.ceil(d_stage / (speed * dt)))
    every = max(1, -(-n // n_rec))
    n = every * n_rec
    v = d_stage / (n * dt)
    if chunk is None:
        chunk = every * max(1, 2000 // every)
    wv = np.zeros((config.n_walls, 2))
    wv[TRAPDOOR, 1] = -v
    p_move = params.replace(wall_velocity=jnp.asarray(wv, params.dt.dtype))
    step0 = int(state.step)
    rec0 = {k: np.asarray(x)[None] for k, x in observe(state).items()}
    rec0["step"] = np.array([0])
    y0 = float(rec0["door_y"][0])
    moving, held = [rec0], []
    t0 = time.perf_counter()
    hold_steps = 0
    resumed = []
    credited = 0.0  # wall time of the parts taken from checkpoints [s]
    ck = (lambda name: os.path.join(checkpoint_dir, name)) if checkpoint_dir else (lambda name: None)
    if checkpoint_dir:
        os.makedirs(checkpoint_dir, exist_ok=True)
    for k in range(int(stages)):
        path = ck(f"lower_{k}.npz")
        res = dem.run(
            config,
            state,
            p_move,
            n,
            chunk=chunk,
            observe=observe,
            observe_every=every,
            progress=progress,
            label=f"trapdoor:lower {k + 1}/{stages}",
            checkpoint=path,
            checkpoint_every=checkpoint_every,
        )
        config, state = res.config, res.state
        credited += res.resumed_wall_time_s
        if res.resumed:
            resumed.append(k)
        r = {key: np.asarray(res.records[key]) for key in rec0 if key != "step"}
        r["step"] = np.asarray(res.records["step"]) - step0
        moving.append(r)
        if hold:
            config, state, eq = settle(
                config,
                state,
                params,
                eq_tol=eq_tol,
                v_tol=v_tol,
                max_steps=max_hold_steps,
                min_steps=1000,
                progress=progress,
                checkpoint=ck(f"hold_{k}.npz"),
                checkpoint_every=checkpoint_every,
            )
            hold_steps += eq["steps"]
            credited += eq.get("resumed_wall_time_s", 0.0)
            h = {key: np.asarray(x)[None] for key, x in observe(state).items()}
            h["step"] = np.array([int(state.step) - step0])
            held.append(h)
    wall = time.perf_counter() - t0 + credited
    cat = lambda recs: {key: np.concatenate([r[key] for r in recs]) for key in recs[0]} if recs else {}  # noqa: E731
    moving, held = cat(moving), cat(held)
    for rec in (moving, held):
        if rec:
            rec["delta"] = y0 - rec["door_y"]
    state = state.replace(wall_vel=jnp.zeros_like(state.wall_vel))
    return (
        config,
        state,
        moving,
        held,
        dict(
            steps=n * stages,
            hold_steps=hold_steps,
            speed=v,
            observe_every=every,
            wall_time_s=wall,
            resumed_stages=resumed,
            resumed_wall_time_s=credited,
        ),
    )
