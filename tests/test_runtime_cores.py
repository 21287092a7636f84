"""pembjax.runtime's core registry: processes pinned by ``--cpus auto`` take different cores.

Every child runs in a fresh interpreter, restricted to the first two cores of the machine (widened
again from the one core of the xdist worker; so the expected cores are known) and with a registry folder
of its own (``PEMBJAX_CORE_REGISTRY``), so that pembjax processes running meanwhile on the machine do not
change the outcome. A child prints its
affinity once pinned and then waits for a line on stdin, so that the processes of a test are alive at
once. Nothing here measures time or speed.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from dem_helpers import machine_cores

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")

ALLOWED = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
# the machine's cores: an xdist worker is pinned to one core (tests/conftest.py), but its children may
# widen their affinity again (dem_helpers.WIDEN), which is what these tests need
MACHINE = machine_cores() if hasattr(os, "sched_setaffinity") else []
CORES = MACHINE[:2]
two_cores = pytest.mark.skipif(len(MACHINE) < 2, reason=f"needs >= 2 cores on the machine; it has {MACHINE}")

HOLD = (
    "import os, sys\n"
    "os.sched_setaffinity(0, {cores!r})\n"
    "import pembjax.runtime.cores as r\n"
    "{call}\n"
    "print(sorted(os.sched_getaffinity(0)), flush=True)\n"
    "sys.stdin.readline()\n"
)


def _env(registry):
    env = {k: v for k, v in os.environ.items() if k not in ("PEMBJAX_CPUS", "JAX_PLATFORMS")}
    return {**env, "PEMBJAX_CORE_REGISTRY": str(registry)}


def _start(registry, call='r.scene_cpus("auto")'):
    return subprocess.Popen(
        [sys.executable, "-c", HOLD.format(cores=CORES, call=call)],
        env=_env(registry),
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _core(proc):
    """The one core a child reports once pinned."""
    line = proc.stdout.readline()
    assert line, proc.stderr.read()
    cores = json.loads(line)
    assert len(cores) == 1 and cores[0] in CORES, cores
    return cores[0]


def _end(*procs):
    for p in procs:
        if p.poll() is None:
            try:
                p.stdin.write("\n")
                p.stdin.flush()
            except OSError:
                pass
    for p in procs:
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        for f in (p.stdin, p.stdout, p.stderr):
            f.close()


@two_cores
def test_two_processes_started_together_take_different_cores(tmp_path):
    a, b = _start(tmp_path), _start(tmp_path)
    try:
        ca, cb = _core(a), _core(b)
        assert ca != cb and {ca, cb} == set(CORES)
        # each claim file names its holder
        held = {(tmp_path / f"core{c}.0.lock").read_text().strip() for c in CORES}
        assert held == {str(a.pid), str(b.pid)}
    finally:
        _end(a, b)


@two_cores
def test_a_killed_process_frees_its_core(tmp_path):
    a, b = _start(tmp_path), _start(tmp_path)
    c = None
    try:
        ca, cb = _core(a), _core(b)
        assert ca != cb
        a.kill()  # SIGKILL: no exit handler runs; the kernel drops the lock
        a.wait(timeout=60)
        c = _start(tmp_path)
        assert _core(c) == ca  # the freed core, not the one b still holds
    finally:
        _end(*[p for p in (a, b, c) if p is not None])


@two_cores
def test_with_every_core_claimed_the_fewest_claims_win(tmp_path):
    """Four processes started together on two cores: two on each (counting and taking are serialised)."""
    procs = [_start(tmp_path) for _ in range(4)]
    try:
        got = sorted(_core(p) for p in procs)
        assert got == [CORES[0], CORES[0], CORES[1], CORES[1]]
    finally:
        _end(*procs)


@two_cores
def test_pool_workers_claim_their_cores(tmp_path):
    """A worker pinned by pembjax.parallel.pin_process claims its core; a later "auto" process avoids it."""
    w = _start(tmp_path, call=f"import pembjax.parallel as p; p.pin_process([{CORES[0]}])")
    a = None
    try:
        assert _core(w) == CORES[0]
        a = _start(tmp_path)
        assert _core(a) == CORES[1]
    finally:
        _end(*[p for p in (w, a) if p is not None])


@two_cores
def test_explicit_pins_and_a_registry_switched_off_keep_the_first_core(tmp_path):
    e = _start(tmp_path, call="r.scene_cpus(1)")  # --cpus 1: the first core, nothing claimed
    a = None
    try:
        assert _core(e) == CORES[0]
        a = _start(tmp_path)
        assert _core(a) == CORES[0]
    finally:
        _end(*[p for p in (e, a) if p is not None])
    off = [_start("off") for _ in range(2)]  # PEMBJAX_CORE_REGISTRY=off: the first core, as before
    try:
        assert [_core(p) for p in off] == [CORES[0], CORES[0]]
    finally:
        _end(*off)


@two_cores
def test_two_demo_runs_started_together_run_on_different_cores(tmp_path):
    """Two real `pembjax demo` runs (default --cpus auto), long enough to be alive at once: the affinity of
    each, read from outside once the CLI has pinned it, is a different single core."""
    code = (
        "import runpy, sys\nsys.argv = ['pembjax'] + sys.argv[1:]\nrunpy.run_module('pembjax', run_name='__main__')\n"
    )
    # spawned while this process's own affinity is widened to the two cores, so that each child starts on
    # them (inheriting the xdist worker's one core instead, it would look pinned before its first line ran)
    own = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, CORES)
    try:
        procs = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    code,
                    "demo",
                    "--n",
                    "30",
                    "--time",
                    "10000",
                    "--chunk",
                    "200",
                    "--json",
                    "--out",
                    str(tmp_path / f"out{k}"),
                ],
                env=_env(tmp_path / "cores"),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            for k in range(2)
        ]
    finally:
        os.sched_setaffinity(0, own)
    try:
        pinned = {}
        deadline = time.monotonic() + 240  # a bound on waiting for the pins, not a measurement
        while len(pinned) < 2 and time.monotonic() < deadline:
            for p in procs:
                assert p.poll() is None, p.stderr.read().decode()
                aff = sorted(os.sched_getaffinity(p.pid))
                if len(aff) == 1:
                    pinned[p.pid] = aff[0]
            time.sleep(0.1)
        assert len(pinned) == 2, f"not pinned to one core each: {pinned}"
        assert sorted(pinned.values()) == CORES
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
            p.wait()
            p.stderr.close()


def test_demo_json_rate_excludes_compile(tmp_path):
    """`pembjax demo --json`: the rate is over the stepping time (wall time less JAX's compile time)."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pembjax",
            "--cpus",
            "all",
            "demo",
            "--n",
            "12",
            "--time",
            "0.002",
            "--chunk",
            "50",
            "--json",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=_env(tmp_path / "cores"),
    )
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["rate_excludes_compile"] is True
    assert s["compile_s"] > 0  # a fresh process compiles its chunk
    assert s["stepping_time_s"] == pytest.approx(s["wall_time_s"] - s["compile_s"], abs=2e-3)
    work = s["n_particles"] * s["steps"]
    half = 5e-4  # the times are rounded to 1 ms
    assert work / (s["stepping_time_s"] + half) <= s["particle_steps_per_s"]
    assert s["stepping_time_s"] <= half or s["particle_steps_per_s"] <= work / (s["stepping_time_s"] - half)
    assert s["cores"] == ALLOWED  # --cpus all: left on every allowed core
