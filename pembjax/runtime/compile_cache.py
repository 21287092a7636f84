"""XLA's compiled programs kept between processes: JAX's persistent compilation cache, where it lives
for pembjax (``PEMBJAX_COMPILE_CACHE``), its pruning and its switch-on for a command and its workers."""

from __future__ import annotations

import os
import sys

#: the compile cache is pruned to this size when a process enables it (oldest entries first)
COMPILE_CACHE_MAX_BYTES = 1 << 30
#: programs that compile faster than this are not stored (JAX's own default)
COMPILE_CACHE_MIN_SECONDS = 1.0


def compile_cache_dir() -> str | None:
    """The folder of JAX's persistent compilation cache for pembjax's commands, or None (off).

    ``PEMBJAX_COMPILE_CACHE``: a folder, or ``off`` / ``0`` / ``no`` / ``false`` for none; unset: JAX's
    own ``JAX_COMPILATION_CACHE_DIR`` when the user set it, else ``$XDG_CACHE_HOME/pembjax/xla`` (default
    ``~/.cache/pembjax/xla``)."""
    env = os.environ.get("PEMBJAX_COMPILE_CACHE", "").strip()
    if env.lower() in ("off", "0", "no", "false"):
        return None
    if env:
        return os.path.abspath(os.path.expanduser(env))
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "pembjax", "xla")


def prune_compile_cache(folder: str, max_bytes: int = COMPILE_CACHE_MAX_BYTES) -> int:
    """Delete the least recently written entries of ``folder`` until it holds at most ``max_bytes``;
    returns the bytes removed. (JAX bounds its cache only with the optional ``filelock`` package; a
    process that reads an entry removed meanwhile warns and compiles the program again.)"""
    try:
        entries = sorted(((e.stat(), e.path) for e in os.scandir(folder) if e.is_file()), key=lambda sp: sp[0].st_mtime)
    except OSError:
        return 0
    excess = sum(st.st_size for st, _ in entries) - max_bytes
    removed = 0
    for st, path in entries:
        if removed >= excess:
            break
        try:
            os.remove(path)
            removed += st.st_size
        except OSError:
            pass
    return removed


def enable_compile_cache(folder: str | None = None) -> str | None:
    """Keep XLA's compiled programs in ``folder`` (default :func:`compile_cache_dir`; None there: off)
    for this process and the worker processes it starts, so that a command run again -- a rerun, a
    resume after an interruption, the next evaluation of a calibration in a fresh process -- skips the
    compilation of every program it has compiled before (5-15 s each for a DEM scene's step on the
    2-core benchmark machine; benchmarks/dem_throughput.md). Only programs that took at least
    :data:`COMPILE_CACHE_MIN_SECONDS` to compile are kept; the folder is pruned to
    :data:`COMPILE_CACHE_MAX_BYTES`. The numbers do not change: a cached program is the same compiled
    program (JAX keys it by the program, the jax/jaxlib versions, the XLA flags and the device).
    Sets JAX's options through the environment (inherited by spawned workers) and, when JAX is already
    imported, through ``jax.config``. Returns the folder, or None when off or when it cannot be created."""
    folder = compile_cache_dir() if folder is None else folder
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None
    prune_compile_cache(folder)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", str(COMPILE_CACHE_MIN_SECONDS))
    if "jax" in sys.modules:
        import jax

        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update(
            "jax_persistent_cache_min_compile_time_secs",
            float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
        )
    return folder
