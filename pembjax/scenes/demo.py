"""``pembjax demo``: pour a few thousand disks into a box and let them settle (the smoke-test job).

Writes ``demo_packing.png`` (disks coloured by contact force, force chains) and ``demo_summary.json``
to the output folder and prints the summary. ``--dump-every N`` also writes frames for ParaView / OVITO
(:mod:`pembjax.output`) as the run goes: the initial state, every N steps and the final state; the chunk becomes N
when N < ``--chunk`` (so frames are exactly N steps apart then, and when N is a multiple of ``--chunk``;
otherwise each frame is at the first chunk end at or after a multiple of N).

Timing keys of the summary: ``wall_time_s`` is the whole ``dem.run`` (JAX's compilation included),
``compile_s`` the part of it JAX spent tracing and compiling (its compile events, as the progress line's
"compiled in"; :class:`pembjax.runtime.compile_timer.CompileTimer`), ``stepping_time_s`` the rest, and
``particle_steps_per_s`` is disks x steps / ``stepping_time_s``: the rate excludes the compile time
(``rate_excludes_compile`` true; false, and the rate over the whole wall time, on a JAX without compile
events, where ``compile_s`` is null). ``cores`` lists the CPU cores the process ran on (``--cpus``).
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from typing import Any

import numpy as np

from pembjax import atomic
from pembjax.cli_common import (
    add_output_options,
    check_args,
    check_memory,
    float_in,
    int_in,
    positive_float,
    prepare_out,
    save_outputs,
)
from pembjax.output.cli_options import add_dump_options, check_dump_options, make_dumper
from pembjax.runtime.compile_timer import CompileTimer

logger = logging.getLogger("pembjax.demo")

#: option checks, applied before any work (one line naming the option, exit status 2)
CHECKS = dict(
    n=int_in(1), time=positive_float("s"), width=float_in(0.02, unit="m"), seed=int_in(0, 2**32 - 1), chunk=int_in(1)
)


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="pour disks into a box under gravity; PNG + JSON summary")
    p.add_argument("--n", type=int, default=2000, help="number of disks [-] (default 2000)")
    p.add_argument("--time", type=float, default=2.0, help="physical time [s] (default 2.0)")
    p.add_argument("--width", type=float, default=0.2, help="box width [m] (default 0.2)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the placement (integer >= 0)")
    p.add_argument("--chunk", type=int, default=5000, help="time steps per compiled chunk [steps]")
    add_output_options(p, "pembjax-out/demo", json_help="print only the JSON summary")
    add_dump_options(p)
    p.set_defaults(func=cmd_demo, cpu_policy=lambda a: int(a.n))  # disks of the scene (--cpus auto)


def cmd_demo(args: argparse.Namespace) -> int:
    from pembjax import dem, plotting
    from pembjax.dem import observables
    from pembjax.scenes.pour import pour_scene

    check_args(args, CHECKS)
    check_dump_options(args, "demo")
    check_memory(args.n, f"--n {args.n}", "--n", n_walls=3)
    prepare_out(args.out)
    dtype = "float64" if __import__("jax").config.jax_enable_x64 else "float32"
    cfg, st, pr = pour_scene(args.n, args.width, seed=args.seed, dtype=dtype)
    dt = float(pr.dt)
    n_steps = int(round(args.time / dt))
    if not args.json:
        print(
            f"pembjax demo: {args.n} disks (3/4/5 mm, 1:1:1 by area), box {args.width * 1e3:.0f} mm wide,"
            f" {n_steps} steps of {dt:.3g} s ({args.time:g} s), {dtype}"
        )
    dumper = make_dumper(args)
    chunk = args.chunk
    if dumper is not None:
        chunk = min(chunk, dumper.every)
        if dumper.every % chunk:
            logger.info(
                "demo: --dump-every %d is not a multiple of the chunk (%d steps): each frame is "
                "written at the first chunk end at or after a multiple of %d",
                dumper.every,
                chunk,
                dumper.every,
            )
        dumper.write(st)
    compile_timer = CompileTimer()
    t0 = time.perf_counter()
    res = dem.run(
        cfg, st, pr, n_steps, chunk=chunk, progress=[not args.json, dumper] if dumper else not args.json, label="demo"
    )
    wall = time.perf_counter() - t0
    compile_s = compile_timer.seconds
    excludes_compile = compile_s is not None and compile_s < wall
    stepping = wall - compile_s if excludes_compile else wall
    s = res.state
    if dumper is not None:
        dumper.write_final(s)
    pos, r = np.asarray(s.pos), np.asarray(s.radius)
    weight = float(np.sum(np.asarray(s.mass))) * 9.81
    floor = -float(s.wall_force[0, 1])
    top = float(np.max(pos[:, 1] + r))
    window = (0.1 * args.width, 0.9 * args.width, 0.1 * top, 0.8 * top)
    summary = {
        "scene": "pour",
        "n_particles": int(cfg.n),
        "steps": int(res.steps),
        "dt_s": dt,
        "physical_time_s": res.steps * dt,
        "wall_time_s": round(wall, 3),
        "compile_s": None if compile_s is None else round(compile_s, 3),
        "stepping_time_s": round(stepping, 3),
        "particle_steps_per_s": cfg.n * res.steps / stepping,
        "rate_excludes_compile": excludes_compile,
        "cores": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "precision": dtype,
        "neighbour_capacity": int(res.config.nbr_capacity),
        "rebuilds": int(s.n_rebuilds),
        "kinetic_energy_J": float(observables.kinetic_energy(s, pr.dt)),
        "weight_N": weight,
        "floor_force_N": floor,
        "floor_force_over_weight": floor / weight,
        "packing_height_m": top,
        "bulk_porosity": observables.porosity(pos, r, window),
        "mean_coordination": float(np.mean(np.asarray(observables.coordination(res.config, s, True)))),
    }
    if dumper is not None:
        summary["frames"] = {
            "dir": dumper.directory,
            "formats": list(dumper.formats),
            "every": dumper.every,
            "count": dumper.frames,
            "steps": [dumper.steps[0], dumper.steps[-1]],
        }
    fig, _ = plotting.plot_packing(res.config, s, title=f"pembjax demo: {cfg.n} disks after {res.steps * dt:.2f} s")

    def write(folder):
        summary["png"] = os.path.join(folder, "demo_packing.png")
        fig.savefig(summary["png"], dpi=130, bbox_inches="tight")
        atomic.write_json(os.path.join(folder, "demo_summary.json"), summary)

    _, _, written = save_outputs(args.out, write, "demo")
    print(atomic.dumps_json(summary, indent=None if args.json else 2))
    if not written:
        return 1
    return 0
