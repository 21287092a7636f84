"""A/B of one change to the engine's step: the program before and after it, compiled in one process.

    python benchmarks/engine_ab.py --change pair-gathers|rebuild-test [--rounds 9] [--steps 1000]
                                   [--only n25k] [--json]

Changes (A = before, B = the engine as it is):

* ``rebuild-test`` (24 Dec 2026): ``engine.needs_rebuild`` asked ``max_displacement(pos, pos_ref) > skin / 2``,
  a float max over the row sums of an (N,2) array, which XLA's CPU backend reduces element by element;
  it now asks ``neighbors.moved_beyond`` (the same decision, vectorised).
* ``pair-gathers`` (24 Dec 2026): the pair kernel's gathered positions and radii went through
  ``contact._flat_gathers`` (an optimization barrier on a CPU), so that XLA computes the separation, the
  overlap and the unit normal on flat (P,) arrays instead of (P,1) ones; A is the kernel without it.

Both programs run (on the core that the default policy gives, ``runtime.scene_cpus("auto")``) ``dem.run``'s ``make_advance`` on the settled packings of ``dem_throughput.py`` (same
scene, same tight neighbour capacity) and are timed in interleaved rounds (ABAB...), so that a machine
whose speed drifts -- a shared VM -- biases neither; the final states are compared bit for bit.
Reported: median and spread of the per-round ratio A / B and each variant's median rate
(particle-steps/s, compile excluded).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import dem_throughput as dt  # noqa: E402  (enables x64, loads the packings)

import jax  # noqa: E402
import numpy as np  # noqa: E402

from pembjax.dem import contact, engine, neighbors  # noqa: E402


def old_needs_rebuild(config, state):
    """The rebuild test as it was before 24 Dec 2026 (the A of ``rebuild-test``)."""
    if config.rebuild_every > 0:
        return (state.step % config.rebuild_every) == 0
    moved = neighbors.max_displacement(state.pos, state.pos_ref) > 0.5 * config.skin
    if config.n_walls and config.wall_capacity < config.n:
        moved = moved | (neighbors.max_displacement(state.wall_p0, state.wall_ref) > 0.5 * config.skin)
    return moved


# the change -> (module, attribute, the "before" value), patched while A is traced
CHANGES = {"rebuild-test": (engine, "needs_rebuild", old_needs_rebuild),
           "pair-gathers": (contact, "_flat_gathers", lambda gathered: gathered)}


def compiled_advance(cfg, st, pr, n_steps, patch=None):
    """``make_advance``'s program for ``n_steps``, traced with ``patch`` = (module, name, value) in place."""
    keep = None
    if patch is not None:
        mod, name, value = patch
        keep = getattr(mod, name)
        setattr(mod, name, value)
    try:
        adv = engine.make_advance(cfg)
        return jax.jit(lambda s, q: adv(s, q, n_steps)).lower(st, pr).compile()
    finally:
        if patch is not None:
            setattr(mod, name, keep)


def run(tag, change, rounds, n_steps):
    p = dt.load(tag)
    cfg, st, pr = dt.build(p, "float64", dt.tight_capacity(p))
    progs = {"old": compiled_advance(cfg, st, pr, n_steps, CHANGES[change]),
             "new": compiled_advance(cfg, st, pr, n_steps)}
    outs = {k: jax.block_until_ready(f(st, pr)) for k, f in progs.items()}   # warm-up
    times = {k: [] for k in progs}
    for _ in range(rounds):
        for k, f in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(st, pr))
            times[k].append(time.perf_counter() - t0)
    ratios = [a / b for a, b in zip(times["old"], times["new"])]
    same = all(bool(np.array_equal(np.asarray(getattr(outs["old"], f)), np.asarray(getattr(outs["new"], f))))
               for f in ("pos", "vel", "omega", "shear", "fn", "wall_force", "n_rebuilds"))
    return dict(change=change, n=cfg.n, steps=n_steps, rounds=rounds,
                rebuilds=int(outs["new"].n_rebuilds - st.n_rebuilds),
                bitwise_same=same, ratio_old_over_new_median=statistics.median(ratios),
                ratio_min=min(ratios), ratio_max=max(ratios),
                rate_old=cfg.n * n_steps / statistics.median(times["old"]),
                rate_new=cfg.n * n_steps / statistics.median(times["new"]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--change", choices=sorted(CHANGES), required=True)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--only", choices=["n2600", "n25k"], default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.rounds < 1 or a.steps < 1:
        ap.error("--rounds and --steps must be >= 1")
    from pembjax.runtime import scene_cpus
    scene_cpus("auto", n_particles=25_047)   # the default policy for these packings (JAX has not started)
    out = dict(machine=dt.machine(), change=a.change, cpus=sorted(os.sched_getaffinity(0)), cases={})
    for tag in ("n2600", "n25k"):
        if a.only and tag != a.only:
            continue
        r = run(tag, a.change, a.rounds, a.steps)
        out["cases"][tag] = r
        dt.log(f"{a.change} {tag} (N={r['n']}, {r['steps']} steps, {r['rebuilds']} rebuilds, {r['rounds']} rounds): "
               f"old/new {r['ratio_old_over_new_median']:.3f} (range {r['ratio_min']:.3f}-{r['ratio_max']:.3f}); "
               f"old {r['rate_old']:.3e}, new {r['rate_new']:.3e} particle-steps/s; bit for bit {r['bitwise_same']}")
    if a.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
