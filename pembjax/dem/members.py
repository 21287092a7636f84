"""A batch of independent scenes run either as one batched program or member by member.

A scene's batch (e.g. the biaxial test's three confining stresses) can advance as one program over a
leading batch axis (:func:`pembjax.dem.run` with ``batched=True``, :func:`~pembjax.dem.engine.make_batched_step`:
one ``lax.scan`` of the vmapped cycle with one rebuild decision per batch) or as one single-scene
program per member (the while-loop advance, :func:`~pembjax.dem.engine.make_advance`, each member
rebuilding its own lists when it needs to). On a CPU the second is the faster: the vmapped cycle's
gathers and scatters do not vectorise over members and every member pays for the rebuilds of all
(measured in ``benchmarks/dem_throughput.py``'s scenes section on one core: the biaxial test's
consolidation and recorded shear at 0.56-0.57 of ``dem.run``'s particle-steps/s batched, 0.96-0.97 member
by member); on an accelerator the batch fills the device. :func:`batch_mode`
says which one ``"auto"`` picks; :func:`run_members` runs either way and returns the batched layout.

The two are the same physics: a member's forces do not depend on when its neighbour list was rebuilt
(every pair within the skin is listed either way, and a listed pair out of contact adds an exact zero),
so the two modes give the same numbers (the 60 mm biaxial test: identical curves, bit for bit); should
a Config ever sum them in another order, they would agree to roundoff per step and, over a long
quasi-static run, in distribution (chaos).
"""

from __future__ import annotations

import os
from typing import Any

import jax

from pembjax.dem import engine
from pembjax.dem.runner import RunResult, SimulationError, run
from pembjax.dem.types import Config, Params, State

MODES = ("auto", "batched", "sequential")


def batch_mode(mode: str = "auto") -> str:
    """``"batched"`` or ``"sequential"``: ``mode`` itself, or for ``"auto"`` sequential on a CPU backend and
    batched on an accelerator (JAX's default backend). ValueError for another value."""
    if mode not in MODES:
        raise ValueError(f"members must be one of {list(MODES)}; got {mode!r}")
    if mode == "auto":
        return "sequential" if jax.default_backend() == "cpu" else "batched"
    return mode


def _member(tree: Any, b: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[b], tree)


def _stack(trees: list) -> Any:
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def _common_config(results: list) -> tuple[Config, list]:
    """One Config with every member's largest capacities, and the members' states moved to it."""
    cfgs = [r.config for r in results]
    merged = cfgs[0].replace(
        nbr_capacity=max(c.nbr_capacity for c in cfgs),
        cell_capacity=max(c.cell_capacity for c in cfgs),
        pair_capacity=max(c.pair_capacity for c in cfgs),
        wall_capacity=max(c.wall_capacity for c in cfgs),
    )
    states = [r.state if r.config == merged else engine.reallocate(r.config, r.state, merged) for r in results]
    return merged, states


def _member_path(path: str | None, b: int) -> str | None:
    if not path:
        return path
    root, ext = os.path.splitext(path)
    return f"{root}.member{b}{ext or '.npz'}"


def run_members(
    config: Config,
    state: State,
    params: Params,
    n_steps: int,
    *,
    members: str = "auto",
    label: str = "dem",
    checkpoint: str | None = None,
    **kw: Any,
) -> RunResult:
    """Advance a batch (``state``, ``params`` with a leading batch axis) by ``n_steps`` steps.

    members: ``"batched"`` (one program, :func:`pembjax.dem.run` with ``batched=True``), ``"sequential"``
    (each member its own :func:`pembjax.dem.run`, one after the other) or ``"auto"`` (:func:`batch_mode`).
    Either way the result has the batched layout: a stacked state, records ``(record, member)`` (``step``
    ``(record,)``), one Config (the largest capacities any member needed), ``steps`` and ``wall_time_s``
    of the whole batch. A checkpoint path gets one file per member in sequential mode
    (``NAME.member<b>.npz``). Other keywords go to :func:`pembjax.dem.run`. A member that fails raises its
    :class:`~pembjax.dem.SimulationError` with ``batch member b:`` in front of the message (state and
    records that member's).
    """
    if batch_mode(members) == "batched":
        return run(config, state, params, n_steps, batched=True, label=label, checkpoint=checkpoint, **kw)
    results = []
    for b in range(int(state.pos.shape[0])):
        try:
            results.append(
                run(
                    config,
                    _member(state, b),
                    _member(params, b),
                    n_steps,
                    label=label,
                    checkpoint=_member_path(checkpoint, b),
                    **kw,
                )
            )
        except SimulationError as e:
            raise SimulationError(
                f"batch member {b}: {e}",
                cause=e.cause,
                step=e.step,
                particle=e.particle,
                state=e.state,
                records=e.records,
                config=e.config,
            ) from None
    cfg, states = _common_config(results)
    recs = {}
    if results[0].records:
        import numpy as np

        for k in results[0].records:
            if k == "step":
                recs[k] = results[0].records[k]
            else:
                recs[k] = np.stack([r.records[k] for r in results], axis=1)
    return RunResult(
        config=cfg,
        state=_stack(states),
        records=recs,
        steps=results[0].steps,
        wall_time_s=sum(r.wall_time_s for r in results),
        reallocations=sum(r.reallocations for r in results),
        resumed_wall_time_s=sum(r.resumed_wall_time_s for r in results),
        resumed=any(r.resumed for r in results),
    )
