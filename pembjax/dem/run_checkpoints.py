"""The checkpoints of :func:`pembjax.dem.run`: their key, writing and reading them, and the record stacking
they share with the runner.

A checkpoint is a :mod:`pembjax.store` file: the state's leaves (``state__<leaf>``), the records so far
(``rec__<name>``), the (possibly re-allocated) Config, the wall time so far and the caller's extras in its
metadata, under a key naming everything that determines the trajectory (see :func:`checkpoint_key`).
A file of another key is refused (StoreMismatch, a ValueError); a damaged one is ignored with a
StoreWarning and the run starts over (and overwrites it).
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Tuple

import jax.numpy as jnp
import numpy as np

from pembjax import store
from pembjax.dem.types import STEP_OPTION_DEFAULTS, Config, Params, State, WallSpec


CHECKPOINT_VERSION = 3  # 2: pair list (State.pairs, pair_slot; per-pair shear and fn); 3: wall candidates


def stack_records(records: list) -> dict:
    """The records of a run's chunks (a list of ``name -> array`` dicts) as one dict, each array concatenated
    along its record axis; ``{}`` for no records."""
    if not records:
        return {}
    keys = records[0].keys()
    return {k: np.concatenate([r[k] for r in records], axis=0) for k in keys}


def _callable_name(f) -> Optional[str]:
    if f is None:
        return None
    return f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', type(f).__name__)}"


def checkpoint_key(config: Config, state: State, params: Params, *, kind: str = "pembjax.dem.run", **settings) -> dict:
    """The key of a checkpoint: ``kind`` and version, the Config, every Params value, the initial state's
    fingerprint (sha256 of all its leaves, so also its step and dtype) and the caller's ``settings``
    (the runner: n_steps, chunk, observe_every, the observer's name, batched).

    The step's named choices of the Config (``damping_law``, its widths, ``servo_stiffness``) enter the key
    only where they differ from their defaults, and ``params.servo_contacts`` only with
    ``servo_stiffness="fixed"`` (the one rule that uses it): keys of the default cycle are those written
    before these choices existed, so such checkpoints still resume."""
    cfg = {
        f.name: getattr(config, f.name)
        for f in dataclasses.fields(Config)
        if not (f.name in STEP_OPTION_DEFAULTS and getattr(config, f.name) == STEP_OPTION_DEFAULTS[f.name])
    }
    unused = () if config.servo_stiffness == "fixed" else ("servo_contacts",)
    return dict(
        kind=kind,
        version=CHECKPOINT_VERSION,
        config=cfg,
        params={
            f.name: np.asarray(getattr(params, f.name)) for f in dataclasses.fields(Params) if f.name not in unused
        },
        initial_state=store.fingerprint(state),
        **{k: (_callable_name(v) if callable(v) else v) for k, v in settings.items()},
    )


def _config_from_dict(d: dict) -> Config:
    d = dict(d)
    d["walls"] = tuple(
        WallSpec(
            **{
                **w,
                "servo_length_walls": tuple(w["servo_length_walls"]) if w["servo_length_walls"] is not None else None,
            }
        )
        for w in d["walls"]
    )
    d["box"] = tuple(d["box"])
    return Config(**d)


def save_checkpoint(
    path: str,
    key: dict,
    config: Config,
    state: State,
    records: list,
    wall_time_s: float = 0.0,
    extra: Optional[dict] = None,
) -> None:
    """Write a keyed, checksummed, atomic checkpoint (state leaves, config, records, wall time so far [s],
    and the JSON-ready ``extra`` dict)."""
    arrays = {f"state__{f.name}": np.asarray(getattr(state, f.name)) for f in dataclasses.fields(State)}
    arrays.update({f"rec__{k}": v for k, v in stack_records(records).items()})
    store.save(path, key, arrays, meta=dict(config=config, wall_time_s=float(wall_time_s), extra=extra or {}))


def checkpoint_wall_time(path: str) -> float:
    """Wall time [s] a checkpoint's run had spent when it was written (raises ValueError if damaged)."""
    return float(store.peek_meta(path)["wall_time_s"])


def load_checkpoint(path: str, key: dict) -> Optional[Tuple[Config, State, list, dict]]:
    """``(config, state, records, meta)`` of a checkpoint of exactly ``key``; None if there is none or it is
    damaged (with a StoreWarning); StoreMismatch (ValueError) if it belongs to another run."""
    found = store.load(path, key, what="checkpoint", on_mismatch="refuse")
    if found is None:
        return None
    z = found.arrays
    try:
        leaves = {f.name: jnp.asarray(z[f"state__{f.name}"]) for f in dataclasses.fields(State)}
        ck_config = _config_from_dict(found.meta["config"])
    except (KeyError, TypeError) as e:
        raise ValueError(f"checkpoint {path} is incomplete ({type(e).__name__}: {e})") from None
    recs = {k[5:]: z[k] for k in z if k.startswith("rec__")}
    return ck_config, State(**leaves), ([recs] if recs else []), found.meta
