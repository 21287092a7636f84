"""Square samples by radius expansion, cached: the packings of the biaxial tests and their calibration.

- :func:`make_packings`: one square sample [m] per seed (:func:`pembjax.samples.radius_expansion`, g = 0,
  mu = 0, at a porosity), each cached in a :mod:`pembjax.store` file keyed by every generation option;
- :func:`cached_packing`: the cached sample, or None (makes nothing);
- :func:`make_packings_on`: the seeds not cached yet made in parallel on a :mod:`pembjax.parallel`
  backend (each worker writes its cache file), then all of them read.
"""

from __future__ import annotations

import os
from typing import Callable, Optional, Sequence

import numpy as np

from pembjax.study import POROSITY

SAMPLE_CACHE_VERSION = 1


def sample_cache_key(size: float, seed: int, porosity: float, kw: dict) -> dict:
    """Key of a cached square sample: every argument of its generation, exactly (the ``kind`` string is
    the one the files were first written with, so that caches made before stay valid)."""
    from pembjax.precision import x64_enabled

    return dict(
        kind="pembjax.calibrate.sample",
        version=SAMPLE_CACHE_VERSION,
        size=float(size),
        seed=int(seed),
        porosity=float(porosity),
        options=kw,
        x64=bool(x64_enabled()),
    )


def _sample_path(size, seed, porosity, kw, cache_dir):
    from pembjax import store

    key = sample_cache_key(size, seed, porosity, kw)
    return os.path.join(cache_dir, f"biaxial_{size * 1000:.4g}mm_seed{seed}_{store.key_digest(key)[:16]}.npz"), key


def make_packings(
    size: float,
    seeds: Sequence[int] = (0,),
    porosity: float = POROSITY,
    cache_dir: Optional[str] = None,
    force: bool = False,
    **kw,
) -> list:
    """Square samples [m] by radius expansion for each seed (cached in ``cache_dir`` if given): a list
    of (pos (N, 2), radii (N,)) [m].

    A cached sample is a :mod:`pembjax.store` file named by its size and the sha256 of its full key
    (size and porosity as exact floats, seed, the generation options ``kw``, the precision): it is reused
    only for exactly these settings; a damaged file is regenerated with a StoreWarning and rewritten
    atomically; ``force=True`` regenerates without reading.
    """
    from pembjax import store
    from pembjax.samples.compaction import radius_expansion

    out = []
    for s in seeds:
        path = key = None
        if cache_dir:
            os.makedirs(cache_dir, exist_ok=True)
            path, key = _sample_path(size, s, porosity, kw, cache_dir)
            found = None if force else store.load(path, key, what="calibration sample cache", on_mismatch="recompute")
            if found is not None:
                out.append((found.arrays["pos"], found.arrays["radii"]))
                continue
        pos, r, _ = radius_expansion(size, size, n_target=porosity, seed=s, **kw)
        if path:
            store.save(path, key, dict(pos=np.asarray(pos), radii=np.asarray(r)))
        out.append((pos, r))
    return out


def cached_packing(size: float, seed: int, cache_dir: str, porosity: float = POROSITY, **kw) -> Optional[tuple]:
    """The packing :func:`make_packings` would take from ``cache_dir`` (pos, radii), or None when it is not
    there (or damaged, or of other settings); makes nothing."""
    from pembjax import store

    path, key = _sample_path(size, seed, porosity, kw, cache_dir)
    if not os.path.exists(path):
        return None
    found, _ = store.read(path, key)
    return None if found is None else (found.arrays["pos"], found.arrays["radii"])


def make_packings_on(
    backend,
    size: float,
    seeds: Sequence[int],
    cache_dir: Optional[str],
    porosity: float = POROSITY,
    log: Optional[Callable[[str], None]] = None,
) -> dict:
    """{seed: (pos, radii)}: :func:`make_packings` for ``seeds``; with a cache and a backend of several
    workers, the seeds not cached yet are made in parallel there first (one task per seed)."""
    log = log or (lambda s: None)
    if cache_dir and backend is not None and backend.workers > 1:
        from pembjax import parallel

        todo = [s for s in seeds if cached_packing(size, s, cache_dir, porosity) is None]
        if todo:
            log(f"making packings {todo} ({size * 1e3:g} mm, radius expansion) on {backend.workers} workers")
        tasks = [
            parallel.Task(
                name=f"packing-{s}",
                fn=make_packings,
                args=(size, (s,), porosity, cache_dir),
                cost=1.0,
                data=dict(seed=s),
            )
            for s in todo
        ]
        for task, _, err in parallel.run(backend, tasks):
            if err is not None:
                raise err
            log(f"packing {task.data['seed']} made")
    return dict(zip(seeds, make_packings(size, seeds, porosity, cache_dir=cache_dir)))
