"""Does batching equal-shape trapdoor cases (one vmapped program) pay on this machine?

    python benchmarks/trapdoor_batching.py [--cpus 1] [--s 0.32] [--h 0.1] [--steps 5000] [--json]

Equal-shape cases are members that share one packing (same N): a sweep of kn, ks, mu, damping or door
speed over one sample. This script builds the unit cell of ``pembjax.scenes.trapdoor`` (s, b = 0.1 m, h;
radius-expansion sample, gravity on, the door moving down at 5 mm/s), settles it for 2,000 steps and
then times ``--steps`` steps of the moving door:

* one case (``dem.run``), B = 1;
* B = 2 and 4 cases in one batched program (``dem.run(..., batched=True)``:
  :func:`pembjax.dem.make_batched_step`), members with different mu (0.5 ... 0.7), so nothing is shared
  but the shape;
* and, for the record, the same B cases run one after the other (B x the single time).

Reported: member-steps/s (N x steps x B / wall time, after a warm-up run of the same length so compile
time is excluded), the batched / sequential ratio (> 1: batching pays), and the particle count.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cpus", type=int, default=None, help="pin to this many cores before JAX starts")
    ap.add_argument("--s", type=float, default=0.32, help="pile spacing [m]")
    ap.add_argument("--h", type=float, default=0.1, help="embankment height [m]")
    ap.add_argument("--steps", type=int, default=5000, help="timed steps per run")
    ap.add_argument("--batches", default="2,4", help="batch sizes to time")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true", help="500 timed steps, batch size 2 only")
    a = ap.parse_args(argv)
    if a.quick:
        a.steps, a.batches = 500, "2"
    if a.cpus:
        from pembjax.runtime.cores import limit_cpus

        limit_cpus(a.cpus)
    import pembjax

    pembjax.enable_x64()
    import jax
    import jax.numpy as jnp
    from pembjax import dem
    from pembjax.scenes import trapdoor as T

    pos, rad, _ = T.trapdoor_sample(a.s, a.h, method="radius_expansion", seed=0)
    config, state, params = T.build_trapdoor(pos, rad, a.s, 0.1)
    res = dem.run(config, state, params, 2000, chunk=1000, label="bench:settle")
    config, state = res.config, res.state
    v = np.zeros((config.n_walls, 2))
    v[T.TRAPDOOR, 1] = -0.005
    params = params.replace(wall_velocity=jnp.asarray(v))
    n = int(state.pos.shape[0])

    def timed(cfg, st, pr, batched):
        def go():
            r = dem.run(cfg, st, pr, a.steps, chunk=1000, batched=batched, label="bench:lower")
            jax.block_until_ready(r.state.pos)
            return r

        go()  # compile + warm-up
        t0 = time.perf_counter()
        go()
        return time.perf_counter() - t0

    t1 = timed(config, state, params, False)
    rows = [dict(B=1, mode="single", wall_s=t1, member_steps_per_s=n * a.steps / t1, ratio=1.0)]
    for B in [int(x) for x in a.batches.split(",") if x]:
        sts = jax.tree_util.tree_map(lambda x: jnp.stack([x] * B), state)
        prs = jax.tree_util.tree_map(lambda x: jnp.stack([x] * B), params)
        prs = prs.replace(mu=jnp.asarray(np.linspace(0.5, 0.7, B)).reshape((B,) + params.mu.shape))
        tb = timed(config, sts, prs, True)
        rows.append(dict(B=B, mode="batched", wall_s=tb, member_steps_per_s=n * a.steps * B / tb, ratio=B * t1 / tb))
    out = dict(n_particles=n, steps=a.steps, cpus=a.cpus, devices=str(jax.devices()), rows=rows)
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"trapdoor cell s = {a.s} m, h = {a.h} m, N = {n}, {a.steps} steps, cpus = {a.cpus or 'all'}")
        print("| B | mode | wall [s] | member-steps/s | batched / sequential |")
        print("|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['B']} | {r['mode']} | {r['wall_s']:.2f} | {r['member_steps_per_s']:.3g} | {r['ratio']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
