"""The grid's execution layer (pembjax.parallel): local process pool and dask.distributed.

Tiny DEM cases (the 60 mm cell of tests/test_trapdoor_resume.py, h = 40 and 30 mm) run through the CLI in
subprocesses: ``--jobs 1`` is the reference; ``--jobs 2`` and a dask LocalCluster of 2 worker processes
must give byte-identical grid files (the wall-time column aside). On the dask cluster the test kills the
worker running one case (``client.run(os._exit)``) after that case's first lowering checkpoint is on disk:
dask reruns the task on a live worker, which resumes from the checkpoint, and the result is bit-for-bit
the uninterrupted one. The subprocesses widen their CPU affinity to the machine's cores (pytest-xdist pins
its workers to one core each) and share a JAX persistent compilation cache.
"""

import csv
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from dem_helpers import WIDEN, machine_cores, subprocess_env

from pembjax import parallel
from pembjax.scenes import trapdoor as T

CASES = [
    "--s",
    "0.06",
    "--h",
    "0.04,0.03",
    "--b",
    "0.02",
    "--delta",
    "0.001",
    "--inertial-number",
    "1e-3",
    "--records",
    "4",
    "--stages",
    "2",
    "--sample",
    "radius_expansion",
    "--sample-options",
    '{"stages": 6, "steps_per_stage": 400}',
    "--checkpoint-every",
    "1",
]
NAMES = [T.case_name(0.06, 0.02, h) for h in (0.04, 0.03)]


PEMBJAX = [
    sys.executable,
    "-c",
    WIDEN + "import runpy\nrunpy.run_module('pembjax.cli', run_name='__main__', alter_sys=True)\n",
]


needs_2_cores = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(machine_cores()) < 2, reason="needs 2 cores (Linux affinity)"
)
needs_dask = pytest.mark.skipif(not parallel.dask_available(), reason="needs dask.distributed (pembjax[cluster])")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    return subprocess_env(tmp_path_factory.mktemp("jax_cache"))


def _grid(out, env, *extra, check=True):
    cmd = [*PEMBJAX, "trapdoor-grid", *CASES, "--no-plots", "--out", str(out), *extra]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    if check:
        assert p.returncode == 0, p.stderr[-3000:]
    return p


@pytest.fixture(scope="module")
def reference(tmp_path_factory, env):
    """The two cases run one after the other in one process (--jobs 1)."""
    out = tmp_path_factory.mktemp("jobs1")
    p = _grid(out, env, "--jobs", "1", "--json")
    return out, json.loads(p.stdout)


def _without_wall_times(out):
    """The grid files of ``out`` with the (run-dependent) wall times taken out."""
    with open(out / "trapdoor_grid.csv", "rb") as f:
        efficacy_csv = f.read()
    with open(out / "trapdoor_grid_table.csv") as f:
        rows = list(csv.reader(f))
    col = rows[0].index("wall_time_s")
    table = [r[:col] + r[col + 1 :] for r in rows]
    with open(out / "trapdoor_grid.json") as f:
        cases = json.load(f)
    for c in cases:
        assert c.pop("wall_time_s")["total"] > 0
        c.pop("resumed")
    return efficacy_csv, table, cases


def _assert_same_results(out, ref_out):
    a, b = _without_wall_times(out), _without_wall_times(ref_out)
    assert a[0] == b[0]  # trapdoor_grid.csv byte for byte
    assert a[1] == b[1] and len(a[1]) == 3  # the table, every column but the wall time
    assert a[2] == b[2]  # every case summary
    for name in NAMES:
        with np.load(out / "cases" / name / "result.npz") as x, np.load(ref_out / "cases" / name / "result.npz") as y:
            assert sorted(x.files) == sorted(y.files) and "positions_end" in x.files
            for k in x.files:
                assert np.array_equal(x[k], y[k], equal_nan=True), (name, k)


# ------------------------------------------------------------------ the execution layer alone


class _Recorder(parallel.InProcess):
    """In-process backend that claims several workers, to see the submission order."""

    workers = 3

    def __init__(self):
        self.names = []

    def submit(self, fn, *args, name=None, priority=0):
        self.names.append((name, priority))
        return super().submit(fn, *args)


def _fail_on_b(x):
    if x == "b":
        raise RuntimeError("case b breaks")
    return x.upper()


def test_run_orders_costliest_first_and_reports_failures():
    tasks = [parallel.Task(n, _fail_on_b, (n,), cost=c) for n, c in (("a", 1.0), ("b", 5.0), ("c", 3.0), ("d", 3.0))]
    rec = _Recorder()
    got = list(parallel.run(rec, tasks))
    assert [n for n, _ in rec.names] == ["b", "c", "d", "a"]  # costliest first, ties in list order
    assert [p for _, p in rec.names] == [4, 3, 2, 1]  # dask priorities: higher runs first
    res = {t.name: (v, e) for t, v, e in got}
    assert res["a"] == ("A", None) and res["c"] == ("C", None) and res["d"] == ("D", None)
    assert isinstance(res["b"][1], RuntimeError) and res["b"][0] is None  # reported; the others went on
    # one worker keeps the list's order
    assert [t.name for t, _, _ in parallel.run(parallel.InProcess(), tasks)] == ["a", "b", "c", "d"]


def test_core_sets_and_backend_choice():
    assert parallel.core_sets(2, [0, 1, 2, 3, 4]) == [[0, 1], [2, 3]]
    assert parallel.core_sets(1, [3, 1]) == [[1, 3]]
    for bad in (0, 3):
        with pytest.raises(ValueError, match=r"jobs must be in \[1, 2\]"):
            parallel.core_sets(bad, [0, 1])
    assert isinstance(parallel.open_backend(jobs=1), parallel.InProcess)
    with pytest.raises(ValueError, match="at most one"):
        parallel.open_backend(jobs=1, dask_local=1)


_POOL_CHECK = r"""
import json, os, sys
import pembjax
pembjax.enable_x64(True)
from pembjax import parallel
from pembjax.runtime.cores import backend_started

def probe(barrier):
    barrier.wait(timeout=900)          # both tasks run at the same time, so on two workers (hang guard)
    from pembjax.precision import x64_enabled
    return dict(pid=os.getpid(), cores=sorted(os.sched_getaffinity(0)), x64=x64_enabled())

if __name__ == "__main__":
    import multiprocessing
    barrier = multiprocessing.get_context("spawn").Manager().Barrier(2)
    with parallel.open_backend(jobs=2) as b:
        got = [v for _, v, e in parallel.run(b, [parallel.Task(str(i), probe, (barrier,)) for i in range(2)])]
        print(json.dumps(dict(kind=b.kind, sets=b.sets, got=got)))
"""


@needs_2_cores
def test_pool_workers_are_pinned_to_their_own_cores(tmp_path):
    script = tmp_path / "pool_check.py"
    script.write_text(WIDEN + _POOL_CHECK)
    p = subprocess.run(
        [sys.executable, str(script)],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout)
    k = len(machine_cores()) // 2
    assert r["kind"] == "local-pool" and all(len(s) == k for s in r["sets"])
    assert len({g["pid"] for g in r["got"]}) == 2
    assert sorted(g["cores"] for g in r["got"]) == sorted(r["sets"])  # each worker on its own set
    assert all(g["x64"] for g in r["got"])  # the parent's precision


_ORPHAN_CHECK = """
import os, sys, time
from pembjax import parallel
if __name__ == "__main__":
    pool = parallel.LocalPool(1)
    pid = pool.submit(os.getpid).result(timeout=120)
    pool.submit(time.sleep, 600)                   # the worker is busy, as in a long case
    print(pid, flush=True)
    time.sleep(600)
"""


def _alive(pid):
    """True while ``pid`` exists and is not a zombie (a reaper may be slow to collect it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_pool_workers_end_when_their_parent_is_killed(tmp_path):
    """SIGKILL to the parent alone (no cleanup runs in it): its busy pool worker ends too, instead of
    running its case to the end on a core that a new run would take."""
    script = tmp_path / "orphan_check.py"
    script.write_text(_ORPHAN_CHECK)
    parent = subprocess.Popen(
        [sys.executable, str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    worker = None
    try:
        line = parent.stdout.readline()
        assert line.strip(), parent.stderr.read()[-3000:]
        worker = int(line)
        assert _alive(worker)
        parent.kill()
        parent.wait(timeout=60)
        deadline = time.monotonic() + 60  # a bound on the wait, not a measurement
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), f"worker {worker} outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if worker is not None and _alive(worker):
            os.kill(worker, 9)
        parent.stdout.close()
        parent.stderr.close()


@needs_dask
@needs_2_cores
def test_dask_local_cluster_workers_are_pinned(tmp_path):
    script = tmp_path / "dask_check.py"
    script.write_text(
        WIDEN + "import json, os\nfrom pembjax import parallel\n"
        "if __name__ == '__main__':\n"
        "    with parallel.open_backend(dask_local=2) as b:\n"
        "        aff = b.client.run(lambda: sorted(os.sched_getaffinity(0)))\n"
        "        got = [v for _, v, e in parallel.run(b, [parallel.Task(f't{i}', parallel.usable_cores) "
        "for i in range(3)])]\n"
        "        print(json.dumps(dict(sets=b.sets, aff=sorted(aff.values()), got=got)))\n"
    )
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout)
    assert r["aff"] == sorted(r["sets"]) and len(r["sets"]) == 2
    assert all(g in r["sets"] for g in r["got"]) and len(r["got"]) == 3  # each task's result gathered


# ------------------------------------------------------------------ CLI options


@pytest.mark.parametrize(
    "extra, msg",
    [
        (["--jobs", "0"], "--jobs must be in [1, "),
        (["--jobs", "100000"], "--jobs must be in [1, "),
        (["--dask-local", "0"], "--dask-local must be in [1, "),
        (["--jobs", "1", "--dask-local", "1"], "--jobs and --dask-local exclude each other"),
        (["--scheduler", " "], "--scheduler must be a dask scheduler address"),
    ],
)
def test_backend_options_are_checked_before_any_work(tmp_path, capsys, extra, msg):
    from pembjax.cli import main

    assert main(["trapdoor-grid", "--json", "--out", str(tmp_path / "o"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0] and err[0].startswith("pembjax trapdoor-grid: error:")
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ real DEM cases


@needs_2_cores
def test_jobs_2_gives_the_files_of_a_sequential_run(tmp_path, env, reference):
    ref_out, ref = reference
    p = _grid(tmp_path, env, "--jobs", "2")
    _assert_same_results(tmp_path, ref_out)
    got = json.loads(p.stdout)
    assert [(r["s"], r["h"], r["E"]) for r in got["cases"]] == [(r["s"], r["h"], r["E"]) for r in ref["cases"]]
    # progress: one start line (case, worker's cores) and one finish line (wall time) per case
    lines = p.stderr.splitlines()
    starts = [ln for ln in lines if ": starting [pid" in ln]
    assert sorted(n for n in NAMES for ln in starts if n in ln) == sorted(NAMES) and len(starts) == 2
    cores = sorted(ln.split("cores ")[1].rstrip("]") + "]" for ln in starts)
    assert len(set(cores)) == 2  # the two cases on different cores
    assert all(any(f"case {n} done in " in ln and " s: E = " in ln for ln in lines) for n in NAMES)
    assert "costliest first" in p.stderr
    # a second run recomputes nothing, and --report gathers the same cases
    for extra in ([], ["--report"]):
        again = _grid(tmp_path, env, "--jobs", "2", *extra)
        assert json.loads(again.stdout)["cases"] == got["cases"]
        assert "starting [pid" not in again.stderr and again.stderr.count("finished before, skipped") == 2
    assert json.loads(again.stdout)["missing"] == []


def _wait_for(path, proc, what, limit=1800):  # a hang guard, not a speed check
    t0 = time.monotonic()
    while not path.exists():
        assert proc.poll() is None, f"the grid ended before {what}: {proc.communicate()[1][-3000:]}"
        assert time.monotonic() - t0 < limit, f"no {what}"
        time.sleep(0.02)


def _exit_soon():
    """Run on a dask worker: end its process (os._exit) a moment after answering."""
    threading.Timer(0.05, os._exit, (1,)).start()
    return os.getpid()


@needs_dask
def test_dask_cluster_reruns_a_killed_workers_case_from_its_checkpoint(tmp_path, env, reference, monkeypatch):
    from distributed import Client, LocalCluster

    ref_out, ref = reference
    for k in (
        "JAX_PLATFORMS",
        "JAX_COMPILATION_CACHE_DIR",
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES",
    ):
        monkeypatch.setenv(k, env[k])  # the worker processes inherit them
    victim = NAMES[0]
    with (
        LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        pids0 = client.run(os.getpid)
        cmd = [
            *PEMBJAX,
            "trapdoor-grid",
            *CASES,
            "--no-plots",
            "--json",
            "--out",
            str(tmp_path),
            "--scheduler",
            cluster.scheduler_address,
        ]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for(tmp_path / "cases" / victim / "checkpoint" / "lower_0.npz", proc, "first lowering checkpoint")
        where = [w for w, keys in client.processing().items() if any(str(k).startswith(victim) for k in keys)]
        assert len(where) == 1, client.processing()
        client.run(_exit_soon, workers=where)  # the worker process dies mid-case
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
        pids1 = client.run(os.getpid)
    assert pids0[where[0]] not in pids1.values()  # that worker was really replaced
    with open(tmp_path / "cases" / victim / "summary.json") as f:
        sm = json.load(f)
    assert {"sample", "settle", "lower_0"} <= set(sm["resumed"])  # rerun, from the killed run's checkpoint
    _assert_same_results(tmp_path, ref_out)  # bit-for-bit the uninterrupted result
    assert [r["E"] for r in json.loads(out)["cases"]] == [r["E"] for r in ref["cases"]]
