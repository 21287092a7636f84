"""Small scenes shared by the DEM tests (float64; tests/conftest.py enables x64), and the machine's cores."""

import json
import os
import subprocess
import sys

import numpy as np

from pembjax import dem

# a child's first lines: let it use all of the machine's cores again (pytest-xdist pins its workers to one
# core each); done in the child's own code, since a preexec_fn would fork a JAX process
WIDEN = "import os\nif hasattr(os, 'sched_setaffinity'):\n    os.sched_setaffinity(0, range(os.cpu_count()))\n"


def machine_cores():
    """The cores (sorted ids) a child process has once it ran ``WIDEN``: the machine's, whatever this
    process's own affinity."""
    p = subprocess.run(
        [sys.executable, "-c", WIDEN + "import json\nprint(json.dumps(sorted(os.sched_getaffinity(0))))"],
        capture_output=True,
        text=True,
    )
    return json.loads(p.stdout)


RHO = 7600.0
KN = 2.25e7
KS = 1.5e7


def disk_mass(r, rho=RHO):
    return rho * np.pi * r * r


def lattice_packing(nx, ny, *, seed=0, spacing=0.0052, jitter=0.0, radii=(0.0015, 0.002, 0.0025)):
    """A hexagonal lattice of polydisperse disks (no overlaps), lower-left corner near the origin."""
    rng = np.random.default_rng(seed)
    r = rng.choice(np.asarray(radii), size=nx * ny)
    xs, ys = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing * np.sqrt(3) / 2)
    xs = xs + (np.arange(ny)[:, None] % 2) * spacing / 2
    pos = np.c_[xs.ravel(), ys.ravel()] + spacing
    pos += jitter * rng.uniform(-1, 1, pos.shape)
    return pos, r


def compressed_box(nx=6, ny=6, *, seed=1, solid_fraction=0.85, dt=1e-5, mu=0.5, damping=0.0, gravity=None, **build_kw):
    """Disks in a box of plane walls, compressed until the packing is jammed and carries force.

    The right and top walls (VELOCITY walls) move inwards until the box's solid area fraction reaches
    ``solid_fraction`` (above jamming for this mix), frictionless
    with strong local damping, then stop and the packing relaxes. Returns (config, state, params)
    with the walls at rest and the requested mu/damping/gravity. Walls: floor, right, top, left.
    """
    pos, r = lattice_packing(nx, ny, seed=seed)
    W = pos[:, 0].max() + 0.0035
    H = pos[:, 1].max() + 0.0035
    sc = dem.Scene(pos, r, density=RHO)
    v = 0.1
    strain = 1.0 - np.sqrt(np.sum(np.pi * r**2) / solid_fraction / (W * H))
    t_move = strain * max(W, H) / v
    sc.add_wall((0, 0), (W, 0), kind="plane", name="floor")
    sc.add_wall((W, 0), (W, H), kind="plane", mode="velocity", velocity=(-v * W / max(W, H), 0), name="right")
    sc.add_wall((W, H), (0, H), kind="plane", mode="velocity", velocity=(0, -v * H / max(W, H)), name="top")
    sc.add_wall((0, H), (0, 0), kind="plane", name="left")
    box = (-0.01, W + 0.01, -0.01, H + 0.01)
    cfg, st, pr = sc.build(kn=KN, ks=KS, mu=0.0, damping=0.7, gravity=None, dt=2e-5, box=box, **build_kw)
    n_move = int(t_move / 2e-5)
    res = dem.run(cfg, st, pr, n_move, chunk=n_move)
    pr_hold = pr.replace(wall_velocity=pr.wall_velocity * 0.0)
    res = dem.run(res.config, res.state, pr_hold, 3000, chunk=3000)
    cfg2, _, pr2 = sc.build(
        kn=KN,
        ks=KS,
        mu=mu,
        damping=damping,
        gravity=gravity,
        dt=dt,
        box=box,
        nbr_capacity=res.config.nbr_capacity,
        cell_capacity=res.config.cell_capacity,
        pair_capacity=res.config.pair_capacity,
        wall_capacity=res.config.wall_capacity,
        **build_kw,
    )
    pr2 = pr2.replace(wall_velocity=pr2.wall_velocity * 0.0)
    st = res.state.replace(vel=res.state.vel * 0.0, omega=res.state.omega * 0.0, wall_vel=res.state.wall_vel * 0.0)
    return cfg2, st, pr2


def subprocess_env(cache_dir):
    """Environment for pembjax subprocesses of a test: CPU, and a persistent compilation cache in
    ``cache_dir`` that every entry goes into (the subprocesses of one module compile the same programs)."""
    e = dict(os.environ)
    e.update(
        JAX_PLATFORMS="cpu",
        JAX_COMPILATION_CACHE_DIR=str(cache_dir),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
        JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1",
    )
    return e
