"""Atomic file writes: a run killed at any moment leaves the old file or the new one, never half a file.

Used by every writer whose files a later run resumes from (the runner's checkpoints, the trapdoor's
checkpoint folder, the grid's tables, ``pembjax reproduce``'s stages).

:func:`write_json` / :func:`dumps_json` are the package's one JSON writer: strict JSON (NaN and
infinity become ``null``; numpy scalars and arrays become numbers and lists), written atomically.
:func:`save_outputs` writes a finished run's results and, when the folder cannot be written, writes
them to a fresh temporary folder instead (so a finished computation is never lost).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def atomic_path(path: str, suffix: str = "") -> Iterator[str]:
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


def json_ready(x: Any) -> Any:
    """``x`` with numpy values made plain Python and every non-finite float replaced by ``None``."""
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if hasattr(x, "tolist") and hasattr(x, "dtype"):  # numpy array or scalar (no numpy import needed)
        return json_ready(x.tolist())
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    try:  # other number types (e.g. a 0-d JAX array, Fraction)
        return json_ready(float(x))
    except (TypeError, ValueError):
        return str(x)


def dumps_json(obj: Any, indent: int | None = None) -> str:
    """Strict JSON text of ``obj`` (NaN/inf -> null); for printing to stdout."""
    return json.dumps(json_ready(obj), indent=indent, allow_nan=False)


def write_json(path: str, obj: Any, indent: int | None = 2) -> None:
    """Atomically write ``obj`` as strict JSON (NaN/inf -> null) to ``path``."""
    write_text(path, dumps_json(obj, indent=indent) + "\n")


def save_outputs(out: str, write: Callable[[str], Any], command: str) -> tuple[str, Any, bool]:
    """Call ``write(folder)`` with ``out``; if that raises ``OSError`` (the folder vanished, the disk
    filled, permissions changed during the run), call it again with a fresh temporary folder and say
    where on stderr (``command`` names the program in that line). Returns ``(folder, value of write,
    True if written to out)``."""
    try:
        return out, write(out), True
    except OSError as e:
        tmp = tempfile.mkdtemp(prefix=f"pembjax-{command}-")
        print(
            f"pembjax {command}: warning: writing to {out!r} failed ({e.strerror or e}); the results are "
            f"saved in {tmp} instead",
            file=sys.stderr,
            flush=True,
        )
        return tmp, write(tmp), False
