"""Host-side chunk runner: ``lax.scan`` in chunks, with checks between chunks.

Between two chunks the runner (on the host)

* re-allocates and *replays the chunk* when the neighbour or cell capacity overflowed, so no step is
  ever kept that was computed with a truncated list (shear history is carried by partner id);
* stops with a :class:`SimulationError` naming the step, the particle and the cause when a position or
  velocity is NaN/inf, a particle left the grid box, or an overlap exceeds ``max_overlap`` x the
  smaller radius. The error carries the last good state and every record computed before it;
* records observations, shows progress (:mod:`pembjax.progress`: a bar or log lines, rate and ETA with
  the compile time apart), calls the chunk hooks (e.g. :class:`pembjax.output.Dumper`, which writes
  frames for ParaView / OVITO as the run goes), and writes checkpoints from which a run resumes
  bit-for-bit (the chunk schedule is anchored at absolute step counts; :mod:`pembjax.dem.run_checkpoints`).

Hooks see the state only between chunks: a hook that wants a frame every N steps gets it at the first
chunk boundary at or after each multiple of N (exactly every N steps when N is a multiple of the chunk
length; see :func:`run`).

Compiled programs are cached per (Config, chunk length, observer) for a batch and per (Config, records
per chunk, observer) for one scene (whose step count and record interval are traced), so parameters can
change between runs without recompiling.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator, Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.dem import engine, neighbors, stiffness
from pembjax.dem.parameters import check_params
from pembjax.dem.run_checkpoints import checkpoint_key, load_checkpoint, save_checkpoint, stack_records
from pembjax.dem.timestep import check_timestep
from pembjax.dem.types import Config, Params, State
from pembjax.progress import ChunkProgress


logger = logging.getLogger("pembjax.dem.runner")

# hooks installed with ``chunk_hook``: tuples (callable, label prefixes or None)
_CHUNK_HOOKS: contextvars.ContextVar = contextvars.ContextVar("pembjax_chunk_hooks", default=())


@contextlib.contextmanager
def chunk_hook(fn: Callable, labels: Union[str, Sequence[str], None] = None) -> Iterator[Callable]:
    """Call ``fn(done, total, state)`` in every :func:`run` inside the ``with`` block.

    ``fn`` is called once when a run starts (``done = 0``, the run's initial state, after its checks) and
    after each chunk (``done``: steps done so far in that run, ``total``: the run's steps). labels: a
    string or a tuple of strings; only runs whose ``label`` starts with one of them call ``fn`` (e.g.
    ``"trapdoor:"`` skips the sample generation's runs). This is how a CLI streams frames of a scene
    made of many runs (:class:`pembjax.output.Dumper`) without threading the hook through the scene.
    """
    prefixes = (labels,) if isinstance(labels, str) else (tuple(labels) if labels is not None else None)
    token = _CHUNK_HOOKS.set(_CHUNK_HOOKS.get() + ((fn, prefixes),))
    try:
        yield fn
    finally:
        _CHUNK_HOOKS.reset(token)


def _context_hooks(label: str):
    return [fn for fn, pre in _CHUNK_HOOKS.get() if pre is None or any(label.startswith(p) for p in pre)]


class SimulationError(RuntimeError):
    """A run stopped on a failed check. ``state`` is the last good state, ``records`` all records."""

    def __init__(
        self,
        message: str,
        *,
        cause: str,
        step: int,
        particle: Optional[int] = None,
        state: Optional[State] = None,
        records: Optional[dict] = None,
        config: Optional[Config] = None,
    ) -> None:
        super().__init__(message)
        self.cause = cause
        self.step = step
        self.particle = particle
        self.state = state
        self.records = records
        self.config = config


@dataclass
class RunResult:
    config: Config
    state: State
    records: dict = field(default_factory=dict)  # name -> np.ndarray stacked over records
    steps: int = 0
    wall_time_s: float = 0.0  # includes the time of the part taken from a checkpoint
    reallocations: int = 0
    resumed_wall_time_s: float = 0.0  # wall time [s] of the part taken from a checkpoint
    resumed: bool = False  # whether the run continued from (or returned) a checkpoint


def _advance(config: Config, n_steps: int, every: int, observe: Optional[Callable], batched: bool = False):
    """``(state, params) -> (state, records or None)`` advancing ``n_steps`` steps, recording every ``every``."""
    if batched:
        return _advance_batched(config, n_steps, every, observe)
    # one scene: the while-loop advance (no per-step conditional), bit for bit the scanned cycle; its step
    # count and record interval are traced, so a scene whose record interval or chunk length changes
    # (a ramp, another platen speed) reuses the compiled program: one per (Config, records per chunk)
    if observe is None:
        f = _advance_single(config, 0, None)
        return lambda s, p: f(s, p, n_steps)
    f = _advance_single(config, n_steps // every, observe)
    return lambda s, p: f(s, p, every)


@functools.lru_cache(maxsize=64)
def _advance_batched(config: Config, n_steps: int, every: int, observe: Optional[Callable]):
    step_fn = engine.make_batched_step(config)
    if observe is None:
        return jax.jit(lambda s, p: (engine.scan_steps(step_fn, s, p, n_steps), None))
    return jax.jit(lambda s, p: engine.scan_observe(step_fn, s, p, n_steps // every, every, jax.vmap(observe)))


@functools.lru_cache(maxsize=64)
def _advance_single(config: Config, n_records: int, observe: Optional[Callable]):
    adv = engine.make_advance(config)
    if observe is None:
        return jax.jit(lambda s, p, n: (adv(s, p, n), None))

    def block(s, p, every):
        s = adv(s, p, every)
        return s, observe(s)

    return jax.jit(lambda s, p, every: jax.lax.scan(lambda c, _: block(c, p, every), s, None, length=n_records))


@functools.lru_cache(maxsize=64)
def _diagnose(config: Config):
    def diag(state: State, params: Params):
        bad = ~(jnp.all(jnp.isfinite(state.pos), axis=1) & jnp.all(jnp.isfinite(state.vel), axis=1))
        xlo, xhi, ylo, yhi = config.box
        x, y = state.pos[:, 0], state.pos[:, 1]
        out = (x < xlo) | (x > xhi) | (y < ylo) | (y > yhi)
        n = config.n
        valid = state.pairs[0] < n
        i = jnp.where(valid, state.pairs[0], 0)
        j = jnp.where(valid, state.pairs[1], 0)
        kn_c = stiffness.pair_values(config, params, i, j)[0]
        rel = jnp.where(valid, (state.fn / kn_c) / jnp.minimum(state.radius[i], state.radius[j]), 0.0)
        rel_p = jnp.max(neighbors.full_view(state.pair_slot, rel), axis=0)
        return bad, out, rel_p

    return jax.jit(diag)


def _first(mask):
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _member(tree, b):
    return jax.tree_util.tree_map(lambda x: x[b], tree)


def _failure(config: Config, state: State, params: Params, max_overlap: float, batched: bool = False):
    """(cause, particle, message) of the first failed check on ``state``, or None.

    For a batch the first failing member is reported and the message names it.
    """
    if batched:
        nb = int(state.pos.shape[0])
        for b in range(nb):
            f = _failure(config, _member(state, b), _member(params, b), max_overlap)
            if f is not None:
                return f[0], f[1], f"batch member {b}: {f[2]}"
        return None
    bad, out, rel = (np.asarray(a) for a in _diagnose(config)(state, params))
    for mask, cause in ((bad, "nan"), (out, "left_box"), (rel > max_overlap, "overlap")):
        i = _first(mask)
        if i is not None:
            msg = {
                "nan": f"particle {i} has a NaN/inf position or velocity",
                "left_box": f"particle {i} left the box {config.box} (at {np.asarray(state.pos[i])})",
                "overlap": f"particle {i} overlaps a neighbour by {rel[i]:.3g} x the smaller radius "
                f"(> max_overlap={max_overlap}); dt too large or forces too high?",
            }[cause]
            return cause, i, msg
    return None


def grow(config: Config) -> Config:
    return config.replace(
        nbr_capacity=int(config.nbr_capacity * 1.5) + 2,
        cell_capacity=int(config.cell_capacity * 1.5) + 1,
        pair_capacity=int(config.pair_capacity * 1.25) + 16,
        wall_capacity=min(config.n, int(config.wall_capacity * 1.5) + 16),
    )


def run(
    config: Config,
    state: State,
    params: Params,
    n_steps: int,
    *,
    chunk: int = 1000,
    observe: Optional[Callable] = None,
    observe_every: Optional[int] = None,
    progress: bool | Callable = False,
    max_overlap: float = 0.5,
    allow_unstable_dt: bool = False,
    checkpoint: Optional[str] = None,
    checkpoint_every: int = 10,
    label: str = "dem",
    batched: bool = False,
) -> RunResult:
    """Advance ``state`` by ``n_steps`` steps in chunks of ``chunk`` steps.

    observe: optional jax function ``state -> pytree`` recorded every ``observe_every`` steps
        (must divide ``chunk``; default: once per chunk). Records come back stacked in
        ``RunResult.records`` (leaf paths as keys) together with ``step``.
    progress: True shows a bar (``tqdm``, when installed) or logs a line per chunk (logger
        ``pembjax.progress``, INFO) with steps/s, particle-steps/s and the ETA, the compile time of the
        first chunk reported apart (:class:`pembjax.progress.ChunkProgress`); a callable is called
        after each chunk as ``fn(done, total, state)`` (steps done in this run, the run's steps, the
        state after the chunk, e.g. a :class:`pembjax.output.Dumper`); a list or tuple combines
        them (``[True, dumper]``). Hooks only see chunk boundaries: a dumper writing every N steps
        writes at the first boundary at or after each multiple of N, i.e. exactly every N steps when
        N is a multiple of ``chunk`` (choose ``chunk`` = N or a divisor of N to get every frame).
        Hooks installed with :func:`chunk_hook` are called too.
    checkpoint: path of an ``.npz`` written every ``checkpoint_every`` chunks and at the end (a
        :mod:`pembjax.store` file). If it exists when the run starts and was written by the same call --
        same Config, every Params value, initial state (its fingerprint), n_steps, chunk, observe_every and
        observer -- the run resumes from it bit-for-bit (a finished one returns without stepping); a
        checkpoint of another run is refused (``StoreMismatch``, a ValueError, naming what differs); a
        damaged one (truncated, bit-flipped, not a checkpoint) is ignored with a ``StoreWarning`` and the
        run starts over. The file keeps the run's wall time so far, so ``wall_time_s`` of a resumed run
        counts the earlier part too (the steps after the last checkpoint of a killed run, run again, are
        counted once).
    n_steps, chunk, observe_every, checkpoint_every: integers (Python or numpy, not floats or bools),
        n_steps >= 0, the others >= 1; anything else is refused with a ValueError naming the argument.
    batched: ``state`` and ``params`` carry a leading batch axis (all leaves); the batch advances with
        :func:`~pembjax.dem.engine.make_batched_step` (one rebuild decision per batch), ``observe`` is
        applied per member (records get a batch axis after the record axis), and failures name the member.
    """
    n_steps = _count("n_steps", n_steps, 0)
    chunk = _count("chunk", chunk, 1)
    checkpoint_every = _count("checkpoint_every", checkpoint_every, 1)
    if observe_every is not None:
        observe_every = _count("observe_every", observe_every, 1)
    if not (
        isinstance(max_overlap, (int, float, np.integer, np.floating))
        and not isinstance(max_overlap, bool)
        and np.isfinite(max_overlap)
        and max_overlap > 0
    ):
        raise ValueError(f"max_overlap must be a finite number > 0 (x the smaller radius); got {max_overlap!r}")
    shapes = (int(state.nbr.shape[-2]), int(state.pairs.shape[-1]), int(state.wall_cand.shape[-1]))
    if shapes != (config.nbr_capacity, config.pair_capacity, config.wall_capacity):
        # a state re-allocated by an earlier run
        config = config.replace(nbr_capacity=shapes[0], pair_capacity=shapes[1], wall_capacity=shapes[2])
    every = chunk if observe_every is None else observe_every
    if observe is not None and chunk % every:
        raise ValueError(f"observe_every={every} must divide chunk={chunk}")
    check_params(config, params, batched=batched)
    if batched:
        for b in range(int(state.pos.shape[0])):
            check_timestep(config, _member(state, b), _member(params, b), allow_unstable_dt)
    else:
        check_timestep(config, state, params, allow_unstable_dt)
    t0 = time.perf_counter()
    start_step = int(np.max(state.step))
    target = start_step + n_steps
    records: list = []
    realloc = 0
    prior = 0.0
    ck_key = None
    resumed = False
    if checkpoint:
        ck_key = checkpoint_key(
            config,
            state,
            params,
            n_steps=n_steps,
            chunk=chunk,
            observe_every=every if observe is not None else None,
            observe=observe,
            batched=batched,
        )
        found = load_checkpoint(checkpoint, ck_key)
        if found is not None:
            config, state, records, meta = found
            prior = float(meta["wall_time_s"])
            resumed = True
    done = int(np.max(state.step))
    failure = _failure(config, state, params, max_overlap, batched)
    if failure is not None:
        raise SimulationError(
            f"{label}: the initial state fails its checks: {failure[2]} (step {done})",
            cause=failure[0],
            step=done,
            particle=failure[1],
            state=state,
            records={},
            config=config,
        )
    hooks = list(progress) if isinstance(progress, (list, tuple)) else [progress]
    bar = None
    if any(h is True for h in hooks):
        # counts the steps of this process (a resumed run: those after the checkpoint)
        bar = ChunkProgress(label, target - done, int(np.prod(state.pos.shape[:-1])), start_step=done)
    hooks = [h for h in hooks if callable(h)] + _context_hooks(label)
    if bar is not None:
        resumed_steps = done - start_step
        hooks.insert(0, lambda d, t, s: bar.update(d - resumed_steps))
    for h in _context_hooks(label):
        h(done - start_step, target - start_step, state)
    n_chunks = 0
    while done < target:
        m = min(chunk - (done - start_step) % chunk, target - done)
        m_obs = m if observe is None else (m // every) * every
        if m_obs == 0:
            m_obs = m
        adv = _advance(config, m_obs, every if observe is not None and m_obs % every == 0 else m_obs, observe, batched)
        new, obs = adv(state, params)
        if bool(jnp.any(new.overflow)):
            # replay: capacity exceeded somewhere in this chunk
            while True:
                new_config = grow(config)
                if batched:
                    state = jax.vmap(functools.partial(engine.reallocate, config, new_config=new_config))(state)
                else:
                    state = engine.reallocate(config, state, new_config)
                config = new_config
                realloc += 1
                logger.debug(
                    "[%s] neighbour/cell capacity exceeded at step %d: re-allocated to %d neighbours, "
                    "%d per cell; chunk replayed",
                    label,
                    done,
                    config.nbr_capacity,
                    config.cell_capacity,
                )
                if not bool(jnp.any(state.overflow)):
                    break
            continue
        failure = _failure(config, new, params, max_overlap, batched)
        if failure is not None:
            # replay the chunk step by step from the last good state to find the first bad step
            s, first = state, None
            for _ in range(m_obs):
                s, _unused = _advance(config, 1, 1, None, batched)(s, params)
                first = _failure(config, s, params, max_overlap, batched)
                if first is not None:
                    break
            if first is None:  # not reproduced step by step (should not happen): report chunk end
                s, first = new, failure
            cause, i, msg = first
            raise SimulationError(
                f"{label}: {msg} at step {int(np.max(s.step))}; the state of step {done} and all records "
                f"before it are kept",
                cause=cause,
                step=int(np.max(s.step)),
                particle=i,
                state=state,
                records=stack_records(records),
                config=config,
            )
        step_now = int(np.max(new.step))
        state = new
        done = step_now
        if obs is not None:
            flat = _flatten_obs(obs)
            n_rec = next(iter(flat.values())).shape[0]
            steps = done - m_obs + every * (1 + np.arange(n_rec))
            records.append({"step": steps, **flat})
        n_chunks += 1
        if checkpoint and (n_chunks % checkpoint_every == 0 or done >= target):
            save_checkpoint(
                checkpoint,
                ck_key,
                config,
                state,
                records,
                wall_time_s=prior + time.perf_counter() - t0,
                extra=dict(start_step=start_step, target=target),
            )
        for h in hooks:
            h(done - start_step, target - start_step, state)
    if bar is not None:
        bar.close()
    return RunResult(
        config=config,
        state=state,
        records=stack_records(records),
        steps=done - start_step,
        wall_time_s=prior + time.perf_counter() - t0,
        reallocations=realloc,
        resumed_wall_time_s=prior,
        resumed=resumed,
    )


def _flatten_obs(obs):
    paths, _ = jax.tree_util.tree_flatten_with_path(obs)
    flat = {}
    for path, leaf in paths:
        key = jax.tree_util.keystr(path) or "value"
        flat[key.strip("[]'\".")] = np.asarray(leaf)
    return flat


def _count(name, v, lo):
    """``v`` as an int if it is an integer (Python or numpy; not a bool, not a float) >= ``lo``."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"{name} must be an integer >= {lo}; got {v!r}")
    if v < lo:
        raise ValueError(f"{name} must be an integer >= {lo}; got {v!r}")
    return int(v)
