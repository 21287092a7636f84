"""Keyed, checksummed, atomic stores: the one way pembjax keeps a result on disk to reuse it later.

Every stored result a later run may reuse (the DEM runner's checkpoints, the multilayer compaction's
per-lift checkpoint, the trapdoor's checkpoint folder, the calibration's sample cache, ``pembjax
reproduce``'s stages and samples) is written with :func:`save` (arrays, ``.npz``) or :func:`save_json`
(a JSON document) and read back with :func:`load` / :func:`load_json`. A stored file carries

* the **key** of what produced it: a JSON-ready dict naming every option and parameter that changes the
  numbers (the caller builds it, including its own ``kind`` and ``version``), canonicalised with
  :func:`canonical` (sorted keys, floats by ``repr``, large arrays by their sha256 :func:`fingerprint`);
* the store's :data:`FORMAT` version;
* a **sha256** over the key, the metadata and every array's name, dtype, shape and bytes.

Writes go through :mod:`pembjax.atomic` (temporary file + rename), so a killed run leaves the old file or
the new one. Reading gives one of four outcomes (:func:`read` returns the reason):

* ``missing``  -- no file: the caller computes;
* ``damaged``  -- not a store file (truncated, bit-flipped, random bytes, written by an older pembjax or
  in another store format, bad checksum): :func:`load` warns (:class:`StoreWarning`) and returns None, the caller
  recomputes and overwrites it;
* ``mismatch`` -- a sound file written with another key: ``on_mismatch="refuse"`` raises
  :class:`StoreMismatch` (a :class:`pembjax.errors.UsageError`, so one line and exit status 2 at the
  command line) naming the file and the differing key entries (checkpoints:
  the user pointed a run at another run's file, overwriting it would destroy that run's progress);
  ``on_mismatch="recompute"`` returns None (caches and pipeline stages, where recomputing on a changed
  setting is the documented behaviour);
* ``ok``       -- the stored data.

A folder where the file should be is neither read nor recomputed: :func:`load` / :func:`load_json` refuse
it (:class:`StoreMismatch`) before any work, since the result computed could not be written there.

Stored results are never reused on anything but an exact key and checksum match.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from pembjax import atomic
from pembjax.errors import UsageError

FORMAT = 1  # version of the file layout below (bump on any change of it)
_HEADER = "__store__"  # name of the header entry of an .npz store, and of the JSON store's entry
_SMALL = 64  # arrays up to this many elements go into a key as values, larger ones by sha256
_ZIP_MAGIC = b"PK\x03\x04"


class StoreWarning(UserWarning):
    """A stored file was damaged (or not a store file) and is recomputed."""


class StoreMismatch(UsageError):
    """A stored file was written with another key (or a folder stands at its path) and the caller refuses
    to overwrite it; a UsageError (a ValueError): the user pointed a run at another run's file."""


@dataclass
class Stored:
    key: dict
    meta: dict = field(default_factory=dict)
    arrays: dict = field(default_factory=dict)


# ------------------------------------------------------------------ keys


def canonical(x: Any) -> Any:
    """JSON-ready canonical form of a key: dict keys as sorted strings, tuples as lists, numpy scalars as
    Python numbers, non-finite floats as the strings "nan"/"inf"/"-inf", arrays of up to 64 elements as
    (nested) lists and larger ones as ``{"sha256": ..., "shape": ..., "dtype": ...}``, dataclasses as
    dicts. Anything else (functions, objects) is refused: a key must not depend on ``repr``."""
    if isinstance(x, dict):
        return {str(k): canonical(v) for k, v in sorted(x.items(), key=lambda kv: str(kv[0]))}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return canonical({f.name: getattr(x, f.name) for f in dataclasses.fields(x)})
    if isinstance(x, (list, tuple)):
        return [canonical(v) for v in x]
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    if hasattr(x, "__array__"):
        a = np.asarray(x)
        if a.dtype == object:
            raise TypeError("a store key cannot hold object arrays")
        if a.size <= _SMALL:
            return canonical(a.tolist()) if a.ndim else canonical(a.item())
        return {"sha256": fingerprint(a), "shape": list(a.shape), "dtype": a.dtype.str}
    raise TypeError(f"a store key cannot hold {type(x).__name__} values ({x!r:.60})")


def _dumps(x) -> str:
    return json.dumps(x, sort_keys=True, separators=(",", ":"), allow_nan=False)


def key_digest(key: Any) -> str:
    """sha256 (hex) of a key as :func:`canonical` writes it (sorted JSON): the name of a keyed file."""
    return hashlib.sha256(json.dumps(canonical(key), sort_keys=True).encode()).hexdigest()


def fingerprint(*arrays) -> str:
    """sha256 (hex) of arrays' dtypes, shapes and bytes (pytrees are flattened in order)."""
    h = hashlib.sha256()
    for a in _leaves(arrays):
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _leaves(tree):
    if isinstance(tree, dict):
        for k in sorted(tree):
            yield from _leaves(tree[k])
    elif isinstance(tree, (list, tuple)):
        for v in tree:
            yield from _leaves(v)
    elif dataclasses.is_dataclass(tree) and not isinstance(tree, type):
        for f in dataclasses.fields(tree):
            yield from _leaves(getattr(tree, f.name))
    else:
        yield tree


def key_diff(stored: Any, wanted: Any, prefix: str = "", limit: int = 6) -> list:
    """Paths (``a.b[2]``) of the entries in which two canonical keys differ (at most ``limit``)."""
    out = []

    def walk(a, b, p):
        if len(out) >= limit:
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                walk(a.get(k, "<absent>"), b.get(k, "<absent>"), f"{p}.{k}" if p else k)
        elif (
            isinstance(a, list)
            and isinstance(b, list)
            and len(a) == len(b)
            and not all(isinstance(v, (int, float)) for v in a + b)
        ):
            for i, (u, v) in enumerate(zip(a, b)):
                walk(u, v, f"{p}[{i}]")
        elif a != b:
            out.append(f"{p or 'key'}: stored {_short(a)}, wanted {_short(b)}")

    walk(stored, wanted, prefix)
    return out


def _short(v):
    s = json.dumps(v)
    return s if len(s) <= 48 else s[:45] + "..."


def _checksum(header_without_sum: dict, arrays: dict) -> str:
    h = hashlib.sha256(_dumps(header_without_sum).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# ------------------------------------------------------------------ .npz stores


def save(path: str, key: dict, arrays: Optional[dict] = None, meta: Optional[dict] = None) -> None:
    """Atomically write ``arrays`` (name -> array) with ``key`` and ``meta`` (JSON-ready) to ``path``."""
    arrays = {str(k): np.asarray(v) for k, v in (arrays or {}).items()}
    if _HEADER in arrays:
        raise ValueError(f"array name {_HEADER!r} is reserved")
    for k, a in arrays.items():
        if a.dtype == object:
            raise TypeError(f"array {k!r}: object arrays cannot be stored")
    header = dict(format=FORMAT, key=canonical(key), meta=canonical(meta or {}))
    header["sha256"] = _checksum(header, arrays)
    atomic.savez(path, **arrays, **{_HEADER: np.array(_dumps(header))})


def read(path: str, key: dict) -> tuple[Stored | None, str]:
    """``(Stored or None, reason)``; reason is "ok", "missing", "damaged: ..." or "mismatch: ..."."""
    if not os.path.exists(path):
        return None, "missing"
    try:
        with open(path, "rb") as f:
            if f.read(4) != _ZIP_MAGIC:
                return None, "damaged: not an .npz store (no zip header)"
            f.seek(0)
            with np.load(f, allow_pickle=False) as z:
                if _HEADER not in z.files:
                    return None, "damaged: no store header (written by an older pembjax, or not a pembjax file)"
                header = json.loads(str(z[_HEADER]))
                arrays = {k: z[k] for k in z.files if k != _HEADER}
    except Exception as e:  # truncated / flipped zips raise BadZipFile, EOFError, ValueError, ...
        return None, f"damaged: unreadable ({type(e).__name__}: {e})"
    return _verify(header, arrays, key)


def _verify(header, arrays, key, check_key=True):
    if not isinstance(header, dict) or not {"format", "key", "meta", "sha256"} <= set(header):
        return None, "damaged: incomplete store header"
    if header["format"] != FORMAT:
        return None, f"damaged: written in store format {header['format']!r}, this pembjax reads {FORMAT}"
    body = {k: header[k] for k in ("format", "key", "meta")}
    if _checksum(body, arrays) != header["sha256"]:
        return None, "damaged: checksum mismatch"
    if not check_key:
        return Stored(key=header["key"], meta=header["meta"], arrays=arrays), "ok"
    wanted = canonical(key)
    if header["key"] != wanted:
        return None, "mismatch: " + "; ".join(key_diff(header["key"], wanted))
    return Stored(key=header["key"], meta=header["meta"], arrays=arrays), "ok"


def _decide(path, found, reason, what, on_mismatch):
    if os.path.isdir(path):
        raise StoreMismatch(
            f"{what} {path} is a folder, not a stored file (a result computed now could not be "
            "written there); give another path or remove the folder"
        )
    if found is not None or reason == "missing":
        return found
    if reason.startswith("mismatch") and on_mismatch == "refuse":
        raise StoreMismatch(
            f"{what} {path} was written with other settings ({reason[10:]}); use another path or delete it"
        )
    if reason.startswith("damaged"):
        warnings.warn(f"{what} {path} is {reason}; ignoring it and recomputing", StoreWarning, stacklevel=3)
    return None


def load(path: str, key: dict, *, what: str = "stored result", on_mismatch: str = "refuse") -> Optional[Stored]:
    """The stored data if ``path`` holds a sound store of exactly ``key``, else None (see module doc).

    what: how messages name the file ("checkpoint", "sample cache", ...). on_mismatch: "refuse" (raise
    :class:`StoreMismatch`) or "recompute" (return None).
    """
    if on_mismatch not in ("refuse", "recompute"):
        raise ValueError(f"on_mismatch must be 'refuse' or 'recompute'; got {on_mismatch!r}")
    found, reason = read(path, key)
    return _decide(path, found, reason, what, on_mismatch)


def peek_meta(path: str) -> dict:
    """The metadata of a sound store, whatever its key (raises ValueError for a damaged file)."""
    try:
        with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
            header = json.loads(str(z[_HEADER]))
            arrays = {k: z[k] for k in z.files if k != _HEADER}
    except Exception as e:
        raise ValueError(f"{path} is not a readable store: {type(e).__name__}: {e}") from None
    found, reason = _verify(header, arrays, None, check_key=False)
    if found is None:
        raise ValueError(f"{path} is {reason}")
    return found.meta


# ------------------------------------------------------------------ JSON stores


def save_json(path: str, key: dict, data: dict) -> None:
    """Atomically write the JSON-ready dict ``data`` with an entry ``"__store__"`` (format, key, sha256).

    The file stays a readable JSON document of ``data``'s entries; non-finite floats are refused (give
    None), so it is valid JSON.
    """
    if _HEADER in data:
        raise ValueError(f"entry name {_HEADER!r} is reserved")
    body = dict(format=FORMAT, key=canonical(key))
    body["sha256"] = hashlib.sha256((_dumps(body) + _dumps(data)).encode()).hexdigest()
    atomic.write_text(path, json.dumps({_HEADER: body, **data}, indent=2, allow_nan=False))


def read_json(path: str, key: dict) -> tuple[dict | None, str]:
    """``(data or None, reason)`` like :func:`read`, for a file written by :func:`save_json`."""
    if not os.path.exists(path):
        return None, "missing"
    try:
        with open(path) as f:
            doc = json.load(f)
    except Exception as e:
        return None, f"damaged: unreadable JSON ({type(e).__name__}: {e})"
    if not isinstance(doc, dict) or not isinstance(doc.get(_HEADER), dict):
        return None, "damaged: no store header (written by an older pembjax, or not a pembjax file)"
    body = doc.pop(_HEADER)
    if not {"format", "key", "sha256"} <= set(body):
        return None, "damaged: incomplete store header"
    if body["format"] != FORMAT:
        return None, f"damaged: written in store format {body['format']!r}, this pembjax reads {FORMAT}"
    try:
        text = _dumps({k: body[k] for k in ("format", "key")}) + _dumps(doc)
    except ValueError as e:
        return None, f"damaged: {e}"
    if hashlib.sha256(text.encode()).hexdigest() != body["sha256"]:
        return None, "damaged: checksum mismatch"
    wanted = canonical(key)
    if body["key"] != wanted:
        return None, "mismatch: " + "; ".join(key_diff(body["key"], wanted))
    return doc, "ok"


def load_json(path: str, key: dict, *, what: str = "stored result", on_mismatch: str = "refuse") -> dict | None:
    """The stored dict if ``path`` is a sound JSON store of exactly ``key``, else None (as :func:`load`)."""
    if on_mismatch not in ("refuse", "recompute"):
        raise ValueError(f"on_mismatch must be 'refuse' or 'recompute'; got {on_mismatch!r}")
    found, reason = read_json(path, key)
    return _decide(path, found, reason, what, on_mismatch)
