"""The suite's own configuration (tests/conftest.py): GPU memory preallocation off in every worker before
JAX starts, and a bounded ``-n auto`` on GPU machines."""

import os
import subprocess
import sys

import conftest


def test_preallocation_is_off_before_jax_is_imported():
    assert os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"
    assert conftest.PREALLOCATE_SET_BEFORE_JAX


def test_worker_count_for_auto():
    assert conftest.auto_workers(0, 16, environ={}) is None  # CPU only: xdist's one per core
    assert conftest.auto_workers(1, 16, environ={}) == conftest.DEFAULT_GPU_WORKERS
    assert conftest.auto_workers(2, 6, environ={}) == 6  # never more than the cores
    assert conftest.auto_workers(1, 16, environ={"PEMBJAX_TEST_GPU_WORKERS": "2"}) == 2


def test_gpu_detection(tmp_path, monkeypatch):
    for f in ("nvidia0", "nvidia1", "nvidiactl", "nvidia-uvm"):
        (tmp_path / f).touch()
    assert conftest.gpu_count(environ={}, dev=str(tmp_path)) in (0, 2)  # 0 without a jax CUDA plugin
    monkeypatch.setattr(conftest, "_installed", lambda md, name: True)
    assert conftest.gpu_count(environ={}, dev=str(tmp_path)) == 2
    assert conftest.gpu_count(environ={"CUDA_VISIBLE_DEVICES": "1"}, dev=str(tmp_path)) == 1
    assert conftest.gpu_count(environ={"JAX_PLATFORMS": "cpu"}, dev=str(tmp_path)) == 0
    assert conftest.gpu_count(environ={"JAX_PLATFORMS": "cuda,cpu"}, dev=str(tmp_path)) == 2
    assert conftest.gpu_count(environ={}, dev=str(tmp_path / "missing")) == 0


def test_worker_probe():
    """Run by test_auto_on_a_gpu_machine in an xdist worker (a no-op check in the normal suite)."""
    if os.environ.get("PEMBJAX_PROBE") == "1":
        assert os.environ.get("PYTEST_XDIST_WORKER", "").startswith("gw")
        assert os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false" and conftest.PREALLOCATE_SET_BEFORE_JAX


def test_auto_on_a_gpu_machine():
    # end to end through pytest-xdist: '-n auto' with one (pretended) GPU and 1 worker per GPU
    env = dict(os.environ, PEMBJAX_TEST_GPUS="1", PEMBJAX_TEST_GPU_WORKERS="1", PEMBJAX_PROBE="1", JAX_PLATFORMS="cpu")
    env.pop("XLA_PYTHON_CLIENT_PREALLOCATE", None)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-v",
            "-n",
            "auto",
            "-p",
            "no:cacheprovider",
            f"{__file__}::test_worker_probe",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=os.path.dirname(os.path.dirname(__file__)),
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 passed" in r.stdout
    assert "created: 1/1 worker" in r.stdout, r.stdout
