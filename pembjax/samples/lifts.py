"""Lifts shared between samples: the first lifts of a multilayer compaction, computed once per grid.

Two samples of :func:`pembjax.samples.multilayer_compaction` with the same width, lift thickness, seed
and compaction options differ only in their height. Lift k of a sample depends on the lifts below it and
on its own disks, whose count and seed depend on k and the options only -- except for the *last* lift,
whose count also covers the free top of the final sample (``wall_void``) and whose thickness takes the
remainder of the height. The neighbour box of each lift is sized from that lift's own top (not from the
final height), so the sample after its first j full lifts (j < the number of lifts) is the same array,
bit for bit, for every height that has more than j lifts. A grid's cases with one s and one seed (the
study's h = 100 ... 600 mm) therefore share the h = 600 mm sample's first lifts: the h = 100k mm sample
needs only its own last lift on top of the stored first k - 1.

A :class:`LiftStore` is a folder of such prefixes, one :mod:`pembjax.store` file per (options, j): keyed
(every compaction option but the height, and j), checksummed and written atomically. Processes that share
the folder (the grid's worker processes, dask workers on one file system) take an exclusive lock on a
prefix while they compute it (``fcntl.flock``, released by the kernel if the process dies), so a prefix
is computed once: a second process that needs it waits for the lock and then reads it. A damaged file is
recomputed with a StoreWarning; a file of other options cannot be met (the options are in its name and
its key).

Locks use ``fcntl`` (POSIX); where it is missing the store still works, without the lock (two processes
may then compute one prefix twice, to the same bits).
"""

from __future__ import annotations

import contextlib
import os
from typing import Iterator, Optional

from pembjax import checkpoints, store

try:  # POSIX; without it the store works unlocked
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

#: format version of a prefix file (the compaction's own version is in its options,
#: :data:`pembjax.samples.multilayer.MULTILAYER_VERSION`)
LIFTS_VERSION = 1


class LiftStore:
    """A folder of shared multilayer-compaction prefixes (see the module docstring).

    ``prefix_key``: the options of the compaction without its height (as
    :func:`pembjax.samples.multilayer_compaction` builds them); ``j``: the number of lifts in the
    prefix (>= 1).
    """

    def __init__(self, folder: str):
        self.folder = str(folder)
        os.makedirs(self.folder, exist_ok=True)

    def path(self, prefix_key: dict, j: int) -> str:
        """File of the prefix of ``j`` lifts."""
        digest = store.key_digest(prefix_key)
        return os.path.join(self.folder, f"lifts_{digest[:16]}_{int(j)}.npz")

    def key(self, prefix_key: dict, j: int) -> dict:
        return dict(kind="pembjax.samples.lift_prefix", version=LIFTS_VERSION, lifts=int(j), options=prefix_key)

    def load(self, prefix_key: dict, j: int) -> Optional[tuple]:
        """``(pos, radii, meta)`` of the stored prefix, or None (missing, or damaged: StoreWarning)."""
        return checkpoints.load_sample(
            self.path(prefix_key, j), self.key(prefix_key, j), what="shared lift file", on_mismatch="recompute"
        )

    def save(self, prefix_key: dict, j: int, pos, radii, meta: dict) -> None:
        checkpoints.save_sample(self.path(prefix_key, j), self.key(prefix_key, j), pos, radii, meta)

    def longest(self, prefix_key: dict, j_max: int, j_min: int = 1) -> tuple[int, Optional[tuple]]:
        """The longest stored prefix with ``j_min <= j <= j_max`` lifts: ``(j, (pos, radii, meta))``, or
        ``(0, None)``. Files are checked from the longest down."""
        for j in range(int(j_max), int(j_min) - 1, -1):
            found = self.load(prefix_key, j)
            if found is not None:
                return j, found
        return 0, None

    @contextlib.contextmanager
    def claim(self, prefix_key: dict, j: int) -> Iterator[Optional[tuple]]:
        """Hold the lock of prefix ``j``; yields the stored prefix when it exists by then (another
        process made it while this one waited), else None: the caller computes it and :meth:`save`\\ s it
        before leaving the block."""
        lock_path = self.path(prefix_key, j) + ".lock"
        with open(lock_path, "a+") as fh:
            if fcntl is not None:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield self.load(prefix_key, j)
            finally:
                if fcntl is not None:
                    fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
