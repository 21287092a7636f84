"""Atomic file writes: a run killed at any moment leaves the old file or the new one, never half a file.

Used by every writer whose files a later run resumes from (the runner's checkpoints, the trapdoor's
checkpoint folder, the grid's tables, ``pembjax reproduce``'s stages).
"""
from __future__ import annotations

import contextlib
import os


@contextlib.contextmanager
def atomic_path(path: str, suffix: str = ""):
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path`` (``os.replace``).

    suffix: ending the temporary name needs (``".npz"``: ``np.savez`` appends it otherwise). On an
    exception the temporary file is removed and ``path`` is left as it was.
    """
    tmp = f"{path}.tmp{os.getpid()}{suffix}"
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_text(path: str, text: str) -> None:
    """Atomically write ``text`` to ``path``."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)


def savez(path: str, **arrays) -> None:
    """Atomic ``np.savez(path, **arrays)`` (``path`` should end in ``.npz``)."""
    import numpy as np
    with atomic_path(path, ".npz") as tmp:
        np.savez(tmp, **arrays)
