"""Throughput of LAMMPS on a packing (:func:`benchmark_lammps`, :mod:`pembjax.peers.lammps`): the
median particle-steps/s of repeated single-core runs with the benchmark contact law. numpy only.
"""

from __future__ import annotations

import re
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np

from pembjax.peers.lammps.run import lammps_binary, run_lammps
from pembjax.study import DT, GRAVITY, KN, KS, MU

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def benchmark_lammps(
    positions: ArrayLike,
    radii: ArrayLike,
    density: float,
    n_steps: int,
    *,
    velocities: ArrayLike | None = None,
    omegas: ArrayLike | None = None,
    kn_contact: float = KN,
    kt_contact: float = KS,
    mu: float = MU,
    dt: float = DT,
    gravity: float = GRAVITY,
    walls: str | Mapping | None = "box",
    gamma_n: float = 1.0e3,
    box: tuple | None = None,
    repeats: int = 3,
    warmup_steps: int = 0,
    return_details: bool = False,
    pin: bool = True,
    skin: float = 0.001,
) -> dict | float:
    """Throughput of LAMMPS [particle-steps/s] on one packing: median over ``repeats`` runs.

    Follows ``shared/peers/lammps/README.md`` / ``in.bench``: one rank, one thread
    (``OMP_NUM_THREADS=1``, ``taskset -c 0`` when available and ``pin``), the benchmark contact law
    (defaults: kn 2.25e7, kt 1.5e7, gamma_n 1e3, gamma_t NULL, mu 0.7, dt 2.1e-5, gravity 9.81,
    ``walls="box"`` -> xplane (xlo, xhi) and yplane (ylo, None) of ``box``), no dumps, thermo only at
    the first/last step. Throughput = N * n_steps / LAMMPS "Loop time" (the set-up, reading the data
    file and process start are outside the loop). As a cross-check the differential whole-process
    wall-clock (t(n_steps) - t(0 steps)) is measured too (``return_details=True``).

    Fresh runs start without shear history (in.bench reads a restart that has it); irrelevant for timing.
    Time alone: two single-thread jobs at once slow each other down by 15-20 %.
    """
    pos = np.asarray(positions, dtype=np.float64)
    rad = np.asarray(radii, dtype=np.float64)
    if box is None:
        box = (
            float((pos[:, 0] - rad).min()),
            float((pos[:, 0] + rad).max()),
            float((pos[:, 1] - rad).min()),
            float((pos[:, 1] + rad).max()) + 0.01,
        )
    if isinstance(walls, str) and walls == "box":
        walls = {"xplane": (box[0], box[1]), "yplane": (box[2], None)}
    if int(repeats) < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    kw = dict(
        velocities=velocities,
        omegas=omegas,
        kn_contact=kn_contact,
        kt_contact=kt_contact,
        mu=mu,
        dt=dt,
        gravity=gravity,
        walls=walls,
        gamma_n=gamma_n,
        box=box,
        timing_only=True,
        threads=1,
        skin=skin,
        _pin_core=0 if pin else None,
    )
    loops, walls_s, walls0, cpu = [], [], [], []
    wd = Path(tempfile.mkdtemp(prefix="pembjax_lmpbench_"))
    try:
        for _ in range(int(repeats)):
            t0 = time.perf_counter()
            r = run_lammps(pos, rad, density, n_steps=int(n_steps), workdir=wd / "s", **kw)
            walls_s.append(time.perf_counter() - t0)
            loops.append(r.loop_time_s)
            m = re.search(r"([0-9.]+)% CPU use", r.log_text)
            cpu.append(float(m.group(1)) if m else None)
            t0 = time.perf_counter()
            run_lammps(pos, rad, density, n_steps=0, workdir=wd / "z", **kw)
            walls0.append(time.perf_counter() - t0)
    finally:
        shutil.rmtree(wd, ignore_errors=True)
    n = len(rad)
    rates = [n * int(n_steps) / t for t in loops]
    med = float(statistics.median(rates))
    if not return_details:
        return med
    diff = [a - b for a, b in zip(walls_s, walls0)]
    # cpu_use_percent: LAMMPS's own "% CPU use" of each timed run; well below 100 means the core was shared
    return dict(
        particle_steps_per_s=med,
        rates=rates,
        loop_times_s=loops,
        cpu_use_percent=cpu,
        wall_s=walls_s,
        wall0_s=walls0,
        differential_particle_steps_per_s=float(statistics.median([n * int(n_steps) / d for d in diff if d > 0]))
        if any(d > 0 for d in diff)
        else None,
        n_atoms=n,
        n_steps=int(n_steps),
        lammps=lammps_binary(),
    )
