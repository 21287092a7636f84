"""Which CPU cores a process runs on: pinning, the per-user registry of claimed cores, the thread
policy of ``--cpus``.

:func:`limit_cpus` restricts the process to a set of CPU cores. XLA's CPU runtime sizes its
intra-op thread pool from the process's CPU affinity when the backend is created, and JAX offers
no other switch for it (the maintainers' advice in jax-ml/jax#1539 is the affinity mask). On the
2-core benchmark machine one DEM scene runs 1.6x faster on one core than spread over two (the
per-slot kernels are too small to split; see ``benchmarks/dem_throughput.md``, "The thread policy"), so
the CLI exposes it as ``pembjax --cpus 1 ...``. Nothing here runs at import: it is an explicit, opt-in choice.

Which core a process pinned by ``--cpus auto`` (:func:`scene_cpus`) takes is decided by a registry of
claims shared by this user's pembjax processes, so that two runs started side by side do not share one
core while another is idle. The registry is a per-user folder (:func:`core_registry`: ``PEMBJAX_CORE_REGISTRY``,
by default ``<tempdir>/pembjax-cores-<uid>``) with one lock file per claim, ``core<C>.<slot>.lock``, held with
``fcntl.flock`` for the life of the process: the descriptor stays open in ``_CLAIMS``, so the kernel releases
the claim when the process ends, however it ends (SIGKILL included); a left-over file that nobody holds
locked is a free slot. :func:`claim_core` counts the live claims of each allowed core and takes the core with
the fewest (ties: the lowest-numbered), i.e. a core that no other live pembjax process holds when there is
one, else the least loaded by that count -- a count of pembjax processes, not the CPU time of /proc/stat, so
other programs' load is not seen. Counting and taking happen under the folder's ``registry.lock``, so two
processes started at the same instant do not both take the same free core. Workers of
:mod:`pembjax.parallel`, pinned to explicit cores, claim those cores too (:func:`claim_cores`), so that a later
"auto" process avoids them. Explicit pins (``limit_cpus(n)``, ``--cpus N``) neither read nor write the
registry. A child made by ``fork`` without ``exec`` shares its parent's claims until it ends. Linux only.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable

#: claims this process holds: (core, descriptor of its locked file), kept open until the process ends
_CLAIMS: list[tuple[int, int]] = []
#: slots per core tried before giving up on the registry (one per live process on that core)
_MAX_SLOTS = 4096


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
        raise RuntimeError(
            "limit_cpus must be called before JAX's first computation: XLA's CPU thread "
            "pool is sized when the backend starts"
        )
    allowed = sorted(os.sched_getaffinity(0))
    if cores is None:
        if n is None or not 1 <= int(n) <= len(allowed):
            raise ValueError(f"cpus must be in [1, {len(allowed)}] (the cores this process may use); got {n!r}")
        cores = allowed[: int(n)]
    cores = [int(c) for c in cores]
    bad = [c for c in cores if c not in allowed]
    if not cores or bad:
        raise ValueError(f"cores must be a non-empty subset of {allowed}; got {cores}")
    os.sched_setaffinity(0, cores)
    return sorted(os.sched_getaffinity(0))


def core_registry() -> str | None:
    """The folder of the claims of :func:`claim_core`: ``PEMBJAX_CORE_REGISTRY`` ("off": no registry), else
    ``<tempfile.gettempdir()>/pembjax-cores-<uid>`` (made with mode 0700). None when there is none: off,
    not creatable, or owned by another user (then nothing is claimed). Processes see each other's claims
    only when they use the same folder (same user, same TMPDIR)."""
    d = os.environ.get("PEMBJAX_CORE_REGISTRY", "").strip()
    if d.lower() == "off":
        return None
    if not d:
        d = os.path.join(tempfile.gettempdir(), f"pembjax-cores-{os.getuid()}")
    try:
        os.makedirs(d, mode=0o700, exist_ok=True)
        if os.stat(d).st_uid != os.getuid():
            return None
    except OSError:
        return None
    return d


def _lock(path: str) -> int | None:
    """The descriptor of ``path`` locked exclusively by this process, or None (held elsewhere, or no access)."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


class _Serialised:
    """Holds ``<folder>/registry.lock`` while one process counts and takes claims, so that two processes
    started together cannot both count a core as free and both take it. Waits at most ``wait`` seconds
    (a holder stopped mid-claim), then goes on without it."""

    def __init__(self, folder: str, wait: float = 5.0):
        self.path, self.wait, self.fd = os.path.join(folder, "registry.lock"), wait, None

    def __enter__(self):
        import time

        end = time.monotonic() + self.wait
        while self.fd is None and time.monotonic() < end:
            self.fd = _lock(self.path)
            if self.fd is None:
                time.sleep(0.005)
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor releases the lock
            self.fd = None


def _live_claims(folder: str, core: int) -> int:
    """How many slot files of ``core`` are locked by live processes (probed with a non-blocking lock)."""
    prefix = f"core{core}."
    held = 0
    try:
        names = [f for f in os.listdir(folder) if f.startswith(prefix) and f.endswith(".lock")]
    except OSError:
        return 0
    for name in names:
        fd = _lock(os.path.join(folder, name))
        if fd is None:
            held += 1
        else:
            os.close(fd)  # nobody held it: a free slot
    return held


def _take_slot(folder: str, core: int) -> bool:
    """Claim the lowest free slot of ``core`` for the life of this process; False if none could be taken."""
    for slot in range(_MAX_SLOTS):
        fd = _lock(os.path.join(folder, f"core{core}.{slot}.lock"))
        if fd is not None:
            try:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())  # who holds it, for a person reading the folder
            except OSError:
                pass
            _CLAIMS.append((core, fd))
            return True
    return False


def claim_core(cores: Iterable[int] | None = None) -> int:
    """Pick one of ``cores`` (default: the allowed ones) for this process and claim it in the registry.

    Returns a core this process already claimed if there is one among ``cores``; else the core with the
    fewest claims held by live processes (:func:`core_registry`; 0 when no other pembjax process holds it),
    the lowest-numbered among equals, claimed until this process ends. Without a registry: the first core.
    Does not pin anything (:func:`limit_cpus` does).
    """
    cores = sorted(int(c) for c in (os.sched_getaffinity(0) if cores is None else cores))
    if not cores:
        raise ValueError("claim_core needs at least one core")
    for c, _ in _CLAIMS:
        if c in cores:
            return c
    folder = core_registry()
    if folder is None:
        return cores[0]
    with _Serialised(folder):
        counts = {c: _live_claims(folder, c) for c in cores}
        best = min(cores, key=lambda c: (counts[c], c))
        _take_slot(folder, best)
    return best


def claim_cores(cores: Iterable[int]) -> list[int]:
    """Claim each of ``cores`` in the registry (one slot each, for the life of this process) without choosing
    or pinning: what a worker pinned to explicit cores does so that "auto" processes avoid them. Best
    effort (no registry: nothing claimed); returns the cores claimed now or before."""
    folder = core_registry()
    got = [c for c in sorted(int(c) for c in cores) if any(c == held for held, _ in _CLAIMS)]
    if folder is not None:
        with _Serialised(folder):
            got += [c for c in sorted(int(c) for c in cores) if c not in got and _take_slot(folder, c)]
    return sorted(got)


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


#: from this many disks on, "auto" leaves a scene on every core. Measured (float64, dem.run, 2-core VMs):
#: on an Intel Xeon (15 Dec 2026) 2,657 disks 1.54e7 particle-steps/s on one core against 1.10e7 on two and
#: 25,047 disks 1.17e7 against 1.37e7; on an AMD EPYC (24 Dec 2026) 25,047 disks 2.51-2.64e7 on one core
#: against 1.66-2.67e7 on two (five pairs of runs: 0.64-1.02 of one core) and 100,188 disks 1.49e7 against
#: 1.78-2.08e7. The crossover lies between 2,657 and 25,047 disks on the first machine, between 25,047 and
#: 100,188 on the second; 50,000 costs the first machine at most its 15 % at 25,047 disks, where the former
#: 10,000 cost the second up to 36 %
ALL_CORES_FROM_DISKS = 50_000


def scene_cpus(requested: str | int | None = "auto", n_particles: int | None = None) -> list[int] | None:
    """Apply the thread policy for a process that advances one DEM scene at a time; returns the cores
    it now runs on (None: left as it was).

    requested: an int N (pin to N cores), ``"all"`` (leave the affinity alone: XLA then splits each
    kernel over every core) or ``"auto"`` (the default of the CLI and the benchmarks): on a CPU backend,
    one core for a scene of fewer than :data:`ALL_CORES_FROM_DISKS` disks (``n_particles``, an estimate
    made before JAX starts; unknown counts as small), whose kernels are too small to split, and every core
    for a larger one; nothing when JAX will run on an accelerator. The one core is :func:`claim_core`'s:
    of the allowed cores, one that no other live pembjax process of this user has claimed (the
    lowest-numbered such), else the one with the fewest claims; it stays claimed until the process ends
    (``PEMBJAX_CORE_REGISTRY=off``: always the first allowed core, as before the registry). The environment
    variable ``PEMBJAX_CPUS`` (N or "all") overrides "auto". An int N pins to the first N allowed cores
    and claims nothing (:func:`limit_cpus`). Must run before JAX's first computation; once JAX has started,
    "auto" leaves the process alone.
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
        return limit_cpus(cores=[claim_core()])
    try:
        n = int(requested)
    except (TypeError, ValueError):
        raise ValueError(f"cpus must be 'auto', 'all' or a number of cores; got {requested!r}") from None
    return limit_cpus(n)
