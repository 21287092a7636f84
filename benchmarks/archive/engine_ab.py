"""A/B of one change to the engine's step: the program before and after it, compiled in one process.

    python benchmarks/archive/engine_ab.py --change pair-gathers|rebuild-test [--rounds 9] [--steps 1000]
                                   [--only n2600|n25k|trapdoor] [--json]
    python benchmarks/archive/engine_ab.py --change pair-gathers --case [--rounds 2] [--json]

Changes (A = before, B = the engine as it is):

* ``rebuild-test`` (24 Dec 2026): ``engine.needs_rebuild`` asked ``max_displacement(pos, pos_ref) > skin / 2``,
  a float max over the row sums of an (N,2) array, which XLA's CPU backend reduces element by element;
  it now asks ``neighbors.moved_beyond`` (the same decision, vectorised).
* ``pair-gathers`` (24 Dec 2026): the pair kernel's gathered positions and radii went through
  ``contact._flat_gathers`` (an optimization barrier on a CPU), so that XLA computes the separation, the
  overlap and the unit normal on flat (P,) arrays instead of (P,1) ones; A is the kernel without it.

Both programs run (on the core that the default policy gives, ``runtime.scene_cpus("auto")``) ``dem.run``'s
``make_advance`` on the settled packings of ``dem_throughput.py`` (same scene, same tight neighbour
capacity; ``trapdoor``: the n2600 packing as the fill of a unit cell of its width, b / s = 0.3125, gravity
and the trapdoor walls, as in ``dem_throughput.py``'s scenes section) and are timed in interleaved rounds
(ABAB...), so that a machine whose speed drifts -- a shared VM -- biases neither; the final states are
compared bit for bit. Reported: median and spread of the per-round ratio A / B and each variant's median
rate (particle-steps/s, compile excluded).

``--case``: a whole production case instead, ``pembjax trapdoor --s 0.32 --h 0.1 --no-plots --json`` (2,360
disks, the CLI defaults otherwise), run in subprocesses A, B, A, B, ... (``--rounds`` of each, default 2),
each variant with a compile cache of its own in a temporary folder, so that from the second round on both
find their programs compiled; reported: each run's phase wall times (sample / settle / lower+hold / total)
and its held E, which must be the same bits in every run.
"""
from __future__ import annotations

import argparse
import contextlib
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


@contextlib.contextmanager
def undone(patch):
    """Within the block, ``patch`` = (module, name, "before" value) is in place (nothing for None)."""
    if patch is None:
        yield
        return
    mod, name, value = patch
    keep = getattr(mod, name)
    setattr(mod, name, value)
    try:
        yield
    finally:
        setattr(mod, name, keep)


def compiled_advance(cfg, st, pr, n_steps, patch=None):
    """``make_advance``'s program for ``n_steps``, traced with ``patch`` in place (:func:`undone`)."""
    with undone(patch):
        adv = engine.make_advance(cfg)
        return jax.jit(lambda s, q: adv(s, q, n_steps)).lower(st, pr).compile()


def scene(tag):
    """(config, state, params) of a packing of ``dem_throughput.py`` or of its trapdoor scene."""
    if tag == "trapdoor":
        from pembjax.scenes.trapdoor import scene as TS
        p = dt.load("n2600")
        W = p["box"][1]
        return TS.build_trapdoor(p["pos"], p["rad"], W, 0.3125 * W, delta_max=0.005)
    p = dt.load(tag)
    return dt.build(p, "float64", dt.tight_capacity(p))


CASE = ["trapdoor", "--s", "0.32", "--h", "0.1", "--no-plots", "--json"]


def _case_main(change, variant, argv):
    """The CLI in a subprocess of ``--case``, with the change undone for variant "old"."""
    from pembjax.cli import main
    with undone(CHANGES[change] if variant == "old" else None):
        return main(argv)


def run_case(change, rounds):
    """The production case of ``--case``, A and B alternately in subprocesses (see the module's doc)."""
    import subprocess
    import tempfile
    here = str(Path(__file__).resolve().parent)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(rounds):
            for variant in ("old", "new"):
                argv = CASE + ["--out", os.path.join(tmp, f"{variant}{k}")]
                code = (f"import sys; sys.path.insert(0, {here!r}); import engine_ab; "
                        f"sys.exit(engine_ab._case_main({change!r}, {variant!r}, {argv!r}))")
                env = dict(os.environ, PEMBJAX_COMPILE_CACHE=os.path.join(tmp, f"cache_{variant}"))
                res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
                if res.returncode != 0:
                    raise SystemExit(f"case run failed ({variant}, round {k + 1}): {res.stderr[-800:]}")
                d = json.loads(res.stdout)
                runs.append(dict(variant=variant, round=k + 1, wall_time_s=d["wall_time_s"],
                                 held_efficacy=d["held"]["efficacy"][-1]))
                dt.log(f"{change} case s320_h100, {variant} round {k + 1}: "
                       + " / ".join(f"{x:.1f}" for x in d["wall_time_s"].values())
                       + f" s (sample / settle / lower+hold / total), E = {runs[-1]['held_efficacy']!r}")
    return dict(change=change, command="pembjax " + " ".join(CASE), rounds=rounds, runs=runs,
                same_efficacy=len({r["held_efficacy"] for r in runs}) == 1)


def run(tag, change, rounds, n_steps):
    cfg, st, pr = scene(tag)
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
    ap.add_argument("--rounds", type=int, default=None, help="rounds of each variant (default 9; 2 with --case)")
    ap.add_argument("--case", action="store_true", help="a whole production trapdoor case (see above)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--only", choices=["n2600", "n25k", "trapdoor"], default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.rounds is None:
        a.rounds = 2 if a.case else 9
    if a.rounds < 1 or a.steps < 1:
        ap.error("--rounds and --steps must be >= 1")
    from pembjax.runtime import scene_cpus
    scene_cpus("auto", n_particles=25_047)   # the default policy for these packings (JAX has not started)
    out = dict(machine=dt.machine(), change=a.change, cpus=sorted(os.sched_getaffinity(0)), cases={})
    if a.case:
        out["case"] = run_case(a.change, a.rounds)
        if a.json:
            print(json.dumps(out))
        return
    for tag in ("n2600", "n25k", "trapdoor"):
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
