"""Test-suite configuration.

The suite runs in float64: it enables x64 explicitly here (pembjax itself never does so at import;
``tests/test_dem_engine.py`` checks that in a fresh interpreter).

On a GPU machine: every process of the suite (each pytest-xdist worker) turns off JAX's GPU memory
preallocation *before* JAX is imported, so that the workers share the GPU instead of each reserving 75 %
of it, and ``-n auto`` starts at most ``PEMBJAX_TEST_GPU_WORKERS`` (default 4) workers per GPU
(:func:`pytest_xdist_auto_num_workers`; ``PEMBJAX_TEST_GPUS=N`` overrides the GPU detection). On a
CPU-only machine ``-n auto`` stays one worker per core. ``-n N`` on the command line always wins.
"""

import os
import sys

# before anything imports jax (pembjax.runtime does not; jax reads these when its GPU client starts)
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
PREALLOCATE_SET_BEFORE_JAX = "jax" not in sys.modules

DEFAULT_GPU_WORKERS = 4


def gpu_count(environ=os.environ, dev="/dev") -> int:
    """NVIDIA GPUs JAX will use, found without starting JAX (the xdist controller must not grab a GPU).

    0 when JAX is told to use the CPU (``JAX_PLATFORMS`` without cuda/gpu), when no CUDA plugin of jax is
    installed, or when no ``/dev/nvidiaN`` device exists; ``CUDA_VISIBLE_DEVICES`` limits the count.
    """
    import importlib.metadata as md
    import re

    if environ.get("PEMBJAX_TEST_GPUS"):  # explicit override of the detection
        return int(environ["PEMBJAX_TEST_GPUS"])
    platforms = environ.get("JAX_PLATFORMS", "").lower()
    if platforms and not any(p in platforms for p in ("cuda", "gpu")):
        return 0
    plugins = ("jax-cuda12-plugin", "jax-cuda13-plugin", "jax_cuda12_plugin", "jax_cuda13_plugin")
    if not any(_installed(md, p) for p in plugins):
        return 0
    try:
        n = sum(1 for f in os.listdir(dev) if re.fullmatch(r"nvidia\d+", f))
    except OSError:
        return 0
    visible = environ.get("CUDA_VISIBLE_DEVICES")
    if visible is not None:
        n = min(n, len([v for v in visible.split(",") if v.strip() not in ("", "-1")]))
    return n


def _installed(md, name):
    try:
        md.version(name)
        return True
    except md.PackageNotFoundError:
        return False


def auto_workers(n_gpus, n_cpus, environ=os.environ):
    """Worker count for ``-n auto``: None (xdist's default, one per core) without a GPU, else a few per GPU."""
    if n_gpus <= 0:
        return None
    per_gpu = int(environ.get("PEMBJAX_TEST_GPU_WORKERS", DEFAULT_GPU_WORKERS))
    return max(1, min(n_cpus, per_gpu * n_gpus))


def pytest_xdist_auto_num_workers(config):
    """pytest-xdist hook: bound ``-n auto`` on a GPU machine (returning None keeps xdist's default)."""
    return auto_workers(
        gpu_count(), len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    )


# pytest-xdist (``-n auto`` in pyproject.toml) runs one worker per core; each worker is pinned to its
# own core before JAX starts, so XLA gives it a one-thread pool (pembjax.runtime; measured 1.6x faster
# per DEM scene on the 2-core machine than two threads fighting over both cores)
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and hasattr(os, "sched_setaffinity"):
    from pembjax.runtime.cores import limit_cpus

    _allowed = sorted(os.sched_getaffinity(0))
    if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) <= len(_allowed):
        limit_cpus(cores=[_allowed[int(_worker[2:]) % len(_allowed)]])

# XLA's compiled programs: one cache folder per test session (made by the first process, the xdist
# controller, and inherited by its workers and by every CLI subprocess), so the suite never writes into
# the user's ~/.cache and each session starts cold, as CI does; the workers use it too, so a program one
# process compiled is read by the others (PEMBJAX_COMPILE_CACHE=off: every process compiles everything)
if not _worker and "PEMBJAX_COMPILE_CACHE" not in os.environ:
    import tempfile

    os.environ["PEMBJAX_COMPILE_CACHE"] = _SESSION_CACHE = tempfile.mkdtemp(prefix="pembjax-test-xla-")
else:
    _SESSION_CACHE = None

# a worker that dies of a fatal signal: its dump is printed at the end, its test run once more
from crash_rerun import (
    pytest_configure,
    pytest_handlecrashitem,
    pytest_report_teststatus,
    pytest_terminal_summary,
    remove_dumps,
    start_dumps,
)

_CRASH_DIR = start_dumps()

import jax  # noqa: E402

from pembjax.runtime.compile_cache import enable_compile_cache  # noqa: E402

jax.config.update("jax_enable_x64", True)
enable_compile_cache()
os.environ.setdefault("PEMBJAX_CI_SMALL", "1")

# Hypothesis property tests (tests/test_properties.py, tests/test_store_properties.py): "ci", the
# default, is derandomized (the same examples on every run, 100 per test); PEMBJAX_HYPOTHESIS=deep
# draws many random examples (minutes). Neither writes an example database into the checkout.
try:
    from hypothesis import HealthCheck, settings as _hyp_settings
except ImportError:  # the test extra brings it; without it the property tests fail at import, not here
    pass
else:
    _hyp_settings.register_profile(
        "ci",
        derandomize=True,
        max_examples=100,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    _hyp_settings.register_profile(
        "deep",
        max_examples=2000,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    _hyp_settings.load_profile("deep" if os.environ.get("PEMBJAX_HYPOTHESIS", "").lower() == "deep" else "ci")


def pytest_unconfigure(config):
    """The session's compile cache and crash-dump folder go with the session (the process that made them
    removes them)."""
    if _SESSION_CACHE:
        import shutil

        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)
    remove_dumps(_CRASH_DIR)
