"""The production calibration's model runs: the production biaxial test, one packing and one confining
stress per run, spread over worker processes and kept in a keyed store.

A *member* is one run of :func:`pembjax.scenes.biaxial.biaxial_test` (the production test: 200 mm by
default, its rate, damping frame and records) on one packing at one sigma_3 with given (kn, ks, mu). It
is not the differentiable program: the production calibration takes no derivative of the DEM, so its
members run as single-scene programs at ``dem.run``'s own speed (``benchmarks/dem_throughput.py``,
scenes section). :class:`Evaluator` runs the members of many parameter points at once through a
:mod:`pembjax.parallel` backend (a local process pool pinned one worker per core by default, or a dask
cluster), and stores every finished member under its key (:func:`member_key`: the exact parameters,
the packing's fingerprint, sigma_3, the strain and every option of the test, the precision, a format
version) with :mod:`pembjax.store`. A calibration that is killed and run again finds its finished
members there and repeats none of them; since the optimiser decides only from these values, the rerun
ends where the uninterrupted run would have, bit for bit.
"""

from __future__ import annotations

import logging
import math
import os
import time
from typing import Callable, Sequence

import numpy as np

from pembjax import parallel, store
from pembjax.progress import TaskProgress

logger = logging.getLogger("pembjax.calibrate")

MEMBER_VERSION = 1


def run_member(
    pos: np.ndarray,
    radii: np.ndarray,
    size: float,
    sigma3: float,
    theta: Sequence[float],
    axial_strain: float,
    options: dict,
) -> dict:
    """One production biaxial test (one packing, one sigma_3 [Pa], theta = (kn [N/m], ks [N/m], mu)) to
    ``axial_strain``: its curves ``eps_a``, ``q`` [Pa], ``eps_v`` (records), ``peak_q`` [Pa], the steps and
    the wall time [s] and the part of it JAX spent compiling (``compile_s``, 0 when JAX has no compile
    events); with an ``unload_reload`` loop in ``options``, the curves without the loop's records and the
    loop's ``unload_modulus`` [Pa] and ``unload_poisson`` [-]. A top-level function, so that worker
    processes can run it."""
    from pembjax.runtime.compile_timer import CompileTimer
    from pembjax.scenes import biaxial as bx
    from pembjax.scenes.biaxial_result import monotonic

    t0 = time.perf_counter()
    timer = CompileTimer()
    kn, ks, mu = (float(x) for x in theta)
    res = bx.biaxial_test(
        pos, radii, size, size, [float(sigma3)], kn=kn, ks=ks, mu=mu, axial_strain=float(axial_strain), **options
    )
    compile_s = timer.seconds
    out = dict(
        eps_a=monotonic(res, "axial_strain")[0],
        q=monotonic(res, "q")[0],
        eps_v=monotonic(res, "volumetric_strain")[0],
        peak_q=float(res.peak_q[0]),
        steps=int(res.steps["consolidation"] + res.steps["shear"]),
        wall_s=time.perf_counter() - t0,
        compile_s=float(compile_s or 0.0),
    )
    if res.unload_reload:  # the loop's elastic moduli; the curves above leave it out
        out.update(
            unload_modulus=float(res.unload_reload["modulus"][0]), unload_poisson=float(res.unload_reload["poisson"][0])
        )
    return out


def member_key(
    packing_fingerprint: str, sigma3: float, theta: Sequence[float], axial_strain: float, options: dict
) -> dict:
    """The store key of one member: every input that changes its numbers."""
    from pembjax.precision import x64_enabled

    return dict(
        kind="pembjax.calibrate.member",
        version=MEMBER_VERSION,
        packing=packing_fingerprint,
        sigma3=float(sigma3),
        theta=[float(x) for x in theta],
        axial_strain=float(axial_strain),
        options=dict(options),
        x64=bool(x64_enabled()),
    )


class Evaluator:
    """Curves of the production test at many parameter points, members in parallel and stored.

    packings: {seed: (pos, radii)} [m]; size [m]; confining (S,) [Pa]; axial_strain: the runs' final
    strain; options: other keywords of :func:`pembjax.scenes.biaxial.biaxial_test`; store_dir: the
    folder of stored members (None: nothing stored); backend: a :mod:`pembjax.parallel` backend (None:
    in this process); log: a function of one string for progress lines; progress: show each
    evaluation's progress (:class:`pembjax.progress.TaskProgress`: a bar with the ETA when ``tqdm`` is
    installed, else one ``log`` line per finished run).
    """

    def __init__(
        self,
        packings: dict,
        size: float,
        confining: Sequence[float],
        axial_strain: float,
        options: dict | None = None,
        *,
        store_dir: str | None = None,
        backend: parallel.InProcess | None = None,
        log: Callable[[str], None] | None = None,
        progress: bool = True,
    ) -> None:
        self.packings = packings
        self.fingerprints = {s: store.fingerprint(np.asarray(p), np.asarray(r)) for s, (p, r) in packings.items()}
        self.size = float(size)
        self.confining = [float(c) for c in confining]
        self.axial_strain = float(axial_strain)
        self.options = dict(options or {})
        self.store_dir = store_dir
        self.backend = backend or parallel.InProcess()
        self.log = log or (lambda s: None)
        self.progress = bool(progress)
        self.member_runs = 0  # members run by this process (not taken from the store)
        self.member_reused = 0  # members read from the store
        self.member_wall_s = 0.0  # the members' own wall time (run here or in workers)
        self.member_compile_s = 0.0  # the part of it JAX spent compiling
        self.member_particle_steps = 0
        if store_dir:
            os.makedirs(store_dir, exist_ok=True)

    def member_options(self, sigma3: float) -> dict:
        """The test's keywords for the member at ``sigma3``: the production test runs its stresses with
        one platen speed, set by the inertial number at the smallest sigma_3; a member alone at sigma_3
        gets the inertial number that gives that same speed, I * sqrt(min sigma_3 / sigma_3)."""
        from pembjax.calibrate.options import biaxial_default

        opts = dict(self.options)
        base = float(opts.get("inertial_number", biaxial_default("inertial_number")))
        opts["inertial_number"] = base * math.sqrt(min(self.confining) / float(sigma3))
        return opts

    def _path(self, key):
        return os.path.join(self.store_dir, f"member_{store.key_digest(key)[:24]}.npz") if self.store_dir else None

    def _load(self, key):
        path = self._path(key)
        if path is None or not os.path.exists(path):
            return None
        found = store.load(path, key, what="calibration member", on_mismatch="recompute")
        if found is None:
            return None
        a = found.arrays
        return dict(eps_a=a["eps_a"], q=a["q"], eps_v=a["eps_v"], **found.meta)

    def _save(self, key, out):
        path = self._path(key)
        if path is not None:
            store.save(
                path,
                key,
                {k: out[k] for k in ("eps_a", "q", "eps_v")},
                meta={
                    k: out.get(k, 0.0)
                    for k in ("peak_q", "steps", "wall_s", "compile_s")
                    + tuple(k for k in ("unload_modulus", "unload_poisson") if k in out)
                },
            )

    def curves(self, thetas: Sequence[Sequence[float]], seeds: Sequence[int], label: str = "") -> list:
        """For each theta (kn, ks, mu), for each packing seed: dict ``eps_a``, ``q``, ``eps_v`` (S, R + 1),
        ``peak_q`` (S,) and, with an unload-reload loop in the options, ``unload_modulus`` and
        ``unload_poisson`` (S,). All members of all points are submitted together (costliest first), finished ones
        stored at once; a stored member of the same key is reused."""
        thetas = [tuple(float(x) for x in th) for th in thetas]
        results: dict = {}
        tasks = []
        for i, th in enumerate(thetas):
            for s in seeds:
                for k, s3 in enumerate(self.confining):
                    opts = self.member_options(s3)
                    key = member_key(self.fingerprints[s], s3, th, self.axial_strain, opts)
                    got = self._load(key)
                    if got is not None:
                        results[(i, s, k)] = got
                        self.member_reused += 1
                        continue
                    pos, r = self.packings[s]
                    tasks.append(
                        parallel.Task(
                            name=f"member-{s}-{int(s3)}",
                            fn=run_member,
                            args=(pos, r, self.size, s3, th, self.axial_strain, opts),
                            cost=1.0,
                            data=dict(index=(i, s, k), key=key),
                        )
                    )
        n_all = len(thetas) * len(seeds) * len(self.confining)
        bar = None
        if tasks:
            self.log(
                f"{label}: {len(tasks)} of {n_all} production runs to do ({n_all - len(tasks)} stored), "
                f"{self.backend.workers} worker(s)"
            )
            bar = TaskProgress(
                label or "evaluation", len(tasks), workers=self.backend.workers, log=self.log, enabled=self.progress
            )
        try:
            for task, value, err in parallel.run(self.backend, tasks):
                if err is not None:
                    raise err
                self._save(task.data["key"], value)
                results[task.data["index"]] = value
                i, s, k = task.data["index"]
                ps = int(len(self.packings[s][1])) * int(value["steps"])
                self.member_runs += 1
                self.member_wall_s += float(value["wall_s"])
                self.member_compile_s += float(value.get("compile_s", 0.0))
                self.member_particle_steps += ps
                bar.update(
                    f"packing {s}, sigma3 {self.confining[k] / 1e3:g} kPa, {value['wall_s']:.0f} s",
                    particle_steps=ps,
                    wall_s=float(value["wall_s"]),
                    compile_s=float(value.get("compile_s", 0.0)),
                )
        finally:
            if bar is not None:
                bar.close()
        out = []
        for i in range(len(thetas)):
            per = []
            for s in seeds:
                rows = [results[(i, s, k)] for k in range(len(self.confining))]
                n = min(len(r["eps_a"]) for r in rows)
                d = dict(
                    eps_a=np.stack([r["eps_a"][:n] for r in rows]),
                    q=np.stack([r["q"][:n] for r in rows]),
                    eps_v=np.stack([r["eps_v"][:n] for r in rows]),
                    peak_q=np.array([float(r["peak_q"]) for r in rows]),
                )
                for k in ("unload_modulus", "unload_poisson"):
                    if all(k in r for r in rows):
                        d[k] = np.array([float(r[k]) for r in rows])
                per.append(d)
            out.append(per)
        return out
