"""Execution layer for independent cases: one interface over a local process pool and dask.distributed.

Not a scheduler: a thin adapter over :mod:`concurrent.futures` and :mod:`dask.distributed`. A backend
has ``submit(fn, *args, name=..., priority=...) -> future`` and ``as_completed(futures)``; the futures'
``result()`` returns the function's value or raises its exception. :func:`run` submits a list of
:class:`Task` (costliest first when several workers share the queue, so the wall time is balanced) and
yields ``(task, result, error)`` as each one finishes. :func:`open_backend` picks the backend:

* ``InProcess`` (one job): each task runs in this process, in submission order, when
  ``as_completed`` reaches it -- the sequential loop, with this process's own CPU affinity.
* ``LocalPool(jobs)``: a :class:`concurrent.futures.ProcessPoolExecutor` with the "spawn" start method
  (a fresh interpreter per worker, so JAX starts in the worker after the pinning); its initializer pins
  each worker to its own ``len(cores) // jobs`` cores (:func:`pembjax.runtime.cores.limit_cpus`), since XLA's
  CPU thread pool is sized from the affinity when the backend starts, and claims them in the registry of
  :mod:`pembjax.runtime` (so that a ``--cpus auto`` process started meanwhile takes another core). On
  Linux each worker ends with its parent (SIGTERM when the parent dies, however it dies).
* ``Dask(scheduler=ADDRESS)`` or ``Dask(local=N)``: one ``client.submit`` per task (``pure=False``,
  ``priority`` from the cost) on a running dask scheduler or on a ``LocalCluster`` of N single-thread
  worker processes started here. LocalCluster workers are pinned to their own cores by a worker plugin
  (``PinCores``, which dask also runs on a worker that replaces a lost one); workers of a cluster
  started elsewhere keep the affinity their launcher gave them (e.g. ``taskset -c 0-3 dask worker ...``).
  A task whose worker dies is rescheduled by dask on another worker (up to dask's
  ``distributed.scheduler.allowed-failures``, default 3); a task that checkpoints to a shared folder
  therefore resumes where the lost worker left it.

Every task runs with the float precision of the process that submitted it (:func:`_call` sets it in the
worker). dask.distributed is an optional dependency: ``pip install "pembjax[cluster]"``.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import sys
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any


def usable_cores() -> list[int]:
    """The cores this process may run on (``os.sched_getaffinity``; all CPUs where that is missing)."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def core_sets(jobs: int, cores: Iterable[int] | None = None) -> list[list[int]]:
    """Split ``cores`` (default: :func:`usable_cores`) into ``jobs`` disjoint sets of ``len(cores) // jobs``
    consecutive cores; ValueError unless 1 <= jobs <= len(cores)."""
    cores = usable_cores() if cores is None else sorted(int(c) for c in cores)
    if not 1 <= int(jobs) <= len(cores):
        raise ValueError(f"jobs must be in [1, {len(cores)}] (the cores this process may use); got {jobs!r}")
    k = len(cores) // int(jobs)
    return [cores[i * k : (i + 1) * k] for i in range(int(jobs))]


def pin_process(cores: Iterable[int]) -> list[int]:
    """Pin this process (every thread it has) to ``cores`` before JAX starts; returns the cores now allowed.

    :func:`pembjax.runtime.cores.limit_cpus` pins the calling thread and refuses once JAX's backend exists; the
    other threads (a dask worker's event loop, executor) are pinned here too, so that whichever thread
    starts JAX sizes XLA's pool from ``cores``. The cores are also claimed in the registry of
    :func:`pembjax.runtime.cores.claim_cores` for the life of the worker (best effort; the pinning is the same
    either way), so that a pembjax process started meanwhile with ``--cpus auto`` takes another core.
    """
    from pembjax.runtime.cores import claim_cores, limit_cpus

    got = limit_cpus(cores=list(cores))
    try:
        claim_cores(got)
    except OSError:  # pragma: no cover - the registry is advisory
        pass
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # pragma: no cover - not Linux
        tids = []
    for tid in tids:
        try:
            os.sched_setaffinity(tid, got)
        except OSError:  # a thread that ended meanwhile
            pass
    return got


def _call(fn, args, x64):
    """Run ``fn(*args)`` in a worker with the submitting process's float precision."""
    from pembjax.precision import enable_x64, x64_enabled

    if x64_enabled() != bool(x64):
        enable_x64(bool(x64))
    return fn(*args)


def _x64():
    from pembjax.precision import x64_enabled

    return x64_enabled()


@dataclass
class Task:
    """One independent case: ``fn(*args)`` with a display ``name`` and an estimated ``cost`` (any unit)."""

    name: str
    fn: object
    args: tuple = ()
    cost: float = 0.0
    data: dict = field(default_factory=dict)  # the caller's own bookkeeping (not sent to workers)


class _Deferred(cf.Future):
    """A future whose function runs in this process when :meth:`InProcess.as_completed` reaches it."""

    def __init__(self, fn, args):
        super().__init__()
        self._fn, self._args = fn, args

    def _run(self):
        if self.done():
            return
        try:
            value = self._fn(*self._args)
        except Exception as e:  # noqa: BLE001 - handed to the caller through the future
            self.set_exception(e)
        else:
            self.set_result(value)


class InProcess:
    """Sequential backend: tasks run here, one after the other, in submission order."""

    kind = "in-process"
    workers = 1

    def submit(self, fn: Callable, *args: Any, name: str | None = None, priority: int = 0) -> cf.Future:
        return _Deferred(fn, args)

    def as_completed(self, futures: Iterable[cf.Future]) -> Iterator[cf.Future]:
        for f in futures:
            f._run()
            yield f

    def describe(self) -> dict:
        return dict(backend=self.kind, workers=1)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _end_with_parent() -> None:
    """Linux: ask the kernel to send this process SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``).

    A pool worker is busy for minutes inside one case; without this, a parent killed by a signal that only it
    receives (``kill PID``, SIGKILL, an OOM kill) leaves its workers running their cases to the end, on the
    cores a new run would take. The case's checkpoints are written atomically, so a worker ended mid-case
    loses at most the chunk since the last one and the next run resumes from it. Elsewhere: nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
        return
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # the parent died before the call above
        os.kill(os.getpid(), signal.SIGTERM)


def _init_pool_worker(queue, x64):
    """ProcessPoolExecutor initializer: end with the parent (:func:`_end_with_parent`), take this worker's
    core set, pin, set the precision (before JAX)."""
    _end_with_parent()
    cores = queue.get(timeout=120)
    pin_process(cores)
    from pembjax.precision import enable_x64

    enable_x64(bool(x64))


class LocalPool(InProcess):
    """``jobs`` spawned worker processes on this machine, each pinned to its own cores."""

    kind = "local-pool"

    def __init__(self, jobs: int, cores: Iterable[int] | None = None) -> None:
        self.sets = core_sets(jobs, cores)
        self.workers = len(self.sets)
        ctx = multiprocessing.get_context("spawn")
        queue = ctx.Queue()
        for s in self.sets:
            queue.put(s)
        self._queue = queue
        self._pool = cf.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=ctx, initializer=_init_pool_worker, initargs=(queue, _x64())
        )

    def submit(self, fn: Callable, *args: Any, name: str | None = None, priority: int = 0) -> cf.Future:
        return self._pool.submit(_call, fn, args, _x64())

    def as_completed(self, futures: Iterable[cf.Future]) -> Iterator[cf.Future]:
        return cf.as_completed(futures)

    def describe(self) -> dict:
        return dict(backend=self.kind, workers=self.workers, cores=self.sets)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._queue.close()


def _pin_cores_class():
    from distributed.diagnostics.plugin import WorkerPlugin

    class PinCores(WorkerPlugin):
        """dask worker plugin: pin the worker named ``name`` to ``assignment[name]`` (LocalCluster names its
        workers 0, 1, ...; a replacement for a lost worker keeps the name). Workers without an entry, or
        that already started JAX, keep their affinity (a warning says so)."""

        name = "pembjax-pin-cores"

        def __init__(self, assignment):
            self.assignment = {str(k): list(v) for k, v in assignment.items()}

        def setup(self, worker):
            cores = self.assignment.get(str(worker.name))
            if cores is None:
                return
            try:
                pin_process(cores)
            except (RuntimeError, ValueError) as e:
                print(f"pembjax: dask worker {worker.name} not pinned to cores {cores}: {e}", file=sys.stderr)

    PinCores.__module__, PinCores.__qualname__ = __name__, "PinCores"
    return PinCores


def _pin_cores():
    cls = globals().get("PinCores")
    if cls is None:
        cls = globals()["PinCores"] = _pin_cores_class()
    return cls


def __getattr__(name):
    # PinCores subclasses dask's WorkerPlugin, so it is made on first use (importing dask.distributed takes
    # ~0.5 s and is optional); pickling finds it here by name on the workers too
    if name == "PinCores":
        return _pin_cores()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def dask_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("distributed") is not None


class Dask(InProcess):
    """Tasks on a dask.distributed cluster: a running scheduler (``scheduler`` address) or a LocalCluster
    of ``local`` single-thread worker processes, pinned to ``len(cores) // local`` cores each."""

    kind = "dask"

    def __init__(
        self,
        scheduler: str | None = None,
        local: int | None = None,
        cores: Iterable[int] | None = None,
        timeout: float = 30,
    ) -> None:
        if (scheduler is None) == (local is None):
            raise ValueError("give exactly one of scheduler (an address) and local (a worker count)")
        if not dask_available():
            raise ValueError('the dask backend needs dask.distributed: pip install "pembjax[cluster]"')
        from distributed import Client, LocalCluster

        self.cluster = None
        if local is not None:
            sets = core_sets(local, cores)
            self.cluster = LocalCluster(
                n_workers=len(sets), threads_per_worker=1, processes=True, dashboard_address=None
            )
            self.client = Client(self.cluster)
            pin = _pin_cores()
            self.client.register_plugin(pin({i: s for i, s in enumerate(sets)}), name=pin.name)
            self.sets = sets
        else:
            self.client = Client(scheduler, timeout=timeout)
            self.sets = None
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def submit(self, fn: Callable, *args: Any, name: str | None = None, priority: int = 0) -> Any:
        key = f"{name or 'task'}-{uuid.uuid4().hex[:8]}"
        return self.client.submit(_call, fn, args, _x64(), key=key, pure=False, priority=priority)

    def as_completed(self, futures: Iterable[Any]) -> Iterator[Any]:
        from distributed import as_completed

        return as_completed(futures)

    def describe(self) -> dict:
        d = dict(backend=self.kind, workers=self.workers, scheduler=self.client.scheduler.address)
        if self.sets is not None:
            d["cores"] = self.sets
        return d

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def open_backend(
    jobs: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    cores: Iterable[int] | None = None,
) -> InProcess:
    """The backend for ``jobs`` local workers (1: in this process), a dask ``scheduler`` address or a
    LocalCluster of ``dask_local`` workers (at most one of the three). ValueError for a bad count."""
    if sum(x is not None for x in (jobs, scheduler, dask_local)) > 1:
        raise ValueError("give at most one of jobs, scheduler and dask_local")
    if scheduler is not None or dask_local is not None:
        return Dask(scheduler=scheduler, local=dask_local, cores=cores)
    jobs = len(usable_cores()) if jobs is None else int(jobs)
    core_sets(jobs, cores)  # validates the count
    return InProcess() if jobs == 1 else LocalPool(jobs, cores)


def run(backend: InProcess, tasks: Iterable[Task]) -> Iterator[tuple[Task, Any, BaseException | None]]:
    """Submit ``tasks`` to ``backend`` and yield ``(task, result, error)`` as each finishes (``error`` the
    exception a task raised, else None). With several workers the costliest tasks go first (ties keep
    the list's order); one worker keeps the list's order."""
    tasks = list(tasks)
    order = (
        sorted(range(len(tasks)), key=lambda i: -float(tasks[i].cost))
        if backend.workers > 1
        else list(range(len(tasks)))
    )
    futures = {}
    for rank, i in enumerate(order):
        t = tasks[i]
        futures[backend.submit(t.fn, *t.args, name=t.name, priority=len(order) - rank)] = t
    for f in backend.as_completed(list(futures)):
        t = futures[f]
        try:
            value = f.result()
        except Exception as e:  # noqa: BLE001 - a failed task is reported, the others go on
            yield t, None, e
        else:
            yield t, value, None
