"""Helpers of benchmarks/dem_throughput.py (and mixed_precision.py): the settled packings of
benchmarks/data as pembjax scenes with the LAMMPS-matched contact law, timing/memory helpers, and the
measurements of the extras on a built scene (a batch of 8 scenes, the cost of AD, one neighbour rebuild)."""

from __future__ import annotations

import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import pembjax

pembjax.enable_x64()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from pembjax import dem  # noqa: E402
from pembjax.dem import engine, neighbors  # noqa: E402

DATA = Path(__file__).resolve().parent / "data"
KN_C, KS_C, MU, DT, G, SKIN = 2.25e7, 1.5e7, 0.7, 2.1e-5, 9.81, 0.001


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def load(tag):
    d = np.load(DATA / f"packing_{tag}.npz")
    pos, rad = d["positions"], d["radii"]
    cell = 2 * rad.max() + SKIN
    o = neighbors.spatial_order(pos, cell)
    return dict(
        pos=pos[o],
        rad=rad[o],
        vel=d["velocities"][o],
        om=d["omegas"][o],
        rho=float(d["density"]),
        box=tuple(float(b) for b in d["box"]),
    )


def tight_capacity(p):
    """Neighbour capacity = largest row of the initial list + 2 (overflow is detected and checked)."""
    cfg, st, _ = build(p, nbr_capacity=None)
    return int(np.max(np.sum(np.asarray(st.nbr) < cfg.n, axis=0))) + 2


def build(p, dtype="float64", nbr_capacity=None):
    """dtype: "float64", "float32" or "mixed" (float64 with contact_dtype="float32", Config.contact_dtype)."""
    contact_dtype = None
    if dtype == "mixed":
        dtype, contact_dtype = "float64", "float32"
    W = p["box"][1]
    sc = dem.Scene(p["pos"], p["rad"], density=p["rho"], velocities=p["vel"], omegas=p["om"])
    sc.add_wall((0, 0), (1, 0), kind="plane", name="floor")
    sc.add_wall((W, 0), (W, 1), kind="plane", name="right")
    sc.add_wall((0, 1), (0, 0), kind="plane", name="left")
    H = float((p["pos"][:, 1] + p["rad"]).max())
    c = 2 * p["rad"].max() + SKIN
    return sc.build(
        kn=2 * KN_C,
        ks=2 * KS_C,
        mu=MU,
        damping=0.0,
        gravity=(0.0, -G),
        dt=DT,
        skin=SKIN,
        dtype=dtype,
        box=(-c, W + c, -c, H + 0.05),
        max_overlap=1.0,
        nbr_capacity=nbr_capacity,
        contact_dtype=contact_dtype,
    )


def timed(fn, *args, repeats=3):
    out = jax.block_until_ready(fn(*args))  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), ts, out


def mem_analysis(compiled):
    try:
        m = compiled.memory_analysis()
        return dict(
            temp_bytes=int(m.temp_size_in_bytes),
            argument_bytes=int(m.argument_size_in_bytes),
            output_bytes=int(m.output_size_in_bytes),
        )
    except Exception as e:  # pragma: no cover
        return dict(error=str(e))


def maxrss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_batch(cfg, st, pr, B, n_steps, repeats):
    bst = jax.tree_util.tree_map(lambda a: jnp.stack([a] * B), st)
    # perturb the members slightly (different scenes of the same shape)
    bst = bst.replace(vel=bst.vel + 1e-4 * jnp.arange(B, dtype=bst.vel.dtype)[:, None, None])
    bpr = jax.tree_util.tree_map(lambda a: jnp.stack([a] * B), pr)
    res = {}
    bstep = engine.make_batched_step(cfg)
    vstep = jax.vmap(engine.make_step(cfg))
    for name, fn in (("make_batched_step", bstep), ("vmap(make_step)", vstep)):
        f = jax.jit(lambda s, q, fn=fn: jax.lax.scan(lambda c, _: (fn(c, q), None), s, None, length=n_steps)[0])
        med, ts, out = timed(f, bst, bpr, repeats=repeats)
        res[name] = dict(aggregate_particle_steps_per_s=B * cfg.n * n_steps / med, times_s=ts)
    return res


def bench_ad(cfg, st, pr, n_steps, repeats, checkpoint_every):
    """Primal, jvp (3 tangents: kn, ks, mu) and grad of the floor's normal force after n_steps."""
    step = engine.make_step(cfg)

    def obs(kn, ks, mu, ck=0):
        q = pr.replace(kn=kn, ks=ks, mu=mu)
        s = engine.scan_steps(step, st, q, n_steps, checkpoint_every=ck)
        return s.wall_force[0, 1]

    args = (pr.kn, pr.ks, pr.mu)
    primal = jax.jit(obs)
    t_p, _, _ = timed(primal, *args, repeats=repeats)

    def jvp3(kn, ks, mu):
        basis = jnp.eye(3, dtype=kn.dtype)
        return jax.vmap(lambda v: jax.jvp(obs, (kn, ks, mu), (v[0], v[1], v[2]))[1])(basis)

    t_j, _, _ = timed(jax.jit(jvp3), *args, repeats=repeats)
    out = dict(steps=n_steps, primal_s=t_p, jvp3_s=t_j, jvp3_over_primal=t_j / t_p)
    for ck in (0, checkpoint_every):
        g = jax.jit(jax.grad(lambda a, b, c, ck=ck: obs(a, b, c, ck), argnums=(0, 1, 2)))
        comp = g.lower(*args).compile()
        t_g, _, _ = timed(comp, *args, repeats=repeats)
        key = "grad" if ck == 0 else f"grad_checkpoint{ck}"
        out[key + "_s"] = t_g
        out[key + "_over_primal"] = t_g / t_p
        out[key + "_memory"] = mem_analysis(comp)
    out["primal_memory"] = mem_analysis(jax.jit(obs).lower(*args).compile())
    return out


def bench_rebuild(cfg, st, repeats):
    f = jax.jit(lambda s: engine.rebuild(cfg, s))
    med, ts, _ = timed(f, st, repeats=max(repeats, 5))
    return dict(rebuild_s=med, times_s=ts)
