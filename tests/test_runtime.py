"""pembjax.runtime.limit_cpus: opt-in CPU pinning, checked in fresh interpreters."""
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")


def _run(code):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_limit_cpus_pins_before_jax_starts_and_refuses_after():
    code = (
        "import os, pembjax.runtime as r\n"
        "allowed = sorted(os.sched_getaffinity(0))\n"
        "assert r.limit_cpus(1) == allowed[:1]\n"
        "assert sorted(os.sched_getaffinity(0)) == allowed[:1]\n"
        "import jax.numpy as jnp; jnp.ones(3).sum().block_until_ready()\n"
        "assert r.backend_started()\n"
        "try:\n    r.limit_cpus(1)\nexcept RuntimeError as e:\n    print('refused:', e)\n"
    )
    out = _run(code)
    assert out.returncode == 0, out.stderr
    assert "refused: limit_cpus must be called before" in out.stdout


def test_limit_cpus_rejects_out_of_range():
    n = len(os.sched_getaffinity(0))
    out = _run(f"import pembjax.runtime as r\nr.limit_cpus({n + 1})")
    assert out.returncode != 0 and f"cpus must be in [1, {n}]" in out.stderr
    out = _run("import pembjax.runtime as r\nr.limit_cpus(0)")
    assert out.returncode != 0 and "cpus must be in" in out.stderr


def test_cli_cpus_option():
    out = subprocess.run([sys.executable, "-m", "pembjax", "--cpus", "0", "demo"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 2 and "--cpus: cpus must be in" in out.stderr
