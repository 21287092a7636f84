"""pembjax.runtime.cores.limit_cpus: opt-in CPU pinning, checked in fresh interpreters."""

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")


def _run(code):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_limit_cpus_pins_before_jax_starts_and_refuses_after():
    code = (
        "import os, pembjax.runtime.cores as r\n"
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
    out = _run(f"import pembjax.runtime.cores as r\nr.limit_cpus({n + 1})")
    assert out.returncode != 0 and f"cpus must be in [1, {n}]" in out.stderr
    out = _run("import pembjax.runtime.cores as r\nr.limit_cpus(0)")
    assert out.returncode != 0 and "cpus must be in" in out.stderr


def test_cli_cpus_option():
    out = subprocess.run(
        [sys.executable, "-m", "pembjax", "--cpus", "0", "demo"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2 and "--cpus: cpus must be in" in out.stderr


def _env(tmp_path):
    """The environment of the children: no PEMBJAX_CPUS / JAX_PLATFORMS, a core registry of their own (so
    that pembjax processes running meanwhile on this machine do not move "auto" off the first core)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PEMBJAX_CPUS", "JAX_PLATFORMS")}
    return {**env, "PEMBJAX_CORE_REGISTRY": str(tmp_path / "cores")}


def test_scene_cpus_policy_in_fresh_interpreters(tmp_path):
    allowed = sorted(os.sched_getaffinity(0))
    code = "import os, pembjax.runtime.cores as r\nprint(r.scene_cpus({arg!r}), sorted(os.sched_getaffinity(0)))\n"
    env = _env(tmp_path)

    def run(arg, **extra):
        return subprocess.run(
            [sys.executable, "-c", code.format(arg=arg)],
            capture_output=True,
            text=True,
            timeout=120,
            env={**env, **extra},
        )

    out = run("auto")  # one core on a CPU backend
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("] ")[-1].strip() == str(allowed[:1])
    out = run("all")  # left alone
    assert out.stdout.strip() == f"None {allowed}"
    out = run("auto", PEMBJAX_CPUS="all")  # the environment overrides auto
    assert out.stdout.strip() == f"None {allowed}"
    out = run("auto", JAX_PLATFORMS="cuda")  # an accelerator: nothing pinned
    assert out.stdout.strip() == f"None {allowed}"
    out = run("abc")
    assert out.returncode != 0 and "cpus must be 'auto', 'all' or a number" in out.stderr
    # a large scene keeps every core under "auto", a small one (or an unknown size) gets one
    big = (
        "import os, pembjax.runtime.cores as r\n"
        "print(r.scene_cpus('auto', n_particles=r.ALL_CORES_FROM_DISKS), sorted(os.sched_getaffinity(0)))\n"
    )
    out = subprocess.run([sys.executable, "-c", big], capture_output=True, text=True, timeout=120, env=env)
    assert out.stdout.strip() == f"None {allowed}", out.stderr


def test_cli_auto_policy_pins_scene_commands_only(tmp_path):
    """`pembjax demo` (one scene) runs on one core by default; `pembjax arching` (no DEM) is left alone."""
    allowed = sorted(os.sched_getaffinity(0))
    code = (
        "import os, sys, pembjax.cli as c\n"
        "import pembjax.scenes.demo as d\n"
        "d.cmd_demo = lambda a: print('cores', sorted(os.sched_getaffinity(0))) or 0\n"
        "import pembjax.arching.cli as ac\n"
        "ac.cmd_arching = lambda a: print('cores', sorted(os.sched_getaffinity(0))) or 0\n"
        "sys.exit(c.main(sys.argv[1:]))\n"
    )
    env = _env(tmp_path)
    out = subprocess.run([sys.executable, "-c", code, "demo"], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert f"cores {allowed[:1]}" in out.stdout
    out = subprocess.run(
        [sys.executable, "-c", code, "--cpus", "all", "demo"], capture_output=True, text=True, timeout=120, env=env
    )
    assert f"cores {allowed}" in out.stdout
    out = subprocess.run(
        [sys.executable, "-c", code, "demo", "--n", "60000"], capture_output=True, text=True, timeout=120, env=env
    )  # a large scene: every core
    assert f"cores {allowed}" in out.stdout, out.stderr
    out = subprocess.run(
        [sys.executable, "-c", code, "arching", "--s", "2", "--b", "0.5", "--h", "3"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )  # no DEM: left alone
    assert f"cores {allowed}" in out.stdout, out.stderr
