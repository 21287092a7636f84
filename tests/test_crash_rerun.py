"""tests/crash_rerun.py: a test whose pytest-xdist worker dies of a fatal signal runs once more (and only
once), and the worker's faulthandler dump appears in the run's summary. Checked on a toy suite in a
subprocess with two workers and ``--dist loadfile``, as the real suite runs."""

import os
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).parent

TOY = """
import ctypes, os, pathlib

def test_before():
    pass

def test_crash_once():
    mark = pathlib.Path(os.environ["TOY_MARK"])
    if not mark.exists():
        mark.write_text("crashed")
        os.abort()

def test_fails_by_assertion():
    assert os.environ.get("TOY_ASSERT") is None, "an ordinary failure stays a failure"

def test_crash_always():
    if os.environ.get("TOY_ALWAYS"):
        ctypes.string_at(0)          # a segmentation fault, every time

def test_after():
    pass
"""

CONFTEST = """
from crash_rerun import (pytest_configure, pytest_handlecrashitem, pytest_report_teststatus,  # noqa
                         pytest_terminal_summary, remove_dumps, start_dumps)
_D = start_dumps()

def pytest_unconfigure(config):
    remove_dumps(_D)
"""


def _run(tmp_path, **env_extra):
    (tmp_path / "test_toy.py").write_text(TOY)
    (tmp_path / "conftest.py").write_text(CONFTEST)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}  # a fresh controller
    env.update(PYTHONPATH=str(HERE), TOY_MARK=str(tmp_path / "mark"), **env_extra)
    env.pop("PEMBJAX_TEST_CRASH_DIR", None)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-ra",
            "-n",
            "2",
            "--dist",
            "loadfile",
            "-p",
            "no:cacheprovider",
            "--max-worker-restart",
            "3",
            str(tmp_path),
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_a_crash_once_is_rerun_and_its_dump_shown(tmp_path):
    out = _run(tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    last = out.stdout.strip().splitlines()[-1]
    assert "5 passed" in last and "1 rerun" in last, last
    assert "test_toy.py::test_crash_once: crashed its worker 1 time(s); run again" in out.stdout
    summary = out.stdout[out.stdout.index("crashed pytest-xdist workers") :]
    assert "Fatal Python error: Aborted" in summary
    assert summary.index("Current thread") < summary.index("Thread 0x")  # the crashing thread first
    assert "in test_crash_once" in summary and "Extension modules" not in summary


def test_a_repeated_crash_and_an_assertion_still_fail(tmp_path):
    out = _run(tmp_path, TOY_ALWAYS="1", TOY_ASSERT="1")
    assert out.returncode == 1, out.stdout + out.stderr
    assert "FAILED" in out.stdout and "crashed while running 'test_toy.py::test_crash_always'" in out.stdout
    assert "FAILED test_toy.py::test_fails_by_assertion" in out.stdout
    assert "Fatal Python error: Segmentation fault" in out.stdout


def test_no_crash_no_section(tmp_path):
    (tmp_path / "mark").write_text("already crashed")  # test_crash_once passes at once
    out = _run(tmp_path)
    assert out.returncode == 0 and "crashed pytest-xdist workers" not in out.stdout, out.stdout
    assert "rerun" not in out.stdout.strip().splitlines()[-1]
