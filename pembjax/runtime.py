"""Process-level runtime choices that JAX fixes when its CPU backend starts.

:func:`limit_cpus` restricts the process to a set of CPU cores. XLA's CPU runtime sizes its
intra-op thread pool from the process's CPU affinity when the backend is created, and JAX offers
no other switch for it (the maintainers' advice in jax-ml/jax#1539 is the affinity mask). On the
2-core benchmark machine one DEM scene runs 1.6x faster on one core than spread over two (the
per-slot kernels are too small to split; see ``benchmarks/README.md``), so the CLI exposes it as
``pembjax --cpus 1 ...``. Nothing here runs at import: it is an explicit, opt-in choice.
"""
from __future__ import annotations

import os
from collections.abc import Iterable


def backend_started() -> bool:
    """True once JAX has created a backend (after which the thread pool size is fixed)."""
    try:
        from jax._src import xla_bridge
        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # pragma: no cover - private API moved
        return False


def limit_cpus(n: int | None = None, cores: Iterable[int] | None = None) -> list[int]:
    """Pin this process to ``n`` of its allowed cores (or to the explicit list ``cores``).

    Must run before JAX's first computation; raises ``RuntimeError`` afterwards (the thread pool is
    already sized) and ``ValueError`` for an ``n`` outside [1, number of allowed cores]. Returns the
    cores now allowed. Linux only (``os.sched_setaffinity``).
    """
    if not hasattr(os, "sched_setaffinity"):
        raise RuntimeError("limit_cpus needs os.sched_setaffinity (Linux)")
    if backend_started():
        raise RuntimeError("limit_cpus must be called before JAX's first computation: XLA's CPU thread "
                           "pool is sized when the backend starts")
    allowed = sorted(os.sched_getaffinity(0))
    if cores is None:
        if n is None or not 1 <= int(n) <= len(allowed):
            raise ValueError(f"cpus must be in [1, {len(allowed)}] (the cores this process may use); got {n!r}")
        cores = allowed[:int(n)]
    cores = [int(c) for c in cores]
    bad = [c for c in cores if c not in allowed]
    if not cores or bad:
        raise ValueError(f"cores must be a non-empty subset of {allowed}; got {cores}")
    os.sched_setaffinity(0, cores)
    return sorted(os.sched_getaffinity(0))


def _accelerator_expected() -> bool:
    """True when JAX will likely run on an accelerator (told by JAX_PLATFORMS, or a GPU/TPU plugin is
    installed), judged without starting JAX."""
    plat = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if plat:
        return any(p and p != "cpu" for p in plat.split(","))
    try:
        from importlib import metadata
        names = {(d.metadata.get("Name") or "").lower() for d in metadata.distributions()}
    except Exception:  # pragma: no cover - broken metadata
        return False
    return any(n.startswith(("jax-cuda", "jax_cuda", "jax-rocm", "jax_rocm", "libtpu")) for n in names)


#: from this many disks on, "auto" leaves a scene on every core (measured on the 2-core benchmark machine,
#: float64, dem.run: 2,657 disks 1.54e7 particle-steps/s on one core against 1.10e7 on two; 25,047 disks
#: 1.16e7 on one core against 1.36e7 on two; the crossover lies between, 10,000 is a round value there)
ALL_CORES_FROM_DISKS = 10_000


def scene_cpus(requested: str | int | None = "auto", n_particles: int | None = None) -> list[int] | None:
    """Apply the thread policy for a process that advances one DEM scene at a time; returns the cores
    it now runs on (None: left as it was).

    requested: an int N (pin to N cores), ``"all"`` (leave the affinity alone: XLA then splits each
    kernel over every core) or ``"auto"`` (the default of the CLI and the benchmarks): on a CPU backend,
    one core for a scene of fewer than :data:`ALL_CORES_FROM_DISKS` disks (``n_particles``, an estimate
    made before JAX starts; unknown counts as small), whose kernels are too small to split, and every core
    for a larger one; nothing when JAX will run on an accelerator. The environment variable
    ``PEMBJAX_CPUS`` (N or "all") overrides "auto". Must run before JAX's first computation
    (:func:`limit_cpus`); once JAX has started, "auto" leaves the process alone.
    """
    if requested is None:
        requested = "auto"
    if requested == "auto":
        env = os.environ.get("PEMBJAX_CPUS", "").strip().lower()
        if env:
            requested = env
    if requested == "all":
        return None
    if requested == "auto":
        if _accelerator_expected() or backend_started() or not hasattr(os, "sched_setaffinity"):
            return None
        if n_particles is not None and n_particles >= ALL_CORES_FROM_DISKS:
            return None
        return limit_cpus(1)
    try:
        n = int(requested)
    except (TypeError, ValueError):
        raise ValueError(f"cpus must be 'auto', 'all' or a number of cores; got {requested!r}") from None
    return limit_cpus(n)


def available_memory() -> int | None:
    """Bytes of memory available to this process now: ``MemAvailable`` of /proc/meminfo (else the
    free pages of ``os.sysconf``), capped by a cgroup v2 ``memory.max`` limit; None when unknown."""
    have = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    have = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if have is None:
        try:
            have = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            used = int(f.read().strip())
        if limit != "max":
            have = min(have, max(int(limit) - used, 0))
    except (OSError, ValueError):
        pass
    return have
