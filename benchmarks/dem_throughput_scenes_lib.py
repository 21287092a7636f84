"""Helpers of benchmarks/dem_throughput.py: its scenes section, the scenes' hot loops (the biaxial test's
consolidation and recorded shearing, the trapdoor's settling and lowering, the multilayer compaction's
equilibrium cycling) in particle-steps/s beside ``dem.run`` on the same scene, same process."""

from __future__ import annotations

import numpy as np

import pembjax

pembjax.enable_x64()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from pembjax import dem  # noqa: E402

try:
    from benchmarks.dem_throughput_lib import log, timed
except ImportError:  # run as a file: python benchmarks/dem_throughput.py (its folder is on sys.path)
    from dem_throughput_lib import log, timed


def bench_scenes(p, quick, repeats):
    """The scenes' hot loops in particle-steps/s beside ``dem.run`` on the same packing, same process.

    The packing is the n2600 one (0.20 m wide) as a biaxial sample; rates exclude compile (each timed call
    follows a warm-up call of the same program). ``dem.run`` reference: one biaxial scene (consolidation
    phase, servo walls at the first confining stress) advanced by ``dem.run`` without records. Scenes: the biaxial
    test's consolidation and its shearing with records (the production test's record interval), three confining
    stresses, in the mode a user gets by default (``members="auto"``) and in the other mode.
    """
    from pembjax.dem.members import batch_mode, run_members
    from pembjax.scenes import biaxial_walls as bw
    from pembjax.study import CONFINING_PA, DAMPING, DT, KN, KS, MU

    pos, rad = p["pos"], p["rad"]
    W = p["box"][1]
    H = float((pos[:, 1] + rad).max())
    m = 0.25 * max(W, H)
    kw = dict(
        kn=KN,
        ks=KS,
        mu=MU,
        wall_mu=0.0,
        density=p["rho"],
        damping=DAMPING,
        dt=DT,
        box=(-m, W + m, -m, H + m),
        servo_vmax=0.5,
        damping_frame="affine",
    )
    cfg_c, st, pr_c = bw.build_phase(pos, rad, W, H, "consolidate", **kw)
    conf = np.asarray(CONFINING_PA, float)
    nP = len(conf)
    sts = bw.stack_members(st, nP)
    prs = bw.stack_members(pr_c, nP).replace(servo_stress=jnp.asarray(np.outer(conf, [0.0, 1.0, 1.0, 1.0])))
    n = cfg_c.n
    steps = 1000 if quick else 4000
    every = 108  # about the production test's record interval at 200 mm

    def rate(fn, members):  # compile excluded: timed() warms up first
        return n * members * steps / timed(fn, repeats=repeats)[0]

    pr_0 = jax.tree_util.tree_map(lambda x: x[0], prs)  # the first stress as one scene
    ref = rate(lambda: dem.run(cfg_c, st, pr_0, steps, chunk=steps), 1)
    out = dict(n=n, steps=steps, dem_run_particle_steps_per_s=ref, default_mode=batch_mode("auto"), scenes={})
    shear_every = steps // every * every
    for mode in ("sequential", "batched"):
        cons = rate(lambda: run_members(cfg_c, sts, prs, steps, chunk=steps, members=mode), nP)
        shr = rate(
            lambda: run_members(
                cfg_c,
                sts,
                prs,
                shear_every,
                chunk=shear_every,
                observe=bw.observe_walls,
                observe_every=every,
                members=mode,
            ),
            nP * shear_every / steps,
        )
        for name, r in (("biaxial_consolidation", cons), ("biaxial_shear_recorded", shr)):
            out["scenes"][f"{name}:{mode}"] = dict(particle_steps_per_s=r, ratio_to_dem_run=r / ref)
            log(f"scene {name} ({mode}, {nP} stresses): {r:.3e} particle-steps/s, {r / ref:.2f} of dem.run ({ref:.3e})")
    out["trapdoor"] = bench_trapdoor_scene(p, quick, repeats)
    for k, v in out["trapdoor"]["scenes"].items():
        out["scenes"][f"{k}:{out['default_mode']}"] = v  # one scene: the same in both modes
    out["scene_ratios"] = {
        k.split(":")[0]: v["ratio_to_dem_run"]
        for k, v in out["scenes"].items()
        if k.endswith(":" + out["default_mode"])
    }
    return out


def bench_trapdoor_scene(p, quick, repeats):
    """The trapdoor scene's settling and lowering loops (:func:`pembjax.scenes.trapdoor.settle`, chunks of
    1,000 steps with the observables and the equilibrium check between chunks; :func:`lower_trapdoor`,
    one stage recording 5 times, as a stage of the study's 10 does) beside ``dem.run`` advancing the
    same scene without records in one call, same process, compile excluded. The packing is the n2600
    one as the fill of a unit cell of its width, b / s = 0.3125 (case 1A's), under gravity."""
    from pembjax.scenes.trapdoor import scene as TS

    pos, rad = p["pos"], p["rad"]
    W = p["box"][1]
    cfg, st, pr = TS.build_trapdoor(pos, rad, W, 0.3125 * W, delta_max=0.005)
    steps = 2000 if quick else 6000
    n = cfg.n

    def rate(fn):  # compile excluded: timed() warms up first
        return n * steps / timed(fn, repeats=repeats)[0]

    ref = rate(lambda: dem.run(cfg, st, pr, steps, chunk=steps))
    inf = float("inf")
    settle = rate(
        lambda: TS.settle(cfg, st, pr, eq_tol=inf, v_tol=inf, min_steps=steps, max_steps=steps + 1000, chunk=1000)
    )
    speed = 5e-3  # m/s: the door moves speed * dt * steps, a stage's worth
    dt = float(pr.dt)
    lower = rate(lambda: TS.lower_trapdoor(cfg, st, pr, speed * dt * steps, speed, n_records=5, stages=1, hold=False))
    out = dict(n=n, steps=steps, dem_run_particle_steps_per_s=ref, scenes={})
    for name, r in (("trapdoor_settle", settle), ("trapdoor_lower", lower)):
        out["scenes"][name] = dict(particle_steps_per_s=r, ratio_to_dem_run=r / ref, dem_run_particle_steps_per_s=ref)
        log(
            f"scene {name} ({n} disks): {r:.3e} particle-steps/s, {r / ref:.2f} of dem.run on the same scene "
            f"({ref:.3e})"
        )
    # the multilayer compaction's scene (g = 0, mu = 0, rotation and friction compiled out): its equilibrium
    # cycling in chunks of 1,000 steps with the rms-speed check between them, beside dem.run on that scene
    from pembjax.samples.compaction import box_walls
    from pembjax.samples.driver import CompactionScene
    from pembjax.study import DAMPING, DENSITY, DT, KN

    H = float((pos[:, 1] + rad).max())
    m = 0.25 * max(W, H)
    sim = CompactionScene(
        pos,
        rad,
        box_walls(W, H + 0.01),
        box=(-m, W + m, -m, H + m),
        kn=KN,
        dt=DT,
        damping=DAMPING,
        density=DENSITY,
        chunk=1000,
    )
    c0, s0, p0 = sim.config, sim.state, sim.params
    ref_c = rate(lambda: dem.run(c0, s0, p0, steps, chunk=steps))

    def cycle():
        sim.config, sim.state, sim.params = c0, s0, p0
        sim.equilibrate(steps, 0.0, min_steps=steps)

    comp = rate(cycle)
    out["scenes"]["compaction_equilibrate"] = dict(
        particle_steps_per_s=comp, ratio_to_dem_run=comp / ref_c, dem_run_particle_steps_per_s=ref_c
    )
    log(
        f"scene compaction_equilibrate ({n} disks): {comp:.3e} particle-steps/s, {comp / ref_c:.2f} of dem.run on "
        f"the same scene ({ref_c:.3e}; the gravity trapdoor scene with friction: {ref:.3e})"
    )
    return out
