"""A test whose pytest-xdist worker dies of a fatal signal is run once more, and the dump is shown.

Why: twice in four CI runs (stops 27 and 30) a worker died of a fatal signal in XLA's native code
(faulthandler's dump, "node down: Not properly terminated") in a test whose code had not changed --
``test_arching_sweep.py::test_fig13_sweep...``, then ``test_dem_lammps.py::test_scene_is_a_loaded...``
-- and both tests passed when xdist ran them again in the same session. Neither crash could be
reproduced here. So:

- **the dump is kept**: each worker's ``faulthandler`` writes into its own file of a session folder,
  and the controller prints every non-empty dump at the end of the run (terminal summary), where CI's
  tail shows it, instead of an unreadable interleaving on stderr;
- **a crashed test is run again, once**: with ``--dist loadfile`` (the suite's setting) xdist already
  puts the crashed test and the rest of its file back in the queue for the replacement worker; this
  plugin reports the crash as ``rerun`` (``R``) instead of ``failed``, so the test's second run decides.
  A test that crashes twice fails, and so does every crash after :data:`MAX_CRASH_RERUNS` in one session:
  a real, repeatable crash stays red. Under a scheduler that does not re-queue the crashed test and has
  no ``mark_test_pending``, the crash stays a failure.

The summary line counts the reruns (``1 rerun``), ``-ra`` lists them with the worker's name, and the
dump follows. Nothing here changes a test that fails by assertion or error: only worker crashes.
"""

from __future__ import annotations

import faulthandler
import os

import pytest

#: crashes that are rerun in one session at most; the next ones fail
MAX_CRASH_RERUNS = 3
#: the session folder of the workers' dumps (made by the controller, inherited by the workers)
DUMP_DIR_ENV = "PEMBJAX_TEST_CRASH_DIR"

_crashed: dict[str, int] = {}  # crashes per test
_rerun: set[str] = set()  # the tests whose (first) crash was turned into a rerun
_dump_file = None


def _worker_id() -> str:
    return os.environ.get("PYTEST_XDIST_WORKER", "")


def start_dumps() -> str | None:
    """Controller: make this session's dump folder and hand it to the workers (environment); returns it.
    A worker (or a process a test starts inside a worker) makes none."""
    if _worker_id():
        return None
    import tempfile

    folder = tempfile.mkdtemp(prefix="pembjax-test-crash-")
    os.environ[DUMP_DIR_ENV] = folder
    return folder


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    """Worker: faulthandler writes into this worker's own file (after pytest's faulthandler plugin set
    it to stderr, hence trylast)."""
    global _dump_file
    folder = os.environ.get(DUMP_DIR_ENV)
    if not _worker_id() or not folder or not os.path.isdir(folder):
        return
    _dump_file = open(os.path.join(folder, f"{_worker_id()}-{os.getpid()}.txt"), "w")
    faulthandler.enable(file=_dump_file, all_threads=True)


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem, report, sched):
    """Controller (xdist hook): a first crash of ``crashitem`` becomes a ``rerun`` when the scheduler
    runs the test again."""
    from xdist.scheduler.loadscope import LoadScopeScheduling

    n = _crashed.get(crashitem, 0) + 1
    _crashed[crashitem] = n
    if n > 1 or sum(_crashed.values()) > MAX_CRASH_RERUNS:
        return
    if not isinstance(sched, LoadScopeScheduling):  # LoadScope's remove_node already re-queued the unit
        try:
            sched.mark_test_pending(crashitem)
        except (AttributeError, NotImplementedError):
            return
    report.outcome = "rerun"
    _rerun.add(crashitem)


def pytest_report_teststatus(report, config):
    if report.outcome == "rerun":
        return "rerun", "R", ("RERUN", {"yellow": True})
    return None


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Controller: every worker's fatal-signal dump of this session, and which tests were rerun."""
    folder = os.environ.get(DUMP_DIR_ENV)
    if _worker_id() or not folder or not os.path.isdir(folder):
        return
    dumps = []
    for name in sorted(os.listdir(folder)):
        try:
            with open(os.path.join(folder, name), errors="replace") as f:
                text = f.read()
        except OSError:
            continue
        if text.strip():
            dumps.append((name, text))
    if not dumps and not _crashed:
        return
    tr = terminalreporter
    tr.write_sep("=", "crashed pytest-xdist workers")
    for nodeid, n in _crashed.items():
        tr.write_line(f"{nodeid}: crashed its worker {n} time(s)" + ("; run again" if nodeid in _rerun else ""))
    for name, text in dumps:
        tr.write_line(f"--- faulthandler dump of worker {name.rsplit('.', 1)[0]} (current thread first):")
        for line in _current_thread_first(text):
            tr.write_line(line)


def _current_thread_first(text: str, current_lines: int = 30, other_lines: int = 6) -> list[str]:
    """A faulthandler dump reordered for a reader who sees only part of it: the error line, the
    crashing thread's newest ``current_lines`` frames (the test's and JAX's; pytest's own follow), then
    the newest ``other_lines`` frames of each other thread."""
    blocks = [b.splitlines() for b in text.strip().split("\n\n") if b.strip()]
    blocks = [b for b in blocks if not b[0].startswith("Extension modules:")]
    head = [b for b in blocks if b[0].startswith("Fatal Python error")]
    current = [b for b in blocks if b[0].startswith("Current thread")]
    others = [b for b in blocks if b not in head and b not in current]

    def cut(b, n):
        return b[: 1 + n] + (["  ..."] if len(b) > 1 + n else [])

    current = [cut(b, current_lines) for b in current]
    others = [cut(b, other_lines) for b in others]
    return [line for b in head + current + others for line in b]


def remove_dumps(folder: str | None) -> None:
    """Controller, at the session's end: the dump folder goes (its dumps were printed)."""
    if folder and not _worker_id():
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
