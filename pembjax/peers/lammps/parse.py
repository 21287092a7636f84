"""Reading what LAMMPS wrote (:mod:`pembjax.peers.lammps`): custom dumps (:func:`read_dump`), the
"Loop time" line of the log (:func:`parse_loop`) and the input order of a dump's atoms
(:func:`ordered`). numpy only.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np


def read_dump(path: str | Path) -> list:
    """Read a LAMMPS custom dump (one or more snapshots). Returns a list of (step, {column: array})."""
    frames = []
    with open(path) as f:
        lines = f.read().splitlines()
    k = 0
    while k < len(lines):
        if not lines[k].startswith("ITEM: TIMESTEP"):
            k += 1
            continue
        step = int(lines[k + 1])
        n = int(lines[k + 3])
        j = k + 4
        while not lines[j].startswith("ITEM: ATOMS"):
            j += 1
        cols = lines[j].split()[2:]
        data = np.array([[float(v) for v in ln.split()] for ln in lines[j + 1 : j + 1 + n]]).reshape(n, len(cols))
        frames.append((step, {c: data[:, i] for i, c in enumerate(cols)}))
        k = j + 1 + n
    return frames


LOOP_RE = re.compile(r"Loop time of\s+([0-9.eE+-]+)\s+on\s+(\d+)\s+procs\s+for\s+(\d+)\s+steps\s+with\s+(\d+)\s+atoms")


def parse_loop(log_text: str) -> tuple:
    """``(loop time [s], steps, atoms)`` of the last "Loop time of ..." line of a LAMMPS log."""
    m = list(LOOP_RE.finditer(log_text))
    if not m:
        raise RuntimeError("could not find 'Loop time of ...' in the LAMMPS log:\n" + log_text[-3000:])
    last = m[-1]
    return float(last.group(1)), int(last.group(3)), int(last.group(4))


def ordered(cols: dict, n: int) -> np.ndarray:
    """The permutation that puts a dump's rows in atom-id order 1..n (RuntimeError if atoms are lost)."""
    ids = cols["id"].astype(np.int64)
    if ids.shape != (n,) or not np.array_equal(np.sort(ids), np.arange(1, n + 1)):
        raise RuntimeError(f"LAMMPS dump does not hold atoms 1..{n} (atoms lost?)")
    return np.argsort(ids)
