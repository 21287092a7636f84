"""Checkpoint files shared by the long-running pipelines (multilayer compaction, the trapdoor scene,
the reproduce job): one module, on top of :mod:`pembjax.store` (keyed, checksummed, atomic files) and
the DEM runner's state checkpoints.

Three kinds of file:

- a **sample**: particle positions and radii [m] with a JSON-ready metadata dict
  (:func:`save_sample` / :func:`load_sample`);
- a **loop**: a DEM state in the middle of a host-driven loop (settling, holds), in the runner's
  checkpoint format with the loop's counters in its metadata (:func:`loop_key`, :func:`save_loop`,
  :func:`load_loop`);
- a **case folder**: ``case.json`` marks a folder as belonging to one parameter set
  (:func:`open_case_folder`); a folder of another case is refused.

Every file carries its key (every option that changes the numbers plus a format version) and a
checksum; a file whose key differs is refused or recomputed as the caller says, a damaged one is
recomputed with a :class:`pembjax.store.StoreWarning`.

Layer: above :mod:`pembjax.dem` and :mod:`pembjax.store`, below samples and scenes.
"""

from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from pembjax import store
from pembjax.errors import UsageError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from pembjax.dem.types import Config, Params, State


def save_sample(path: str, key: dict, pos: ArrayLike, radii: ArrayLike, meta: Optional[dict] = None) -> None:
    """Atomic keyed file of a sample: ``pos`` (N, 2) and ``radii`` (N,) [m], ``meta`` JSON-ready."""
    store.save(
        path,
        key,
        dict(pos=np.asarray(pos, float), radii=np.asarray(radii, float)),
        meta=json.loads(json.dumps(meta or {}, default=float)),
    )


def load_sample(
    path: str, key: dict, *, what: str = "sample checkpoint", on_mismatch: str = "refuse"
) -> tuple[np.ndarray, np.ndarray, dict] | None:
    """``(pos, radii, meta)`` of the sample file of ``key``, or None (missing; damaged: StoreWarning;
    another key: refused with ValueError, or None when ``on_mismatch="recompute"``)."""
    found = store.load(path, key, what=what, on_mismatch=on_mismatch)
    if found is None:
        return None
    return found.arrays["pos"], found.arrays["radii"], found.meta


def fingerprint_arrays(*arrays) -> str:
    """Checksum of float arrays (a sample given by the caller enters a key through it)."""
    return store.fingerprint(*(np.asarray(a, float) for a in arrays))


def loop_key(config: Config, state: State, params: Params, *, kind: str, **settings: Any) -> dict:
    """Key of a loop's checkpoint: the runner's key (Config, Params, initial state) and the settings."""
    from pembjax.dem.run_checkpoints import checkpoint_key

    return checkpoint_key(config, state, params, kind=kind, **settings)


def save_loop(path: str, key: dict, config: Config, state: State, **counters: Any) -> None:
    """Atomic keyed checkpoint of a loop's state; ``counters`` (JSON scalars, with ``spent``, the wall
    time so far [s]) go into its metadata."""
    from pembjax.dem.run_checkpoints import save_checkpoint

    save_checkpoint(path, key, config, state, [], wall_time_s=counters["spent"], extra=counters)


def load_loop(path: str, key: dict) -> tuple[Config, State, dict] | None:
    """``(config, state, counters)`` of a loop's checkpoint of ``key``, or None (see the runner)."""
    from pembjax.dem.run_checkpoints import load_checkpoint

    found = load_checkpoint(path, key)
    if found is None:
        return None
    config, state, _, meta = found
    return config, state, meta["extra"]


def open_case_folder(folder: str, key: dict, *, option: str = "checkpoint_dir") -> str:
    """Create ``folder`` (or check that it belongs to ``key``, a JSON-ready dict); returns its path.

    ``case.json`` is a :mod:`pembjax.store` JSON file keyed by ``key``: a folder of another case is
    refused (:class:`UsageError` naming ``option`` and the differing parameters); a damaged
    ``case.json`` is rewritten with a StoreWarning (every other file of the folder carries its own key
    and checksum).
    """
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "case.json")
    found, reason = store.read_json(path, key)
    if reason.startswith("mismatch"):
        raise UsageError(
            f"{option} {folder!r} holds a run with other parameters ({reason[10:]}); use another folder or delete it"
        )
    if found is None:
        store.load_json(path, key, what="checkpoint folder file")  # warns if it was damaged
        store.save_json(path, key, dict(case=key.get("case")))
    return folder
