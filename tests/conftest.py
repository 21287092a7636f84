"""Test-suite configuration.

The suite runs in float64: it enables x64 explicitly here (pembjax itself never does so at import;
``tests/test_precision.py`` checks that in a fresh interpreter).
"""
import os

# pytest-xdist (``-n auto`` in pyproject.toml) runs one worker per core; each worker is pinned to its
# own core before JAX starts, so XLA gives it a one-thread pool (pembjax.runtime; measured 1.6x faster
# per DEM scene on the 2-core machine than two threads fighting over both cores)
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and hasattr(os, "sched_setaffinity"):
    from pembjax.runtime import limit_cpus
    _allowed = sorted(os.sched_getaffinity(0))
    if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) <= len(_allowed):
        limit_cpus(cores=[_allowed[int(_worker[2:]) % len(_allowed)]])

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
os.environ.setdefault("PEMBJAX_CI_SMALL", "1")
